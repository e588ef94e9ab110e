//! Service benchmark: the real server (release binary, CPU executor) on
//! ephemeral ports, `POST /filter` from `c` concurrent HTTP clients, for
//! noisy clouds of each size. Prints throughput (points filtered per second
//! of a cell's wall time), per-request latency p50/p99 of the successful
//! requests, and the status of any that failed (429, 504).
//!
//! `cargo bench --workspace --features wgpu --bench service`
//!
//! Knobs (environment): HYBRIDPF_BENCH_SIZES (default 10000,50000),
//! HYBRIDPF_BENCH_CONCURRENCY (1,4,16), HYBRIDPF_BENCH_ROUNDS (requests per
//! client, 2), HYBRIDPF_BENCH_SERVER_ARGS (extra `serve` flags, e.g.
//! `--coverage 2 --model path.bpk`).

use std::path::Path;
use std::time::{Duration, Instant};

use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::ply::write_ply;
use hybridpf_pointcloud::sampling::sample_blue_noise;
use hybridpf_pointcloud::{Encoding, PointCloud, TriangleMesh};

#[path = "../tests/support/server.rs"]
mod support;
use support::Server;

fn list<T: std::str::FromStr>(var: &str, default: &str) -> Vec<T> {
    std::env::var(var)
        .unwrap_or_else(|_| default.into())
        .split(',')
        .map(|s| {
            s.trim()
                .parse()
                .unwrap_or_else(|_| panic!("{var}: '{s}' is not a number"))
        })
        .collect()
}

fn noisy_cloud(points: usize) -> Vec<u8> {
    let mesh_path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/train-meshes/pig.off");
    let mesh = TriangleMesh::load(&mesh_path).expect("benchmark mesh");
    let clean = sample_blue_noise(&mesh, points, 1);
    let noisy = add_noise(&clean, NoiseKind::Gaussian, 0.01, 2);
    write_ply(
        &PointCloud::from_positions(noisy),
        Some(Encoding::BinaryLittleEndian),
    )
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn main() {
    // `cargo bench` passes `--bench`; a filter argument is not used.
    let sizes: Vec<usize> = list("HYBRIDPF_BENCH_SIZES", "10000,50000");
    let concurrency: Vec<usize> = list("HYBRIDPF_BENCH_CONCURRENCY", "1,4,16");
    let rounds: Vec<usize> = list("HYBRIDPF_BENCH_ROUNDS", "2");
    let extra = std::env::var("HYBRIDPF_BENCH_SERVER_ARGS").unwrap_or_default();
    let server = Server::spawn(&extra.split_whitespace().collect::<Vec<_>>());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(3600))
        .build()
        .expect("client");
    rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(120);
        while client
            .get(format!("{}/readyz", server.http))
            .send()
            .await
            .map(|r| r.status().as_u16())
            .unwrap_or(0)
            != 200
        {
            assert!(Instant::now() < deadline, "server never became ready");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    println!(
        "server flags: {}",
        if extra.is_empty() {
            "(defaults)"
        } else {
            &extra
        }
    );
    println!(
        "| points | concurrency | requests | ok | points/s | p50 s | p99 s | failed (status) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for &points in &sizes {
        let body = noisy_cloud(points);
        for &c in &concurrency {
            let requests = c * rounds[0];
            let started = Instant::now();
            let latencies: Vec<(u16, f64)> = rt.block_on(async {
                let mut tasks = Vec::new();
                for _ in 0..c {
                    let client = client.clone();
                    let url = format!("{}/filter", server.http);
                    let body = body.clone();
                    let per_client = rounds[0];
                    tasks.push(tokio::spawn(async move {
                        let mut out: Vec<(u16, f64)> = Vec::new();
                        for _ in 0..per_client {
                            let t = Instant::now();
                            let r = client
                                .post(&url)
                                .header("content-type", "application/octet-stream")
                                .body(body.clone())
                                .send()
                                .await
                                .expect("request");
                            let status = r.status();
                            let _ = r.bytes().await;
                            // Refusals (429) and deadlines (504) are outcomes to count, not crashes.
                            out.push((status.as_u16(), t.elapsed().as_secs_f64()));
                        }
                        out
                    }));
                }
                let mut all = Vec::new();
                for t in tasks {
                    all.extend(t.await.expect("client task"));
                }
                all
            });
            let wall = started.elapsed().as_secs_f64();
            let mut sorted: Vec<f64> = latencies
                .iter()
                .filter(|(status, _)| *status == 200)
                .map(|&(_, t)| t)
                .collect();
            sorted.sort_by(f64::total_cmp);
            let failed: Vec<String> = latencies
                .iter()
                .filter(|(status, _)| *status != 200)
                .map(|(status, _)| status.to_string())
                .collect();
            let (p50, p99) = if sorted.is_empty() {
                ("-".to_string(), "-".to_string())
            } else {
                (
                    format!("{:.2}", percentile(&sorted, 0.5)),
                    format!("{:.2}", percentile(&sorted, 0.99)),
                )
            };
            println!(
                "| {points} | {c} | {requests} | {} | {:.0} | {p50} | {p99} | {} |",
                sorted.len(),
                (points * sorted.len()) as f64 / wall,
                if failed.is_empty() {
                    "-".to_string()
                } else {
                    failed.join(", ")
                }
            );
        }
    }
}
