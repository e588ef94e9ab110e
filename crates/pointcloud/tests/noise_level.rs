//! The blind noise-level estimator on noisy samples of training meshes.

use std::path::PathBuf;

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::noise_level::estimate_noise_level;
use hybridpf_pointcloud::sampling::sample_blue_noise;

#[test]
fn estimates_known_noise_from_half_to_three_percent() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/train-meshes");
    let mut worst: f64 = 0.0;
    for name in [
        "pig.off",
        "blobby.off",
        "cube-meshed.off",
        "lion-head.off",
        "ALSTOM_TEST4.off",
    ] {
        let mesh = TriangleMesh::load(dir.join(name)).unwrap();
        for points in [10_000, 50_000] {
            let clean = sample_blue_noise(&mesh, points, 1);
            for sigma in [0.005, 0.01, 0.02, 0.03] {
                let noisy = add_noise(&clean, NoiseKind::Gaussian, sigma, 2);
                let est = estimate_noise_level(&noisy).unwrap();
                let ratio = est / sigma;
                println!("{name:>18} {points:>6} σ {sigma:.3}: estimate {est:.4} (×{ratio:.2})");
                worst = worst.max((ratio - 1.0).abs());
            }
        }
    }
    println!("worst relative error {worst:.3}");
    assert!(worst < 0.25, "worst relative error {worst}");
}

/// Shapes with sharp edges and teeth (two training meshes and a held-out
/// gear): up to 2 % the estimate stays within 30 %.
#[test]
fn sharp_shapes_do_not_inflate_the_estimate_up_to_two_percent() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/train-meshes");
    let mut worst: f64 = 0.0;
    for name in ["joint.off", "spool.off", "pinion.off"] {
        let mesh = TriangleMesh::load(dir.join(name)).unwrap();
        for points in [10_000, 50_000] {
            let clean = sample_blue_noise(&mesh, points, 1);
            for sigma in [0.005, 0.01, 0.02] {
                let noisy = add_noise(&clean, NoiseKind::Gaussian, sigma, 2);
                let ratio = estimate_noise_level(&noisy).unwrap() / sigma;
                println!("{name:>10} {points:>6} σ {sigma:.3}: ×{ratio:.2}");
                worst = worst.max((ratio - 1.0).abs());
            }
        }
    }
    assert!(worst < 0.3, "worst relative error {worst}");
}
