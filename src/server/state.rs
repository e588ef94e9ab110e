//! What every request handler shares, and the one filter path both protocols call.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use hybridpf_engine::tiles::{TileConfig, plan_tiles};
use hybridpf_engine::{Engine, StepRule, Timings};
use hybridpf_model::{ModelMeta, StepSchedule};

use super::errors::ServiceError;

/// Request options common to HTTP and gRPC.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FilterOptions {
    /// `None`: estimate the noise and choose α from it.
    pub alpha: Option<f32>,
    pub iterations: Option<u32>,
}

impl FilterOptions {
    /// Why these options cannot be run, if they cannot (HTTP checks them as
    /// the query is read, so a job is refused before it is spooled; every
    /// filter checks them again, gRPC's included).
    pub fn check(&self) -> Result<(), ServiceError> {
        if self.alpha.is_some_and(|a| !(a.is_finite() && a > 0.0)) {
            return Err(ServiceError::Malformed(
                "alpha must be a positive number or 'auto'".into(),
            ));
        }
        if self.iterations.is_some_and(|n| n > MAX_ITERATIONS) {
            return Err(ServiceError::Malformed(format!(
                "iterations must be at most {MAX_ITERATIONS}"
            )));
        }
        Ok(())
    }
}

/// The most steps a request may ask for (the model crate's bound for schedules too).
pub const MAX_ITERATIONS: u32 = hybridpf_model::MAX_ITERATIONS as u32;

#[derive(Clone, Copy, Debug)]
pub struct Limits {
    pub max_body_bytes: usize,
    pub max_points: usize,
    pub max_header_bytes: usize,
    pub request_timeout: Duration,
    /// Clouds larger than this are filtered in spatial tiles (0: never).
    pub tile_points: usize,
}

pub struct AppState {
    pub engine: Engine,
    pub meta: ModelMeta,
    pub backend: &'static str,
    pub limits: Limits,
    /// The jobs API, when its spool could be opened.
    pub jobs: std::sync::OnceLock<Arc<super::jobs::Jobs>>,
    ready: AtomicBool,
    draining: AtomicBool,
}

impl AppState {
    pub fn new(
        engine: Engine,
        meta: ModelMeta,
        backend: &'static str,
        limits: Limits,
    ) -> Arc<Self> {
        Arc::new(Self {
            engine,
            meta,
            backend,
            limits,
            jobs: std::sync::OnceLock::new(),
            ready: AtomicBool::new(false),
            draining: AtomicBool::new(false),
        })
    }

    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::SeqCst) && !self.draining.load(Ordering::SeqCst)
    }

    pub fn set_ready(&self) {
        self.ready.store(true, Ordering::SeqCst);
    }

    /// Not ready from now on, and the engine admits nothing new.
    pub fn start_draining(&self) {
        self.draining.store(true, Ordering::SeqCst);
        self.engine.close();
    }

    /// Filters positions: the schedule from the options (or the noise
    /// estimate), then the engine with the configured deadline.
    pub async fn filter(
        &self,
        points: Vec<[f64; 3]>,
        options: FilterOptions,
    ) -> Result<(Vec<[f64; 3]>, Timings), ServiceError> {
        self.check(&points)?;
        let tiles = TileConfig {
            max_points: self.limits.tile_points,
            ..TileConfig::default()
        };
        if tiles.max_points == 0 || points.len() <= tiles.max_points {
            let core = points.len();
            return self.filter_core(points, core, options).await;
        }
        // Tiles go to the engine together, so their patches share batches;
        // each answers for its core and the cores cover every point once.
        let patch = self.engine.config().patch;
        let points = Arc::new(points);
        let plan_points = points.clone();
        let plan = tokio::task::spawn_blocking(move || plan_tiles(&plan_points, &tiles, &patch))
            .await
            .map_err(|e| ServiceError::Internal(e.to_string()))?;
        let requests = plan.iter().map(|tile| {
            let members = tile.members(&points);
            self.filter_core(members, tile.core.len(), options)
        });
        let answers = futures_util::future::try_join_all(requests).await?;
        let mut out = points.to_vec();
        let mut timings = Timings::default();
        // The tiles' levels, weighted by the points each answers for.
        let mut level = (0.0, 0usize);
        for (tile, (filtered, t)) in plan.iter().zip(answers) {
            tile.scatter(&filtered, &mut out);
            timings.queue = timings.queue.max(t.queue);
            timings.inference = timings.inference.max(t.inference);
            timings.total = timings.total.max(t.total);
            if let Some(l) = t.noise_level {
                level.0 += l * tile.core.len() as f64;
                level.1 += tile.core.len();
            }
        }
        timings.noise_level = (level.1 > 0).then(|| level.0 / level.1 as f64);
        Ok((out, timings))
    }

    /// What every cloud must pass before any work: not draining, within the
    /// point limit, finite, not empty.
    fn check(&self, points: &[[f64; 3]]) -> Result<(), ServiceError> {
        if self.draining.load(Ordering::SeqCst) {
            return Err(ServiceError::Unavailable(
                "the server is shutting down".into(),
            ));
        }
        if points.len() > self.limits.max_points {
            return Err(ServiceError::TooLarge(format!(
                "the cloud has {} points, over the {}-point limit",
                points.len(),
                self.limits.max_points
            )));
        }
        if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(ServiceError::Malformed(format!(
                "point {i} has a non-finite coordinate"
            )));
        }
        if points.is_empty() {
            return Err(ServiceError::Malformed("the cloud is empty".into()));
        }
        Ok(())
    }

    /// [`AppState::filter`] answering for `points[..core]` only (a tile:
    /// the rest is its halo, returned as it was).
    pub async fn filter_core(
        &self,
        points: Vec<[f64; 3]>,
        core: usize,
        options: FilterOptions,
    ) -> Result<(Vec<[f64; 3]>, Timings), ServiceError> {
        self.check(&points)?;
        let deadline = Instant::now() + self.limits.request_timeout;
        options.check()?;
        let iterations = options.iterations.map(|n| n as usize);
        let points = Arc::new(points);
        let rule = match options.alpha {
            Some(alpha) => StepRule::Fixed(StepSchedule {
                alpha,
                iterations: iterations.unwrap_or(self.meta.default_iterations()),
            }),
            None => StepRule::Auto {
                table: self.meta.schedule.clone(),
                iterations,
            },
        };
        if rule.explicit_iterations() == Some(0) {
            let t = Timings::default();
            return Ok((Arc::try_unwrap(points).unwrap_or_else(|a| (*a).clone()), t));
        }
        Ok(self
            .engine
            .filter_core(points, core, rule, Some(deadline))
            .await?)
    }
}
