//! Calibrates and checks the local noise estimator: on noisy samples of
//! meshes (clean, 0.5–3 % Gaussian), the cloud's estimate and every patch's
//! (the 1000 nearest points of ⌊1.5·N/1000⌋ farthest-point seeds, as the
//! engine patches) over the true σ; for a clean cloud the level itself.
//! With `--raw` (and optionally another `--quantile`) uncalibrated, to
//! measure the calibration constant; `--reach R` and `--calibration C` try
//! other constants; `--dump-rungs FILE` writes every region's per-rung
//! levels and reaches as JSON lines.
//! `cargo run --release --workspace --features wgpu --example calibrate_noise_level -- [--raw] [--quantile Q] [--reach R] [--calibration C] MESH...`

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::fps::farthest_point_sampling;
use hybridpf_pointcloud::neighbours::KdIndex;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::noise_level::{EstimatorSettings, NoiseField};
use hybridpf_pointcloud::sampling::sample_blue_noise;

/// Removes `--name VALUE` from `args` and returns the value.
fn take_flag(args: &mut Vec<String>, name: &str) -> Option<String> {
    let at = args.iter().position(|a| a == name)?;
    let value = args
        .get(at + 1)
        .cloned()
        .unwrap_or_else(|| panic!("{name} takes a value"));
    args.drain(at..at + 2);
    Some(value)
}

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let number = |v: String| v.parse::<f64>().expect("a number");
    let quantile = take_flag(&mut args, "--quantile").map(number);
    let reach = take_flag(&mut args, "--reach").map(number);
    let calibration = take_flag(&mut args, "--calibration").map(number);
    let mut dump = take_flag(&mut args, "--dump-rungs").map(|path| {
        std::io::BufWriter::new(std::fs::File::create(path).expect("--dump-rungs file"))
    });
    let raw = args.iter().any(|a| a == "--raw");
    args.retain(|a| a != "--raw");
    println!("mesh points sigma cloud patch_min patch_median patch_max seconds");
    for path in args {
        let mesh = TriangleMesh::load(&path).expect("mesh");
        let name = std::path::Path::new(&path)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        for points in [10_000, 50_000] {
            let clean = sample_blue_noise(&mesh, points, 1);
            let index = KdIndex::new(&clean);
            let seeds = farthest_point_sampling(&clean, points * 3 / 2 / 1000, 0);
            let patches: Vec<Vec<usize>> = seeds
                .iter()
                .map(|&s| index.knn(&clean[s], 1000).iter().map(|n| n.index).collect())
                .collect();
            for sigma in [0.0, 0.005, 0.01, 0.02, 0.03] {
                let noisy = add_noise(&clean, NoiseKind::Gaussian, sigma, 2);
                let started = std::time::Instant::now();
                let defaults = EstimatorSettings::default();
                let settings = EstimatorSettings {
                    quantile: quantile.unwrap_or(defaults.quantile),
                    calibration: if raw || quantile.is_some() {
                        1.0
                    } else {
                        calibration.unwrap_or(defaults.calibration)
                    },
                    reach: reach.unwrap_or(defaults.reach),
                };
                let field = NoiseField::estimate_with(&noisy, settings).unwrap();
                let mut levels: Vec<f64> = patches
                    .iter()
                    .map(|p| field.level_of(p.iter().copied()))
                    .collect();
                let seconds = started.elapsed().as_secs_f64();
                if let Some(out) = dump.as_mut() {
                    use std::io::Write;
                    // One line per region: the cloud (-1), then each patch.
                    let line = |region: i64, rungs: Vec<(f64, f64)>| {
                        let r: Vec<String> = rungs
                            .iter()
                            .map(|(l, d)| format!("[{l:e},{d:e}]"))
                            .collect();
                        format!(
                            "{{\"mesh\":\"{name}\",\"points\":{points},\"sigma\":{sigma},\"region\":{region},\"rungs\":[{}]}}\n",
                            r.join(",")
                        )
                    };
                    out.write_all(line(-1, field.rungs_of(None)).as_bytes())
                        .unwrap();
                    for (p, members) in patches.iter().enumerate() {
                        out.write_all(line(p as i64, field.rungs_of(Some(members))).as_bytes())
                            .unwrap();
                    }
                }
                levels.sort_by(f64::total_cmp);
                // Clean clouds: the level itself (as a % of the radius), else the ratio.
                let show = |v: f64| {
                    if sigma == 0.0 {
                        format!("{:.3}%", v * 100.0)
                    } else {
                        format!("{:.3}", v / sigma)
                    }
                };
                println!(
                    "{name} {points} {sigma} {} {} {} {} {seconds:.2}",
                    show(field.cloud_level()),
                    show(levels[0]),
                    show(levels[levels.len() / 2]),
                    show(levels[levels.len() - 1]),
                );
            }
        }
    }
}
