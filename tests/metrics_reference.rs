//! `hybridpf eval` against an independent implementation of the same metrics
//! (tools/reference_metrics.py, numpy + scipy): within 1 % on CD, 2 % on P2M.

use std::path::{Path, PathBuf};
use std::process::Command;

use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::ply::write_ply;
use hybridpf_pointcloud::sampling::sample_blue_noise;
use hybridpf_pointcloud::{PointCloud, TriangleMesh};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn write_xyz(path: &Path, points: &[[f64; 3]]) {
    let text: String = points
        .iter()
        .map(|p| format!("{:.17e} {:.17e} {:.17e}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(path, text).unwrap();
}

fn json(out: std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn eval_agrees_with_the_numpy_reference() {
    let dir = tempfile::tempdir().unwrap();
    // A plain mesh, one with colour and polygons (COFF), and one far from the origin.
    for (name, points, kind, level) in [
        ("pig.off", 4000, NoiseKind::Gaussian, 0.02),
        ("cactus.off", 3000, NoiseKind::Laplace, 0.01),
        ("ALSTOM_TEST4.off", 5000, NoiseKind::Uniform, 0.03),
    ] {
        let mesh_path = root().join("../shared/data/train-meshes").join(name);
        let mesh = TriangleMesh::load(&mesh_path).unwrap();
        // The prediction has another size than the reference, as filtered clouds may.
        let clean = sample_blue_noise(&mesh, points, 7);
        let pred = add_noise(
            &sample_blue_noise(&mesh, points * 9 / 10, 8),
            kind,
            level,
            9,
        );
        let (clean_ply, pred_ply) = (dir.path().join("clean.ply"), dir.path().join("pred.ply"));
        let f64_type = hybridpf_pointcloud::ply::TypeName::parse("double").unwrap();
        std::fs::write(
            &clean_ply,
            write_ply(
                &PointCloud::from_positions_typed(clean.clone(), f64_type),
                None,
            ),
        )
        .unwrap();
        std::fs::write(
            &pred_ply,
            write_ply(
                &PointCloud::from_positions_typed(pred.clone(), f64_type),
                None,
            ),
        )
        .unwrap();
        let ours = json(
            Command::new(env!("CARGO_BIN_EXE_hybridpf"))
                .args(["eval", "--json", "--filtered"])
                .arg(&pred_ply)
                .arg("--clean")
                .arg(&clean_ply)
                .arg("--mesh")
                .arg(&mesh_path)
                .output()
                .unwrap(),
        );
        let (clean_xyz, pred_xyz) = (dir.path().join("clean.xyz"), dir.path().join("pred.xyz"));
        write_xyz(&clean_xyz, &clean);
        write_xyz(&pred_xyz, &pred);
        let reference = json(
            Command::new("python3")
                .arg(root().join("tools/reference_metrics.py"))
                .arg(&pred_xyz)
                .arg(&clean_xyz)
                .arg(&mesh_path)
                .output()
                .expect("python3 with numpy and scipy (installed by .ci/run)"),
        );
        let rel = |key: &str| {
            let (a, b) = (
                ours[key].as_f64().unwrap(),
                reference[key].as_f64().unwrap(),
            );
            (a - b).abs() / b
        };
        assert!(
            rel("cd_x1e4") < 0.01,
            "{name}: CD {} vs {}",
            ours["cd_x1e4"],
            reference["cd_x1e4"]
        );
        assert!(
            rel("p2m_x1e4") < 0.02,
            "{name}: P2M {} vs {}",
            ours["p2m_x1e4"],
            reference["p2m_x1e4"]
        );
        println!("{name}: ours {ours} reference {reference}");
    }
}
