//! `/openapi.json` against the real server: a well-formed OpenAPI 3.1
//! document whose routes are exactly the ones the server answers, whose
//! query parameters the server accepts, and whose error body is the one sent.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use hybridpf_pointcloud::PointCloud;
use hybridpf_pointcloud::ply::write_ply;
use serde_json::Value;

#[path = "support/server.rs"]
mod support;
use support::Server;

/// Every route the router has (method, path).
const ROUTES: [(&str, &str); 14] = [
    ("post", "/filter"),
    ("post", "/v1/points"),
    ("get", "/"),
    ("get", "/viewer.js"),
    ("get", "/viewer.css"),
    ("get", "/healthz"),
    ("get", "/readyz"),
    ("get", "/metrics"),
    ("get", "/v1/info"),
    ("post", "/v1/jobs"),
    ("get", "/v1/jobs/{id}"),
    ("delete", "/v1/jobs/{id}"),
    ("get", "/v1/jobs/{id}/result"),
    ("get", "/openapi.json"),
];

const METHODS: [&str; 8] = [
    "get", "put", "post", "delete", "options", "head", "patch", "trace",
];

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn start(jobs: &std::path::Path) -> Server {
    let server = Server::spawn(&[
        "--patch-size",
        "64",
        "--coverage",
        "1.5",
        "--jobs-dir",
        jobs.to_str().unwrap(),
    ]);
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

/// A small wavy sheet, as PLY.
fn cloud() -> Vec<u8> {
    let pts: Vec<[f64; 3]> = (0..400)
        .map(|i| {
            let (x, y) = ((i % 20) as f64 / 20.0, (i / 20) as f64 / 20.0);
            [
                x,
                y,
                0.05 * (9.0 * x).sin() + 0.003 * ((i * 7919) % 13) as f64 / 13.0,
            ]
        })
        .collect();
    write_ply(&PointCloud::from_positions(pts), None)
}

/// The JSON answer of a GET.
fn get_json(rt: &tokio::runtime::Runtime, client: &reqwest::Client, url: &str) -> Value {
    let bytes = rt
        .block_on(async { client.get(url).send().await?.bytes().await })
        .unwrap();
    serde_json::from_slice(&bytes).unwrap()
}

/// Every `$ref` under `value`.
fn refs(value: &Value, out: &mut Vec<String>) {
    match value {
        Value::Object(map) => {
            for (k, v) in map {
                if k == "$ref" {
                    out.push(v.as_str().expect("a $ref is a string").to_string());
                } else {
                    refs(v, out);
                }
            }
        }
        Value::Array(items) => items.iter().for_each(|v| refs(v, out)),
        _ => {}
    }
}

#[test]
fn the_document_describes_exactly_the_routes_the_server_answers() {
    let jobs = tempfile::tempdir().unwrap();
    let server = start(jobs.path());
    let rt = rt();
    let client = reqwest::Client::new();
    let base = server.http.clone();
    let r = rt
        .block_on(client.get(format!("{base}/openapi.json")).send())
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/json");
    let doc: Value = serde_json::from_slice(&rt.block_on(r.bytes()).unwrap()).unwrap();

    // Well formed: version, info, and every operation answers something.
    assert!(
        doc["openapi"].as_str().unwrap().starts_with("3.1"),
        "{}",
        doc["openapi"]
    );
    assert_eq!(doc["info"]["title"], "hybridpf");
    assert!(doc["info"]["version"].is_string());
    let paths = doc["paths"].as_object().expect("paths");
    let mut documented = BTreeSet::new();
    for (path, item) in paths {
        assert!(path.starts_with('/'), "{path}");
        for (method, op) in item.as_object().unwrap() {
            assert!(METHODS.contains(&method.as_str()), "{method} {path}");
            let responses = op["responses"].as_object().expect("responses");
            assert!(!responses.is_empty(), "{method} {path} answers nothing");
            for (status, response) in responses {
                assert!(
                    status.parse::<u16>().is_ok_and(|s| (100..600).contains(&s)),
                    "{method} {path}: status {status}"
                );
                assert!(
                    response["description"].is_string(),
                    "{method} {path} {status}"
                );
            }
            // Path parameters are declared and required.
            for name in path
                .split('/')
                .filter_map(|s| s.strip_prefix('{')?.strip_suffix('}'))
            {
                let declared = op["parameters"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .any(|p| p["name"] == name && p["in"] == "path" && p["required"] == true);
                assert!(declared, "{method} {path}: path parameter {name}");
            }
            documented.insert((method.clone(), path.clone()));
        }
    }
    // Every reference resolves inside the document.
    let mut all = Vec::new();
    refs(&doc, &mut all);
    assert!(!all.is_empty());
    for r in &all {
        let pointer = r
            .strip_prefix('#')
            .unwrap_or_else(|| panic!("external $ref {r}"));
        assert!(doc.pointer(pointer).is_some(), "dangling $ref {r}");
    }

    // Exactly the router's routes.
    let routes: BTreeSet<(String, String)> = ROUTES
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    assert_eq!(documented, routes);

    // And the server answers each one: no 405, and no router 404 (a job
    // that does not exist is a 404 with our error body, not an empty one).
    for (method, path) in &routes {
        let url = format!("{base}{}", path.replace("{id}", "no-such-job"));
        let request = match method.as_str() {
            "get" => client.get(&url),
            "post" => client.post(&url).body(cloud()),
            "delete" => client.delete(&url),
            other => panic!("{other}"),
        };
        let r = rt.block_on(request.send()).unwrap();
        let status = r.status().as_u16();
        assert_ne!(status, 405, "{method} {path}");
        let body = rt.block_on(r.bytes()).unwrap();
        if status == 404 {
            let err: Value = serde_json::from_slice(&body)
                .unwrap_or_else(|_| panic!("{method} {path}: a router 404"));
            assert_eq!(err["error_type"], "not_found", "{method} {path}");
        }
        let op = &doc["paths"][path][method];
        assert!(
            op["responses"].get(status.to_string()).is_some(),
            "{method} {path}: {status} is not documented"
        );
    }
    // A route that is not there is a plain 404.
    let r = rt
        .block_on(client.get(format!("{base}/no-such-route")).send())
        .unwrap();
    assert_eq!(r.status(), 404);
}

#[test]
fn documented_query_parameters_and_media_types_are_the_ones_accepted() {
    let jobs = tempfile::tempdir().unwrap();
    let server = start(jobs.path());
    let rt = rt();
    let client = reqwest::Client::new();
    let base = server.http.clone();
    let doc = get_json(&rt, &client, &format!("{base}/openapi.json"));
    let filter = &doc["paths"]["/filter"]["post"];
    // A valid value for each documented query parameter.
    let example = |name: &str| match name {
        "alpha" => "auto",
        "iterations" => "1",
        "format" => "ply",
        "outliers" => "classify",
        "outlier_k" => "8",
        "outlier_multiplier" => "3",
        "outlier_class" => "7",
        "classes" => "2,6",
        "emit" => "displacement",
        other => panic!("documented query parameter '{other}' has no example here"),
    };
    let params: Vec<String> = filter["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["in"] == "query")
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(params.len(), 9, "{params:?}");
    for p in &params {
        let r = rt
            .block_on(
                client
                    .post(format!("{base}/filter?{p}={}", example(p)))
                    .body(cloud())
                    .send(),
            )
            .unwrap();
        // `classes` needs LAS classes; with a PLY it is refused as malformed
        // input, not as an unknown parameter.
        let status = r.status().as_u16();
        let body = rt.block_on(r.text()).unwrap();
        assert!(
            status == 200 || (p == "classes" && status == 400 && !body.contains("unknown")),
            "{p}: {status} {body}"
        );
    }
    // Anything else is refused, in the documented error body.
    let r = rt
        .block_on(
            client
                .post(format!("{base}/filter?colour=red"))
                .body(cloud())
                .send(),
        )
        .unwrap();
    assert_eq!(r.status(), 400);
    let err: Value = serde_json::from_slice(&rt.block_on(r.bytes()).unwrap()).unwrap();
    assert_eq!(err["error_type"], "malformed_input");
    let error_schema = doc
        .pointer("/components/schemas/ErrorBody/properties")
        .and_then(Value::as_object)
        .expect("ErrorBody schema");
    let sent: BTreeSet<&String> = err.as_object().unwrap().keys().collect();
    let schema: BTreeSet<&String> = error_schema.keys().collect();
    assert_eq!(sent, schema);

    // Out-of-range values are refused before anything runs or is spooled
    // (schemathesis found a job accepted with iterations=33).
    for query in [
        "iterations=33",
        "alpha=-1",
        "alpha=0",
        "alpha=nan",
        "outlier_k=65",
    ] {
        for route in ["/filter", "/v1/jobs"] {
            let r = rt
                .block_on(
                    client
                        .post(format!("{base}{route}?{query}"))
                        .body(cloud())
                        .send(),
                )
                .unwrap();
            assert_eq!(r.status(), 400, "{route}?{query}");
        }
    }
    assert_eq!(
        std::fs::read_dir(jobs.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().is_dir())
            .count(),
        0,
        "a refused job left a spool entry"
    );

    // The request's media types are the formats the server reads.
    let info = get_json(&rt, &client, &format!("{base}/v1/info"));
    let mut formats: BTreeSet<String> = info["formats"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["media_type"].as_str().unwrap().to_string())
        .collect();
    formats.insert("application/octet-stream".into());
    for op in [filter, &doc["paths"]["/v1/jobs"]["post"]] {
        let media: BTreeSet<String> = op["requestBody"]["content"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        assert_eq!(media, formats);
    }
    let answered: BTreeSet<String> = filter["responses"]["200"]["content"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    assert_eq!(answered, formats);
}
