//! `hybridpf-loadtest`: load on a running hybridpf service over HTTP and gRPC
//! (the project's own proto), checking every accepted answer.
//!
//! Scenarios: `steady` (fixed concurrency for a duration), `overload` (open
//! loop at a multiple of what the service served alone), `soak` (steady, with
//! the server's RSS and open descriptors sampled from /proc), `stream` (LiDAR
//! replay over StreamFrames at a frame rate) and `failover` (steady through a
//! balancer while a command kills a replica). Bounded in requests and time;
//! loopback or a local container network only.

mod check;
mod client;
mod payload;
mod report;
mod scenarios;
mod target;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

pub use hybridpf_proto::pb;

pub use client::Protocol;

/// Bytes per value of a message scalar type.
pub fn scalar_size(t: i32) -> Option<usize> {
    use pb::ScalarType::*;
    match pb::ScalarType::try_from(t).ok()? {
        Int8 | Uint8 => Some(1),
        Int16 | Uint16 => Some(2),
        Int32 | Uint32 | Float32 => Some(4),
        Float64 => Some(8),
        Unspecified => None,
    }
}

#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    scenario: Scenario,
}

#[derive(Subcommand)]
pub enum Scenario {
    /// Fixed concurrency for a duration.
    Steady(scenarios::SteadyArgs),
    /// Open-loop arrivals at FACTOR × the rate the service sustains alone.
    Overload(scenarios::OverloadArgs),
    /// Steady for a long time; the server's RSS and descriptors sampled from /proc.
    Soak(scenarios::SoakArgs),
    /// LiDAR replay: frames at a rate over StreamFrames; late and dropped frames counted.
    Stream(scenarios::StreamArgs),
    /// Steady through a balancer; a command kills a replica mid-run.
    Failover(scenarios::FailoverArgs),
}

/// What every scenario shares: where, what, how long, how checked.
#[derive(Args, Clone)]
pub struct Common {
    /// The service's HTTP base URL.
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    pub http: String,
    /// The service's gRPC address (host:port).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub grpc: String,
    /// Also allow private (RFC 1918 / unique-local) addresses, as a compose network's.
    #[arg(long)]
    pub allow_private: bool,
    #[arg(long, value_enum, default_value_t = Protocol::Http)]
    pub protocol: Protocol,
    /// A PLY to send (instead of a cloud sampled from --mesh).
    #[arg(long, conflicts_with = "mesh")]
    pub input: Option<PathBuf>,
    /// Mesh to sample the cloud from (default: the training mesh pig beside the checkout).
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Points of the sampled cloud.
    #[arg(long, default_value_t = 10_000)]
    pub points: usize,
    /// Gaussian noise of the sampled cloud, fraction of the bounding radius.
    #[arg(long, default_value_t = 0.01)]
    pub noise: f64,
    /// Longest run, seconds.
    #[arg(long, default_value_t = 30.0)]
    pub duration_s: f64,
    /// Most requests in the run.
    #[arg(long, default_value_t = 1000)]
    pub max_requests: usize,
    /// Largest accepted deviation of a position from the reference answer
    /// (the same input sent alone before the run), relative to the radius.
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Folder for report.json and report.md (the Markdown is printed too).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// The service's API key, sent on every HTTP and gRPC call.
    #[arg(long, env = "HYBRIDPF_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
}

/// Hard bounds whatever the flags say.
pub const MAX_DURATION_S: f64 = 4.0 * 3600.0;
pub const MAX_REQUESTS: usize = 100_000;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(scenarios::run(cli.scenario)) {
        Ok(report) => {
            if report.wrong_answers > 0 {
                eprintln!(
                    "error: {} accepted answers were wrong",
                    report.wrong_answers
                );
                ExitCode::from(3)
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
