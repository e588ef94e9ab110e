//! CPU (flex) throughput and peak heap of one score evaluation s(x) for
//! batches of 1, 8 and 32 patches of 1000 points, per preset.
//! `cargo bench -p hybridpf-model --bench forward [-- PRESET ...]`
//! A default filter run takes 4 such steps per patch.

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use hybridpf_model::HybridPfConfig;
use hybridpf_pointcloud::alloc_stats::{CountingAllocator, peak_during};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let presets: Vec<&str> = if args.is_empty() {
        HybridPfConfig::PRESETS.to_vec()
    } else {
        args.iter().map(String::as_str).collect()
    };
    let device = Device::flex();
    println!(
        "{:<6} {:>5} {:>10} {:>12} {:>12} {:>14}",
        "preset", "batch", "median s", "patches/s", "peak MiB", "GMAC/patch"
    );
    for name in presets {
        let config = HybridPfConfig::preset(name).expect("known preset");
        let model = config.init(&device);
        let gmac = config.inference_macs(1000) as f64 / 1e9;
        for batch in [1usize, 8, 32] {
            let x = Tensor::<3>::random([batch, 1000, 3], Distribution::Normal(0.0, 0.05), &device);
            let runs = if batch * (gmac.ceil() as usize) > 64 {
                2
            } else {
                5
            };
            let mut times = Vec::new();
            let mut peak = 0usize;
            for _ in 0..runs {
                let t = Instant::now();
                // `into_data` forces the computation.
                let (_, grew) = peak_during(|| model.score(x.clone()).into_data());
                times.push(t.elapsed().as_secs_f64());
                peak = peak.max(grew);
            }
            times.sort_by(f64::total_cmp);
            let median = times[times.len() / 2];
            println!(
                "{name:<6} {batch:>5} {median:>10.3} {:>12.2} {:>12.0} {gmac:>14.2}",
                batch as f64 / median,
                peak as f64 / (1 << 20) as f64
            );
        }
    }
}
