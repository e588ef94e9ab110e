//! CPU (flex) throughput and peak heap of one score evaluation s(x) for
//! batches of 1, 8 and 32 patches of 1000 points, per preset.
//! `cargo bench -p hybridpf-model --bench forward [-- PRESET ...]`
//! A default filter run takes 4 such steps per patch.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use hybridpf_model::HybridPfConfig;

struct Counting;
static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let now = CURRENT.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(now, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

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
                let base = CURRENT.load(Ordering::Relaxed);
                PEAK.store(base, Ordering::Relaxed);
                let t = Instant::now();
                let s = model.score(x.clone());
                let _ = s.into_data(); // forces the computation
                times.push(t.elapsed().as_secs_f64());
                peak = peak.max(PEAK.load(Ordering::Relaxed) - base);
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
