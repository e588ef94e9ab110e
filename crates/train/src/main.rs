//! `hybridpf-train`: trains HybridPF (model-spec §3) and validates it with the
//! service's own pipeline. Runs checkpoint and resume, so training spans sessions.

mod auction;
mod checkpoint;
mod data;
mod emd;
mod noise_head;
mod probe;
mod procedural;
mod step;
mod train;
mod validate;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use hybridpf_engine::PatchConfig;
use hybridpf_pointcloud::noise::NoiseKind;

/// Inference frees and reallocates multi-megabyte buffers every layer; glibc
/// returns them to the kernel and faults them back in each time.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "hybridpf-train",
    version,
    about = "Train and validate HybridPF"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train (or resume with --resume) a run.
    Train(train::TrainArgs),
    /// Time the parts of a training step (data, forward, EMD, backward) per preset.
    Measure(train::MeasureArgs),
    /// Validate a model record on the held-out meshes (and held-out procedural
    /// shapes) with the real pipeline.
    Validate(ValidateArgs),
    /// Sample and cache every training and validation cloud, and time it.
    Prepare(DataArgs),
    /// The training objective of model records on fresh patches of a run's
    /// data, per noise level and shape kind.
    Probe(probe::ProbeArgs),
    /// Fit the learned per-patch noise level on patches of a run's training
    /// shapes, labelled with the noise added.
    NoiseHead(noise_head::NoiseHeadArgs),
    /// Read the noise level of whole clouds with the residual estimator and
    /// a noise head, against the level added.
    NoiseLevels(noise_head::NoiseLevelsArgs),
}

/// Where the meshes are and where sampled clouds are cached.
#[derive(Args, Clone, Debug)]
pub struct DataArgs {
    /// Folder of training meshes (OFF, PLY, OBJ).
    #[arg(
        long,
        env = "HYBRIDPF_TRAIN_MESHES",
        default_value = "../shared/data/train-meshes"
    )]
    pub meshes: PathBuf,
    /// Cache of sampled clouds (never committed).
    #[arg(
        long,
        env = "HYBRIDPF_TRAIN_CACHE",
        default_value = "target/train-cache"
    )]
    pub cache: PathBuf,
}

/// Which validation cells to run.
#[derive(Args, Clone, Debug)]
pub struct ValidationArgs {
    /// Cloud sizes to validate at.
    #[arg(
        long = "val-points",
        env = "HYBRIDPF_VAL_POINTS",
        value_delimiter = ',',
        default_value = "10000"
    )]
    pub val_points: Vec<usize>,
    /// Noise levels (fractions of the bounding-sphere radius).
    #[arg(
        long = "val-levels",
        env = "HYBRIDPF_VAL_LEVELS",
        value_delimiter = ',',
        default_value = "0.01,0.02,0.03"
    )]
    pub val_levels: Vec<f64>,
    /// Noise model.
    #[arg(
        long = "val-noise",
        env = "HYBRIDPF_VAL_NOISE",
        default_value = "gaussian"
    )]
    pub val_noise: NoiseKind,
    /// How many of the held-out meshes to use (all by default).
    #[arg(long = "val-meshes", env = "HYBRIDPF_VAL_MESHES")]
    pub val_meshes: Option<usize>,
    /// Patch size, coverage, batch and steps of the inference pipeline.
    #[arg(long = "val-patch-size", default_value_t = 1000)]
    pub val_patch_size: usize,
    #[arg(long = "val-coverage", default_value_t = hybridpf_engine::DEFAULT_COVERAGE)]
    pub val_coverage: f64,
    #[arg(long = "val-batch", default_value_t = 16)]
    pub val_batch: usize,
    /// Steps per patch (default: the schedule's — the model's for `validate`,
    /// the paper's table during training, whose runs carry no schedule).
    #[arg(long = "val-iterations")]
    pub val_iterations: Option<usize>,
    /// Orientations of the test-time rotation ensemble (1: none).
    #[arg(long = "val-ensemble", default_value_t = 1)]
    pub val_ensemble: usize,
}

impl ValidationArgs {
    pub fn plan(&self) -> validate::ValidationPlan {
        validate::ValidationPlan {
            points: self.val_points.clone(),
            levels: self.val_levels.clone(),
            noise: self.val_noise,
            patch: PatchConfig {
                patch_size: self.val_patch_size,
                coverage: self.val_coverage,
            },
            batch: self.val_batch,
            iterations: self.val_iterations,
            alpha: None,
            schedule: None,
            per_cloud: false,
            graded: None,
            dump: None,
            velocity_reference: false,
            ensemble: self.val_ensemble,
            noise_head: None,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Backend {
    Cpu,
    Wgpu,
}

impl Backend {
    pub fn device(self) -> Result<burn::prelude::Device, String> {
        let kind = match self {
            Backend::Cpu => hybridpf_engine::BackendKind::Cpu,
            Backend::Wgpu => hybridpf_engine::BackendKind::Wgpu,
        };
        kind.device().map_err(|e| e.to_string())
    }
}

#[derive(Args)]
struct ValidateArgs {
    /// Model record (`.bpk`, with its `.json` beside it).
    #[arg(long)]
    model: PathBuf,
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    validation: ValidationArgs,
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    /// Also write every cell as JSON lines here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Validate on these meshes (names, any of the folder, training meshes
    /// included) instead of the held-out ones: tune inference settings on
    /// training shapes and report on held-out ones.
    #[arg(long, value_delimiter = ',')]
    names: Vec<String>,
    /// A fixed step size instead of alpha=auto.
    #[arg(long)]
    alpha: Option<f32>,
    /// alpha=auto with one level and α per cloud and no displacement bound
    /// (the rule before levels were local), to measure against.
    #[arg(long)]
    per_cloud: bool,
    /// The displacement bound in estimated σ instead of the model's (0: none).
    #[arg(long)]
    bound_sigmas: Option<f64>,
    /// Magnify each patch so that its estimated level looks like SIGMA, by
    /// a factor within MIN..MAX: `SIGMA,MIN,MAX` (0: none), instead of the model's.
    #[arg(long, value_delimiter = ',')]
    noise_scale: Option<Vec<f64>>,
    /// Below noise level BELOW, VELOCITY_STEPS velocity steps then ITERATIONS
    /// score steps: `BELOW,VELOCITY_STEPS,ITERATIONS` (0: none), instead of the model's.
    #[arg(long, value_delimiter = ',')]
    low_noise: Option<Vec<f64>>,
    /// Keep g = σ̂ᵖ / (σ̂ᵖ + εᵖ) of each patch's move, p = POWER, ε = LEVEL
    /// at POINTS points (as 1/√N at others): `LEVEL,POINTS,POWER` (0: all
    /// of it), instead of the model's.
    #[arg(long, value_delimiter = ',')]
    quiet_gain: Option<Vec<f64>>,
    /// Also a cell whose noise grows along x from the first level to the
    /// second, e.g. `0.005,0.03`.
    #[arg(long, value_delimiter = ',')]
    graded: Option<Vec<f64>>,
    /// Write every cell's clean, noisy and filtered cloud and its result here.
    #[arg(long)]
    dump: Option<PathBuf>,
    /// Validate StraightPCF's published VelocityModule (this `vm.safetensors`)
    /// run as its own test script runs it, instead of `--model`'s network
    /// (whose record must still be given; only its schedule is unused).
    #[arg(long)]
    reference_vm: Option<PathBuf>,
    /// `alpha=auto` reads each patch's noise level with this learned head
    /// (`hybridpf-train noise-head`) instead of the residual estimator.
    /// `hybridpf filter` reads it with the embedded head: validate what
    /// ships with `--noise-head models/noise-head.bpk`.
    #[arg(long)]
    noise_head: Option<PathBuf>,
    /// The coverage the VelocityModule reference is patched at (its test
    /// script's seed_k is 6).
    #[arg(long, default_value_t = 6.0)]
    reference_coverage: f64,
    /// Also print a row per mesh and cell, and the cells made worse than their input.
    #[arg(long)]
    per_shape: bool,
    /// Also validate on this many held-out procedural shapes of the failure
    /// kinds (cavities, drilled, thin walls, fins, rotor, studded, CAD mix in
    /// turn), from random streams no training pool draws; P2M is the
    /// distance to their exact surface. `--val-meshes 0` for these alone.
    #[arg(long, default_value_t = 0)]
    procedural: usize,
}

fn run_validate(args: ValidateArgs) -> Result<(), String> {
    let device = args.backend.device()?;
    let (mut model, meta) =
        hybridpf_model::weights::load(&args.model, &device).map_err(|e| e.to_string())?;
    if let Some(vm) = &args.reference_vm {
        let bytes = std::fs::read(vm).map_err(|e| format!("{}: {e}", vm.display()))?;
        model = hybridpf_model::import::import_straightpcf_long_module(
            hybridpf_model::HybridPfConfig::paper().init(&device),
            &bytes,
            &device,
        )
        .map_err(|e| format!("{}: {e}", vm.display()))?;
    }
    let (training, mut held_out) =
        data::split_meshes(&args.data.meshes).map_err(|e| e.to_string())?;
    if !args.names.is_empty() {
        held_out = args
            .names
            .iter()
            .map(|name| {
                training
                    .iter()
                    .chain(held_out.iter())
                    .find(|m| &m.name == name)
                    .cloned()
                    .ok_or_else(|| {
                        format!("no mesh named {name} in {}", args.data.meshes.display())
                    })
            })
            .collect::<Result<_, _>>()?;
    }
    if let Some(k) = args.validation.val_meshes {
        held_out.truncate(k);
    }
    if args.procedural > 0 && args.dump.is_some() {
        // The classical sweep reads each cell's mesh to measure P2M.
        return Err("--dump needs meshes: --procedural shapes have none".into());
    }
    let shapes: Vec<validate::ValidationShape> = held_out
        .into_iter()
        .map(validate::ValidationShape::Mesh)
        .chain(validate::ValidationShape::held_out_procedural(
            args.procedural,
        ))
        .collect();
    if shapes.is_empty() {
        return Err("no shapes to validate (--val-meshes 0 needs --procedural N)".into());
    }
    let mut plan = args.validation.plan();
    plan.alpha = args.alpha;
    plan.schedule = meta.schedule.clone();
    plan.per_cloud = args.per_cloud;
    plan.velocity_reference = args.reference_vm.is_some();
    if plan.velocity_reference {
        plan.patch = PatchConfig {
            coverage: args.reference_coverage,
            ..PatchConfig::reference()
        };
    }
    plan.dump = args.dump.clone();
    if let Some(path) = &args.noise_head {
        // Else alpha=auto would fall back to the residual estimator unseen.
        if plan.velocity_reference {
            return Err("--noise-head does not apply to --reference-vm".into());
        }
        let head = hybridpf_model::noise_head::NoiseEstimator::load(path, &device)?;
        let levels = hybridpf_engine::LearnedLevels::new(&model, head)
            .map_err(|e| format!("--noise-head {}: {e}", path.display()))?;
        plan.noise_head = Some(std::sync::Arc::new(levels));
    }
    plan.graded = match args.graded.as_deref() {
        None => None,
        Some(&[from, to]) if from >= 0.0 && to >= 0.0 => Some((from, to)),
        Some(_) => return Err("--graded takes two levels ≥ 0, e.g. 0.005,0.03".into()),
    };
    // Each override edits the model's table (the paper's without one).
    let override_table = |plan: &mut validate::ValidationPlan,
                          edit: &dyn Fn(&mut hybridpf_model::ScheduleTable)|
     -> Result<(), String> {
        let mut table = plan
            .schedule
            .clone()
            .unwrap_or_else(|| hybridpf_model::inference::PAPER_SCHEDULE.clone());
        edit(&mut table);
        table.check()?;
        plan.schedule = Some(table);
        Ok(())
    };
    if let Some(n) = &args.noise_scale {
        let scale = match n.as_slice() {
            [0.0] => None,
            [sigma, min, max] => Some(hybridpf_model::NoiseScale {
                sigma: *sigma,
                min: *min,
                max: *max,
            }),
            _ => return Err("--noise-scale takes SIGMA,MIN,MAX or 0".into()),
        };
        override_table(&mut plan, &|t| t.noise_scale = scale)?;
    }
    if let Some(l) = &args.low_noise {
        let low = match l.as_slice() {
            [0.0] => None,
            [below, velocity, iterations] => Some(hybridpf_model::LowNoiseSteps {
                below: *below,
                velocity_steps: *velocity as u32,
                iterations: *iterations as usize,
            }),
            _ => return Err("--low-noise takes BELOW,VELOCITY_STEPS,ITERATIONS or 0".into()),
        };
        override_table(&mut plan, &|t| t.low_noise = low)?;
    }
    if let Some(q) = &args.quiet_gain {
        let gain = match q.as_slice() {
            [0.0] => None,
            [level, points, power] if points.fract() == 0.0 => Some(hybridpf_model::QuietGain {
                level: *level,
                points: *points as usize,
                power: *power,
            }),
            _ => return Err("--quiet-gain takes LEVEL,POINTS,POWER or 0".into()),
        };
        override_table(&mut plan, &|t| t.quiet_gain = gain)?;
    }
    if let Some(b) = args.bound_sigmas {
        if !(b.is_finite() && b >= 0.0) {
            return Err("--bound-sigmas must be a number ≥ 0".into());
        }
        override_table(&mut plan, &|t| t.bound_sigmas = (b > 0.0).then_some(b))?;
    }
    eprintln!(
        "validating {} ({}) on {}",
        args.model.display(),
        meta.config.preset,
        shapes
            .iter()
            .map(|s| s.name())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let mut lines = Vec::new();
    let results = validate::validate(
        &model,
        &device,
        &shapes,
        &args.data.cache,
        &plan,
        &mut |r| {
            eprintln!(
                "{} {} {} {:.1}%: est. {:.2}% ({:.2}–{:.2}), α {:.2}: CD {:.2} → {:.2}, P2M {:.2} → {:.2} ({:.1} s)",
                r.mesh,
                r.points,
                r.noise,
                r.level * 100.0,
                r.estimated_level * 100.0,
                r.patch_levels.0 * 100.0,
                r.patch_levels.1 * 100.0,
                r.alpha,
                r.noisy_cd,
                r.cd,
                r.noisy_p2m,
                r.p2m,
                r.seconds
            );
            lines.push(serde_json::to_string(r).expect("serialisable"));
        },
    )
    .map_err(|e| e.to_string())?;
    if let Some(path) = &args.json {
        std::fs::write(path, lines.join("\n") + "\n")
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if args.per_shape {
        print!("{}\n", validate::per_shape_table(&results));
        let harmed = validate::harmed(&results);
        println!("cells made worse than their input: {}", harmed.len());
        for line in harmed {
            println!("- {line}");
        }
        println!();
    }
    print!(
        "{}",
        validate::markdown_table(&validate::summarise(&results))
    );
    Ok(())
}

fn run_prepare(args: DataArgs) -> Result<(), String> {
    let started = std::time::Instant::now();
    let (train, held_out) = data::split_meshes(&args.meshes).map_err(|e| e.to_string())?;
    let shapes = data::load_training_shapes(&args.cache, &train).map_err(|e| e.to_string())?;
    for file in &held_out {
        for n in [10_000, 50_000] {
            data::cached_sample(&args.cache, file, n).map_err(|e| e.to_string())?;
        }
    }
    println!(
        "{} training shapes × {} resolutions and {} validation meshes ready in {:.1} s ({})",
        shapes.len(),
        data::RESOLUTIONS.len(),
        held_out.len(),
        started.elapsed().as_secs_f64(),
        args.cache.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    hybridpf_engine::allocator::keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(args) => train::run(args),
        Command::Measure(args) => train::measure(args),
        Command::Probe(args) => probe::probe(args),
        Command::NoiseHead(args) => noise_head::fit(args),
        Command::NoiseLevels(args) => noise_head::read_levels(args),
        Command::Validate(args) => run_validate(args),
        Command::Prepare(args) => run_prepare(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent() {
        super::Cli::command().debug_assert();
    }
}
