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

use std::time::{Duration, Instant};

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use hybridpf_model::HybridPf;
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
}

/// A distillation's teacher: a full model whose E_L features the student's
/// cheaper E_L learns to reproduce (runs without autodiff).
pub struct Teacher {
    pub model: HybridPf,
    /// μ: the feature loss (mean squared error relative to the features'
    /// mean square) enters L_H as μ times itself.
    pub weight: f32,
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

/// Runs forward, loss, backward and one Adam update; returns the updated model.
pub fn train_step(
    model: HybridPf,
    optimizer: &mut ModuleOptimizer,
    lr: f64,
    batch: &Batch,
    options: LossOptions,
    teacher: Option<&Teacher>,
    step: u64,
    measure_input: bool,
    device: &Device,
) -> (HybridPf, StepStats) {
    let (b, n) = (batch.patches, batch.patch_size);
    let tensor = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [b, n, 3]), device);
    let x_t = tensor(&batch.interpolated);
    let mut stats = StepStats::default();

    let started = Instant::now();
    let out = model.forward(x_t.clone());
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
    if let Some(teacher) = teacher {
        let started = Instant::now();
        let want = teacher_features(&teacher.model, &out.long);
        let scale = scalar(want.clone().powf_scalar(2.0).mean()).max(1e-12);
        let want = Tensor::from_inner(want);
        let l = (out.long.features - want)
            .powf_scalar(2.0)
            .mean()
            .div_scalar(scale as f32);
        loss = loss + l.clone().mul_scalar(teacher.weight);
        distill_loss = Some(l);
        stats.teacher = started.elapsed();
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

/// The teacher's E_L features for the student's input. A distilled
/// student's first two E_L layers are the teacher's, frozen (the student is
/// the teacher with cheaper layers, [`HybridPf::with_cheap_layers`]), so their
/// outputs are taken from the student's pass and only the teacher's third
/// layer runs (that layer is nearly all of the teacher's cost, so this is
/// for simplicity, not speed).
fn teacher_features(
    teacher: &HybridPf,
    student: &hybridpf_model::encoder::EncoderOutput,
) -> Tensor<3> {
    let encoder = &teacher.long_encoder;
    let (h1, h2) = (student.h1.clone().inner(), student.h2.clone().inner());
    let graph3 = hybridpf_model::knn::knn(h2.clone(), encoder.k3);
    encoder.conv3.forward(Tensor::cat(vec![h1, h2], 2), &graph3)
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

    #[test]
    fn the_teachers_features_from_the_students_first_layers_are_its_own() {
        let plain = Device::flex();
        let device = plain.clone().autodiff();
        let teacher = HybridPfConfig::lite().init(&plain);
        let student =
            teacher
                .clone()
                .with_cheap_layers(Some(CheapConv::new(Some(8), 8)), None, None);
        let student = student.to_device(&device);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let values: Vec<f32> = (0..2 * 96 * 3)
            .map(|_| rng.random_range(-0.2..0.2))
            .collect();
        let x = |d: &Device| Tensor::<3>::from_data(TensorData::new(values.clone(), [2, 96, 3]), d);
        let out = student.forward(x(&device));
        let got = teacher_features(&teacher, &out.long)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let want = teacher
            .long_features(x(&plain))
            .0
            .features
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(got.len(), want.len());
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(worst < 1e-4, "{worst}");
    }
}
