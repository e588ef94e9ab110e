//! The scenarios: each sets up the same way (targets checked, payload made, a
//! reference answer taken alone), runs its load, and reports.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use clap::Args;
use futures_util::StreamExt;
use serde_json::json;

use crate::check::{Answer, check};
use crate::client::{Clients, Outcome, Protocol};
use crate::payload::{self, Payload};
use crate::report::{Latency, Record, Report};
use crate::{Common, MAX_DURATION_S, MAX_REQUESTS, Scenario, pb, target};

#[derive(Args)]
pub struct SteadyArgs {
    #[command(flatten)]
    pub common: Common,
    /// Requests in flight at once.
    #[arg(long, default_value_t = 4)]
    pub concurrency: usize,
}

#[derive(Args)]
pub struct OverloadArgs {
    #[command(flatten)]
    pub common: Common,
    /// Offered load as a multiple of the rate the service sustains alone
    /// (1 / the reference request's latency).
    #[arg(long, default_value_t = 4.0)]
    pub factor: f64,
}

#[derive(Args)]
pub struct SoakArgs {
    #[command(flatten)]
    pub common: Common,
    #[arg(long, default_value_t = 4)]
    pub concurrency: usize,
    /// The server's process id (for a container: `docker inspect -f '{{.State.Pid}}'`).
    #[arg(long)]
    pub server_pid: u32,
    /// Seconds between samples of /proc/PID.
    #[arg(long, default_value_t = 5.0)]
    pub sample_s: f64,
}

#[derive(Args)]
pub struct StreamArgs {
    #[command(flatten)]
    pub common: Common,
    /// Frames per second offered.
    #[arg(long, default_value_t = 2.0)]
    pub fps: f64,
    /// A frame answered later than this after its slot is late (default: two frame periods).
    #[arg(long)]
    pub late_ms: Option<f64>,
}

#[derive(Args)]
pub struct FailoverArgs {
    #[command(flatten)]
    pub common: Common,
    #[arg(long, default_value_t = 4)]
    pub concurrency: usize,
    /// When to run --kill-command, seconds into the run.
    #[arg(long, default_value_t = 10.0)]
    pub kill_after_s: f64,
    /// Shell command that kills (or stops) one replica, e.g. `docker kill hybridpf_hybridpf_2`.
    #[arg(long)]
    pub kill_command: String,
}

/// What every scenario starts from.
struct Setup {
    clients: Clients,
    payload: Arc<Payload>,
    reference: Arc<Answer>,
    /// Latency of the reference request, sent alone.
    alone_s: f64,
    target: String,
    deadline: Duration,
    max_requests: usize,
    tolerance: f64,
    protocol: Protocol,
    report_dir: Option<PathBuf>,
}

async fn setup(c: &Common, needs_grpc: bool) -> Result<Setup, String> {
    if !(c.duration_s > 0.0 && c.duration_s <= MAX_DURATION_S) {
        return Err(format!("--duration-s must be in (0, {MAX_DURATION_S}]"));
    }
    if c.max_requests == 0 || c.max_requests > MAX_REQUESTS {
        return Err(format!("--max-requests must be 1 to {MAX_REQUESTS}"));
    }
    if !(c.tolerance >= 0.0) {
        return Err("--tolerance must be 0 or more".into());
    }
    let http_target = target::host_port_of_url(&c.http).map_err(|e| e.to_string())?;
    target::check(&http_target, c.allow_private).map_err(|e| e.to_string())?;
    let grpc = needs_grpc || c.protocol != Protocol::Http;
    if grpc {
        target::check(&c.grpc, c.allow_private).map_err(|e| e.to_string())?;
    }
    let payload = match (&c.input, &c.mesh) {
        (Some(path), _) => payload::from_ply_file(path),
        (None, mesh) => {
            let mesh = mesh.clone().unwrap_or_else(|| {
                PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                    .join("../../shared/data/train-meshes/pig.off")
            });
            payload::from_mesh(&mesh, c.points, c.noise, 7)
        }
    }
    .map_err(|e| e.to_string())?;
    let clients = Clients::connect(
        &c.http,
        grpc.then_some(c.grpc.as_str()),
        c.api_key.as_deref(),
    )
    .await?;
    // The reference: the same input, alone, before any load.
    let outcome = clients.send(c.protocol, &payload, "reference").await;
    let reference = match outcome.answer {
        Some(Ok(a)) if outcome.accepted => a,
        Some(Err(e)) => return Err(format!("the reference answer is wrong: {e}")),
        _ => {
            return Err(format!(
                "the reference request was refused: {}",
                outcome.status
            ));
        }
    };
    check(&reference, &payload, &reference, 0.0)
        .map_err(|e| format!("the reference answer: {e}"))?;
    Ok(Setup {
        clients,
        payload: Arc::new(payload),
        reference: Arc::new(reference),
        alone_s: outcome.latency.as_secs_f64(),
        target: if grpc {
            format!("{} / {}", c.http, c.grpc)
        } else {
            c.http.clone()
        },
        deadline: Duration::from_secs_f64(c.duration_s),
        max_requests: c.max_requests,
        tolerance: c.tolerance,
        protocol: c.protocol,
        report_dir: c.report.clone(),
    })
}

fn record(setup: &Setup, run_start: Instant, started: Instant, outcome: Outcome) -> Record {
    let check = outcome
        .answer
        .map(|a| a.and_then(|a| check(&a, &setup.payload, &setup.reference, setup.tolerance)));
    Record {
        started_s: started.duration_since(run_start).as_secs_f64(),
        latency_s: outcome.latency.as_secs_f64(),
        status: outcome.status,
        accepted: outcome.accepted,
        check,
        retry_after_s: outcome.retry_after,
    }
}

/// `concurrency` clients, each sending the next request when its last is answered.
async fn closed_loop(setup: &Arc<Setup>, concurrency: usize, run_start: Instant) -> Vec<Record> {
    let issued = Arc::new(AtomicUsize::new(0));
    let mut tasks = tokio::task::JoinSet::new();
    for worker in 0..concurrency.max(1) {
        let setup = setup.clone();
        let issued = issued.clone();
        tasks.spawn(async move {
            let mut records = Vec::new();
            let mut i = 0;
            while run_start.elapsed() < setup.deadline
                && issued.fetch_add(1, Ordering::SeqCst) < setup.max_requests
            {
                let started = Instant::now();
                let outcome = setup
                    .clients
                    .send(setup.protocol, &setup.payload, &format!("w{worker}-{i}"))
                    .await;
                records.push(record(&setup, run_start, started, outcome));
                i += 1;
            }
            records
        });
    }
    let mut all = Vec::new();
    while let Some(r) = tasks.join_next().await {
        all.extend(r.unwrap_or_default());
    }
    all.sort_by(|a, b| a.started_s.total_cmp(&b.started_s));
    all
}

fn protocol_name(p: Protocol) -> &'static str {
    match p {
        Protocol::Http => "HTTP POST /filter",
        Protocol::Grpc => "gRPC Filter",
        Protocol::Chunked => "gRPC FilterChunked",
    }
}

/// The run's report, before its scenario's own figures.
fn report(
    setup: &Setup,
    scenario: &str,
    protocol: &str,
    concurrency: usize,
    start: Instant,
    records: &[Record],
) -> Report {
    Report::new(
        scenario,
        protocol,
        &setup.target,
        setup.payload.points,
        concurrency,
        start.elapsed().as_secs_f64(),
        records,
        setup.tolerance,
    )
}

fn finish(mut report: Report, setup: &Setup) -> Result<Report, String> {
    let md = report.markdown();
    println!("{md}");
    if let Some(dir) = &setup.report_dir {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        report.extra["alone_seconds"] = json!(setup.alone_s);
        let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        std::fs::write(dir.join("report.json"), json).map_err(|e| e.to_string())?;
        std::fs::write(dir.join("report.md"), md).map_err(|e| e.to_string())?;
    }
    Ok(report)
}

pub async fn run(scenario: Scenario) -> Result<Report, String> {
    match scenario {
        Scenario::Steady(a) => steady(a).await,
        Scenario::Overload(a) => overload(a).await,
        Scenario::Soak(a) => soak(a).await,
        Scenario::Stream(a) => stream(a).await,
        Scenario::Failover(a) => failover(a).await,
    }
}

async fn steady(a: SteadyArgs) -> Result<Report, String> {
    let setup = Arc::new(setup(&a.common, false).await?);
    let start = Instant::now();
    let records = closed_loop(&setup, a.concurrency, start).await;
    let report = report(
        &setup,
        "steady",
        protocol_name(setup.protocol),
        a.concurrency,
        start,
        &records,
    );
    finish(report, &setup)
}

async fn overload(a: OverloadArgs) -> Result<Report, String> {
    if !(a.factor >= 1.0 && a.factor <= 1000.0) {
        return Err("--factor must be 1 to 1000".into());
    }
    let setup = Arc::new(setup(&a.common, false).await?);
    let interval = Duration::from_secs_f64((setup.alone_s / a.factor).max(1e-3));
    let start = Instant::now();
    let mut tasks = tokio::task::JoinSet::new();
    let mut ticker = tokio::time::interval(interval);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut offered = 0;
    while start.elapsed() < setup.deadline && offered < setup.max_requests {
        ticker.tick().await;
        let setup = setup.clone();
        let id = format!("o{offered}");
        tasks.spawn(async move {
            let started = Instant::now();
            let outcome = setup
                .clients
                .send(setup.protocol, &setup.payload, &id)
                .await;
            record(&setup, start, started, outcome)
        });
        offered += 1;
    }
    let offered_s = start.elapsed().as_secs_f64();
    let mut records = Vec::new();
    while let Some(r) = tasks.join_next().await {
        if let Ok(r) = r {
            records.push(r);
        }
    }
    let mut report = report(
        &setup,
        "overload",
        protocol_name(setup.protocol),
        0,
        start,
        &records,
    );
    let rejected = records.iter().filter(|r| !r.accepted).count();
    report.extra = json!({
        "offered_per_s": offered as f64 / offered_s,
        "sustained_alone_per_s": 1.0 / setup.alone_s,
        "factor": a.factor,
        "offered": offered,
        "rejected_share": rejected as f64 / records.len().max(1) as f64,
    });
    finish(report, &setup)
}

/// RSS (KiB) and open descriptors of a process.
fn sample_proc(pid: u32) -> Option<(u64, usize)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some((rss, fds))
}

async fn soak(a: SoakArgs) -> Result<Report, String> {
    sample_proc(a.server_pid).ok_or_else(|| format!("cannot read /proc/{}", a.server_pid))?;
    if !(a.sample_s >= 0.1) {
        return Err("--sample-s must be at least 0.1".into());
    }
    let setup = Arc::new(setup(&a.common, false).await?);
    let start = Instant::now();
    let pid = a.server_pid;
    let period = Duration::from_secs_f64(a.sample_s);
    let deadline = setup.deadline;
    let sampler = tokio::spawn(async move {
        let mut samples = Vec::new();
        let mut ticker = tokio::time::interval(period);
        while start.elapsed() < deadline {
            ticker.tick().await;
            if let Some((rss, fds)) = sample_proc(pid) {
                samples.push((start.elapsed().as_secs_f64(), rss, fds));
            }
        }
        samples
    });
    let records = closed_loop(&setup, a.concurrency, start).await;
    let samples = sampler.await.unwrap_or_default();
    let mut report = report(
        &setup,
        "soak",
        protocol_name(setup.protocol),
        a.concurrency,
        start,
        &records,
    );
    // Growth is judged after warm-up: from the sample at a tenth of the run on.
    let warm = samples
        .iter()
        .find(|s| s.0 >= 0.1 * deadline.as_secs_f64())
        .or(samples.first())
        .copied();
    let last = samples.last().copied();
    report.extra = json!({
        "server_pid": pid,
        "rss_kib_after_warmup": warm.map(|s| s.1),
        "rss_kib_last": last.map(|s| s.1),
        "rss_kib_max": samples.iter().map(|s| s.1).max(),
        "rss_growth_after_warmup_kib": match (warm, last) { (Some(w), Some(l)) => Some(l.1 as i64 - w.1 as i64), _ => None },
        "fds_after_warmup": warm.map(|s| s.2),
        "fds_last": last.map(|s| s.2),
        "fds_max": samples.iter().map(|s| s.2).max(),
        "samples": samples.iter().map(|s| json!([s.0, s.1, s.2])).collect::<Vec<_>>(),
    });
    finish(report, &setup)
}

async fn stream(a: StreamArgs) -> Result<Report, String> {
    if !(a.fps > 0.0 && a.fps <= 1000.0) {
        return Err("--fps must be in (0, 1000]".into());
    }
    let mut common = a.common.clone();
    common.protocol = Protocol::Grpc;
    let setup = Arc::new(setup(&common, true).await?);
    let period = Duration::from_secs_f64(1.0 / a.fps);
    let late = Duration::from_secs_f64(a.late_ms.unwrap_or(2000.0 / a.fps) / 1e3);
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::FilterRequest>(1);
    let mut client = setup
        .clients
        .grpc
        .clone()
        .ok_or("the stream scenario needs --grpc")?;
    let start = Instant::now();
    let call = tokio::spawn(async move {
        client
            .stream_frames(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
    });
    // Producer: one frame per slot; a frame that cannot be handed over at its
    // slot (the stream's window is full) is dropped, as a LiDAR driver would.
    let producer = {
        let setup = setup.clone();
        tokio::spawn(async move {
            let mut slots = Vec::new();
            let mut dropped = 0usize;
            let mut ticker = tokio::time::interval(period);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            let mut frame = 0usize;
            while start.elapsed() < setup.deadline && frame < setup.max_requests {
                ticker.tick().await;
                let slot = Instant::now();
                let request = pb::FilterRequest {
                    frame_id: format!("{frame}"),
                    cloud: Some(setup.payload.cloud.clone()),
                    options: None,
                };
                match tx.try_send(request) {
                    Ok(()) => slots.push((frame, slot)),
                    Err(_) => dropped += 1,
                }
                frame += 1;
            }
            (slots, dropped, frame)
        })
    };
    let mut responses = match call.await {
        Ok(Ok(r)) => r.into_inner(),
        Ok(Err(s)) => {
            return Err(format!(
                "StreamFrames refused: {:?}: {}",
                s.code(),
                s.message()
            ));
        }
        Err(e) => return Err(e.to_string()),
    };
    let mut answers: Vec<(String, Instant, Result<Answer, String>)> = Vec::new();
    let mut stream_error = None;
    let drain_limit = setup.deadline + Duration::from_secs(60);
    loop {
        let left = drain_limit.saturating_sub(start.elapsed());
        match tokio::time::timeout(left, responses.next()).await {
            Ok(Some(Ok(r))) => {
                let at = Instant::now();
                let answer = r
                    .cloud
                    .as_ref()
                    .ok_or_else(|| "no cloud".to_string())
                    .and_then(Answer::from_message);
                answers.push((r.frame_id, at, answer));
            }
            Ok(Some(Err(s))) => {
                stream_error = Some(format!("{:?}: {}", s.code(), s.message()));
                break;
            }
            Ok(None) => break,
            Err(_) => {
                stream_error = Some("timed out waiting for the last frames".into());
                break;
            }
        }
    }
    let (slots, dropped, offered) = producer.await.map_err(|e| e.to_string())?;
    // Pair answers with frames in order (the stream answers in order).
    let mut records = Vec::new();
    let mut late_frames = 0;
    let mut out_of_order = 0;
    for (i, (frame, slot)) in slots.iter().enumerate() {
        let Some((id, at, answer)) = answers.get(i) else {
            records.push(Record {
                started_s: slot.duration_since(start).as_secs_f64(),
                latency_s: 0.0,
                status: "unanswered".into(),
                accepted: false,
                check: None,
                retry_after_s: None,
            });
            continue;
        };
        let latency = at.duration_since(*slot);
        if latency > late {
            late_frames += 1;
        }
        let check = match answer {
            Ok(_) if *id != frame.to_string() => {
                out_of_order += 1;
                Err(format!(
                    "frame '{id}' answered in the place of frame {frame}"
                ))
            }
            Ok(a) => check(a, &setup.payload, &setup.reference, setup.tolerance),
            Err(e) => Err(e.clone()),
        };
        records.push(Record {
            started_s: slot.duration_since(start).as_secs_f64(),
            latency_s: latency.as_secs_f64(),
            status: "grpc Ok".into(),
            accepted: true,
            check: Some(check),
            retry_after_s: None,
        });
    }
    let mut report = report(&setup, "stream", "gRPC StreamFrames", 1, start, &records);
    report.extra = json!({
        "fps_offered": a.fps,
        "frames_offered": offered,
        "frames_sent": slots.len(),
        "dropped_at_source": dropped,
        "answered": answers.len().min(slots.len()),
        "unanswered": slots.len().saturating_sub(answers.len()),
        "late": late_frames,
        "late_after_s": late.as_secs_f64(),
        "out_of_order": out_of_order,
        "fps_answered": answers.len() as f64 / start.elapsed().as_secs_f64(),
        "stream_error": stream_error,
    });
    finish(report, &setup)
}

async fn failover(a: FailoverArgs) -> Result<Report, String> {
    let setup = Arc::new(setup(&a.common, false).await?);
    if !(a.kill_after_s > 0.0 && a.kill_after_s < setup.deadline.as_secs_f64()) {
        return Err("--kill-after-s must fall inside the run (--duration-s)".into());
    }
    let start = Instant::now();
    let kill_at = Duration::from_secs_f64(a.kill_after_s);
    let command = a.kill_command.clone();
    let killer = tokio::spawn(async move {
        tokio::time::sleep(kill_at).await;
        let at = start.elapsed().as_secs_f64();
        let status = tokio::process::Command::new("sh")
            .arg("-c")
            .arg(&command)
            .status()
            .await;
        (at, status.map(|s| s.success()).unwrap_or(false))
    });
    let records = closed_loop(&setup, a.concurrency, start).await;
    let (killed_at, kill_ok) = killer.await.map_err(|e| e.to_string())?;
    let mut report = report(
        &setup,
        "failover",
        protocol_name(setup.protocol),
        a.concurrency,
        start,
        &records,
    );
    let before = Latency::of(
        records
            .iter()
            .filter(|r| r.accepted && r.started_s + r.latency_s < killed_at)
            .map(|r| r.latency_s)
            .collect(),
    );
    // Requests in flight at the kill or started within 10 s after it.
    let around: Vec<&Record> = records
        .iter()
        .filter(|r| r.started_s + r.latency_s >= killed_at && r.started_s <= killed_at + 10.0)
        .collect();
    let after = Latency::of(
        around
            .iter()
            .filter(|r| r.accepted)
            .map(|r| r.latency_s)
            .collect(),
    );
    report.extra = json!({
        "kill_command": a.kill_command,
        "killed_at_s": killed_at,
        "kill_succeeded": kill_ok,
        "lost": records.iter().filter(|r| !r.accepted).count(),
        "lost_around_kill": around.iter().filter(|r| !r.accepted).count(),
        "latency_before_kill": before,
        "latency_around_kill": after,
    });
    if !kill_ok {
        eprintln!("warning: the kill command failed; this run did not exercise a failover");
    }
    finish(report, &setup)
}
