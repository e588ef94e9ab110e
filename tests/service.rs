//! The real server on ephemeral ports, talked to with real HTTP and gRPC clients.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use hybridpf_pointcloud::ply::{ReadLimits, read_ply};

use hybridpf_proto::pb;

use pb::denoiser_client::DenoiserClient;

#[path = "support/server.rs"]
mod support;
use support::Server;

fn start(extra: &[&str]) -> Server {
    let mut args = vec!["--patch-size", "64", "--coverage", "2"];
    args.extend_from_slice(extra);
    let server = Server::spawn(&args);
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if raw_status(&server.http, "/readyz") == Some(200) {
            return server;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("server never became ready");
}

/// The status of a GET over a plain socket (usable inside or outside a runtime).
fn raw_status(base: &str, path: &str) -> Option<u16> {
    use std::io::{Read, Write};
    let addr = base.strip_prefix("http://")?;
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut buf = [0u8; 64];
    let n = s.read(&mut buf).ok()?;
    std::str::from_utf8(&buf[..n])
        .ok()?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

mod reqwest {
    pub use ::reqwest::*;

    pub fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
    }
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ply")
}

async fn post(
    url: &str,
    body: Vec<u8>,
    content_type: &str,
) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let r = reqwest::Client::new()
        .post(url)
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .unwrap();
    let (status, headers) = (r.status().as_u16(), r.headers().clone());
    (status, headers, r.bytes().await.unwrap().to_vec())
}

/// 32 steps of a 300-point cloud: well over a second of work, so it is still
/// queued when a second request arrives 300 ms later.
fn spawn_slow_request(
    url: &str,
    cloud: &[u8],
) -> tokio::task::JoinHandle<(u16, reqwest::header::HeaderMap, Vec<u8>)> {
    let (url, cloud) = (url.to_string(), cloud.to_vec());
    tokio::spawn(async move {
        post(
            &format!("{url}?iterations=32&alpha=0.5"),
            cloud,
            "application/octet-stream",
        )
        .await
    })
}

fn error_type(body: &[u8]) -> String {
    let v: serde_json::Value = serde_json::from_slice(body).expect("JSON error body");
    assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()));
    v["error_type"].as_str().unwrap().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ply_flavours_round_trip_over_http() {
    let s = start(&[]);
    for entry in std::fs::read_dir(fixtures()).unwrap() {
        let path = entry.unwrap().path();
        let input = std::fs::read(&path).unwrap();
        let (status, headers, body) = post(
            &format!("{}/filter", s.http),
            input.clone(),
            "application/octet-stream",
        )
        .await;
        assert_eq!(
            status,
            200,
            "{}: {}",
            path.display(),
            String::from_utf8_lossy(&body)
        );
        for h in [
            "x-queue-time",
            "x-inference-time",
            "x-total-time",
            "x-point-count",
            "x-request-id",
        ] {
            assert!(headers.contains_key(h), "missing {h}");
        }
        let (a, b) = (
            read_ply(&input, &ReadLimits::default()).unwrap(),
            read_ply(&body, &ReadLimits::default()).unwrap(),
        );
        assert_eq!(
            headers["x-point-count"].to_str().unwrap(),
            a.len().to_string()
        );
        assert_eq!(
            (a.encoding, a.len(), &a.meta),
            (b.encoding, b.len(), &b.meta)
        );
        assert_eq!(a.elements.len(), b.elements.len());
        for (ea, eb) in a.elements.iter().zip(&b.elements) {
            assert_eq!(
                ea.properties,
                eb.properties,
                "{}: every other property unchanged",
                path.display()
            );
        }
    }
    for path in ["/healthz", "/readyz", "/metrics", "/v1/info"] {
        assert_eq!(
            reqwest::Client::new()
                .get(format!("{}{path}", s.http))
                .send()
                .await
                .unwrap()
                .status(),
            200,
            "{path}"
        );
    }
    let info = reqwest::Client::new()
        .get(format!("{}/v1/info", s.http))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let info: serde_json::Value = serde_json::from_str(&info).unwrap();
    assert_eq!(info["architecture"], "hybridpf");
    assert_eq!(info["backend"], "cpu");
    // The embedded model's own alpha=auto schedule is what the service runs.
    let embedded: serde_json::Value =
        serde_json::from_str(include_str!("../models/default.json")).unwrap();
    assert_eq!(info["alpha_auto_schedule"], embedded["schedule"]);
    assert_eq!(info["iterations"], embedded["schedule"]["iterations"]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_http_input_gets_its_exact_status() {
    let s = start(&["--max-body-bytes", "20000", "--max-points", "250"]);
    let url = format!("{}/filter", s.http);
    let good = std::fs::read(fixtures().join("meshlab_faces_rgba_quality.ply")).unwrap();
    // 400: malformed PLY, NaN, bad query.
    let truncated = good[..good.len() - 100].to_vec();
    let (st, _, body) = post(&url, truncated, "application/octet-stream").await;
    assert_eq!((st, error_type(&body).as_str()), (400, "malformed_input"));
    let nan = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\nnan 0 0\n";
    assert_eq!(
        post(&url, nan.to_vec(), "application/octet-stream").await.0,
        400
    );
    assert_eq!(
        post(
            &format!("{url}?alpha=fast"),
            good.clone(),
            "application/octet-stream"
        )
        .await
        .0,
        400
    );
    assert_eq!(
        post(
            &format!("{url}?iterations=1000"),
            good.clone(),
            "application/octet-stream"
        )
        .await
        .0,
        400
    );
    let empty = b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    assert_eq!(
        post(&url, empty.to_vec(), "application/octet-stream")
            .await
            .0,
        400
    );
    // 413: body over the limit (streamed, no Content-Length trust needed), too many points.
    let (st, _, body) = post(&url, vec![b'x'; 50_000], "application/octet-stream").await;
    assert_eq!((st, error_type(&body).as_str()), (413, "too_large"));
    let open3d = std::fs::read(fixtures().join("open3d_ascii.ply")).unwrap();
    // Its header declares 300 points, over the 250-point limit: refused before the body is parsed.
    assert_eq!(
        post(&url, open3d[..15_000].to_vec(), "application/octet-stream")
            .await
            .0,
        413
    );
    let (st, _, _) = post(
        &url,
        std::fs::read(fixtures().join("cloudcompare_big_endian_scalars.ply")).unwrap(),
        "application/octet-stream",
    )
    .await;
    assert_eq!(st, 200);
    let many = std::fs::read(fixtures().join("open3d_double_normals_colors.ply")).unwrap(); // 300 points > 250
    assert_eq!(post(&url, many, "application/octet-stream").await.0, 413);
    // 415: not PLY, or a content type that is not PLY.
    let (st, _, body) = post(&url, b"{\"points\": []}".to_vec(), "application/json").await;
    assert_eq!(
        (st, error_type(&body).as_str()),
        (415, "unsupported_format")
    );
    assert_eq!(
        post(&url, b"OFF\n3 1 0\n".to_vec(), "application/octet-stream")
            .await
            .0,
        415
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_that_would_wait_too_long_is_refused_at_once() {
    let s = start(&["--max-queue-time-s", "0.2", "--max-batch-patches", "1"]);
    let url = format!("{}/filter", s.http);
    let cloud = std::fs::read(fixtures().join("open3d_double_normals_colors.ply")).unwrap();
    let slow = spawn_slow_request(&url, &cloud);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let asked = Instant::now();
    let (st, headers, body) = post(
        &format!("{url}?alpha=0.5"),
        cloud.clone(),
        "application/octet-stream",
    )
    .await;
    let took = asked.elapsed();
    assert_eq!(
        (st, error_type(&body).as_str()),
        (429, "queue_full"),
        "{body:?}"
    );
    assert!(
        String::from_utf8_lossy(&body).contains("would be done in"),
        "{body:?}"
    );
    // Refused from the point count, before any planning: milliseconds.
    assert!(
        took < Duration::from_millis(500),
        "the refusal took {took:?}"
    );
    let retry: u64 = headers["retry-after"].to_str().unwrap().parse().unwrap();
    assert!(retry >= 1, "{retry}");
    assert_eq!(slow.await.unwrap().0, 200);
    let metrics = reqwest::get(format!("{}/metrics", s.http))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        metrics.contains("\nhybridpf_queued_patch_steps 0\n"),
        "{metrics}"
    );
    let rate: f64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("hybridpf_seconds_per_patch_step "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(rate > 0.0, "{metrics}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_queue_is_429_and_deadline_is_504() {
    let s = start(&["--queue-capacity-patches", "12", "--max-batch-patches", "2"]);
    let url = format!("{}/filter", s.http);
    let cloud = std::fs::read(fixtures().join("open3d_double_normals_colors.ply")).unwrap(); // 300 points → 9 patches
    let slow = spawn_slow_request(&url, &cloud);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (st, headers, body) = post(
        &format!("{url}?alpha=0.5"),
        cloud.clone(),
        "application/octet-stream",
    )
    .await;
    assert_eq!((st, error_type(&body).as_str()), (429, "queue_full"));
    assert!(headers.contains_key("retry-after"));
    assert_eq!(slow.await.unwrap().0, 200);
    // Capacity is back once the first request finished.
    assert_eq!(
        post(
            &format!("{url}?alpha=0.5&iterations=1"),
            cloud.clone(),
            "application/octet-stream"
        )
        .await
        .0,
        200
    );
    drop(s);

    let s = start(&["--request-timeout-s", "0.05", "--max-batch-patches", "1"]);
    let (st, _, body) = post(
        &format!("{}/filter?iterations=8", s.http),
        cloud,
        "application/octet-stream",
    )
    .await;
    assert_eq!((st, error_type(&body).as_str()), (504, "deadline_exceeded"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_share_batches() {
    let s = start(&["--max-batch-patches", "64"]);
    let url = format!("{}/filter?alpha=0.8&iterations=2", s.http);
    let cloud = std::fs::read(fixtures().join("meshlab_faces_rgba_quality.ply")).unwrap(); // 200 points → 6 patches
    let tasks: Vec<_> = (0..6)
        .map(|_| {
            let (url, cloud) = (url.clone(), cloud.clone());
            tokio::spawn(async move { post(&url, cloud, "application/octet-stream").await.0 })
        })
        .collect();
    for t in tasks {
        assert_eq!(t.await.unwrap(), 200);
    }
    let metrics = reqwest::Client::new()
        .get(format!("{}/metrics", s.http))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let bucket = |le: &str| -> u64 {
        metrics
            .lines()
            .find(|l| {
                l.starts_with(&format!(
                    "hybridpf_batch_size_patches_bucket{{le=\"{le}\"}}"
                ))
            })
            .and_then(|l| l.split_whitespace().last())
            .and_then(|v| v.parse().ok())
            .unwrap()
    };
    // Some batch held more than one request's 6 patches (8 is the next bucket bound).
    assert!(bucket("+Inf") > bucket("4"), "{metrics}");
    assert!(
        bucket("+Inf") - bucket("8") > 0 || bucket("8") - bucket("4") > 0,
        "{metrics}"
    );
    assert!(metrics.contains("hybridpf_requests_total{protocol=\"http\",outcome=\"ok\"}"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_unary_stream_and_chunked() {
    let s = start(&["--max-body-bytes", "4194304"]);
    let mut client = DenoiserClient::connect(s.grpc.clone())
        .await
        .unwrap()
        .max_decoding_message_size(4 << 20)
        .max_encoding_message_size(64 << 20);
    let cloud = |n: usize, f64_positions: bool| {
        let mut positions = Vec::new();
        for i in 0..n {
            let t = i as f64 * 0.01;
            for c in [t.sin(), t.cos(), (t * 3.0).sin() * 0.2] {
                if f64_positions {
                    positions.extend_from_slice(&c.to_le_bytes())
                } else {
                    positions.extend_from_slice(&(c as f32).to_le_bytes())
                }
            }
        }
        let intensity: Vec<u8> = (0..n).flat_map(|i| (i as f32).to_le_bytes()).collect();
        let ring: Vec<u8> = (0..n)
            .flat_map(|i| ((i % 64) as u16).to_le_bytes())
            .collect();
        let rgb: Vec<u8> = (0..3 * n).map(|i| (i % 251) as u8).collect();
        pb::Cloud {
            num_points: n as u32,
            positions,
            positions_f64: f64_positions,
            attributes: vec![
                pb::Attribute {
                    name: "intensity".into(),
                    r#type: pb::ScalarType::Float32 as i32,
                    components: 1,
                    data: intensity,
                },
                pb::Attribute {
                    name: "ring".into(),
                    r#type: pb::ScalarType::Uint16 as i32,
                    components: 1,
                    data: ring,
                },
                pb::Attribute {
                    name: "rgb".into(),
                    r#type: pb::ScalarType::Uint8 as i32,
                    components: 3,
                    data: rgb,
                },
            ],
        }
    };
    // Unary.
    let req = pb::FilterRequest {
        frame_id: "f0".into(),
        cloud: Some(cloud(300, true)),
        options: None,
    };
    let resp = client.filter(req.clone()).await.unwrap();
    assert!(resp.metadata().get("x-total-time").is_some());
    let resp = resp.into_inner();
    let out = resp.cloud.unwrap();
    assert_eq!(
        (resp.frame_id.as_str(), out.num_points, out.positions.len()),
        ("f0", 300, 300 * 24)
    );
    assert_eq!(out.attributes, req.cloud.clone().unwrap().attributes);
    // Stream: frames come back in order.
    let frames: Vec<pb::FilterRequest> = (0..6)
        .map(|i| pb::FilterRequest {
            frame_id: format!("frame-{i}"),
            cloud: Some(cloud(150 + 40 * (5 - i), false)),
            options: None,
        })
        .collect();
    let mut stream = client
        .stream_frames(tokio_stream::iter(frames))
        .await
        .unwrap()
        .into_inner();
    let mut ids = Vec::new();
    while let Some(r) = stream.message().await.unwrap() {
        ids.push(r.frame_id);
    }
    assert_eq!(
        ids,
        (0..6).map(|i| format!("frame-{i}")).collect::<Vec<_>>()
    );
    // Chunked: a 260K-point cloud with attributes, larger than one 4 MiB message.
    let big = cloud(260_000, false);
    let mut payload = big.positions.clone();
    for a in &big.attributes {
        payload.extend_from_slice(&a.data);
    }
    assert!(payload.len() > 4 << 20);
    let header = pb::Cloud {
        positions: vec![],
        attributes: big
            .attributes
            .iter()
            .map(|a| pb::Attribute {
                data: vec![],
                ..a.clone()
            })
            .collect(),
        ..big.clone()
    };
    let mut chunks = vec![pb::CloudChunk {
        part: Some(pb::cloud_chunk::Part::Header(pb::ChunkHeader {
            frame_id: "big".into(),
            cloud: Some(header),
            options: Some(pb::FilterOptions {
                iterations: Some(0),
                ..Default::default()
            }),
            timings: None,
        })),
    }];
    chunks.extend(payload.chunks(1 << 20).map(|c| pb::CloudChunk {
        part: Some(pb::cloud_chunk::Part::Data(c.to_vec())),
    }));
    let mut back = client
        .filter_chunked(tokio_stream::iter(chunks))
        .await
        .unwrap()
        .into_inner();
    let first = back.message().await.unwrap().unwrap();
    let Some(pb::cloud_chunk::Part::Header(h)) = first.part else {
        panic!("header first")
    };
    assert_eq!(h.cloud.unwrap().num_points, 260_000);
    let mut data = Vec::new();
    while let Some(c) = back.message().await.unwrap() {
        let Some(pb::cloud_chunk::Part::Data(d)) = c.part else {
            panic!("data chunks after the header")
        };
        data.extend(d);
    }
    assert_eq!(
        data, payload,
        "iterations 0 returns every byte unchanged, in order"
    );
}

/// Outlier removal and classification and the displacement attribute over gRPC.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_outliers_and_displacement() {
    let s = start(&[]);
    let mut client = DenoiserClient::connect(s.grpc.clone()).await.unwrap();
    // A lattice sphere and 10 strays far off it (the last points), with an intensity each.
    let (n, strays) = (1500usize, 10usize);
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut positions = Vec::new();
    for i in 0..n + strays {
        let p = if i < n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let t = golden * i as f64;
            [r * t.cos(), r * t.sin(), z]
        } else {
            let a = i as f64;
            [3.0 * a.cos(), 3.0 * a.sin(), 0.5]
        };
        for c in p {
            positions.extend_from_slice(&(c as f32).to_le_bytes());
        }
    }
    let intensity: Vec<u8> = (0..n + strays)
        .flat_map(|i| (i as u16).to_le_bytes())
        .collect();
    let cloud = pb::Cloud {
        num_points: (n + strays) as u32,
        positions,
        positions_f64: false,
        attributes: vec![pb::Attribute {
            name: "intensity".into(),
            r#type: pb::ScalarType::Uint16 as i32,
            components: 1,
            data: intensity,
        }],
    };
    let request = |action: pb::OutlierAction, emit: bool| pb::FilterRequest {
        frame_id: "o".into(),
        cloud: Some(cloud.clone()),
        options: Some(pb::FilterOptions {
            outliers: action as i32,
            emit_displacement: emit,
            ..Default::default()
        }),
    };
    let out = client
        .filter(request(pb::OutlierAction::Remove, true))
        .await
        .unwrap()
        .into_inner()
        .cloud
        .unwrap();
    let kept = out.num_points as usize;
    assert!(kept <= n && kept >= n - 10, "{kept} kept");
    assert_eq!(out.positions.len(), kept * 12);
    let intensity = &out.attributes[0];
    assert_eq!(intensity.data.len(), kept * 2);
    let last = u16::from_le_bytes(intensity.data[kept * 2 - 2..].try_into().unwrap());
    assert!((last as usize) < n, "the strays' values went with them");
    let moved = out
        .attributes
        .iter()
        .find(|a| a.name == "displacement")
        .unwrap();
    assert_eq!(moved.data.len(), kept * 4);

    let out = client
        .filter(request(pb::OutlierAction::Classify, false))
        .await
        .unwrap()
        .into_inner()
        .cloud
        .unwrap();
    assert_eq!(out.num_points as usize, n + strays);
    let class = out
        .attributes
        .iter()
        .find(|a| a.name == "classification")
        .unwrap();
    assert!(class.data[n..].iter().all(|&c| c == 7));
    assert_eq!(
        out.positions[n * 12..],
        cloud.positions[n * 12..],
        "strays unmoved"
    );

    let bad = pb::FilterRequest {
        options: Some(pb::FilterOptions {
            outlier_k: Some(0),
            outliers: 3,
            ..Default::default()
        }),
        ..request(pb::OutlierAction::Remove, false)
    };
    let err = client.filter(bad).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_grpc_input_gets_its_exact_code() {
    let s = start(&["--max-points", "1000", "--max-body-bytes", "100000"]);
    let mut client = DenoiserClient::connect(s.grpc.clone()).await.unwrap();
    let base = pb::Cloud {
        num_points: 2,
        positions: vec![0u8; 24],
        positions_f64: false,
        attributes: vec![],
    };
    let code =
        |r: Result<tonic::Response<pb::FilterResponse>, tonic::Status>| r.unwrap_err().code();
    let mut c = base.clone();
    c.positions.push(0);
    assert_eq!(
        code(
            client
                .filter(pb::FilterRequest {
                    cloud: Some(c),
                    ..Default::default()
                })
                .await
        ),
        tonic::Code::InvalidArgument
    );
    let mut c = base.clone();
    c.num_points = 3;
    assert_eq!(
        code(
            client
                .filter(pb::FilterRequest {
                    cloud: Some(c),
                    ..Default::default()
                })
                .await
        ),
        tonic::Code::InvalidArgument
    );
    let mut c = base.clone();
    c.positions[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
    assert_eq!(
        code(
            client
                .filter(pb::FilterRequest {
                    cloud: Some(c),
                    ..Default::default()
                })
                .await
        ),
        tonic::Code::InvalidArgument
    );
    assert_eq!(
        code(
            client
                .filter(pb::FilterRequest {
                    cloud: None,
                    ..Default::default()
                })
                .await
        ),
        tonic::Code::InvalidArgument
    );
    let c = pb::Cloud {
        num_points: 2000,
        positions: vec![0u8; 24_000],
        ..base.clone()
    };
    assert_eq!(
        code(
            client
                .filter(pb::FilterRequest {
                    cloud: Some(c),
                    ..Default::default()
                })
                .await
        ),
        tonic::Code::OutOfRange
    );
    // Over the server's message limit.
    let c = pb::Cloud {
        num_points: 10_000,
        positions: vec![0u8; 120_000],
        ..base
    };
    let over = code(
        client
            .filter(pb::FilterRequest {
                cloud: Some(c),
                ..Default::default()
            })
            .await,
    );
    assert!(
        matches!(
            over,
            tonic::Code::OutOfRange | tonic::Code::ResourceExhausted
        ),
        "{over:?}"
    );
    // A chunked header that declares absurd attribute sizes is refused before any data is taken.
    let header = pb::Cloud {
        num_points: 500,
        positions: vec![],
        positions_f64: false,
        attributes: vec![pb::Attribute {
            name: "huge".into(),
            r#type: pb::ScalarType::Float64 as i32,
            components: 1 << 30,
            data: vec![],
        }],
    };
    let chunks = vec![pb::CloudChunk {
        part: Some(pb::cloud_chunk::Part::Header(pb::ChunkHeader {
            frame_id: "x".into(),
            cloud: Some(header),
            options: None,
            timings: None,
        })),
    }];
    let refused = client
        .filter_chunked(tokio_stream::iter(chunks))
        .await
        .unwrap_err();
    assert_eq!(refused.code(), tonic::Code::OutOfRange, "{refused:?}");
    // Standard health.
    let channel = tonic::transport::Channel::from_shared(s.grpc.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let r = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "hybridpf.v1.Denoiser".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
}

#[test]
fn sigterm_drains_accepted_requests_then_exits() {
    // Enough accepted work (one patch a batch, 32 steps) that the server is
    // still draining when the late request arrives.
    let s = start(&["--max-batch-patches", "1"]);
    let url = format!("{}/filter?alpha=0.5&iterations=32", s.http);
    let cloud = std::fs::read(fixtures().join("open3d_double_normals_colors.ply")).unwrap();
    let rt = reqwest::rt();
    let accepted = rt.spawn({
        let (url, cloud) = (url.clone(), cloud.clone());
        async move { post(&url, cloud, "application/octet-stream").await.0 }
    });
    // SIGTERM only once the request is accepted: its patches are queued.
    let metrics = format!("{}/metrics", s.http);
    let queued = || {
        rt.block_on(async {
            let text = reqwest::get(&metrics).await.ok()?.text().await.ok()?;
            text.lines()
                .find_map(|l| l.strip_prefix("hybridpf_queue_depth_patches "))
                .and_then(|v| v.trim().parse::<f64>().ok())
        })
        .is_some_and(|depth| depth > 0.0)
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while !queued() {
        assert!(Instant::now() < deadline, "the request was never queued");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = s.child.id();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .unwrap()
            .success()
    );
    std::thread::sleep(Duration::from_millis(200));
    let (late, ready) = rt.block_on(async {
        let late = post(&url, cloud.clone(), "application/octet-stream")
            .await
            .0;
        let ready = reqwest::Client::new()
            .get(format!("{}/readyz", s.http))
            .send()
            .await
            .map(|r| r.status().as_u16())
            .unwrap_or(0);
        (late, ready)
    });
    assert_eq!(late, 503, "new work is refused while draining");
    assert!(ready == 503 || ready == 0);
    assert_eq!(
        rt.block_on(accepted).unwrap(),
        200,
        "the accepted request completes"
    );
    let mut s = s;
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(status) = s.child.try_wait().unwrap() {
            assert!(status.success(), "exit status {status}");
            break;
        }
        assert!(Instant::now() < deadline, "did not exit after draining");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_client_that_disconnects_frees_its_queued_patches() {
    use std::io::Write;
    let s = start(&["--max-batch-patches", "1", "--queue-capacity-patches", "12"]);
    let cloud = std::fs::read(fixtures().join("open3d_double_normals_colors.ply")).unwrap(); // 300 points, ≥ 9 patches
    let addr = s.http.strip_prefix("http://").unwrap().to_string();
    let mut socket = std::net::TcpStream::connect(&addr).unwrap();
    write!(
        socket,
        "POST /filter?alpha=0.5&iterations=32 HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/octet-stream\r\nContent-Length: {}\r\n\r\n",
        cloud.len()
    )
    .unwrap();
    socket.write_all(&cloud).unwrap();
    // 32 steps per patch: the request needs over a second, so most of its
    // patches are still queued when the client leaves.
    std::thread::sleep(Duration::from_millis(300));
    drop(socket); // the client goes away with its patches still queued
    let rt = reqwest::rt();
    let metric = |name: &str| -> f64 {
        let text = rt.block_on(async {
            reqwest::Client::new()
                .get(format!("{}/metrics", s.http))
                .send()
                .await
                .unwrap()
                .text()
                .await
                .unwrap()
        });
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().last())
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    while metric("hybridpf_queue_depth_patches") != 0.0 {
        assert!(
            Instant::now() < deadline,
            "queued patches were never dropped"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    // The warm-up ran one batch; far fewer than the request's patches ran after it.
    let batches = metric("hybridpf_batch_size_patches_count");
    assert!(
        batches < 8.0,
        "{batches} batches ran for a client that left"
    );
    // And the capacity is free again: a request needing most of it is admitted.
    let (status, _, _) = rt.block_on(post(
        &format!("{}/filter?alpha=0.5&iterations=1", s.http),
        cloud,
        "application/octet-stream",
    ));
    assert_eq!(status, 200);
}
