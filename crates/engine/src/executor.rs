//! Runs patches through the HybridPF network on a burn device: the CPU
//! (burn's pure-Rust `flex` backend) or, with the `wgpu` feature, a GPU.

use burn::prelude::*;
use hybridpf_model::{HybridPf, StepSchedule, denoise};

use crate::pipeline::{DenoiseError, PatchDenoiser};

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

/// The network as a patch denoiser.
pub struct ModelDenoiser {
    pub model: HybridPf,
    pub device: Device,
}

impl ModelDenoiser {
    pub fn new(model: HybridPf, device: Device) -> Self {
        Self {
            model: model.to_device(&device),
            device,
        }
    }
}

impl PatchDenoiser for ModelDenoiser {
    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        schedule: StepSchedule,
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        let Some(first) = patches.first() else {
            return Ok(Vec::new());
        };
        let n = first.len();
        if patches.iter().any(|p| p.len() != n) {
            return Err(DenoiseError::Backend(
                "patches of one batch must have the same size".into(),
            ));
        }
        if n <= self.model.k {
            // Too few points for a kNN graph: nothing to denoise against.
            return Ok(patches.to_vec());
        }
        let flat: Vec<f32> = patches
            .iter()
            .flat_map(|p| p.iter().flat_map(|q| *q))
            .collect();
        let x = Tensor::<3>::from_data(TensorData::new(flat, [patches.len(), n, 3]), &self.device);
        let out = denoise(&self.model, x, schedule);
        let values: Vec<f32> = out
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| DenoiseError::Backend(format!("{e:?}")))?;
        Ok(values
            .chunks_exact(n * 3)
            .map(|c| c.chunks_exact(3).map(|q| [q[0], q[1], q[2]]).collect())
            .collect())
    }
}
