//! Validation with the real inference pipeline (patching, stitching, blind
//! alpha=auto) on shapes never trained on — held-out meshes and held-out
//! procedural shapes of the failure kinds: CD and P2M ×10⁴ of the filtered
//! cloud beside the noisy input's.

use std::path::Path;
use std::time::Instant;

use burn::prelude::*;
use hybridpf_engine::executor::{patch_tensor, tensor_values, values_to_patches};
use hybridpf_engine::{
    DenoiseError, ModelDenoiser, PatchConfig, PatchDenoiser, RotationEnsemble, StepRule,
    filter_positions,
};
use hybridpf_model::inference::integrate_velocity;
use hybridpf_model::{HybridPf, PatchStep, ScheduleTable, StepSchedule};
use hybridpf_pointcloud::metrics::{chamfer_distance, point_to_mesh};
use hybridpf_pointcloud::noise::{NoiseKind, add_noise, add_noise_varying};
use hybridpf_pointcloud::ply::write_ply;
use hybridpf_pointcloud::{Encoding, PointCloud, TriangleMesh, UnitSphere};
use rayon::prelude::*;

use crate::data::{DataError, MeshFile, cached_procedural_sample, cached_sample, load_mesh};
use crate::procedural::Csg;

/// A shape to validate on: a mesh, or a procedural shape (which has no
/// mesh: its surface is its signed distance).
#[derive(Clone, Debug)]
pub enum ValidationShape {
    Mesh(MeshFile),
    Procedural { name: String, csg: Csg },
}

impl ValidationShape {
    /// The held-out procedural shapes `0..count` ([`crate::procedural::held_out_shape`]).
    pub fn held_out_procedural(count: usize) -> Vec<ValidationShape> {
        (0..count)
            .map(|index| {
                let (name, csg) = crate::procedural::held_out_shape(index);
                ValidationShape::Procedural { name, csg }
            })
            .collect()
    }

    pub fn name(&self) -> &str {
        match self {
            ValidationShape::Mesh(file) => &file.name,
            ValidationShape::Procedural { name, .. } => name,
        }
    }

    /// Its clean blue-noise sample of `points` points (cached).
    fn clean(&self, cache: &Path, points: usize) -> Result<Vec<[f64; 3]>, DataError> {
        match self {
            ValidationShape::Mesh(file) => cached_sample(cache, file, points),
            ValidationShape::Procedural { name, csg } => {
                cached_procedural_sample(cache, name, csg, points)
            }
        }
    }

    fn surface(&self) -> Result<Surface, DataError> {
        Ok(match self {
            ValidationShape::Mesh(file) => Surface::Mesh(load_mesh(file)?),
            ValidationShape::Procedural { csg, .. } => Surface::Csg(csg.clone()),
        })
    }
}

/// What P2M measures against.
enum Surface {
    Mesh(TriangleMesh),
    Csg(Csg),
}

impl Surface {
    /// P2M ×10⁴: the mean squared distance to the surface in the unit
    /// sphere of the mesh's vertices, or for a procedural shape of its
    /// clean sample `clean`.
    fn p2m(&self, cloud: &[[f64; 3]], clean: &[[f64; 3]]) -> f64 {
        match self {
            Surface::Mesh(mesh) => point_to_mesh(cloud, mesh).expect("non-empty") * 1e4,
            Surface::Csg(csg) => {
                let radius = UnitSphere::of(clean).expect("non-empty").radius;
                let sum: f64 = cloud
                    .par_iter()
                    .map(|&p| (csg.signed_distance(p) / radius).powi(2))
                    .sum();
                sum / cloud.len() as f64 * 1e4
            }
        }
    }
}

/// One validation cell: a mesh, a resolution and a noise.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ValidationResult {
    pub mesh: String,
    pub points: usize,
    pub noise: String,
    pub level: f64,
    /// The whole cloud's estimated level (0 with a fixed α).
    pub estimated_level: f64,
    /// The lowest and highest patch's estimated level.
    pub patch_levels: (f64, f64),
    /// The median patch's α.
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
    /// alpha=auto with one level and α per cloud and no bound (the rule
    /// before levels were local) instead of per patch.
    pub per_cloud: bool,
    /// Also a cell whose noise grows linearly along x from the first level
    /// to the second (unit-sphere x from −1 to 1).
    pub graded: Option<(f64, f64)>,
    /// Write each cell's clean and noisy clouds here (for the classical
    /// references in `tools/classical`).
    pub dump: Option<std::path::PathBuf>,
    /// Run the model's LongModule alone as StraightPCF's VelocityModule test
    /// runs it (4 Euler steps of ¼; one pass; its patching, seed_k = 6, is
    /// the caller's `patch`) instead of the model: the published learned
    /// reference.
    pub velocity_reference: bool,
    /// Orientations of the test-time rotation ensemble (1: none).
    pub ensemble: usize,
    /// `alpha=auto` reads each patch's level with this learned head
    /// instead of the residual estimator.
    pub noise_head: Option<std::sync::Arc<hybridpf_engine::LearnedLevels>>,
}

/// The LongModule alone as StraightPCF's VelocityModule: 4 Euler steps of
/// ¼ along D_L(E_L(x)); the steps asked for are ignored.
struct VelocityDenoiser {
    model: HybridPf,
    device: Device,
}

impl PatchDenoiser for VelocityDenoiser {
    fn levels(&self) -> Option<std::sync::Arc<dyn hybridpf_engine::PatchLevels>> {
        None
    }

    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        _iterations: usize,
        _steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        let Some(first) = patches.first() else {
            return Ok(Vec::new());
        };
        let x = patch_tensor(patches, &self.device);
        let out = integrate_velocity(&self.model, x, 4, 0.25)
            .pop()
            .expect("the start is always there");
        Ok(values_to_patches(&tensor_values(out)?, first.len()))
    }
}

/// The noise of one cell.
#[derive(Clone, Copy, Debug)]
enum CellNoise {
    Uniform(f64),
    Graded(f64, f64),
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
/// as `hybridpf filter` does with alpha=auto (its learned noise levels
/// where `plan.noise_head` holds them, else the residual estimate).
pub fn validate(
    model: &HybridPf,
    device: &Device,
    shapes: &[ValidationShape],
    cache: &Path,
    plan: &ValidationPlan,
    report: &mut dyn FnMut(&ValidationResult),
) -> Result<Vec<ValidationResult>, DataError> {
    let mut denoiser: Box<dyn PatchDenoiser> = if plan.velocity_reference {
        Box::new(VelocityDenoiser {
            model: model.clone().to_device(device),
            device: device.clone(),
        })
    } else {
        let mut denoiser = ModelDenoiser::new(model.clone(), device.clone());
        denoiser.noise_head = plan.noise_head.clone();
        Box::new(RotationEnsemble::new(denoiser, plan.ensemble))
    };
    let mut results = Vec::new();
    for shape in shapes {
        let surface = shape.surface()?;
        for &points in &plan.points {
            let clean = shape.clean(cache, points)?;
            let cells = plan
                .levels
                .iter()
                .map(|&l| CellNoise::Uniform(l))
                .chain(plan.graded.map(|(a, b)| CellNoise::Graded(a, b)));
            for cell in cells {
                let (level, noise_label, noisy) = match cell {
                    CellNoise::Uniform(level) => {
                        // A fixed seed per cell: every validation sees the same noisy clouds.
                        let seed = (points as u64) << 20
                            ^ (level * 1e4) as u64
                            ^ shape.name().len() as u64;
                        let noisy = add_noise(&clean, plan.noise, level, seed);
                        (level, noise_name(plan.noise).to_string(), noisy)
                    }
                    CellNoise::Graded(from, to) => {
                        let seed = (points as u64) << 20 ^ 0x6ad ^ shape.name().len() as u64;
                        let at = move |u: &[f64; 3]| {
                            from + (to - from) * (u[0].clamp(-1.0, 1.0) + 1.0) / 2.0
                        };
                        let noisy = add_noise_varying(&clean, plan.noise, &at, seed);
                        let label = format!(
                            "{} graded {}–{} % along x",
                            noise_name(plan.noise),
                            from * 100.0,
                            to * 100.0
                        );
                        ((from + to) / 2.0, label, noisy)
                    }
                };
                let started = Instant::now();
                let rule = match plan.alpha {
                    Some(alpha) => StepRule::Fixed(StepSchedule {
                        alpha,
                        iterations: plan
                            .iterations
                            .or(plan.schedule.as_ref().map(|t| t.iterations))
                            .unwrap_or(StepSchedule::default().iterations),
                    }),
                    None if plan.per_cloud => StepRule::AutoCloud {
                        table: plan.schedule.clone(),
                        iterations: plan.iterations,
                    },
                    None => StepRule::Auto {
                        table: plan.schedule.clone(),
                        iterations: plan.iterations,
                    },
                };
                let (filtered, planned) = filter_positions(
                    &noisy,
                    &plan.patch,
                    denoiser.as_mut(),
                    &rule,
                    plan.batch,
                    &mut |_, _| {},
                )
                .map_err(|e| DataError::Filter {
                    shape: shape.name().to_string(),
                    message: e.to_string(),
                })?;
                let seconds = started.elapsed().as_secs_f64();
                let result = ValidationResult {
                    mesh: shape.name().to_string(),
                    points,
                    noise: noise_label,
                    level,
                    estimated_level: planned.cloud_level.unwrap_or(0.0),
                    patch_levels: planned.level_range(),
                    alpha: planned.median_alpha(),
                    iterations: planned.iterations,
                    noisy_cd: chamfer_distance(&noisy, &clean).expect("non-empty") * 1e4,
                    noisy_p2m: surface.p2m(&noisy, &clean),
                    cd: chamfer_distance(&filtered, &clean).expect("non-empty") * 1e4,
                    p2m: surface.p2m(&filtered, &clean),
                    seconds,
                };
                if let Some(dir) = &plan.dump {
                    dump_cell(dir, shape, &result, &clean, &noisy, &filtered)?;
                }
                report(&result);
                results.push(result);
            }
        }
    }
    Ok(results)
}

/// Writes a cell's clean, noisy and filtered clouds (binary PLY) and its
/// result as `NAME.clean.ply`, `NAME.noisy.ply`, `NAME.filtered.ply`,
/// `NAME.json` (the result, with `mesh` the mesh's path — absent for a
/// procedural shape, which has none — and `mesh_name` its name),
/// NAME = mesh_points_noise_level.
fn dump_cell(
    dir: &Path,
    shape: &ValidationShape,
    result: &ValidationResult,
    clean: &[[f64; 3]],
    noisy: &[[f64; 3]],
    filtered: &[[f64; 3]],
) -> Result<(), DataError> {
    let name = format!(
        "{}_{}_{}_{:.4}",
        result.mesh,
        result.points,
        result.noise.replace([' ', '%'], "").replace('–', "-"),
        result.level
    );
    let fail = |e: std::io::Error| DataError::Cache {
        path: dir.to_path_buf(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(fail)?;
    for (suffix, points) in [("clean", clean), ("noisy", noisy), ("filtered", filtered)] {
        let cloud = PointCloud::from_positions(points.to_vec());
        std::fs::write(
            dir.join(format!("{name}.{suffix}.ply")),
            write_ply(&cloud, Some(Encoding::BinaryLittleEndian)),
        )
        .map_err(fail)?;
    }
    let mut meta = serde_json::to_value(result).expect("serialisable");
    meta["cell"] = serde_json::Value::String(name.clone());
    meta["mesh_name"] = serde_json::Value::String(result.mesh.clone());
    if let ValidationShape::Mesh(file) = shape {
        meta["mesh"] = serde_json::Value::String(
            std::fs::canonicalize(&file.path)
                .unwrap_or(file.path.clone())
                .display()
                .to_string(),
        );
    }
    std::fs::write(
        dir.join(format!("{name}.json")),
        serde_json::to_string_pretty(&meta).expect("serialisable"),
    )
    .map_err(fail)
}

/// One row per mesh and cell: filtered over noisy CD and P2M (below 1: the
/// filter helped), and for a clean cell the CD and P2M themselves.
pub fn per_shape_table(results: &[ValidationResult]) -> String {
    let mut s = String::from(
        "| mesh | points | noise | level | est. level (patches) | noisy CD | CD | CD ratio | noisy P2M | P2M | P2M ratio |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        // A clean cell has no ratio: its input's P2M is rounding (≈ 1e-30).
        let ratio = |a: f64, b: f64| {
            if r.noisy_cd > 0.0 && b > 0.0 {
                format!("{:.2}", a / b)
            } else {
                "–".into()
            }
        };
        s += &format!(
            "| {} | {} | {} | {:.1} % | {:.2} % ({:.2}–{:.2}) | {:.2} | {:.2} | {} | {:.2} | {:.2} | {} |\n",
            r.mesh,
            r.points,
            r.noise,
            r.level * 100.0,
            r.estimated_level * 100.0,
            r.patch_levels.0 * 100.0,
            r.patch_levels.1 * 100.0,
            r.noisy_cd,
            r.cd,
            ratio(r.cd, r.noisy_cd),
            r.noisy_p2m,
            r.p2m,
            ratio(r.p2m, r.noisy_p2m),
        );
    }
    s
}

/// Cells where the filter made the cloud worse than its input (CD or P2M
/// above the noisy input's), as lines of text.
pub fn harmed(results: &[ValidationResult]) -> Vec<String> {
    results
        .iter()
        .filter(|r| r.noisy_cd > 0.0 && (r.cd > r.noisy_cd || r.p2m > r.noisy_p2m))
        .map(|r| {
            format!(
                "{} {} {} {:.1} %: CD {:.2} → {:.2}, P2M {:.2} → {:.2}",
                r.mesh,
                r.points,
                r.noise,
                r.level * 100.0,
                r.noisy_cd,
                r.cd,
                r.noisy_p2m,
                r.p2m
            )
        })
        .collect()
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
                    worst_cd_ratio: 0.0,
                    worst_mesh: String::new(),
                });
                out.last_mut().expect("just pushed")
            }
        };
        s.shapes += 1;
        let ratio = if r.noisy_cd > 0.0 {
            r.cd / r.noisy_cd
        } else {
            r.cd
        };
        if ratio > s.worst_cd_ratio {
            s.worst_cd_ratio = ratio;
            s.worst_mesh = r.mesh.clone();
        }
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
    /// The highest filtered / noisy CD of the cell's shapes (for a clean
    /// cell, the highest CD), and whose.
    pub worst_cd_ratio: f64,
    pub worst_mesh: String,
}

/// A Markdown table of summaries (the model card's validation table).
pub fn markdown_table(summaries: &[Summary]) -> String {
    let mut s = String::from(
        "| points | noise | level | shapes | noisy CD | filtered CD | noisy P2M | filtered P2M | worst CD ratio (shape) | s / cloud |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in summaries {
        s += &format!(
            "| {} | {} | {:.1} % | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} ({}) | {:.1} |\n",
            r.points,
            r.noise,
            r.level * 100.0,
            r.shapes,
            r.noisy_cd,
            r.cd,
            r.noisy_p2m,
            r.p2m,
            r.worst_cd_ratio,
            r.worst_mesh,
            r.seconds
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use hybridpf_engine::{ModelDenoiser, PatchConfig, StepRule, filter_positions};
    use hybridpf_model::noise_head::NoiseEstimator;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::procedural::{Family, generate};

    #[test]
    fn a_procedural_shape_measures_p2m_against_its_exact_surface() {
        let (_, csg) = crate::procedural::held_out_shape(1);
        let clean = csg.sample_blue_noise(4_000, 5);
        let surface = Surface::Csg(csg);
        assert!(surface.p2m(&clean, &clean) < 1e-12);
        // Gaussian noise of σ per coordinate (of the radius) puts a point
        // about σ off a flat surface along its normal: P2M ≈ σ²·10⁴, a
        // little less where the surface bends or two faces are near.
        let sigma = 0.01;
        let noisy = add_noise(&clean, NoiseKind::Gaussian, sigma, 3);
        let p2m = surface.p2m(&noisy, &clean);
        assert!(
            (0.8..1.05).contains(&(p2m / (sigma * sigma * 1e4))),
            "P2M {p2m} at σ = {sigma}"
        );
    }

    /// The failure the project was filed for: a solid with internal
    /// cavities whose walls are thinner than the point spacing, quiet or
    /// clean, came back worse than it went in (7.7× its input's CD at
    /// 0.25 %) with the residual noise estimate. Two such shapes the
    /// training pools never draw (their own random streams), 10K points,
    /// the shipped model and noise head as `hybridpf filter` runs them.
    #[test]
    fn quiet_and_clean_cavity_shapes_stay_put() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let device = Device::flex();
        let (model, meta) =
            hybridpf_model::weights::load(&root.join("models/default.bpk"), &device)
                .expect("the shipped model");
        let head = NoiseEstimator::load(&root.join("models/noise-head.bpk"), &device)
            .expect("the shipped noise head");
        let mut denoiser = ModelDenoiser::new(model, device)
            .with_noise_head(head)
            .expect("the head reads the shipped model");
        let rule = StepRule::Auto {
            table: meta.schedule.clone(),
            iterations: None,
        };
        for stream in [u64::MAX, u64::MAX - 1] {
            let mut rng = ChaCha8Rng::seed_from_u64(29);
            rng.set_stream(stream);
            let shape = generate(Family::Cavities, &mut rng);
            let clean = shape.sample_blue_noise(10_000, 1);
            let surface = Surface::Csg(shape);
            let score = |cloud: &[[f64; 3]]| {
                (
                    chamfer_distance(cloud, &clean).unwrap() * 1e4,
                    surface.p2m(cloud, &clean),
                )
            };
            let mut filter = |cloud: &[[f64; 3]]| {
                filter_positions(
                    cloud,
                    &PatchConfig::default(),
                    &mut denoiser,
                    &rule,
                    16,
                    &mut |_, _| {},
                )
                .unwrap()
                .0
            };
            let one_percent = score(&add_noise(&clean, NoiseKind::Gaussian, 0.01, 2));
            for (kind, level) in [
                (NoiseKind::Gaussian, 0.0025),
                (NoiseKind::Gaussian, 0.005),
                (NoiseKind::Uniform, 0.0025),
                (NoiseKind::Uniform, 0.005),
            ] {
                let noisy = add_noise(&clean, kind, level, 2);
                let (input, output) = (score(&noisy), score(&filter(&noisy)));
                println!("cavities {stream:x} {kind:?} {level}: {input:?} → {output:?}");
                assert!(
                    output.0 < input.0 && output.1 < input.1,
                    "cavities {stream:x}, {kind:?} {level}: CD {:.3} → {:.3}, surface {:.3} → {:.3}",
                    input.0,
                    output.0,
                    input.1,
                    output.1
                );
            }
            let moved = score(&filter(&clean));
            println!("cavities {stream:x} clean: {moved:?} against 1 % noise's {one_percent:?}");
            assert!(
                moved.0 <= 0.2 * one_percent.0 && moved.1 <= 0.4 * one_percent.1,
                "cavities {stream:x}, clean: CD {:.3} / surface {:.3} against 1 % noise's {:.3} / {:.3}",
                moved.0,
                moved.1,
                one_percent.0,
                one_percent.1
            );
        }
    }
}
