//! Patching and stitching cost: wall time and peak heap at 50K and 1M points.
//! `cargo bench -p hybridpf-engine --bench patching`

use std::time::Instant;

use hybridpf_engine::{PatchConfig, PatchPlan};
use hybridpf_pointcloud::alloc_stats::{CountingAllocator, peak_during};
use hybridpf_pointcloud::fps::{farthest_point_sampling, farthest_point_sampling_brute_force};
use hybridpf_pointcloud::neighbours::KdIndex;
use rand::{Rng, SeedableRng};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// Points on a torus surface (R = 1, r = 0.3) with 1 % jitter: a closed surface like a scan.
fn torus(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let (u, v) = (
                rng.random::<f64>() * std::f64::consts::TAU,
                rng.random::<f64>() * std::f64::consts::TAU,
            );
            let r = 0.3 + 0.01 * (rng.random::<f64>() - 0.5);
            [
                (1.0 + r * v.cos()) * u.cos(),
                (1.0 + r * v.cos()) * u.sin(),
                r * v.sin(),
            ]
        })
        .collect()
}

fn measure<T>(label: &str, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let (out, peak) = peak_during(f);
    let secs = t.elapsed().as_secs_f64();
    println!(
        "{label:<44} {secs:>8.3} s   peak heap {:>8.1} MiB",
        peak as f64 / (1 << 20) as f64
    );
    out
}

fn main() {
    let threads = rayon::current_num_threads();
    println!("patching benchmark ({threads} threads)");
    for n in [50_000usize, 1_000_000] {
        let pts = torus(n, 1);
        let seeds = n * 6 / 1000;
        let index = measure(&format!("kd-tree build, {n} points"), || KdIndex::new(&pts));
        let fast = measure(&format!("FPS, tree-accelerated, {seeds} seeds"), || {
            farthest_point_sampling(&pts, seeds, 0)
        });
        if n <= 50_000 {
            let brute = measure(&format!("FPS, brute force O(N·P), {seeds} seeds"), || {
                farthest_point_sampling_brute_force(&pts, seeds, 0)
            });
            assert_eq!(fast, brute);
        } else {
            // A tenth of the seeds: the brute-force loop's cost is linear in them.
            let brute = measure(
                &format!("FPS, brute force O(N·P), {} seeds", seeds / 10),
                || farthest_point_sampling_brute_force(&pts, seeds / 10, 0),
            );
            assert_eq!(fast[..seeds / 10], brute[..]);
        }
        drop(index);
        let plan = measure(
            &format!("plan (FPS + 1000-NN patches + owners), {n}"),
            || PatchPlan::new(&pts, &PatchConfig::reference()),
        );
        println!(
            "  {} patches ({} extra for uncovered points)",
            plan.patches.len(),
            plan.extra_patches
        );
        let inputs: Vec<_> = (0..plan.patches.len())
            .map(|p| plan.patch_input(&pts, p))
            .collect();
        let out = measure(&format!("stitch, {n} points"), || {
            plan.stitch(&pts, &inputs, &inputs)
        });
        assert_eq!(out.len(), n);
    }
}
