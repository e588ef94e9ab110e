//! Engine metrics in Prometheus text format: a few atomics and fixed-bucket
//! histograms, enough for queue depth, batch sizes, durations and outcomes.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// A gauge holding an f64.
#[derive(Default)]
pub struct Gauge(AtomicU64);

impl Gauge {
    pub fn set(&self, v: f64) {
        self.0.store(v.to_bits(), Ordering::Relaxed);
    }

    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
}

/// A cumulative histogram with fixed upper bounds.
pub struct Histogram {
    bounds: Vec<f64>,
    state: Mutex<(Vec<u64>, f64, u64)>, // per-bucket counts, sum, count
}

impl Histogram {
    pub fn new(bounds: &[f64]) -> Self {
        Self {
            bounds: bounds.to_vec(),
            state: Mutex::new((vec![0; bounds.len()], 0.0, 0)),
        }
    }

    pub fn observe(&self, v: f64) {
        let mut st = self.state.lock().expect("histogram lock");
        if let Some(i) = self.bounds.iter().position(|&b| v <= b) {
            st.0[i] += 1;
        }
        st.1 += v;
        st.2 += 1;
    }

    /// (count, sum) so far.
    pub fn totals(&self) -> (u64, f64) {
        let st = self.state.lock().expect("histogram lock");
        (st.2, st.1)
    }

    fn render(&self, name: &str, help: &str, out: &mut String) {
        let st = self.state.lock().expect("histogram lock");
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cumulative = 0;
        for (b, c) in self.bounds.iter().zip(&st.0) {
            cumulative += c;
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cumulative}");
        }
        let _ = writeln!(
            out,
            "{name}_bucket{{le=\"+Inf\"}} {}\n{name}_sum {}\n{name}_count {}",
            st.2, st.1, st.2
        );
    }
}

const SECONDS: [f64; 12] = [
    0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

pub struct EngineMetrics {
    pub queue_depth_patches: Gauge,
    pub batch_size_patches: Histogram,
    pub queue_seconds: Histogram,
    pub inference_seconds: Histogram,
    pub stitch_seconds: Histogram,
    requests: Mutex<BTreeMap<(String, String), u64>>,
}

impl Default for EngineMetrics {
    fn default() -> Self {
        Self {
            queue_depth_patches: Gauge::default(),
            batch_size_patches: Histogram::new(&[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0]),
            queue_seconds: Histogram::new(&SECONDS),
            inference_seconds: Histogram::new(&SECONDS),
            stitch_seconds: Histogram::new(&SECONDS),
            requests: Mutex::new(BTreeMap::new()),
        }
    }
}

impl EngineMetrics {
    /// Counts one finished request of `protocol` ("http", "grpc") by outcome ("ok", an error type).
    pub fn record_request(&self, protocol: &str, outcome: &str) {
        *self
            .requests
            .lock()
            .expect("metrics lock")
            .entry((protocol.into(), outcome.into()))
            .or_default() += 1;
    }

    pub fn render(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# HELP hybridpf_queue_depth_patches Patches waiting for the executor.\n# TYPE hybridpf_queue_depth_patches gauge\nhybridpf_queue_depth_patches {}",
            self.queue_depth_patches.get()
        );
        self.batch_size_patches.render(
            "hybridpf_batch_size_patches",
            "Patches per executor batch.",
            &mut out,
        );
        self.queue_seconds.render(
            "hybridpf_queue_seconds",
            "Time from admission to the first batch of a request.",
            &mut out,
        );
        self.inference_seconds.render(
            "hybridpf_inference_seconds",
            "Executor time per batch.",
            &mut out,
        );
        self.stitch_seconds.render(
            "hybridpf_stitch_seconds",
            "Stitching time per request.",
            &mut out,
        );
        let _ = writeln!(
            out,
            "# HELP hybridpf_requests_total Finished requests by protocol and outcome.\n# TYPE hybridpf_requests_total counter"
        );
        for ((protocol, outcome), n) in self.requests.lock().expect("metrics lock").iter() {
            let _ = writeln!(
                out,
                "hybridpf_requests_total{{protocol=\"{protocol}\",outcome=\"{outcome}\"}} {n}"
            );
        }
        out
    }
}
