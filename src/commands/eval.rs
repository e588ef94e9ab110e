use std::path::PathBuf;

use clap::Args;
use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::metrics::{chamfer_distance, point_to_mesh};
use hybridpf_pointcloud::ply::ReadLimits;

use crate::files::{CliError, read_cloud};

#[derive(Args)]
pub struct EvalArgs {
    /// The filtered (or any predicted) cloud: PLY, LAS, LAZ or PCD.
    #[arg(long, env = "HYBRIDPF_EVAL_FILTERED")]
    pub filtered: PathBuf,
    /// The clean reference cloud at the same resolution (any format read).
    #[arg(long, env = "HYBRIDPF_EVAL_CLEAN")]
    pub clean: PathBuf,
    /// The ground-truth mesh (OFF, PLY or OBJ) for P2M.
    #[arg(long, env = "HYBRIDPF_EVAL_MESH")]
    pub mesh: Option<PathBuf>,
    /// Print JSON (`cd_x1e4`, `p2m_x1e4`) instead of text.
    #[arg(long, env = "HYBRIDPF_EVAL_JSON")]
    pub json: bool,
}

pub fn run(args: EvalArgs) -> Result<(), CliError> {
    let limits = ReadLimits {
        max_bytes: usize::MAX,
        max_points: usize::MAX,
        ..ReadLimits::default()
    };
    let filtered = read_cloud(&args.filtered, &limits, None)?;
    let clean = read_cloud(&args.clean, &limits, None)?;
    let cd = chamfer_distance(filtered.positions(), clean.positions())
        .expect("both clouds are non-empty")
        * 1e4;
    let p2m = match &args.mesh {
        Some(path) => {
            let mesh = TriangleMesh::load(path)?;
            Some(
                point_to_mesh(filtered.positions(), &mesh).expect("non-empty cloud and mesh") * 1e4,
            )
        }
        None => None,
    };
    if args.json {
        let value = serde_json::json!({
            "cd_x1e4": cd,
            "p2m_x1e4": p2m,
            "filtered_points": filtered.positions().len(),
            "clean_points": clean.positions().len(),
        });
        println!("{value}");
    } else {
        println!("CD  ×10⁴: {cd:.6}");
        if let Some(p2m) = p2m {
            println!("P2M ×10⁴: {p2m:.6}");
        }
    }
    Ok(())
}
