//! The jobs API against the real server: every state, tiles, the quota, a
//! restart in the middle of a job, cancellation and expiry.

use std::path::Path;
use std::time::{Duration, Instant};

use hybridpf_pointcloud::PointCloud;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::ply::{ReadLimits, read_ply, write_ply};
use serde_json::Value;

#[path = "support/server.rs"]
mod support;
use support::Server;

fn start(dir: &Path, extra: &[&str]) -> Server {
    let mut args = vec!["--patch-size", "64", "--coverage", "1.5", "--jobs-dir"];
    args.push(dir.to_str().unwrap());
    args.extend_from_slice(extra);
    let server = Server::spawn(&args);
    let rt = rt();
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let ok = rt.block_on(async {
            matches!(reqwest::get(format!("{}/readyz", server.http)).await, Ok(r) if r.status() == 200)
        });
        if ok {
            return server;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("server never became ready");
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A wavy sheet of `n` points (1 % noise-like ripples).
fn cloud(n: usize) -> Vec<u8> {
    let pts = sheet(n, |i| 0.004 * ((i * 7919) % 13) as f64 / 13.0);
    write_ply(&PointCloud::from_positions(pts), None)
}

/// A wavy sheet of `n` points with Gaussian noise of `level` (a fraction
/// of its bounding radius).
fn noisy_cloud(n: usize, level: f64) -> Vec<u8> {
    let pts = add_noise(&sheet(n, |_| 0.0), NoiseKind::Gaussian, level, 7);
    write_ply(&PointCloud::from_positions(pts), None)
}

/// A wavy sheet of `n` points, point `i` offset by `offset(i)` across it.
fn sheet(n: usize, offset: impl Fn(usize) -> f64) -> Vec<[f64; 3]> {
    let side = (n as f64).sqrt().ceil() as usize;
    (0..n)
        .map(|i| {
            let (x, y) = (
                (i % side) as f64 / side as f64,
                (i / side) as f64 / side as f64,
            );
            [x, y, 0.05 * (9.0 * x).sin() + offset(i)]
        })
        .collect()
}

async fn post(url: &str, body: Vec<u8>) -> (u16, reqwest::header::HeaderMap, Value) {
    let r = reqwest::Client::new()
        .post(url)
        .header("content-type", "application/ply")
        .body(body)
        .send()
        .await
        .unwrap();
    let (status, headers) = (r.status().as_u16(), r.headers().clone());
    let bytes = r.bytes().await.unwrap();
    (
        status,
        headers,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

async fn get(url: &str) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let r = reqwest::get(url).await.unwrap();
    let (status, headers) = (r.status().as_u16(), r.headers().clone());
    (status, headers, r.bytes().await.unwrap().to_vec())
}

async fn wait_for(base: &str, id: &str, states: &[&str]) -> Value {
    let deadline = Instant::now() + Duration::from_secs(240);
    loop {
        let (status, _, body) = get(&format!("{base}/v1/jobs/{id}")).await;
        assert_eq!(status, 200);
        let v: Value = serde_json::from_slice(&body).unwrap();
        if states.contains(&v["state"].as_str().unwrap()) {
            return v;
        }
        assert!(Instant::now() < deadline, "job stuck: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn a_tiled_job_runs_to_its_result_and_every_state_answers() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path(), &["--jobs-tile-points", "1500"]);
    rt().block_on(async {
        // Noise the estimate reads (the quasi-random offsets of `cloud`
        // read as nearly clean, and a clean cloud does not move).
        let body = noisy_cloud(4000, 0.01);
        let (status, headers, job) = post(
            &format!("{}/v1/jobs?emit=displacement", s.http),
            body.clone(),
        )
        .await;
        assert_eq!(status, 202, "{job}");
        let id = job["id"].as_str().unwrap().to_string();
        assert_eq!(headers["location"], format!("/v1/jobs/{id}"));
        assert!(["queued", "running"].contains(&job["state"].as_str().unwrap()));
        let done = wait_for(&s.http, &id, &["done", "failed"]).await;
        assert_eq!(done["state"], "done", "{done}");
        assert_eq!(done["points_total"], 4000);
        assert_eq!(done["points_done"], 4000);
        assert!(done["tiles_total"].as_u64().unwrap() >= 3, "{done}");
        assert_eq!(done["tiles_done"], done["tiles_total"]);
        let (status, headers, result) = get(&format!("{}/v1/jobs/{id}/result", s.http)).await;
        assert_eq!(status, 200);
        assert_eq!(headers["content-type"], "application/ply");
        let (a, b) = (
            read_ply(&body, &ReadLimits::default()).unwrap(),
            read_ply(&result, &ReadLimits::default()).unwrap(),
        );
        assert_eq!(a.len(), b.len());
        assert!(b.vertex().property("displacement").is_some());
        let moved = a
            .positions
            .iter()
            .zip(&b.positions)
            .filter(|(p, q)| p != q)
            .count();
        assert!(moved > 3500, "{moved} of 4000 moved");
        // Unknown jobs, bad requests.
        assert_eq!(get(&format!("{}/v1/jobs/nope", s.http)).await.0, 404);
        assert_eq!(get(&format!("{}/v1/jobs/nope/result", s.http)).await.0, 404);
        assert_eq!(
            post(&format!("{}/v1/jobs?alpha=x", s.http), body.clone())
                .await
                .0,
            400
        );
        // Cancel a done job: its result goes.
        let r = reqwest::Client::new()
            .delete(format!("{}/v1/jobs/{id}", s.http))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let (status, _, _) = get(&format!("{}/v1/jobs/{id}/result", s.http)).await;
        assert_eq!(status, 409);
        assert_eq!(
            wait_for(&s.http, &id, &["cancelled"]).await["state"],
            "cancelled"
        );
        assert!(!dir.path().join(&id).join("result").exists());
    });
}

#[test]
fn a_running_job_can_be_cancelled_and_a_result_is_409_until_done() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path(), &[]);
    rt().block_on(async {
        let (status, _, job) = post(
            &format!("{}/v1/jobs?iterations=32&alpha=0.5", s.http),
            cloud(6000),
        )
        .await;
        assert_eq!(status, 202);
        let id = job["id"].as_str().unwrap().to_string();
        wait_for(&s.http, &id, &["running"]).await;
        let (status, _, body) = get(&format!("{}/v1/jobs/{id}/result", s.http)).await;
        assert_eq!(status, 409, "{}", String::from_utf8_lossy(&body));
        let r = reqwest::Client::new()
            .delete(format!("{}/v1/jobs/{id}", s.http))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        tokio::time::sleep(Duration::from_secs(1)).await;
        let v = wait_for(&s.http, &id, &["cancelled"]).await;
        assert_eq!(v["state"], "cancelled");
        assert!(!dir.path().join(&id).join("input").exists());
    });
}

#[test]
fn the_spool_quota_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let body = cloud(3000); // 36 KB
    let s = start(dir.path(), &["--jobs-quota-bytes", "60000"]);
    rt().block_on(async {
        // No body is no job (found by the contract test once `classes=2%2C6` decoded).
        let entries = || std::fs::read_dir(dir.path()).unwrap().count();
        let before = entries();
        let (status, _, err) = post(&format!("{}/v1/jobs?classes=2%2C6", s.http), Vec::new()).await;
        assert_eq!(
            (status, err["error_type"].as_str()),
            (400, Some("malformed_input")),
            "{err}"
        );
        assert_eq!(entries(), before, "nothing spooled");
        let mut big = body.clone();
        big.extend_from_slice(&body);
        let (status, _, err) = post(&format!("{}/v1/jobs", s.http), big).await;
        assert_eq!(
            (status, err["error_type"].as_str()),
            (413, Some("too_large")),
            "{err}"
        );
        let (status, _, _) = post(&format!("{}/v1/jobs", s.http), body.clone()).await;
        assert_eq!(status, 202);
        // The first job's input (then its result) holds 36 of the 60 KB.
        let r = reqwest::Client::new()
            .post(format!("{}/v1/jobs", s.http))
            .header("content-type", "application/ply")
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 429);
        assert!(r.headers().contains_key("retry-after"));
    });
}

#[test]
fn an_accepted_job_survives_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let id = {
        let s = start(dir.path(), &[]);
        let id = rt().block_on(async {
            let (status, _, job) = post(
                &format!("{}/v1/jobs?iterations=24&alpha=0.5", s.http),
                cloud(5000),
            )
            .await;
            assert_eq!(status, 202);
            let id = job["id"].as_str().unwrap().to_string();
            wait_for(&s.http, &id, &["running"]).await;
            id
        });
        drop(s); // SIGKILL mid-job
        id
    };
    let s = start(dir.path(), &[]);
    rt().block_on(async {
        let v = wait_for(&s.http, &id, &["done", "failed"]).await;
        assert_eq!(v["state"], "done", "{v}");
        assert_eq!(v["attempts"], 2, "{v}");
        assert_eq!(get(&format!("{}/v1/jobs/{id}/result", s.http)).await.0, 200);
    });
}

#[test]
fn finished_jobs_expire() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path(), &["--jobs-ttl-s", "1"]);
    rt().block_on(async {
        let (_, _, job) = post(&format!("{}/v1/jobs?iterations=0", s.http), cloud(500)).await;
        let id = job["id"].as_str().unwrap().to_string();
        wait_for(&s.http, &id, &["done"]).await;
        let deadline = Instant::now() + Duration::from_secs(30);
        while get(&format!("{}/v1/jobs/{id}", s.http)).await.0 != 404 {
            assert!(Instant::now() < deadline, "never expired");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        assert!(!dir.path().join(&id).exists());
    });
}

/// `POST /filter` tiles a cloud larger than `--tile-points` too: every point
/// answered once, in order.
#[test]
fn filter_tiles_large_clouds() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path(), &["--tile-points", "1200"]);
    rt().block_on(async {
        // Really noisy (1.5 % of its radius): `cloud`'s offsets lie on
        // tilted planes that read as almost clean, and a clean patch keeps
        // almost none of its move (`quiet_gain`).
        let body = noisy_cloud(5000, 0.015);
        let r = reqwest::Client::new()
            .post(format!("{}/filter", s.http))
            .header("content-type", "application/ply")
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let out = r.bytes().await.unwrap();
        let (a, b) = (
            read_ply(&body, &ReadLimits::default()).unwrap(),
            read_ply(&out, &ReadLimits::default()).unwrap(),
        );
        assert_eq!(a.len(), b.len());
        let worst = a
            .positions
            .iter()
            .zip(&b.positions)
            .map(|(p, q)| hybridpf_pointcloud::cloud::dist2(p, q).sqrt())
            .fold(0.0, f64::max);
        let moved = a
            .positions
            .iter()
            .zip(&b.positions)
            .filter(|(p, q)| p != q)
            .count();
        assert!(moved > 4500, "{moved} of 5000 moved");
        assert!(worst < 0.05, "a point moved {worst}: order lost?");
    });
}
