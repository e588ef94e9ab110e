//! The inference step (model-spec §4.3): N iterations of x ← x + α·s(x, E_L(x))
//! on each patch, every graph rebuilt at each step.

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
        let t = ((points.max(1) as f64 / 10_000.0).ln() / 5f64.ln()).clamp(0.0, 1.0);
        let alpha_at_3 = 1.3 + t * (1.5 - 1.3);
        let alpha = if sigma <= 0.02 {
            0.8
        } else {
            0.8 + ((sigma - 0.02) / 0.01).min(1.0) * (alpha_at_3 - 0.8)
        };
        Self {
            alpha: alpha as f32,
            iterations: 4,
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
}
