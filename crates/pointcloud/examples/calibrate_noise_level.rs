//! Calibrates the blind noise estimator: for each quantile of the residual
//! variances, the ratio estimate/σ (uncalibrated) on noisy samples of meshes.
//! `cargo run --release --workspace --features wgpu --example calibrate_noise_level -- MESH...`

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::noise_level::estimate_at_quantile;
use hybridpf_pointcloud::sampling::sample_blue_noise;

fn main() {
    let quantiles = [0.5, 0.35, 0.25, 0.15];
    println!(
        "mesh points sigma {}",
        quantiles.map(|q| format!("q{q}")).join(" ")
    );
    for path in std::env::args().skip(1) {
        let mesh = TriangleMesh::load(&path).expect("mesh");
        let name = std::path::Path::new(&path)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        for points in [10_000, 50_000] {
            let clean = sample_blue_noise(&mesh, points, 1);
            for sigma in [0.005, 0.01, 0.02, 0.03] {
                let noisy = add_noise(&clean, NoiseKind::Gaussian, sigma, 2);
                let ratios =
                    quantiles.map(|q| estimate_at_quantile(&noisy, q, 1.0).unwrap() / sigma);
                println!(
                    "{name} {points} {sigma} {}",
                    ratios.map(|r| format!("{r:.3}")).join(" ")
                );
            }
        }
    }
}
