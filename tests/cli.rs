//! The `hybridpf` binary end to end: fidelity of `filter --iterations 0` on PLY
//! files written by real tools, sample → noise → eval, and clean failures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use hybridpf_pointcloud::ply::{ReadLimits, read_ply};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hybridpf"))
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ply")
}

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared")
}

fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("binary runs");
    assert!(
        out.status.success(),
        "{:?} failed: {}",
        cmd,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().expect("binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{cmd:?} should fail");
    // 1: the command failed; 2: clap refused the arguments.
    assert!(matches!(out.status.code(), Some(1 | 2)), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

fn header(bytes: &[u8]) -> &[u8] {
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .expect("has a header");
    &bytes[..end]
}

#[test]
fn real_tool_files_pass_through_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let mut seen = 0;
    for entry in std::fs::read_dir(fixtures()).unwrap() {
        let input = entry.unwrap().path();
        let output = dir.path().join(input.file_name().unwrap());
        // Small patches and low coverage so that extra patches and multi-patch stitching are exercised.
        run_ok(bin().arg("filter").arg(&input).arg(&output).args([
            "--iterations",
            "0",
            "--patch-size",
            "64",
            "--coverage",
            "1.5",
        ]));
        let (a, b) = (
            std::fs::read(&input).unwrap(),
            std::fs::read(&output).unwrap(),
        );
        let (ca, cb) = (
            read_ply(&a, &ReadLimits::default()).unwrap(),
            read_ply(&b, &ReadLimits::default()).unwrap(),
        );
        assert_eq!(
            ca,
            cb,
            "{}: every element, property, type and value",
            input.display()
        );
        assert_eq!(header(&a), header(&b), "{}: header", input.display());
        if ca.encoding != hybridpf_pointcloud::Encoding::Ascii {
            assert_eq!(
                a,
                b,
                "{}: binary files come back byte for byte",
                input.display()
            );
        }
        seen += 1;
    }
    assert!(seen >= 5, "fixtures missing");
}

#[test]
fn format_can_be_converted() {
    let dir = tempfile::tempdir().unwrap();
    let input = fixtures().join("cloudcompare_ascii_crlf.ply");
    let output = dir.path().join("out.ply");
    run_ok(bin().arg("filter").arg(&input).arg(&output).args([
        "--iterations",
        "0",
        "--format",
        "binary-big-endian",
    ]));
    let a = read_ply(&std::fs::read(&input).unwrap(), &ReadLimits::default()).unwrap();
    let b = read_ply(&std::fs::read(&output).unwrap(), &ReadLimits::default()).unwrap();
    assert_eq!(b.encoding, hybridpf_pointcloud::Encoding::BinaryBigEndian);
    assert_eq!((a.positions, a.elements), (b.positions, b.elements));
}

#[test]
fn filter_refuses_what_it_cannot_do_and_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let input = fixtures().join("open3d_ascii.ply");
    let out = dir.path().join("o.ply");
    if !cfg!(feature = "wgpu") {
        let msg = run_err(
            bin()
                .arg("filter")
                .arg(&input)
                .arg(&out)
                .args(["--backend", "wgpu"]),
        );
        assert!(msg.contains("no GPU backend"), "{msg}");
        assert!(!out.exists());
    }
    let msg = run_err(
        bin()
            .arg("filter")
            .arg(&input)
            .arg(&out)
            .args(["--model", "/nonexistent/model.bpk"]),
    );
    assert!(msg.contains("model.json"), "{msg}");
    let msg = run_err(bin().arg("filter").arg(&input).arg(&out).arg("--alpha=-1"));
    assert!(msg.contains("positive number"), "{msg}");

    let bad = dir.path().join("bad.ply");
    std::fs::write(&bad, b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0").unwrap();
    let msg = run_err(
        bin()
            .arg("filter")
            .arg(&bad)
            .arg(&out)
            .args(["--iterations", "0"]),
    );
    assert!(msg.contains("4000000000") && msg.contains("limit"), "{msg}");
    let msg = run_err(bin().arg("filter").arg(&bad).arg(&out).args([
        "--iterations",
        "0",
        "--max-points",
        "5000000000",
    ]));
    assert!(msg.contains("more data than the body holds"), "{msg}");

    std::fs::write(&bad, b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\nnan 1 1\n").unwrap();
    let msg = run_err(
        bin()
            .arg("filter")
            .arg(&bad)
            .arg(&out)
            .args(["--iterations", "0"]),
    );
    assert!(msg.contains("non-finite"), "{msg}");
    let msg = run_err(
        bin()
            .arg("filter")
            .arg(dir.path().join("missing.ply"))
            .arg(&out)
            .args(["--iterations", "0"]),
    );
    assert!(msg.contains("missing.ply"), "{msg}");
    let msg = run_err(bin().arg("filter").arg(&input).arg(&out).args([
        "--iterations",
        "0",
        "--max-bytes",
        "100",
    ]));
    assert!(msg.contains("over the 100-byte limit"), "{msg}");
}

#[test]
fn the_embedded_model_filters_every_point_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let input = fixtures().join("meshlab_faces_rgba_quality.ply");
    let out = dir.path().join("o.ply");
    let run = run_ok(
        bin()
            .arg("filter")
            .arg(&input)
            .arg(&out)
            .args(["--patch-size", "100"]),
    );
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("alpha=auto: estimated noise"), "{stderr}");
    let (a, b) = (std::fs::read(&input).unwrap(), std::fs::read(&out).unwrap());
    let (ca, cb) = (
        read_ply(&a, &ReadLimits::default()).unwrap(),
        read_ply(&b, &ReadLimits::default()).unwrap(),
    );
    assert_eq!(ca.len(), cb.len());
    assert_eq!(
        ca.elements
            .iter()
            .map(|e| &e.properties)
            .collect::<Vec<_>>()
            .len(),
        cb.elements.len()
    );
    for (ea, eb) in ca.elements.iter().zip(&cb.elements) {
        for (pa, pb) in ea.properties.iter().zip(&eb.properties) {
            assert_eq!(
                (pa.name.as_str(), pa.kind, &pa.column),
                (pb.name.as_str(), pb.kind, &pb.column)
            );
        }
    }
    let info = run_ok(bin().args(["info", "--json"]));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    if info["placeholder"].as_bool() == Some(true) {
        // The placeholder's score head is zero: points must come back exactly.
        assert!(stderr.contains("placeholder"), "{stderr}");
        assert_eq!(ca.positions, cb.positions);
    } else {
        let moved = ca
            .positions
            .iter()
            .zip(&cb.positions)
            .filter(|(p, q)| p != q)
            .count();
        assert!(moved > ca.len() / 2, "a trained model moves most points");
    }
}

#[test]
fn info_reports_the_presets() {
    let out = run_ok(bin().args(["info", "--json"]));
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["architecture"], "hybridpf");
    assert_eq!(info["presets"]["paper"]["parameters"], 481_606);
    assert_eq!(info["presets"]["paper"]["inference_parameters"], 398_531);
    assert!(
        info["parameters"].as_u64().unwrap() > 0
            && info["inference_parameters"].as_u64().unwrap() > 0
    );
    assert!(info["provenance"].as_str().unwrap().len() > 20);
    assert_eq!(info["backend"], "cpu");
    let text = String::from_utf8(run_ok(bin().arg("info")).stdout).unwrap();
    assert!(text.contains("preset paper"), "{text}");
}

#[test]
fn flags_read_environment_variables() {
    let dir = tempfile::tempdir().unwrap();
    let input = fixtures().join("open3d_ascii.ply");
    let out = dir.path().join("o.ply");
    run_ok(
        bin()
            .arg("filter")
            .arg(&input)
            .arg(&out)
            .env("HYBRIDPF_ITERATIONS", "0")
            .env("HYBRIDPF_FORMAT", "binary-little-endian"),
    );
    let c = read_ply(&std::fs::read(&out).unwrap(), &ReadLimits::default()).unwrap();
    assert_eq!(
        c.encoding,
        hybridpf_pointcloud::Encoding::BinaryLittleEndian
    );
}

#[test]
fn sample_noise_eval() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = shared().join("data/train-meshes/pig.off");
    let clean = dir.path().join("clean.ply");
    let noisy = dir.path().join("noisy.ply");
    run_ok(
        bin()
            .arg("sample")
            .arg(&mesh)
            .arg(&clean)
            .args(["--points", "3000", "--seed", "1"]),
    );
    let c = read_ply(&std::fs::read(&clean).unwrap(), &ReadLimits::default()).unwrap();
    assert_eq!(c.len(), 3000);
    run_ok(
        bin()
            .arg("noise")
            .arg(&clean)
            .arg(&noisy)
            .args(["--kind", "gaussian", "--level", "0.02", "--seed", "2"]),
    );

    let eval = |filtered: &Path| -> serde_json::Value {
        let out = run_ok(
            bin()
                .arg("eval")
                .arg("--filtered")
                .arg(filtered)
                .arg("--clean")
                .arg(&clean)
                .arg("--mesh")
                .arg(&mesh)
                .arg("--json"),
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let exact = eval(&clean);
    let noisy_scores = eval(&noisy);
    assert_eq!(exact["cd_x1e4"].as_f64(), Some(0.0));
    let (cd, p2m) = (
        noisy_scores["cd_x1e4"].as_f64().unwrap(),
        noisy_scores["p2m_x1e4"].as_f64().unwrap(),
    );
    // 2 % Gaussian noise on a 3K-point cloud lands in the range the field reports for noisy inputs.
    assert!((3.0..30.0).contains(&cd), "cd {cd}");
    assert!(
        p2m > exact["p2m_x1e4"].as_f64().unwrap() && p2m < 20.0,
        "p2m {p2m}"
    );

    let text = String::from_utf8(
        run_ok(
            bin()
                .arg("eval")
                .arg("--filtered")
                .arg(&noisy)
                .arg("--clean")
                .arg(&clean),
        )
        .stdout,
    )
    .unwrap();
    assert!(text.starts_with("CD"), "{text}");
    for kind in ["nonisotropic", "uniform", "laplace"] {
        run_ok(
            bin()
                .arg("noise")
                .arg(&clean)
                .arg(&noisy)
                .args(["--kind", kind, "--level", "0.01"]),
        );
    }
    run_err(
        bin()
            .arg("noise")
            .arg(&clean)
            .arg(&noisy)
            .args(["--kind", "pink", "--level", "0.01"])
            .stderr(std::process::Stdio::piped()),
    );
}

/// The shipped model, run blind (alpha=auto) on a shape held out of training,
/// must bring the cloud closer to the surface. A placeholder is exempt.
#[test]
fn the_embedded_model_denoises_a_held_out_shape() {
    let info = run_ok(bin().args(["info", "--json"]));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    if info["placeholder"].as_bool() == Some(true) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // "tripod" is one of the trainer's validation meshes (crates/train/src/data.rs).
    let mesh = shared().join("data/train-meshes/tripod.off");
    let (clean, noisy, filtered) = (
        dir.path().join("clean.ply"),
        dir.path().join("noisy.ply"),
        dir.path().join("filtered.ply"),
    );
    run_ok(
        bin()
            .arg("sample")
            .arg(&mesh)
            .arg(&clean)
            .args(["--points", "5000", "--seed", "3"]),
    );
    run_ok(
        bin()
            .arg("noise")
            .arg(&clean)
            .arg(&noisy)
            .args(["--kind", "gaussian", "--level", "0.02", "--seed", "4"]),
    );
    run_ok(
        bin()
            .arg("filter")
            .arg(&noisy)
            .arg(&filtered)
            .args(["--coverage", "2"]),
    );
    let eval = |cloud: &Path| -> (f64, f64) {
        let out = run_ok(
            bin()
                .arg("eval")
                .arg("--filtered")
                .arg(cloud)
                .arg("--clean")
                .arg(&clean)
                .arg("--mesh")
                .arg(&mesh)
                .arg("--json"),
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        (
            v["cd_x1e4"].as_f64().unwrap(),
            v["p2m_x1e4"].as_f64().unwrap(),
        )
    };
    let (noisy_cd, noisy_p2m) = eval(&noisy);
    let (cd, p2m) = eval(&filtered);
    assert!(cd < 0.85 * noisy_cd, "CD {noisy_cd} → {cd}");
    assert!(p2m < 0.75 * noisy_p2m, "P2M {noisy_p2m} → {p2m}");
}

#[test]
fn render_draws_one_cloud_or_a_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = fixtures().join("open3d_double_normals_colors.ply");
    let moved = dir.path().join("moved.ply");
    run_ok(
        bin()
            .args(["filter", "--alpha", "0.5"])
            .arg(&cloud)
            .arg(&moved),
    );
    let png_size = |path: &Path| {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: width and height, big-endian, after the 8-byte signature and 8 bytes of chunk header.
        let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
        (be(16), be(20))
    };
    let one = dir.path().join("one.png");
    run_ok(
        bin()
            .arg("render")
            .arg(&cloud)
            .arg(&one)
            .args(["--size", "320x240"]),
    );
    assert_eq!(png_size(&one), (320, 240));
    let two = dir.path().join("two.png");
    run_ok(
        bin()
            .arg("render")
            .arg(&cloud)
            .arg(&two)
            .arg("--compare")
            .arg(&moved)
            .args(["--size", "200x200", "--azimuth", "-60", "--elevation", "45"]),
    );
    // Two panels and the legend.
    assert_eq!(png_size(&two), (2 * 200 + 190, 200));
    // Different point counts cannot be compared point by point.
    let other = fixtures().join("cloudcompare_big_endian_scalars.ply");
    let err = run_err(
        bin()
            .arg("render")
            .arg(&cloud)
            .arg(&two)
            .arg("--compare")
            .arg(&other),
    );
    assert!(err.contains("same points in the same order"), "{err}");
    let err = run_err(
        bin()
            .arg("render")
            .arg(&cloud)
            .arg(&one)
            .args(["--size", "5x5"]),
    );
    assert!(err.contains("--size"), "{err}");
}
