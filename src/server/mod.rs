//! `hybridpf serve`: HTTP and gRPC over one batched executor.

pub mod auth;
pub mod errors;
pub mod grpc;
pub mod http;
pub mod jobs;
pub mod openapi;
pub mod query;
pub mod state;
pub mod tls;
pub mod viewer;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use clap::Args;
use hybridpf_engine::metrics::EngineMetrics;
use hybridpf_engine::{Engine, PatchConfig, QueueConfig, StepRule};
use hybridpf_model::StepSchedule;
use tokio::net::TcpListener;
use tracing::info;

use crate::files::CliError;
use crate::models::Backend;
use state::{AppState, Limits};

#[derive(Args, Debug, Clone, serde::Serialize)]
pub struct ServeArgs {
    /// HTTP listen address.
    #[arg(long, env = "HYBRIDPF_HTTP", default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    /// gRPC listen address.
    #[arg(long, env = "HYBRIDPF_GRPC", default_value = "127.0.0.1:50051")]
    pub grpc: SocketAddr,
    /// Compute backend of the executor.
    #[arg(long, env = "HYBRIDPF_BACKEND", value_enum, default_value_t = Backend::Cpu)]
    #[serde(skip)]
    pub backend: Backend,
    /// Model record (`.bpk` with its `.json` beside it) instead of the embedded default.
    #[arg(long, env = "HYBRIDPF_MODEL")]
    pub model: Option<PathBuf>,
    /// How `alpha=auto` reads each patch's noise level: `learned` (the
    /// embedded noise head) or `residual` (the classical estimator).
    /// Default: learned where the head reads the model's E_L layers, else residual.
    #[arg(long, env = "HYBRIDPF_NOISE_ESTIMATOR", value_enum)]
    pub noise_estimator: Option<crate::models::NoiseEstimatorChoice>,
    /// Most patches in one executor batch.
    #[arg(long, env = "HYBRIDPF_MAX_BATCH_PATCHES", default_value_t = 16)]
    pub max_batch_patches: usize,
    /// Longest wait to fill a batch, in milliseconds (0 on the CPU; a few ms help a GPU).
    #[arg(long, env = "HYBRIDPF_MAX_WAIT_MS", default_value_t = 0)]
    pub max_wait_ms: u64,
    /// Patches admitted at once over all requests; beyond it requests get 429 / RESOURCE_EXHAUSTED.
    #[arg(long, env = "HYBRIDPF_QUEUE_CAPACITY_PATCHES", default_value_t = 4096)]
    pub queue_capacity_patches: usize,
    /// Longest predicted queue wait a request is admitted with, seconds
    /// (the request timeout bounds it too); beyond it requests get 429 /
    /// RESOURCE_EXHAUSTED at once, with Retry-After from the prediction. 0: the timeout alone.
    #[arg(long, env = "HYBRIDPF_MAX_QUEUE_TIME_S", default_value_t = 120.0)]
    pub max_queue_time_s: f64,
    /// Points per patch.
    #[arg(long, env = "HYBRIDPF_PATCH_SIZE", default_value_t = 1000)]
    pub patch_size: usize,
    /// Average number of patches covering each point.
    #[arg(long, env = "HYBRIDPF_COVERAGE", default_value_t = hybridpf_engine::DEFAULT_COVERAGE)]
    pub coverage: f64,
    /// Largest request body (HTTP) or message (gRPC), bytes.
    #[arg(long, env = "HYBRIDPF_MAX_BODY_BYTES", default_value_t = 256 << 20)]
    pub max_body_bytes: usize,
    /// Largest cloud, points.
    #[arg(long, env = "HYBRIDPF_MAX_POINTS", default_value_t = 5_000_000)]
    pub max_points: usize,
    /// Largest PLY header, bytes.
    #[arg(long, env = "HYBRIDPF_MAX_HEADER_BYTES", default_value_t = 64 << 10)]
    pub max_header_bytes: usize,
    /// Per-request deadline, seconds (504 / DEADLINE_EXCEEDED after it).
    #[arg(long, env = "HYBRIDPF_REQUEST_TIMEOUT_S", default_value_t = 600.0)]
    pub request_timeout_s: f64,
    /// Frames in flight per StreamFrames stream.
    #[arg(long, env = "HYBRIDPF_STREAM_WINDOW", default_value_t = 4)]
    pub stream_window: usize,
    /// Clouds larger than this many points are filtered in spatial tiles of
    /// at most this many (as `hybridpf filter` does); 0 never tiles.
    #[arg(long, env = "HYBRIDPF_TILE_POINTS", default_value_t = hybridpf_engine::TileConfig::default().max_points)]
    pub tile_points: usize,
    /// Directory the jobs API (`POST /v1/jobs`) spools bodies and results
    /// to (default: `hybridpf-jobs` in the system's temporary directory).
    /// Jobs queued or running when the server stopped run again at start.
    #[arg(long, env = "HYBRIDPF_JOBS_DIR")]
    pub jobs_dir: Option<PathBuf>,
    /// Bytes the job spool may hold, inputs and results together (beyond
    /// it: 429, or 413 for a single body larger than the quota).
    #[arg(long, env = "HYBRIDPF_JOBS_QUOTA_BYTES", default_value_t = 8 << 30)]
    pub jobs_quota_bytes: u64,
    /// How long a finished job's result is kept, seconds.
    #[arg(long, env = "HYBRIDPF_JOBS_TTL_S", default_value_t = 86_400.0)]
    pub jobs_ttl_s: f64,
    /// Largest cloud a job may hold, points.
    #[arg(long, env = "HYBRIDPF_JOBS_MAX_POINTS", default_value_t = 100_000_000)]
    pub jobs_max_points: usize,
    /// A job's tiles: core points per tile (each one engine request).
    #[arg(long, env = "HYBRIDPF_JOBS_TILE_POINTS", default_value_t = hybridpf_engine::TileConfig::default().max_points)]
    pub jobs_tile_points: usize,
    /// Longest drain on SIGTERM before exiting, seconds.
    #[arg(long, env = "HYBRIDPF_DRAIN_TIMEOUT_S", default_value_t = 30.0)]
    pub drain_timeout_s: f64,
    /// Require this key (`Authorization: Bearer KEY`) on every HTTP route
    /// but /healthz and /readyz and on every gRPC call but health; at least
    /// 16 printable characters. Never logged.
    #[arg(long, env = "HYBRIDPF_API_KEY", hide_env_values = true)]
    #[serde(skip)]
    pub api_key: Option<String>,
    /// A file of accepted keys, one per line (`#` comments): re-read when it
    /// changes, so that keys rotate without a restart.
    #[arg(long, env = "HYBRIDPF_API_KEY_FILE")]
    pub api_key_file: Option<PathBuf>,
    /// Serve /metrics without the key (a scraper on a trusted network).
    #[arg(long, env = "HYBRIDPF_METRICS_PUBLIC")]
    pub metrics_public: bool,
    /// TLS on both listeners: the certificate chain (PEM), with --tls-key.
    #[arg(long, env = "HYBRIDPF_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM: PKCS#8, PKCS#1 or SEC1).
    #[arg(long, env = "HYBRIDPF_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

static REQUEST_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A job's id: 128 random bits from the operating system's generator, as 32
/// hex digits. The id is the job's capability — whoever knows it can read
/// the result — so nothing in it follows from the clock, the order of
/// submissions or another job's id.
pub fn new_job_id() -> Result<String, getrandom::Error> {
    let mut bits = [0u8; 16];
    getrandom::fill(&mut bits)?;
    Ok(bits.iter().map(|b| format!("{b:02x}")).collect())
}

/// A process-unique request id (for logs; it grants nothing).
pub fn new_request_id() -> String {
    format!(
        "{:x}-{}",
        std::process::id(),
        REQUEST_COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

pub fn run(args: ServeArgs) -> Result<(), CliError> {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal, not for container logs.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .try_init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| CliError::Pipeline(format!("cannot start the runtime: {e}")))?;
    runtime.block_on(serve(args))
}

async fn serve(args: ServeArgs) -> Result<(), CliError> {
    if args.patch_size == 0
        || !(args.coverage.is_finite() && args.coverage > 0.0)
        || args.max_batch_patches == 0
        || !(args.max_queue_time_s >= 0.0)
    {
        return Err(CliError::Usage(
            "--patch-size, --coverage and --max-batch-patches must be positive, --max-queue-time-s 0 or more".into(),
        ));
    }
    info!(config = %serde_json::to_string(&args).unwrap_or_default(), backend = args.backend.as_str(), "hybridpf serve");
    let (model, meta, device) = crate::models::load_on(args.backend, args.model.as_deref())?;
    if meta.placeholder {
        tracing::warn!("the model is a placeholder, not a trained denoiser");
    }
    let metrics = Arc::new(EngineMetrics::default());
    let queue = QueueConfig {
        max_batch_patches: args.max_batch_patches,
        max_wait: Duration::from_millis(args.max_wait_ms),
        capacity_patches: args.queue_capacity_patches,
        max_queue_time: (args.max_queue_time_s > 0.0)
            .then(|| Duration::from_secs_f64(args.max_queue_time_s.min(1e9))),
        patch: PatchConfig {
            patch_size: args.patch_size,
            coverage: args.coverage,
        },
    };
    let (denoiser, noise_estimator, note) =
        crate::models::denoiser(model, device, args.noise_estimator, args.patch_size)?;
    if let Some(note) = note {
        tracing::warn!("{note}");
    }
    info!(?noise_estimator, "alpha=auto noise levels");
    let engine = Engine::start(Box::new(denoiser), queue, metrics);
    let limits = Limits {
        max_body_bytes: args.max_body_bytes,
        max_points: args.max_points,
        max_header_bytes: args.max_header_bytes,
        request_timeout: Duration::from_secs_f64(args.request_timeout_s.max(0.001)),
        tile_points: args.tile_points,
    };
    let state = AppState::new(engine.clone(), meta, args.backend.as_str(), limits);
    let keys = auth::ApiKeys::new(args.api_key.as_deref(), args.api_key_file.as_deref())
        .map_err(|e| CliError::Usage(e.to_string()))?
        .map(Arc::new);
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(tls::TlsFiles::load(cert, key)?),
        _ => None,
    };
    info!(api_key = keys.is_some(), tls = tls.is_some(), "access");

    let http_listener = TcpListener::bind(args.http)
        .await
        .map_err(|e| CliError::Pipeline(format!("cannot listen on {}: {e}", args.http)))?;
    let grpc_listener = TcpListener::bind(args.grpc)
        .await
        .map_err(|e| CliError::Pipeline(format!("cannot listen on {}: {e}", args.grpc)))?;
    // Printed (not only logged) so tests and scripts can find ephemeral ports.
    println!(
        "listening http={} grpc={}",
        http_listener
            .local_addr()
            .map_err(|e| CliError::Pipeline(e.to_string()))?,
        grpc_listener
            .local_addr()
            .map_err(|e| CliError::Pipeline(e.to_string()))?
    );

    // Warm up: one patch through the executor before reporting ready.
    let warm: Vec<[f64; 3]> = (0..(args.patch_size.max(64)))
        .map(|i| {
            let t = i as f64 * 0.618;
            [t.sin(), t.cos(), (t * 0.1).sin()]
        })
        .collect();
    engine
        .filter(
            Arc::new(warm),
            StepRule::Fixed(StepSchedule {
                alpha: 0.8,
                iterations: 1,
            }),
            None,
        )
        .await
        .map_err(|e| CliError::Pipeline(format!("warm-up failed: {e}")))?;
    let jobs_config = jobs::JobsConfig {
        dir: args
            .jobs_dir
            .clone()
            .unwrap_or_else(|| std::env::temp_dir().join("hybridpf-jobs")),
        quota_bytes: args.jobs_quota_bytes,
        ttl: Duration::from_secs_f64(args.jobs_ttl_s.clamp(0.0, 1e9)),
        max_points: args.jobs_max_points,
        tile_points: args.jobs_tile_points,
    };
    match jobs::Jobs::open(jobs_config.clone()) {
        Ok((jobs, queue)) => {
            let _ = state.jobs.set(jobs.clone());
            tokio::spawn(jobs.clone().run(state.clone(), queue));
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_secs(10));
                loop {
                    tick.tick().await;
                    jobs.expire();
                }
            });
        }
        Err(e) => {
            tracing::warn!(dir = %jobs_config.dir.display(), error = %e, "the jobs API is off: its spool cannot be opened")
        }
    }
    state.set_ready();
    info!("ready");

    if let Some(keys) = keys.clone() {
        // Picks up a rotated key file (a mounted secret changes in place).
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(5));
            loop {
                tick.tick().await;
                let keys = keys.clone();
                let _ = tokio::task::spawn_blocking(move || keys.reload()).await;
            }
        });
    }

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let router = http::router(
        state.clone(),
        http::Access {
            keys: keys.clone(),
            metrics_public: args.metrics_public,
        },
    );
    let mut http_stop = stop_rx.clone();
    let http_task = match &tls {
        None => tokio::spawn(async move {
            axum::serve(http_listener, router)
                .with_graceful_shutdown(async move {
                    let _ = http_stop.wait_for(|s| *s).await;
                })
                .await
        }),
        Some(files) => {
            let config = axum_server::tls_rustls::RustlsConfig::from_config(files.http_config()?);
            let listener = http_listener
                .into_std()
                .map_err(|e| CliError::Pipeline(e.to_string()))?;
            let server = axum_server::from_tcp_rustls(listener, config)
                .map_err(|e| CliError::Pipeline(e.to_string()))?;
            let handle = axum_server::Handle::new();
            let stopper = handle.clone();
            tokio::spawn(async move {
                let _ = http_stop.wait_for(|s| *s).await;
                stopper.graceful_shutdown(None);
            });
            tokio::spawn(async move {
                server
                    .handle(handle)
                    .serve(router.into_make_service())
                    .await
            })
        }
    };
    let mut grpc_stop = stop_rx.clone();
    let grpc = grpc::serve(
        grpc_listener,
        state.clone(),
        args.max_body_bytes,
        args.stream_window,
        keys,
        tls.as_ref().map(tls::TlsFiles::grpc_config),
        async move {
            let _ = grpc_stop.wait_for(|s| *s).await;
        },
    );
    let grpc_task = tokio::spawn(grpc);

    shutdown_signal().await;
    info!("shutting down: not ready, admitting nothing new, draining");
    state.start_draining();
    let drained = engine
        .drained(Duration::from_secs_f64(args.drain_timeout_s))
        .await;
    info!(drained, "drain finished");
    let _ = stop_tx.send(true);
    let bound = Duration::from_secs_f64(args.drain_timeout_s);
    let _ = tokio::time::timeout(bound, async {
        let _ = http_task.await;
        let _ = grpc_task.await;
    })
    .await;
    info!("stopped");
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
}

#[cfg(test)]
mod tests {
    use super::new_job_id;

    #[test]
    fn job_ids_are_128_random_bits_unique_and_unordered() {
        let ids: Vec<String> = (0..2000).map(|_| new_job_id().unwrap()).collect();
        for id in &ids {
            assert_eq!(id.len(), 32, "{id}");
            assert!(
                id.bytes()
                    .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
            );
        }
        let mut unique = ids.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), ids.len());
        // Not ordered by creation: about half of consecutive pairs rise.
        let rising = ids.windows(2).filter(|w| w[0] < w[1]).count();
        assert!((800..1200).contains(&rising), "{rising}");
        // No shared prefix from a clock or a counter: every hex digit takes
        // many values at every position over the ids.
        for position in 0..32 {
            let mut seen = [false; 16];
            for id in &ids {
                let digit = (id.as_bytes()[position] as char).to_digit(16).unwrap();
                seen[digit as usize] = true;
            }
            assert!(seen.iter().all(|&s| s), "position {position}");
        }
    }
}
