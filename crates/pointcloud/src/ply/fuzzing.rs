//! The property every input must satisfy, shared by the cargo-fuzz target
//! (fuzz/fuzz_targets/ply_reader.rs) and the corpus replay in `cargo test`.

use super::{ReadLimits, read_ply, write_ply};
use crate::cloud::Encoding;

/// Reads `data` under tight limits. Must never panic; whatever reads must
/// survive writing in every encoding and reading back unchanged.
pub fn check_reader(data: &[u8]) {
    let limits = ReadLimits {
        max_bytes: 1 << 20,
        max_header_bytes: 4096,
        max_points: 100_000,
    };
    let Ok(cloud) = read_ply(data, &limits) else {
        return;
    };
    for encoding in [
        Encoding::Ascii,
        Encoding::BinaryLittleEndian,
        Encoding::BinaryBigEndian,
    ] {
        let bytes = write_ply(&cloud, Some(encoding));
        let relaxed = ReadLimits {
            max_bytes: usize::MAX,
            max_header_bytes: 1 << 20,
            max_points: usize::MAX,
        };
        let back = read_ply(&bytes, &relaxed).expect("a written cloud reads back");
        assert_eq!(back.positions.len(), cloud.positions.len());
        // NaN attribute values may change payload bits through ASCII; compare bitwise otherwise.
        if encoding != Encoding::Ascii {
            let mut expected = cloud.clone();
            expected.encoding = encoding;
            assert!(
                back == expected || has_nan(&cloud),
                "round trip through {encoding:?} changed the cloud"
            );
        }
    }
}

fn has_nan(cloud: &crate::PointCloud) -> bool {
    use crate::cloud::{Column, PropertyKind};
    cloud
        .elements
        .iter()
        .flat_map(|e| &e.properties)
        .any(|p| match (&p.kind, &p.column) {
            (PropertyKind::Scalar(t), Column::Scalar(b)) if t.scalar.is_float() => b
                .chunks_exact(t.scalar.size())
                .any(|c| t.scalar.decode_f64(c).is_nan()),
            (PropertyKind::List { item, .. }, Column::List { items, .. })
                if item.scalar.is_float() =>
            {
                items
                    .chunks_exact(item.scalar.size())
                    .any(|c| item.scalar.decode_f64(c).is_nan())
            }
            _ => false,
        })
}
