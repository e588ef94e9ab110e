//! Outlier handling, measured: held-out shapes sampled at 10K points with
//! Gaussian noise, plus strays spread uniformly through the bounding box
//! enlarged by 20 %. For each shape: how many strays the test flags (recall,
//! and recall of the strays farther than 3σ from the surface, which are the
//! ones a user can see), how many surface points it flags, and the Chamfer
//! distance (×10⁴, to the clean samples) of
//! * `ref`: the cloud without strays, filtered (what is attainable);
//! * `keep`: strays in, all filtered (`--outliers keep`, today's default),
//!   over the whole output, and over the surface points only (how far the
//!   strays drag their neighbours);
//! * `remove`: `--outliers remove`, over the whole output.
//!
//! `cargo bench --workspace --features wgpu --bench outliers`
//! Knobs: HYBRIDPF_BENCH_SHAPES (default: the 13 validation shapes),
//! HYBRIDPF_BENCH_NOISE (0.01), HYBRIDPF_BENCH_STRAYS (fraction, 0.02),
//! HYBRIDPF_BENCH_POINTS (10000).

use std::path::Path;
use std::process::Command;

use hybridpf_pointcloud::metrics::{chamfer_distance, point_triangle_dist2};
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::ply::{ReadLimits, read_ply, write_ply};
use hybridpf_pointcloud::sampling::sample_blue_noise;
use hybridpf_pointcloud::{PointCloud, TriangleMesh, UnitSphere};
use rand::{Rng, SeedableRng};

const SHAPES: &str =
    "blade,bones,cactus,cross,dragknob,helmet,holes,lion-head,nefertiti,part,pinion,spool,tripod";

fn env<T: std::str::FromStr>(var: &str, default: T) -> T {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn filter(dir: &Path, name: &str, points: &[[f64; 3]], extra: &[&str]) -> Vec<[f64; 3]> {
    let (input, output) = (
        dir.join(format!("{name}.ply")),
        dir.join(format!("{name}-out.ply")),
    );
    std::fs::write(
        &input,
        write_ply(&PointCloud::from_positions(points.to_vec()), None),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hybridpf"))
        .arg("filter")
        .arg(&input)
        .arg(&output)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    read_ply(&std::fs::read(&output).unwrap(), &ReadLimits::default())
        .unwrap()
        .positions
}

fn main() {
    let shapes: String = env("HYBRIDPF_BENCH_SHAPES", SHAPES.to_string());
    let noise: f64 = env("HYBRIDPF_BENCH_NOISE", 0.01);
    let stray_fraction: f64 = env("HYBRIDPF_BENCH_STRAYS", 0.02);
    let n: usize = env("HYBRIDPF_BENCH_POINTS", 10_000);
    let meshes = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/train-meshes");
    let dir = tempfile::tempdir().unwrap();
    println!(
        "{n} points, {:.1} % Gaussian noise, {:.1} % strays (uniform in the bounding box × 1.2)\n",
        noise * 100.0,
        stray_fraction * 100.0
    );
    println!(
        "| shape | strays flagged | far strays flagged | surface flagged | ref | keep (all) | keep (surface) | remove |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut sums = [0.0f64; 7];
    let mut worst = [0.0f64, 0.0, 0.0, f64::MAX, f64::MAX];
    let mut count = 0.0;
    for (k, shape) in shapes.split(',').enumerate() {
        let mesh = TriangleMesh::load(meshes.join(format!("{shape}.off"))).unwrap();
        let clean = sample_blue_noise(&mesh, n, 2020 + k as u64);
        let noisy = add_noise(&clean, NoiseKind::Gaussian, noise, 7 + k as u64);
        let sphere = UnitSphere::of(&clean).unwrap();
        let (lo, hi) = hybridpf_pointcloud::cloud::bounds(&clean).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99 + k as u64);
        let strays: Vec<[f64; 3]> = (0..(n as f64 * stray_fraction) as usize)
            .map(|_| {
                [0, 1, 2].map(|a| {
                    let (c, h) = ((lo[a] + hi[a]) / 2.0, (hi[a] - lo[a]) * 0.6);
                    c + h * rng.random_range(-1.0..1.0)
                })
            })
            .collect();
        // A stray is "far" when it lies beyond 3σ of the surface.
        let triangles: Vec<[[f64; 3]; 3]> =
            mesh.triangles.iter().map(|t| mesh.corners(t)).collect();
        let far: Vec<bool> = strays
            .iter()
            .map(|p| {
                let d2 = triangles
                    .iter()
                    .map(|t| point_triangle_dist2(p, t))
                    .fold(f64::MAX, f64::min);
                d2.sqrt() > 3.0 * noise * sphere.radius
            })
            .collect();
        let mut with = noisy.clone();
        with.extend_from_slice(&strays);

        let reference = filter(dir.path(), "ref", &noisy, &[]);
        let keep = filter(dir.path(), "keep", &with, &[]);
        let classified = {
            let (input, output) = (dir.path().join("c.ply"), dir.path().join("c-out.ply"));
            std::fs::write(
                &input,
                write_ply(&PointCloud::from_positions(with.clone()), None),
            )
            .unwrap();
            let out = Command::new(env!("CARGO_BIN_EXE_hybridpf"))
                .arg("filter")
                .arg(&input)
                .arg(&output)
                .args(["--outliers", "classify", "--iterations", "0"])
                .output()
                .unwrap();
            assert!(out.status.success());
            read_ply(&std::fs::read(&output).unwrap(), &ReadLimits::default()).unwrap()
        };
        let class = classified.vertex().property("classification").unwrap();
        let flagged: Vec<bool> = (0..with.len())
            .map(|i| class.scalar_f64(i) == Some(7.0))
            .collect();
        let removed = filter(dir.path(), "remove", &with, &["--outliers", "remove"]);

        let recall = flagged[n..].iter().filter(|f| **f).count() as f64 / strays.len() as f64;
        let far_total = far.iter().filter(|f| **f).count().max(1) as f64;
        let far_share = far.iter().filter(|f| **f).count() as f64 / strays.len() as f64;
        let far_recall = flagged[n..]
            .iter()
            .zip(&far)
            .filter(|(f, x)| **f && **x)
            .count() as f64
            / far_total;
        let false_pos = flagged[..n].iter().filter(|f| **f).count() as f64 / n as f64;
        let cd = |p: &[[f64; 3]]| chamfer_distance(p, &clean).unwrap() * 1e4;
        let row = [
            recall,
            far_recall,
            false_pos,
            cd(&reference),
            cd(&keep),
            cd(&keep[..n]),
            cd(&removed),
        ];
        println!(
            "| {shape} | {:.0} % | {:.1} % | {:.1} % | {:.2} % | {:.2} | {:.2} | {:.2} | {:.2} |",
            far_share * 100.0,
            row[0] * 100.0,
            row[1] * 100.0,
            row[2] * 100.0,
            row[3],
            row[4],
            row[5],
            row[6]
        );
        for (s, v) in sums.iter_mut().zip(row) {
            *s += v;
        }
        worst[0] = worst[0].max(row[2]);
        worst[1] = worst[1].max(row[6] / row[3]);
        worst[2] = worst[2].max(row[5] / row[3]);
        worst[3] = worst[3].min(row[1]);
        worst[4] = worst[4].min(row[0]);
        count += 1.0;
    }
    let m: Vec<f64> = sums.iter().map(|s| s / count).collect();
    println!(
        "| **mean** | | {:.1} % | {:.1} % | {:.2} % | {:.2} | {:.2} | {:.2} | {:.2} |",
        m[0] * 100.0,
        m[1] * 100.0,
        m[2] * 100.0,
        m[3],
        m[4],
        m[5],
        m[6]
    );
    println!(
        "\nworst shape: strays flagged {:.1} %, far strays flagged {:.1} %, surface flagged {:.2} %, remove / ref {:.2}×, keep (surface) / ref {:.2}×",
        worst[4] * 100.0,
        worst[3] * 100.0,
        worst[0] * 100.0,
        worst[1],
        worst[2]
    );
}
