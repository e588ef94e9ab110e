use super::header::*;
use super::*;
use crate::ply::ReadLimits;
use proptest::prelude::*;

/// A hand-built LAS file: `n` points of `format` with `extra` extra bytes,
/// one user VLR, every record byte set from a pattern, an EVLR tail for 1.4.
pub(crate) fn make_las(minor: u8, format: u8, extra: u16, n: usize, compressed: bool) -> Vec<u8> {
    let header_size = match minor {
        0..=2 => HEADER_SIZE_12,
        3 => HEADER_SIZE_13,
        _ => HEADER_SIZE_14,
    };
    let record_length = POINT_FORMAT_SIZES[format as usize] + extra;
    let mut vlrs = Vec::new();
    push_vlr(&mut vlrs, b"hybridpf-test", 7, b"user payload kept as is");
    let laz_vlr = compressed.then(|| {
        let items = laz::LazItemRecordBuilder::default_for_point_format_id(format, extra).unwrap();
        let vlr = laz::LazVlr::from_laz_items(items);
        let mut payload = Vec::new();
        vlr.write_to(&mut payload).unwrap();
        push_vlr(&mut vlrs, b"laszip encoded", 22204, &payload);
        vlr
    });
    let mut h = vec![0u8; header_size];
    h[..4].copy_from_slice(b"LASF");
    h[4..6].copy_from_slice(&42u16.to_le_bytes()); // file source id
    h[8..24].copy_from_slice(&[9u8; 16]); // GUID
    h[24] = 1;
    h[25] = minor;
    h[26..32].copy_from_slice(b"SYSTEM");
    h[58..66].copy_from_slice(b"SOFTWARE");
    h[OFF_HEADER_SIZE..OFF_HEADER_SIZE + 2].copy_from_slice(&(header_size as u16).to_le_bytes());
    let offset = (header_size + vlrs.len()) as u32;
    h[OFF_POINT_DATA..OFF_POINT_DATA + 4].copy_from_slice(&offset.to_le_bytes());
    h[OFF_VLR_COUNT..OFF_VLR_COUNT + 4].copy_from_slice(&(1 + compressed as u32).to_le_bytes());
    h[OFF_POINT_FORMAT] = format | if compressed { 0x80 } else { 0 };
    h[OFF_RECORD_LENGTH..OFF_RECORD_LENGTH + 2].copy_from_slice(&record_length.to_le_bytes());
    let legacy = if format < 6 { n as u32 } else { 0 };
    h[OFF_LEGACY_COUNT..OFF_LEGACY_COUNT + 4].copy_from_slice(&legacy.to_le_bytes());
    let scale: [f64; 3] = [0.001, 0.001, 0.01];
    let off: [f64; 3] = [500_000.0, 4_000_000.0, 100.0];
    for a in 0..3 {
        h[OFF_SCALE + 8 * a..OFF_SCALE + 8 * a + 8].copy_from_slice(&scale[a].to_le_bytes());
        h[OFF_OFFSET + 8 * a..OFF_OFFSET + 8 * a + 8].copy_from_slice(&off[a].to_le_bytes());
    }
    if minor >= 4 {
        h[OFF_COUNT_14..OFF_COUNT_14 + 8].copy_from_slice(&(n as u64).to_le_bytes());
    }
    let mut records = vec![0u8; n * record_length as usize];
    for (i, r) in records.chunks_exact_mut(record_length as usize).enumerate() {
        for (j, b) in r.iter_mut().enumerate() {
            *b = (i * 31 + j * 7) as u8;
        }
        for a in 0..3 {
            let v = (i as i32 * 1000 + a as i32 * 17) * if i % 2 == 0 { 1 } else { -1 };
            r[4 * a..4 * a + 4].copy_from_slice(&v.to_le_bytes());
        }
        r[14] = 1 + (i % 3) as u8; // return number 1..3
    }
    let mut out = h;
    out.extend_from_slice(&vlrs);
    match laz_vlr {
        None => out.extend_from_slice(&records),
        Some(vlr) => {
            let mut cursor = std::io::Cursor::new(out);
            std::io::Seek::seek(&mut cursor, std::io::SeekFrom::End(0)).unwrap();
            laz::compress_buffer(&mut cursor, &records, vlr).unwrap();
            out = cursor.into_inner();
        }
    }
    if minor >= 4 {
        let start = out.len() as u64;
        out[OFF_EVLR_START..OFF_EVLR_START + 8].copy_from_slice(&start.to_le_bytes());
        out[OFF_EVLR_COUNT..OFF_EVLR_COUNT + 4].copy_from_slice(&1u32.to_le_bytes());
        let mut evlr = vec![0u8; 60];
        evlr[2..10].copy_from_slice(b"evlrtest");
        evlr[20..28].copy_from_slice(&5u64.to_le_bytes());
        evlr.extend_from_slice(b"tail!");
        out.extend_from_slice(&evlr);
    }
    out
}

fn push_vlr(out: &mut Vec<u8>, user: &[u8], record_id: u16, payload: &[u8]) {
    let mut v = vec![0u8; VLR_HEADER_SIZE];
    v[2..2 + user.len()].copy_from_slice(user);
    v[18..20].copy_from_slice(&record_id.to_le_bytes());
    v[20..22].copy_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(&v);
    out.extend_from_slice(payload);
}

fn all_cases() -> Vec<(u8, u8)> {
    let mut cases = Vec::new();
    for minor in [2u8, 3, 4] {
        let max = match minor {
            2 => 3,
            3 => 5,
            _ => 10,
        };
        for format in 0..=max {
            cases.push((minor, format));
        }
    }
    cases
}

#[test]
fn every_format_round_trips_bit_exact() {
    for (minor, format) in all_cases() {
        for extra in [0u16, 3] {
            let data = make_las(minor, format, extra, 50, false);
            let cloud = read_las(&data, &ReadLimits::default()).unwrap();
            assert_eq!(cloud.len(), 50);
            assert_eq!(cloud.header.extra_bytes(), extra);
            let (out, report) = write_las(&cloud).unwrap();
            assert_eq!(report, QuantisationReport::default());
            assert!(out == data, "1.{minor} format {format} extra {extra}");
        }
    }
}

#[test]
fn laz_round_trips_points_and_header() {
    for (minor, format) in all_cases() {
        let data = make_las(minor, format, 2, 300, true);
        let cloud = read_las(&data, &ReadLimits::default()).unwrap();
        assert!(cloud.is_compressed());
        let plain = read_las(
            &make_las(minor, format, 2, 300, false),
            &ReadLimits::default(),
        )
        .unwrap();
        assert_eq!(cloud.records, plain.records, "1.{minor} format {format}");
        assert_eq!(cloud.positions, plain.positions);
        let (out, _) = write_las(&cloud).unwrap();
        let back = read_las(&out, &ReadLimits::default()).unwrap();
        assert_eq!(back.records, cloud.records);
        assert_eq!(back.tail, cloud.tail);
        // The header is unchanged but for where the EVLRs now start.
        let mut expected = cloud.prefix.clone();
        let mut got = back.prefix.clone();
        if minor >= 4 {
            expected[OFF_EVLR_START..OFF_EVLR_START + 8].fill(0);
            got[OFF_EVLR_START..OFF_EVLR_START + 8].fill(0);
        }
        assert!(expected == got);
    }
}

#[test]
fn moves_are_quantised_and_bounds_follow() {
    let data = make_las(4, 6, 0, 10, false);
    let mut cloud = read_las(&data, &ReadLimits::default()).unwrap();
    let before = cloud.positions.clone();
    cloud.positions[0][0] += 0.0004; // under half of the 1 mm scale: stays
    cloud.positions[1][0] += 0.0026; // rounds to +3 mm
    cloud.positions[2][2] -= 10.0; // new minimum z
    let (out, report) = write_las(&cloud).unwrap();
    assert_eq!(
        report,
        QuantisationReport {
            moved: 2,
            unmovable: 1
        }
    );
    let back = read_las(&out, &ReadLimits::default()).unwrap();
    assert_eq!(back.positions[0], before[0]);
    assert!((back.positions[1][0] - before[1][0] - 0.003).abs() < 1e-6);
    // Millimetre precision at georeferenced magnitude (4e6 m).
    assert!((back.positions[1][1] - before[1][1]).abs() == 0.0);
    let min_z = f64_at(&out, OFF_BOUNDS + 40);
    let lowest = back.positions.iter().map(|p| p[2]).fold(f64::MAX, f64::min);
    assert_eq!(min_z, lowest);
    // Everything but X/Y/Z and the bounds is as it was.
    for i in 0..10 {
        assert_eq!(back.record(i)[12..], cloud.record(i)[12..]);
    }
    assert_eq!(back.prefix[..OFF_BOUNDS], cloud.prefix[..OFF_BOUNDS]);
    assert_eq!(
        back.prefix[OFF_BOUNDS + 48..],
        cloud.prefix[OFF_BOUNDS + 48..]
    );
}

#[test]
fn out_of_range_coordinates_are_an_error() {
    let mut cloud = read_las(&make_las(2, 1, 0, 4, false), &ReadLimits::default()).unwrap();
    cloud.positions[3][0] = 1e12;
    assert!(matches!(
        write_las(&cloud),
        Err(LasError::CoordinateOutOfRange {
            index: 3,
            axis: 'x',
            ..
        })
    ));
}

#[test]
fn classification_and_removal() {
    for (minor, format) in [(2u8, 1u8), (4, 6)] {
        let mut cloud = read_las(
            &make_las(minor, format, 0, 9, false),
            &ReadLimits::default(),
        )
        .unwrap();
        let flags = cloud.record(0)[15] & 0xe0;
        cloud.set_classification(0, 7).unwrap();
        assert_eq!(cloud.classification(0), 7);
        if format < 6 {
            assert_eq!(cloud.record(0)[15] & 0xe0, flags, "flag bits kept");
            assert!(cloud.set_classification(0, 40).is_err());
        } else {
            cloud.set_classification(0, 135).unwrap();
        }
        let keep: Vec<bool> = (0..9).map(|i| i % 3 != 0).collect();
        let kept_positions: Vec<_> = (0..9)
            .filter(|i| i % 3 != 0)
            .map(|i| cloud.positions[i])
            .collect();
        cloud.retain(&keep);
        let (out, _) = write_las(&cloud).unwrap();
        let back = read_las(&out, &ReadLimits::default()).unwrap();
        assert_eq!(back.positions, kept_positions);
        assert_eq!(back.header.point_count, 6);
        // Return numbers were 1,2,3 repeating; points 0,3,6 (return 1) went.
        if minor >= 4 {
            assert_eq!(u64_at(&out, OFF_BY_RETURN_14), 0);
            assert_eq!(u64_at(&out, OFF_BY_RETURN_14 + 8), 3);
        } else {
            assert_eq!(u32_at(&out, OFF_LEGACY_COUNT), 6);
            assert_eq!(u32_at(&out, OFF_LEGACY_BY_RETURN), 0);
            assert_eq!(u32_at(&out, OFF_LEGACY_BY_RETURN + 4), 3);
        }
    }
}

#[test]
fn bad_headers_are_typed_errors() {
    let limits = ReadLimits::default();
    let good = make_las(4, 7, 0, 20, false);
    assert!(matches!(read_las(b"ply\n", &limits), Err(LasError::NotLas)));
    assert!(matches!(
        read_las(&good[..200], &limits),
        Err(LasError::Header(_))
    ));
    assert!(matches!(
        read_las(&good[..good.len() - 100], &limits),
        Err(LasError::DeclaredSizeExceedsBody { .. })
    ));
    let mut many = good.clone();
    many[OFF_COUNT_14..OFF_COUNT_14 + 8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(
        read_las(&many, &limits),
        Err(LasError::TooManyPoints { .. })
    ));
    let mut vlrs = good.clone();
    vlrs[OFF_VLR_COUNT..OFF_VLR_COUNT + 4].copy_from_slice(&1000u32.to_le_bytes());
    assert!(matches!(
        read_las(&vlrs, &limits),
        Err(LasError::Vlr { .. })
    ));
    let small = ReadLimits {
        max_points: 10,
        ..limits
    };
    assert!(matches!(
        read_las(&good, &small),
        Err(LasError::TooManyPoints { .. })
    ));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    /// Any corruption of a LAS or LAZ file is an error or a cloud, never a panic,
    /// and whatever reads writes.
    #[test]
    fn corrupted_files_never_panic(compressed in any::<bool>(), edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8), cut in any::<prop::sample::Index>()) {
        let mut data = make_las(4, 3, 1, 40, compressed);
        for (at, byte) in edits {
            let i = at.index(data.len());
            data[i] = byte;
        }
        let keep = data.len() - cut.index(data.len() / 4 + 1);
        data.truncate(keep);
        let limits = ReadLimits { max_points: 100_000, ..ReadLimits::default() };
        if let Ok(cloud) = read_las(&data, &limits) {
            let _ = write_las(&cloud);
        }
    }
}

#[test]
fn las_and_laz_convert_into_each_other() {
    for (minor, format) in [(2u8, 3u8), (4, 6), (4, 8)] {
        let plain = read_las(
            &make_las(minor, format, 2, 500, false),
            &ReadLimits::default(),
        )
        .unwrap();
        let laz = plain.with_compression(true).unwrap();
        let (bytes, _) = write_las(&laz).unwrap();
        let back = read_las(&bytes, &ReadLimits::default()).unwrap();
        assert!(back.is_compressed());
        assert_eq!(back.records, plain.records);
        assert_eq!(back.tail, plain.tail, "EVLRs follow");
        let again = back.with_compression(false).unwrap();
        let (bytes, _) = write_las(&again).unwrap();
        assert!(
            bytes == make_las(minor, format, 2, 500, false),
            "1.{minor} format {format}"
        );
    }
}

#[test]
fn removing_points_moves_the_evlr_offset() {
    let data = make_las(4, 7, 0, 30, false);
    let mut cloud = read_las(&data, &ReadLimits::default()).unwrap();
    let keep: Vec<bool> = (0..30).map(|i| i < 20).collect();
    cloud.retain(&keep);
    let (out, _) = write_las(&cloud).unwrap();
    let back = read_las(&out, &ReadLimits::default()).unwrap();
    let start = u64_at(&out, OFF_EVLR_START) as usize;
    assert_eq!(&out[start + 2..start + 10], b"evlrtest");
    assert_eq!(back.tail, cloud.tail);
}

#[test]
fn an_extra_float_is_appended_and_described() {
    for (minor, format, compressed) in
        [(2u8, 1u8, false), (4, 7, false), (4, 6, true), (4, 8, true)]
    {
        let data = make_las(minor, format, 2, 40, compressed);
        let mut cloud = read_las(&data, &ReadLimits::default()).unwrap();
        let before = cloud.clone();
        let values: Vec<f32> = (0..40).map(|i| i as f32 * 0.5).collect();
        cloud
            .push_extra_f32("displacement", "length of the filter's move", &values)
            .unwrap();
        let (out, _) = write_las(&cloud).unwrap();
        let back = read_las(&out, &ReadLimits::default()).unwrap();
        assert_eq!(back.header.extra_bytes(), 6);
        assert_eq!(back.positions, before.positions);
        for i in 0..40 {
            let r = back.record(i);
            assert_eq!(r[..r.len() - 4], *before.record(i));
            assert_eq!(r[r.len() - 4..], values[i].to_le_bytes());
        }
        assert_eq!(back.tail, before.tail);
        // A second field extends the same VLR.
        let mut twice = back.clone();
        twice.push_extra_f32("other", "", &values).unwrap();
        let (out2, _) = write_las(&twice).unwrap();
        let again = read_las(&out2, &ReadLimits::default()).unwrap();
        assert_eq!(again.header.vlr_count, back.header.vlr_count);
        assert_eq!(again.header.extra_bytes(), 10);
    }
}

/// A small LAZ whose layered chunk claims a 4 GB layer (found by fuzzing):
/// refused before laz-rs sizes a buffer by it.
#[test]
fn declared_layer_sizes_are_bounded_by_the_chunk() {
    let mut data = make_las(4, 6, 0, 100, true);
    let start = u32_at(&data, OFF_POINT_DATA) as usize;
    let sizes = start + 8 + 30 + 4;
    data[sizes + 20..sizes + 24].copy_from_slice(&4_000_000_000u32.to_le_bytes());
    assert!(
        matches!(read_las(&data, &ReadLimits::default()), Err(LasError::Laz(m)) if m.contains("layers"))
    );
    // The same with the chunk table emptied.
    let table = i64::from_le_bytes(data[start..start + 8].try_into().unwrap()) as usize;
    data[table + 4..table + 8].fill(0);
    assert!(read_las(&data, &ReadLimits::default()).is_err());
}
