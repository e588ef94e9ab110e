//! The training binary end to end on a tiny problem: train, stop, resume,
//! validate, and the files a run leaves behind.

use std::path::{Path, PathBuf};
use std::process::Command;

fn shared_meshes() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/train-meshes")
}

/// Two training meshes and one held-out mesh, linked into a folder of their own.
fn mesh_folder(dir: &Path) -> PathBuf {
    let folder = dir.join("meshes");
    std::fs::create_dir_all(&folder).unwrap();
    for name in ["cube-meshed.off", "sphere966.off", "cactus.off"] {
        std::fs::copy(shared_meshes().join(name), folder.join(name)).unwrap();
    }
    folder
}

fn train(dir: &Path, extra: &[&str]) -> std::process::Output {
    let meshes = mesh_folder(dir);
    Command::new(env!("CARGO_BIN_EXE_hybridpf-train"))
        .arg("train")
        .args(["--run", dir.join("run").to_str().unwrap()])
        .args(["--meshes", meshes.to_str().unwrap()])
        .args(["--cache", dir.join("cache").to_str().unwrap()])
        .args([
            "--preset",
            "fast",
            "--batch",
            "2",
            "--patch-size",
            "64",
            "--log-every",
            "1",
        ])
        .args([
            "--val-points",
            "10000",
            "--val-levels",
            "0.02",
            "--val-patch-size",
            "500",
        ])
        .args(["--val-coverage", "1", "--val-iterations", "1"])
        .args(extra)
        .output()
        .expect("run hybridpf-train")
}

fn log_lines(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("run/log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_run_trains_stops_resumes_and_validates() {
    let dir = tempfile::tempdir().unwrap();
    let out = train(dir.path(), &["--steps", "2", "--no-final-validation"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let latest = std::fs::read_to_string(dir.path().join("run/latest")).unwrap();
    assert_eq!(latest.trim(), "step-0000002");
    for file in ["model.bpk", "model.json", "optimizer.bpk", "state.json"] {
        assert!(
            dir.path()
                .join("run")
                .join(latest.trim())
                .join(file)
                .exists(),
            "{file}"
        );
    }
    let steps: Vec<u64> = log_lines(dir.path())
        .iter()
        .filter_map(|l| l["step"].as_u64().filter(|_| l.get("loss").is_some()))
        .collect();
    assert_eq!(steps, vec![1, 2]);

    // A second start without --resume refuses to overwrite the run.
    let again = train(dir.path(), &["--steps", "2"]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));

    // Resuming continues the step count (at a new learning rate, recorded in
    // the run's config and log), then validates on the held-out mesh.
    let out = train(dir.path(), &["--resume", "--steps", "3", "--lr", "3e-5"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("resuming") && stderr.contains("step 2"),
        "{stderr}"
    );
    let lines = log_lines(dir.path());
    let steps: Vec<u64> = lines
        .iter()
        .filter_map(|l| l["step"].as_u64().filter(|_| l.get("loss").is_some()))
        .collect();
    assert_eq!(steps, vec![1, 2, 3]);
    let lrs: Vec<f64> = lines.iter().filter_map(|l| l["lr"].as_f64()).collect();
    assert_eq!(lrs, vec![1e-4, 1e-4, 3e-5]);
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/run.json")).unwrap())
            .unwrap();
    assert_eq!(config["lr"], 1e-4);
    assert_eq!(
        config["lr_changes"],
        serde_json::json!([{"from_step": 2, "lr": 3e-5}])
    );
    let validation = lines
        .iter()
        .find_map(|l| l.get("validation"))
        .expect("a validation cell in the log");
    assert_eq!(validation["mesh"], "cactus");
    assert_eq!(validation["points"], 10000);
    assert!(validation["noisy_cd"].as_f64().unwrap() > 0.0);
    assert!(validation["cd"].as_f64().unwrap().is_finite());
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("run/best/state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(state["step"], 3);
    // The saved model is a proper record: it loads and says where it came from.
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("run/best/model.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["placeholder"], false);
    assert!(meta["provenance"].as_str().unwrap().contains("3 steps"));
}

#[test]
fn measure_prints_a_row_per_preset() {
    let dir = tempfile::tempdir().unwrap();
    let meshes = mesh_folder(dir.path());
    let out = Command::new(env!("CARGO_BIN_EXE_hybridpf-train"))
        .args([
            "measure",
            "--presets",
            "fast",
            "--batch",
            "1",
            "--steps",
            "1",
        ])
        .args(["--meshes", meshes.to_str().unwrap()])
        .args(["--cache", dir.path().join("cache").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.lines().any(|l| l.starts_with("| fast | 1 |")),
        "{stdout}"
    );
}

#[test]
fn a_distillation_trains_cheaper_layers_from_a_teacher_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    // The teacher: one step of a tiny fast-preset run.
    let teacher_dir = dir.path().join("teacher");
    let out = train(&teacher_dir, &["--steps", "1", "--no-final-validation"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let teacher = teacher_dir.join("run/step-0000001/model.bpk");

    let student_dir = dir.path().join("student");
    let distil = |extra: &[&str]| {
        let mut args = vec![
            "--teacher",
            teacher.to_str().unwrap(),
            "--long-rank",
            "8",
            "--long-k3",
            "8",
            "--no-final-validation",
        ];
        args.extend_from_slice(extra);
        train(&student_dir, &args)
    };
    let out = distil(&["--steps", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The run keeps its own copy of the teacher: replacing the original
    // (as a shipped default is replaced by its student) does not change what
    // a resume learns from.
    let original = std::fs::read(&teacher).unwrap();
    assert_eq!(
        std::fs::read(student_dir.join("run/teacher.bpk")).unwrap(),
        original
    );
    std::fs::write(&teacher, b"replaced").unwrap();
    let out = distil(&["--resume", "--steps", "3"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(&teacher, original).unwrap();
    let losses: Vec<f64> = log_lines(&student_dir)
        .iter()
        .filter_map(|l| l["distill_loss"].as_f64())
        .collect();
    assert_eq!(losses.len(), 3);
    assert!(
        losses.iter().all(|l| l.is_finite() && *l > 0.0),
        "{losses:?}"
    );
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(student_dir.join("run/run.json")).unwrap())
            .unwrap();
    assert_eq!(config["distill"]["teacher"], teacher.to_str().unwrap());
    assert_eq!(config["train_long"], false);

    // The student is a servable record of the cheaper architecture; the
    // frozen layers are still the teacher's, the trained ones moved.
    let device = burn::prelude::Device::flex();
    let load = |path: &Path| hybridpf_model::weights::load(path, &device).unwrap();
    let (teacher_model, _) = load(&teacher);
    let (student, meta) = load(&student_dir.join("run/step-0000003/model.bpk"));
    assert_eq!(
        meta.config.long_conv3,
        Some(hybridpf_model::CheapConv::new(Some(8), 8))
    );
    assert!(meta.provenance.contains("distilled"), "{}", meta.provenance);
    let values = |t: burn::prelude::Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    let conv1 = |m: &hybridpf_model::HybridPf| values(m.long_encoder.conv1.edge_out.weight.val());
    assert_eq!(conv1(&student), conv1(&teacher_model));
    assert_eq!(student.long_encoder.k3, 8);
    assert_eq!(
        student
            .long_encoder
            .conv3
            .edge_down
            .as_ref()
            .unwrap()
            .weight
            .dims(),
        [128, 8]
    );
    let short = |m: &hybridpf_model::HybridPf| values(m.short_encoder.conv1.edge_out.weight.val());
    assert_ne!(short(&student), short(&teacher_model));

    // A student teaches a cheaper one: E_L's factored layer re-factored to a
    // lower rank, E_S's third layer and D_S's graphs made cheaper too.
    let grandchild = dir.path().join("grandchild");
    let again = train(
        &grandchild,
        &[
            "--teacher",
            student_dir
                .join("run/step-0000003/model.bpk")
                .to_str()
                .unwrap(),
            "--long-rank",
            "4",
            "--long-k3",
            "8",
            "--short-rank",
            "16",
            "--short-k3",
            "8",
            "--short-decoder-k",
            "8",
            "--steps",
            "1",
            "--no-final-validation",
        ],
    );
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let (cheaper, meta) = load(&grandchild.join("run/step-0000001/model.bpk"));
    let c = &meta.config;
    assert_eq!(
        c.long_conv3,
        Some(hybridpf_model::CheapConv::new(Some(4), 8))
    );
    assert_eq!(
        c.short_conv3,
        Some(hybridpf_model::CheapConv::new(Some(16), 8))
    );
    assert_eq!(c.short_decoder_k, Some(8));
    assert_eq!(cheaper.short_encoder.k3, 8);
    assert_eq!(cheaper.short_edge_decoder.as_ref().unwrap().k, 8);
    assert_eq!(conv1(&cheaper), conv1(&teacher_model));
    // Out-of-range sizes are refused before anything is written.
    let refused = train(
        &dir.path().join("refused"),
        &[
            "--teacher",
            teacher.to_str().unwrap(),
            "--short-rank",
            "1000",
            "--steps",
            "1",
        ],
    );
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--short-rank 1 to 128"));
}

/// What a run writes into its log for each step, without the timings.
fn step_losses(dir: &Path) -> Vec<(u64, f64, f64)> {
    log_lines(dir)
        .iter()
        .filter(|l| l.get("loss").is_some())
        .map(|l| {
            (
                l["step"].as_u64().unwrap(),
                l["loss"].as_f64().unwrap(),
                l["short_loss"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_resumed_run_in_a_fresh_checkout_takes_the_same_steps_as_an_unbroken_one() {
    // The regime of issue 29: mixed noise, procedural shapes, the auction.
    let options = [
        "--noise-mix",
        "0.2,0.001,0.035,0.5",
        "--procedural",
        "2",
        "--assignment",
        "auction",
        "--seed",
        "5",
        "--no-final-validation",
    ];
    let with = |extra: &[&str]| -> Vec<String> {
        options.iter().chain(extra).map(|s| s.to_string()).collect()
    };
    let run = |dir: &Path, args: Vec<String>| {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = train(dir, &args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let unbroken = tempfile::tempdir().unwrap();
    run(unbroken.path(), with(&["--steps", "4"]));

    // Two steps, then the run folder alone (as committed) moves to a fresh
    // place with an empty cache, as a new session on a new machine has it.
    let first = tempfile::tempdir().unwrap();
    run(first.path(), with(&["--steps", "2"]));
    let fresh = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(fresh.path().join("run")).unwrap();
    for entry in std::fs::read_dir(first.path().join("run")).unwrap() {
        let entry = entry.unwrap();
        let to = fresh.path().join("run").join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            std::fs::create_dir_all(&to).unwrap();
            for file in std::fs::read_dir(entry.path()).unwrap() {
                let file = file.unwrap();
                std::fs::copy(file.path(), to.join(file.file_name())).unwrap();
            }
        } else {
            std::fs::copy(entry.path(), &to).unwrap();
        }
    }
    drop(first);
    run(fresh.path(), with(&["--resume", "--steps", "4"]));

    let expected = step_losses(unbroken.path());
    assert_eq!(
        expected.iter().map(|s| s.0).collect::<Vec<_>>(),
        [1, 2, 3, 4]
    );
    assert_eq!(step_losses(fresh.path()), expected);
    // And the weights after step 4 are the same: the network's outputs on
    // one input agree to the bit (the files differ only in their parameter ids).
    let device = burn::prelude::Device::flex();
    let outputs = |dir: &Path| {
        let (model, _) =
            hybridpf_model::weights::load(&dir.join("run/step-0000004/model.bpk"), &device)
                .unwrap();
        let x: Vec<f32> = (0..64 * 3)
            .map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 0.2)
            .collect();
        let x = burn::prelude::Tensor::<3>::from_data(
            burn::prelude::TensorData::new(x, [1, 64, 3]),
            &device,
        );
        let values = |t: burn::prelude::Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        (
            values(model.forward(x.clone(), None).score),
            values(model.velocity(x)),
        )
    };
    assert_eq!(outputs(fresh.path()), outputs(unbroken.path()));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fresh.path().join("run/run.json")).unwrap())
            .unwrap();
    assert_eq!(config["assignment"], "auction");
    assert_eq!(config["procedural"]["count"], 2);
    assert_eq!(
        config["noise"]["mixed"]["clean"].as_f64().unwrap() as f32,
        0.2
    );
}

/// `--fork RUN --noise-input`: a new run from RUN's newest checkpoint, its
/// teacher and data stream, with E_S reading each patch's noise level
/// through a channel whose weights start at zero and are trained.
#[test]
fn a_fork_reads_the_noise_level_and_goes_on_where_its_source_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let check = |out: std::process::Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let teacher_dir = dir.path().join("teacher");
    check(train(
        &teacher_dir,
        &["--steps", "1", "--no-final-validation"],
    ));
    let teacher = teacher_dir.join("run/step-0000001/model.bpk");
    // The source: a distillation in the regime of issue 29, two steps.
    let source_dir = dir.path().join("source");
    let source_args = |steps: &'static str| {
        vec![
            "--teacher".to_string(),
            teacher.to_str().unwrap().to_string(),
            "--long-rank".into(),
            "8".into(),
            "--long-k3".into(),
            "8".into(),
            "--noise-mix".into(),
            "0.1,0.001,0.035,0.25".into(),
            "--seed".into(),
            "5".into(),
            "--steps".into(),
            steps.into(),
            "--no-final-validation".into(),
        ]
    };
    let args = source_args("2");
    check(train(
        &source_dir,
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    let source_run = source_dir.join("run");

    let fork_dir = dir.path().join("fork");
    let fork = |extra: &[&str]| {
        let mut args = vec!["--no-final-validation"];
        args.extend_from_slice(extra);
        train(&fork_dir, &args)
    };
    check(fork(&[
        "--fork",
        source_run.to_str().unwrap(),
        "--noise-input",
        "--lr",
        "3e-4",
        "--steps",
        "4",
    ]));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fork_dir.join("run/run.json")).unwrap())
            .unwrap();
    assert_eq!(config["fork"]["step"], 2);
    assert_eq!(config["model"]["noise_input"]["unit"], 0.01);
    assert_eq!(config["lr"], 3e-4);
    assert_eq!(config["seed"], 5);
    assert_eq!(
        std::fs::read(fork_dir.join("run/teacher.bpk")).unwrap(),
        std::fs::read(source_run.join("teacher.bpk")).unwrap()
    );
    // The fork's steps are the source's next ones, on the same patches:
    // the source resumed to step 4 sees inputs as far from clean.
    let fork_steps: Vec<(u64, f64)> = log_lines(&fork_dir)
        .iter()
        .filter(|l| l.get("loss").is_some())
        .map(|l| {
            (
                l["step"].as_u64().unwrap(),
                l["input_emd"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(fork_steps.iter().map(|s| s.0).collect::<Vec<_>>(), [3, 4]);
    let mut args = source_args("4");
    args.push("--resume".into());
    check(train(
        &source_dir,
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    let source_steps: Vec<(u64, f64)> = log_lines(&source_dir)
        .iter()
        .filter(|l| l.get("loss").is_some() && l["step"].as_u64().unwrap() > 2)
        .map(|l| {
            (
                l["step"].as_u64().unwrap(),
                l["input_emd"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(fork_steps, source_steps);

    // The record reads the level: E_S's first layer is one channel wider,
    // and training gave the channel weight.
    let device = burn::prelude::Device::flex();
    let (model, meta) =
        hybridpf_model::weights::load(&fork_dir.join("run/step-0000004/model.bpk"), &device)
            .unwrap();
    assert!(model.noise_input);
    assert!(
        meta.provenance.contains("forked from run"),
        "{}",
        meta.provenance
    );
    let conv = &model.short_encoder.conv1;
    let [rows, cols] = conv.node.weight.dims();
    assert_eq!(rows, 3 + 128 + 1);
    let node: Vec<f32> = conv.node.weight.val().into_data().try_to_vec().unwrap();
    assert!(node[(rows - 1) * cols..].iter().any(|w| *w != 0.0));
    // It resumes like any run.
    check(fork(&["--resume", "--steps", "5"]));
    assert!(fork_dir.join("run/step-0000005/model.bpk").exists());

    // A fork may draw other noise from the fork on, the network unchanged.
    let noisier = dir.path().join("noisier");
    check(train(
        &noisier,
        &[
            "--fork",
            source_run.to_str().unwrap(),
            "--noise-mix",
            "0.1,0.01,0.035,0.25",
            "--steps",
            "5",
            "--no-final-validation",
        ],
    ));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(noisier.join("run/run.json")).unwrap())
            .unwrap();
    assert_eq!(config["noise"]["mixed"]["min"], 0.01);
    assert!(
        config["model"]
            .get("noise_input")
            .is_none_or(|v| v.is_null())
    );
    assert!(
        config["fork"]["change"]
            .as_str()
            .unwrap()
            .starts_with("noise:"),
        "{config}"
    );
}
