//! Replays the committed gRPC message fuzz corpus (fuzz/corpus/grpc_cloud)
//! through the properties the fuzz target checks.

use hybridpf_proto::fuzzing::check_message;

#[test]
fn grpc_cloud_corpus_replays_cleanly() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/grpc_cloud");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).expect("fuzz corpus is committed") {
        check_message(&std::fs::read(entry.unwrap().path()).unwrap());
        n += 1;
    }
    assert!(n >= 6, "grpc_cloud: {n} inputs");
}
