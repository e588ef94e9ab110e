//! Replays the committed LAS/LAZ and PCD fuzz corpora (fuzz/corpus/{las,pcd}_reader)
//! through the properties the fuzz targets check.

use hybridpf_pointcloud::format_fuzzing::{check_las, check_pcd};

fn replay(name: &str, check: fn(&[u8])) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(name);
    let mut n = 0;
    for entry in std::fs::read_dir(dir).expect("fuzz corpus is committed") {
        check(&std::fs::read(entry.unwrap().path()).unwrap());
        n += 1;
    }
    assert!(n >= 6, "{name}: {n} inputs");
}

#[test]
fn las_corpus_replays_cleanly() {
    replay("las_reader", check_las);
}

#[test]
fn pcd_corpus_replays_cleanly() {
    replay("pcd_reader", check_pcd);
}
