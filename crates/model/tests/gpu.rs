//! The same forward pass on burn-wgpu matches the CPU backend. In CI this runs
//! on Mesa's software Vulkan driver (lavapipe), so shapes stay tiny.
//! Built only with `--features wgpu`.
#![cfg(feature = "wgpu")]

use burn::prelude::*;
use burn::tensor::{DeviceKind, Distribution};
use hybridpf_model::{HybridPfConfig, StepSchedule, denoise};

fn values(t: Tensor<3>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn relative(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-12);
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
        / scale
}

#[test]
fn wgpu_matches_the_cpu_backend() {
    let cpu = Device::flex();
    let gpu = Device::wgpu(DeviceKind::DefaultDevice);
    cpu.seed(7);
    let config = HybridPfConfig::fast();
    let model = config.init(&cpu);
    let x = Tensor::<3>::random([2, 48, 3], Distribution::Normal(0.0, 0.1), &cpu);
    let data = x.clone().into_data();

    let on_cpu = model.forward(x.clone(), None);
    let gpu_model = model.clone().to_device(&gpu);
    let on_gpu = gpu_model.forward(Tensor::from_data(data.clone(), &gpu), None);

    let features = relative(&values(on_gpu.long.features), &values(on_cpu.long.features));
    let score = relative(&values(on_gpu.score), &values(on_cpu.score));
    println!("relative difference: features {features:e}, score {score:e}");
    assert!(features < 1e-5, "features differ by {features} relative");
    assert!(score < 1e-5, "score differs by {score} relative");

    let steps = StepSchedule {
        alpha: 0.8,
        iterations: 2,
    };
    let a = values(denoise(&model, x, steps));
    let b = values(denoise(&gpu_model, Tensor::from_data(data, &gpu), steps));
    let moved = relative(&b, &a);
    assert!(
        moved < 1e-5,
        "denoised positions differ by {moved} relative"
    );
}
