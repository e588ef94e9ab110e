//! The viewer's side of the server: the page and its assets come from the
//! binary with a strict content-security policy, and `/v1/points` hands the
//! page exactly the positions the server's decoders read, in every format.
//! (The page itself runs in a real browser in tools/browser/, from .ci/run.)

use std::time::{Duration, Instant};

#[path = "support/server.rs"]
mod support;
use support::Server;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn start() -> Server {
    let server = Server::spawn(&["--patch-size", "64", "--coverage", "1.5"]);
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

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

#[test]
fn the_page_and_its_assets_are_served_from_the_binary() {
    let server = start();
    let rt = rt();
    let client = reqwest::Client::new();
    for (path, kind, needle) in [
        ("/", "text/html", "<script src=\"/viewer.js\"></script>"),
        ("/viewer.js", "text/javascript", "getContext('webgl2'"),
        ("/viewer.css", "text/css", "#canvas"),
    ] {
        let r = rt
            .block_on(client.get(format!("{}{path}", server.http)).send())
            .unwrap();
        assert_eq!(r.status(), 200, "{path}");
        let h = r.headers().clone();
        assert!(
            h["content-type"].to_str().unwrap().starts_with(kind),
            "{path}"
        );
        let csp = h["content-security-policy"].to_str().unwrap();
        assert!(
            csp.contains("default-src 'none'") && csp.contains("script-src 'self'"),
            "{csp}"
        );
        assert_eq!(h["x-content-type-options"], "nosniff");
        let body = rt.block_on(r.text()).unwrap();
        assert!(body.contains(needle), "{path} lacks {needle}");
        // Nothing from outside the server: no scheme-qualified URL to load.
        assert!(
            !body.contains("src=\"http") && !body.contains("href=\"http"),
            "{path}"
        );
    }
}

#[test]
fn points_are_the_decoded_positions_relative_to_the_origin() {
    let server = start();
    let rt = rt();
    let client = reqwest::Client::new();
    // Georeferenced-looking coordinates: the float32 answer keeps them
    // because it is relative to the box centre.
    let pts: Vec<[f64; 3]> = (0..300)
        .map(|i| {
            let (x, y) = ((i % 20) as f64, (i / 20) as f64);
            [
                512_000.0 + 0.01 * x,
                4_100_000.0 + 0.01 * y,
                35.0 + 0.001 * (x * y).sin(),
            ]
        })
        .collect();
    // In doubles (float32 itself could not hold them).
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n",
        pts.len()
    );
    for p in &pts {
        ply.push_str(&format!("{} {} {}\n", p[0], p[1], p[2]));
    }
    let ply = ply.into_bytes();
    let r = rt
        .block_on(
            client
                .post(format!("{}/v1/points", server.http))
                .body(ply.clone())
                .send(),
        )
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["x-point-count"], "300");
    assert_eq!(r.headers()["x-format"], "PLY");
    let origin: Vec<f64> = r.headers()["x-origin"]
        .to_str()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!((origin[0] - 512_000.095).abs() < 1e-9, "{origin:?}");
    let got = floats(&rt.block_on(r.bytes()).unwrap());
    assert_eq!(got.len(), 900);
    for (p, g) in pts.iter().zip(got.chunks_exact(3)) {
        for k in 0..3 {
            assert!(
                ((p[k] - origin[k]) - g[k] as f64).abs() < 1e-6,
                "{p:?} {g:?}"
            );
        }
    }

    // A given origin is used as given (the page passes the input's origin
    // for the filtered cloud, so the two line up).
    let r = rt
        .block_on(
            client
                .post(format!(
                    "{}/v1/points?origin=512000,4100000,35",
                    server.http
                ))
                .body(ply.clone())
                .send(),
        )
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["x-origin"], "512000,4100000,35");
    let got = floats(&rt.block_on(r.bytes()).unwrap());
    assert!((got[3 * 21] - 0.01).abs() < 1e-6 && (got[3 * 21 + 1] - 0.01).abs() < 1e-6);

    // Refusals in the server's words, with the API's statuses.
    for (query, body, status, words) in [
        ("?origin=1,2", ply.clone(), 400, "origin"),
        ("?origin=1,2,nan", ply.clone(), 400, "origin"),
        ("?colour=red", ply.clone(), 400, "unknown query parameter"),
        ("", b"not a point cloud at all".to_vec(), 415, ""),
        (
            "",
            b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n".to_vec(),
            400,
            "",
        ),
    ] {
        let r = rt
            .block_on(
                client
                    .post(format!("{}/v1/points{query}", server.http))
                    .body(body)
                    .send(),
            )
            .unwrap();
        assert_eq!(r.status().as_u16(), status, "{query}");
        let err: serde_json::Value =
            serde_json::from_slice(&rt.block_on(r.bytes()).unwrap()).unwrap();
        assert!(err["error"].as_str().unwrap().contains(words), "{err}");
    }
}

#[test]
fn every_format_the_server_reads_decodes_to_the_same_points() {
    let server = start();
    let rt = rt();
    let client = reqwest::Client::new();
    let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let mut seen = 0;
    for dir in ["ply", "las", "pcd"] {
        for entry in std::fs::read_dir(fixtures.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            let bytes = std::fs::read(&path).unwrap();
            let Ok(file) = hybridpf_pointcloud::CloudFile::read(
                &bytes,
                &hybridpf_pointcloud::ply::ReadLimits::default(),
                None,
            ) else {
                continue; // fixtures of refusals
            };
            let r = rt
                .block_on(
                    client
                        .post(format!("{}/v1/points?origin=0,0,0", server.http))
                        .body(bytes)
                        .send(),
                )
                .unwrap();
            assert_eq!(r.status(), 200, "{}", path.display());
            let got = floats(&rt.block_on(r.bytes()).unwrap());
            let want = file.positions();
            assert_eq!(got.len(), 3 * want.len(), "{}", path.display());
            for (w, g) in want.iter().zip(got.chunks_exact(3)) {
                for k in 0..3 {
                    // NaN (organized PCD's missing returns) stays NaN in place.
                    assert!(
                        (w[k].is_nan() && g[k].is_nan()) || (w[k] as f32 == g[k]),
                        "{}: {w:?} {g:?}",
                        path.display()
                    );
                }
            }
            seen += 1;
        }
    }
    assert!(seen >= 10, "only {seen} fixtures decoded");
}
