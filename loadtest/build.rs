//! The client side of proto/hybridpf/v1/denoise.proto (the project's own
//! contract), with the protoc that protoc-bin-vendored ships.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY: build scripts are single-threaded; prost-build reads PROTOC.
    unsafe { std::env::set_var("PROTOC", protoc) };
    tonic_prost_build::configure()
        .build_server(false)
        .compile_protos(&["../proto/hybridpf/v1/denoise.proto"], &["../proto"])?;
    println!("cargo:rerun-if-changed=../proto/hybridpf/v1/denoise.proto");
    Ok(())
}
