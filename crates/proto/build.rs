//! Generates the gRPC code (messages, server and client) from
//! proto/hybridpf/v1/denoise.proto with the protoc that the
//! protoc-bin-vendored crate ships (no system protoc needed).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY: build scripts are single-threaded; prost-build reads PROTOC.
    unsafe { std::env::set_var("PROTOC", protoc) };
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("hybridpf_descriptor.bin"))
        .compile_protos(&["../../proto/hybridpf/v1/denoise.proto"], &["../../proto"])?;
    println!("cargo:rerun-if-changed=../../proto/hybridpf/v1/denoise.proto");
    Ok(())
}
