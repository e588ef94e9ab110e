//! The batching queue: shared batches across requests, admission by cost,
//! cancelled and expired requests dropped, draining on close.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hybridpf_engine::metrics::EngineMetrics;
use hybridpf_engine::{
    DenoiseError, Engine, EngineError, PatchConfig, PatchDenoiser, QueueConfig, StepRule,
};
use hybridpf_model::{PatchStep, StepSchedule};

/// Shrinks patches towards their seed, slowly, recording every batch size.
struct Recorder {
    delay: Duration,
    batches: Arc<Mutex<Vec<usize>>>,
    patches_run: Arc<AtomicUsize>,
}

impl PatchDenoiser for Recorder {
    fn levels(&self) -> Option<std::sync::Arc<dyn hybridpf_engine::PatchLevels>> {
        None
    }

    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        _iterations: usize,
        steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        std::thread::sleep(self.delay);
        self.batches.lock().unwrap().push(patches.len());
        self.patches_run.fetch_add(patches.len(), Ordering::SeqCst);
        // Each patch shrinks by its own step's α.
        Ok(patches
            .iter()
            .zip(steps)
            .map(|(p, s)| {
                let f = 1.0 - 0.1 * s.alpha;
                p.iter().map(|q| q.map(|v| v * f)).collect()
            })
            .collect())
    }
}

fn cloud(n: usize, seed: usize) -> Arc<Vec<[f64; 3]>> {
    Arc::new(
        (0..n)
            .map(|i| {
                let t = (i + seed * 7919) as f64;
                [t.sin(), (t * 0.37).cos(), (t * 0.11).sin() * 0.1]
            })
            .collect(),
    )
}

struct Setup {
    engine: Engine,
    batches: Arc<Mutex<Vec<usize>>>,
    patches_run: Arc<AtomicUsize>,
}

fn start(delay_ms: u64, capacity: usize, max_batch: usize) -> Setup {
    start_with(delay_ms, capacity, max_batch, None)
}

fn start_with(
    delay_ms: u64,
    capacity: usize,
    max_batch: usize,
    max_queue_time: Option<Duration>,
) -> Setup {
    let batches = Arc::new(Mutex::new(Vec::new()));
    let patches_run = Arc::new(AtomicUsize::new(0));
    let denoiser = Recorder {
        delay: Duration::from_millis(delay_ms),
        batches: batches.clone(),
        patches_run: patches_run.clone(),
    };
    let config = QueueConfig {
        max_batch_patches: max_batch,
        max_wait: Duration::ZERO,
        capacity_patches: capacity,
        max_queue_time,
        patch: PatchConfig {
            patch_size: 50,
            coverage: 2.0,
        },
    };
    Setup {
        engine: Engine::start(
            Box::new(denoiser),
            config,
            Arc::new(EngineMetrics::default()),
        ),
        batches,
        patches_run,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_share_batches_and_get_their_own_results() {
    let s = start(30, 10_000, 64);
    // Requests with different α share batches; each patch keeps its own.
    let alpha = |i: usize| 1.0 + i as f32;
    let clouds: Vec<_> = (0..6).map(|i| cloud(500, i)).collect();
    let tasks: Vec<_> = clouds
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let (e, c) = (s.engine.clone(), c.clone());
            let rule = StepRule::Fixed(StepSchedule {
                alpha: alpha(i),
                iterations: 1,
            });
            tokio::spawn(async move { e.filter(c, rule, None).await })
        })
        .collect();
    let config = PatchConfig {
        patch_size: 50,
        coverage: 2.0,
    };
    for (i, (task, c)) in tasks.into_iter().zip(&clouds).enumerate() {
        let (out, timings) = task.await.unwrap().unwrap();
        assert_eq!(out.len(), c.len());
        assert!(timings.total >= timings.inference);
        // Each point moved towards its owner patch's seed by its request's
        // 0.1·α, never swapped with another request's.
        let plan = hybridpf_engine::PatchPlan::new(c, &config);
        let f = 0.1 * alpha(i) as f64;
        for (j, (got, p)) in out.iter().zip(c.iter()).enumerate() {
            let seed = c[plan.patches[plan.owner(j).patch as usize].seed as usize];
            let want = [0, 1, 2].map(|a| p[a] + f * (seed[a] - p[a]));
            assert!((0..3).all(|a| (got[a] - want[a]).abs() < 1e-5), "{i} {j}");
        }
    }
    let batches = s.batches.lock().unwrap().clone();
    let planned: Vec<usize> = clouds
        .iter()
        .map(|c| hybridpf_engine::PatchPlan::new(c, &config).patches.len())
        .collect();
    assert_eq!(batches.iter().sum::<usize>(), planned.iter().sum::<usize>());
    let patches_per_request = *planned.iter().max().unwrap();
    assert!(
        batches.iter().any(|&b| b > patches_per_request),
        "no batch mixed requests: {batches:?}"
    );
    assert!(
        s.engine
            .metrics
            .render()
            .contains("hybridpf_batch_size_patches_count")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn admission_fails_fast_when_full_and_refuses_oversize_clouds() {
    let s = start(200, 30, 8);
    let schedule = StepRule::Fixed(StepSchedule::default());
    let first = {
        let e = s.engine.clone();
        {
            let rule = schedule.clone();
            tokio::spawn(async move { e.filter(cloud(500, 1), rule, None).await })
        }
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    // The first request's reservation was settled to its plan's count.
    let config = PatchConfig {
        patch_size: 50,
        coverage: 2.0,
    };
    let planned = hybridpf_engine::PatchPlan::new(&cloud(500, 1), &config)
        .patches
        .len();
    assert_eq!(s.engine.patches_in_flight(), planned);
    let t = Instant::now();
    let second = s.engine.filter(cloud(500, 2), schedule.clone(), None).await;
    // Refused on the estimate, before its plan was made.
    let estimate = hybridpf_engine::admission::estimated_patches(500, &config);
    assert!(
        matches!(second, Err(EngineError::QueueFull { needed, capacity: 30, .. }) if needed == estimate),
        "{second:?}"
    );
    assert!(
        t.elapsed() < Duration::from_millis(150),
        "admission must not wait"
    );
    let huge = s.engine.filter(cloud(5000, 3), schedule, None).await;
    assert!(
        matches!(
            huge,
            Err(EngineError::TooLarge { needed, capacity: 30 }) if needed >= 200
        ),
        "{huge:?}"
    );
    assert!(first.await.unwrap().is_ok());
    assert_eq!(s.engine.patches_in_flight(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_request_frees_its_patches_and_is_not_computed() {
    let s = start(100, 1000, 4);
    let schedule = StepRule::Fixed(StepSchedule::default());
    let e = s.engine.clone();
    let task = {
        let rule = schedule.clone();
        tokio::spawn(async move { e.filter(cloud(1000, 1), rule, None).await })
    };
    tokio::time::sleep(Duration::from_millis(150)).await;
    task.abort();
    let _ = task.await;
    // Give the executor time to finish its current batch and see the queue is dead.
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(s.engine.patches_in_flight(), 0);
    let run = s.patches_run.load(Ordering::SeqCst);
    assert!(
        run < 40,
        "{run} of 40 patches computed after the client left"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expired_requests_fail_with_deadline_exceeded() {
    let s = start(100, 1000, 2);
    let schedule = StepRule::Fixed(StepSchedule::default());
    let deadline = Instant::now() + Duration::from_millis(150);
    let r = s
        .engine
        .filter(cloud(1000, 1), schedule, Some(deadline))
        .await;
    assert_eq!(r.unwrap_err(), EngineError::DeadlineExceeded);
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(s.engine.patches_in_flight(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_deadline_also_bounds_a_batch_already_running() {
    // One batch holds every patch and takes 1.5 s; the deadline is 150 ms.
    let s = start(1500, 1000, 64);
    let deadline = Instant::now() + Duration::from_millis(150);
    let r = s
        .engine
        .filter(
            cloud(1000, 1),
            StepRule::Fixed(StepSchedule::default()),
            Some(deadline),
        )
        .await;
    assert_eq!(r.unwrap_err(), EngineError::DeadlineExceeded);
    assert!(Instant::now() < deadline + Duration::from_millis(1000));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closing_stops_admission_and_drains_accepted_work() {
    let s = start(50, 1000, 8);
    let schedule = StepRule::Fixed(StepSchedule::default());
    let e = s.engine.clone();
    let accepted = {
        let rule = schedule.clone();
        tokio::spawn(async move { e.filter(cloud(500, 1), rule, None).await })
    };
    tokio::time::sleep(Duration::from_millis(60)).await;
    s.engine.close();
    let late = s.engine.filter(cloud(500, 2), schedule.clone(), None).await;
    assert_eq!(late.unwrap_err(), EngineError::ShuttingDown);
    assert!(s.engine.drained(Duration::from_secs(10)).await);
    assert_eq!(accepted.await.unwrap().unwrap().0.len(), 500);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn admission_refuses_at_once_what_cannot_finish_in_time() {
    // 100 ms per batch of up to 4 patches; requests may wait 1 s.
    let s = start_with(100, 100_000, 4, Some(Duration::from_secs(1)));
    let rule = StepRule::Fixed(StepSchedule {
        alpha: 0.5,
        iterations: 1,
    });
    // Measures the rate: 500 points are 20 patches, 5 batches.
    s.engine
        .filter(cloud(500, 1), rule.clone(), None)
        .await
        .unwrap();
    let rate = s.engine.ledger().seconds_per_patch_step().unwrap();
    assert!((0.02..0.06).contains(&rate), "{rate} s per patch-step");
    // About 2 s of work: admitted, since nothing else is queued.
    let e = s.engine.clone();
    let big = {
        let rule = rule.clone();
        tokio::spawn(async move { e.filter(cloud(2000, 2), rule, None).await })
    };
    tokio::time::sleep(Duration::from_millis(50)).await;
    let t = Instant::now();
    let refused = s.engine.filter(cloud(500, 3), rule.clone(), None).await;
    assert!(
        t.elapsed() < Duration::from_millis(50),
        "refusal took {:?}",
        t.elapsed()
    );
    match refused {
        Err(EngineError::Busy {
            predicted_s,
            allowed_s,
            retry_after_s,
        }) => {
            assert!(predicted_s > allowed_s, "{predicted_s} vs {allowed_s}");
            assert_eq!(allowed_s, 1.0);
            assert!((1..=5).contains(&retry_after_s), "{retry_after_s}");
        }
        other => panic!("expected Busy, got {other:?}"),
    }
    // A tight deadline is the limit too.
    let tight = s
        .engine
        .filter(
            cloud(500, 4),
            rule.clone(),
            Some(Instant::now() + Duration::from_millis(300)),
        )
        .await;
    assert!(matches!(tight, Err(EngineError::Busy { .. })), "{tight:?}");
    big.await.unwrap().unwrap();
    assert_eq!(s.engine.ledger().queued_patch_steps(), 0);
    // Drained: it fits again.
    s.engine.filter(cloud(500, 3), rule, None).await.unwrap();
    assert_eq!(s.engine.ledger().queued_patch_steps(), 0);
}
