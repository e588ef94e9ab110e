use std::path::PathBuf;

use clap::{Args, ValueEnum};
use hybridpf_pointcloud::sampling::{sample_blue_noise, sample_uniform};
use hybridpf_pointcloud::{PointCloud, TriangleMesh};

use crate::files::{CliError, write_ply_file};

#[derive(Args)]
pub struct SampleArgs {
    /// Mesh file: OFF, PLY (with faces) or OBJ.
    pub mesh: PathBuf,
    /// Output PLY file (binary little endian, float x/y/z).
    pub output: PathBuf,
    /// Number of points (exact).
    #[arg(long, env = "HYBRIDPF_SAMPLE_POINTS")]
    pub points: usize,
    /// Random seed.
    #[arg(long, env = "HYBRIDPF_SAMPLE_SEED", default_value_t = 2020)]
    pub seed: u64,
    /// Sampling method.
    #[arg(long, env = "HYBRIDPF_SAMPLE_METHOD", value_enum, default_value_t = Method::BlueNoise)]
    pub method: Method,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Method {
    /// Poisson-disk-like spacing by sample elimination.
    BlueNoise,
    /// Uniform by area.
    Uniform,
}

pub fn run(args: SampleArgs) -> Result<(), CliError> {
    if args.points == 0 {
        return Err(CliError::Usage("--points must be at least 1".into()));
    }
    let mesh = TriangleMesh::load(&args.mesh)?;
    let points = match args.method {
        Method::BlueNoise => sample_blue_noise(&mesh, args.points, args.seed),
        Method::Uniform => sample_uniform(&mesh, args.points, args.seed),
    };
    if points.len() != args.points {
        return Err(CliError::Usage(format!(
            "{} has no surface area to sample",
            args.mesh.display()
        )));
    }
    write_ply_file(&args.output, &PointCloud::from_positions(points))
}
