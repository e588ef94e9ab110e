//! Validation with the real inference pipeline (patching, stitching, blind
//! alpha=auto) on meshes never trained on: CD and P2M ×10⁴ of the filtered
//! cloud beside the noisy input's.

use std::path::Path;
use std::time::Instant;

use burn::prelude::*;
use hybridpf_engine::{ModelDenoiser, PatchConfig, auto_schedule, filter_positions};
use hybridpf_model::{HybridPf, ScheduleTable};
use hybridpf_pointcloud::metrics::{chamfer_distance, point_to_mesh};
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};

use crate::data::{DataError, MeshFile, cached_sample, load_mesh};

/// One validation cell: a mesh, a resolution and a noise.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ValidationResult {
    pub mesh: String,
    pub points: usize,
    pub noise: String,
    pub level: f64,
    pub estimated_level: f64,
    pub alpha: f32,
    pub iterations: usize,
    pub noisy_cd: f64,
    pub noisy_p2m: f64,
    pub cd: f64,
    pub p2m: f64,
    pub seconds: f64,
}

#[derive(Clone, Debug)]
pub struct ValidationPlan {
    pub points: Vec<usize>,
    pub levels: Vec<f64>,
    pub noise: NoiseKind,
    pub patch: PatchConfig,
    pub batch: usize,
    /// Steps per patch; `None`: the schedule's.
    pub iterations: Option<usize>,
    /// A fixed step size; `None` is alpha=auto.
    pub alpha: Option<f32>,
    /// The model's alpha=auto schedule (`None`: the paper's table).
    pub schedule: Option<ScheduleTable>,
}

pub fn noise_name(kind: NoiseKind) -> &'static str {
    match kind {
        NoiseKind::Gaussian => "gaussian",
        NoiseKind::NonIsotropic => "nonisotropic",
        NoiseKind::Uniform => "uniform",
        NoiseKind::Laplace => "laplace",
    }
}

/// Filters a noisy sample of every mesh at every resolution and level,
/// exactly as `hybridpf filter` does with alpha=auto.
pub fn validate(
    model: &HybridPf,
    device: &Device,
    meshes: &[MeshFile],
    cache: &Path,
    plan: &ValidationPlan,
    report: &mut dyn FnMut(&ValidationResult),
) -> Result<Vec<ValidationResult>, DataError> {
    let mut denoiser = ModelDenoiser::new(model.clone(), device.clone());
    let mut results = Vec::new();
    for file in meshes {
        let mesh = load_mesh(file)?;
        for &points in &plan.points {
            let clean = cached_sample(cache, file, points)?;
            for &level in &plan.levels {
                // A fixed seed per cell: every validation sees the same noisy clouds.
                let seed = (points as u64) << 20 ^ (level * 1e4) as u64 ^ file.name.len() as u64;
                let noisy = add_noise(&clean, plan.noise, level, seed);
                let started = Instant::now();
                let (estimated, mut schedule) =
                    auto_schedule(&noisy, plan.schedule.as_ref(), plan.iterations);
                if let Some(alpha) = plan.alpha {
                    schedule.alpha = alpha;
                }
                let filtered = filter_positions(
                    &noisy,
                    &plan.patch,
                    &mut denoiser,
                    schedule,
                    plan.batch,
                    &mut |_, _| {},
                )
                .map_err(|e| DataError::Mesh {
                    path: file.path.clone(),
                    message: e.to_string(),
                })?;
                let seconds = started.elapsed().as_secs_f64();
                let result = ValidationResult {
                    mesh: file.name.clone(),
                    points,
                    noise: noise_name(plan.noise).into(),
                    level,
                    estimated_level: estimated,
                    alpha: schedule.alpha,
                    iterations: schedule.iterations,
                    noisy_cd: chamfer_distance(&noisy, &clean).expect("non-empty") * 1e4,
                    noisy_p2m: point_to_mesh(&noisy, &mesh).expect("non-empty") * 1e4,
                    cd: chamfer_distance(&filtered, &clean).expect("non-empty") * 1e4,
                    p2m: point_to_mesh(&filtered, &mesh).expect("non-empty") * 1e4,
                    seconds,
                };
                report(&result);
                results.push(result);
            }
        }
    }
    Ok(results)
}

/// Mean CD and P2M per (points, noise, level), in the order first seen.
pub fn summarise(results: &[ValidationResult]) -> Vec<Summary> {
    let mut out: Vec<Summary> = Vec::new();
    for r in results {
        let at = out
            .iter()
            .position(|s| s.points == r.points && s.noise == r.noise && s.level == r.level);
        let s = match at {
            Some(i) => &mut out[i],
            None => {
                out.push(Summary {
                    points: r.points,
                    noise: r.noise.clone(),
                    level: r.level,
                    shapes: 0,
                    noisy_cd: 0.0,
                    noisy_p2m: 0.0,
                    cd: 0.0,
                    p2m: 0.0,
                    seconds: 0.0,
                });
                out.last_mut().expect("just pushed")
            }
        };
        s.shapes += 1;
        s.noisy_cd += r.noisy_cd;
        s.noisy_p2m += r.noisy_p2m;
        s.cd += r.cd;
        s.p2m += r.p2m;
        s.seconds += r.seconds;
    }
    for s in &mut out {
        let k = s.shapes as f64;
        s.noisy_cd /= k;
        s.noisy_p2m /= k;
        s.cd /= k;
        s.p2m /= k;
        s.seconds /= k;
    }
    out
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Summary {
    pub points: usize,
    pub noise: String,
    pub level: f64,
    pub shapes: usize,
    pub noisy_cd: f64,
    pub noisy_p2m: f64,
    pub cd: f64,
    pub p2m: f64,
    pub seconds: f64,
}

/// A Markdown table of summaries (the model card's validation table).
pub fn markdown_table(summaries: &[Summary]) -> String {
    let mut s = String::from(
        "| points | noise | level | shapes | noisy CD | filtered CD | noisy P2M | filtered P2M | s / cloud |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in summaries {
        s += &format!(
            "| {} | {} | {:.1} % | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} |\n",
            r.points,
            r.noise,
            r.level * 100.0,
            r.shapes,
            r.noisy_cd,
            r.cd,
            r.noisy_p2m,
            r.p2m,
            r.seconds
        );
    }
    s
}
