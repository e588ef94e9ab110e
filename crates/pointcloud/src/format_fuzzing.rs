//! The properties every LAS/LAZ and PCD input must satisfy, shared by the
//! cargo-fuzz targets (fuzz/fuzz_targets/{las,pcd}_reader.rs) and the corpus
//! replay in `cargo test`.

use crate::las::{read_las, write_las};
use crate::pcd::{PcdData, read_pcd, write_pcd};
use crate::ply::ReadLimits;

fn limits() -> ReadLimits {
    ReadLimits {
        max_bytes: 1 << 20,
        max_header_bytes: 4096,
        max_points: 100_000,
    }
}

/// Never panics; whatever reads writes, and what it writes reads back with
/// the same points and records.
pub fn check_las(data: &[u8]) {
    let Ok(cloud) = read_las(data, &limits()) else {
        return;
    };
    let (bytes, report) = match write_las(&cloud) {
        Ok(written) => written,
        // laz-rs's compressor may refuse (or, with overflow checks, panic on)
        // record values only a corrupt stream decodes to; it fails cleanly.
        Err(crate::las::LasError::Laz(_)) if cloud.is_compressed() => return,
        Err(e) => panic!("a LAS that read does not write: {e}"),
    };
    assert_eq!(report.moved, 0);
    if !cloud.is_compressed() {
        assert!(bytes == data, "an unmoved LAS comes back byte for byte");
    }
    let relaxed = ReadLimits {
        max_bytes: usize::MAX,
        ..limits()
    };
    let back = read_las(&bytes, &relaxed).expect("a written LAS reads back");
    assert_eq!(back.len(), cloud.len());
    for i in 0..cloud.len() {
        assert_eq!(back.record(i), cloud.record(i));
    }
    // Any moved point must stay representable or fail cleanly.
    let mut moved = cloud.clone();
    if let Some(p) = moved.positions.first_mut() {
        p[0] += 1.0;
    }
    let _ = write_las(&moved);
}

/// Never panics; whatever reads writes and reads back with the same points
/// (byte for byte where the body is not compressed).
pub fn check_pcd(data: &[u8]) {
    let Ok(cloud) = read_pcd(data, &limits()) else {
        return;
    };
    let bytes = write_pcd(&cloud);
    if cloud.data != PcdData::BinaryCompressed {
        assert!(bytes == data, "an unmoved PCD comes back byte for byte");
    }
    let relaxed = ReadLimits {
        max_bytes: usize::MAX,
        max_header_bytes: 1 << 20,
        ..limits()
    };
    let back = read_pcd(&bytes, &relaxed).expect("a written PCD reads back");
    assert_eq!(back.position_rows, cloud.position_rows);
    for (a, b) in back.positions.iter().zip(&cloud.positions) {
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
    }
}
