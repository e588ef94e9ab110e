//! Admission by predicted wait. A request is admitted only if the work already
//! admitted plus its own, at the executor's measured rate, finishes within its
//! deadline (and the server's longest queue time); otherwise it is refused at
//! once, before its cloud is planned, with the wait after which it would fit.
//! The cost of a request is known from its point count alone: patches (from
//! the coverage) × steps.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::patching::PatchConfig;

/// Weight of the newest batch in the measured rate.
const RATE_SMOOTHING: f64 = 0.2;
/// A plan adds patches for the points no seed patch covers: 15 seeds became
/// 21 patches for a 10K-point pig, 75 became 107 at 50K (1.4×); the
/// prediction counts them in.
const UNCOVERED_MARGIN: f64 = 1.45;

/// Admitted work and the executor's rate, shared by the requests and the executor.
#[derive(Debug, Default)]
pub struct WorkLedger {
    /// Patch-steps admitted and not yet answered.
    queued: AtomicU64,
    /// Seconds per patch-step (f64 bits; 0 until the first batch was timed).
    rate_bits: AtomicU64,
}

/// Why a request does not fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refusal {
    /// When the request would finish if admitted now, seconds from now.
    pub predicted_s: f64,
    /// The wait it may have (deadline or longest queue time), seconds.
    pub allowed_s: f64,
    /// After this many seconds of draining the request would fit.
    pub retry_after_s: u64,
}

impl WorkLedger {
    /// Folds one executed batch into the rate.
    pub fn observe_batch(&self, patches: usize, iterations: usize, seconds: f64) {
        let work = (patches * iterations.max(1)) as f64;
        if work == 0.0 || !(seconds.is_finite() && seconds >= 0.0) {
            return;
        }
        let sample = seconds / work;
        let _ = self
            .rate_bits
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |bits| {
                let old = f64::from_bits(bits);
                let new = if old > 0.0 {
                    old + RATE_SMOOTHING * (sample - old)
                } else {
                    sample
                };
                Some(new.to_bits())
            });
    }

    /// Seconds per patch-step, once measured.
    pub fn seconds_per_patch_step(&self) -> Option<f64> {
        let r = f64::from_bits(self.rate_bits.load(Ordering::Relaxed));
        (r > 0.0).then_some(r)
    }

    /// Patch-steps admitted and not yet answered.
    pub fn queued_patch_steps(&self) -> u64 {
        self.queued.load(Ordering::Relaxed)
    }

    /// Predicted seconds until all admitted work is done.
    pub fn predicted_drain_s(&self) -> f64 {
        self.seconds_per_patch_step()
            .map_or(0.0, |r| r * self.queued_patch_steps() as f64)
    }

    /// Admits `cost` patch-steps if they finish within `allowed` at the
    /// measured rate. An idle server admits anything (the rate may be
    /// pessimistic and the deadline still bounds the request); so does one
    /// whose rate is not measured yet.
    pub fn reserve(self: &Arc<Self>, cost: u64, allowed: Duration) -> Result<Reservation, Refusal> {
        let rate = self.seconds_per_patch_step();
        let allowed_s = allowed.as_secs_f64();
        let mut refusal = None;
        let admitted = self
            .queued
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |queued| {
                if let Some(rate) = rate {
                    let predicted_s = rate * (queued + cost) as f64;
                    if queued > 0 && predicted_s > allowed_s {
                        refusal = Some(Refusal {
                            predicted_s,
                            allowed_s,
                            retry_after_s: (predicted_s - allowed_s).ceil().clamp(1.0, 3600.0)
                                as u64,
                        });
                        return None;
                    }
                }
                Some(queued + cost)
            });
        match admitted {
            Ok(_) => Ok(Reservation {
                ledger: self.clone(),
                cost,
            }),
            Err(_) => Err(refusal.expect("set when the update is refused")),
        }
    }
}

/// Admitted work; released when the request is answered (or dropped).
#[derive(Debug)]
pub struct Reservation {
    ledger: Arc<WorkLedger>,
    cost: u64,
}

impl Drop for Reservation {
    fn drop(&mut self) {
        self.ledger.queued.fetch_sub(self.cost, Ordering::SeqCst);
    }
}

/// Patches a cloud of `points` will be cut into (an estimate before planning:
/// the seed patches of the coverage, plus a margin for the uncovered).
pub fn estimated_patches(points: usize, config: &PatchConfig) -> usize {
    if points == 0 {
        return 0;
    }
    let (_, seeds) = config.seeds(points);
    ((seeds as f64 * UNCOVERED_MARGIN).ceil() as usize).min(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ledger(rate: f64) -> Arc<WorkLedger> {
        let l = Arc::new(WorkLedger::default());
        l.observe_batch(1, 1, rate);
        l
    }

    #[test]
    fn idle_admits_and_full_refuses_with_the_wait_to_fit() {
        let l = ledger(0.1);
        // Idle: admitted even beyond the allowed wait.
        let big = l.reserve(1000, Duration::from_secs(10)).unwrap();
        assert_eq!(l.queued_patch_steps(), 1000);
        // 1000 queued (100 s) + 50 more (5 s) against 60 s: 45 s too many.
        let r = l.reserve(50, Duration::from_secs(60)).unwrap_err();
        assert_eq!(r.retry_after_s, 45);
        assert!((r.predicted_s - 105.0).abs() < 1e-9);
        assert_eq!(l.queued_patch_steps(), 1000, "a refusal adds nothing");
        drop(big);
        assert_eq!(l.queued_patch_steps(), 0);
        let a = l.reserve(50, Duration::from_secs(60)).unwrap();
        let b = l.reserve(500, Duration::from_secs(60)).unwrap();
        assert_eq!(l.queued_patch_steps(), 550);
        drop((a, b));
        assert_eq!(l.queued_patch_steps(), 0);
    }

    #[test]
    fn unmeasured_rate_admits_and_rate_is_smoothed() {
        let l = Arc::new(WorkLedger::default());
        assert!(l.seconds_per_patch_step().is_none());
        let _a = l.reserve(10, Duration::ZERO).unwrap();
        let _b = l.reserve(10, Duration::ZERO).unwrap();
        l.observe_batch(10, 2, 2.0); // 0.1 s per patch-step
        assert_eq!(l.seconds_per_patch_step(), Some(0.1));
        l.observe_batch(10, 1, 2.0); // 0.2
        assert!((l.seconds_per_patch_step().unwrap() - 0.12).abs() < 1e-12);
        l.observe_batch(0, 1, 1.0);
        l.observe_batch(1, 1, f64::NAN);
        assert!((l.seconds_per_patch_step().unwrap() - 0.12).abs() < 1e-12);
        assert!((l.predicted_drain_s() - 2.4).abs() < 1e-9);
    }

    #[test]
    fn patch_estimate_follows_the_plan() {
        let c = PatchConfig {
            patch_size: 1000,
            coverage: 1.5,
        };
        assert_eq!(estimated_patches(0, &c), 0);
        assert_eq!(estimated_patches(10, &c), 2); // one seed patch of all 10 points, plus margin
        assert_eq!(estimated_patches(10_000, &c), 22);
        assert_eq!(estimated_patches(50_000, &c), 109);
    }
}
