//! The model the CLI and server run: the embedded default (models/) or a file.

use std::path::Path;

use burn::prelude::*;
use clap::ValueEnum;
use hybridpf_engine::{BackendKind, ModelDenoiser};
use hybridpf_model::HybridPf;
use hybridpf_model::noise_head::NoiseEstimator;
use hybridpf_model::weights::{self, ModelMeta};

use crate::files::CliError;

/// The compute backend a command runs the model on (`--backend`).
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Backend {
    Cpu,
    Wgpu,
}

impl Backend {
    pub fn kind(self) -> BackendKind {
        match self {
            Backend::Cpu => BackendKind::Cpu,
            Backend::Wgpu => BackendKind::Wgpu,
        }
    }

    pub fn as_str(self) -> &'static str {
        self.kind().as_str()
    }

    /// The backends this binary was built with.
    pub fn in_build() -> Vec<&'static str> {
        let mut v = vec!["cpu"];
        if cfg!(feature = "wgpu") {
            v.push("wgpu");
        }
        v
    }
}

/// The default record and its description, compiled into the binary.
pub const DEFAULT_RECORD: &[u8] = include_bytes!("../models/default.bpk");
pub const DEFAULT_META: &str = include_str!("../models/default.json");

/// Loads `path` (a `.bpk` with its `.json` beside it) or the embedded default.
pub fn load(path: Option<&Path>, device: &Device) -> Result<(HybridPf, ModelMeta), CliError> {
    match path {
        Some(p) => weights::load(p, device),
        None => weights::load_bytes(
            DEFAULT_RECORD,
            DEFAULT_META,
            "embedded models/default.json",
            device,
        ),
    }
    .map_err(|e| CliError::Pipeline(e.to_string()))
}

/// The device of `backend` and the model from `path` (or the embedded one) on it.
pub fn load_on(
    backend: Backend,
    path: Option<&Path>,
) -> Result<(HybridPf, ModelMeta, Device), CliError> {
    let device = backend
        .kind()
        .device()
        .map_err(|e| CliError::Usage(e.to_string()))?;
    let (model, meta) = load(path, &device)?;
    Ok((model, meta, device))
}

/// The embedded description alone (no weights loaded).
pub fn embedded_meta() -> ModelMeta {
    serde_json::from_str(DEFAULT_META).expect("the embedded model description is valid JSON")
}

/// The learned noise head, compiled into the binary: `alpha=auto` reads
/// each patch's noise level with it (models/README.md, "The noise estimate").
pub const NOISE_HEAD_RECORD: &[u8] = include_bytes!("../models/noise-head.bpk");
pub const NOISE_HEAD_META: &str = include_str!("../models/noise-head.json");

/// How `alpha=auto` reads each patch's noise level (`--noise-estimator`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseEstimatorChoice {
    /// The embedded learned head, on the model's own E_L layers.
    Learned,
    /// The classical estimator: trimmed local-plane residuals.
    Residual,
}

/// The embedded noise head on `device`.
pub fn noise_head(device: &Device) -> Result<NoiseEstimator, CliError> {
    NoiseEstimator::from_bytes(
        NOISE_HEAD_RECORD,
        NOISE_HEAD_META,
        "embedded models/noise-head",
        device,
    )
    .map_err(CliError::Pipeline)
}

/// `model` as a denoiser for patches of `patch_size` points, reading noise
/// levels as `choice` asks: `None` (the default) takes the embedded head
/// where it reads this model's E_L layers and patches of this size, and the
/// residual estimator where not, with a note saying why; `Learned` insists
/// on the head. Returns the denoiser, the estimator it uses and the note.
pub fn denoiser(
    model: HybridPf,
    device: Device,
    choice: Option<NoiseEstimatorChoice>,
    patch_size: usize,
) -> Result<(ModelDenoiser, NoiseEstimatorChoice, Option<String>), CliError> {
    let plain = ModelDenoiser::new(model, device);
    if choice == Some(NoiseEstimatorChoice::Residual) {
        return Ok((plain, NoiseEstimatorChoice::Residual, None));
    }
    let head = noise_head(&Device::flex())?;
    let learned = match head.meta.patch_points {
        Some(fitted) if fitted != patch_size => Err(format!(
            "the noise head reads patches of {fitted} points, not {patch_size}"
        )),
        _ => hybridpf_engine::LearnedLevels::new(&plain.model, head),
    };
    let why_not = match learned {
        Ok(learned) => {
            let mut denoiser = plain;
            denoiser.noise_head = Some(std::sync::Arc::new(learned));
            return Ok((denoiser, NoiseEstimatorChoice::Learned, None));
        }
        Err(why_not) => why_not,
    };
    if choice == Some(NoiseEstimatorChoice::Learned) {
        return Err(CliError::Usage(format!(
            "--noise-estimator learned: {why_not}"
        )));
    }
    Ok((
        plain,
        NoiseEstimatorChoice::Residual,
        Some(format!(
            "note: alpha=auto reads noise with the residual estimator ({why_not})"
        )),
    ))
}

/// The noise levels `alpha=auto` plans `points` with, read by `choice`
/// with the embedded model (`None`: as the filter reads them, the learned
/// estimate where it can read the patches and the residual one where not):
/// each patch's seed point and level, and the whole cloud's (fractions of
/// the bounding-sphere radius; patches of `patch_size` points at the
/// default coverage).
pub fn planned_levels(
    points: &[[f64; 3]],
    patch_size: usize,
    choice: Option<NoiseEstimatorChoice>,
) -> Result<PlannedLevels, CliError> {
    use hybridpf_engine::{PatchConfig, PatchDenoiser, PatchPlan, StepRule};
    if points.is_empty() || patch_size == 0 {
        return Err(CliError::Usage(
            "no points to estimate the noise of, or a patch size of 0".into(),
        ));
    }
    let device = Device::flex();
    let (model, meta) = load(None, &device)?;
    let (denoiser, mut used, _) = denoiser(model, device, choice, patch_size)?;
    let config = PatchConfig {
        patch_size,
        coverage: hybridpf_engine::DEFAULT_COVERAGE,
    };
    let plan = PatchPlan::new(points, &config);
    let rule = StepRule::Auto {
        table: meta.schedule,
        iterations: None,
    };
    let inputs: Vec<_> = (0..plan.patches.len())
        .map(|p| plan.patch_input(points, p))
        .collect();
    let learned = hybridpf_engine::learned_levels(denoiser.levels().as_deref(), &rule, &inputs);
    if learned.is_none() && used == NoiseEstimatorChoice::Learned {
        if choice == Some(NoiseEstimatorChoice::Learned) {
            return Err(CliError::Usage(format!(
                "the learned estimator cannot read the patches of this cloud ({} points; it reads patches of {} points)",
                points.len(),
                denoiser
                    .noise_head
                    .as_ref()
                    .and_then(|l| l.meta().patch_points)
                    .map_or("more than 32".to_string(), |p| p.to_string())
            )));
        }
        // As the filter does: the residual estimate where the head cannot read.
        used = NoiseEstimatorChoice::Residual;
    }
    let planned = hybridpf_engine::plan_steps_with(points, &plan, &rule, learned.as_deref());
    Ok(PlannedLevels {
        seeds: plan
            .patches
            .iter()
            .map(|p| points[p.seed as usize])
            .collect(),
        levels: planned.levels,
        cloud: planned.cloud_level.unwrap_or(0.0),
        used,
    })
}

/// [`planned_levels`]' answer.
pub struct PlannedLevels {
    /// Each patch's seed point.
    pub seeds: Vec<[f64; 3]>,
    /// Each patch's level.
    pub levels: Vec<f64>,
    /// The whole cloud's level.
    pub cloud: f64,
    /// The estimator that read them.
    pub used: NoiseEstimatorChoice,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_head_reads_the_embedded_model() {
        let device = Device::flex();
        let (model, _) = load(None, &device).unwrap();
        let (denoiser, used, note) = denoiser(model.clone(), device.clone(), None, 1000).unwrap();
        assert_eq!(used, NoiseEstimatorChoice::Learned);
        assert!(note.is_none());
        assert!(denoiser.noise_head.is_some());
        let (denoiser, used, _) =
            denoiser_for(model, &device, Some(NoiseEstimatorChoice::Residual));
        assert_eq!(used, NoiseEstimatorChoice::Residual);
        assert!(denoiser.noise_head.is_none());
    }

    #[test]
    fn another_patch_size_falls_back_to_the_residual_estimator_or_is_refused() {
        let device = Device::flex();
        let (model, _) = load(None, &device).unwrap();
        let (denoiser, used, note) =
            super::denoiser(model.clone(), device.clone(), None, 500).unwrap();
        assert_eq!(used, NoiseEstimatorChoice::Residual);
        assert!(denoiser.noise_head.is_none());
        assert!(note.unwrap().contains("patches of 1000 points, not 500"));
        let learned = Some(NoiseEstimatorChoice::Learned);
        assert!(super::denoiser(model, device, learned, 500).is_err());
    }

    #[test]
    fn another_front_falls_back_to_the_residual_estimator_or_is_refused() {
        let device = Device::flex();
        let (_, meta) = load(None, &device).unwrap();
        // The embedded architecture with fresh weights: the head's widths
        // fit, its fingerprint does not.
        let fresh = meta.config.init(&device);
        let (denoiser, used, note) = denoiser_for(fresh.clone(), &device, None);
        assert_eq!(used, NoiseEstimatorChoice::Residual);
        assert!(denoiser.noise_head.is_none());
        assert!(note.unwrap().contains("other E_L weights"));
        let refused = super::denoiser(fresh, device, Some(NoiseEstimatorChoice::Learned), 1000);
        assert!(matches!(refused, Err(CliError::Usage(m)) if m.contains("other E_L weights")));
    }

    #[test]
    fn both_estimators_read_a_noisy_plane() {
        // A square of 3,000 points with Gaussian noise of σ = 0.5 % of its
        // bounding radius on every coordinate: both read about that.
        let mut state = 7u64;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let sigma = 0.005 * 2f64.sqrt();
        let points: Vec<[f64; 3]> = (0..3000)
            .map(|_| {
                let mut gauss = || {
                    let (u, v) = (uniform().max(1e-12), uniform());
                    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
                };
                let (x, y) = (gauss(), gauss());
                let z = gauss();
                [
                    uniform() * 2.0 - 1.0 + sigma * x,
                    uniform() * 2.0 - 1.0 + sigma * y,
                    sigma * z,
                ]
            })
            .collect();
        for choice in [
            NoiseEstimatorChoice::Learned,
            NoiseEstimatorChoice::Residual,
        ] {
            let read = planned_levels(&points, 1000, Some(choice)).unwrap();
            assert_eq!(read.used, choice);
            assert_eq!(read.seeds.len(), read.levels.len());
            assert!(!read.levels.is_empty());
            assert!(
                (0.0025..0.01).contains(&read.cloud),
                "{choice:?}: {}",
                read.cloud
            );
        }
        let learned = Some(NoiseEstimatorChoice::Learned);
        assert!(planned_levels(&points[..20], 1000, learned).is_err());
        assert!(planned_levels(&[], 1000, None).is_err());
        // Patches of another size than the head was fitted on (1000): an
        // error when the learned estimate is asked for, else the residual.
        assert!(planned_levels(&points[..800], 1000, learned).is_err());
        assert!(planned_levels(&points, 500, learned).is_err());
        let small = planned_levels(&points[..800], 1000, None).unwrap();
        assert_eq!(small.used, NoiseEstimatorChoice::Residual);
    }

    fn denoiser_for(
        model: HybridPf,
        device: &Device,
        choice: Option<NoiseEstimatorChoice>,
    ) -> (ModelDenoiser, NoiseEstimatorChoice, Option<String>) {
        super::denoiser(model, device.clone(), choice, 1000).unwrap()
    }
}
