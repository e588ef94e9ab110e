//! A model on disk: a burnpack record (`NAME.bpk`) and beside it its config and
//! provenance as JSON (`NAME.json`), so the trainer and the server always
//! build the network the record was trained for.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use thiserror::Error;

use crate::config::HybridPfConfig;
use crate::inference::{PAPER_SCHEDULE, ScheduleTable};
use crate::network::HybridPf;

#[derive(Debug, Error)]
pub enum WeightsError {
    #[error("cannot read {path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("model description {path}: {message}")]
    Meta { path: String, message: String },
    #[error("model record does not fit its config: {0}")]
    Record(String),
}

/// What a record is and where it came from.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelMeta {
    pub architecture: String,
    pub config: HybridPfConfig,
    /// Where the weights come from, in words (training run, warm start, licence notes).
    pub provenance: String,
    /// True for a stand-in that is not a trained denoiser.
    #[serde(default)]
    pub placeholder: bool,
    /// The model's tuned `alpha=auto` schedule (the paper's table when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub schedule: Option<ScheduleTable>,
}

impl ModelMeta {
    pub fn new(config: HybridPfConfig, provenance: impl Into<String>, placeholder: bool) -> Self {
        Self {
            architecture: "hybridpf".into(),
            config,
            provenance: provenance.into(),
            placeholder,
            schedule: None,
        }
    }

    /// Steps per patch when the request names none.
    pub fn default_iterations(&self) -> usize {
        self.schedule.as_ref().unwrap_or(&PAPER_SCHEDULE).iterations
    }
}

/// The JSON path beside a record path.
pub fn meta_path(record: &Path) -> PathBuf {
    record.with_extension("json")
}

/// Writes `record` (`.bpk`) and its description (`.json` beside it).
pub fn save(model: &HybridPf, meta: &ModelMeta, record: &Path) -> Result<(), WeightsError> {
    let io = |message: String| WeightsError::Io {
        path: record.to_path_buf(),
        message,
    };
    model
        .clone()
        .save_file(record)
        .map_err(|e| io(e.to_string()))?;
    let json = serde_json::to_string_pretty(meta).expect("meta serialises");
    std::fs::write(meta_path(record), json + "\n").map_err(|e| io(e.to_string()))
}

/// Reads a record and its description from disk onto `device`.
pub fn load(record: &Path, device: &Device) -> Result<(HybridPf, ModelMeta), WeightsError> {
    let meta_file = meta_path(record);
    let json = std::fs::read_to_string(&meta_file).map_err(|e| WeightsError::Io {
        path: meta_file.clone(),
        message: e.to_string(),
    })?;
    let bytes = std::fs::read(record).map_err(|e| WeightsError::Io {
        path: record.to_path_buf(),
        message: e.to_string(),
    })?;
    load_bytes(&bytes, &json, &meta_file.display().to_string(), device)
}

/// Builds the model a description names and loads `record` bytes into it.
pub fn load_bytes(
    record: &[u8],
    meta_json: &str,
    meta_name: &str,
    device: &Device,
) -> Result<(HybridPf, ModelMeta), WeightsError> {
    let meta: ModelMeta = serde_json::from_str(meta_json).map_err(|e| WeightsError::Meta {
        path: meta_name.into(),
        message: e.to_string(),
    })?;
    if meta.architecture != "hybridpf" {
        return Err(WeightsError::Meta {
            path: meta_name.into(),
            message: format!("architecture '{}' is not hybridpf", meta.architecture),
        });
    }
    if let Some(table) = &meta.schedule {
        table.check().map_err(|message| WeightsError::Meta {
            path: meta_name.into(),
            message: format!("schedule: {message}"),
        })?;
    }
    let model = meta.config.init(device);
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(record.to_vec()))
        .map_err(|e| WeightsError::Record(e.to_string()))?;
    let model = model
        .try_load_record(record)
        .map_err(|e| WeightsError::Record(e.to_string()))?;
    Ok((model, meta))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::inference::AlphaRow;

    #[test]
    fn a_description_carries_its_schedule_and_a_bad_one_is_refused() {
        let mut meta = ModelMeta::new(HybridPfConfig::lite(), "test", false);
        assert_eq!(meta.default_iterations(), 4);
        meta.schedule = Some(ScheduleTable {
            iterations: 2,
            bound_sigmas: Some(3.0),
            noise_scale: None,
            low_noise: None,
            quiet_gain: None,
            level_after_step: 0.5,
            alpha: vec![AlphaRow {
                points: 10_000,
                by_noise: vec![(0.01, 0.6), (0.03, 1.1)],
            }],
        });
        assert_eq!(meta.default_iterations(), 2);
        let json = serde_json::to_string(&meta).unwrap();
        assert_eq!(serde_json::from_str::<ModelMeta>(&json).unwrap(), meta);
        // Descriptions written before schedules existed still read.
        let old =
            serde_json::to_string(&ModelMeta::new(HybridPfConfig::lite(), "old", false)).unwrap();
        assert!(!old.contains("schedule"));
        assert_eq!(
            serde_json::from_str::<ModelMeta>(&old).unwrap().schedule,
            None
        );

        meta.schedule = Some(ScheduleTable {
            iterations: 2,
            bound_sigmas: Some(3.0),
            noise_scale: None,
            low_noise: None,
            quiet_gain: None,
            level_after_step: 0.5,
            alpha: vec![AlphaRow {
                points: 10_000,
                by_noise: vec![(0.03, 1.1), (0.01, 0.6)],
            }],
        });
        let json = serde_json::to_string(&meta).unwrap();
        let err = load_bytes(&[], &json, "bad.json", &Device::flex()).unwrap_err();
        assert!(
            matches!(&err, WeightsError::Meta { message, .. } if message.contains("ascending")),
            "{err}"
        );
    }
}
