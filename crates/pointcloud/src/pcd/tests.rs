use super::*;
use crate::ply::ReadLimits;
use proptest::prelude::*;

fn header(data: &str, width: usize, height: usize) -> String {
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb _ normal\nSIZE 4 4 4 4 1 8\nTYPE F F F U U F\nCOUNT 1 1 1 1 3 2\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {data}\n",
        width * height
    )
}

/// Row `i` as (x, y, z, rgb, pad, normal); every fifth row is a missing return.
fn row(i: usize) -> ([f32; 3], u32, [u8; 3], [f64; 2]) {
    let f = i as f32;
    let xyz = if i % 5 == 4 {
        [f32::NAN; 3]
    } else {
        [f * 0.5, -f * 0.25, 1.0 / (f + 3.0)]
    };
    (
        xyz,
        0x00ff_0000 + i as u32,
        [1, 2, 3],
        [f as f64 * 0.1, 1e-300],
    )
}

fn binary(n: usize, height: usize) -> (Vec<u8>, Vec<u8>) {
    let mut records = Vec::new();
    for i in 0..n * height {
        let (xyz, rgb, pad, normal) = row(i);
        for v in xyz {
            records.extend_from_slice(&v.to_le_bytes());
        }
        records.extend_from_slice(&rgb.to_le_bytes());
        records.extend_from_slice(&pad);
        for v in normal {
            records.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut file = header("binary", n, height).into_bytes();
    file.extend_from_slice(&records);
    (file, records)
}

fn ascii(n: usize, height: usize, crlf: bool) -> Vec<u8> {
    let mut s = header("ascii", n, height);
    for i in 0..n * height {
        let (xyz, rgb, pad, normal) = row(i);
        let xyz: Vec<String> = xyz
            .iter()
            .map(|v| {
                if v.is_nan() {
                    "nan".into()
                } else {
                    format!("{v:.6}")
                }
            })
            .collect();
        s.push_str(&format!(
            "{}  {} {}\t{} {} {} {} {} {:e}{}",
            xyz[0],
            xyz[1],
            xyz[2],
            rgb,
            pad[0],
            pad[1],
            pad[2],
            normal[0],
            normal[1],
            if crlf { "\r\n" } else { "\n" }
        ));
    }
    s.into_bytes()
}

#[test]
fn every_encoding_round_trips_bit_exact() {
    let limits = ReadLimits::default();
    let (bin, _) = binary(7, 3);
    for data in [bin, ascii(7, 3, false), ascii(4, 1, true)] {
        let cloud = read_pcd(&data, &limits).unwrap();
        assert!(write_pcd(&cloud) == data, "{:?}", cloud.data);
    }
}

#[test]
fn compressed_bodies_round_trip_and_match_binary() {
    let limits = ReadLimits::default();
    let (bin, _) = binary(50, 2);
    let b = read_pcd(&bin, &limits).unwrap();
    let mut c = b.clone();
    c.data = PcdData::BinaryCompressed;
    c.header = header("binary_compressed", 50, 2).into_bytes();
    let packed = write_pcd(&c);
    let back = read_pcd(&packed, &limits).unwrap();
    assert_eq!(back.data, PcdData::BinaryCompressed);
    assert_eq!(back.body, b.body);
    assert!(write_pcd(&back) == packed);
}

#[test]
fn nan_points_stay_in_place_and_the_grid_is_kept() {
    let limits = ReadLimits::default();
    let (bin, records) = binary(5, 4);
    let mut cloud = read_pcd(&bin, &limits).unwrap();
    assert!(cloud.is_organized());
    assert_eq!(cloud.len(), 20);
    assert_eq!(cloud.positions.len(), 16, "4 missing returns left out");
    assert!(cloud.position_rows.iter().all(|r| r % 5 != 4));
    for p in &mut cloud.positions {
        p[2] += 1.0;
    }
    let out = write_pcd(&cloud);
    let back = read_pcd(&out, &limits).unwrap();
    assert_eq!((back.width, back.height), (5, 4));
    assert_eq!(back.position_rows, cloud.position_rows);
    let ps = cloud.point_size();
    let Body::Records(new) = &back.body else {
        panic!("binary")
    };
    for r in 0..20 {
        let (old, new) = (&records[r * ps..(r + 1) * ps], &new[r * ps..(r + 1) * ps]);
        if r % 5 == 4 {
            assert_eq!(old, new, "a missing return is untouched");
        } else {
            assert_eq!(old[..8], new[..8]);
            assert_ne!(old[8..12], new[8..12]);
            assert_eq!(old[12..], new[12..], "other fields kept");
        }
    }
}

#[test]
fn ascii_keeps_spellings_of_unmoved_values() {
    let limits = ReadLimits::default();
    let data = ascii(6, 1, false);
    let mut cloud = read_pcd(&data, &limits).unwrap();
    cloud.positions[1][0] = 42.125;
    let out = String::from_utf8(write_pcd(&cloud)).unwrap();
    let original = String::from_utf8(data).unwrap();
    let (a, b): (Vec<_>, Vec<_>) = (original.lines().collect(), out.lines().collect());
    assert_eq!(a.len(), b.len());
    let first_row = a.iter().position(|l| l.starts_with("DATA")).unwrap() + 1;
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        if i == first_row + 1 {
            assert_eq!(*y, x.replacen("0.500000", "42.125", 1));
        } else {
            assert_eq!(x, y);
        }
    }
}

#[test]
fn bad_files_are_typed_errors() {
    let limits = ReadLimits::default();
    let (bin, _) = binary(5, 2);
    assert!(matches!(
        read_pcd(b"ply\nformat", &limits),
        Err(PcdError::NotPcd)
    ));
    assert!(matches!(
        read_pcd(&bin[..bin.len() - 1], &limits),
        Err(PcdError::DeclaredSizeExceedsBody { .. })
    ));
    let small = ReadLimits {
        max_points: 3,
        ..limits
    };
    assert!(matches!(
        read_pcd(&bin, &small),
        Err(PcdError::TooManyPoints { .. })
    ));
    let text = String::from_utf8(ascii(3, 1, false)).unwrap();
    let bad = text.replacen("POINTS 3", "POINTS 4", 1);
    assert!(matches!(
        read_pcd(bad.as_bytes(), &limits),
        Err(PcdError::Header { .. })
    ));
    let short = text
        .rsplitn(2, '\n')
        .nth(1)
        .unwrap()
        .rsplitn(2, '\n')
        .nth(1)
        .unwrap();
    assert!(matches!(
        read_pcd(short.as_bytes(), &limits),
        Err(PcdError::RowCount { .. })
    ));
    let not_float = text.replacen("TYPE F F F", "TYPE I F F", 1);
    assert!(matches!(
        read_pcd(not_float.as_bytes(), &limits),
        Err(PcdError::Header { .. })
    ));
    let mut bomb = header("binary_compressed", 1000, 1000).into_bytes();
    bomb.extend_from_slice(&10u32.to_le_bytes());
    bomb.extend_from_slice(&(1000u32 * 1000 * 39).to_le_bytes());
    bomb.extend_from_slice(&[0xff; 10]);
    assert!(matches!(
        read_pcd(&bomb, &limits),
        Err(PcdError::Compressed(_))
    ));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    #[test]
    fn corrupted_files_never_panic(kind in 0usize..3, edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6), cut in any::<prop::sample::Index>()) {
        let (bin, _) = binary(6, 2);
        let mut data = match kind {
            0 => bin,
            1 => ascii(6, 2, false),
            _ => {
                let mut c = read_pcd(&bin, &ReadLimits::default()).unwrap();
                c.data = PcdData::BinaryCompressed;
                c.header = header("binary_compressed", 6, 2).into_bytes();
                write_pcd(&c)
            }
        };
        for (at, byte) in edits {
            let i = at.index(data.len());
            data[i] = byte;
        }
        let keep = data.len() - cut.index(data.len() / 4 + 1);
        data.truncate(keep);
        if let Ok(cloud) = read_pcd(&data, &ReadLimits::default()) {
            let back = write_pcd(&cloud);
            let again = read_pcd(&back, &ReadLimits::default()).expect("written reads back");
            prop_assert_eq!(again.positions.len(), cloud.positions.len());
        }
    }
}

#[test]
fn scalars_are_added_and_set_in_every_encoding() {
    let limits = ReadLimits::default();
    let (bin, _) = binary(4, 1);
    for data in [bin, ascii(4, 1, true)] {
        let mut c = read_pcd(&data, &limits).unwrap();
        let values = vec![Some(7.0), None, Some(7.0), None];
        c.set_scalar("classification", FieldKind::Unsigned, 1, &values)
            .unwrap();
        c.set_scalar(
            "rgb",
            FieldKind::Unsigned,
            4,
            &[None, Some(5.0), None, None],
        )
        .unwrap();
        let back = read_pcd(&write_pcd(&c), &limits).unwrap();
        let f = back.field("classification").unwrap().clone();
        assert_eq!(
            (f.size, f.kind, f.count, f.offset),
            (1, FieldKind::Unsigned, 1, 35)
        );
        assert_eq!(back.positions, c.positions);
        match back.data {
            PcdData::Ascii => {
                let row = |r| String::from_utf8(back.ascii_row(r).unwrap().to_vec()).unwrap();
                assert!(row(0).ends_with(" 7\r\n"), "{:?}", row(0));
                assert!(row(1).ends_with(" 0\r\n"));
                assert!(row(1).contains("\t5 "), "{:?}", row(1));
            }
            _ => {
                assert_eq!(back.record(0).unwrap()[35], 7);
                assert_eq!(back.record(1).unwrap()[35], 0);
                assert_eq!(back.record(1).unwrap()[12..16], 5u32.to_le_bytes());
            }
        }
    }
}

#[test]
fn removal_drops_rows_or_blanks_them_in_a_grid() {
    let limits = ReadLimits::default();
    // Unorganized: rows go, WIDTH and POINTS follow.
    for data in [binary(10, 1).0, ascii(10, 1, false)] {
        let mut c = read_pcd(&data, &limits).unwrap();
        let n = c.positions.len(); // 8 finite of 10
        let flags: Vec<bool> = (0..n).map(|i| i % 4 == 1).collect();
        let kept: Vec<_> = c
            .positions
            .iter()
            .zip(&flags)
            .filter(|(_, f)| !**f)
            .map(|(p, _)| *p)
            .collect();
        assert_eq!(c.remove(&flags), 2);
        let back = read_pcd(&write_pcd(&c), &limits).unwrap();
        assert_eq!((back.width, back.height, back.len()), (8, 1, 8));
        assert_eq!(back.positions, kept);
        assert_eq!(back.position_rows, c.position_rows);
    }
    // Organized: the grid stays, the removed points become NaN.
    let mut c = read_pcd(&binary(5, 2).0, &limits).unwrap();
    let flags: Vec<bool> = (0..c.positions.len()).map(|i| i == 0).collect();
    assert_eq!(c.remove(&flags), 1);
    let back = read_pcd(&write_pcd(&c), &limits).unwrap();
    assert_eq!((back.width, back.height, back.len()), (5, 2, 10));
    assert_eq!(back.positions.len(), 7);
    assert!(!back.position_rows.contains(&0));
}
