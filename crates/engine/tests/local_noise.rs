//! Noise that varies across a cloud (σ growing from 0.5 % to 3 % of the
//! radius along the shape, as LiDAR noise grows with range): each patch's
//! estimated level follows the noise of its own points, and the shipped
//! model with per-patch bounds and magnification filters the cloud better
//! than with one α and no bound (CD 1.33 against 1.34; by a hair: see
//! docs/training.md), far better than the input.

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

/// σ from 0.5 % to 3 % of the radius along the pig's length (z).
fn graded(u: &[f64; 3]) -> f64 {
    0.005 + 0.025 * (u[2].clamp(-1.0, 1.0) + 1.0) / 2.0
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
    let mut pairs: Vec<(f64, f64)> = Vec::new();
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
        pairs.push((truth, level));
    }
    let ratios: Vec<f64> = pairs.iter().map(|(t, e)| e / t).collect();
    let within = ratios.iter().filter(|r| (**r - 1.0).abs() <= 0.25).count();
    let worst = ratios.iter().fold(1.0f64, |w, r| w.max(*r).max(1.0 / r));
    println!(
        "{within} of {} patches within 25 %, worst ×{worst:.2}",
        ratios.len()
    );
    assert!(
        within * 20 >= ratios.len() * 19,
        "{within} of {}",
        ratios.len()
    );
    assert!(worst < 1.5, "worst ×{worst}");
    // The estimates follow the gradient: rank correlation with the truth.
    let rank = |values: Vec<f64>| -> Vec<f64> {
        let mut order: Vec<usize> = (0..values.len()).collect();
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        let mut r = vec![0.0; values.len()];
        for (i, &o) in order.iter().enumerate() {
            r[o] = i as f64;
        }
        r
    };
    let (rt, re) = (
        rank(pairs.iter().map(|p| p.0).collect()),
        rank(pairs.iter().map(|p| p.1).collect()),
    );
    let n = pairs.len() as f64;
    let d2: f64 = rt.iter().zip(&re).map(|(a, b)| (a - b).powi(2)).sum();
    let spearman = 1.0 - 6.0 * d2 / (n * (n * n - 1.0));
    println!("rank correlation {spearman:.3}");
    assert!(spearman > 0.9, "{spearman}");
    let (lo, hi) = pairs.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    assert!(hi > 3.0 * lo, "{lo} {hi}");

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
    assert!(per_patch < 0.3 * input, "{per_patch} vs {input}");
    assert!(per_patch < per_cloud, "{per_patch} vs {per_cloud}");
}
