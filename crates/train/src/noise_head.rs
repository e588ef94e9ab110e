//! `hybridpf-train noise-head` fits the learned per-patch noise level
//! ([`hybridpf_model::noise_head`]) on patches of a run's training shapes,
//! labelled with the noise that was added; `hybridpf-train noise-levels`
//! reads whole clouds with it and with the residual estimator
//! ([`NoiseField`]) side by side, against the true level.

use std::path::PathBuf;
use std::time::Instant;

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use clap::Args;
use hybridpf_engine::{PatchConfig, PatchPlan};
use hybridpf_model::cpu::Rows;
use hybridpf_model::cpu_forward::long_first_layers;
use hybridpf_model::noise_head::{
    NoiseEstimator, NoiseHead, NoiseHeadMeta, front_fingerprint, patch_features,
};
use hybridpf_model::{HybridPf, weights};
use hybridpf_pointcloud::UnitSphere;
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::noise_level::NoiseField;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::Run;
use crate::data::{self, Batch, MeshFile};
use crate::validate::noise_name;
use crate::{Backend, DataArgs};

#[derive(Args)]
pub struct NoiseHeadArgs {
    /// The run whose training shapes and noise the patches are drawn from
    /// (its validation meshes stay aside).
    #[arg(long)]
    pub run: PathBuf,
    /// The model whose E_L first two layers the head reads (the published
    /// VelocityModule's in every model of this project).
    #[arg(long, default_value = "models/default.bpk")]
    pub front: PathBuf,
    /// Where to write the head (`.bpk`, and `.json` beside it).
    #[arg(long)]
    pub out: PathBuf,
    /// Training patches (a further eighth are drawn, with another seed, to check it).
    #[arg(long, default_value_t = 32_768)]
    pub patches: usize,
    /// Data seed (any but the run's, so never its batches).
    #[arg(long, default_value_t = 0x5e_11_0e57)]
    pub seed: u64,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_value = "64,32")]
    pub hidden: Vec<usize>,
    #[arg(long, default_value_t = 60)]
    pub epochs: usize,
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    #[command(flatten)]
    pub data: DataArgs,
}

/// Patches drawn per call of [`data::draw_batch`].
const DRAW: usize = 16;

/// Features and labels of `count` patches drawn from `shapes` with `seed`:
/// ln σ, σ the per-coordinate RMS of the noise process at the patch's seed
/// (floored). Not the RMS of the patch's own noise vectors: a patch is its
/// seed's nearest *noisy* points, which at high noise on a thin or finely
/// sampled part keeps the points whose noise moved them in and drops those
/// it moved out, so its own vectors read below the cloud's level.
fn labelled_patches(
    front: &HybridPf,
    shapes: &[data::TrainingShape],
    run: &crate::checkpoint::RunConfig,
    seed: u64,
    count: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut features = Vec::new();
    let mut labels = Vec::with_capacity(count);
    let mut index = 0u64;
    while labels.len() < count {
        let take = DRAW.min(count - labels.len());
        let batch: Batch = data::draw_batch(shapes, take, run.patch_size, run.noise, seed, index);
        index += 1;
        let x = Rows {
            values: batch.noisy.clone(),
            b: batch.patches,
            n: batch.patch_size,
            c: 3,
        };
        let f = long_first_layers(front, &x);
        features.extend(patch_features(&x, &f));
        labels.extend(
            batch
                .drawn
                .iter()
                .map(|d| (d.rms_sigma() as f64).max(NoiseHead::FLOOR).ln() as f32),
        );
    }
    (features, labels)
}

/// Mean and scale (standard deviation, at least 1e-6) of every feature.
fn standardisation(features: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = (features.len() / width).max(1) as f64;
    let mut mean = vec![0.0f64; width];
    let mut sq = vec![0.0f64; width];
    for row in features.chunks_exact(width) {
        for (j, &v) in row.iter().enumerate() {
            mean[j] += v as f64 / rows;
            sq[j] += (v as f64).powi(2) / rows;
        }
    }
    let scale = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| (q - m * m).max(0.0).sqrt().max(1e-6) as f32)
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), scale)
}

pub fn fit(args: NoiseHeadArgs) -> Result<(), String> {
    let run = Run::new(&args.run);
    let config = run.config().map_err(|e| e.to_string())?;
    if args.seed == config.seed || args.seed.wrapping_add(1) == config.seed {
        return Err(
            "--seed must differ from the run's: the head is not fitted on its batches".into(),
        );
    }
    let device = args.backend.device()?;
    let (front, _) = weights::load(&args.front, &device)
        .map_err(|e| format!("{}: {e}", args.front.display()))?;
    let (train_meshes, _) = data::split_meshes(&args.data.meshes).map_err(|e| e.to_string())?;
    let shapes = data::load_run_shapes(&args.data.cache, &train_meshes, config.procedural.as_ref())
        .map_err(|e| e.to_string())?;
    let started = Instant::now();
    let (mut features, labels) =
        labelled_patches(&front, &shapes, &config, args.seed, args.patches);
    let check_count = (args.patches / 8).max(1);
    let (check_features, check_labels) =
        labelled_patches(&front, &shapes, &config, args.seed + 1, check_count);
    let width = features.len() / labels.len().max(1);
    println!(
        "{} + {} patches of {} ({}; {} features) drawn in {:.0} s",
        labels.len(),
        check_labels.len(),
        args.run.display(),
        config.noise.describe(),
        width,
        started.elapsed().as_secs_f64()
    );
    let (input_mean, input_scale) = standardisation(&features, width);
    let mut meta = NoiseHeadMeta {
        architecture: NoiseHeadMeta::ARCHITECTURE.into(),
        features: width,
        hidden: args.hidden.clone(),
        input_mean,
        input_scale,
        provenance: String::new(),
        front: Some(front_fingerprint(&front)),
        patch_points: Some(config.patch_size),
    };
    meta.standardise(&mut features);

    let train_device = device.clone().autodiff();
    let mut head = meta.config().init(&train_device);
    // The output starts at the labels' mean (ln σ about −5), not 0.
    let label_mean = labels.iter().map(|&l| l as f64).sum::<f64>() / labels.len().max(1) as f64;
    if let Some(last) = head.layers.last_mut() {
        last.bias = Some(Param::from_tensor(Tensor::<1>::from_data(
            TensorData::new(vec![label_mean as f32], [1]),
            &train_device,
        )));
    }
    let mut optimizer = AdamConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ 0x0f17);
    let mut order: Vec<usize> = (0..labels.len()).collect();
    let started = Instant::now();
    for epoch in 0..args.epochs {
        order.shuffle(&mut rng);
        // Cosine decay of the rate over the epochs.
        let lr = args.lr
            * 0.5
            * (1.0 + (std::f64::consts::PI * epoch as f64 / args.epochs as f64).cos());
        let mut total = 0.0f64;
        for chunk in order.chunks(args.batch) {
            let rows: Vec<f32> = chunk
                .iter()
                .flat_map(|&i| features[i * width..(i + 1) * width].iter().copied())
                .collect();
            let want: Vec<f32> = chunk.iter().map(|&i| labels[i]).collect();
            let x =
                Tensor::<2>::from_data(TensorData::new(rows, [chunk.len(), width]), &train_device);
            let y = Tensor::<1>::from_data(TensorData::new(want, [chunk.len()]), &train_device);
            let loss = (head.forward(x) - y).abs().mean();
            total += loss.clone().into_scalar::<f32>() as f64 * chunk.len() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &head);
            head = optimizer.step(lr, head, grads);
        }
        if epoch % 10 == 9 || epoch + 1 == args.epochs {
            let estimator = NoiseEstimator {
                head: head.valid(),
                meta: meta.clone(),
            };
            let report = ratio_report(&estimator, &check_features, &check_labels, &device);
            println!(
                "epoch {:>3}: training |ln σ̂/σ| {:.4}; check patches: {report} ({:.0} s)",
                epoch + 1,
                total / labels.len() as f64,
                started.elapsed().as_secs_f64()
            );
        }
    }
    meta.provenance = format!(
        "hybridpf-train noise-head: {} patches of run '{}' ({}; its training shapes and procedural pool, never its validation meshes; seed {:#x}), features from E_L's first two layers of {}; MLP {:?}, {} epochs, L1 on ln σ, Adam lr {} (cosine)",
        labels.len(),
        args.run.display(),
        config.noise.describe(),
        args.seed,
        args.front.display(),
        args.hidden,
        args.epochs,
        args.lr
    );
    let estimator = NoiseEstimator {
        head: head.valid(),
        meta,
    };
    if let Some(parent) = args.out.parent() {
        std::fs::create_dir_all(parent).map_err(|e| e.to_string())?;
    }
    estimator.save(&args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Per band of true σ (patch frame), the median and worst σ̂/σ of noisy
/// patches, and the median reading of clean ones (`features` as
/// [`patch_features`] gives them).
fn ratio_report(
    estimator: &NoiseEstimator,
    features: &[f32],
    labels: &[f32],
    device: &Device,
) -> String {
    let read = estimator.levels(features, device);
    let floor = NoiseHead::FLOOR.ln() as f32;
    let mut clean: Vec<f64> = Vec::new();
    let bands = [(0.0, 0.0025), (0.0025, 0.01), (0.01, 1.0)];
    let mut ratios: Vec<Vec<f64>> = vec![Vec::new(); bands.len()];
    for (&label, &sigma_hat) in labels.iter().zip(&read) {
        if label <= floor + 1e-6 {
            clean.push(sigma_hat);
            continue;
        }
        let sigma = (label as f64).exp();
        for (b, &(lo, hi)) in bands.iter().enumerate() {
            if sigma > lo && sigma <= hi {
                ratios[b].push(sigma_hat / sigma);
            }
        }
    }
    let mut parts = vec![format!(
        "clean median {:.3} %",
        median(&mut clean).unwrap_or(f64::NAN) * 100.0
    )];
    for (b, &(lo, hi)) in bands.iter().enumerate() {
        let r = &mut ratios[b];
        let within = r.iter().filter(|v| (0.75..=1.25).contains(*v)).count();
        let worst =
            r.iter().copied().fold(
                1.0f64,
                |w, v| if (v.ln()).abs() > w.ln().abs() { v } else { w },
            );
        parts.push(format!(
            "σ {:.2}–{:.2} %: median {:.3}, {} of {} within ±25 %, worst {:.2}",
            lo * 100.0,
            hi.min(0.035) * 100.0,
            median(r).unwrap_or(f64::NAN),
            within,
            r.len(),
            worst
        ));
    }
    parts.join("; ")
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(values[values.len() / 2])
}

#[derive(Args)]
pub struct NoiseLevelsArgs {
    /// A noise head (`.bpk` with its `.json`) to read beside the residual estimator.
    #[arg(long)]
    pub head: Option<PathBuf>,
    /// The model whose E_L first two layers the head reads.
    #[arg(long, default_value = "models/default.bpk")]
    pub front: PathBuf,
    /// Meshes to read (names in the folder); the held-out ones by default.
    #[arg(long, value_delimiter = ',')]
    pub names: Vec<String>,
    /// Read the training meshes instead of the held-out ones.
    #[arg(long)]
    pub training_meshes: bool,
    #[arg(long, value_delimiter = ',', default_value = "10000,50000")]
    pub points: Vec<usize>,
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,0.0025,0.005,0.01,0.02,0.03"
    )]
    pub levels: Vec<f64>,
    #[arg(long, default_value = "gaussian")]
    pub noise: NoiseKind,
    /// Also write every cloud's readings as JSON lines here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    #[command(flatten)]
    pub data: DataArgs,
}

/// One cloud's readings.
#[derive(Clone, Debug, serde::Serialize)]
pub struct NoiseReading {
    pub mesh: String,
    pub points: usize,
    pub noise: String,
    pub level: f64,
    /// The per-coordinate RMS of the noise added, over the cloud's radius.
    pub truth: f64,
    /// The residual estimator's whole-cloud level.
    pub residual: Option<f64>,
    /// The head's: the median of its patches' levels, and their range.
    pub head: Option<f64>,
    pub head_patches: Option<(f64, f64)>,
}

/// The head's level of every patch of the pipeline's default patching.
pub fn head_patch_levels(
    estimator: &NoiseEstimator,
    front: &HybridPf,
    points: &[[f64; 3]],
    device: &Device,
) -> Vec<f64> {
    let plan = PatchPlan::new(points, &PatchConfig::default());
    let inputs: Vec<Vec<[f32; 3]>> = (0..plan.patches.len())
        .map(|p| plan.patch_input(points, p))
        .collect();
    estimator
        .patch_levels(front, &inputs, device)
        .unwrap_or_default()
}

pub fn read_levels(args: NoiseLevelsArgs) -> Result<(), String> {
    let device = args.backend.device()?;
    let (front, _) = weights::load(&args.front, &device)
        .map_err(|e| format!("{}: {e}", args.front.display()))?;
    let estimator = args
        .head
        .as_ref()
        .map(|p| NoiseEstimator::load(p, &device))
        .transpose()?;
    let (training, held_out) = data::split_meshes(&args.data.meshes).map_err(|e| e.to_string())?;
    let meshes: Vec<MeshFile> = if !args.names.is_empty() {
        args.names
            .iter()
            .map(|name| {
                training
                    .iter()
                    .chain(&held_out)
                    .find(|m| &m.name == name)
                    .cloned()
                    .ok_or_else(|| format!("no mesh named {name}"))
            })
            .collect::<Result<_, _>>()?
    } else if args.training_meshes {
        training
    } else {
        held_out
    };
    let mut json = args
        .json
        .as_ref()
        .map(std::fs::File::create)
        .transpose()
        .map_err(|e| e.to_string())?;
    println!(
        "| mesh | points | noise | level | truth % | residual σ̂/σ | head σ̂/σ | head patches σ̂/σ |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for file in &meshes {
        for &points in &args.points {
            let clean =
                data::cached_sample(&args.data.cache, file, points).map_err(|e| e.to_string())?;
            let radius = UnitSphere::of(&clean).ok_or("empty cloud")?.radius;
            for &level in &args.levels {
                // The validation's seed per cell: the same noisy clouds as `validate`.
                let seed = (points as u64) << 20 ^ (level * 1e4) as u64 ^ file.name.len() as u64;
                let noisy = add_noise(&clean, args.noise, level, seed);
                let ms = noisy
                    .iter()
                    .zip(&clean)
                    .map(|(a, c)| (0..3).map(|i| (a[i] - c[i]).powi(2)).sum::<f64>())
                    .sum::<f64>()
                    / (3 * noisy.len()) as f64;
                let truth = ms.sqrt() / radius;
                let residual = NoiseField::estimate(&noisy).map(|f| f.cloud_level());
                let patches = estimator
                    .as_ref()
                    .map(|e| head_patch_levels(e, &front, &noisy, &device));
                let head = patches.as_ref().and_then(|p| median(&mut p.clone()));
                let head_patches = patches.as_ref().filter(|p| !p.is_empty()).map(|p| {
                    let lo = p.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = p.iter().copied().fold(0.0, f64::max);
                    (lo, hi)
                });
                let reading = NoiseReading {
                    mesh: file.name.clone(),
                    points,
                    noise: noise_name(args.noise).into(),
                    level,
                    truth,
                    residual,
                    head,
                    head_patches,
                };
                let show = |v: Option<f64>| match v {
                    None => "–".to_string(),
                    Some(v) if truth == 0.0 => format!("{:.3} %", v * 100.0),
                    Some(v) => format!("{:.2}", v / truth),
                };
                let range = match head_patches {
                    None => "–".to_string(),
                    Some((lo, hi)) if truth == 0.0 => {
                        format!("{:.3}–{:.3} %", lo * 100.0, hi * 100.0)
                    }
                    Some((lo, hi)) => format!("{:.2}–{:.2}", lo / truth, hi / truth),
                };
                println!(
                    "| {} | {} | {} | {} % | {:.3} | {} | {} | {} |",
                    file.name,
                    points,
                    noise_name(args.noise),
                    level * 100.0,
                    truth * 100.0,
                    show(residual),
                    show(head),
                    range
                );
                if let Some(out) = json.as_mut() {
                    use std::io::Write;
                    writeln!(
                        out,
                        "{}",
                        serde_json::to_string(&reading).expect("serialises")
                    )
                    .map_err(|e| e.to_string())?;
                }
            }
        }
    }
    Ok(())
}
