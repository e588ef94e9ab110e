//! A training run on disk, so training resumes across sessions:
//!
//! ```text
//! RUN/run.json              what the run trains (fixed at its start; --lr on
//!                           resume appends a learning-rate change)
//! RUN/log.jsonl             one JSON object per logged step and validation
//! RUN/step-000123/          model.bpk + model.json, optimizer.bpk, state.json
//! RUN/latest                name of the newest complete checkpoint (written last)
//! RUN/best/                 the checkpoint with the lowest validation CD
//! ```
//!
//! A checkpoint is written into a fresh folder and only then named in
//! `latest` (atomically, by rename), so a run killed mid-write resumes from
//! the previous one.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use hybridpf_model::weights::{self, ModelMeta};
use hybridpf_model::{HybridPf, HybridPfConfig};

use thiserror::Error;

use crate::step::{Assignment, ShortLoss};

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{0}")]
    Weights(#[from] weights::WeightsError),
    #[error("{path}: {message}")]
    Json { path: PathBuf, message: String },
    #[error("run {0} has no checkpoint to resume from")]
    NothingToResume(PathBuf),
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> CheckpointError + '_ {
    move |e| CheckpointError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// What a run trains; fixed when it starts and checked on resume.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunConfig {
    pub model: HybridPfConfig,
    pub batch: usize,
    pub patch_size: usize,
    pub lr: f64,
    pub loss: ShortLoss,
    pub lambda: f32,
    /// False: the LongModule is frozen and L_L is not computed.
    pub train_long: bool,
    /// Where the LongModule was warm-started from, if anywhere.
    pub init_long: Option<String>,
    pub seed: u64,
    /// The training patches' noise (runs from before the option: σ_H).
    #[serde(default)]
    pub noise: crate::data::NoiseLevels,
    /// Procedural shapes trained on beside the meshes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub procedural: Option<crate::data::ProceduralShapes>,
    /// How the EMD loss matches (runs from before the option: exact).
    #[serde(default = "Assignment::before_the_choice")]
    pub assignment: Assignment,
    pub train_meshes: Vec<String>,
    pub validation_meshes: Vec<String>,
    /// A distillation's teacher (`--teacher`): E_L's first two layers and
    /// D_L are frozen, its cheaper third layer learns the teacher's features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distill: Option<Distill>,
    /// Learning-rate changes made on resume (`--lr`), in step order; `lr`
    /// holds until the first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lr_changes: Vec<LrChange>,
    /// The run this one was forked from (`--fork`): its weights at its
    /// newest checkpoint, its teacher and its data stream from that step on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fork: Option<Fork>,
}

/// Where a forked run started.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fork {
    /// The source run's folder.
    pub run: String,
    /// The source's step the fork starts at (its own first step is the next).
    pub step: u64,
    /// What the fork changed in the source's network.
    pub change: String,
}

/// Where a distilled run's teacher comes from and how much its loss weighs.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Distill {
    /// Where the teacher's model record came from (`.bpk` with its `.json`;
    /// the run trains from its own copy, [`Run::teacher_path`]).
    pub teacher: String,
    /// μ in L_H = λ·L_S + μ·L_distill.
    pub weight: f32,
    /// The loss taken on a random sample of each patch's points from a
    /// step on (`--distill-points`; before it, and without it, on all).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampled: Option<DistillSample>,
}

/// From `from_step` on, the distillation loss is the mean over `points`
/// random points of each patch (the teacher runs at those only).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DistillSample {
    pub from_step: u64,
    pub points: usize,
}

impl DistillSample {
    /// The points per patch of step `step`'s distillation loss (`None`: all).
    pub fn points_at(self, step: u64) -> Option<usize> {
        (self.from_step <= step).then_some(self.points)
    }
}

impl Distill {
    /// The points per patch of step `step`'s distillation loss (`None`: all).
    pub fn points_at(&self, step: u64) -> Option<usize> {
        self.sampled.and_then(|s| s.points_at(step))
    }

    /// Samples `points` per patch from `step` on. A run samples from one
    /// step at one size: a later change is refused, except where the
    /// recorded one was never reached (a resume from an earlier checkpoint).
    pub fn sample_from(&mut self, step: u64, points: usize) -> Result<(), String> {
        match self.sampled {
            Some(s) if s.points == points && s.from_step <= step => Ok(()),
            Some(s) if s.from_step <= step => Err(format!(
                "the run samples {} points per patch for its distillation from step {}; \
                 it takes no other size",
                s.points, s.from_step
            )),
            _ => {
                self.sampled = Some(DistillSample {
                    from_step: step,
                    points,
                });
                Ok(())
            }
        }
    }
}

/// From `from_step` on, Adam runs at `lr`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LrChange {
    pub from_step: u64,
    pub lr: f64,
}

impl RunConfig {
    /// The learning rate of optimisation step `step` (0-based).
    pub fn lr_at(&self, step: u64) -> f64 {
        self.lr_changes
            .iter()
            .rev()
            .find(|c| c.from_step <= step)
            .map_or(self.lr, |c| c.lr)
    }

    /// "lr 0.001" or "lr 0.001, 0.0001 from step 598".
    pub fn lr_description(&self) -> String {
        let mut text = format!("lr {}", self.lr);
        for c in &self.lr_changes {
            text += &format!(", {} from step {}", c.lr, c.from_step);
        }
        text
    }

    /// Makes `lr` the rate from `step` on; a change at the same step replaces
    /// the earlier one, later ones are dropped (they were never reached).
    pub fn change_lr(&mut self, step: u64, lr: f64) {
        self.lr_changes.retain(|c| c.from_step < step);
        if self.lr_at(step) != lr {
            self.lr_changes.push(LrChange {
                from_step: step,
                lr,
            });
        }
    }
}

/// Progress carried across checkpoints.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunState {
    /// Optimisation steps done.
    pub step: u64,
    /// Wall seconds spent training (all sessions).
    pub train_seconds: f64,
    /// Lowest mean validation CD ×10⁴ so far, and its step.
    pub best_cd: Option<(f64, u64)>,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let text = serde_json::to_string_pretty(value).expect("serialisable") + "\n";
    std::fs::write(path, text).map_err(io(path))
}

pub struct Run {
    pub dir: PathBuf,
}

impl Run {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    pub fn config_path(&self) -> PathBuf {
        self.dir.join("run.json")
    }

    /// A distilled run's own copy of its teacher (`RUN/teacher.bpk` and
    /// `.json`), taken when the run starts, so a resume learns from the same
    /// model even if the original file has been replaced since (as the
    /// shipped default is, by its own student).
    pub fn teacher_path(&self) -> PathBuf {
        self.dir.join("teacher.bpk")
    }

    pub fn keep_teacher(&self, teacher: &Path) -> Result<(), CheckpointError> {
        let record = self.teacher_path();
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        std::fs::copy(teacher, &record).map_err(io(teacher))?;
        let meta = weights::meta_path(teacher);
        std::fs::copy(&meta, weights::meta_path(&record)).map_err(io(&meta))?;
        Ok(())
    }

    pub fn exists(&self) -> bool {
        self.config_path().exists()
    }

    pub fn start(&self, config: &RunConfig) -> Result<(), CheckpointError> {
        std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        write_json(&self.config_path(), config)
    }

    pub fn config(&self) -> Result<RunConfig, CheckpointError> {
        read_json(&self.config_path())
    }

    /// Appends one JSON object to the run's log.
    pub fn log(&self, value: &serde_json::Value) -> Result<(), CheckpointError> {
        let path = self.dir.join("log.jsonl");
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io(&path))?;
        writeln!(file, "{value}").map_err(io(&path))
    }

    /// Writes a complete checkpoint and makes it the one to resume from.
    pub fn save(
        &self,
        model: &HybridPf,
        optimizer: &ModuleOptimizer,
        state: &RunState,
        meta: &ModelMeta,
    ) -> Result<PathBuf, CheckpointError> {
        let name = format!("step-{:07}", state.step);
        let folder = self.dir.join(&name);
        write_checkpoint(&folder, model, Some(optimizer), state, meta)?;
        let latest = self.dir.join("latest");
        let tmp = self.dir.join("latest.tmp");
        std::fs::write(&tmp, &name).map_err(io(&tmp))?;
        std::fs::rename(&tmp, &latest).map_err(io(&latest))?;
        // Older checkpoints are intermediate: keep only the newest.
        for entry in std::fs::read_dir(&self.dir)
            .map_err(io(&self.dir))?
            .flatten()
        {
            let file_name = entry.file_name().to_string_lossy().into_owned();
            if file_name.starts_with("step-") && file_name != name {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        Ok(folder)
    }

    /// Copies a model as the run's best (model and state only).
    pub fn save_best(
        &self,
        model: &HybridPf,
        state: &RunState,
        meta: &ModelMeta,
    ) -> Result<PathBuf, CheckpointError> {
        let folder = self.dir.join("best");
        let tmp = self.dir.join("best.tmp");
        let _ = std::fs::remove_dir_all(&tmp);
        write_checkpoint(&tmp, model, None, state, meta)?;
        let _ = std::fs::remove_dir_all(&folder);
        std::fs::rename(&tmp, &folder).map_err(io(&folder))?;
        Ok(folder)
    }

    /// The newest checkpoint folder.
    pub fn latest(&self) -> Result<PathBuf, CheckpointError> {
        let latest = self.dir.join("latest");
        let name = std::fs::read_to_string(&latest)
            .map_err(|_| CheckpointError::NothingToResume(self.dir.clone()))?;
        Ok(self.dir.join(name.trim()))
    }

    /// The newest checkpoint's weights (on `device`) and state, without its
    /// optimizer: where a fork starts.
    pub fn newest_weights(&self, device: &Device) -> Result<(HybridPf, RunState), CheckpointError> {
        let folder = self.latest()?;
        let (model, _) = weights::load(&folder.join("model.bpk"), device)?;
        let state = read_json(&folder.join("state.json"))?;
        Ok((model, state))
    }

    /// Loads the newest checkpoint onto `device` (an autodiff device to train).
    pub fn resume(
        &self,
        optimizer: ModuleOptimizer,
        device: &Device,
    ) -> Result<(HybridPf, ModuleOptimizer, RunState), CheckpointError> {
        let folder = self.latest()?;
        let (model, _) = weights::load(&folder.join("model.bpk"), device)?;
        let opt_path = folder.join("optimizer.bpk");
        let optimizer = optimizer.load(&opt_path).map_err(|e| CheckpointError::Io {
            path: opt_path.clone(),
            message: e.to_string(),
        })?;
        let state = read_json(&folder.join("state.json"))?;
        Ok((model, optimizer, state))
    }
}

fn write_checkpoint(
    folder: &Path,
    model: &HybridPf,
    optimizer: Option<&ModuleOptimizer>,
    state: &RunState,
    meta: &ModelMeta,
) -> Result<(), CheckpointError> {
    let _ = std::fs::remove_dir_all(folder);
    std::fs::create_dir_all(folder).map_err(io(folder))?;
    weights::save(&model.valid(), meta, &folder.join("model.bpk"))?;
    if let Some(optimizer) = optimizer {
        let path = folder.join("optimizer.bpk");
        optimizer.save(&path).map_err(|e| CheckpointError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
    }
    write_json(&folder.join("state.json"), state)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(lr: f64) -> RunConfig {
        RunConfig {
            model: HybridPfConfig::lite(),
            batch: 8,
            patch_size: 1000,
            lr,
            loss: ShortLoss::Emd,
            lambda: 10.0,
            train_long: false,
            init_long: None,
            distill: None,
            seed: 1,
            noise: Default::default(),
            assignment: Assignment::Exact,
            procedural: None,
            train_meshes: vec![],
            validation_meshes: vec![],
            lr_changes: vec![],
            fork: None,
        }
    }

    #[test]
    fn a_distillation_samples_from_one_step_at_one_size() {
        let mut d = Distill {
            teacher: "t.bpk".into(),
            weight: 1.0,
            sampled: None,
        };
        assert_eq!(d.points_at(5000), None);
        d.sample_from(4522, 250).unwrap();
        assert_eq!(d.points_at(4521), None);
        assert_eq!(d.points_at(4522), Some(250));
        // The same again later changes nothing; another size is refused.
        d.sample_from(6000, 250).unwrap();
        assert_eq!(d.sampled.unwrap().from_step, 4522);
        assert!(d.sample_from(6000, 100).is_err());
        // From an earlier checkpoint the unreached record is replaced.
        d.sample_from(4000, 100).unwrap();
        assert_eq!((d.points_at(3999), d.points_at(4000)), (None, Some(100)));
        // A run.json from before the option reads as unsampled.
        let old: Distill = serde_json::from_str(r#"{"teacher":"t.bpk","weight":1.0}"#).unwrap();
        assert_eq!(old.sampled, None);
    }

    #[test]
    fn learning_rate_changes_hold_from_their_step() {
        let mut c = config(1e-3);
        c.change_lr(600, 1e-4);
        c.change_lr(900, 3e-5);
        assert_eq!(c.lr_at(0), 1e-3);
        assert_eq!(c.lr_at(599), 1e-3);
        assert_eq!(c.lr_at(600), 1e-4);
        assert_eq!(c.lr_at(899), 1e-4);
        assert_eq!(c.lr_at(5000), 3e-5);
        assert_eq!(
            c.lr_description(),
            "lr 0.001, 0.0001 from step 600, 0.00003 from step 900"
        );
        // Resuming from an earlier checkpoint drops the changes never reached;
        // naming the rate already in force records nothing.
        c.change_lr(700, 2e-4);
        assert_eq!(c.lr_changes.len(), 2);
        assert_eq!(c.lr_at(950), 2e-4);
        c.change_lr(800, 2e-4);
        assert_eq!(c.lr_changes.len(), 2);
        // The config survives its JSON round trip, old run.json files included.
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<RunConfig>(&json).unwrap(), c);
        let old = serde_json::to_string(&config(1e-4)).unwrap();
        assert!(!old.contains("lr_changes"));
        assert_eq!(
            serde_json::from_str::<RunConfig>(&old).unwrap().lr_at(9),
            1e-4
        );
    }
}
