//! PLY codec behaviour: flavours, fidelity, limits and typed errors.

use hybridpf_pointcloud::cloud::{Column, Encoding, LineEnding, MetaKind, PropertyKind};
use hybridpf_pointcloud::ply::{PlyError, ReadLimits, ScalarType, read_ply, write_ply};

fn read(data: &[u8]) -> Result<hybridpf_pointcloud::PointCloud, PlyError> {
    read_ply(data, &ReadLimits::default())
}

const ASCII_WITH_FACE: &str = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nobj_info between\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 255\n1 0 0 128\n0 1.5 -2e-3 0\n3 0 1 2\n";

#[test]
fn reads_ascii_with_faces_comments_and_obj_info() {
    let c = read(ASCII_WITH_FACE.as_bytes()).unwrap();
    assert_eq!(c.encoding, Encoding::Ascii);
    assert_eq!(
        c.positions,
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.5, -2e-3f32 as f64]
        ]
    );
    assert_eq!(
        c.vertex().property("red").unwrap().scalar_f64(1),
        Some(128.0)
    );
    let faces: Vec<_> = c.elements[1].list_rows("vertex_indices").unwrap().collect();
    assert_eq!(faces, vec![vec![0.0, 1.0, 2.0]]);
    assert_eq!(c.meta.len(), 2);
    assert_eq!(c.meta[0].kind, MetaKind::Comment);
    assert_eq!(c.meta[0].text, "made by hand");
    assert_eq!(c.meta[1].kind, MetaKind::ObjInfo);
    assert_eq!(c.meta[1].after_structural_lines, 5);
}

#[test]
fn ascii_round_trip_is_byte_exact_for_canonical_text() {
    let c = read(ASCII_WITH_FACE.as_bytes()).unwrap();
    let out = write_ply(&c, None);
    // Floats print in shortest form: -2e-3 becomes -0.002, everything else is identical.
    let expected = ASCII_WITH_FACE
        .replace("-2e-3", "-0.002")
        .replace("1.5", "1.5");
    assert_eq!(String::from_utf8(out).unwrap(), expected);
}

#[test]
fn every_encoding_round_trips_every_value() {
    let c = read(ASCII_WITH_FACE.as_bytes()).unwrap();
    for enc in [
        Encoding::Ascii,
        Encoding::BinaryLittleEndian,
        Encoding::BinaryBigEndian,
    ] {
        let bytes = write_ply(&c, Some(enc));
        let back = read(&bytes).unwrap();
        assert_eq!(back.encoding, enc);
        let mut expected = c.clone();
        expected.encoding = enc;
        assert_eq!(back, expected, "{enc:?}");
        // Writing again in the same encoding reproduces the bytes.
        assert_eq!(write_ply(&back, None), bytes);
    }
}

#[test]
fn big_endian_values_decode() {
    let mut data = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty double x\nproperty float32 y\nproperty int16 z\nproperty ushort w\nend_header\n".to_vec();
    data.extend_from_slice(&1.25f64.to_be_bytes());
    data.extend_from_slice(&(-2.5f32).to_be_bytes());
    data.extend_from_slice(&(-300i16).to_be_bytes());
    data.extend_from_slice(&(65000u16).to_be_bytes());
    let c = read(&data).unwrap();
    assert_eq!(c.positions, vec![[1.25, -2.5, -300.0]]);
    assert_eq!(
        c.vertex().property("w").unwrap().scalar_f64(0),
        Some(65000.0)
    );
    assert_eq!(write_ply(&c, None), data);
}

#[test]
fn crlf_header_is_read_and_kept() {
    let text = ASCII_WITH_FACE.replace('\n', "\r\n");
    let c = read(text.as_bytes()).unwrap();
    assert_eq!(c.line_ending, LineEnding::CrLf);
    let out = String::from_utf8(write_ply(&c, None)).unwrap();
    assert_eq!(out, text.replace("-2e-3", "-0.002"));
}

#[test]
fn property_order_and_spelling_are_kept() {
    let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty uint8 r\nproperty float64 z\nproperty float32 y\nproperty float x\nend_header\n7 3 2 1\n";
    let c = read(text.as_bytes()).unwrap();
    assert_eq!(c.positions, vec![[1.0, 2.0, 3.0]]);
    let names: Vec<_> = c
        .vertex()
        .properties
        .iter()
        .map(|p| p.name.as_str())
        .collect();
    assert_eq!(names, ["r", "z", "y", "x"]);
    assert_eq!(String::from_utf8(write_ply(&c, None)).unwrap(), text);
}

fn header_only(decl: &str) -> Vec<u8> {
    format!("ply\nformat binary_little_endian 1.0\n{decl}end_header\n").into_bytes()
}

#[test]
fn huge_declared_counts_are_refused_before_allocation() {
    let mut data = header_only(
        "element vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\n",
    );
    data.extend_from_slice(&[0u8; 40]);
    let limits = ReadLimits {
        max_points: usize::MAX,
        ..ReadLimits::default()
    };
    let err = read_ply(&data, &limits).unwrap_err();
    assert!(
        matches!(
            err,
            PlyError::DeclaredSizeExceedsBody {
                needed: 48_000_000_000,
                ..
            }
        ),
        "{err}"
    );
    // And the point limit speaks first when it is lower.
    let err = read(&data).unwrap_err();
    assert!(
        matches!(
            err,
            PlyError::TooManyPoints {
                count: 4_000_000_000,
                ..
            }
        ),
        "{err}"
    );
    // Another element's count is checked the same way.
    let mut data = header_only(
        "element vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 999999999999\nproperty list uchar int vertex_indices\n",
    );
    data.extend_from_slice(&[0u8; 12]);
    assert!(matches!(
        read(&data).unwrap_err(),
        PlyError::DeclaredSizeExceedsBody { .. }
    ));
}

#[test]
fn truncated_bodies_say_where() {
    let mut data = header_only(
        "element vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty list uchar int idx\n",
    );
    let body_start = data.len();
    for v in [0.0f32, 1.0, 2.0] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    data.push(200); // a list of 200 ints that is not there
    data.extend_from_slice(&[0u8; 13]);
    let err = read(&data).unwrap_err();
    match err {
        PlyError::Truncated {
            element,
            row,
            property,
            ..
        } => {
            assert_eq!(
                (element.as_str(), row, property.as_str()),
                ("vertex", 0, "idx")
            );
        }
        other => panic!("{other}"),
    }
    let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4      5\n";
    let err = read(text.as_bytes()).unwrap_err();
    assert!(matches!(err, PlyError::Truncated { row: 1, .. }), "{err}");
    assert!(body_start > 0);
}

#[test]
fn bad_values_are_typed_errors_with_offsets() {
    let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n1 2 3 300\n";
    match read(text.as_bytes()).unwrap_err() {
        PlyError::Value {
            property, offset, ..
        } => {
            assert_eq!(property, "red");
            assert_eq!(&text[offset..offset + 3], "300");
        }
        other => panic!("{other}"),
    }
    let nan = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n1 nan 3\n";
    assert!(matches!(
        read(nan.as_bytes()).unwrap_err(),
        PlyError::NonFinite {
            index: 1,
            axis: 'y',
            ..
        }
    ));
    let inf = nan.replace("nan", "inf");
    assert!(matches!(
        read(inf.as_bytes()).unwrap_err(),
        PlyError::NonFinite { .. }
    ));
}

#[test]
fn header_errors_name_their_line() {
    let cases: &[(&str, fn(&PlyError) -> bool)] = &[
        ("plyx\n", |e| matches!(e, PlyError::NotPly)),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
            |e| matches!(e, PlyError::UnterminatedHeader { .. }),
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty flot x\nend_header\n",
            |e| matches!(e, PlyError::Header { line: 4, .. }),
        ),
        ("ply\nformat utf8 1.0\nend_header\n", |e| {
            matches!(e, PlyError::Header { line: 2, .. })
        }),
        (
            "ply\nformat ascii 1.0\nelement vertex -1\nend_header\n",
            |e| matches!(e, PlyError::Header { line: 3, .. }),
        ),
        (
            "ply\nformat ascii 1.0\nproperty float x\nend_header\n",
            |e| matches!(e, PlyError::Header { line: 3, .. }),
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n",
            |e| matches!(e, PlyError::Header { line: 5, .. }),
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n",
            |e| matches!(e, PlyError::Header { line: 4, .. }),
        ),
        ("ply\nformat ascii 1.0\nbogus\nend_header\n", |e| {
            matches!(e, PlyError::Header { line: 3, .. })
        }),
        ("ply\nelement vertex 1\nend_header\n", |e| {
            matches!(e, PlyError::Header { line: 3, .. })
        }),
        ("ply\nformat ascii 1.0\nelement face 1\nend_header\n", |e| {
            matches!(e, PlyError::NoVertexElement)
        }),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            |e| matches!(e, PlyError::MissingPosition('z')),
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
            |e| matches!(e, PlyError::EmptyCloud),
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3 4\n",
            |e| matches!(e, PlyError::TrailingData { .. }),
        ),
    ];
    for (text, check) in cases {
        let err = read(text.as_bytes()).unwrap_err();
        assert!(check(&err), "{text:?} gave {err}");
    }
}

#[test]
fn size_limits_apply() {
    let limits = ReadLimits {
        max_bytes: 10,
        ..ReadLimits::default()
    };
    assert!(matches!(
        read_ply(ASCII_WITH_FACE.as_bytes(), &limits),
        Err(PlyError::TooLarge { .. })
    ));
    let mut big_header = b"ply\nformat ascii 1.0\n".to_vec();
    for _ in 0..10_000 {
        big_header.extend_from_slice(b"comment padding padding padding\n");
    }
    let limits = ReadLimits {
        max_header_bytes: 4096,
        ..ReadLimits::default()
    };
    assert!(matches!(
        read_ply(&big_header, &limits),
        Err(PlyError::HeaderTooLarge { limit: 4096 })
    ));
    let limits = ReadLimits {
        max_points: 2,
        ..ReadLimits::default()
    };
    assert!(matches!(
        read_ply(ASCII_WITH_FACE.as_bytes(), &limits),
        Err(PlyError::TooManyPoints { .. })
    ));
}

#[test]
fn position_columns_hold_no_copy() {
    let c = read(ASCII_WITH_FACE.as_bytes()).unwrap();
    let kinds: Vec<_> = c
        .vertex()
        .properties
        .iter()
        .map(|p| (&p.column, p.kind))
        .collect();
    assert!(
        matches!(kinds[0], (Column::Position(0), PropertyKind::Scalar(t)) if t.scalar == ScalarType::F32)
    );
    assert_eq!(c.attributes().count(), 1);
}
