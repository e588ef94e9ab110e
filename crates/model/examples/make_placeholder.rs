//! Writes the placeholder default model (models/default.bpk + .json) that the
//! server and CLI embed until a trained model is released:
//! the paper preset with the published StraightPCF LongModule imported and a
//! ShortModule whose score head is zero, so filtering returns points unchanged.
//!
//! `cargo run --release -p hybridpf-model --example make_placeholder -- ../shared/data/pretrained/straightpcf-vm/vm.safetensors models/default.bpk`

use burn::module::Param;
use burn::prelude::*;
use hybridpf_model::HybridPfConfig;
use hybridpf_model::import::import_straightpcf_long_module;
use hybridpf_model::weights::{ModelMeta, save};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (vm, out) = match args.as_slice() {
        [_, vm, out] => (vm, out),
        _ => {
            eprintln!("usage: make_placeholder VM_SAFETENSORS OUT.bpk");
            std::process::exit(2);
        }
    };
    let device = Device::flex();
    device.seed(2020);
    let config = HybridPfConfig::paper();
    let model = config.init(&device);
    let mut model = import_straightpcf_long_module(
        model,
        &std::fs::read(vm).expect("read vm.safetensors"),
        &device,
    )
    .expect("import");
    let head = &mut model
        .short_edge_decoder
        .as_mut()
        .expect("paper preset has an EdgeConv decoder")
        .head;
    head.weight = Param::from_tensor(Tensor::zeros(head.weight.dims(), &device));
    head.bias = Some(Param::from_tensor(Tensor::zeros([3], &device)));
    let meta = ModelMeta::new(
        config,
        "PLACEHOLDER, not a trained denoiser: paper preset; LongModule = the published StraightPCF VelocityModule \
         (MIT License, copyright 2024 Dasith de Silva Edirimuni; see models/README.md); ShortModule randomly \
         initialised (seed 2020) with its score head set to zero, so filtering returns every point unchanged.",
        true,
    );
    save(&model, &meta, std::path::Path::new(out)).expect("save");
    println!("wrote {out}");
}
