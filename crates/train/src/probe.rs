//! `hybridpf-train probe`: the training objective of model records on fresh
//! patches of a run's own data distribution, per noise level and shape kind.
//!
//! The run's log gives the ShortModule's EMD over the input's per batch, with
//! dropout on and all levels mixed, which cannot say whether noisy patches
//! are being learned while clean ones are kept. This draws patches from the
//! run's shapes and noise with another seed (so never the batches it trained
//! on), runs each model once without dropout, and reports the ratio per cell.

use std::path::PathBuf;

use burn::prelude::*;
use clap::Args;
use hybridpf_model::weights;
use rayon::prelude::*;

use crate::checkpoint::Run;
use crate::data::{self, Batch, DrawnPatch};
use crate::step::Assignment;
use crate::{Backend, DataArgs, emd};
use hybridpf_pointcloud::noise::NoiseKind;

#[derive(Args)]
pub struct ProbeArgs {
    /// The run whose shapes and noise the patches are drawn from.
    #[arg(long)]
    pub run: PathBuf,
    /// Model records to probe (`.bpk`, with its `.json` beside it).
    #[arg(long, required = true, value_delimiter = ',')]
    pub model: Vec<PathBuf>,
    /// Batches of the run's batch size to draw.
    #[arg(long, default_value_t = 16)]
    pub batches: u64,
    /// The probe's data seed (any but the run's).
    #[arg(long, default_value_t = 0x9b0b_e5ee)]
    pub seed: u64,
    /// Step from the noisy patch x0 (the filter's first step, t = 0)
    /// instead of the run's x_t.
    #[arg(long)]
    pub from_noisy: bool,
    /// Report only patches cut from clouds of this many points (10000,
    /// 30000, 50000: the training resolutions); all by default.
    #[arg(long)]
    pub points: Option<usize>,
    /// Report only patches of this noise kind (gaussian, uniform, laplace);
    /// clean patches are reported with every kind.
    #[arg(long)]
    pub kind: Option<NoiseKind>,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    #[command(flatten)]
    pub data: DataArgs,
}

/// Upper bounds of the noise-level cells (fractions of the unit-sphere radius).
const LEVELS: [(f32, &str); 6] = [
    (0.0, "clean"),
    (0.0025, "≤ 0.25 %"),
    (0.005, "0.25–0.5 %"),
    (0.01, "0.5–1 %"),
    (0.02, "1–2 %"),
    (f32::INFINITY, "> 2 %"),
];

/// One patch's result for one model.
struct Outcome {
    drawn: DrawnPatch,
    procedural: bool,
    /// Mean matched distance of x_t to x1.
    input: f64,
    /// Mean matched distance of x_t + score to x1.
    output: f64,
    /// Mean distance of x_t's points, and of x_t + score's, to the nearest
    /// point of x1: how far from the surface they lie, whatever their
    /// spread along it (Chamfer's first half, as P2M reads the filter).
    input_nearest: f64,
    output_nearest: f64,
}

pub fn probe(args: ProbeArgs) -> Result<(), String> {
    let run = Run::new(&args.run);
    let config = run.config().map_err(|e| e.to_string())?;
    if args.seed == config.seed {
        return Err("--seed must differ from the run's: the probe is not its batches".into());
    }
    let device = args.backend.device()?;
    let (train_meshes, _) = data::split_meshes(&args.data.meshes).map_err(|e| e.to_string())?;
    let shapes = data::load_run_shapes(&args.data.cache, &train_meshes, config.procedural.as_ref())
        .map_err(|e| e.to_string())?;
    let batches: Vec<Batch> = (0..args.batches)
        .map(|i| {
            data::draw_batch(
                &shapes,
                config.batch,
                config.patch_size,
                config.noise,
                args.seed,
                i,
            )
        })
        .collect();
    // Each patch's input and the level a network that reads it is told:
    // the noisy patch and its whole level, or x_t and the noise left in it.
    let starts: Vec<(Vec<f32>, Vec<f32>)> = batches
        .iter()
        .map(|b| match args.from_noisy {
            true => (
                b.noisy.clone(),
                b.drawn.iter().map(|d| d.rms_sigma()).collect(),
            ),
            false => (
                b.interpolated.clone(),
                b.drawn.iter().map(|d| d.residual_level()).collect(),
            ),
        })
        .collect();
    let inputs: Vec<Vec<f64>> = batches
        .iter()
        .zip(&starts)
        .map(|(b, (x, _))| matched_distances(x, &b.clean, b.patch_size))
        .collect();
    let inputs_nearest: Vec<Vec<f64>> = batches
        .iter()
        .zip(&starts)
        .map(|(b, (x, _))| nearest_distances(x, &b.clean, b.patch_size))
        .collect();
    println!(
        "{} patches of {} drawn as {} (seed {:#x}){}; mean matched distance ×10⁴ of x_t + score to x1, over x_t's (\"ratio\"), and the share of patches moved farther from x1 than x_t{}",
        batches.iter().map(|b| b.patches).sum::<usize>(),
        args.run.display(),
        config.noise.describe(),
        args.seed,
        args.points.map_or(String::new(), |p| format!(
            ", those of {p}-point clouds reported"
        )) + &args
            .kind
            .map_or(String::new(), |k| format!(", {k:?} noise (and clean) only")),
        if args.from_noisy {
            " (x_t here is the noisy patch x0: the filter's first step)"
        } else {
            ""
        }
    );
    for path in &args.model {
        let (model, _) =
            weights::load(path, &device).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut outcomes = Vec::new();
        for (((batch, input), input_nearest), (x, levels)) in batches
            .iter()
            .zip(&inputs)
            .zip(&inputs_nearest)
            .zip(&starts)
        {
            let (b, n) = (batch.patches, batch.patch_size);
            let x_t = Tensor::<3>::from_data(TensorData::new(x.clone(), [b, n, 3]), &device);
            let predicted: Vec<f32> = (x_t.clone() + model.forward(x_t, Some(levels)).score)
                .into_data()
                .try_to_vec::<f32>()
                .map_err(|e| format!("{e:?}"))?;
            let output = matched_distances(&predicted, &batch.clean, n);
            let output_nearest = nearest_distances(&predicted, &batch.clean, n);
            for (p, drawn) in batch.drawn.iter().enumerate() {
                if args.points.is_some_and(|points| drawn.points != points)
                    || args
                        .kind
                        .is_some_and(|kind| drawn.sigma > 0.0 && drawn.kind != kind)
                {
                    continue;
                }
                outcomes.push(Outcome {
                    drawn: drawn.clone(),
                    procedural: shapes[drawn.shape].procedural,
                    input: input[p],
                    output: output[p],
                    input_nearest: input_nearest[p],
                    output_nearest: output_nearest[p],
                });
            }
        }
        println!("\n{}\n", path.display());
        print_table(&outcomes);
    }
    Ok(())
}

/// Per patch, the mean matched distance of `a` to `b` (the auction matching).
fn matched_distances(a: &[f32], b: &[f32], n: usize) -> Vec<f64> {
    let points =
        |v: &[f32]| -> Vec<[f32; 3]> { v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
    a.par_chunks(n * 3)
        .zip(b.par_chunks(n * 3))
        .map(|(a, b)| {
            let (a, b) = (points(a), points(b));
            emd::mean_matched_distance(&a, &b, &Assignment::Auction.matching(&a, &b))
        })
        .collect()
}

/// Per patch, the mean distance of `a`'s points to their nearest in `b`.
fn nearest_distances(a: &[f32], b: &[f32], n: usize) -> Vec<f64> {
    a.par_chunks(n * 3)
        .zip(b.par_chunks(n * 3))
        .map(|(a, b)| {
            let total: f64 = a
                .chunks_exact(3)
                .map(|p| {
                    b.chunks_exact(3)
                        .map(|q| (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f32>())
                        .fold(f32::INFINITY, f32::min)
                        .sqrt() as f64
                })
                .sum();
            total / n as f64
        })
        .collect()
}

fn print_table(outcomes: &[Outcome]) {
    println!(
        "| σ at the seed | shapes | patches | x_t | x_t + score | ratio | worst ratio | moved farther | to the nearest of x1: ratio |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut lower = -1.0f32;
    for (upper, label) in LEVELS {
        for (kind, procedural) in [
            ("meshes", Some(false)),
            ("procedural", Some(true)),
            ("all", None),
        ] {
            let cell: Vec<&Outcome> = outcomes
                .iter()
                .filter(|o| o.drawn.sigma > lower && o.drawn.sigma <= upper)
                .filter(|o| procedural.is_none_or(|p| o.procedural == p))
                .collect();
            if cell.is_empty() {
                continue;
            }
            let mean = |f: &dyn Fn(&Outcome) -> f64| {
                cell.iter().map(|o| f(o)).sum::<f64>() / cell.len() as f64
            };
            let (input, output) = (mean(&|o| o.input), mean(&|o| o.output));
            let nearest = mean(&|o| o.output_nearest) / mean(&|o| o.input_nearest);
            // Clean patches have x_t = x1 (to rounding): any move is harm,
            // and a ratio says nothing.
            let clean = upper == 0.0;
            let worst = cell
                .iter()
                .filter(|_| !clean)
                .map(|o| o.output / o.input)
                .fold(f64::NAN, f64::max);
            let farther = cell.iter().filter(|o| o.output > o.input).count();
            let ratio = if !clean {
                format!("{:.3}", output / input)
            } else {
                "–".into()
            };
            let nearest = if !clean {
                format!("{nearest:.3}")
            } else {
                "–".into()
            };
            println!(
                "| {label} | {kind} | {} | {:.2} | {:.2} | {ratio} | {} | {} of {} | {nearest} |",
                cell.len(),
                input * 1e4,
                output * 1e4,
                if worst.is_nan() {
                    "–".into()
                } else {
                    format!("{worst:.2}")
                },
                farther,
                cell.len()
            );
        }
        lower = upper;
    }
}
