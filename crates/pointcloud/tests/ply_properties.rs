//! Property tests of the PLY codec and the replay of the committed fuzz corpus.

use hybridpf_pointcloud::PointCloud;
use hybridpf_pointcloud::cloud::{Column, Element, Encoding, Property, PropertyKind};
use hybridpf_pointcloud::ply::fuzzing::check_reader;
use hybridpf_pointcloud::ply::{ReadLimits, ScalarType, Spelling, TypeName, read_ply, write_ply};
use proptest::prelude::*;

const SCALARS: [ScalarType; 8] = [
    ScalarType::I8,
    ScalarType::U8,
    ScalarType::I16,
    ScalarType::U16,
    ScalarType::I32,
    ScalarType::U32,
    ScalarType::F32,
    ScalarType::F64,
];

fn type_name() -> impl Strategy<Value = TypeName> {
    (0..8usize, any::<bool>()).prop_map(|(i, sized)| {
        TypeName::new(
            SCALARS[i],
            if sized {
                Spelling::Sized
            } else {
                Spelling::Classic
            },
        )
    })
}

/// A value of `t` as little-endian bytes; floats finite so ASCII round-trips bit for bit.
fn encode(t: ScalarType, raw: u64, out: &mut Vec<u8>) {
    match t {
        ScalarType::F32 => out.extend_from_slice(&((raw as i32) as f32 / 1024.0).to_le_bytes()),
        ScalarType::F64 => out.extend_from_slice(&(f64::from_bits(raw >> 2) % 1e12).to_le_bytes()),
        _ => out.extend_from_slice(&raw.to_le_bytes()[..t.size()]),
    }
}

#[derive(Debug, Clone)]
struct Spec {
    rows: usize,
    position_type: TypeName,
    props: Vec<(TypeName, Option<TypeName>)>, // (item type, list count type)
    seed: Vec<u64>,
    faces: usize,
    encoding: usize,
}

fn spec() -> impl Strategy<Value = Spec> {
    (
        1..40usize,
        type_name().prop_filter("float positions", |t| t.scalar.is_float()),
        prop::collection::vec(
            (
                type_name(),
                prop::option::of(type_name().prop_filter("int", |t| !t.scalar.is_float())),
            ),
            0..5,
        ),
        prop::collection::vec(any::<u64>(), 64),
        0..5usize,
        0..3usize,
    )
        .prop_map(|(rows, position_type, props, seed, faces, encoding)| Spec {
            rows,
            position_type,
            props,
            seed,
            faces,
            encoding,
        })
}

fn build(spec: &Spec) -> PointCloud {
    let mut k = 0usize;
    let mut next = || {
        k += 1;
        spec.seed[k % spec.seed.len()].wrapping_mul(k as u64 * 0x9E37_79B9_7F4A_7C15 + 1)
    };
    let positions: Vec<[f64; 3]> = (0..spec.rows)
        .map(|_| [0, 1, 2].map(|_| ((next() % 2_000_000) as f64 - 1e6) / 64.0))
        .collect();
    let mut cloud = PointCloud::from_positions_typed(positions, spec.position_type);
    cloud.encoding = [
        Encoding::Ascii,
        Encoding::BinaryLittleEndian,
        Encoding::BinaryBigEndian,
    ][spec.encoding];
    let column = |n: usize,
                  item: TypeName,
                  count: Option<TypeName>,
                  next: &mut dyn FnMut() -> u64| match count {
        None => {
            let mut bytes = Vec::new();
            for _ in 0..n {
                encode(item.scalar, next(), &mut bytes);
            }
            (PropertyKind::Scalar(item), Column::Scalar(bytes))
        }
        Some(count) => {
            let (mut lengths, mut items) = (Vec::new(), Vec::new());
            for _ in 0..n {
                let len = (next() % 5) as u32;
                lengths.push(len);
                for _ in 0..len {
                    encode(item.scalar, next(), &mut items);
                }
            }
            (
                PropertyKind::List { count, item },
                Column::List { lengths, items },
            )
        }
    };
    for (i, (item, count)) in spec.props.iter().enumerate() {
        let (kind, column) = column(spec.rows, *item, *count, &mut next);
        cloud.elements[0].properties.push(Property {
            name: format!("p{i}"),
            kind,
            column,
        });
    }
    if spec.faces > 0 {
        let u8t = TypeName::new(ScalarType::U8, Spelling::Classic);
        let i32t = TypeName::new(ScalarType::I32, Spelling::Classic);
        let (kind, column) = column(spec.faces, i32t, Some(u8t), &mut next);
        cloud.elements.push(Element {
            name: "face".into(),
            count: spec.faces,
            properties: vec![Property {
                name: "vertex_indices".into(),
                kind,
                column,
            }],
        });
    }
    cloud
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn written_clouds_read_back_identically(spec in spec()) {
        let cloud = build(&spec);
        let bytes = write_ply(&cloud, None);
        let back = read_ply(&bytes, &ReadLimits::default()).unwrap();
        prop_assert_eq!(&back, &cloud);
        for enc in [Encoding::Ascii, Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian] {
            let mut other = read_ply(&write_ply(&cloud, Some(enc)), &ReadLimits::default()).unwrap();
            other.encoding = cloud.encoding;
            prop_assert_eq!(&other, &cloud);
        }
    }

    #[test]
    fn truncated_or_corrupted_files_never_panic(spec in spec(), cut in any::<prop::sample::Index>(), flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8)) {
        let bytes = write_ply(&build(&spec), None);
        check_reader(&bytes[..cut.index(bytes.len() + 1)]);
        let mut corrupted = bytes.clone();
        for (at, value) in flips {
            let i = at.index(corrupted.len());
            corrupted[i] = value;
        }
        check_reader(&corrupted);
    }

    #[test]
    fn arbitrary_bodies_after_a_valid_header_never_panic(body in prop::collection::vec(any::<u8>(), 0..400), enc in 0..3usize) {
        let header = format!(
            "ply\nformat {} 1.0\nelement vertex 3\nproperty float x\nproperty double y\nproperty short z\nproperty list uchar int l\nelement face 2\nproperty list int uint vertex_indices\nend_header\n",
            ["ascii", "binary_little_endian", "binary_big_endian"][enc]
        );
        let mut data = header.into_bytes();
        data.extend(body);
        check_reader(&data);
    }
}

#[test]
fn fuzz_corpus_replays_cleanly() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/ply_reader");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).expect("fuzz corpus is committed") {
        check_reader(&std::fs::read(entry.unwrap().path()).unwrap());
        n += 1;
    }
    assert!(n >= 10);
}
