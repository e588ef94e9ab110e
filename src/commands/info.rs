use std::path::PathBuf;

use clap::Args;
use hybridpf_model::HybridPfConfig;
use hybridpf_model::weights::ModelMeta;

use crate::files::CliError;
use crate::models::Backend;

#[derive(Args)]
pub struct InfoArgs {
    /// Describe this model file instead of the embedded default.
    #[arg(long, env = "HYBRIDPF_MODEL")]
    pub model: Option<PathBuf>,
    /// Backend the model would run on.
    #[arg(long, env = "HYBRIDPF_BACKEND", value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

fn describe(meta: &ModelMeta) -> serde_json::Value {
    let counts = meta.config.parameter_counts();
    serde_json::json!({
        "architecture": meta.architecture,
        "preset": meta.config.preset,
        "parameters": counts.total,
        "inference_parameters": counts.inference,
        "placeholder": meta.placeholder,
        "provenance": meta.provenance,
        "config": meta.config,
    })
}

/// Which estimator `alpha=auto` takes with this model by default, and the
/// fingerprint of the E_L layers a noise head reads; null where the weights
/// cannot be read.
fn noise_estimator(model: Option<&std::path::Path>) -> serde_json::Value {
    let device = burn::prelude::Device::flex();
    let Ok((model, _)) = crate::models::load(model, &device) else {
        return serde_json::Value::Null;
    };
    let front = hybridpf_model::noise_head::front_fingerprint(&model);
    let patch_size = hybridpf_engine::PatchConfig::default().patch_size;
    match crate::models::denoiser(model, device, None, patch_size) {
        Ok((_, used, note)) => serde_json::json!({ "default": used, "front": front, "note": note }),
        Err(_) => serde_json::Value::Null,
    }
}

pub fn run(args: InfoArgs) -> Result<(), CliError> {
    let meta = match &args.model {
        Some(path) => {
            let json_path = hybridpf_model::weights::meta_path(path);
            let text = std::fs::read_to_string(&json_path).map_err(|source| CliError::Io {
                path: json_path.clone(),
                source,
            })?;
            serde_json::from_str(&text)
                .map_err(|e| CliError::Pipeline(format!("{}: {e}", json_path.display())))?
        }
        None => crate::models::embedded_meta(),
    };
    let mut info = describe(&meta);
    info["source"] = serde_json::json!(
        args.model
            .as_ref()
            .map_or("embedded".to_string(), |p| p.display().to_string())
    );
    info["noise_estimator"] = noise_estimator(args.model.as_deref());
    info["backend"] = serde_json::json!(args.backend.as_str());
    info["backends_in_build"] = serde_json::json!(Backend::in_build());
    info["presets"] = HybridPfConfig::PRESETS
        .iter()
        .map(|name| {
            let c = HybridPfConfig::preset(name)
                .expect("listed preset")
                .parameter_counts();
            (
                name.to_string(),
                serde_json::json!({"parameters": c.total, "inference_parameters": c.inference}),
            )
        })
        .collect::<serde_json::Map<_, _>>()
        .into();
    if args.json {
        println!("{info}");
    } else {
        println!(
            "architecture  {}",
            info["architecture"].as_str().unwrap_or_default()
        );
        println!("preset        {}", meta.config.preset);
        println!(
            "parameters    {} ({} at inference)",
            info["parameters"], info["inference_parameters"]
        );
        println!(
            "source        {}",
            info["source"].as_str().unwrap_or_default()
        );
        println!("placeholder   {}", meta.placeholder);
        println!("provenance    {}", meta.provenance);
        println!("backend       {}", args.backend.as_str());
        println!(
            "noise levels  {}",
            match &info["noise_estimator"] {
                serde_json::Value::Object(o) => format!(
                    "{} (E_L front {})",
                    o["default"].as_str().unwrap_or_default(),
                    o["front"].as_str().unwrap_or_default()
                ),
                _ => "unknown (the weights could not be read)".into(),
            }
        );
        for name in HybridPfConfig::PRESETS {
            let c = HybridPfConfig::preset(name)
                .expect("listed preset")
                .parameter_counts();
            println!(
                "preset {name:<6} {} parameters, {} at inference",
                c.total, c.inference
            );
        }
    }
    Ok(())
}
