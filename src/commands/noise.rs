use std::path::PathBuf;

use clap::Args;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::ply::ReadLimits;

use crate::files::{CliError, read_cloud, write_cloud};

#[derive(Args)]
pub struct NoiseArgs {
    /// Input cloud (PLY, LAS, LAZ or PCD).
    pub input: PathBuf,
    /// Output cloud, same format and layout; only positions change.
    pub output: PathBuf,
    /// Noise model: gaussian, nonisotropic, uniform or laplace.
    #[arg(long, env = "HYBRIDPF_NOISE_KIND", default_value = "gaussian")]
    pub kind: NoiseKind,
    /// σ as a fraction of the cloud's bounding-sphere radius (0.02 = 2 %).
    #[arg(long, env = "HYBRIDPF_NOISE_LEVEL")]
    pub level: f64,
    /// Random seed.
    #[arg(long, env = "HYBRIDPF_NOISE_SEED", default_value_t = 2020)]
    pub seed: u64,
}

pub fn run(args: NoiseArgs) -> Result<(), CliError> {
    if !(args.level.is_finite() && args.level >= 0.0) {
        return Err(CliError::Usage(
            "--level must be a non-negative number".into(),
        ));
    }
    let limits = ReadLimits {
        max_bytes: usize::MAX,
        max_points: usize::MAX,
        ..ReadLimits::default()
    };
    let mut cloud = read_cloud(&args.input, &limits, None)?;
    let noisy = add_noise(cloud.positions(), args.kind, args.level, args.seed);
    cloud.set_positions(noisy);
    write_cloud(&args.output, &cloud, None, None).map(|_| ())
}
