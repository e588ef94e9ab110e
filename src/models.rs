//! The model the CLI and server run: the embedded default (models/) or a file.

use std::path::Path;

use burn::prelude::*;
use clap::ValueEnum;
use hybridpf_engine::BackendKind;
use hybridpf_model::HybridPf;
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
