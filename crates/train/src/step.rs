//! One optimisation step: L_H = λ·L_S + L_L (model-spec §3.3).
//!
//! * L_S (EMD): x̃1 = x_t + s on all points; a bijection to x1 per patch,
//!   solved on CPU threads (exact, or by an auction within 0.1 % of the
//!   optimum: [`Assignment`]); mean matched (non-squared) distance, the
//!   matching held constant for the gradient.
//! * L_S (L2, the HybridPFv2 ablation): mean ‖s − (x1 − x_t)‖².
//! * L_L as StraightPCF's VelocityModule: D_L on 128 random points (shared by
//!   the batch), mean ‖v − (x1 − x0)‖² / 0.01.
//! * Distillation (`--teacher`, not in the paper): + μ · mean ‖F_L − F_L^teacher‖²
//!   / mean ‖F_L^teacher‖² over every point's E_L features, the teacher run
//!   without autodiff on the same x_t.
//!
//! Where E_L's first two layers are frozen (a distillation, `--long
//! freeze`), they, their graphs and the teacher's features depend on the
//! batch alone: [`compute_ahead`] runs them with the CPU inference kernels
//! on the batch producer's thread, while the previous step runs ([`Ahead`]).

use std::time::{Duration, Instant};

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use hybridpf_model::HybridPf;
use hybridpf_model::cpu::Rows;
use hybridpf_model::cpu_forward::{LongFrontRows, long_front_rows, third_layer_rows};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::data::Batch;
use crate::{auction, emd};

/// Points the LongModule loss decodes per patch (StraightPCF).
const LONG_LOSS_POINTS: usize = 128;
/// StraightPCF's `dsm_sigma` divisor of L_L.
const LONG_LOSS_SCALE: f32 = 0.01;

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum ShortLoss {
    /// Exact earth mover's distance (HybridPF).
    Emd,
    /// Index-paired L2 (the HybridPFv2 ablation).
    L2,
}

/// How the EMD loss finds its matching.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Assignment {
    /// Shortest augmenting paths on the dense cost matrix ([`emd`]).
    Exact,
    /// The ε-scaling auction, mean distance within 0.1 % of the optimum
    /// ([`auction`]); 10.7× faster on the shipped recipe's patches (model card).
    Auction,
}

impl Assignment {
    /// Runs from before the choice used the exact solver.
    pub fn before_the_choice() -> Self {
        Assignment::Exact
    }

    pub fn matching(self, a: &[[f32; 3]], b: &[[f32; 3]]) -> Vec<usize> {
        match self {
            Assignment::Exact => emd::assignment(a, b),
            Assignment::Auction => auction::assignment(a, b, auction::DEFAULT_TOLERANCE).0,
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct LossOptions {
    pub short: ShortLoss,
    pub assignment: Assignment,
    /// λ in L_H = λ·L_S + L_L.
    pub lambda: f32,
    /// Train the LongModule too (false: it is frozen and L_L is skipped).
    pub train_long: bool,
    /// μ of a distillation: the feature loss (mean squared error relative
    /// to the teacher features' mean square) enters L_H as μ times itself.
    pub distill_weight: f32,
}

/// A distillation's teacher: a full model whose E_L features the student's
/// cheaper E_L learns to reproduce (runs without autodiff).
pub struct Teacher {
    pub model: HybridPf,
    /// μ ([`LossOptions::distill_weight`]).
    pub weight: f32,
}

/// What a step whose E_L first two layers are frozen takes from ahead.
pub struct Ahead {
    /// Those layers' outputs on x_t, and the graphs.
    pub front: LongFrontRows,
    /// The teacher's E_L features on x_t (distillation only), at the
    /// points `teacher_at` where given (one patch of them, in that order).
    pub teacher: Option<Rows>,
    /// A sampled distillation's points: rows `patch · N + i` of the batch.
    pub teacher_at: Option<Vec<usize>>,
    /// The teacher's part of the time [`compute_ahead`] took.
    pub teacher_time: Duration,
}

/// [`Ahead`] for `batch`: `frozen` is a plain copy of the student (only its
/// frozen E_L first two layers are read). A distilled student's first two
/// E_L layers are the teacher's, frozen ([`HybridPf::with_cheap_layers`]),
/// so the teacher runs only its third layer, on the student's outputs, at
/// the points `teacher_at` where given ([`sampled_points`]).
pub fn compute_ahead(
    frozen: &HybridPf,
    teacher: Option<&HybridPf>,
    teacher_at: Option<Vec<usize>>,
    batch: &Batch,
) -> Ahead {
    let x = Rows {
        values: batch.interpolated.clone(),
        b: batch.patches,
        n: batch.patch_size,
        c: 3,
    };
    let front = long_front_rows(frozen, &x);
    let started = Instant::now();
    let teacher = teacher
        .map(|t| third_layer_rows(&t.long_encoder, &front.h1, &front.h2, teacher_at.as_deref()));
    Ahead {
        front,
        teacher,
        teacher_at,
        teacher_time: started.elapsed(),
    }
}

/// `points` distinct random points of each of a batch's patches, drawn from
/// the run's seed and the batch's index (a resumed run draws the same):
/// rows `patch · patch_size + i`, ascending.
pub fn sampled_points(
    seed: u64,
    index: u64,
    patches: usize,
    patch_size: usize,
    points: usize,
) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.rotate_left(32) ^ 0xd157_111d);
    (0..patches)
        .flat_map(|p| {
            let mut picked = sample(&mut rng, patch_size, points.min(patch_size)).into_vec();
            picked.sort_unstable();
            picked.into_iter().map(move |i| p * patch_size + i)
        })
        .collect()
}

/// What one step measured.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StepStats {
    pub loss: f64,
    pub short_loss: f64,
    /// EMD of the step's input x_t to x1 (what L_S^EMD would be with s = 0);
    /// EMD loss only, on steps that ask for it (`None` on the others).
    pub input_emd: Option<f64>,
    pub long_loss: f64,
    /// Distillation only: the student's E_L feature error relative to the teacher's.
    pub distill_loss: f64,
    #[serde(serialize_with = "ms")]
    pub forward: Duration,
    #[serde(serialize_with = "ms")]
    pub emd: Duration,
    #[serde(serialize_with = "ms")]
    pub backward: Duration,
    /// The teacher's forward pass (distillation only).
    #[serde(serialize_with = "ms")]
    pub teacher: Duration,
}

fn ms<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(d.as_secs_f64() * 1e3)
}

/// Runs forward, loss, backward and one Adam update; returns the updated
/// model. `ahead`: E_L's frozen first two layers' outputs (required when the
/// LongModule does not train) and the teacher's features (which make the
/// step a distillation's).
pub fn train_step(
    model: HybridPf,
    optimizer: &mut ModuleOptimizer,
    lr: f64,
    batch: &Batch,
    options: LossOptions,
    ahead: Option<&Ahead>,
    step: u64,
    measure_input: bool,
    device: &Device,
) -> (HybridPf, StepStats) {
    let (b, n) = (batch.patches, batch.patch_size);
    let tensor = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [b, n, 3]), device);
    let x_t = tensor(&batch.interpolated);
    let mut stats = StepStats::default();

    let started = Instant::now();
    let levels: Option<Vec<f32>> = model
        .noise_input
        .then(|| batch.drawn.iter().map(|d| d.told_level()).collect());
    let levels = levels.as_deref();
    let out = match ahead {
        Some(ahead) => {
            model.forward_from_long_front(x_t.clone(), ahead.front.to_tensors(device), levels)
        }
        None => model.forward(x_t.clone(), levels),
    };
    let predicted = x_t.clone() + out.score.clone();
    stats.forward = started.elapsed();

    let short = match options.short {
        ShortLoss::Emd => {
            let started = Instant::now();
            let values: Vec<f32> = predicted
                .clone()
                .detach()
                .into_data()
                .try_to_vec::<f32>()
                .expect("float32 predictions");
            let (target, input_emd) = matched_targets(
                &values,
                &batch.interpolated,
                &batch.clean,
                n,
                options.assignment,
                measure_input,
            );
            stats.input_emd = input_emd;
            stats.emd = started.elapsed();
            let d2 = (predicted - tensor(&target)).powf_scalar(2.0).sum_dim(2);
            (d2 + 1e-12).sqrt().mean()
        }
        ShortLoss::L2 => {
            let want = tensor(&batch.clean) - x_t.clone();
            (out.score - want).powf_scalar(2.0).sum_dim(2).mean()
        }
    };
    let mut loss = short.clone().mul_scalar(options.lambda);
    let mut long_loss = None;
    if options.train_long {
        let mut rng = ChaCha8Rng::seed_from_u64(step ^ 0x10a6_1055);
        let picked: Vec<i64> = sample(&mut rng, n, LONG_LOSS_POINTS.min(n))
            .into_iter()
            .map(|i| i as i64)
            .collect();
        let count = picked.len();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(picked, [count]), device);
        let velocity = model
            .long_decoder
            .forward(out.long.features.clone().select(1, idx.clone()));
        let want = (tensor(&batch.clean) - tensor(&batch.noisy)).select(1, idx);
        let l = (velocity - want)
            .powf_scalar(2.0)
            .sum_dim(2)
            .mean()
            .div_scalar(LONG_LOSS_SCALE);
        loss = loss + l.clone();
        long_loss = Some(l);
    }

    let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
    let mut distill_loss = None;
    if let Some(ahead) = ahead
        && let Some(want) = &ahead.teacher
    {
        let scale = (want.values.iter().map(|v| (v * v) as f64).sum::<f64>()
            / want.values.len().max(1) as f64)
            .max(1e-12);
        let [b, n, c] = out.long.features.dims();
        let features = out.long.features.reshape([b * n, c]);
        let features = match &ahead.teacher_at {
            Some(at) => {
                let at: Vec<i64> = at.iter().map(|&r| r as i64).collect();
                let count = at.len();
                features.select(
                    0,
                    Tensor::<1, Int>::from_data(TensorData::new(at, [count]), device),
                )
            }
            None => features,
        };
        let [rows, _] = features.dims();
        let want =
            Tensor::<3>::from_data(TensorData::new(want.values.clone(), [1, rows, c]), device);
        let l = (features.reshape([1, rows, c]) - want)
            .powf_scalar(2.0)
            .mean()
            .div_scalar(scale as f32);
        loss = loss + l.clone().mul_scalar(options.distill_weight);
        distill_loss = Some(l);
        stats.teacher = ahead.teacher_time;
    }

    let started = Instant::now();
    stats.loss = scalar(loss.clone().detach());
    stats.short_loss = scalar(short.detach());
    stats.long_loss = long_loss.map(|l| scalar(l.detach())).unwrap_or(0.0);
    stats.distill_loss = distill_loss.map(|l| scalar(l.detach())).unwrap_or(0.0);
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    let model = optimizer.step(lr, model, grads);
    stats.backward = started.elapsed();
    (model, stats)
}

/// For every patch, x1 reordered by the optimal matching to the prediction;
/// and, when asked, the mean EMD of x_t to x1 over the batch.
fn matched_targets(
    predicted: &[f32],
    interpolated: &[f32],
    clean: &[f32],
    n: usize,
    assignment: Assignment,
    measure_input: bool,
) -> (Vec<f32>, Option<f64>) {
    let points =
        |v: &[f32]| -> Vec<[f32; 3]> { v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
    let per_patch: Vec<(Vec<f32>, Option<f64>)> = predicted
        .par_chunks(n * 3)
        .zip(clean.par_chunks(n * 3))
        .zip(interpolated.par_chunks(n * 3))
        .map(|((pred, x1), xt)| {
            let (pred, x1, xt) = (points(pred), points(x1), points(xt));
            let target = assignment
                .matching(&pred, &x1)
                .into_iter()
                .flat_map(|j| x1[j])
                .collect();
            // A second matching per patch, for the log only.
            let input = measure_input
                .then(|| emd::mean_matched_distance(&xt, &x1, &assignment.matching(&xt, &x1)));
            (target, input)
        })
        .collect();
    let input = measure_input
        .then(|| per_patch.iter().filter_map(|p| p.1).sum::<f64>() / per_patch.len().max(1) as f64);
    (per_patch.into_iter().flat_map(|p| p.0).collect(), input)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hybridpf_model::{CheapConv, HybridPfConfig};
    use rand::Rng;

    fn batch_of(values: &[f32], patches: usize, patch_size: usize) -> Batch {
        Batch {
            patches,
            patch_size,
            noisy: values.iter().map(|v| v * 1.1).collect(),
            clean: values.iter().map(|v| v * 0.9).collect(),
            interpolated: values.to_vec(),
            drawn: Vec::new(),
        }
    }

    fn random_values(seed: u64, len: usize) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..len).map(|_| rng.random_range(-0.2..0.2)).collect()
    }

    fn worst_difference(got: &[f32], want: &[f32]) -> f32 {
        assert_eq!(got.len(), want.len());
        got.iter()
            .zip(want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
    }

    /// The teacher's third layer on the student's (frozen, shared) first two
    /// layers' outputs is the teacher's own E_L, as the tensor ops compute it.
    #[test]
    fn the_teachers_features_from_the_students_first_layers_are_its_own() {
        let plain = Device::flex();
        let teacher = HybridPfConfig::lite().init(&plain);
        let student =
            teacher
                .clone()
                .with_cheap_layers(Some(CheapConv::new(Some(8), 8)), None, None);
        let values = random_values(3, 2 * 96 * 3);
        let ahead = compute_ahead(&student, Some(&teacher), None, &batch_of(&values, 2, 96));
        let x = Tensor::<3>::from_data(TensorData::new(values.clone(), [2, 96, 3]), &plain);
        let want = hybridpf_model::cpu::without_fused(|| teacher.long_features(x).0.features)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let got = ahead.teacher.expect("a teacher's features").values;
        let worst = worst_difference(&got, &want);
        assert!(worst < 1e-4, "{worst}");

        // Sampled: those points' rows.
        let at = sampled_points(7, 3, 2, 96, 20);
        let sampled = compute_ahead(
            &student,
            Some(&teacher),
            Some(at.clone()),
            &batch_of(&values, 2, 96),
        );
        let c = want.len() / (2 * 96);
        let want: Vec<f32> = at
            .iter()
            .flat_map(|&r| want[r * c..(r + 1) * c].to_vec())
            .collect();
        let worst = worst_difference(&sampled.teacher.expect("features").values, &want);
        assert!(worst < 1e-4, "{worst}");
    }

    #[test]
    fn sampled_points_are_distinct_per_patch_and_reproducible() {
        let at = sampled_points(29, 4356, 8, 1000, 250);
        assert_eq!(at.len(), 8 * 250);
        for (p, rows) in at.chunks_exact(250).enumerate() {
            assert!(
                rows.windows(2).all(|w| w[0] < w[1]),
                "ascending and distinct"
            );
            assert!(rows.iter().all(|r| r / 1000 == p), "within patch {p}");
        }
        assert_eq!(at, sampled_points(29, 4356, 8, 1000, 250));
        assert_ne!(at, sampled_points(29, 4357, 8, 1000, 250));
    }

    /// A step from the front computed ahead is the step that computes it.
    #[test]
    fn a_step_from_ahead_is_the_step_without() {
        let device = Device::flex().autodiff();
        let model = HybridPfConfig::lite().init(&device);
        let batch = batch_of(&random_values(5, 2 * 96 * 3), 2, 96);
        let options = LossOptions {
            short: ShortLoss::Emd,
            assignment: Assignment::Exact,
            lambda: 10.0,
            train_long: false,
            distill_weight: 1.0,
        };
        let ahead = compute_ahead(&model.valid(), None, None, &batch);
        let mut losses = Vec::new();
        for ahead in [None, Some(&ahead)] {
            let mut optimizer = burn::optim::AdamConfig::new().init();
            let (_, stats) = train_step(
                model.clone(),
                &mut optimizer,
                1e-4,
                &batch,
                options,
                ahead,
                0,
                true,
                &device,
            );
            losses.push([stats.loss as f32, stats.short_loss as f32]);
        }
        let worst = worst_difference(&losses[0], &losses[1]);
        assert!(worst < 1e-5 * losses[0][0].abs().max(1.0), "{losses:?}");
    }
}
