//! Access control against the real server: the API key on every HTTP route
//! and gRPC call but the probes, jobs visible to their own key alone, the key
//! never logged, and TLS on both listeners with a certificate made here.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hybridpf_pointcloud::PointCloud;
use hybridpf_pointcloud::ply::write_ply;
use hybridpf_proto::pb;
use pb::denoiser_client::DenoiserClient;
use serde_json::Value;

const KEY_A: &str = "key-a-0123456789abcdef";
const KEY_B: &str = "key-b-fedcba9876543210";

/// A running `hybridpf serve` whose log goes to a file; killed when dropped.
struct Served {
    child: Child,
    http: String,
    grpc: String,
    log: std::path::PathBuf,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(dir: &Path, extra: &[&str], scheme: &str) -> Served {
    let log = dir.join("server.log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hybridpf"))
        .args(["serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
        .args(["--patch-size", "64", "--coverage", "1.5", "--jobs-dir"])
        .arg(dir.join("jobs"))
        .args(extra)
        // Everything the server logs, to look for the key in it.
        .env("RUST_LOG", "debug")
        .env_remove("HYBRIDPF_API_KEY")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("start hybridpf serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = |key: &str| {
        let found = line.split_whitespace().find_map(|w| w.strip_prefix(key));
        format!(
            "{scheme}://{}",
            found.unwrap_or_else(|| panic!("no address in {line:?}"))
        )
    };
    Served {
        http: addr("http="),
        grpc: addr("grpc="),
        child,
        log,
    }
}

/// `hybridpf health` against the server until it answers 200.
fn wait_ready(s: &Served, tls_cert: Option<&Path>) {
    let addr = s.http.split("://").nth(1).unwrap().to_string();
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if health(&addr, tls_cert) {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("server never became ready");
}

fn health(addr: &str, tls_cert: Option<&Path>) -> bool {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hybridpf"));
    cmd.args(["health", "--http", addr, "--timeout-s", "2"])
        .env_remove("HYBRIDPF_TLS_CERT")
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if let Some(cert) = tls_cert {
        cmd.arg("--tls-cert").arg(cert);
    }
    cmd.status().unwrap().success()
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn cloud(n: usize) -> Vec<u8> {
    let points: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let t = i as f64 * 0.05;
            [
                t.sin(),
                t.cos(),
                0.1 * (3.0 * t).sin() + 0.002 * ((i * 7919) % 13) as f64,
            ]
        })
        .collect();
    write_ply(&PointCloud::from_positions(points), None)
}

fn grpc_cloud(n: usize) -> pb::Cloud {
    let positions: Vec<u8> = (0..n)
        .flat_map(|i| {
            let t = i as f32 * 0.05;
            [t.sin(), t.cos(), 0.1 * (3.0 * t).sin()]
        })
        .flat_map(f32::to_le_bytes)
        .collect();
    pb::Cloud {
        num_points: n as u32,
        positions,
        positions_f64: false,
        attributes: vec![],
    }
}

/// Status, headers and body of one call, with `key` as a Bearer token.
async fn call(
    client: &reqwest::Client,
    method: reqwest::Method,
    url: &str,
    key: Option<&str>,
    body: Option<Vec<u8>>,
) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let mut request = client.request(method, url);
    if let Some(key) = key {
        request = request.header("authorization", format!("Bearer {key}"));
    }
    if let Some(body) = body {
        request = request.header("content-type", "application/ply").body(body);
    }
    let r = request.send().await.unwrap();
    let (status, headers) = (r.status().as_u16(), r.headers().clone());
    (status, headers, r.bytes().await.unwrap().to_vec())
}

async fn grpc_filter(
    client: &mut DenoiserClient<tonic::transport::Channel>,
    key: Option<&str>,
) -> Result<pb::FilterResponse, tonic::Status> {
    let mut request = tonic::Request::new(pb::FilterRequest {
        frame_id: "f".into(),
        cloud: Some(grpc_cloud(200)),
        options: None,
    });
    if let Some(key) = key {
        request
            .metadata_mut()
            .insert("authorization", format!("Bearer {key}").parse().unwrap());
    }
    client.filter(request).await.map(|r| r.into_inner())
}

#[test]
fn with_a_key_only_the_probes_answer_without_it_and_jobs_stay_with_their_key() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys");
    std::fs::write(&keys, format!("# two clients\n{KEY_A}\n{KEY_B}\n")).unwrap();
    let s = serve(
        dir.path(),
        &["--api-key-file", keys.to_str().unwrap()],
        "http",
    );
    wait_ready(&s, None);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let get = reqwest::Method::GET;
        let post = reqwest::Method::POST;
        for open in ["/healthz", "/readyz", "/", "/viewer.js", "/viewer.css"] {
            let (status, ..) =
                call(&c, get.clone(), &format!("{}{open}", s.http), None, None).await;
            assert_eq!(status, 200, "{open}");
        }
        for (method, path) in [
            (get.clone(), "/metrics"),
            (get.clone(), "/v1/info"),
            (get.clone(), "/openapi.json"),
            (post.clone(), "/filter"),
            (post.clone(), "/v1/points"),
            (post.clone(), "/v1/jobs"),
            (get.clone(), "/v1/jobs/00000000000000000000000000000000"),
        ] {
            let url = format!("{}{path}", s.http);
            for key in [None, Some("key-c-0123456789abcdef"), Some("")] {
                let (status, headers, body) =
                    call(&c, method.clone(), &url, key, Some(cloud(300))).await;
                assert_eq!(status, 401, "{path} with {key:?}");
                assert_eq!(headers["www-authenticate"], "Bearer realm=\"hybridpf\"");
                let body: Value = serde_json::from_slice(&body).unwrap();
                assert_eq!(body["error_type"], "unauthenticated", "{body}");
            }
        }
        // Either key of the file works.
        for key in [KEY_A, KEY_B] {
            let (status, headers, _) = call(
                &c,
                post.clone(),
                &format!("{}/filter", s.http),
                Some(key),
                Some(cloud(300)),
            )
            .await;
            assert_eq!(status, 200);
            assert_eq!(headers["x-point-count"], "300");
        }
        let (status, ..) = call(
            &c,
            get.clone(),
            &format!("{}/metrics", s.http),
            Some(KEY_A),
            None,
        )
        .await;
        assert_eq!(status, 200);

        // A job is its creator's: another key gets 404, as for no such job.
        let (status, _, job) = call(
            &c,
            post.clone(),
            &format!("{}/v1/jobs", s.http),
            Some(KEY_A),
            Some(cloud(500)),
        )
        .await;
        assert_eq!(status, 202);
        let job: Value = serde_json::from_slice(&job).unwrap();
        assert!(
            job.get("owner").is_none(),
            "the owner is not part of the answer: {job}"
        );
        let id = job["id"].as_str().unwrap();
        let url = format!("{}/v1/jobs/{id}", s.http);
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let (status, _, body) = call(&c, get.clone(), &url, Some(KEY_A), None).await;
            assert_eq!(status, 200);
            let v: Value = serde_json::from_slice(&body).unwrap();
            if v["state"] == "done" {
                break;
            }
            assert!(Instant::now() < deadline && v["state"] != "failed", "{v}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        for (method, u) in [
            (get.clone(), url.clone()),
            (get.clone(), format!("{url}/result")),
            (reqwest::Method::DELETE, url.clone()),
        ] {
            let (status, _, body) = call(&c, method.clone(), &u, Some(KEY_B), None).await;
            assert_eq!(status, 404, "{method} {u}");
            let body: Value = serde_json::from_slice(&body).unwrap();
            assert_eq!(body["error_type"], "not_found");
            let (status, ..) = call(&c, method.clone(), &u, None, None).await;
            assert_eq!(status, 401, "{method} {u}");
        }
        // The other key's DELETE did nothing: the result is still there.
        let (status, _, result) =
            call(&c, get.clone(), &format!("{url}/result"), Some(KEY_A), None).await;
        assert_eq!(status, 200);
        assert!(!result.is_empty());

        // gRPC: the Denoiser needs the key; health does not.
        let mut client = DenoiserClient::connect(s.grpc.clone()).await.unwrap();
        for key in [None, Some("key-c-0123456789abcdef")] {
            let e = grpc_filter(&mut client, key).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unauthenticated, "{key:?}: {e}");
        }
        let answer = grpc_filter(&mut client, Some(KEY_B)).await.unwrap();
        assert_eq!(answer.cloud.unwrap().num_points, 200);
        let channel = tonic::transport::Channel::from_shared(s.grpc.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        let status = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: "hybridpf.v1.Denoiser".into(),
            })
            .await
            .unwrap()
            .into_inner()
            .status;
        assert_eq!(
            status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
    });
    let mut log = String::new();
    std::fs::File::open(&s.log)
        .unwrap()
        .read_to_string(&mut log)
        .unwrap();
    assert!(!log.is_empty());
    for key in [KEY_A, KEY_B] {
        assert!(!log.contains(key), "the key is in the server's log");
    }
}

#[test]
fn a_key_given_on_the_command_line_is_not_logged_and_metrics_can_be_public() {
    let dir = tempfile::tempdir().unwrap();
    let s = serve(
        dir.path(),
        &["--api-key", KEY_A, "--metrics-public"],
        "http",
    );
    wait_ready(&s, None);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let (status, ..) = call(
            &c,
            reqwest::Method::GET,
            &format!("{}/metrics", s.http),
            None,
            None,
        )
        .await;
        assert_eq!(status, 200, "--metrics-public");
        let (status, ..) = call(
            &c,
            reqwest::Method::GET,
            &format!("{}/v1/info", s.http),
            None,
            None,
        )
        .await;
        assert_eq!(status, 401);
    });
    let log = std::fs::read_to_string(&s.log).unwrap();
    assert!(
        log.contains("hybridpf serve"),
        "the configuration is logged: {log}"
    );
    assert!(!log.contains(KEY_A), "the key is in the server's log");
}

#[test]
fn weak_keys_and_unusable_certificates_stop_the_server_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.pem");
    let not_pem = dir.path().join("not.pem");
    std::fs::write(&not_pem, "not a certificate").unwrap();
    for (args, expect) in [
        (vec!["--api-key", "short"], "at least 16 characters"),
        (
            vec![
                "--tls-cert",
                missing.to_str().unwrap(),
                "--tls-key",
                missing.to_str().unwrap(),
            ],
            "--tls-cert",
        ),
        (
            vec![
                "--tls-cert",
                not_pem.to_str().unwrap(),
                "--tls-key",
                not_pem.to_str().unwrap(),
            ],
            "--tls-cert",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_hybridpf"))
            .args(["serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
            .args(&args)
            .env_remove("HYBRIDPF_API_KEY")
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
    }
}

/// One HTTP/1.1 call over TLS trusting `ca` alone: the status and the head.
fn https(
    addr: &str,
    ca: &rcgen::Certificate,
    request_line: &str,
    key: Option<&str>,
    body: &[u8],
) -> (u16, String) {
    use std::io::Write;
    let mut roots = rustls::RootCertStore::empty();
    roots.add(ca.der().clone()).unwrap();
    #[allow(deprecated)] // ring, as the server (src/server/tls.rs)
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
    let connection = rustls::ClientConnection::new(Arc::new(config), name).unwrap();
    let socket = std::net::TcpStream::connect(addr).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let mut stream = rustls::StreamOwned::new(connection, socket);
    let auth = key.map_or(String::new(), |k| format!("Authorization: Bearer {k}\r\n"));
    write!(
        stream,
        "{request_line} HTTP/1.1\r\nHost: localhost\r\n{auth}Content-Type: application/ply\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .unwrap();
    stream.write_all(body).unwrap();
    stream.flush().unwrap();
    let mut answer = Vec::new();
    // The server closes after the answer; rustls reports a close without
    // close_notify as an error, after the bytes.
    let _ = stream.read_to_end(&mut answer);
    let text = String::from_utf8_lossy(&answer);
    let head = text
        .split("\r\n\r\n")
        .next()
        .unwrap_or_default()
        .to_string();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, head)
}

#[test]
fn tls_on_both_listeners_with_a_certificate_made_here() {
    let dir = tempfile::tempdir().unwrap();
    let made =
        rcgen::generate_simple_self_signed(vec!["localhost".into(), "127.0.0.1".into()]).unwrap();
    let (cert, key) = (dir.path().join("tls.crt"), dir.path().join("tls.key"));
    std::fs::write(&cert, made.cert.pem()).unwrap();
    std::fs::write(&key, made.signing_key.serialize_pem()).unwrap();
    let s = serve(
        dir.path(),
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
            "--api-key",
            KEY_A,
        ],
        "https",
    );
    // `hybridpf health` probes over TLS trusting exactly this certificate.
    wait_ready(&s, Some(&cert));
    let addr = s.http.trim_start_matches("https://").to_string();
    assert!(!health(&addr, None), "a plain-text probe of a TLS port");
    let other = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let other_cert = dir.path().join("other.crt");
    std::fs::write(&other_cert, other.cert.pem()).unwrap();
    assert!(
        !health(&addr, Some(&other_cert)),
        "a probe pinned to another certificate"
    );

    // HTTPS with a client that trusts the certificate (rustls, as the
    // server: reqwest's rustls backend would want a process-wide provider).
    let (status, head) = https(&addr, &made.cert, "POST /filter", Some(KEY_A), &cloud(300));
    assert_eq!(status, 200, "{head}");
    assert!(
        head.to_ascii_lowercase().contains("x-point-count: 300"),
        "{head}"
    );
    let (status, _) = https(&addr, &made.cert, "POST /filter", None, &cloud(300));
    assert_eq!(status, 401, "TLS does not stand in for the key");
    let (status, _) = https(&addr, &made.cert, "GET /readyz", None, &[]);
    assert_eq!(status, 200);

    rt().block_on(async {
        // Plain HTTP to the TLS port gets no answer.
        let plain = reqwest::Client::new()
            .get(format!("http://{addr}/healthz"))
            .timeout(Duration::from_secs(5))
            .send()
            .await;
        assert!(plain.is_err() || !plain.unwrap().status().is_success());

        let tls = tonic::transport::ClientTlsConfig::new()
            .ca_certificate(tonic::transport::Certificate::from_pem(made.cert.pem()))
            .domain_name("localhost");
        let channel = tonic::transport::Channel::from_shared(s.grpc.clone())
            .unwrap()
            .tls_config(tls)
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut client = DenoiserClient::new(channel);
        let answer = grpc_filter(&mut client, Some(KEY_A)).await.unwrap();
        assert_eq!(answer.cloud.unwrap().num_points, 200);
        let e = grpc_filter(&mut client, None).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        // Plain-text gRPC to the TLS port fails.
        let plain = s.grpc.replace("https://", "http://");
        let refused = async {
            let mut client = DenoiserClient::connect(plain).await.ok()?;
            grpc_filter(&mut client, Some(KEY_A)).await.ok()
        };
        let refused = tokio::time::timeout(Duration::from_secs(10), refused).await;
        assert!(
            !matches!(refused, Ok(Some(_))),
            "plain text answered on the TLS port"
        );
    });
}
