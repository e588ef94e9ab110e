//! The filter pipeline on positions: patch → denoise each patch → stitch.

use hybridpf_model::{ScheduleTable, StepSchedule, schedule_for};
use hybridpf_pointcloud::noise_level::estimate_noise_level;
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
/// unit-sphere units and returns the moved points in the same order.
pub trait PatchDenoiser {
    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        schedule: StepSchedule,
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError>;
}

/// Zero denoising steps: every patch comes back as it went in.
pub struct Identity;

impl PatchDenoiser for Identity {
    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        _schedule: StepSchedule,
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        Ok(patches.to_vec())
    }
}

/// `alpha=auto`: the model's schedule for the cloud's blindly estimated noise
/// level (σ as a fraction of the bounding-sphere radius, 0 when it cannot be
/// estimated); `iterations` overrides its step count. The CLI, the service
/// and the trainer's validation all pick α here.
pub fn auto_schedule(
    points: &[[f64; 3]],
    table: Option<&ScheduleTable>,
    iterations: Option<usize>,
) -> (f64, StepSchedule) {
    let sigma = estimate_noise_level(points).unwrap_or(0.0);
    (sigma, schedule_for(table, sigma, points.len(), iterations))
}

/// Filters `points` patch by patch, in batches of `batch` patches, calling
/// `progress(done, total)` after each batch. Returns one position per input
/// point, in input order.
pub fn filter_positions(
    points: &[[f64; 3]],
    config: &PatchConfig,
    denoiser: &mut dyn PatchDenoiser,
    schedule: StepSchedule,
    batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<[f64; 3]>, DenoiseError> {
    let plan = PatchPlan::new(points, config);
    let total = plan.patches.len();
    let inputs: Vec<Vec<[f32; 3]>> = (0..total).map(|p| plan.patch_input(points, p)).collect();
    let mut outputs = Vec::with_capacity(total);
    for chunk in inputs.chunks(batch.max(1)) {
        let out = denoiser.denoise(chunk, schedule)?;
        if out.len() != chunk.len() {
            return Err(DenoiseError::WrongBatch {
                expected: chunk.len(),
                got: out.len(),
            });
        }
        outputs.extend(out);
        progress(outputs.len(), total);
    }
    Ok(plan.stitch(points, &inputs, &outputs))
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Shrink(f32);

    impl PatchDenoiser for Shrink {
        fn denoise(
            &mut self,
            patches: &[Vec<[f32; 3]>],
            _schedule: StepSchedule,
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
            StepSchedule::default(),
            7,
            &mut |d, t| calls.push((d, t)),
        )
        .unwrap();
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
            StepSchedule::default(),
            4,
            &mut |_, _| {},
        )
        .unwrap();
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
    fn a_short_batch_is_an_error() {
        struct Lossy;
        impl PatchDenoiser for Lossy {
            fn denoise(
                &mut self,
                patches: &[Vec<[f32; 3]>],
                _schedule: StepSchedule,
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
            StepSchedule::default(),
            8,
            &mut |_, _| {},
        );
        assert!(matches!(err, Err(DenoiseError::WrongBatch { .. })));
    }
}
