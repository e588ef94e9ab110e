//! Runs patches through the HybridPF network on a burn device: the CPU
//! (burn's pure-Rust `flex` backend) or, with the `wgpu` feature, a GPU.

use std::sync::Arc;

use burn::prelude::*;
use hybridpf_model::noise_head::NoiseEstimator;
use hybridpf_model::{HybridPf, PatchStep, denoise_patches};

use crate::pipeline::{DenoiseError, PatchDenoiser, PatchLevels};

/// Which device an executor runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendKind {
    Cpu,
    Wgpu,
}

impl BackendKind {
    pub fn as_str(self) -> &'static str {
        match self {
            BackendKind::Cpu => "cpu",
            BackendKind::Wgpu => "wgpu",
        }
    }

    /// The burn device for this backend, or why there is none in this build.
    pub fn device(self) -> Result<Device, DenoiseError> {
        match self {
            BackendKind::Cpu => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            BackendKind::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(not(feature = "wgpu"))]
            BackendKind::Wgpu => Err(DenoiseError::Backend(
                "this build has no GPU backend; rebuild with `--features wgpu`".into(),
            )),
        }
    }
}

/// A patch whose points may move less than this (unit-sphere radii) in all
/// is not run through the network: 1e-5 of the radius is below what any
/// metric or file format here resolves at the clouds' scale.
const STILL: f32 = 1e-5;

/// The network as a patch denoiser.
pub struct ModelDenoiser {
    pub model: HybridPf,
    pub device: Device,
    /// A learned noise level per patch for `alpha=auto`
    /// ([`PatchDenoiser::levels`]); `None`: the residual estimator's.
    pub noise_head: Option<Arc<LearnedLevels>>,
}

impl ModelDenoiser {
    pub fn new(model: HybridPf, device: Device) -> Self {
        Self {
            model: model.to_device(&device),
            device,
            noise_head: None,
        }
    }

    /// Reads each patch's noise level with `head` instead of the residual
    /// estimator; an error where `head` does not read this model's E_L
    /// ([`NoiseEstimator::check_front`]).
    pub fn with_noise_head(mut self, head: NoiseEstimator) -> Result<Self, DenoiseError> {
        let levels = LearnedLevels::new(&self.model, head).map_err(DenoiseError::Backend)?;
        self.noise_head = Some(Arc::new(levels));
        Ok(self)
    }

    /// The network on one batch of equally sized patches, as flat xyz values.
    fn run(
        &self,
        patches: &[Vec<[f32; 3]>],
        iterations: usize,
        steps: &[PatchStep],
    ) -> Result<Vec<f32>, DenoiseError> {
        let x = patch_tensor(patches, &self.device);
        tensor_values(denoise_patches(&self.model, x, iterations, steps))
    }
}

/// Equally sized patches as one [B, N, 3] tensor on `device`.
pub fn patch_tensor(patches: &[Vec<[f32; 3]>], device: &Device) -> Tensor<3> {
    let n = patches.first().map_or(0, |p| p.len());
    let flat: Vec<f32> = patches
        .iter()
        .flat_map(|p| p.iter().flat_map(|q| *q))
        .collect();
    Tensor::<3>::from_data(TensorData::new(flat, [patches.len(), n, 3]), device)
}

/// A tensor's values, flat.
pub fn tensor_values(x: Tensor<3>) -> Result<Vec<f32>, DenoiseError> {
    x.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| DenoiseError::Backend(format!("{e:?}")))
}

/// Flat xyz values as patches of `n` points.
pub fn values_to_patches(values: &[f32], n: usize) -> Vec<Vec<[f32; 3]>> {
    values
        .chunks_exact(n * 3)
        .map(|c| c.chunks_exact(3).map(|q| [q[0], q[1], q[2]]).collect())
        .collect()
}

/// A learned noise estimator with the E_L layers it reads, on the CPU
/// whatever device the network runs on: a few small layers per patch,
/// computed where the request is planned.
#[derive(Debug)]
pub struct LearnedLevels {
    /// On the CPU (`Device::flex()`), as the head.
    front: HybridPf,
    estimator: NoiseEstimator,
}

impl LearnedLevels {
    /// `estimator` reading `model`'s E_L layers, or why it cannot.
    pub fn new(model: &HybridPf, estimator: NoiseEstimator) -> Result<Self, String> {
        estimator.check_front(model)?;
        let device = Device::flex();
        Ok(Self {
            front: model.clone().to_device(&device),
            estimator: NoiseEstimator {
                head: estimator.head.to_device(&device),
                meta: estimator.meta,
            },
        })
    }

    /// The head's description.
    pub fn meta(&self) -> &hybridpf_model::noise_head::NoiseHeadMeta {
        &self.estimator.meta
    }
}

impl PatchLevels for LearnedLevels {
    fn patch_levels(&self, patches: &[Vec<[f32; 3]>]) -> Option<Vec<f64>> {
        self.estimator
            .patch_levels(&self.front, patches, &Device::flex())
    }
}

impl PatchDenoiser for ModelDenoiser {
    fn levels(&self) -> Option<Arc<dyn PatchLevels>> {
        self.noise_head.clone().map(|l| l as Arc<dyn PatchLevels>)
    }

    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        iterations: usize,
        steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        let Some(first) = patches.first() else {
            return Ok(Vec::new());
        };
        if steps.len() != patches.len() {
            return Err(DenoiseError::Backend(format!(
                "{} steps for {} patches",
                steps.len(),
                patches.len()
            )));
        }
        let n = first.len();
        if patches.iter().any(|p| p.len() != n) {
            return Err(DenoiseError::Backend(
                "patches of one batch must have the same size".into(),
            ));
        }
        if self.model.noise_input && steps.iter().any(|s| s.level.is_none()) {
            return Err(DenoiseError::Backend(
                "this model reads each patch's noise level, which a fixed alpha does not \
                 estimate: use alpha=auto"
                    .into(),
            ));
        }
        if n <= self.model.k {
            // Too few points for a kNN graph: nothing to denoise against.
            return Ok(patches.to_vec());
        }
        // Patches whose points may not move measurably (a clean region's
        // bound, times the share of the move it keeps) come back as they
        // are, without running the network.
        let moving: Vec<usize> = (0..patches.len())
            .filter(|&p| steps[p].max_displacement * steps[p].gain > STILL)
            .collect();
        if moving.len() < patches.len() {
            let mut out = patches.to_vec();
            if !moving.is_empty() {
                let subset: Vec<Vec<[f32; 3]>> =
                    moving.iter().map(|&p| patches[p].clone()).collect();
                let subset_steps: Vec<PatchStep> = moving.iter().map(|&p| steps[p]).collect();
                for (p, moved) in
                    moving
                        .iter()
                        .zip(self.denoise(&subset, iterations, &subset_steps)?)
                {
                    out[*p] = moved;
                }
            }
            return Ok(out);
        }
        let values = if self.device == Device::flex() && patches.len() >= 2 {
            // Two half batches at once on the CPU: each forward has stretches
            // on one thread (tensor copies, element-wise ops) that leave the
            // other core idle; the other half fills them.
            let half = patches.len() / 2;
            let (a, b) = patches.split_at(half);
            let (sa, sb) = steps.split_at(half);
            let (a, b) = rayon::join(
                || self.run(a, iterations, sa),
                || self.run(b, iterations, sb),
            );
            let mut values = a?;
            values.extend(b?);
            values
        } else {
            self.run(patches, iterations, steps)?
        };
        Ok(values_to_patches(&values, n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hybridpf_model::HybridPfConfig;

    #[test]
    fn a_patch_keeps_its_gain_of_the_move_in_its_own_frame() {
        let device = Device::flex();
        let mut denoiser = ModelDenoiser::new(HybridPfConfig::fast().init(&device), device);
        let patch: Vec<[f32; 3]> = (0..40)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 0.1, t.cos() * 0.1, (t * 0.5).sin() * 0.05]
            })
            .collect();
        // Magnified, bounded and with a velocity step, so that the gain is
        // seen to apply to the whole move, after the bound, undone by the scale.
        let step = |gain: f32| PatchStep {
            alpha: 0.8,
            max_displacement: 0.02,
            scale: 2.0,
            velocity_steps: 1,
            gain,
            level: None,
            level_after_step: 0.5,
        };
        let patches = vec![patch.clone(); 3];
        let out = denoiser
            .denoise(&patches, 2, &[step(1.0), step(0.5), step(0.0)])
            .unwrap();
        let moved = |q: &[[f32; 3]]| -> Vec<[f32; 3]> {
            patch
                .iter()
                .zip(q)
                .map(|(a, b)| [0, 1, 2].map(|c| b[c] - a[c]))
                .collect()
        };
        let (full, half, none) = (moved(&out[0]), moved(&out[1]), moved(&out[2]));
        assert!(
            full.iter().flatten().any(|v| v.abs() > 1e-4),
            "the network moved the points"
        );
        for ((f, h), z) in full.iter().zip(&half).zip(&none) {
            for c in 0..3 {
                assert!((h[c] - 0.5 * f[c]).abs() < 1e-6, "{h:?} against {f:?}");
                assert!(z[c].abs() < 1e-6, "{z:?}");
            }
        }
        // A move kept at so small a share that it cannot be seen skips the
        // network (and so comes back exactly as it went in).
        let still = PatchStep {
            gain: 1e-5,
            level: None,
            level_after_step: 0.5,
            ..step(1.0)
        };
        let out = denoiser.denoise(&patches[..1], 2, &[still]).unwrap();
        assert_eq!(out[0], patch);
    }

    /// A network that reads the noise level is stepped at each patch's, and
    /// refuses, as an error and not a panic, steps that carry none (a fixed α).
    #[test]
    fn a_network_that_reads_the_level_takes_it_from_each_step() {
        let device = Device::flex();
        let model = HybridPfConfig::fast()
            .init(&device)
            .with_noise_input(hybridpf_model::NoiseInput::PERCENT);
        let mut denoiser = ModelDenoiser::new(model, device);
        let patch: Vec<[f32; 3]> = (0..40)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 0.1, t.cos() * 0.1, (t * 0.5).sin() * 0.05]
            })
            .collect();
        let refused = denoiser.denoise(&[patch.clone()], 1, &[PatchStep::unbounded(1.0)]);
        assert!(
            matches!(&refused, Err(DenoiseError::Backend(m)) if m.contains("alpha=auto")),
            "{refused:?}"
        );
        let at = |level: f32| PatchStep {
            level: Some(level),
            ..PatchStep::unbounded(1.0)
        };
        let out = denoiser
            .denoise(&[patch.clone(), patch.clone()], 2, &[at(0.0), at(0.02)])
            .unwrap();
        assert_eq!(out.len(), 2);
        // Zero weights on the level at the start: the same move at any level.
        for (a, b) in out[0].iter().zip(&out[1]) {
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() < 1e-5, "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn half_batches_come_back_in_patch_order() {
        let device = Device::flex();
        let mut denoiser = ModelDenoiser::new(HybridPfConfig::fast().init(&device), device);
        let patch = |shift: f32| -> Vec<[f32; 3]> {
            (0..40)
                .map(|i| {
                    let t = i as f32 * 0.37 + shift;
                    [t.sin() * 0.1, t.cos() * 0.1, (t * 0.5).sin() * 0.05]
                })
                .collect()
        };
        let patches: Vec<Vec<[f32; 3]>> = (0..5).map(|p| patch(p as f32)).collect();
        // Different steps per patch, one of them bounded, two with
        // different numbers of velocity steps.
        let steps: Vec<PatchStep> = (0..5)
            .map(|p| PatchStep {
                alpha: 0.5 + 0.2 * p as f32,
                max_displacement: if p == 3 { 0.01 } else { f32::INFINITY },
                scale: if p == 1 { 2.0 } else { 1.0 },
                velocity_steps: match p {
                    2 => 2,
                    4 => 1,
                    _ => 0,
                },
                gain: if p == 0 { 0.5 } else { 1.0 },
                level: None,
                level_after_step: 0.5,
            })
            .collect();
        let batched = denoiser.denoise(&patches, 2, &steps).unwrap();
        assert_eq!(batched.len(), patches.len());
        for ((p, out), step) in patches.iter().zip(&batched).zip(&steps) {
            let alone = denoiser
                .denoise(std::slice::from_ref(p), 2, std::slice::from_ref(step))
                .unwrap();
            assert_eq!(alone[0].len(), out.len());
            let worst = alone[0]
                .iter()
                .zip(out)
                .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs()))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{worst}");
            assert_ne!(&alone[0], p, "the network moved the points");
            let moved = p
                .iter()
                .zip(out)
                .map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f32>().sqrt())
                .fold(0.0f32, f32::max);
            assert!(
                moved <= step.max_displacement * 1.0001,
                "{moved} > {step:?}"
            );
            if step.max_displacement.is_finite() {
                assert!(
                    moved > 0.9 * step.max_displacement,
                    "the bound binds: {moved}"
                );
            }
        }
    }
}
