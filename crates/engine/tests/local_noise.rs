//! Noise that varies across a cloud (σ growing from 0.5 % to 3 % of the
//! radius along x, as LiDAR noise grows with range): each patch's estimated
//! level follows the noise of its own points, and the shipped model stepped
//! per patch beats the same model stepped with one α for the whole cloud.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use hybridpf_engine::{
    ModelDenoiser, PatchConfig, PatchPlan, StepRule, filter_positions, plan_steps,
};
use hybridpf_pointcloud::metrics::chamfer_distance;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise_varying};
use hybridpf_pointcloud::sampling::sample_blue_noise;
use hybridpf_pointcloud::{TriangleMesh, UnitSphere};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn graded(u: &[f64; 3]) -> f64 {
    0.005 + 0.025 * (u[0].clamp(-1.0, 1.0) + 1.0) / 2.0
}

#[test]
fn patch_levels_follow_noise_that_grows_along_one_axis() {
    let mesh = TriangleMesh::load(root().join("../shared/data/train-meshes/pig.off")).unwrap();
    let clean = sample_blue_noise(&mesh, 20_000, 1);
    let noisy = add_noise_varying(&clean, NoiseKind::Gaussian, &graded, 3);
    let (model, meta) =
        hybridpf_model::weights::load(&root().join("models/default.bpk"), &Device::flex()).unwrap();
    let config = PatchConfig::default();

    // Each patch's level against the true σ of its members (noise is added
    // around the clean positions, so the clean ones say where it is).
    let plan = PatchPlan::new(&noisy, &config);
    let local = StepRule::Auto {
        table: meta.schedule.clone(),
        iterations: None,
    };
    let planned = plan_steps(&noisy, &plan, &local);
    let sphere = UnitSphere::of(&clean).unwrap();
    let mut worst: f64 = 0.0;
    let mut lowest = (f64::INFINITY, 0.0);
    let mut highest = (0.0, 0.0);
    for (patch, &level) in plan.patches.iter().zip(&planned.levels) {
        let truth = patch
            .members
            .iter()
            .map(|&m| graded(&sphere.apply(&clean[m as usize])))
            .sum::<f64>()
            / patch.members.len() as f64;
        println!(
            "patch σ {:.2} % → estimate {:.2} %",
            truth * 100.0,
            level * 100.0
        );
        worst = worst.max((level / truth - 1.0).abs());
        if truth < lowest.0 {
            lowest = (truth, level);
        }
        if truth > highest.0 {
            highest = (truth, level);
        }
    }
    println!("worst relative error {worst:.2}");
    assert!(worst < 0.35, "worst relative error {worst}");
    // The estimates span the gradient: the noisiest patch reads at least
    // three times the quietest.
    assert!(highest.1 > 3.0 * lowest.1, "{lowest:?} {highest:?}");

    let mut denoiser = ModelDenoiser::new(model, Device::flex());
    let mut cd = |rule: &StepRule| {
        let (out, _) =
            filter_positions(&noisy, &config, &mut denoiser, rule, 16, &mut |_, _| {}).unwrap();
        chamfer_distance(&out, &clean).unwrap() * 1e4
    };
    let per_patch = cd(&local);
    let per_cloud = cd(&StepRule::AutoCloud {
        table: meta.schedule.clone(),
        iterations: None,
    });
    let input = chamfer_distance(&noisy, &clean).unwrap() * 1e4;
    println!("CD: input {input:.2}, one α per cloud {per_cloud:.2}, per patch {per_patch:.2}");
    assert!(per_patch < per_cloud, "{per_patch} vs {per_cloud}");
    assert!(per_patch < input);
}
