//! The training loop: batches from a producer thread, Adam steps, periodic
//! checkpoints and validation, and a clean stop on SIGINT/SIGTERM or when
//! the time budget is spent.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::prelude::*;
use clap::Args;
use hybridpf_model::weights::{self, ModelMeta};
use hybridpf_model::{CheapConv, HybridPf, HybridPfConfig, NoiseInput};
use indicatif::{ProgressBar, ProgressStyle};

use crate::checkpoint::{Distill, DistillSample, Fork, Run, RunConfig, RunState};
use crate::data::{self, Batch, TrainingShape};
use crate::step::{
    Ahead, Assignment, LossOptions, ShortLoss, StepStats, Teacher, compute_ahead, sampled_points,
    train_step,
};
use crate::validate::{self, ValidationResult};
use crate::{Backend, DataArgs, ValidationArgs};
use crate::{auction, emd};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LongMode {
    /// Train E_L and D_L with the rest (L_L on).
    Train,
    /// Keep the LongModule as loaded (warm start) and train the ShortModule alone.
    Freeze,
}

/// Adam's learning rate for a new run (model-spec §3.4).
pub const DEFAULT_LR: f64 = 1e-4;

#[derive(Args)]
pub struct TrainArgs {
    /// Run folder (config, checkpoints, log).
    #[arg(long, env = "HYBRIDPF_TRAIN_RUN")]
    pub run: PathBuf,
    /// Continue the run from its newest checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Architecture preset (paper, lite, fast).
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Patches per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Points per training patch.
    #[arg(long, default_value_t = 1000)]
    pub patch_size: usize,
    /// Adam learning rate (1e-4 when a run starts). With --resume it changes
    /// the rate from the current step on, recorded in the run's config.
    #[arg(long)]
    pub lr: Option<f64>,
    /// ShortModule loss: exact EMD (HybridPF) or index-paired L2 (HybridPFv2).
    #[arg(long, value_enum, default_value_t = ShortLoss::Emd)]
    pub loss: ShortLoss,
    /// How the EMD loss finds its matching (fixed when the run starts).
    #[arg(long, value_enum, default_value_t = Assignment::Auction)]
    pub assignment: Assignment,
    /// λ in L_H = λ·L_S + L_L.
    #[arg(long, default_value_t = 10.0)]
    pub lambda: f32,
    /// Warm-start the LongModule from StraightPCF's published VelocityModule (safetensors).
    #[arg(long)]
    pub init_long: Option<PathBuf>,
    /// Train or freeze the LongModule.
    #[arg(long, value_enum, default_value_t = LongMode::Train)]
    pub long: LongMode,
    /// Distil: start from this model record and train a cheaper E_L third
    /// layer (`--long-rank`, `--long-k3`) to reproduce its E_L features,
    /// together with the ShortModule, optionally made cheaper too
    /// (`--short-rank`, `--short-k3`, `--short-decoder-k`); E_L's first two
    /// layers and D_L stay frozen; `--preset`, `--init-long` and `--long` do
    /// not apply. The teacher may itself be a distilled model.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// Rank of the distilled E_L third layer's per-edge Linear.
    #[arg(long, default_value_t = 64)]
    pub long_rank: usize,
    /// Neighbours of the distilled E_L third layer's graph.
    #[arg(long, default_value_t = 16)]
    pub long_k3: usize,
    /// Rank of the student's E_S third layer's per-edge Linear (default: the teacher's).
    #[arg(long)]
    pub short_rank: Option<usize>,
    /// Neighbours of the student's E_S third layer's graph (default: the teacher's).
    #[arg(long)]
    pub short_k3: Option<usize>,
    /// Neighbours of the student's D_S graphs (default: the teacher's).
    #[arg(long)]
    pub short_decoder_k: Option<usize>,
    /// μ: weight of the distillation loss (feature error relative to the teacher's feature power).
    #[arg(long, default_value_t = 1.0)]
    pub distill_weight: f32,
    /// Take the distillation loss on this many random points of each patch
    /// (the teacher runs at those only) instead of all; with `--resume`,
    /// from the checkpoint's step on (recorded in `run.json`).
    #[arg(long)]
    pub distill_points: Option<usize>,
    /// Start this new run from another's newest checkpoint: its weights,
    /// teacher, noise, shapes and data stream from that step on (a fresh
    /// optimizer; `--lr`, else the source's rate there). The architecture
    /// options do not apply, but `--noise-input`; `--noise-mix` or
    /// `--noise-range` replace the source's noise.
    #[arg(long, conflicts_with_all = ["teacher", "init_long"])]
    pub fork: Option<PathBuf>,
    /// With `--fork`: the new run's E_S also reads each patch's noise level,
    /// one more input channel with zero weights at the start
    /// ([`HybridPf::with_noise_input`]); in training it is told the noise
    /// left in x_t ([`data::DrawnPatch::told_level`]).
    #[arg(long, requires = "fork")]
    pub noise_input: bool,
    /// Seed of initialisation and the data stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Draw each training patch's noise level log-uniformly from MIN to MAX
    /// (e.g. `0.005,0.03`) instead of σ_H = 0.02.
    #[arg(long, value_delimiter = ',', conflicts_with = "noise_mix")]
    pub noise_range: Option<Vec<f32>>,
    /// The regime of real scans, `CLEAN,MIN,MAX,GRADED` (e.g.
    /// `0.1,0.001,0.035,0.25`): a share CLEAN of the patches without noise,
    /// the rest at σ log-uniform in [MIN, MAX] of Gaussian, uniform or
    /// Laplace noise (one kind per patch), and a share GRADED of those with
    /// a level that grows across the patch.
    #[arg(long, value_delimiter = ',')]
    pub noise_mix: Option<Vec<f32>>,
    /// Train on this many procedural shapes beside the meshes (cavities,
    /// drilled blocks, thin walls, fins, rotors, studded surfaces, CAD
    /// unions; `procedural.rs`), half of the patches from them (0: meshes only).
    #[arg(long, default_value_t = 0)]
    pub procedural: usize,
    /// Seed of the procedural pool (its shapes are never the validation's).
    #[arg(long, default_value_t = 0x5ea_90001)]
    pub procedural_seed: u64,
    /// Total steps of the run (all sessions).
    #[arg(long, default_value_t = 600_000)]
    pub steps: u64,
    /// Stop (with a checkpoint) after this many minutes of this session.
    #[arg(long, env = "HYBRIDPF_TRAIN_MAX_MINUTES")]
    pub max_minutes: Option<f64>,
    /// Minutes between checkpoints.
    #[arg(long, default_value_t = 5.0)]
    pub checkpoint_minutes: f64,
    /// Validate every this many steps (0: only when the session ends).
    #[arg(long, default_value_t = 0)]
    pub validate_every: u64,
    /// Skip validation when the session ends.
    #[arg(long)]
    pub no_final_validation: bool,
    /// Steps between log lines.
    #[arg(long, default_value_t = 10)]
    pub log_every: u64,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    #[command(flatten)]
    pub data: DataArgs,
    #[command(flatten)]
    pub validation: ValidationArgs,
}

fn preset(name: &str) -> Result<HybridPfConfig, String> {
    HybridPfConfig::preset(name).ok_or_else(|| {
        format!(
            "unknown preset '{name}' ({})",
            HybridPfConfig::PRESETS.join(", ")
        )
    })
}

/// A fresh model, its LongModule optionally warm-started and frozen.
fn initial_model(
    config: &HybridPfConfig,
    init_long: Option<&PathBuf>,
    long: LongMode,
    device: &Device,
) -> Result<HybridPf, String> {
    let mut model = config.init(device);
    if let Some(path) = init_long {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        model = hybridpf_model::import::import_straightpcf_long_module(model, &bytes, device)
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(apply_long_mode(model.train(), long))
}

fn apply_long_mode(mut model: HybridPf, long: LongMode) -> HybridPf {
    if long == LongMode::Freeze {
        model.long_encoder = model.long_encoder.freeze();
        model.long_decoder = model.long_decoder.freeze();
    }
    model
}

/// A loaded model made ready to train as `config` says: a distillation's
/// frozen layers, or the LongModule frozen where the run does not train it.
fn trainable(model: HybridPf, config: &RunConfig) -> HybridPf {
    if config.distill.is_some() {
        freeze_for_distillation(model.train())
    } else if config.train_long {
        apply_long_mode(model.train(), LongMode::Train)
    } else {
        apply_long_mode(model.train(), LongMode::Freeze)
    }
}

/// A distillation trains E_L's third layer and the ShortModule only.
fn freeze_for_distillation(mut model: HybridPf) -> HybridPf {
    model.long_encoder.conv1 = model.long_encoder.conv1.freeze();
    model.long_encoder.conv2 = model.long_encoder.conv2.freeze();
    model.long_decoder = model.long_decoder.freeze();
    model
}

/// A new run `run` from `source`'s newest checkpoint ([`TrainArgs::fork`]):
/// its config with the fork's changes, its teacher, its weights (widened by
/// a zero-weight noise-level input with `--noise-input`), a fresh optimizer
/// and its step, so that the data stream goes on where the source stopped.
fn fork(
    run: &Run,
    source: &Path,
    args: &TrainArgs,
    optimizer: ModuleOptimizer,
    device: &Device,
) -> Result<(RunConfig, HybridPf, ModuleOptimizer, RunState), String> {
    let from = Run::new(source);
    let mut config = from
        .config()
        .map_err(|e| format!("--fork {}: {e}", source.display()))?;
    let (model, from_state) = from
        .newest_weights(device)
        .map_err(|e| format!("--fork {}: {e}", source.display()))?;
    let mut changes: Vec<String> = Vec::new();
    let model = if args.noise_input && !model.noise_input {
        changes.push("E_S reads each patch's noise level (a zero-weight input channel)".into());
        config.model.noise_input = Some(NoiseInput::PERCENT);
        model.with_noise_input(NoiseInput::PERCENT)
    } else {
        model
    };
    if args.noise_range.is_some() || args.noise_mix.is_some() {
        config.noise = noise_levels(args)?;
        changes.push(format!("noise: {}", config.noise.describe()));
    }
    let lr = args.lr.unwrap_or(config.lr_at(from_state.step));
    config.lr = lr;
    config.lr_changes.clear();
    config.fork = Some(Fork {
        run: source.display().to_string(),
        step: from_state.step,
        change: if changes.is_empty() {
            "none".into()
        } else {
            changes.join("; ")
        },
    });
    if config.distill.is_some() {
        run.keep_teacher(&from.teacher_path())
            .map_err(|e| e.to_string())?;
    }
    run.start(&config).map_err(|e| e.to_string())?;
    let model = trainable(model, &config);
    eprintln!(
        "forked {} at step {} into {} ({}), lr {lr}",
        source.display(),
        from_state.step,
        run.dir.display(),
        config.fork.as_ref().map_or("", |f| f.change.as_str())
    );
    let state = RunState {
        step: from_state.step,
        train_seconds: 0.0,
        best_cd: None,
    };
    Ok((config, model, optimizer, state))
}

/// The teacher of a distilled run, on the plain (no autodiff) device.
fn load_teacher(run: &Run, distill: &Distill, device: &Device) -> Result<Teacher, String> {
    let path = run.teacher_path();
    let (model, _) = weights::load(&path, &device.clone().inner()).map_err(|e| {
        format!(
            "teacher {} (copy of {}): {e}",
            path.display(),
            distill.teacher
        )
    })?;
    Ok(Teacher {
        model: model.valid(),
        weight: distill.weight,
    })
}

/// The layers a distilled student makes cheaper than its teacher's.
#[derive(Clone, Copy, Debug)]
struct StudentLayers {
    long: CheapConv,
    /// E_S's third layer: each `None` keeps the teacher's.
    short_rank: Option<usize>,
    short_k3: Option<usize>,
    short_decoder_k: Option<usize>,
}

/// A distilled run's first model: the teacher with its layers made cheaper
/// ([`HybridPf::with_cheap_layers`]), and its config.
fn distilled_student(
    teacher: &Path,
    layers: StudentLayers,
    device: &Device,
) -> Result<(HybridPfConfig, HybridPf), String> {
    let (model, meta) = weights::load(teacher, device)
        .map_err(|e| format!("teacher {}: {e}", teacher.display()))?;
    let c = &meta.config;
    let short = (layers.short_rank.is_some() || layers.short_k3.is_some()).then(|| {
        CheapConv::new(
            layers.short_rank.or(c.short_conv3.and_then(|s| s.rank)),
            layers
                .short_k3
                .or(c.short_conv3.map(|s| s.k))
                .unwrap_or(c.k),
        )
    });
    let fits = |cheap: CheapConv, width: usize| {
        cheap.rank.is_none_or(|r| (1..=width).contains(&r)) && (1..=c.k).contains(&cheap.k)
    };
    if !fits(layers.long, c.long_widths[2])
        || !short.is_none_or(|s| fits(s, c.short_widths[2]))
        || !layers
            .short_decoder_k
            .is_none_or(|k| (1..=c.k).contains(&k))
    {
        return Err(format!(
            "--long-rank must be 1 to {}, --short-rank 1 to {}, and --long-k3, --short-k3 \
             and --short-decoder-k 1 to {}",
            c.long_widths[2], c.short_widths[2], c.k
        ));
    }
    let config = c
        .clone()
        .with_long_conv3(Some(layers.long))
        .with_short_conv3(short.or(c.short_conv3))
        .with_short_decoder_k(layers.short_decoder_k.or(c.short_decoder_k));
    let model = model
        .with_cheap_layers(Some(layers.long), short, layers.short_decoder_k)
        .train();
    Ok((config, freeze_for_distillation(model)))
}

/// What a config makes cheaper than the published layers, for provenance lines.
fn describe_cheap_layers(config: &HybridPfConfig) -> String {
    let layer = |c: CheapConv| match c.rank {
        Some(r) => format!("factored to rank {r} on {} neighbours", c.k),
        None => format!("on {} neighbours", c.k),
    };
    let mut parts = Vec::new();
    if let Some(c) = config.long_conv3 {
        parts.push(format!("E_L's third layer {}", layer(c)));
    }
    if let Some(c) = config.short_conv3 {
        parts.push(format!("E_S's third layer {}", layer(c)));
    }
    if let Some(k) = config.short_decoder_k {
        parts.push(format!("D_S's graphs on {k} neighbours"));
    }
    parts.join(", ")
}

/// The training patches' noise from `--noise-range` or `--noise-mix` (σ_H without either).
fn noise_levels(args: &TrainArgs) -> Result<data::NoiseLevels, String> {
    match (args.noise_range.as_deref(), args.noise_mix.as_deref()) {
        (None, None) => Ok(data::NoiseLevels::default()),
        (Some(&[min, max]), None) if min > 0.0 && max >= min => {
            Ok(data::NoiseLevels::LogUniform { min, max })
        }
        (Some(_), None) => Err("--noise-range takes MIN,MAX with 0 < MIN ≤ MAX".into()),
        (None, Some(&[clean, min, max, graded]))
            if (0.0..=1.0).contains(&clean)
                && (0.0..=1.0).contains(&graded)
                && min > 0.0
                && max >= min =>
        {
            Ok(data::NoiseLevels::Mixed {
                clean,
                min,
                max,
                graded,
            })
        }
        (None, Some(_)) => Err(
            "--noise-mix takes CLEAN,MIN,MAX,GRADED: shares CLEAN and GRADED in [0, 1], 0 < MIN ≤ MAX"
                .into(),
        ),
        (Some(_), Some(_)) => Err("give --noise-range or --noise-mix, not both".into()),
    }
}

/// The models the batch producer runs ahead of the step (plain copies):
/// the student, whose frozen E_L first two layers it reads, and a
/// distillation's teacher.
struct AheadModels {
    frozen: HybridPf,
    teacher: Option<HybridPf>,
    /// A sampled distillation's points per patch, from a step on.
    sample: Option<DistillSample>,
}

/// One batch from the producer.
struct Produced {
    batch: Batch,
    ahead: Option<Ahead>,
    /// The producer's time for it: drawing the batch and computing `ahead`.
    made: Duration,
}

/// Batches `first..` on a thread of their own, two ahead of the trainer,
/// each with what its step takes from ahead ([`compute_ahead`]) where E_L's
/// first two layers are frozen. The step's autodiff leaves the cores idle
/// for part of each step (its single-threaded parts); the producer's
/// kernels run on a pool of their own at the lowest priority, so that they
/// take that idle time rather than slow the step's parallel ops.
fn spawn_producer(
    shapes: Arc<Vec<TrainingShape>>,
    batch: usize,
    patch_size: usize,
    noise: data::NoiseLevels,
    seed: u64,
    first: u64,
    ahead: Option<AheadModels>,
) -> std::sync::mpsc::Receiver<Produced> {
    let (tx, rx) = sync_channel(2);
    std::thread::spawn(move || {
        lowest_priority();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .thread_name(|i| format!("ahead-{i}"))
            .start_handler(|_| lowest_priority())
            .build();
        let pool = match pool {
            Ok(pool) => Some(pool),
            Err(e) => {
                eprintln!("the batch producer runs on the shared pool: {e}");
                None
            }
        };
        let compute = |m: &AheadModels, at: Option<Vec<usize>>, batch: &Batch| match &pool {
            Some(pool) => pool.install(|| compute_ahead(&m.frozen, m.teacher.as_ref(), at, batch)),
            None => compute_ahead(&m.frozen, m.teacher.as_ref(), at, batch),
        };
        for index in first.. {
            let started = Instant::now();
            let batch = data::draw_batch(&shapes, batch, patch_size, noise, seed, index);
            let ahead = ahead.as_ref().map(|m| {
                let at = m.sample.and_then(|s| s.points_at(index)).map(|points| {
                    sampled_points(seed, index, batch.patches, batch.patch_size, points)
                });
                compute(m, at, &batch)
            });
            let produced = Produced {
                batch,
                ahead,
                made: started.elapsed(),
            };
            if tx.send(produced).is_err() {
                break;
            }
        }
    });
    rx
}

/// Moves the calling thread to the lowest scheduling priority (nice 19;
/// on Linux a thread's own, the rest of the process keeps its priority).
fn lowest_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority reads no memory of ours; on Linux, `who` 0 with
    // PRIO_PROCESS names the calling thread. A refusal leaves the priority
    // as it was, which is only slower.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 19);
    }
}

pub fn run(args: TrainArgs) -> Result<(), String> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).map_err(|e| e.to_string())?;
    }
    let session_started = Instant::now();
    let device = args.backend.device()?.autodiff();
    let run = Run::new(&args.run);
    let (train_meshes, mut held_out) =
        data::split_meshes(&args.data.meshes).map_err(|e| e.to_string())?;
    if let Some(k) = args.validation.val_meshes {
        held_out.truncate(k);
    }

    let optimizer = AdamConfig::new().init();
    let (config, mut model, mut optimizer, mut state) = if args.resume {
        let mut config = run.config().map_err(|e| e.to_string())?;
        let (model, optimizer, state) =
            run.resume(optimizer, &device).map_err(|e| e.to_string())?;
        let before = config.lr_at(state.step);
        if let Some(lr) = args.lr.filter(|&lr| lr != before) {
            config.change_lr(state.step, lr);
            run.start(&config).map_err(|e| e.to_string())?;
            eprintln!("learning rate {before} → {lr} after step {}", state.step);
        }
        if let Some(points) = args.distill_points {
            let distill = config.distill.as_mut().ok_or(
                "--distill-points applies to a distillation (a run started with --teacher)",
            )?;
            if distill.points_at(state.step) != Some(points) {
                distill.sample_from(state.step, points)?;
                run.start(&config).map_err(|e| e.to_string())?;
                eprintln!(
                    "distillation on {points} points per patch from step {}",
                    state.step
                );
            }
        }
        eprintln!("resuming {} at step {}", args.run.display(), state.step);
        let model = trainable(model, &config);
        (config.clone(), model, optimizer, state)
    } else if run.exists() {
        return Err(format!(
            "{} already holds a run; pass --resume to continue it or choose another --run",
            args.run.display()
        ));
    } else if let Some(source) = &args.fork {
        fork(&run, source, &args, optimizer, &device)?
    } else {
        // Fresh layers are drawn from the backend's generator: seeded, so a
        // run is a function of its arguments (and a resumed one matches it).
        device.seed(args.seed);
        let (model_config, model) = match &args.teacher {
            Some(teacher) => {
                if args.init_long.is_some() {
                    return Err(
                        "--teacher starts from the teacher's weights; drop --init-long".into(),
                    );
                }
                let layers = StudentLayers {
                    long: CheapConv::new(Some(args.long_rank), args.long_k3),
                    short_rank: args.short_rank,
                    short_k3: args.short_k3,
                    short_decoder_k: args.short_decoder_k,
                };
                distilled_student(teacher, layers, &device)?
            }
            None => {
                let config = preset(&args.preset)?;
                let model = initial_model(&config, args.init_long.as_ref(), args.long, &device)?;
                (config, model)
            }
        };
        let config = RunConfig {
            model: model_config.clone(),
            batch: args.batch,
            patch_size: args.patch_size,
            lr: args.lr.unwrap_or(DEFAULT_LR),
            loss: args.loss,
            lambda: args.lambda,
            train_long: args.teacher.is_none() && args.long == LongMode::Train,
            init_long: args.init_long.as_ref().map(|p| p.display().to_string()),
            distill: args.teacher.as_ref().map(|t| Distill {
                teacher: t.display().to_string(),
                weight: args.distill_weight,
                sampled: args.distill_points.map(|points| DistillSample {
                    from_step: 0,
                    points,
                }),
            }),
            seed: args.seed,
            noise: noise_levels(&args)?,
            assignment: args.assignment,
            procedural: (args.procedural > 0).then_some(data::ProceduralShapes {
                count: args.procedural,
                seed: args.procedural_seed,
            }),
            train_meshes: train_meshes.iter().map(|m| m.name.clone()).collect(),
            validation_meshes: held_out.iter().map(|m| m.name.clone()).collect(),
            lr_changes: Vec::new(),
            fork: None,
        };
        if let Some(teacher) = &args.teacher {
            run.keep_teacher(teacher).map_err(|e| e.to_string())?;
        }
        run.start(&config).map_err(|e| e.to_string())?;
        (config, model, optimizer, RunState::default())
    };
    let meta = |state: &RunState| {
        ModelMeta::new(
            config.model.clone(),
            format!(
                "hybridpf-train run '{}': {} steps of batch {} ({:?} loss, λ = {}, {}, {}), LongModule {}{}{}",
                args.run.file_name().unwrap_or_default().to_string_lossy(),
                state.step,
                config.batch,
                config.loss,
                config.lambda,
                config.lr_description(),
                match &config.procedural {
                    Some(pool) => format!(
                        "{}; {} procedural shapes (pool {:#x}) beside the meshes",
                        config.noise.describe(),
                        pool.count,
                        pool.seed
                    ),
                    None => config.noise.describe(),
                },
                match &config.distill {
                    Some(d) => format!(
                        "distilled from {} (first two E_L layers and D_L frozen; {}; μ = {})",
                        d.teacher,
                        describe_cheap_layers(&config.model),
                        d.weight
                    ),
                    None if config.train_long => "trained".into(),
                    None => "frozen".into(),
                },
                match &config.init_long {
                    Some(p) => format!(
                        ", warm-started from StraightPCF's published VelocityModule ({p}, MIT)"
                    ),
                    None => String::new(),
                },
                match &config.fork {
                    Some(f) => format!(
                        "; forked from run {} at its step {} (change: {}), its steps counted in",
                        f.run, f.step, f.change
                    ),
                    None => String::new(),
                }
            ),
            false,
        )
    };

    let data_started = Instant::now();
    let shapes = data::load_run_shapes(&args.data.cache, &train_meshes, config.procedural.as_ref())
        .map_err(|e| e.to_string())?;
    let shapes = Arc::new(shapes);
    eprintln!(
        "{} training shapes × {} resolutions loaded in {:.1} s ({}); validation on {}",
        shapes.len(),
        data::RESOLUTIONS.len(),
        data_started.elapsed().as_secs_f64(),
        shapes
            .iter()
            .map(|s| s.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        held_out
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let teacher = match &config.distill {
        Some(d) => Some(load_teacher(&run, d, &device)?),
        None => None,
    };
    let options = LossOptions {
        short: config.loss,
        assignment: config.assignment,
        lambda: config.lambda,
        train_long: config.train_long,
        distill_weight: teacher.as_ref().map_or(0.0, |t| t.weight),
    };
    let ahead = (!config.train_long).then(|| AheadModels {
        frozen: model.valid(),
        teacher: teacher.map(|t| t.model),
        sample: config.distill.as_ref().and_then(|d| d.sampled),
    });
    let batches = spawn_producer(
        shapes,
        config.batch,
        config.patch_size,
        config.noise,
        config.seed,
        state.step,
        ahead,
    );

    let budget = args.max_minutes.map(|m| Duration::from_secs_f64(m * 60.0));
    let bar = ProgressBar::new(args.steps);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} step {pos}/{len} {msg}")
            .expect("static template"),
    );
    bar.set_position(state.step);
    let mut last_checkpoint = Instant::now();
    let mut window: Vec<StepStats> = Vec::new();
    let mut data_wait = Duration::ZERO;
    let mut data_made = Duration::ZERO;
    let validation_shapes: Vec<validate::ValidationShape> = held_out
        .iter()
        .cloned()
        .map(validate::ValidationShape::Mesh)
        .collect();
    let validate_now =
        |model: &HybridPf, state: &RunState| -> Result<Vec<ValidationResult>, String> {
            let plain = model.valid();
            validate::validate(
                &plain,
                &device.clone().inner(),
                &validation_shapes,
                &args.data.cache,
                &args.validation.plan(),
                &mut |r| {
                    let _ = run.log(&serde_json::json!({"validation": r, "step": state.step}));
                },
            )
            .map_err(|e| e.to_string())
        };
    let record_validation = |model: &HybridPf, state: &mut RunState| -> Result<(), String> {
        bar.set_message("validating");
        let results = validate_now(model, state)?;
        let summaries = validate::summarise(&results);
        let mean_cd = summaries.iter().map(|s| s.cd).sum::<f64>() / summaries.len().max(1) as f64;
        run.log(&serde_json::json!({"step": state.step, "validation_summary": summaries, "mean_cd": mean_cd}))
            .map_err(|e| e.to_string())?;
        bar.println(format!(
            "step {}: validation\n{}",
            state.step,
            validate::markdown_table(&summaries)
        ));
        if state.best_cd.is_none_or(|(best, _)| mean_cd < best) {
            state.best_cd = Some((mean_cd, state.step));
            run.save_best(model, state, &meta(state))
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    };

    let mut reason = "the step target was reached";
    let mut producer_failed = false;
    // The input's EMD is matched on logged steps only (a second matching).
    let mut last_input_emd = f64::NAN;
    while state.step < args.steps {
        if stop.load(Ordering::Relaxed) {
            reason = "a signal asked to stop";
            break;
        }
        if budget.is_some_and(|b| session_started.elapsed() >= b) {
            reason = "--max-minutes was reached";
            break;
        }
        let waited = Instant::now();
        let Ok(produced) = batches.recv() else {
            // Its thread panicked: the steps so far are checkpointed below.
            producer_failed = true;
            reason = "the batch producer stopped";
            break;
        };
        let wait = waited.elapsed();
        data_wait += wait;
        data_made += produced.made;
        let step_started = Instant::now();
        // Dropout (D_L's, when the LongModule trains) draws from the
        // backend's generator: seeded per step, so that a resumed run takes
        // the same steps as an unbroken one.
        device.seed(step_seed(config.seed, state.step));
        let (next, stats) = train_step(
            model,
            &mut optimizer,
            config.lr_at(state.step),
            &produced.batch,
            options,
            produced.ahead.as_ref(),
            state.step,
            (state.step + 1) % args.log_every.max(1) == 0,
            &device,
        );
        model = next;
        state.step += 1;
        state.train_seconds += (wait + step_started.elapsed()).as_secs_f64();
        if !stats.loss.is_finite() {
            return Err(format!(
                "the loss became {} at step {}",
                stats.loss, state.step
            ));
        }
        if let Some(input) = stats.input_emd {
            last_input_emd = input;
        }
        window.push(stats);
        bar.set_position(state.step);
        let seconds_per_step = state.train_seconds / state.step.max(1) as f64;
        let left = budget
            .map(|b| b.saturating_sub(session_started.elapsed()).as_secs_f64())
            .unwrap_or(f64::INFINITY)
            .min((args.steps - state.step) as f64 * seconds_per_step);
        bar.set_message(format!(
            "loss {:.4} (short {:.4} of {:.4}, long {:.4}, distil {:.4}) {:.2} steps/s, stops in {}",
            stats.loss,
            stats.short_loss,
            last_input_emd,
            stats.long_loss,
            stats.distill_loss,
            1.0 / step_started.elapsed().as_secs_f64(),
            human(left)
        ));
        if state.step % args.log_every.max(1) == 0 {
            let n = window.len() as f64;
            let mean = |f: &dyn Fn(&StepStats) -> f64| window.iter().map(f).sum::<f64>() / n;
            run.log(&serde_json::json!({
                "step": state.step,
                "lr": config.lr_at(state.step.saturating_sub(1)),
                "loss": mean(&|s| s.loss),
                "short_loss": mean(&|s| s.short_loss),
                "input_emd": window.iter().filter_map(|s| s.input_emd).last(),
                // The ShortModule's EMD over the input's on the same batch
                // (below 1: the step moves points closer than they came).
                "short_over_input": window
                    .iter()
                    .filter_map(|s| s.input_emd.map(|input| s.short_loss / input))
                    .last(),
                "long_loss": mean(&|s| s.long_loss),
                "distill_loss": mean(&|s| s.distill_loss),
                "forward_ms": mean(&|s| s.forward.as_secs_f64() * 1e3),
                "emd_ms": mean(&|s| s.emd.as_secs_f64() * 1e3),
                "teacher_ms": mean(&|s| s.teacher.as_secs_f64() * 1e3),
                "backward_ms": mean(&|s| s.backward.as_secs_f64() * 1e3),
                "data_made_ms": data_made.as_secs_f64() * 1e3 / n,
                "data_wait_ms": data_wait.as_secs_f64() * 1e3 / n,
                "train_seconds": state.train_seconds,
            }))
            .map_err(|e| e.to_string())?;
            window.clear();
            data_wait = Duration::ZERO;
            data_made = Duration::ZERO;
        }
        if args.validate_every > 0 && state.step % args.validate_every == 0 {
            record_validation(&model, &mut state)?;
        }
        if last_checkpoint.elapsed().as_secs_f64() >= args.checkpoint_minutes * 60.0 {
            run.save(&model, &optimizer, &state, &meta(&state))
                .map_err(|e| e.to_string())?;
            last_checkpoint = Instant::now();
        }
    }
    bar.finish_and_clear();
    let folder = run
        .save(&model, &optimizer, &state, &meta(&state))
        .map_err(|e| e.to_string())?;
    eprintln!(
        "stopped at step {} because {reason}; checkpoint {} ({:.1} min of training in all)",
        state.step,
        folder.display(),
        state.train_seconds / 60.0
    );
    if producer_failed {
        return Err(format!("{reason} at step {}", state.step));
    }
    if !args.no_final_validation && !stop.load(Ordering::Relaxed) {
        record_validation(&model, &mut state)?;
        run.save(&model, &optimizer, &state, &meta(&state))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// The backend generator's seed for step `step` of a run seeded `seed`.
fn step_seed(seed: u64, step: u64) -> u64 {
    seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ step.wrapping_mul(0xbf58_476d_1ce4_e5b9)
}

fn human(seconds: f64) -> String {
    if !seconds.is_finite() {
        return "never".into();
    }
    let s = seconds as u64;
    format!("{}h{:02}m{:02}s", s / 3600, s / 60 % 60, s % 60)
}

#[derive(Args)]
pub struct MeasureArgs {
    /// Presets to time.
    #[arg(long, value_delimiter = ',', default_value = "paper,lite,fast")]
    pub presets: Vec<String>,
    /// Patches per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Timed steps per preset (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub steps: u64,
    #[arg(long, value_enum, default_value_t = ShortLoss::Emd)]
    pub loss: ShortLoss,
    #[arg(long, value_enum, default_value_t = Assignment::Auction)]
    pub assignment: Assignment,
    #[arg(long, value_enum, default_value_t = LongMode::Train)]
    pub long: LongMode,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Time the shipped recipe instead of the presets: a distillation from
    /// this teacher record to the shipped cheap layers (E_L's third layer
    /// rank 32 on 8 neighbours, E_S's rank 32 on 16, D_S on 16).
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// With `--teacher`: the distillation loss on this many points per patch.
    #[arg(long, requires = "teacher")]
    pub distill_points: Option<usize>,
    /// Train EdgeConv's per-edge part with burn's tensor ops instead of the
    /// fused operation (the reference it is measured against).
    #[arg(long)]
    pub edge_tensor_ops: bool,
    #[command(flatten)]
    pub data: DataArgs,
}

/// Median time of each part of a step, per preset.
pub fn measure(args: MeasureArgs) -> Result<(), String> {
    let device = args.backend.device()?.autodiff();
    let (train_meshes, _) = data::split_meshes(&args.data.meshes).map_err(|e| e.to_string())?;
    let shapes = Arc::new(
        data::load_training_shapes(&args.data.cache, &train_meshes).map_err(|e| e.to_string())?,
    );
    println!(
        "| preset | batch | ahead ms | waited ms | forward ms | EMD ms | teacher ms | backward+Adam ms | step s | patches/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let names = match &args.teacher {
        Some(_) => vec!["distilled".to_string()],
        None => args.presets.clone(),
    };
    for name in &names {
        let (mut model, teacher) = match &args.teacher {
            Some(path) => {
                let layers = StudentLayers {
                    long: CheapConv::new(Some(32), 8),
                    short_rank: Some(32),
                    short_k3: Some(16),
                    short_decoder_k: Some(16),
                };
                let (_, student) = distilled_student(path, layers, &device)?;
                let (teacher, _) = weights::load(path, &device.clone().inner())
                    .map_err(|e| format!("teacher {}: {e}", path.display()))?;
                let teacher = Teacher {
                    model: teacher.valid(),
                    weight: 1.0,
                };
                (student, Some(teacher))
            }
            None => {
                let config = preset(name)?;
                (initial_model(&config, None, args.long, &device)?, None)
            }
        };
        let mut optimizer = AdamConfig::new().init();
        let train_long = args.teacher.is_none() && args.long == LongMode::Train;
        let options = LossOptions {
            short: args.loss,
            assignment: args.assignment,
            lambda: 10.0,
            train_long,
            distill_weight: teacher.as_ref().map_or(0.0, |t| t.weight),
        };
        // The run's producer, so that a step here is a run's step.
        let batches = spawn_producer(
            shapes.clone(),
            args.batch,
            1000,
            data::NoiseLevels::default(),
            1,
            0,
            (!train_long).then(|| AheadModels {
                frozen: model.valid(),
                teacher: teacher.map(|t| t.model),
                sample: args.distill_points.map(|points| DistillSample {
                    from_step: 0,
                    points,
                }),
            }),
        );
        // (producer ms, waited ms, stats, step s)
        let mut rows: Vec<(f64, f64, StepStats, f64)> = Vec::new();
        for step in 0..=args.steps {
            let started = Instant::now();
            let produced = batches
                .recv()
                .map_err(|_| "the batch producer stopped".to_string())?;
            let waited = started.elapsed();
            let step_once = || {
                train_step(
                    model,
                    &mut optimizer,
                    1e-4,
                    &produced.batch,
                    options,
                    produced.ahead.as_ref(),
                    step,
                    false,
                    &device,
                )
            };
            let (next, stats) = if args.edge_tensor_ops {
                hybridpf_model::edge_autodiff::with_tensor_ops(step_once)
            } else {
                step_once()
            };
            model = next;
            if step > 0 {
                rows.push((
                    produced.made.as_secs_f64() * 1e3,
                    waited.as_secs_f64() * 1e3,
                    stats,
                    started.elapsed().as_secs_f64(),
                ));
            }
        }
        let median = |f: &dyn Fn(&(f64, f64, StepStats, f64)) -> f64| {
            let mut v: Vec<f64> = rows.iter().map(f).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let step_s = median(&|r| r.3);
        println!(
            "| {name} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.2} | {:.2} |",
            args.batch,
            median(&|r| r.0),
            median(&|r| r.1),
            median(&|r| r.2.forward.as_secs_f64() * 1e3),
            median(&|r| r.2.emd.as_secs_f64() * 1e3),
            median(&|r| r.2.teacher.as_secs_f64() * 1e3),
            median(&|r| r.2.backward.as_secs_f64() * 1e3),
            step_s,
            args.batch as f64 / step_s
        );
    }
    if args.assignment == Assignment::Auction {
        auction_gap(&shapes, args.batch);
    }
    Ok(())
}

/// The auction's mean matched distance over the exact one's, on the
/// matchings of x_t to x1 of training patches at σ from 0.1 to 3.5 %.
fn auction_gap(shapes: &[TrainingShape], patches: usize) {
    let noise = data::NoiseLevels::LogUniform {
        min: 0.001,
        max: 0.035,
    };
    let batch = data::draw_batch(shapes, patches.max(8), 1000, noise, 2, 0);
    let points =
        |v: &[f32]| -> Vec<[f32; 3]> { v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
    let n = batch.patch_size * 3;
    let gaps: Vec<f64> = (0..batch.patches)
        .map(|p| {
            let r = p * n..(p + 1) * n;
            let (xt, x1) = (
                points(&batch.interpolated[r.clone()]),
                points(&batch.clean[r]),
            );
            let exact = emd::mean_matched_distance(&xt, &x1, &emd::assignment(&xt, &x1));
            let (matching, _) = auction::assignment(&xt, &x1, auction::DEFAULT_TOLERANCE);
            emd::mean_matched_distance(&xt, &x1, &matching) / exact - 1.0
        })
        .collect();
    println!(
        "auction against the exact assignment on {} patches (σ 0.1–3.5 %): mean distance +{:.4} % on average, +{:.4} % at worst",
        gaps.len(),
        100.0 * gaps.iter().sum::<f64>() / gaps.len() as f64,
        100.0 * gaps.iter().copied().fold(0.0, f64::max)
    );
}
