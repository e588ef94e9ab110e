//! The inference step (model-spec §4.3): N iterations of x ← x + α·s(x, E_L(x))
//! on each patch, every graph rebuilt at each step.

use std::sync::LazyLock;

use burn::prelude::*;

use crate::network::HybridPf;

/// Step size and step count.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StepSchedule {
    pub alpha: f32,
    pub iterations: usize,
}

impl Default for StepSchedule {
    /// The paper's setting up to 2 % noise.
    fn default() -> Self {
        Self {
            alpha: 0.8,
            iterations: 4,
        }
    }
}

impl StepSchedule {
    /// The schedule for an estimated noise level σ (fraction of the
    /// bounding-sphere radius) on a cloud of `points` points.
    ///
    /// The paper tunes α per noise level: 0.8 up to 2 %, 1.3 at 3 % for 10K
    /// points and 1.5 at 3 % for 50K, four steps throughout. Between 2 % and
    /// 3 % α is interpolated linearly in σ; the 3 % value is interpolated in
    /// log N between 10K and 50K (clamped outside). Above 3 % α stays at the
    /// 3 % value: the blind estimate reads high on sharp-edged shapes, and
    /// overshooting does more harm than an under-scaled step (a step of 2.0
    /// doubled the CD of a gear at 2 % noise).
    pub fn for_noise(sigma: f64, points: usize) -> Self {
        PAPER_SCHEDULE.for_noise(sigma, points)
    }
}

/// The paper's table (model-spec §4.3) as a [`ScheduleTable`]: the schedule
/// of every model whose description carries none.
pub static PAPER_SCHEDULE: LazyLock<ScheduleTable> = LazyLock::new(|| ScheduleTable {
    iterations: 4,
    bound_sigmas: default_bound_sigmas(),
    noise_scale: None,
    low_noise: None,
    quiet_gain: None,
    level_after_step: default_level_after_step(),
    alpha: vec![
        AlphaRow {
            points: 10_000,
            by_noise: vec![(0.02, 0.8), (0.03, 1.3)],
        },
        AlphaRow {
            points: 50_000,
            by_noise: vec![(0.02, 0.8), (0.03, 1.5)],
        },
    ],
});

/// Patch magnification by noise level: factor = `sigma` / the patch's
/// estimated level, clamped to [`min`, `max`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseScale {
    pub sigma: f64,
    pub min: f64,
    pub max: f64,
}

impl NoiseScale {
    /// The factor for a patch at estimated level `level`.
    pub fn factor(&self, level: f64) -> f64 {
        if level > 0.0 {
            (self.sigma / level).clamp(self.min, self.max)
        } else {
            self.max
        }
    }
}

/// The size of one velocity step (StraightPCF's VelocityModule takes four of ¼).
pub const VELOCITY_STEP: f32 = 0.25;

/// The steps of a quiet cloud: below noise level `below`, `velocity_steps`
/// Euler steps of [`VELOCITY_STEP`] along the LongModule's own velocity flow
/// (D_L(E_L(x)), StraightPCF's VelocityModule) first, then `iterations`
/// score steps instead of the table's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LowNoiseSteps {
    pub below: f64,
    pub velocity_steps: u32,
    pub iterations: usize,
}

/// How much of the network's move a patch keeps at its estimated noise
/// level σ̂: g = σ̂ᵖ / (σ̂ᵖ + εᵖ), p = `power`, ε = `level` on clouds of
/// `points` points and shrinking with the point spacing (as 1/√N) on others:
/// the network's error is a share of the spacing it sees. The network's
/// own error (its drift along the surface, its overshoot) does not shrink
/// with the noise, so on a quiet patch it is as large as the noise it takes
/// off; like a Wiener filter weighing a signal by its signal-to-noise ratio,
/// the move is kept in full where the noise dominates (g → 1) and blended
/// back towards the input where it does not (g = ½ at σ̂ = ε).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QuietGain {
    pub level: f64,
    pub points: usize,
    pub power: f64,
}

impl QuietGain {
    /// The share of the move kept by a patch at estimated level `sigma` of
    /// a cloud of `points` points. Clouds smaller than `points` are held at
    /// `level` (as α rows are held beyond the tuned sizes): how the
    /// network's error grows on sparser clouds was not measured.
    pub fn gain(&self, sigma: f64, points: usize) -> f64 {
        if sigma <= 0.0 {
            return 0.0;
        }
        let level = self.level * (self.points as f64 / points.max(self.points) as f64).sqrt();
        let r = (sigma / level).powf(self.power);
        if r.is_finite() { r / (1.0 + r) } else { 1.0 }
    }
}

/// The displacement bound of tables that name none, in estimated σ.
pub const DEFAULT_BOUND_SIGMAS: f64 = 3.0;

fn default_level_after_step() -> f64 {
    0.5
}

fn is_default_level_after_step(share: &f64) -> bool {
    *share == default_level_after_step()
}

fn default_bound_sigmas() -> Option<f64> {
    Some(DEFAULT_BOUND_SIGMAS)
}

/// The most steps a schedule or a request may ask for.
pub const MAX_ITERATIONS: usize = 32;

/// A model's own `alpha=auto` schedule, shipped in its description: the step
/// count and α at knots of the noise level, per cloud size, tuned on training
/// shapes. Models without one follow the paper's table
/// ([`PAPER_SCHEDULE`]), which was tuned for the paper's network;
/// ours is trained to predict the whole displacement to the surface, so it
/// wants fewer, larger steps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScheduleTable {
    pub iterations: usize,
    /// How far a point may move in all, in multiples of its patch's
    /// estimated noise level (`None`: no bound). Normal noise of per-axis σ
    /// puts a point further than 3σ from the surface once in 370, so a
    /// bound of a few σ costs a correct estimate little, and stops the
    /// network from pulling points across thin walls and blades or moving a
    /// clean cloud. Tables written before the bound existed get the default.
    #[serde(default = "default_bound_sigmas")]
    pub bound_sigmas: Option<f64>,
    /// Magnify (or shrink) each patch so that its estimated noise level
    /// looks like this one (the network's training noise), within
    /// `scale_range`; `None`: patches as they are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_scale: Option<NoiseScale>,
    /// Other steps for quiet clouds (`None`: the same steps at every level).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub low_noise: Option<LowNoiseSteps>,
    /// Shrink the moves of quiet patches towards their input (`None`: every
    /// patch moves as the network steps it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quiet_gain: Option<QuietGain>,
    /// For a network that reads each patch's noise level: the share of the
    /// level it is told is left after each score step (the first step is
    /// told the patch's estimated level). Unused by other networks.
    #[serde(
        default = "default_level_after_step",
        skip_serializing_if = "is_default_level_after_step"
    )]
    pub level_after_step: f64,
    /// One row per tuned cloud size, `points` ascending. α is interpolated
    /// in log N between neighbouring rows (as the paper scales its 3 % step
    /// between 10K and 50K) and held beyond the first and last.
    pub alpha: Vec<AlphaRow>,
}

/// α at knots of the noise level for clouds of `points` points.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlphaRow {
    pub points: usize,
    /// (σ, α) knots, σ ascending (fractions of the bounding-sphere radius);
    /// α is interpolated linearly in σ between knots and held outside them.
    pub by_noise: Vec<(f64, f64)>,
}

impl AlphaRow {
    fn at(&self, sigma: f64) -> f64 {
        let knots = &self.by_noise;
        match knots.iter().position(|&(s, _)| s >= sigma) {
            None => knots.last().map_or(0.8, |k| k.1),
            Some(0) => knots[0].1,
            Some(i) => {
                let ((s0, a0), (s1, a1)) = (knots[i - 1], knots[i]);
                a0 + (sigma - s0) / (s1 - s0) * (a1 - a0)
            }
        }
    }
}

impl ScheduleTable {
    /// The schedule at an estimated noise level σ on a cloud of `points` points.
    pub fn for_noise(&self, sigma: f64, points: usize) -> StepSchedule {
        let rows = &self.alpha;
        let ln = |n: usize| (n.max(1) as f64).ln();
        let alpha = match rows.iter().position(|r| r.points >= points) {
            None => rows.last().map_or(0.8, |r| r.at(sigma)),
            Some(0) => rows[0].at(sigma),
            Some(i) => {
                let (lo, hi) = (&rows[i - 1], &rows[i]);
                let t = (ln(points) - ln(lo.points)) / (ln(hi.points) - ln(lo.points));
                lo.at(sigma) + t * (hi.at(sigma) - lo.at(sigma))
            }
        };
        StepSchedule {
            alpha: alpha as f32,
            iterations: self
                .low_noise_at(sigma)
                .map_or(self.iterations, |l| l.iterations),
        }
    }

    /// The velocity steps at an estimated noise level σ.
    pub fn velocity_steps(&self, sigma: f64) -> u32 {
        self.low_noise_at(sigma).map_or(0, |l| l.velocity_steps)
    }

    fn low_noise_at(&self, sigma: f64) -> Option<LowNoiseSteps> {
        self.low_noise.filter(|l| sigma < l.below)
    }

    /// Why the table cannot be used, if it cannot.
    pub fn check(&self) -> Result<(), String> {
        if self.iterations == 0 || self.iterations > MAX_ITERATIONS {
            return Err(format!(
                "{} iterations (1 to {MAX_ITERATIONS})",
                self.iterations
            ));
        }
        if self.noise_scale.is_some_and(|n| {
            !(n.sigma.is_finite()
                && n.sigma > 0.0
                && n.min > 0.0
                && n.min <= n.max
                && n.max.is_finite())
        }) {
            return Err("noise_scale needs σ > 0 and 0 < min ≤ max".into());
        }
        if self
            .bound_sigmas
            .is_some_and(|b| !(b.is_finite() && b > 0.0))
        {
            return Err("the displacement bound must be a positive number of σ".into());
        }
        if self.quiet_gain.is_some_and(|q| {
            !(q.level.is_finite()
                && q.level > 0.0
                && q.points > 0
                && q.power.is_finite()
                && q.power > 0.0)
        }) {
            return Err("quiet_gain needs a level > 0 at points > 0 and a power > 0".into());
        }
        if let Some(l) = self.low_noise {
            if !(l.below.is_finite() && l.below > 0.0) {
                return Err("low_noise needs a level below which it applies".into());
            }
            if l.iterations == 0
                || l.iterations > MAX_ITERATIONS
                || l.velocity_steps as usize > MAX_ITERATIONS
            {
                return Err(format!(
                    "low_noise: 1 to {MAX_ITERATIONS} score steps and at most {MAX_ITERATIONS} velocity steps"
                ));
            }
        }
        if !(self.level_after_step.is_finite() && (0.0..=1.0).contains(&self.level_after_step)) {
            return Err("level_after_step is a share of the level, 0 to 1".into());
        }
        if self.alpha.is_empty() {
            return Err("no α rows".into());
        }
        if self.alpha.first().is_some_and(|r| r.points == 0)
            || self.alpha.windows(2).any(|w| w[0].points >= w[1].points)
        {
            return Err("α rows must have ascending point counts of at least 1".into());
        }
        for row in &self.alpha {
            if row.by_noise.is_empty() {
                return Err(format!("no α knots for {} points", row.points));
            }
            if row
                .by_noise
                .iter()
                .any(|&(s, a)| !(s.is_finite() && s >= 0.0 && a.is_finite() && a > 0.0))
            {
                return Err("α knots need finite σ ≥ 0 and α > 0".into());
            }
            if row.by_noise.windows(2).any(|w| w[0].0 >= w[1].0) {
                return Err("α knots must have ascending σ".into());
            }
        }
        Ok(())
    }
}

/// The `alpha=auto` schedule at an estimated noise level σ on a cloud of
/// `points` points: the model's `table`, else the paper's; `iterations`
/// overrides the step count.
pub fn schedule_for(
    table: Option<&ScheduleTable>,
    sigma: f64,
    points: usize,
    iterations: Option<usize>,
) -> StepSchedule {
    let schedule = table.unwrap_or(&PAPER_SCHEDULE).for_noise(sigma, points);
    StepSchedule {
        iterations: iterations.unwrap_or(schedule.iterations),
        ..schedule
    }
}

/// How one patch is stepped: its step size, and how far any of its points
/// may move in all (unit-sphere units; `f32::INFINITY`: no bound).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PatchStep {
    pub alpha: f32,
    pub max_displacement: f32,
    /// The patch is magnified by this factor before the network sees it
    /// (and its result shrunk back), so that its noise looks like the noise
    /// the network was trained on; 1: as it is.
    pub scale: f32,
    /// Velocity steps before the score steps ([`LowNoiseSteps`]).
    pub velocity_steps: u32,
    /// The share of its move each point keeps after the last step
    /// ([`QuietGain`]); 1: all of it.
    pub gain: f32,
    /// The patch's estimated noise level (unit-sphere units, RMS per
    /// coordinate, in its own frame), which a network that reads the level
    /// is told at the first score step; `None`: not estimated (a fixed α).
    pub level: Option<f32>,
    /// The share of the level such a network is told is left after each
    /// score step ([`ScheduleTable::level_after_step`]).
    pub level_after_step: f32,
}

impl PatchStep {
    /// A step of `alpha` with no bound on the displacement, unscaled, no velocity steps.
    pub fn unbounded(alpha: f32) -> Self {
        Self {
            alpha,
            max_displacement: f32::INFINITY,
            scale: 1.0,
            velocity_steps: 0,
            gain: 1.0,
            level: None,
            level_after_step: default_level_after_step() as f32,
        }
    }
}

/// Denoises patches `x` [B, N, 3] (seed-centred, unit-sphere units).
pub fn denoise(model: &HybridPf, x: Tensor<3>, schedule: StepSchedule) -> Tensor<3> {
    let mut x = x;
    for _ in 0..schedule.iterations {
        let score = model.score(x.clone());
        x = x + score.mul_scalar(schedule.alpha);
    }
    x
}

/// Denoises patches `x` [B, N, 3] with one [`PatchStep`] per patch: its
/// velocity steps, then `iterations` score steps; after
/// every step each point's displacement from where it started is shortened
/// to its patch's bound where it is longer (a point the network pushes far
/// beyond the noise level, as on thin walls and blades, stops at the bound).
pub fn denoise_patches(
    model: &HybridPf,
    x: Tensor<3>,
    iterations: usize,
    steps: &[PatchStep],
) -> Tensor<3> {
    let [b, _, _] = x.dims();
    assert_eq!(steps.len(), b, "one step per patch");
    let device = x.device();
    let column =
        |values: Vec<f32>| Tensor::<3>::from_data(TensorData::new(values, [b, 1, 1]), &device);
    let alpha = column(steps.iter().map(|s| s.alpha).collect());
    let bounded = steps.iter().any(|s| s.max_displacement.is_finite());
    // The bound applies in the magnified frame, so it is magnified too.
    let bound = column(
        steps
            .iter()
            .map(|s| (s.max_displacement * s.scale).min(f32::MAX))
            .collect(),
    );
    let scaled = steps.iter().any(|s| s.scale != 1.0);
    let scale = column(steps.iter().map(|s| s.scale).collect());
    // Velocity steps first, in the patch's own frame (the LongModule was
    // trained on unmagnified patches); a patch with fewer steps than the
    // batch's most is held still by a zero step.
    let start = if scaled {
        x.clone() * scale.clone()
    } else {
        x.clone()
    };
    let mut x = x;
    let most = steps.iter().map(|s| s.velocity_steps).max().unwrap_or(0);
    for i in 0..most {
        let size = column(
            steps
                .iter()
                .map(|s| {
                    if s.velocity_steps > i {
                        VELOCITY_STEP
                    } else {
                        0.0
                    }
                })
                .collect(),
        );
        x = x.clone() + model.velocity(x) * size;
    }
    // The bound counts from where the points started, velocity steps included.
    let limit = |x: Tensor<3>| {
        if !bounded {
            return x;
        }
        let moved = x - start.clone();
        let length = (moved.clone() * moved.clone()).sum_dim(2).sqrt(); // [B, N, 1]
        let shrink = (bound.clone() / length.clamp_min(1e-12)).clamp_max(1.0);
        start.clone() + moved * shrink
    };
    let mut x = if scaled { x * scale.clone() } else { x };
    if most > 0 {
        x = limit(x);
    }
    // A network that reads the level is told each patch's, in the frame it
    // sees (magnified with the patch), and less of it after each step.
    let mut levels: Option<Vec<f32>> = model.noise_input.then(|| {
        steps
            .iter()
            .map(|s| {
                s.level
                    .expect("a level per patch for a network that reads it (ModelDenoiser checks)")
                    * s.scale
            })
            .collect()
    });
    for _ in 0..iterations {
        let score = model.score_at(x.clone(), levels.as_deref());
        x = limit(x + score * alpha.clone());
        if let Some(levels) = levels.as_mut() {
            for (level, s) in levels.iter_mut().zip(steps) {
                *level *= s.level_after_step;
            }
        }
    }
    if steps.iter().any(|s| s.gain != 1.0) {
        let gain = column(steps.iter().map(|s| s.gain).collect());
        x = start.clone() + (x - start) * gain;
    }
    if scaled { x / scale } else { x }
}

/// StraightPCF's VelocityModule inference with the LongModule alone: `steps`
/// Euler steps of `step_size` along D_L(E_L(x)) (the VM uses 4 × ¼).
/// Returns x₀ … x_steps.
pub fn integrate_velocity(
    model: &HybridPf,
    x: Tensor<3>,
    steps: usize,
    step_size: f32,
) -> Vec<Tensor<3>> {
    let mut trajectory = vec![x.clone()];
    let mut x = x;
    for _ in 0..steps {
        x = x.clone() + model.velocity(x).mul_scalar(step_size);
        trajectory.push(x.clone());
    }
    trajectory
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_follows_the_paper_table() {
        assert_eq!(
            StepSchedule::for_noise(0.01, 10_000),
            StepSchedule {
                alpha: 0.8,
                iterations: 4
            }
        );
        assert_eq!(StepSchedule::for_noise(0.02, 50_000).alpha, 0.8);
        assert!((StepSchedule::for_noise(0.03, 10_000).alpha - 1.3).abs() < 1e-6);
        assert!((StepSchedule::for_noise(0.03, 50_000).alpha - 1.5).abs() < 1e-6);
        let mid = StepSchedule::for_noise(0.025, 10_000).alpha;
        assert!(mid > 0.8 && mid < 1.3);
        assert!((StepSchedule::for_noise(0.2, 10_000).alpha - 1.3).abs() < 1e-6);
    }

    fn row(points: usize, by_noise: &[(f64, f64)]) -> AlphaRow {
        AlphaRow {
            points,
            by_noise: by_noise.to_vec(),
        }
    }

    #[test]
    fn magnification_brings_quiet_patches_to_the_training_noise_within_its_range() {
        let scale = NoiseScale {
            sigma: 0.02,
            min: 1.0,
            max: 4.0,
        };
        assert_eq!(scale.factor(0.01), 2.0);
        assert_eq!(scale.factor(0.001), 4.0);
        assert_eq!(scale.factor(0.0), 4.0);
        assert_eq!(scale.factor(0.05), 1.0);
    }

    #[test]
    fn a_model_table_interpolates_in_noise_and_cloud_size_and_holds_outside() {
        let table = ScheduleTable {
            iterations: 2,
            bound_sigmas: Some(3.0),
            noise_scale: None,
            low_noise: None,
            quiet_gain: None,
            level_after_step: 0.5,
            alpha: vec![
                row(10_000, &[(0.01, 0.6), (0.02, 0.8), (0.03, 1.6)]),
                row(50_000, &[(0.01, 0.6), (0.03, 2.0)]),
            ],
        };
        assert_eq!(table.check(), Ok(()));
        let at = |s: f64, n: usize| table.for_noise(s, n).alpha;
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert_eq!(at(0.0, 10_000), 0.6);
        assert_eq!(at(0.01, 10_000), 0.6);
        assert!(close(at(0.015, 10_000), 0.7));
        assert_eq!(at(0.02, 10_000), 0.8);
        assert!(close(at(0.025, 10_000), 1.2));
        assert_eq!(at(0.5, 10_000), 1.6);
        // Smaller and larger clouds take the nearest row.
        assert_eq!(at(0.03, 1_000), 1.6);
        assert_eq!(at(0.03, 1_000_000), 2.0);
        assert!(close(at(0.02, 50_000), 1.3));
        // Halfway in log N between the rows.
        let mid = (10_000f64 * 50_000.0).sqrt() as usize;
        assert!((at(0.03, mid) - 1.8).abs() < 1e-3);
        assert_eq!(table.for_noise(0.02, 10_000).iterations, 2);
        // A table written before the bound existed gets the default one.
        let old: ScheduleTable = serde_json::from_str(
            r#"{"iterations": 2, "alpha": [{"points": 10000, "by_noise": [[0.01, 0.8]]}]}"#,
        )
        .unwrap();
        assert_eq!(old.bound_sigmas, Some(DEFAULT_BOUND_SIGMAS));
        let good = row(10_000, &[(0.01, 1.0)]);
        for bad in [
            ScheduleTable {
                iterations: 0,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![good.clone()],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![],
            },
            ScheduleTable {
                iterations: MAX_ITERATIONS + 1,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![good.clone()],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![row(0, &[(0.01, 1.0)]), good.clone()],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![row(10_000, &[])],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![good.clone(), good.clone()],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![row(10_000, &[(0.02, 1.0), (0.01, 1.0)])],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![row(10_000, &[(0.01, -1.0)])],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![row(10_000, &[(f64::NAN, 1.0)])],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: Some(NoiseScale {
                    sigma: 0.02,
                    min: 2.0,
                    max: 1.0,
                }),
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![good.clone()],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: Some(0.0),
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 0.5,
                alpha: vec![good.clone()],
            },
            ScheduleTable {
                iterations: 2,
                bound_sigmas: None,
                noise_scale: None,
                low_noise: None,
                quiet_gain: None,
                level_after_step: 1.5,
                alpha: vec![good.clone()],
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn quiet_gain_keeps_half_the_move_at_its_level_and_all_of_it_far_above() {
        let q = QuietGain {
            level: 0.003,
            points: 10_000,
            power: 3.0,
        };
        let n = 10_000;
        assert_eq!(q.gain(0.0, n), 0.0);
        assert!((q.gain(0.003, n) - 0.5).abs() < 1e-12);
        assert!(q.gain(0.0015, n) < 0.12);
        assert!(q.gain(0.01, n) > 0.97 && q.gain(0.01, n) < 1.0);
        assert!(q.gain(0.03, n) > 0.999);
        assert_eq!(q.gain(f64::MAX, n), 1.0);
        let gains: Vec<f64> = (0..40).map(|i| q.gain(i as f64 * 1e-3, n)).collect();
        assert!(gains.windows(2).all(|w| w[0] < w[1]), "{gains:?}");
        // Four times the points, half the spacing: half the level.
        assert!((q.gain(0.0015, 40_000) - 0.5).abs() < 1e-12);
        // Smaller clouds than the level's are held at it.
        assert_eq!(q.gain(0.003, 2_500), q.gain(0.003, n));
        let mut table = PAPER_SCHEDULE.clone();
        table.quiet_gain = Some(q);
        assert_eq!(table.check(), Ok(()));
        for bad in [
            (0.0, 1, 3.0),
            (0.003, 1, 0.0),
            (f64::NAN, 1, 3.0),
            (0.003, 1, f64::INFINITY),
            (0.003, 0, 3.0),
        ] {
            table.quiet_gain = Some(QuietGain {
                level: bad.0,
                points: bad.1,
                power: bad.2,
            });
            assert!(table.check().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn quiet_clouds_take_the_low_noise_steps() {
        let mut table = ScheduleTable {
            iterations: 2,
            bound_sigmas: Some(3.5),
            noise_scale: None,
            low_noise: Some(LowNoiseSteps {
                below: 0.015,
                velocity_steps: 1,
                iterations: 1,
            }),
            quiet_gain: None,
            level_after_step: 0.5,
            alpha: vec![row(10_000, &[(0.01, 0.8), (0.02, 0.9)])],
        };
        assert_eq!(table.check(), Ok(()));
        assert_eq!(table.for_noise(0.005, 10_000).iterations, 1);
        assert_eq!(table.velocity_steps(0.005), 1);
        assert_eq!(table.for_noise(0.0149, 10_000).iterations, 1);
        assert_eq!(table.for_noise(0.015, 10_000).iterations, 2);
        assert_eq!(table.velocity_steps(0.02), 0);
        // α does not change with the steps.
        assert_eq!(table.for_noise(0.005, 10_000).alpha, 0.8);
        // A request's own count still overrides the score steps.
        assert_eq!(
            schedule_for(Some(&table), 0.005, 10_000, Some(3)).iterations,
            3
        );
        for bad in [
            LowNoiseSteps {
                below: 0.0,
                velocity_steps: 1,
                iterations: 1,
            },
            LowNoiseSteps {
                below: f64::NAN,
                velocity_steps: 1,
                iterations: 1,
            },
            LowNoiseSteps {
                below: 0.01,
                velocity_steps: 1,
                iterations: 0,
            },
            LowNoiseSteps {
                below: 0.01,
                velocity_steps: 33,
                iterations: 1,
            },
        ] {
            table.low_noise = Some(bad);
            assert!(table.check().is_err(), "{bad:?}");
        }
        // Tables written before low_noise existed read as none.
        let old: ScheduleTable = serde_json::from_str(
            r#"{"iterations": 2, "alpha": [{"points": 10000, "by_noise": [[0.01, 0.8]]}]}"#,
        )
        .unwrap();
        assert_eq!(old.low_noise, None);
        assert_eq!(old.velocity_steps(0.001), 0);
    }
}
