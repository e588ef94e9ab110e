//! Do no harm, end to end through the CLI with the embedded model and all
//! defaults: on shapes with thin walls between holes and with thin blades,
//! where one blind noise level per cloud used to push α to its cap and
//! overshoot, a noisy cloud comes back better than it went in, and a clean
//! cloud comes back almost unmoved (CD ≤ 0.2× and P2M ≤ 0.4× of what 1 %
//! noise costs the shape).

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hybridpf"))
}

fn mesh(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../shared/data/train-meshes/{name}.off"))
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("binary runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// (CD, P2M) ×10⁴ of `cloud` against the clean sample and the mesh.
fn eval(cloud: &Path, clean: &Path, mesh: &Path) -> (f64, f64) {
    let json = run(bin()
        .args(["eval", "--json", "--filtered"])
        .arg(cloud)
        .arg("--clean")
        .arg(clean)
        .arg("--mesh")
        .arg(mesh));
    let v: serde_json::Value = serde_json::from_str(&json).expect("eval prints JSON");
    (
        v["cd_x1e4"].as_f64().expect("cd"),
        v["p2m_x1e4"].as_f64().expect("p2m"),
    )
}

/// Noisy (level > 0) or clean input and filtered output, (CD, P2M) each.
fn filter_case(dir: &Path, name: &str, level: f64) -> ((f64, f64), (f64, f64)) {
    filter_noise(dir, name, "gaussian", level)
}

/// [`filter_case`] with noise of `kind`.
fn filter_noise(dir: &Path, name: &str, kind: &str, level: f64) -> ((f64, f64), (f64, f64)) {
    let m = mesh(name);
    let clean = dir.join(format!("{name}.clean.ply"));
    if !clean.exists() {
        run(bin()
            .arg("sample")
            .arg(&m)
            .arg(&clean)
            .args(["--points", "10000", "--seed", "1"]));
    }
    let input = dir.join(format!("{name}.{kind}.{level}.ply"));
    run(bin().arg("noise").arg(&clean).arg(&input).args([
        "--kind",
        kind,
        "--level",
        &level.to_string(),
        "--seed",
        "2",
    ]));
    let out = dir.join(format!("{name}.{kind}.{level}.out.ply"));
    run(bin().arg("filter").arg(&input).arg(&out));
    (eval(&input, &clean, &m), eval(&out, &clean, &m))
}

/// Both CD and P2M of `output` below those of `input`.
fn assert_better(case: &str, input: (f64, f64), output: (f64, f64)) {
    assert!(
        output.0 < input.0 && output.1 < input.1,
        "{case}: CD {:.3} → {:.3}, P2M {:.3} → {:.3}",
        input.0,
        output.0,
        input.1,
        output.1
    );
}

/// A clean cloud's output within the do-no-harm target: CD ≤ 0.2× and
/// P2M ≤ 0.4× of what 1 % noise costs the shape (its 1 % input's).
fn assert_unmoved(name: &str, output: (f64, f64), one_percent: (f64, f64)) {
    assert!(
        output.0 <= 0.2 * one_percent.0 && output.1 <= 0.4 * one_percent.1,
        "{name}, clean: CD {:.3} / P2M {:.3} against 1 % noise's {:.3} / {:.3}",
        output.0,
        output.1,
        one_percent.0,
        one_percent.1
    );
}

fn check_shape(name: &str, levels: &[f64]) {
    let dir = tempfile::tempdir().unwrap();
    let (one_percent, _) = filter_case(dir.path(), name, 0.01);
    for &level in levels {
        let (input, output) = filter_case(dir.path(), name, level);
        println!("{name} {level}: input {input:?} → output {output:?}");
        if level == 0.0 {
            assert_unmoved(name, output, one_percent);
        } else {
            assert_better(&format!("{name} at {level}"), input, output);
        }
    }
}

#[test]
fn thin_walls_between_holes_are_not_harmed() {
    check_shape("holes", &[0.0, 0.005, 0.01, 0.02]);
}

/// At 0.5 % the blade's P2M came back slightly worse (0.213 → 0.220) until
/// quiet clouds took one velocity step and one score step instead of two
/// score steps (`low_noise` in models/default.json).
#[test]
fn thin_blades_are_not_harmed() {
    check_shape("blade", &[0.0, 0.005, 0.01, 0.02]);
}

/// Quiet clouds, between clean and about 0.3 % noise (where real scans
/// read): the network's own error is as large as the noise there, and these
/// came back worse (oblong at 0.25 %: CD 0.38 → 0.57; dragknob 0.38 → 0.44;
/// lion-head under uniform noise in a ball of 0.5 %, a 0.22 % cloud: 0.30 →
/// 0.38) until quiet patches kept only part of their move (`quiet_gain` in
/// models/default.json).
#[test]
fn quiet_clouds_are_not_harmed() {
    let dir = tempfile::tempdir().unwrap();
    for (name, kind, level) in [
        ("oblong", "gaussian", 0.0025),
        ("b9_mesh", "gaussian", 0.0025),
        ("dragknob", "gaussian", 0.0025),
        ("lion-head", "uniform", 0.005),
        ("cross", "uniform", 0.005),
    ] {
        let (input, output) = filter_noise(dir.path(), name, kind, level);
        println!("{name} {kind} {level}: input {input:?} → output {output:?}");
        assert_better(&format!("{name}, {kind} {level}"), input, output);
    }
}

/// Quiet and clean clouds of thin blades (blade), thin bones and fine
/// detail (pinion's teeth, spool's grooves): the residual estimator read
/// their geometry as noise, up to 2× high, and every one of these noisy
/// clouds came back worse in CD or P2M (blade at Gaussian 0.25 %: CD 0.285
/// → 0.371, P2M 0.078 → 0.176), and the bones' clean cloud moved (CD 0 →
/// 0.12); the learned noise estimate (models/noise-head.*) reads the noise.
#[test]
fn quiet_thin_and_fine_clouds_are_not_harmed() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["blade", "bones", "pinion", "spool"] {
        for (kind, level) in [
            ("gaussian", 0.0025),
            ("uniform", 0.0025),
            ("uniform", 0.005),
        ] {
            let (input, output) = filter_noise(dir.path(), name, kind, level);
            println!("{name} {kind} {level}: input {input:?} → output {output:?}");
            assert_better(&format!("{name}, {kind} {level}"), input, output);
        }
        let (one_percent, _) = filter_case(dir.path(), name, 0.01);
        let (_, clean) = filter_case(dir.path(), name, 0.0);
        println!("{name} clean: {clean:?} against 1 % noise's {one_percent:?}");
        assert_unmoved(name, clean, one_percent);
    }
}
