//! Long jobs over HTTP. A 10M-point scan takes many minutes on a CPU, longer
//! than proxies keep a request open: `POST /v1/jobs` spools the body to a
//! directory and answers 202; one worker filters the jobs in turn, tile by
//! tile, each tile one ordinary engine request (retried when the queue
//! refuses it, so interactive `/filter` requests keep their place).
//!
//! On disk, per job: `DIR/ID/job.json` (the record, rewritten at every
//! change), `input` until the job ends, `result` when it is done. An
//! accepted job is never silently lost: after a restart a queued or running
//! job runs again from its input; a job whose input is gone is failed.
//! Finished jobs expire after the TTL; the spool's bytes (inputs and
//! results) stay under the quota.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use axum::body::Body;
use http_body_util::BodyExt;
use hybridpf_engine::tiles::{TileConfig, plan_tiles};
use hybridpf_pointcloud::ply::ReadLimits;
use hybridpf_pointcloud::{CloudFile, Format};
use serde::{Deserialize, Serialize};
use tokio::io::AsyncWriteExt;
use tokio::sync::mpsc;
use tracing::{info, warn};

use super::auth::Caller;
use super::errors::ServiceError;
use super::state::AppState;

#[derive(Clone, Debug)]
pub struct JobsConfig {
    pub dir: PathBuf,
    /// Bytes the spool may hold, inputs and results together.
    pub quota_bytes: u64,
    /// How long a finished job (and its result) is kept.
    pub ttl: Duration,
    /// Largest cloud a job may hold, points.
    pub max_points: usize,
    /// Core points per tile.
    pub tile_points: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
}

impl JobState {
    fn finished(self) -> bool {
        matches!(
            self,
            JobState::Done | JobState::Failed | JobState::Cancelled
        )
    }
}

/// What `GET /v1/jobs/{id}` answers (and `job.json` holds).
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobRecord {
    pub id: String,
    pub state: JobState,
    /// The request's Content-Type (the result carries it back).
    pub media_type: Option<String>,
    /// The request's query string: the same parameters as `/filter`.
    pub query: String,
    pub created_unix_s: f64,
    pub started_unix_s: Option<f64>,
    pub finished_unix_s: Option<f64>,
    pub points_total: u64,
    pub points_done: u64,
    pub tiles_total: u64,
    pub tiles_done: u64,
    pub eta_s: Option<f64>,
    pub error: Option<String>,
    pub input_bytes: u64,
    pub result_bytes: u64,
    /// Times the job was started (more than 1: it was resumed after a restart).
    pub attempts: u32,
}

pub struct Jobs {
    config: JobsConfig,
    records: Mutex<HashMap<String, JobRecord>>,
    /// The fingerprint of the key each job was created with (file `owner`
    /// beside `job.json`; no entry: made when no key was required). Kept
    /// out of the record, which is what the API answers.
    owners: Mutex<HashMap<String, String>>,
    cancelled: Mutex<HashMap<String, Arc<AtomicBool>>>,
    queue: mpsc::UnboundedSender<String>,
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Jobs {
    /// Opens (or creates) the spool and takes back the jobs a previous
    /// process left: queued and running ones are queued again.
    pub fn open(
        config: JobsConfig,
    ) -> std::io::Result<(Arc<Self>, mpsc::UnboundedReceiver<String>)> {
        std::fs::create_dir_all(&config.dir)?;
        let (tx, rx) = mpsc::unbounded_channel();
        let mut records = HashMap::new();
        let mut owners = HashMap::new();
        let mut resumed = Vec::new();
        for entry in std::fs::read_dir(&config.dir)? {
            let dir = entry?.path();
            let Ok(text) = std::fs::read_to_string(dir.join("job.json")) else {
                continue;
            };
            let Ok(mut record) = serde_json::from_str::<JobRecord>(&text) else {
                warn!(dir = %dir.display(), "unreadable job record, left alone");
                continue;
            };
            if !record.state.finished() {
                if dir.join("input").exists() {
                    record.state = JobState::Queued;
                    resumed.push((record.created_unix_s, record.id.clone()));
                } else {
                    record.state = JobState::Failed;
                    record.error =
                        Some("the job's input was lost while the server was down".into());
                    record.finished_unix_s = Some(now_s());
                }
                let _ = std::fs::write(dir.join("job.json"), serde_json::to_vec(&record)?);
            }
            if let Ok(owner) = std::fs::read_to_string(dir.join("owner")) {
                owners.insert(record.id.clone(), owner.trim().to_string());
            }
            records.insert(record.id.clone(), record);
        }
        resumed.sort_by(|a, b| a.0.total_cmp(&b.0));
        if !resumed.is_empty() {
            info!(jobs = resumed.len(), "resuming jobs from the spool");
        }
        for (_, id) in resumed {
            let _ = tx.send(id);
        }
        let jobs = Arc::new(Self {
            config,
            records: Mutex::new(records),
            owners: Mutex::new(owners),
            cancelled: Mutex::new(HashMap::new()),
            queue: tx,
        });
        Ok((jobs, rx))
    }

    /// The limits `GET /v1/info` reports.
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "quota_bytes": self.config.quota_bytes,
            "used_bytes": self.used_bytes(),
            "ttl_seconds": self.config.ttl.as_secs_f64(),
            "max_points": self.config.max_points,
            "tile_points": self.config.tile_points,
        })
    }

    fn dir(&self, id: &str) -> PathBuf {
        self.config.dir.join(id)
    }

    fn used_bytes(&self) -> u64 {
        let records = self.records.lock().expect("jobs lock");
        records
            .values()
            .map(|r| {
                let input = if r.state.finished() { 0 } else { r.input_bytes };
                input + r.result_bytes
            })
            .sum()
    }

    fn save(&self, record: &JobRecord) {
        let path = self.dir(&record.id).join("job.json");
        if let Ok(bytes) = serde_json::to_vec(record) {
            // Written whole then renamed, so a crash never leaves half a record.
            let tmp = path.with_extension("json.tmp");
            if std::fs::write(&tmp, bytes)
                .and_then(|_| std::fs::rename(&tmp, &path))
                .is_err()
            {
                warn!(id = %record.id, "could not save the job record");
            }
        }
    }

    fn update(&self, id: &str, f: impl FnOnce(&mut JobRecord)) -> Option<JobRecord> {
        let record = {
            let mut records = self.records.lock().expect("jobs lock");
            let r = records.get_mut(id)?;
            f(r);
            r.clone()
        };
        self.save(&record);
        Some(record)
    }

    fn record(&self, id: &str) -> Option<JobRecord> {
        self.records.lock().expect("jobs lock").get(id).cloned()
    }

    /// Whether `caller` may see job `id`: to any other caller a job that is
    /// not theirs does not exist (404, as an unknown id).
    fn visible(&self, id: &str, caller: &Caller) -> bool {
        caller.may_see(
            self.owners
                .lock()
                .expect("jobs lock")
                .get(id)
                .map(String::as_str),
        )
    }

    /// Job `id`'s record, if `caller` may see it.
    pub fn get(&self, id: &str, caller: &Caller) -> Option<JobRecord> {
        self.visible(id, caller).then(|| self.record(id)).flatten()
    }

    /// Spools a job's body under the quota and queues it.
    pub async fn submit(
        &self,
        query: String,
        media_type: Option<String>,
        declared_len: Option<u64>,
        body: Body,
        owner: Option<String>,
    ) -> Result<JobRecord, ServiceError> {
        let quota = self.config.quota_bytes;
        let full = |used: u64| ServiceError::QueueFull {
            message: format!(
                "the job spool holds {used} of its {quota} bytes; try again when jobs have finished or expired"
            ),
            retry_after_s: 60,
        };
        let too_large = || {
            ServiceError::TooLarge(format!(
                "the body is over the job spool's {quota}-byte quota"
            ))
        };
        if declared_len.is_some_and(|n| n > quota) {
            return Err(too_large());
        }
        let used = self.used_bytes();
        if used + declared_len.unwrap_or(0) > quota {
            return Err(full(used));
        }
        let id = super::new_job_id()
            .map_err(|e| ServiceError::Internal(format!("job id from the OS generator: {e}")))?;
        let dir = self.dir(&id);
        tokio::fs::create_dir_all(&dir)
            .await
            .map_err(|e| ServiceError::Internal(format!("job spool: {e}")))?;
        if let Some(owner) = &owner {
            // Before the record, so that no restart finds the job ownerless.
            tokio::fs::write(dir.join("owner"), owner)
                .await
                .map_err(|e| ServiceError::Internal(format!("job spool: {e}")))?;
        }
        let written = async {
            let mut file = tokio::fs::File::create(dir.join("input"))
                .await
                .map_err(|e| ServiceError::Internal(format!("job spool: {e}")))?;
            let mut body = body;
            let mut n = 0u64;
            while let Some(frame) = body.frame().await {
                let frame = frame.map_err(|e| {
                    ServiceError::Malformed(format!("reading the body failed: {e}"))
                })?;
                if let Ok(data) = frame.into_data() {
                    n += data.len() as u64;
                    if n > quota {
                        return Err(too_large());
                    }
                    if used + n > quota {
                        return Err(full(used));
                    }
                    file.write_all(&data)
                        .await
                        .map_err(|e| ServiceError::Internal(format!("job spool: {e}")))?;
                }
            }
            if n == 0 {
                // As /filter refuses it: there is no cloud to run.
                return Err(ServiceError::Malformed(
                    "the body is empty: send a PLY, LAS, LAZ or PCD cloud".into(),
                ));
            }
            file.sync_all()
                .await
                .map_err(|e| ServiceError::Internal(format!("job spool: {e}")))?;
            Ok(n)
        }
        .await;
        let n = match written {
            Ok(n) => n,
            Err(e) => {
                let _ = tokio::fs::remove_dir_all(&dir).await;
                return Err(e);
            }
        };
        let record = JobRecord {
            id: id.clone(),
            state: JobState::Queued,
            media_type,
            query,
            created_unix_s: now_s(),
            started_unix_s: None,
            finished_unix_s: None,
            points_total: 0,
            points_done: 0,
            tiles_total: 0,
            tiles_done: 0,
            eta_s: None,
            error: None,
            input_bytes: n,
            result_bytes: 0,
            attempts: 0,
        };
        if let Some(owner) = owner {
            self.owners
                .lock()
                .expect("jobs lock")
                .insert(id.clone(), owner);
        }
        self.records
            .lock()
            .expect("jobs lock")
            .insert(id.clone(), record.clone());
        self.save(&record);
        self.queue
            .send(id)
            .map_err(|_| ServiceError::Unavailable("the job worker has stopped".into()))?;
        Ok(record)
    }

    /// Cancels a job (a running one stops after its current tile) and
    /// deletes its files; the record says `cancelled` until it expires.
    pub fn cancel(&self, id: &str, caller: &Caller) -> Option<JobRecord> {
        if !self.visible(id, caller) {
            return None;
        }
        let record = self.update(id, |r| {
            if r.state != JobState::Cancelled {
                r.state = JobState::Cancelled;
                r.finished_unix_s = Some(now_s());
                r.result_bytes = 0;
                r.eta_s = None;
            }
        })?;
        if let Some(flag) = self.cancelled.lock().expect("jobs lock").get(id) {
            flag.store(true, Ordering::SeqCst);
        }
        let dir = self.dir(id);
        let _ = std::fs::remove_file(dir.join("input"));
        let _ = std::fs::remove_file(dir.join("result"));
        Some(record)
    }

    /// The result of a done job: its bytes and media type.
    pub fn result(&self, id: &str, caller: &Caller) -> Result<(Vec<u8>, String), ServiceError> {
        let record = self
            .get(id, caller)
            .ok_or_else(|| ServiceError::NotFound(format!("no job '{id}'")))?;
        match record.state {
            JobState::Done => {
                let bytes = std::fs::read(self.dir(id).join("result"))
                    .map_err(|e| ServiceError::Internal(format!("job result: {e}")))?;
                let media = record
                    .media_type
                    .unwrap_or_else(|| "application/octet-stream".into());
                Ok((bytes, media))
            }
            state => Err(ServiceError::Conflict(format!(
                "job '{id}' is {}{}",
                serde_json::to_value(state)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default(),
                record.error.map(|e| format!(": {e}")).unwrap_or_default()
            ))),
        }
    }

    /// Deletes finished jobs older than the TTL.
    pub fn expire(&self) {
        let ttl = self.config.ttl.as_secs_f64();
        let now = now_s();
        let old: Vec<String> = self
            .records
            .lock()
            .expect("jobs lock")
            .values()
            .filter(|r| r.state.finished() && r.finished_unix_s.is_some_and(|f| now - f > ttl))
            .map(|r| r.id.clone())
            .collect();
        for id in old {
            let _ = std::fs::remove_dir_all(self.dir(&id));
            self.records.lock().expect("jobs lock").remove(&id);
            self.owners.lock().expect("jobs lock").remove(&id);
            info!(%id, "job expired");
        }
    }

    /// The worker: one job at a time, tile by tile through the engine.
    pub async fn run(
        self: Arc<Self>,
        state: Arc<AppState>,
        mut queue: mpsc::UnboundedReceiver<String>,
    ) {
        while let Some(id) = queue.recv().await {
            if self.record(&id).is_none_or(|r| r.state != JobState::Queued) {
                continue;
            }
            let flag = Arc::new(AtomicBool::new(false));
            self.cancelled
                .lock()
                .expect("jobs lock")
                .insert(id.clone(), flag.clone());
            let started = Instant::now();
            self.update(&id, |r| {
                r.state = JobState::Running;
                r.started_unix_s = Some(now_s());
                r.attempts += 1;
                r.points_done = 0;
                r.tiles_done = 0;
            });
            let outcome = self.run_one(&state, &id, &flag, started).await;
            self.cancelled.lock().expect("jobs lock").remove(&id);
            if flag.load(Ordering::SeqCst) {
                continue; // cancel() already recorded it and removed the files
            }
            let dir = self.dir(&id);
            let _ = std::fs::remove_file(dir.join("input"));
            match outcome {
                Ok(result_bytes) => {
                    info!(%id, seconds = started.elapsed().as_secs_f64(), "job done");
                    self.update(&id, |r| {
                        r.state = JobState::Done;
                        r.finished_unix_s = Some(now_s());
                        r.result_bytes = result_bytes;
                        r.points_done = r.points_total;
                        r.eta_s = Some(0.0);
                    });
                }
                Err(e) => {
                    info!(%id, error = %e, "job failed");
                    self.update(&id, |r| {
                        r.state = JobState::Failed;
                        r.finished_unix_s = Some(now_s());
                        r.error = Some(e.public_message());
                        r.eta_s = None;
                    });
                }
            }
        }
    }

    async fn run_one(
        &self,
        state: &Arc<AppState>,
        id: &str,
        cancelled: &AtomicBool,
        started: Instant,
    ) -> Result<u64, ServiceError> {
        let record = self
            .record(id)
            .ok_or_else(|| ServiceError::Internal("job vanished".into()))?;
        let (options, file) = super::query::parse_query(Some(&record.query))?;
        let declared = match record.media_type.as_deref() {
            Some(m) => Format::from_media_type(m).ok().flatten(),
            None => None,
        };
        let dir = self.dir(id);
        let limits = ReadLimits {
            max_bytes: usize::MAX,
            max_header_bytes: state.limits.max_header_bytes,
            max_points: self.config.max_points,
        };
        let input = dir.join("input");
        let (mut cloud, original, selection) = tokio::task::spawn_blocking(move || {
            let bytes = std::fs::read(&input)
                .map_err(|e| ServiceError::Internal(format!("job input: {e}")))?;
            let mut cloud = CloudFile::read(&bytes, &limits, declared)?;
            let original = cloud.take_positions();
            let classes = file.classes.as_ref().map(|c| c.as_slice());
            let selection = cloud.select(&original, &file.outliers, classes)?;
            Ok::<_, ServiceError>((cloud, original, selection))
        })
        .await
        .map_err(|e| ServiceError::Internal(e.to_string()))??;
        let (to_filter, original) = selection.split(original, file.displacement);
        // No point of the classes asked for is not an error: the file comes
        // back as it was.
        if to_filter.is_empty() && file.classes.is_none() {
            return Err(ServiceError::Malformed(
                "the cloud has no points to filter".into(),
            ));
        }
        let tiles_config = TileConfig {
            max_points: self.config.tile_points,
            ..TileConfig::default()
        };
        let patch = state.engine.config().patch;
        let positions = Arc::new(to_filter);
        let plan_points = positions.clone();
        let tiles = if positions.is_empty() {
            Vec::new()
        } else {
            tokio::task::spawn_blocking(move || plan_tiles(&plan_points, &tiles_config, &patch))
                .await
                .map_err(|e| ServiceError::Internal(e.to_string()))?
        };
        let total = positions.len() as u64;
        self.update(id, |r| {
            r.points_total = total;
            r.tiles_total = tiles.len() as u64;
        });
        let mut filtered = positions.to_vec();
        let mut done = 0u64;
        for (t, tile) in tiles.iter().enumerate() {
            if cancelled.load(Ordering::SeqCst) {
                return Err(ServiceError::Unavailable("cancelled".into()));
            }
            let members = tile.members(&positions);
            let out = loop {
                match state
                    .filter_core(members.clone(), tile.core.len(), options)
                    .await
                {
                    // The queue is busy with interactive requests: wait as told.
                    Err(ServiceError::QueueFull { retry_after_s, .. }) => {
                        tokio::time::sleep(Duration::from_secs(retry_after_s.clamp(1, 30))).await;
                        if cancelled.load(Ordering::SeqCst) {
                            return Err(ServiceError::Unavailable("cancelled".into()));
                        }
                    }
                    other => break other?.0,
                }
            };
            tile.scatter(&out, &mut filtered);
            done += tile.core.len() as u64;
            let elapsed = started.elapsed().as_secs_f64();
            let eta = elapsed / done as f64 * (total - done) as f64;
            self.update(id, |r| {
                r.points_done = done;
                r.tiles_done = t as u64 + 1;
                r.eta_s = Some(eta);
            });
        }
        let result = dir.join("result");
        let bytes = tokio::task::spawn_blocking(move || {
            cloud.apply_filtered(
                &original,
                &selection,
                filtered,
                &file.outliers,
                file.displacement,
            )?;
            let written = cloud.write(None, None)?;
            let tmp = result.with_extension("tmp");
            std::fs::write(&tmp, &written.bytes)
                .and_then(|_| std::fs::rename(&tmp, &result))
                .map_err(|e| ServiceError::Internal(format!("job result: {e}")))?;
            Ok::<_, ServiceError>(written.bytes.len() as u64)
        })
        .await
        .map_err(|e| ServiceError::Internal(e.to_string()))??;
        Ok(bytes)
    }
}
