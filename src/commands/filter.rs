use std::cell::Cell;
use std::io::IsTerminal;
use std::path::PathBuf;

use clap::{Args, ValueEnum};
use hybridpf_engine::{
    DenoiseError, Identity, ModelDenoiser, PatchConfig, PatchDenoiser, PatchLevels, PlannedSteps,
    StepRule, TileConfig, filter_positions_tiled,
};
use hybridpf_model::{PatchStep, StepSchedule};
use hybridpf_pointcloud::outliers::{
    NOISE_CLASS, OutlierAction, OutlierOptions, StatisticalOutliers,
};
use hybridpf_pointcloud::ply::ReadLimits;
use hybridpf_pointcloud::{CloudFile, Encoding, Format as CloudFormat};
use indicatif::{ProgressBar, ProgressStyle};

use crate::files::{CliError, parse_format, read_cloud, write_cloud};
use crate::models::{Backend, NoiseEstimatorChoice};

#[derive(Args)]
pub struct FilterArgs {
    /// Input cloud: PLY, LAS, LAZ or PCD (told by its bytes, or --input-format).
    pub input: PathBuf,
    /// Output cloud, in the input's format, properties and order (LAS and
    /// LAZ convert into each other by the extension or --output-format).
    pub output: PathBuf,
    /// The input's format where its bytes do not show it: ply, las, laz or pcd.
    #[arg(long, env = "HYBRIDPF_INPUT_FORMAT", value_parser = parse_format)]
    pub input_format: Option<CloudFormat>,
    /// The output's format (default: the output extension's, else the input's).
    #[arg(long, env = "HYBRIDPF_OUTPUT_FORMAT", value_parser = parse_format)]
    pub output_format: Option<CloudFormat>,
    /// Step size α of x ← x + α·s(x), or `auto` to pick it from the estimated noise level.
    #[arg(long, env = "HYBRIDPF_ALPHA", default_value = "auto")]
    pub alpha: Alpha,
    /// Denoising steps per patch (default: the model's schedule); 0 sends
    /// every point through patching and stitching unchanged.
    #[arg(long, env = "HYBRIDPF_ITERATIONS")]
    pub iterations: Option<usize>,
    /// Model record to use instead of the embedded default.
    #[arg(long, env = "HYBRIDPF_MODEL")]
    pub model: Option<PathBuf>,
    /// How `alpha=auto` reads each patch's noise level: `learned` (the
    /// embedded noise head) or `residual` (the classical estimator).
    /// Default: learned where the head reads the model's E_L layers (the
    /// embedded model's), else residual, with a note.
    #[arg(long, env = "HYBRIDPF_NOISE_ESTIMATOR", value_enum)]
    pub noise_estimator: Option<NoiseEstimatorChoice>,
    /// Compute backend.
    #[arg(long, env = "HYBRIDPF_BACKEND", value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Points per patch.
    #[arg(long, env = "HYBRIDPF_PATCH_SIZE", default_value_t = 1000)]
    pub patch_size: usize,
    /// Average number of patches covering each point.
    #[arg(long, env = "HYBRIDPF_COVERAGE", default_value_t = hybridpf_engine::DEFAULT_COVERAGE)]
    pub coverage: f64,
    /// Clouds larger than this many points are filtered in spatial tiles of
    /// at most this many (each with a halo, so no patch is cut at an edge);
    /// 0 filters the cloud in one piece however large.
    #[arg(long, env = "HYBRIDPF_TILE_POINTS", default_value_t = TileConfig::default().max_points)]
    pub tile_points: usize,
    /// A tile's halo, in multiples of the patch radius.
    #[arg(long, env = "HYBRIDPF_TILE_HALO", default_value_t = TileConfig::default().halo)]
    pub tile_halo: f64,
    /// Patches per network batch.
    #[arg(long, env = "HYBRIDPF_BATCH", default_value_t = 16)]
    pub batch: usize,
    /// PLY output encoding; defaults to the input's.
    #[arg(long, env = "HYBRIDPF_FORMAT", value_enum)]
    pub format: Option<Format>,
    /// Outliers (a statistical test on the input, run before denoising so
    /// that strays do not drag their neighbours): keep (no test), classify
    /// (leave them, mark them with --outlier-class) or remove.
    #[arg(long, env = "HYBRIDPF_OUTLIERS", value_parser = parse_outlier_action, default_value = "keep")]
    pub outliers: OutlierAction,
    /// Outlier test: neighbours per point.
    #[arg(long, env = "HYBRIDPF_OUTLIER_K", default_value_t = StatisticalOutliers::default().k)]
    pub outlier_k: usize,
    /// Outlier test: robust spreads (1.4826 × MAD) beyond the median mean distance.
    #[arg(long, env = "HYBRIDPF_OUTLIER_MULTIPLIER", default_value_t = StatisticalOutliers::default().multiplier)]
    pub outlier_multiplier: f64,
    /// Class code written for outliers (LAS classification; a `classification`
    /// property in PLY/PCD). 7 is ASPRS "low noise"; LAS 1.4 formats 6–10 also take 18 ("high noise").
    #[arg(long, env = "HYBRIDPF_OUTLIER_CLASS", default_value_t = NOISE_CLASS)]
    pub outlier_class: u8,
    /// Filter only the points of these classes (LAS classification, or a
    /// PLY/PCD classification property), e.g. `2,6` for ground and
    /// buildings: the others are held where they are and no patch sees them.
    #[arg(long, env = "HYBRIDPF_CLASSES", value_delimiter = ',')]
    pub classes: Option<Vec<u8>>,
    /// Extra per-point output: `displacement`, the length of each point's move
    /// (PLY/PCD property, LAS extra bytes).
    #[arg(long, env = "HYBRIDPF_EMIT", value_parser = ["displacement"])]
    pub emit: Option<String>,
    /// Largest input held in memory, in points (a streamed LAS/LAZ scene
    /// has no limit).
    #[arg(long, env = "HYBRIDPF_MAX_POINTS", default_value_t = 20_000_000)]
    pub max_points: usize,
    /// Largest input file held in memory, in bytes.
    #[arg(long, env = "HYBRIDPF_MAX_BYTES", default_value_t = 4 << 30)]
    pub max_bytes: usize,
    /// LAS/LAZ scenes read and written in blocks, their tiles spilled to
    /// --scratch-dir, so memory stays flat however many points: `auto`
    /// (above 2M points, when the options allow: outliers keep, no --emit),
    /// `always` or `never`.
    #[arg(long, env = "HYBRIDPF_STREAM", value_enum, default_value_t = Stream::Auto)]
    pub stream: Stream,
    /// Where a streamed scene's scratch files go (about 56 bytes per point,
    /// removed at the end); default: the output's directory.
    #[arg(long, env = "HYBRIDPF_SCRATCH_DIR")]
    pub scratch_dir: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Stream {
    Auto,
    Always,
    Never,
}

#[derive(Clone, Copy, Debug)]
pub enum Alpha {
    Auto,
    Fixed(f64),
}

impl std::str::FromStr for Alpha {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s == "auto" {
            return Ok(Alpha::Auto);
        }
        match s.parse::<f64>() {
            Ok(a) if a.is_finite() && a > 0.0 => Ok(Alpha::Fixed(a)),
            _ => Err(format!("'{s}' is neither 'auto' nor a positive number")),
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Format {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl From<Format> for Encoding {
    fn from(f: Format) -> Self {
        match f {
            Format::Ascii => Encoding::Ascii,
            Format::BinaryLittleEndian => Encoding::BinaryLittleEndian,
            Format::BinaryBigEndian => Encoding::BinaryBigEndian,
        }
    }
}

fn parse_outlier_action(s: &str) -> Result<OutlierAction, String> {
    OutlierAction::parse(s).ok_or_else(|| format!("'{s}' is not keep, classify or remove"))
}

impl FilterArgs {
    fn outlier_options(&self) -> Result<OutlierOptions, CliError> {
        if self.outlier_k == 0
            || !(self.outlier_multiplier.is_finite() && self.outlier_multiplier >= 0.0)
        {
            return Err(CliError::Usage(
                "--outlier-k must be positive and --outlier-multiplier a non-negative number"
                    .into(),
            ));
        }
        Ok(OutlierOptions {
            action: self.outliers,
            test: StatisticalOutliers {
                k: self.outlier_k,
                multiplier: self.outlier_multiplier,
                ..StatisticalOutliers::default()
            },
            class: self.outlier_class,
        })
    }
}

/// What a filter run tells its caller, and how the caller stops it: the
/// CLI draws a bar on a terminal and prints notes to stderr; the Python
/// extension calls back into Python, logs the notes and stops on Ctrl-C.
pub trait Progress {
    /// The network is about to run on `points` points, counting its work
    /// in `unit` ("patches", or "points" of finished tiles).
    fn start(&mut self, unit: &'static str, points: usize);
    /// `done` of `total` units are finished; `false` stops the run before
    /// its next network batch, with [`CliError::Interrupted`].
    fn advance(&mut self, done: usize, total: usize) -> bool;
    /// The network has finished.
    fn finish(&mut self);
    /// One line for the user: the estimated noise, the outliers found, ...
    fn note(&mut self, line: String);
}

/// The CLI's [`Progress`]: a bar on a terminal (none otherwise), notes on stderr.
#[derive(Default)]
pub struct TerminalProgress {
    bar: Option<ProgressBar>,
}

impl Progress for TerminalProgress {
    fn start(&mut self, unit: &'static str, points: usize) {
        self.bar = Some(progress_bar(unit, points));
    }

    fn advance(&mut self, done: usize, total: usize) -> bool {
        if let Some(bar) = &self.bar {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
        true
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }

    fn note(&mut self, line: String) {
        eprintln!("{line}");
    }
}

/// A denoiser that refuses its next batch once `stop` is set.
struct Stoppable<'a> {
    inner: &'a mut dyn PatchDenoiser,
    stop: &'a Cell<bool>,
}

impl PatchDenoiser for Stoppable<'_> {
    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        iterations: usize,
        steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        if self.stop.get() {
            return Err(DenoiseError::Backend("interrupted".into()));
        }
        self.inner.denoise(patches, iterations, steps)
    }

    fn levels(&self) -> Option<std::sync::Arc<dyn PatchLevels>> {
        self.inner.levels()
    }
}

/// Runs `work` with a denoiser and a progress callback that report to
/// `progress` and stop when it asks; a run it stopped is
/// [`CliError::Interrupted`] whatever error the engine made of it.
pub(crate) fn run_stoppable<R>(
    denoiser: &mut dyn PatchDenoiser,
    progress: &mut dyn Progress,
    work: impl FnOnce(&mut dyn PatchDenoiser, &mut dyn FnMut(usize, usize)) -> Result<R, CliError>,
) -> Result<R, CliError> {
    let stop = Cell::new(false);
    let mut guarded = Stoppable {
        inner: denoiser,
        stop: &stop,
    };
    let result = work(&mut guarded, &mut |done, total| {
        if !progress.advance(done, total) {
            stop.set(true);
        }
    });
    progress.finish();
    if stop.get() {
        return Err(CliError::Interrupted);
    }
    result
}

pub fn run(args: FilterArgs) -> Result<(), CliError> {
    run_with(&args, &mut TerminalProgress::default())
}

/// `hybridpf filter` reporting to `progress`.
pub fn run_with(args: &FilterArgs, progress: &mut dyn Progress) -> Result<(), CliError> {
    args.check()?;
    if let Some(reader) = crate::commands::scene::streamed_input(args)? {
        return crate::commands::scene::run(args, reader, progress);
    }
    let limits = ReadLimits {
        max_bytes: args.max_bytes,
        max_points: args.max_points,
        ..ReadLimits::default()
    };
    let mut cloud = read_cloud(&args.input, &limits, args.input_format)?;
    filter_cloud(args, &mut cloud, progress)?;
    let report = write_cloud(
        &args.output,
        &cloud,
        args.output_format,
        args.format.map(Encoding::from),
    )?;
    if let Some(q) = report.filter(|q| q.unmovable > 0) {
        progress.note(format!(
            "{} of {} points moved by less than half the file's scale and kept their coordinates",
            q.unmovable,
            cloud.point_count()
        ));
    }
    Ok(())
}

/// Filters `cloud` in place as `hybridpf filter` does between reading and
/// writing: selects the points to filter (the outlier test, `--classes`),
/// filters them in tiles, and puts them back (outliers classified or
/// removed, displacements added). `args.input` and `args.output` name the
/// cloud in error messages only.
pub fn filter_cloud(
    args: &FilterArgs,
    cloud: &mut CloudFile,
    progress: &mut dyn Progress,
) -> Result<(), CliError> {
    args.check()?;
    let outlier_options = args.outlier_options()?;
    let total = cloud.point_count();
    let original = cloud.take_positions();
    let selection = cloud
        .select(&original, &outlier_options, args.classes.as_deref())
        .map_err(|source| CliError::Format {
            path: args.input.clone(),
            source,
        })?;
    let read = original.len();
    let (to_filter, original) = selection.split(original, args.emit.is_some());
    if args.classes.is_some() {
        progress.note(format!(
            "classes {:?}: {} of {} points selected",
            args.classes.as_deref().unwrap_or_default(),
            to_filter.len(),
            read
        ));
    }
    let config = args.patch_config();
    let (mut denoiser, rule) = args.denoiser(progress)?;
    let tiles = args.tile_config();
    // One tile counts patches; several count points of finished cores.
    let unit = if tiles.max_points == 0 || to_filter.len() <= tiles.max_points {
        "patches"
    } else {
        "points"
    };
    progress.start(unit, to_filter.len());
    let (filtered, planned) = run_stoppable(denoiser.as_mut(), progress, |denoiser, advance| {
        filter_positions_tiled(
            &to_filter, &config, &tiles, denoiser, &rule, args.batch, advance,
        )
        .map_err(|e| CliError::Pipeline(e.to_string()))
    })?;
    if let Some(line) = plans_summary(&planned) {
        progress.note(line);
    }
    let skipped = total - read;
    if skipped > 0 {
        progress.note(format!(
            "{skipped} points without finite coordinates were kept as they were"
        ));
    }
    let report = cloud
        .apply_filtered(
            &original,
            &selection,
            filtered,
            &outlier_options,
            args.emit.is_some(),
        )
        .map_err(|source| CliError::Format {
            path: args.output.clone(),
            source,
        })?;
    match outlier_options.action {
        OutlierAction::Keep => {}
        OutlierAction::Classify => progress.note(format!(
            "outliers: {} of {} points classified {} (left in place, not filtered)",
            report.outliers, read, outlier_options.class
        )),
        OutlierAction::Remove => progress.note(format!(
            "outliers: {} of {} points removed",
            report.removed, read
        )),
    }
    Ok(())
}

impl FilterArgs {
    /// The checks of options that clap's parsers cannot make alone.
    fn check(&self) -> Result<(), CliError> {
        if self.patch_size == 0 || !(self.coverage.is_finite() && self.coverage > 0.0) {
            return Err(CliError::Usage(
                "--patch-size and --coverage must be positive".into(),
            ));
        }
        self.outlier_options().map(|_| ())
    }

    pub(crate) fn patch_config(&self) -> PatchConfig {
        PatchConfig {
            patch_size: self.patch_size,
            coverage: self.coverage,
        }
    }

    pub(crate) fn tile_config(&self) -> TileConfig {
        TileConfig {
            max_points: self.tile_points,
            halo: self.tile_halo,
        }
    }

    /// The model (or none, for `--iterations 0`) and how it steps.
    pub(crate) fn denoiser(
        &self,
        progress: &mut dyn Progress,
    ) -> Result<(Box<dyn PatchDenoiser>, StepRule), CliError> {
        if self.iterations == Some(0) {
            return Ok((
                Box::new(Identity),
                StepRule::Fixed(StepSchedule {
                    iterations: 0,
                    ..StepSchedule::default()
                }),
            ));
        }
        let (model, meta, device) = crate::models::load_on(self.backend, self.model.as_deref())?;
        if meta.placeholder {
            progress.note(format!(
                "warning: the model is a placeholder, not a trained denoiser ({})",
                meta.provenance
            ));
        }
        let rule = match self.alpha {
            Alpha::Fixed(alpha) => StepRule::Fixed(StepSchedule {
                alpha: alpha as f32,
                iterations: self.iterations.unwrap_or(meta.default_iterations()),
            }),
            Alpha::Auto => StepRule::Auto {
                table: meta.schedule.clone(),
                iterations: self.iterations,
            },
        };
        // The noise estimator matters to alpha=auto alone.
        let denoiser = match rule {
            StepRule::Fixed(_) => ModelDenoiser::new(model, device),
            _ => {
                let (denoiser, _, note) =
                    crate::models::denoiser(model, device, self.noise_estimator, self.patch_size)?;
                if let Some(note) = note {
                    progress.note(note);
                }
                denoiser
            }
        };
        Ok((Box::new(denoiser), rule))
    }
}

/// A progress bar on a terminal (hidden otherwise) counting `unit`.
pub(crate) fn progress_bar(unit: &str, points: usize) -> ProgressBar {
    let bar = if std::io::stderr().is_terminal() {
        ProgressBar::new(0)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit}, ETA {{eta}}"
        ))
        .expect("static template")
        .progress_chars("=> "),
    );
    bar.set_message(format!("{points} points"));
    bar
}

/// The summary line of `alpha=auto`: the estimated noise, per tile or for
/// the cloud.
pub(crate) fn plans_summary(planned: &[PlannedSteps]) -> Option<String> {
    if planned.len() > 1 {
        let levels: Vec<f64> = planned.iter().filter_map(|p| p.cloud_level).collect();
        if levels.is_empty() {
            return None;
        }
        let lo = levels.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = levels.iter().copied().fold(0.0, f64::max);
        Some(format!(
            "alpha=auto: {} tiles, estimated noise {:.2}–{:.2} % of a tile's bounding radius, {} patches",
            planned.len(),
            lo * 100.0,
            hi * 100.0,
            planned.iter().map(|p| p.steps.len()).sum::<usize>()
        ))
    } else if let Some((planned, level)) =
        planned.first().and_then(|p| p.cloud_level.map(|l| (p, l)))
    {
        let (lo, hi) = planned.level_range();
        let velocity = planned.steps.first().map_or(0, |s| s.velocity_steps);
        let plural = |n: usize| if n == 1 { "" } else { "s" };
        let velocity = if velocity > 0 {
            format!(
                "{velocity} velocity step{} then ",
                plural(velocity as usize)
            )
        } else {
            String::new()
        };
        let score = format!("{} step{}", planned.iterations, plural(planned.iterations));
        // Quiet clouds keep only part of the network's move (`quiet_gain`).
        let gain = planned.median_gain();
        let kept = if gain < 0.995 {
            format!(", {:.0} % of the move kept (median)", gain * 100.0)
        } else {
            String::new()
        };
        Some(format!(
            "alpha=auto: estimated noise {:.2} % of the bounding radius ({:.2}–{:.2} % over {} patches), median α {:.2}, {velocity}{score}{kept}",
            level * 100.0,
            lo * 100.0,
            hi * 100.0,
            planned.steps.len(),
            planned.median_alpha(),
        ))
    } else {
        None
    }
}
