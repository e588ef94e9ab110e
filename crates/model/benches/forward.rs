//! CPU (flex) throughput and peak heap of one score evaluation s(x) for
//! batches of 1, 8 and 32 patches of 1000 points, per preset.
//! `cargo bench --workspace --features wgpu --bench forward [-- PRESET ...]`;
//! `PRESET:LONG[/SHORT[/dK]]` makes layers cheaper ([`hybridpf_model::CheapConv`]):
//! LONG and SHORT are E_L's and E_S's third layers as `rRkK` (factored to rank
//! R on K neighbours) or `kK` (K neighbours only), `dK` D_S's graphs; e.g.
//! `lite:r64k16` (the previous default), `lite:r64k16/k16/d16`.
//! (HYBRIDPF_BENCH_BATCHES=1,8,32 by default). A default filter run takes 4
//! such steps per patch. Each row is timed with the fused CPU EdgeConv kernel
//! (the serving path) and with plain tensor ops.

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use hybridpf_model::HybridPfConfig;
use hybridpf_model::cpu::without_fused;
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
        "{:<6} {:>5} {:>10} {:>12} {:>12} {:>14} {:>16}",
        "preset", "batch", "median s", "patches/s", "peak MiB", "GMAC/patch", "tensor-ops s"
    );
    let batches: Vec<usize> = std::env::var("HYBRIDPF_BENCH_BATCHES")
        .unwrap_or_else(|_| "1,8,32".into())
        .split(',')
        .map(|b| b.trim().parse().expect("HYBRIDPF_BENCH_BATCHES: numbers"))
        .collect();
    for name in presets {
        let config = config_named(name);
        let model = config.init(&device);
        let gmac = config.inference_macs(1000) as f64 / 1e9;
        for &batch in &batches {
            let x = Tensor::<3>::random([batch, 1000, 3], Distribution::Normal(0.0, 0.05), &device);
            let runs = if batch * (gmac.ceil() as usize) > 64 {
                2
            } else {
                5
            };
            let mut times = Vec::new();
            let mut plain = Vec::new();
            let mut peak = 0usize;
            for _ in 0..runs {
                let t = Instant::now();
                // `into_data` forces the computation.
                let (_, grew) = peak_during(|| model.score(x.clone()).into_data());
                times.push(t.elapsed().as_secs_f64());
                peak = peak.max(grew);
                let t = Instant::now();
                without_fused(|| model.score(x.clone()).into_data());
                plain.push(t.elapsed().as_secs_f64());
            }
            let median = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let (fused, plain) = (median(&mut times), median(&mut plain));
            println!(
                "{name:<6} {batch:>5} {fused:>10.3} {:>12.2} {:>12.0} {gmac:>14.2} {plain:>16.3}",
                batch as f64 / fused,
                peak as f64 / (1 << 20) as f64
            );
        }
    }
}

/// `PRESET` or `PRESET:rRANKkK`.
fn config_named(name: &str) -> HybridPfConfig {
    let (preset, cheap) = name.split_once(':').unwrap_or((name, ""));
    let config = HybridPfConfig::preset(preset).expect("known preset");
    if cheap.is_empty() {
        return config;
    }
    // LONG[/SHORT[/dK]], each layer `rRANKkK` (factored) or `kK` (neighbours only).
    let layer = |spec: &str| {
        let (rank, k) = spec.split_once('k').expect("rRANKkK or kK");
        let rank = rank.strip_prefix('r').map(|r| r.parse().expect("rank"));
        hybridpf_model::CheapConv::new(rank, k.parse().expect("k"))
    };
    let mut parts = cheap.split('/');
    let mut config = config.with_long_conv3(parts.next().map(layer));
    if let Some(short) = parts.next() {
        config = config.with_short_conv3(Some(layer(short)));
    }
    if let Some(decoder) = parts.next() {
        let k = decoder.strip_prefix('d').expect("dK").parse().expect("k");
        config = config.with_short_decoder_k(Some(k));
    }
    config
}
