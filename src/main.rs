//! `hybridpf`: the point-cloud denoising service and its command-line tools.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use hybridpf::{commands, server};

/// Inference frees and reallocates multi-megabyte buffers every layer; glibc
/// returns them to the kernel and faults them back in each time.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "hybridpf",
    version,
    about = "Point-cloud denoising with the HybridPF network"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the service: HTTP and gRPC over one batched executor.
    Serve(server::ServeArgs),
    /// Filter a PLY file: decode → patch → infer → stitch → encode.
    Filter(commands::filter::FilterArgs),
    /// Chamfer distance (and P2M with --mesh) of a filtered cloud, ×10⁴.
    Eval(commands::eval::EvalArgs),
    /// Sample a point cloud from a mesh surface (OFF, PLY or OBJ).
    Sample(commands::sample::SampleArgs),
    /// Add synthetic noise to a cloud (σ = level × bounding-sphere radius).
    Noise(commands::noise::NoiseArgs),
    /// Describe the embedded (or a given) model and the presets.
    Info(commands::info::InfoArgs),
    /// Draw a cloud (or a cloud and its filtered version, coloured by displacement) to PNG.
    Render(commands::render::RenderArgs),
    /// Probe a running service's /readyz (exit 0 on 200), e.g. as a container HEALTHCHECK.
    Health(commands::health::HealthArgs),
}

fn main() -> ExitCode {
    hybridpf_engine::allocator::keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => server::run(args),
        Command::Filter(args) => commands::filter::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Sample(args) => commands::sample::run(args),
        Command::Noise(args) => commands::noise::run(args),
        Command::Info(args) => commands::info::run(args),
        Command::Health(args) => commands::health::run(args),
        Command::Render(args) => commands::render::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
