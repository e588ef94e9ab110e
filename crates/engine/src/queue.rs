//! The batching queue and the executor thread (the text-embeddings-inference
//! shape): requests become patches in one bounded queue owned by one task; a
//! thread that owns the model and its device takes the next batch as soon as it
//! is free, so patches of different requests share a batch; results go back
//! per request. Admission is by cost: one semaphore counted in patches.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hybridpf_model::PatchStep;
use thiserror::Error;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc, oneshot};

use crate::admission::{WorkLedger, estimated_patches};
use crate::metrics::EngineMetrics;
use crate::patching::{PatchConfig, PatchPlan};
use crate::pipeline::{PatchDenoiser, PatchLevels, StepRule, learned_levels, plan_steps_with};

#[derive(Clone, Copy, Debug)]
pub struct QueueConfig {
    /// Most patches in one executor batch.
    pub max_batch_patches: usize,
    /// How long the executor may wait to fill a batch (0: take what is there).
    pub max_wait: Duration,
    /// Patches admitted at once, queued or running, over all requests.
    pub capacity_patches: usize,
    /// Longest predicted wait a request is admitted with (its own deadline
    /// bounds it too); `None`: the deadline alone.
    pub max_queue_time: Option<Duration>,
    pub patch: PatchConfig,
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum EngineError {
    #[error(
        "the queue is full ({needed} patches needed, {free} of {capacity} free); retry in {retry_after_s} s"
    )]
    QueueFull {
        needed: usize,
        free: usize,
        capacity: usize,
        /// The predicted time for the admitted work to drain.
        retry_after_s: u64,
    },
    #[error("the cloud needs {needed} patches, more than the server's capacity of {capacity}")]
    TooLarge { needed: usize, capacity: usize },
    #[error(
        "the server is busy: this cloud would be done in {predicted_s:.0} s, over the {allowed_s:.0} s it may wait; retry in {retry_after_s} s"
    )]
    Busy {
        predicted_s: f64,
        allowed_s: f64,
        retry_after_s: u64,
    },
    #[error("the deadline passed before the cloud was filtered")]
    DeadlineExceeded,
    #[error("the server is shutting down")]
    ShuttingDown,
    #[error("the executor failed: {0}")]
    Executor(String),
    #[error("the cloud is empty")]
    Empty,
}

/// Timings of one request, seconds, and the noise level it was stepped for.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    pub queue: f64,
    pub inference: f64,
    pub total: f64,
    /// The cloud's estimated noise level (fraction of its bounding-sphere
    /// radius) where the schedule came from the estimate; `None` for a fixed α.
    pub noise_level: Option<f64>,
}

struct Job {
    patches: Arc<Vec<Vec<[f32; 3]>>>,
    iterations: usize,
    /// One per patch.
    steps: Vec<PatchStep>,
    deadline: Option<Instant>,
    enqueued: Instant,
    state: Mutex<JobState>,
    abandoned: AtomicBool,
}

struct JobState {
    outputs: Vec<Option<Vec<[f32; 3]>>>,
    remaining: usize,
    first_started: Option<Instant>,
    inference: f64,
    reply: Option<oneshot::Sender<Result<(Vec<Vec<[f32; 3]>>, Timings), EngineError>>>,
}

impl Job {
    fn finish(&self, result: Result<(), EngineError>) {
        let mut st = self.state.lock().expect("job state lock");
        let Some(reply) = st.reply.take() else { return };
        let msg = result.map(|()| {
            let outputs = st
                .outputs
                .iter_mut()
                .map(|o| o.take().expect("every patch done"))
                .collect();
            let queue = st
                .first_started
                .map_or(0.0, |t| (t - self.enqueued).as_secs_f64());
            (
                outputs,
                Timings {
                    queue,
                    inference: st.inference,
                    total: 0.0,
                    noise_level: None,
                },
            )
        });
        let _ = reply.send(msg);
    }

    fn is_gone(&self) -> bool {
        self.abandoned.load(Ordering::Relaxed)
            || self
                .state
                .lock()
                .map(|s| s.reply.as_ref().is_none_or(|r| r.is_closed()))
                .unwrap_or(true)
    }
}

/// One patch waiting in the queue.
struct Entry {
    job: Arc<Job>,
    patch: usize,
}

enum Command {
    Push(Arc<Job>),
    /// The executor asks for its next batch.
    Next(oneshot::Sender<Vec<Entry>>),
}

/// The engine: submit clouds, get filtered positions back.
#[derive(Clone)]
pub struct Engine {
    commands: mpsc::UnboundedSender<Command>,
    permits: Arc<Semaphore>,
    config: QueueConfig,
    pub metrics: Arc<EngineMetrics>,
    ledger: Arc<WorkLedger>,
    /// The denoiser's learned noise estimator, run by the planners.
    levels: Option<Arc<dyn PatchLevels>>,
}

impl Engine {
    /// Starts the queue task (on the current tokio runtime) and the executor thread.
    pub fn start(
        denoiser: Box<dyn PatchDenoiser + Send>,
        config: QueueConfig,
        metrics: Arc<EngineMetrics>,
    ) -> Self {
        let levels = denoiser.levels();
        let (tx, rx) = mpsc::unbounded_channel();
        tokio::spawn(queue_task(rx, config, metrics.clone()));
        let executor_tx = tx.clone();
        let executor_metrics = metrics.clone();
        let ledger = Arc::new(WorkLedger::default());
        let executor_ledger = ledger.clone();
        std::thread::Builder::new()
            .name("hybridpf-executor".into())
            .spawn(move || executor_loop(denoiser, executor_tx, executor_metrics, executor_ledger))
            .expect("spawn the executor thread");
        Self {
            commands: tx,
            permits: Arc::new(Semaphore::new(config.capacity_patches)),
            config,
            metrics,
            ledger,
            levels,
        }
    }

    /// Whether `alpha=auto` reads the patches' levels with a learned
    /// estimator (else the residual estimator).
    pub fn learned_levels(&self) -> bool {
        self.levels.is_some()
    }

    pub fn config(&self) -> &QueueConfig {
        &self.config
    }

    /// Patches admitted right now (queued or running).
    pub fn patches_in_flight(&self) -> usize {
        self.config.capacity_patches - self.permits.available_permits()
    }

    /// Admitted work and the executor's measured rate.
    pub fn ledger(&self) -> &WorkLedger {
        &self.ledger
    }

    /// Stops admitting: later requests fail with `ShuttingDown`; admitted ones finish.
    pub fn close(&self) {
        self.permits.close();
    }

    /// Waits until every admitted patch is done, or `timeout` passes.
    pub async fn drained(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.patches_in_flight() > 0 {
            if Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        true
    }

    /// Filters `points` (finite, non-empty) stepped by `rule`: patch, plan
    /// each patch's steps, admit, queue, stitch.
    pub async fn filter(
        &self,
        points: Arc<Vec<[f64; 3]>>,
        rule: StepRule,
        deadline: Option<Instant>,
    ) -> Result<(Vec<[f64; 3]>, Timings), EngineError> {
        let core = points.len();
        self.filter_core(points, core, rule, deadline).await
    }

    /// [`Engine::filter`] answering for `points[..core]` only: the rest is a
    /// tile's halo, read by the core's patches and returned as it was.
    pub async fn filter_core(
        &self,
        points: Arc<Vec<[f64; 3]>>,
        core: usize,
        rule: StepRule,
        deadline: Option<Instant>,
    ) -> Result<(Vec<[f64; 3]>, Timings), EngineError> {
        if points.is_empty() || core == 0 {
            return Err(EngineError::Empty);
        }
        let core = core.min(points.len());
        let start = Instant::now();
        if self.permits.is_closed() {
            return Err(EngineError::ShuttingDown);
        }
        // Admission by predicted wait, from the point count alone: a request
        // that cannot make it is refused before any planning work.
        let cost = (estimated_patches(core, &self.config.patch) * rule.iterations_before_planning())
            as u64;
        let allowed = [
            deadline.map(|d| d.saturating_duration_since(start)),
            self.config.max_queue_time,
        ]
        .into_iter()
        .flatten()
        .min()
        .unwrap_or(Duration::MAX);
        let _reservation = self
            .ledger
            .reserve(cost, allowed)
            .map_err(|r| EngineError::Busy {
                predicted_s: r.predicted_s,
                allowed_s: r.allowed_s,
                retry_after_s: r.retry_after_s,
            })?;
        // The hard bound too, from the same estimate, before planning: a
        // refusal never waits for the plan (which takes seconds at 50K
        // points and contends for the cores with the admitted work). The
        // plan's true count settles the reservation afterwards.
        let mut permit = self.admit_estimate(core)?;
        let patch_config = self.config.patch;
        let plan_points = points.clone();
        let levels = self.levels.clone();
        let (plan, inputs, planned) = tokio::task::spawn_blocking(move || {
            let plan = PatchPlan::with_core(&plan_points, &patch_config, core);
            let inputs: Vec<_> = (0..plan.patches.len())
                .map(|p| plan.patch_input(&plan_points, p))
                .collect();
            let learned = learned_levels(levels.as_deref(), &rule, &inputs);
            let planned = plan_steps_with(&plan_points, &plan, &rule, learned.as_deref());
            (plan, inputs, planned)
        })
        .await
        .map_err(|e| EngineError::Executor(e.to_string()))?;
        self.settle(&mut permit, inputs.len())?;
        let _permit = permit;
        let noise_level = planned.cloud_level;
        let inputs = Arc::new(inputs);
        let (reply, answer) = oneshot::channel();
        let n = inputs.len();
        let job = Arc::new(Job {
            patches: inputs.clone(),
            iterations: planned.iterations,
            steps: planned.steps,
            deadline,
            enqueued: Instant::now(),
            state: Mutex::new(JobState {
                outputs: vec![None; n],
                remaining: n,
                first_started: None,
                inference: 0.0,
                reply: Some(reply),
            }),
            abandoned: AtomicBool::new(false),
        });
        // Marks the job abandoned if this future is dropped (the client went
        // away), so its queued patches are skipped rather than computed.
        let _abandon = Abandon(job.clone());
        self.commands
            .send(Command::Push(job))
            .map_err(|_| EngineError::ShuttingDown)?;
        // The deadline also bounds a batch already running: the answer is
        // not awaited past it (`_abandon` then drops what is still queued).
        let answer = match deadline {
            Some(d) => tokio::time::timeout_at(d.into(), answer)
                .await
                .map_err(|_| EngineError::DeadlineExceeded)?,
            None => answer.await,
        };
        let (outputs, mut timings) = answer.map_err(|_| EngineError::ShuttingDown)??;
        let stitch_start = Instant::now();
        let stitched = tokio::task::spawn_blocking(move || plan.stitch(&points, &inputs, &outputs))
            .await
            .map_err(|e| EngineError::Executor(e.to_string()))?;
        self.metrics
            .stitch_seconds
            .observe(stitch_start.elapsed().as_secs_f64());
        self.metrics.queue_seconds.observe(timings.queue);
        timings.total = start.elapsed().as_secs_f64();
        timings.noise_level = noise_level;
        Ok((stitched, timings))
    }

    /// Reserves the patches a cloud of `core` points is estimated to need.
    /// Too large is judged on the seed patches alone (a plan has at least
    /// that many), so no cloud that would fit is refused as too large.
    fn admit_estimate(&self, core: usize) -> Result<OwnedSemaphorePermit, EngineError> {
        let capacity = self.config.capacity_patches;
        let (_, seeds) = self.config.patch.seeds(core);
        if seeds > capacity {
            return Err(EngineError::TooLarge {
                needed: seeds,
                capacity,
            });
        }
        let estimate = estimated_patches(core, &self.config.patch).clamp(seeds, capacity);
        self.acquire(estimate)
    }

    /// Brings a reservation to the plan's `needed` patches: gives back what
    /// the estimate over-counted, or takes the rest (refused only when the
    /// estimate's margin fell short and the queue filled meanwhile).
    fn settle(&self, permit: &mut OwnedSemaphorePermit, needed: usize) -> Result<(), EngineError> {
        let capacity = self.config.capacity_patches;
        if needed > capacity {
            return Err(EngineError::TooLarge { needed, capacity });
        }
        let held = permit.num_permits();
        if needed < held {
            drop(permit.split(held - needed));
        } else if needed > held {
            permit.merge(self.acquire(needed - held)?);
        }
        Ok(())
    }

    fn acquire(&self, needed: usize) -> Result<OwnedSemaphorePermit, EngineError> {
        let capacity = self.config.capacity_patches;
        match self.permits.clone().try_acquire_many_owned(needed as u32) {
            Ok(p) => Ok(p),
            Err(tokio::sync::TryAcquireError::Closed) => Err(EngineError::ShuttingDown),
            Err(tokio::sync::TryAcquireError::NoPermits) => Err(EngineError::QueueFull {
                needed,
                free: self.permits.available_permits(),
                capacity,
                retry_after_s: self.ledger.predicted_drain_s().ceil().clamp(1.0, 3600.0) as u64,
            }),
        }
    }
}

/// Sets a job's abandoned flag when the request future is dropped. After the
/// job completed the flag is harmless: nothing is queued for it any more.
struct Abandon(Arc<Job>);

impl Drop for Abandon {
    fn drop(&mut self) {
        self.0.abandoned.store(true, Ordering::Relaxed);
    }
}

/// The queue actor: owns the pending patches and hands batches to the executor.
async fn queue_task(
    mut rx: mpsc::UnboundedReceiver<Command>,
    config: QueueConfig,
    metrics: Arc<EngineMetrics>,
) {
    let mut pending: VecDeque<Entry> = VecDeque::new();
    let mut waiting: Option<(oneshot::Sender<Vec<Entry>>, Instant)> = None;
    loop {
        if let Some((_, since)) = &waiting {
            drop_dead(&mut pending);
            metrics.queue_depth_patches.set(pending.len() as f64);
            let full = pending.len() >= config.max_batch_patches;
            if !pending.is_empty() && (full || since.elapsed() >= config.max_wait) {
                let (tx, _) = waiting.take().expect("checked above");
                let batch = take_batch(&mut pending, config.max_batch_patches);
                metrics.queue_depth_patches.set(pending.len() as f64);
                if let Err(batch) = tx.send(batch) {
                    // The executor is gone; put the patches back for nobody: fail their jobs.
                    for e in batch {
                        e.job.finish(Err(EngineError::ShuttingDown));
                    }
                }
                continue;
            }
        }
        let wait = match &waiting {
            Some((_, since)) if !pending.is_empty() => {
                config.max_wait.saturating_sub(since.elapsed())
            }
            _ => Duration::from_secs(3600),
        };
        tokio::select! {
            cmd = rx.recv() => match cmd {
                None => break,
                Some(Command::Push(job)) => {
                    for patch in 0..job.patches.len() {
                        pending.push_back(Entry { job: job.clone(), patch });
                    }
                    metrics.queue_depth_patches.set(pending.len() as f64);
                }
                Some(Command::Next(tx)) => waiting = Some((tx, Instant::now())),
            },
            _ = tokio::time::sleep(wait) => {}
        }
    }
}

/// Removes patches of jobs whose client left or whose deadline passed (the
/// latter are answered with DeadlineExceeded).
fn drop_dead(pending: &mut VecDeque<Entry>) {
    let now = Instant::now();
    pending.retain(|e| {
        if e.job.deadline.is_some_and(|d| d <= now) {
            e.job.finish(Err(EngineError::DeadlineExceeded));
            return false;
        }
        !e.job.is_gone()
    });
}

/// Up to `max` patches sharing the first one's step count, in queue order.
fn take_batch(pending: &mut VecDeque<Entry>, max: usize) -> Vec<Entry> {
    let Some(first) = pending.front() else {
        return Vec::new();
    };
    let iterations = first.job.iterations;
    let mut batch = Vec::with_capacity(max.min(pending.len()));
    let mut rest = VecDeque::with_capacity(pending.len());
    for e in pending.drain(..) {
        if batch.len() < max && e.job.iterations == iterations {
            batch.push(e);
        } else {
            rest.push_back(e);
        }
    }
    *pending = rest;
    batch
}

/// The executor thread: owns the denoiser (model and device), runs one batch at a time.
fn executor_loop(
    mut denoiser: Box<dyn PatchDenoiser + Send>,
    commands: mpsc::UnboundedSender<Command>,
    metrics: Arc<EngineMetrics>,
    ledger: Arc<WorkLedger>,
) {
    loop {
        let (tx, rx) = oneshot::channel();
        if commands.send(Command::Next(tx)).is_err() {
            return;
        }
        let Ok(batch) = rx.blocking_recv() else {
            return;
        };
        if batch.is_empty() {
            continue;
        }
        let started = Instant::now();
        let iterations = batch[0].job.iterations;
        let inputs: Vec<Vec<[f32; 3]>> = batch
            .iter()
            .map(|e| e.job.patches[e.patch].clone())
            .collect();
        let steps: Vec<PatchStep> = batch.iter().map(|e| e.job.steps[e.patch]).collect();
        let result = denoiser.denoise(&inputs, iterations, &steps);
        let seconds = started.elapsed().as_secs_f64();
        metrics.batch_size_patches.observe(batch.len() as f64);
        metrics.inference_seconds.observe(seconds);
        ledger.observe_batch(batch.len(), iterations, seconds);
        match result {
            Ok(outputs) if outputs.len() == batch.len() => {
                let mut seen: Vec<*const Job> = Vec::new();
                for (entry, out) in batch.into_iter().zip(outputs) {
                    let key = Arc::as_ptr(&entry.job);
                    let done = {
                        let mut st = entry.job.state.lock().expect("job state lock");
                        st.first_started.get_or_insert(started);
                        if !seen.contains(&key) {
                            st.inference += seconds;
                            seen.push(key);
                        }
                        st.outputs[entry.patch] = Some(out);
                        st.remaining -= 1;
                        st.remaining == 0
                    };
                    if done {
                        entry.job.finish(Ok(()));
                    }
                }
            }
            Ok(outputs) => {
                let msg = format!(
                    "the denoiser returned {} patches for {}",
                    outputs.len(),
                    batch.len()
                );
                for e in batch {
                    e.job.finish(Err(EngineError::Executor(msg.clone())));
                }
            }
            Err(err) => {
                for e in batch {
                    e.job.finish(Err(EngineError::Executor(err.to_string())));
                }
            }
        }
    }
}
