//! The filter pipeline on positions: patch → denoise each patch → stitch.

use std::sync::Arc;

use hybridpf_model::{PatchStep, ScheduleTable, StepSchedule, schedule_for};
use hybridpf_pointcloud::noise_level::NoiseField;
use thiserror::Error;

use crate::patching::{PatchConfig, PatchPlan};

#[derive(Debug, Error)]
pub enum DenoiseError {
    #[error("the denoiser failed: {0}")]
    Backend(String),
    #[error("the denoiser returned {got} patches for {expected}")]
    WrongBatch { expected: usize, got: usize },
}

/// Anything that denoises a batch of equally sized, seed-centred patches in
/// unit-sphere units, `iterations` steps each, patch `p` stepped as
/// `steps[p]`, and returns the moved points in the same order.
pub trait PatchDenoiser {
    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        iterations: usize,
        steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError>;

    /// The learned estimator of the patches' noise levels that goes with
    /// this denoiser, where it has one; `None`: `alpha=auto` takes the
    /// residual estimator's ([`NoiseField`]). No default: a wrapper that
    /// forgot to pass its inner denoiser's on would plan with the wrong
    /// estimator without a sign.
    fn levels(&self) -> Option<Arc<dyn PatchLevels>>;
}

/// Reads each patch's noise level (fraction of the unit sphere's radius:
/// the patch frame) from its points, for `alpha=auto`. Shared: the
/// service's planners call it from their own threads, beside the executor.
pub trait PatchLevels: Send + Sync {
    /// One level per patch (equally sized patches), or `None` where it
    /// cannot read these patches (too few points, say): then `alpha=auto`
    /// takes the residual estimator's.
    fn patch_levels(&self, patches: &[Vec<[f32; 3]>]) -> Option<Vec<f64>>;
}

/// The levels `alpha=auto` plans `inputs` (a plan's patches) with, where
/// `levels` is a learned estimator and `rule` is `alpha=auto`.
pub fn learned_levels(
    levels: Option<&dyn PatchLevels>,
    rule: &StepRule,
    inputs: &[Vec<[f32; 3]>],
) -> Option<Vec<f64>> {
    match rule {
        StepRule::Auto { .. } => levels?.patch_levels(inputs),
        _ => None,
    }
}

/// Zero denoising steps: every patch comes back as it went in.
pub struct Identity;

impl PatchDenoiser for Identity {
    fn levels(&self) -> Option<Arc<dyn PatchLevels>> {
        None
    }

    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        _iterations: usize,
        _steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        Ok(patches.to_vec())
    }
}

/// How the patches of a request are stepped.
#[derive(Clone, Debug, PartialEq)]
pub enum StepRule {
    /// An explicit α and step count for every patch, with no bound.
    Fixed(StepSchedule),
    /// `alpha=auto`: each patch's noise level is estimated from its own
    /// points; its points move at most the table's bound in multiples of
    /// that level, it is magnified by the table's `noise_scale` for it, and
    /// keeps the table's `quiet_gain` of its move at it;
    /// α comes from the model's table (`None`: the paper's) at the whole
    /// cloud's level; `iterations` overrides the table's count.
    Auto {
        table: Option<ScheduleTable>,
        iterations: Option<usize>,
    },
    /// One α for the whole cloud from the whole cloud's estimated level, no
    /// bound: `alpha=auto` as it was before levels were local, kept to
    /// measure against.
    AutoCloud {
        table: Option<ScheduleTable>,
        iterations: Option<usize>,
    },
}

impl StepRule {
    /// The step count every patch will take, known before the cloud is
    /// planned: the explicit count, else the table's (the paper's without one).
    pub fn iterations_before_planning(&self) -> usize {
        match self {
            StepRule::Fixed(s) => s.iterations,
            // The count does not depend on the level or the size.
            StepRule::Auto { table, iterations } | StepRule::AutoCloud { table, iterations } => {
                schedule_for(table.as_ref(), 0.0, 1, *iterations).iterations
            }
        }
    }

    /// The step count, where it is known before the cloud is seen.
    pub fn explicit_iterations(&self) -> Option<usize> {
        match self {
            StepRule::Fixed(s) => Some(s.iterations),
            StepRule::Auto { iterations, .. } | StepRule::AutoCloud { iterations, .. } => {
                *iterations
            }
        }
    }
}

/// The steps of every patch of one plan.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedSteps {
    pub iterations: usize,
    /// One per patch of the plan.
    pub steps: Vec<PatchStep>,
    /// Each patch's estimated noise level (fraction of the bounding-sphere
    /// radius); empty for a fixed rule.
    pub levels: Vec<f64>,
    /// The whole cloud's estimated level (`None` for a fixed rule).
    pub cloud_level: Option<f64>,
}

impl PlannedSteps {
    /// The median of the patches' α (the one α of a fixed rule).
    pub fn median_alpha(&self) -> f32 {
        self.median_of(|s| s.alpha).unwrap_or(0.0)
    }

    /// The median of the patches' share of their move kept (1 for a fixed rule).
    pub fn median_gain(&self) -> f32 {
        self.median_of(|s| s.gain).unwrap_or(1.0)
    }

    fn median_of(&self, field: impl Fn(&PatchStep) -> f32) -> Option<f32> {
        let mut v: Vec<f32> = self.steps.iter().map(field).collect();
        v.sort_by(f32::total_cmp);
        v.get(v.len() / 2).copied()
    }

    /// The lowest and highest patch level (0, 0 for a fixed rule).
    pub fn level_range(&self) -> (f64, f64) {
        let lo = self.levels.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = self.levels.iter().copied().fold(0.0, f64::max);
        if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) }
    }
}

/// A learned patch level is used up to this multiple of the residual
/// estimator's: 1.25, the band within which the learned estimate is held
/// to the truth on the validation shapes, so that where both estimators
/// are right the learned one stands.
pub const LEARNED_CEILING: f64 = 1.25;

/// Each patch's steps under `rule`. The CLI, the service and the trainer's
/// validation all step patches through here.
pub fn plan_steps(points: &[[f64; 3]], plan: &PatchPlan, rule: &StepRule) -> PlannedSteps {
    plan_steps_with(points, plan, rule, None)
}

/// [`plan_steps`], with `alpha=auto` taking each patch's level from
/// `learned` (one per patch of the plan, [`PatchDenoiser::patch_levels`])
/// and the whole cloud's as their median, instead of the residual estimator.
pub fn plan_steps_with(
    points: &[[f64; 3]],
    plan: &PatchPlan,
    rule: &StepRule,
    learned: Option<&[f64]>,
) -> PlannedSteps {
    let patches = plan.patches.len();
    let learned = learned.filter(|l| l.len() == patches && !l.is_empty());
    match rule {
        StepRule::Fixed(schedule) => PlannedSteps {
            iterations: schedule.iterations,
            steps: vec![PatchStep::unbounded(schedule.alpha); patches],
            levels: Vec::new(),
            cloud_level: None,
        },
        StepRule::AutoCloud { table, iterations } => {
            let level = NoiseField::estimate(points).map_or(0.0, |f| f.cloud_level());
            let schedule = schedule_for(table.as_ref(), level, points.len(), *iterations);
            let step = PatchStep {
                level: Some(level as f32),
                level_after_step: level_after_step(table.as_ref()),
                ..PatchStep::unbounded(schedule.alpha)
            };
            PlannedSteps {
                iterations: schedule.iterations,
                steps: vec![step; patches],
                levels: vec![level; patches],
                cloud_level: Some(level),
            }
        }
        StepRule::Auto { table, iterations } => {
            let field = NoiseField::estimate(points);
            let (estimated, cloud_level, levels) = match (learned, &field) {
                (Some(learned), Some(field)) => {
                    // The learned level, capped at LEARNED_CEILING × the
                    // residual one: the head reads fine geometry right
                    // where the residual estimator reads it as noise (so
                    // its level is the lower), but it has no guarantee on
                    // patches unlike its training ones (small clouds,
                    // LiDAR rings, aerial scans), where it read 1–5 % on
                    // clouds the residual estimator reads at 0.1–1 %.
                    let levels: Vec<f64> = learned
                        .iter()
                        .zip(&plan.patches)
                        .map(|(&level, p)| {
                            let residual = field.level_of(p.members.iter().map(|&m| m as usize));
                            level.min(LEARNED_CEILING * residual)
                        })
                        .collect();
                    let mut sorted = levels.clone();
                    sorted.sort_by(f64::total_cmp);
                    (true, sorted[sorted.len() / 2], levels)
                }
                // Too few points for the residual estimator: none is
                // trusted, learned or not.
                (_, field) => {
                    let cloud_level = field.as_ref().map_or(0.0, |f| f.cloud_level());
                    let levels: Vec<f64> = plan
                        .patches
                        .iter()
                        .map(|p| {
                            field.as_ref().map_or(cloud_level, |f| {
                                f.level_of(p.members.iter().map(|&m| m as usize))
                            })
                        })
                        .collect();
                    (field.is_some(), cloud_level, levels)
                }
            };
            let bound = table.as_ref().map_or(
                hybridpf_model::inference::PAPER_SCHEDULE.bound_sigmas,
                |t| t.bound_sigmas,
            );
            // α is one for the cloud, at the whole cloud's level: α per
            // patch from the table (or at the median patch's level) scored
            // worse on clouds whose noise grows across them
            // (docs/training.md). The bound and the magnification follow
            // each patch's own level.
            let schedule = schedule_for(table.as_ref(), cloud_level, points.len(), *iterations);
            let iterations = schedule.iterations;
            // Like α, the steps follow the whole cloud's level.
            let velocity_steps = table.as_ref().map_or(0, |t| t.velocity_steps(cloud_level));
            let noise_scale = table.as_ref().and_then(|t| t.noise_scale);
            let quiet_gain = table.as_ref().and_then(|t| t.quiet_gain);
            let level_after_step = level_after_step(table.as_ref());
            let steps = levels
                .iter()
                .map(|&level| match estimated {
                    // Too few points to estimate anything: no bound, as is.
                    false => PatchStep {
                        level: Some(level as f32),
                        level_after_step,
                        ..PatchStep::unbounded(schedule.alpha)
                    },
                    true => PatchStep {
                        alpha: schedule.alpha,
                        velocity_steps,
                        max_displacement: bound.map_or(f32::INFINITY, |b| (b * level) as f32),
                        scale: noise_scale.map_or(1.0, |n| n.factor(level) as f32),
                        gain: quiet_gain.map_or(1.0, |q| q.gain(level, points.len()) as f32),
                        level: Some(level as f32),
                        level_after_step,
                    },
                })
                .collect();
            PlannedSteps {
                iterations,
                steps,
                levels,
                cloud_level: Some(cloud_level),
            }
        }
    }
}

/// The share of a patch's level a network that reads it is told is left
/// after each step: the model's table's, else the paper table's.
fn level_after_step(table: Option<&ScheduleTable>) -> f32 {
    table
        .unwrap_or(&hybridpf_model::inference::PAPER_SCHEDULE)
        .level_after_step as f32
}

/// Filters `points` patch by patch, in batches of `batch` patches, calling
/// `progress(done, total)` after each batch. Returns one position per input
/// point, in input order, and the steps each patch took.
pub fn filter_positions(
    points: &[[f64; 3]],
    config: &PatchConfig,
    denoiser: &mut dyn PatchDenoiser,
    rule: &StepRule,
    batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(Vec<[f64; 3]>, PlannedSteps), DenoiseError> {
    filter_core(
        points,
        points.len(),
        config,
        denoiser,
        rule,
        batch,
        progress,
    )
}

/// [`filter_positions`] answering for `points[..core]` only (the rest is a
/// tile's halo: read by patches, not planned for, returned as is).
pub fn filter_core(
    points: &[[f64; 3]],
    core: usize,
    config: &PatchConfig,
    denoiser: &mut dyn PatchDenoiser,
    rule: &StepRule,
    batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(Vec<[f64; 3]>, PlannedSteps), DenoiseError> {
    if core == 0 {
        // Nothing selected (e.g. no point of the classes asked for): every
        // point stays where it is.
        let planned = PlannedSteps {
            iterations: 0,
            steps: Vec::new(),
            levels: Vec::new(),
            cloud_level: None,
        };
        return Ok((points.to_vec(), planned));
    }
    let plan = PatchPlan::with_core(points, config, core);
    let total = plan.patches.len();
    let inputs: Vec<Vec<[f32; 3]>> = (0..total).map(|p| plan.patch_input(points, p)).collect();
    let learned = learned_levels(denoiser.levels().as_deref(), rule, &inputs);
    let planned = plan_steps_with(points, &plan, rule, learned.as_deref());
    let mut outputs = Vec::with_capacity(total);
    let batch = batch.max(1);
    for (chunk, steps) in inputs.chunks(batch).zip(planned.steps.chunks(batch)) {
        let out = denoiser.denoise(chunk, planned.iterations, steps)?;
        if out.len() != chunk.len() {
            return Err(DenoiseError::WrongBatch {
                expected: chunk.len(),
                got: out.len(),
            });
        }
        outputs.extend(out);
        progress(outputs.len(), total);
    }
    Ok((plan.stitch(points, &inputs, &outputs), planned))
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Shrink(f32);

    impl PatchDenoiser for Shrink {
        fn levels(&self) -> Option<Arc<dyn PatchLevels>> {
            None
        }

        fn denoise(
            &mut self,
            patches: &[Vec<[f32; 3]>],
            _iterations: usize,
            _steps: &[PatchStep],
        ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
            Ok(patches
                .iter()
                .map(|p| p.iter().map(|q| q.map(|v| v * self.0)).collect())
                .collect())
        }
    }

    #[test]
    fn identity_returns_every_point_unchanged_in_order() {
        let pts: Vec<[f64; 3]> = (0..2500)
            .map(|i| [(i as f64).sin(), (i as f64 * 0.37).cos(), i as f64 * 1e-3])
            .collect();
        let mut calls = Vec::new();
        let out = filter_positions(
            &pts,
            &PatchConfig {
                patch_size: 100,
                coverage: 2.0,
            },
            &mut Identity,
            &StepRule::Fixed(StepSchedule::default()),
            7,
            &mut |d, t| calls.push((d, t)),
        )
        .unwrap()
        .0;
        assert_eq!(out, pts);
        assert_eq!(calls.last().map(|c| c.0), calls.last().map(|c| c.1));
    }

    #[test]
    fn results_come_from_the_owner_patch() {
        let pts: Vec<[f64; 3]> = (0..900)
            .map(|i| [(i % 30) as f64, (i / 30) as f64, 0.0])
            .collect();
        let config = PatchConfig {
            patch_size: 50,
            coverage: 3.0,
        };
        let out = filter_positions(
            &pts,
            &config,
            &mut Shrink(0.5),
            &StepRule::Fixed(StepSchedule::default()),
            4,
            &mut |_, _| {},
        )
        .unwrap()
        .0;
        let plan = PatchPlan::new(&pts, &config);
        for (i, p) in out.iter().enumerate() {
            // Shrinking towards the seed by half: the result is the midpoint of point and its owner's seed.
            let seed = pts[plan.patches[plan.owner(i).patch as usize].seed as usize];
            let want = [0, 1, 2].map(|a| (pts[i][a] + seed[a]) / 2.0);
            assert!(
                (0..3).all(|a| (p[a] - want[a]).abs() < 1e-5),
                "{i}: {p:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn auto_steps_bound_each_patch_by_its_level_and_leave_tiny_clouds_unbounded() {
        let mut table = hybridpf_model::inference::PAPER_SCHEDULE.clone();
        let quiet = hybridpf_model::QuietGain {
            level: 0.003,
            points: 10_000,
            power: 3.0,
        };
        table.quiet_gain = Some(quiet);
        let rule = StepRule::Auto {
            table: Some(table.clone()),
            iterations: None,
        };
        let config = PatchConfig {
            patch_size: 100,
            coverage: 2.0,
        };
        // A flat grid with noise growing along x: every patch bounded by
        // the table's multiple of its own level, and the noisy end more.
        let mut rng = 12345u64;
        let mut noise = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((rng >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let pts: Vec<[f64; 3]> = (0..4000)
            .map(|i| {
                let (x, y) = ((i % 80) as f64 / 40.0 - 1.0, (i / 80) as f64 / 40.0 - 0.6);
                [x, y, 0.02 * (x + 1.0) * noise()]
            })
            .collect();
        let plan = PatchPlan::new(&pts, &config);
        let planned = plan_steps(&pts, &plan, &rule);
        assert_eq!(planned.steps.len(), plan.patches.len());
        let bound = table.bound_sigmas.unwrap();
        for (step, level) in planned.steps.iter().zip(&planned.levels) {
            assert!((step.max_displacement as f64 - bound * level).abs() < 1e-6);
            // Each patch keeps the share of its move its own level earns.
            assert!((step.gain as f64 - quiet.gain(*level, pts.len())).abs() < 1e-6);
        }
        let (lo, hi) = planned.level_range();
        assert!(hi > 3.0 * lo, "{lo} {hi}");
        let gains: Vec<f32> = planned.steps.iter().map(|s| s.gain).collect();
        let median = planned.median_gain();
        assert!(gains.iter().any(|&g| g < median) && gains.iter().any(|&g| g > median));
        // Too few points for an estimate: the network runs unbounded.
        let tiny = &pts[..100];
        let plan_tiny = PatchPlan::new(tiny, &config);
        let planned = plan_steps(tiny, &plan_tiny, &rule);
        assert!(
            planned
                .steps
                .iter()
                .all(|s| s.max_displacement.is_infinite())
        );

        // Learned levels replace the residual estimator's, patch for patch,
        // up to LEARNED_CEILING × it; the cloud takes their median, and a
        // list of the wrong length is ignored.
        let residual = plan_steps(&pts, &plan, &rule).levels;
        let learned: Vec<f64> = (0..plan.patches.len())
            .map(|p| {
                if p % 3 == 0 {
                    0.5
                } else {
                    0.001 * (1 + p % 5) as f64
                }
            })
            .collect();
        let planned = plan_steps_with(&pts, &plan, &rule, Some(&learned));
        let want: Vec<f64> = learned
            .iter()
            .zip(&residual)
            .map(|(l, r)| l.min(LEARNED_CEILING * r))
            .collect();
        assert_eq!(planned.levels, want);
        assert!(want.iter().zip(&learned).any(|(w, l)| w == l));
        assert!(want.iter().zip(&learned).any(|(w, l)| w < l));
        let mut sorted = want.clone();
        sorted.sort_by(f64::total_cmp);
        assert_eq!(planned.cloud_level, Some(sorted[sorted.len() / 2]));
        for (step, level) in planned.steps.iter().zip(&want) {
            assert!((step.max_displacement as f64 - bound * level).abs() < 1e-6);
        }
        assert_eq!(
            plan_steps_with(&pts, &plan, &rule, Some(&learned[1..])),
            plan_steps(&pts, &plan, &rule)
        );
    }

    #[test]
    fn alpha_auto_asks_the_denoiser_for_learned_levels() {
        // A denoiser whose estimator reads every patch at 1 % and that moves
        // nothing: the plan takes its levels; a fixed rule never asks.
        use std::sync::atomic::{AtomicUsize, Ordering};
        struct Reads(AtomicUsize);
        impl PatchLevels for Reads {
            fn patch_levels(&self, patches: &[Vec<[f32; 3]>]) -> Option<Vec<f64>> {
                self.0.fetch_add(1, Ordering::Relaxed);
                Some(vec![0.01; patches.len()])
            }
        }
        struct Still(Arc<Reads>);
        impl PatchDenoiser for Still {
            fn denoise(
                &mut self,
                patches: &[Vec<[f32; 3]>],
                _iterations: usize,
                _steps: &[PatchStep],
            ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
                Ok(patches.to_vec())
            }
            fn levels(&self) -> Option<Arc<dyn PatchLevels>> {
                Some(self.0.clone())
            }
        }
        // A grid with noise across it the residual estimator reads well
        // above 1 %, so the learned 1 % is under its ceiling.
        let mut state = 99u64;
        let pts: Vec<[f64; 3]> = (0..3000)
            .map(|i| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let z = ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.2;
                [(i % 60) as f64 / 30.0, (i / 60) as f64 / 30.0, z]
            })
            .collect();
        let config = PatchConfig {
            patch_size: 200,
            coverage: 1.5,
        };
        let auto = StepRule::Auto {
            table: None,
            iterations: None,
        };
        let residual = plan_steps(&pts, &PatchPlan::new(&pts, &config), &auto);
        assert!(residual.levels.iter().all(|&l| LEARNED_CEILING * l > 0.01));
        let reads = Arc::new(Reads(AtomicUsize::new(0)));
        let mut still = Still(reads.clone());
        let (out, planned) =
            filter_positions(&pts, &config, &mut still, &auto, 8, &mut |_, _| {}).unwrap();
        assert_eq!(out, pts);
        assert_eq!(reads.0.load(Ordering::Relaxed), 1);
        assert_eq!(planned.cloud_level, Some(0.01));
        assert!(planned.levels.iter().all(|&l| l == 0.01));
        filter_positions(
            &pts,
            &config,
            &mut still,
            &StepRule::Fixed(StepSchedule::default()),
            8,
            &mut |_, _| {},
        )
        .unwrap();
        assert_eq!(reads.0.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn a_short_batch_is_an_error() {
        struct Lossy;
        impl PatchDenoiser for Lossy {
            fn levels(&self) -> Option<Arc<dyn PatchLevels>> {
                None
            }

            fn denoise(
                &mut self,
                patches: &[Vec<[f32; 3]>],
                _iterations: usize,
                _steps: &[PatchStep],
            ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
                Ok(patches[1..].to_vec())
            }
        }
        let pts = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let err = filter_positions(
            &pts,
            &PatchConfig {
                patch_size: 2,
                coverage: 2.0,
            },
            &mut Lossy,
            &StepRule::Fixed(StepSchedule::default()),
            8,
            &mut |_, _| {},
        );
        assert!(matches!(err, Err(DenoiseError::WrongBatch { .. })));
    }
}
