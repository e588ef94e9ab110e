//! Metric cost: CD and P2M of 50K points against a 100K-triangle mesh.
//! `cargo bench -p hybridpf-pointcloud --bench metrics`

use std::time::Instant;

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::metrics::{chamfer_distance, point_to_mesh};
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::sampling::sample_uniform;

/// A torus as a (nu × nv) quad grid split into 2·nu·nv triangles.
fn torus_mesh(nu: usize, nv: usize) -> TriangleMesh {
    let mut vertices = Vec::with_capacity(nu * nv);
    for i in 0..nu {
        for j in 0..nv {
            let (u, v) = (
                i as f64 / nu as f64 * std::f64::consts::TAU,
                j as f64 / nv as f64 * std::f64::consts::TAU,
            );
            vertices.push([
                (1.0 + 0.3 * v.cos()) * u.cos(),
                (1.0 + 0.3 * v.cos()) * u.sin(),
                0.3 * v.sin(),
            ]);
        }
    }
    let id = |i: usize, j: usize| ((i % nu) * nv + (j % nv)) as u32;
    let mut triangles = Vec::with_capacity(2 * nu * nv);
    for i in 0..nu {
        for j in 0..nv {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    TriangleMesh {
        vertices,
        triangles,
    }
}

fn main() {
    println!(
        "metrics benchmark ({} threads)",
        rayon::current_num_threads()
    );
    let mesh = torus_mesh(250, 200);
    let clean = sample_uniform(&mesh, 50_000, 1);
    let noisy = add_noise(&clean, NoiseKind::Gaussian, 0.02, 2);
    for run in 0..3 {
        let t = Instant::now();
        let cd = chamfer_distance(&noisy, &clean).unwrap();
        let t_cd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let p2m = point_to_mesh(&noisy, &mesh).unwrap();
        let t_p2m = t.elapsed().as_secs_f64();
        println!(
            "run {run}: CD ×1e4 {:.4} in {t_cd:.3} s; P2M ×1e4 {:.4} in {t_p2m:.3} s (50K points, {} triangles)",
            cd * 1e4,
            p2m * 1e4,
            mesh.triangles.len()
        );
    }
}
