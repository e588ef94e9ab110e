//! HTTP (axum): POST /filter, /v1/points, the jobs API, /healthz, /readyz,
//! /metrics, /v1/info, /openapi.json and the viewer's page.

use std::sync::Arc;
use std::time::Instant;

use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, RawQuery, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use http_body_util::BodyExt;
use hybridpf_pointcloud::outliers::OutlierAction;
use hybridpf_pointcloud::ply::ReadLimits;
use hybridpf_pointcloud::{CloudFile, FilterReport, Format};
use tracing::{Instrument, info, info_span, warn};

use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::auth::{ApiKeys, Caller};
use super::errors::ServiceError;
use super::openapi::{self, ErrorBody, FilterQuery, JobAnswer};
use super::query::{ClassList, parse_query};
use super::state::AppState;

/// The HTTP routes, each registered with its OpenAPI operation.
fn routes() -> OpenApiRouter<Arc<AppState>> {
    OpenApiRouter::with_openapi(openapi::base())
        .routes(routes!(filter))
        .routes(routes!(points))
        .routes(routes!(super::viewer::page))
        .routes(routes!(super::viewer::script))
        .routes(routes!(super::viewer::style))
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics))
        .routes(routes!(info_handler))
        .routes(routes!(create_job))
        .routes(routes!(job_status, cancel_job))
        .routes(routes!(job_result))
        .routes(routes!(openapi::openapi_json))
}

/// Who may call what: the API keys, if any are required.
#[derive(Clone)]
pub struct Access {
    pub keys: Option<Arc<ApiKeys>>,
    /// `/metrics` answers without a key.
    pub metrics_public: bool,
}

pub fn router(state: Arc<AppState>, access: Access) -> Router {
    let (router, api) = routes().split_for_parts();
    openapi::publish(&api);
    router
        // Bodies are read in `read_body` under our own limit, chunk by chunk.
        .layer(DefaultBodyLimit::disable())
        .layer(axum::middleware::from_fn_with_state(access, require_key))
        .with_state(state)
}

/// Paths that answer without a key: the probes, and the viewer's page,
/// script and style sheet (static, the same for everyone, holding no data;
/// a browser cannot send a header when it opens a page, so the page asks
/// for the key and sends it on each call it makes).
pub const OPEN_PATHS: [&str; 5] = ["/healthz", "/readyz", "/", "/viewer.js", "/viewer.css"];

fn open_path(path: &str, access: &Access) -> bool {
    OPEN_PATHS.contains(&path) || (path == "/metrics" && access.metrics_public)
}

/// Refuses a call without a valid key (401, `WWW-Authenticate: Bearer`)
/// before any handler runs, and tells the handlers who the caller is.
async fn require_key(
    State(access): State<Access>,
    mut request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let caller = match &access.keys {
        None => Caller::Anyone,
        Some(_) if open_path(request.uri().path(), &access) => Caller::Anyone,
        Some(keys) => {
            let value = request
                .headers()
                .get(header::AUTHORIZATION)
                .map(|v| v.as_bytes());
            match keys.check(value) {
                Ok(caller) => caller,
                Err(e) => {
                    let mut resp = error_response(&e, &super::new_request_id());
                    resp.headers_mut().insert(
                        header::WWW_AUTHENTICATE,
                        HeaderValue::from_static("Bearer realm=\"hybridpf\""),
                    );
                    return resp;
                }
            }
        }
    };
    request.extensions_mut().insert(caller);
    next.run(request).await
}

fn error_response(err: &ServiceError, request_id: &str) -> Response {
    let m = err.mapping();
    let body = ErrorBody {
        error: err.public_message(),
        error_type: m.error_type.to_string(),
    };
    let mut resp = (
        StatusCode::from_u16(m.http).expect("valid status"),
        axum::Json(body),
    )
        .into_response();
    if let Some(seconds) = err.retry_after_s() {
        resp.headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
    }
    if let Ok(v) = HeaderValue::from_str(request_id) {
        resp.headers_mut().insert("x-request-id", v);
    }
    resp
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", tag = "operations",
    responses((status = 200, description = "Alive", body = String, content_type = "text/plain", example = "ok")))]
async fn healthz() -> &'static str {
    "ok"
}

/// Readiness: warmed up and not draining (503 while starting or after SIGTERM).
#[utoipa::path(get, path = "/readyz", tag = "operations", responses(
    (status = 200, description = "Ready", body = String, content_type = "text/plain", example = "ready"),
    (status = 503, description = "Warming up or draining", body = String, content_type = "text/plain", example = "not ready")))]
async fn readyz(State(state): State<Arc<AppState>>) -> Response {
    if state.is_ready() {
        "ready".into_response()
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, "not ready").into_response()
    }
}

/// Prometheus metrics (text exposition format 0.0.4).
#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses((status = 200, description = "Metrics", body = String, content_type = "text/plain; version=0.0.4")))]
async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    let mut text = state.engine.metrics.render();
    // The admission ledger: what autoscaling should follow (queued work in
    // seconds at the measured rate), not CPU.
    let ledger = state.engine.ledger();
    text.push_str(&format!(
        "# HELP hybridpf_queued_patch_steps Patch-steps admitted and not yet answered.\n\
         # TYPE hybridpf_queued_patch_steps gauge\nhybridpf_queued_patch_steps {}\n\
         # HELP hybridpf_seconds_per_patch_step The executor's measured time per patch-step (0 until measured).\n\
         # TYPE hybridpf_seconds_per_patch_step gauge\nhybridpf_seconds_per_patch_step {}\n\
         # HELP hybridpf_predicted_wait_seconds Predicted seconds until the admitted work is done.\n\
         # TYPE hybridpf_predicted_wait_seconds gauge\nhybridpf_predicted_wait_seconds {}\n",
        ledger.queued_patch_steps(),
        ledger.seconds_per_patch_step().unwrap_or(0.0),
        ledger.predicted_drain_s(),
    ));
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response()
}

/// The model, the limits, the patching, the formats and the jobs API of this server.
#[utoipa::path(get, path = "/v1/info", tag = "operations",
    responses((status = 200, description = "What this server runs and accepts", body = Object)))]
async fn info_handler(State(state): State<Arc<AppState>>) -> Response {
    let counts = state.meta.config.parameter_counts();
    let q = state.engine.config();
    axum::Json(serde_json::json!({
        "architecture": state.meta.architecture,
        "preset": state.meta.config.preset,
        "parameters": counts.total,
        "inference_parameters": counts.inference,
        "placeholder": state.meta.placeholder,
        "provenance": state.meta.provenance,
        "backend": state.backend,
        "limits": {
            "max_body_bytes": state.limits.max_body_bytes,
            "max_points": state.limits.max_points,
            "request_timeout_seconds": state.limits.request_timeout.as_secs_f64(),
            "queue_capacity_patches": q.capacity_patches,
            "max_batch_patches": q.max_batch_patches,
        },
        "patching": { "patch_size": q.patch.patch_size, "coverage": q.patch.coverage, "tile_points": state.limits.tile_points },
        "formats": Format::ALL.map(|f| serde_json::json!({ "name": f.name(), "media_type": f.media_type() })),
        "jobs": state.jobs.get().map(|j| j.describe()),
        "iterations": state.meta.default_iterations(),
        "alpha_auto_schedule": state.meta.schedule,
        "noise_estimator": if state.engine.learned_levels() { "learned" } else { "residual" },
    }))
    .into_response()
}

/// Reads the body under `limit` bytes while it streams in: a larger body is
/// refused as soon as it passes the limit, whatever Content-Length claimed.
async fn read_body(body: Body, headers: &HeaderMap, limit: usize) -> Result<Vec<u8>, ServiceError> {
    let too_large = || ServiceError::TooLarge(format!("the body is over the {limit}-byte limit"));
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(too_large());
    }
    let mut body = body;
    let mut out = Vec::with_capacity(declared.unwrap_or(0).min(limit as u64) as usize);
    while let Some(frame) = body.frame().await {
        let frame =
            frame.map_err(|e| ServiceError::Malformed(format!("reading the body failed: {e}")))?;
        if let Ok(data) = frame.into_data() {
            if out.len() + data.len() > limit {
                return Err(too_large());
            }
            out.extend_from_slice(&data);
        }
    }
    Ok(out)
}

/// The format the request's Content-Type names (`None`: the body decides).
fn declared_format(headers: &HeaderMap) -> Result<Option<Format>, ServiceError> {
    let Some(ct) = headers.get(header::CONTENT_TYPE) else {
        return Ok(None);
    };
    let ct = ct
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    Format::from_media_type(&ct).map_err(|()| {
        ServiceError::UnsupportedFormat(format!(
            "content type '{ct}' is not a point cloud we read: use application/octet-stream, {}",
            Format::ALL.map(|f| f.media_type()).join(", ")
        ))
    })
}

/// Denoises a point cloud: the same file comes back, every point moved onto
/// the surface, every other property and the order unchanged.
#[utoipa::path(post, path = "/filter", tag = "filter",
    params(FilterQuery,
        ("x-request-id" = Option<String>, Header, description = "Echoed back; made up when absent")),
    request_body(description = "A point cloud: PLY (ascii or binary), LAS 1.0–1.4, LAZ or PCD v0.7. \
        The bytes decide the format under application/octet-stream; a named type must match them.",
        content(
            (Vec<u8> = "application/octet-stream"),
            (Vec<u8> = "application/ply"),
            (Vec<u8> = "application/vnd.las"),
            (Vec<u8> = "application/vnd.laszip"),
            (Vec<u8> = "application/x-pcd"))),
    responses(
        (status = 200, description = "The filtered cloud, in the request's format and Content-Type",
            content(
                (Vec<u8> = "application/octet-stream"),
                (Vec<u8> = "application/ply"),
                (Vec<u8> = "application/vnd.las"),
                (Vec<u8> = "application/vnd.laszip"),
                (Vec<u8> = "application/x-pcd")),
            headers(
                ("x-point-count" = u64, description = "Points in the answer's input"),
                ("x-queue-time" = f64, description = "Seconds the patches waited for the executor"),
                ("x-inference-time" = f64, description = "Seconds of network time"),
                ("x-total-time" = f64, description = "Seconds from the request to the answer"),
                ("x-noise-level" = f64, description = "With alpha=auto: the cloud's estimated noise level, a fraction of its bounding-sphere radius"),
                ("x-request-id" = String, description = "The request's id"),
                ("x-unmovable-points" = u64, description = "LAS/LAZ: points whose move was under half the file's scale"),
                ("x-outliers" = u64, description = "With outliers=classify|remove: points the outlier test flagged"),
                ("x-removed-points" = u64, description = "With outliers=remove: points left out of the answer"))),
        (status = 400, description = "Malformed cloud or query", body = ErrorBody),
        (status = 413, description = "Over the body, header or point limit", body = ErrorBody),
        (status = 415, description = "Not a format this server reads, or a Content-Type the body contradicts", body = ErrorBody),
        (status = 429, description = "Refused for load: the admitted work would not finish in time",
            body = ErrorBody, headers(("retry-after" = u64, description = "Seconds until the admitted work has drained enough"))),
        (status = 500, description = "Internal error (details in the server log)", body = ErrorBody),
        (status = 503, description = "Not ready, or draining after SIGTERM", body = ErrorBody),
        (status = 504, description = "The request's deadline passed", body = ErrorBody),
    ))]
async fn filter(
    State(state): State<Arc<AppState>>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: Body,
) -> Response {
    let request_id = headers
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .unwrap_or_else(super::new_request_id);
    let span = info_span!("filter", protocol = "http", request_id = %request_id);
    async move {
        let started = Instant::now();
        match handle_filter(&state, query.as_deref(), &headers, body).await {
            Ok(Filtered {
                bytes,
                points,
                timings: t,
                media_type,
                unmovable,
                outliers,
            }) => {
                state.engine.metrics.record_request("http", "ok");
                info!(
                    points,
                    seconds = started.elapsed().as_secs_f64(),
                    "filtered"
                );
                let mut resp = Response::new(Body::from(bytes));
                let h = resp.headers_mut();
                h.insert(header::CONTENT_TYPE, HeaderValue::from_static(media_type));
                if let Some(n) = unmovable {
                    h.insert("x-unmovable-points", HeaderValue::from(n));
                }
                if let Some(r) = outliers {
                    h.insert("x-outliers", HeaderValue::from(r.outliers));
                    h.insert("x-removed-points", HeaderValue::from(r.removed));
                }
                if let Some(level) = t.noise_level
                    && let Ok(v) = HeaderValue::from_str(&format!("{level:.6}"))
                {
                    h.insert("x-noise-level", v);
                }
                for (name, value) in [
                    ("x-queue-time", format!("{:.6}", t.queue)),
                    ("x-inference-time", format!("{:.6}", t.inference)),
                    (
                        "x-total-time",
                        format!("{:.6}", started.elapsed().as_secs_f64()),
                    ),
                    ("x-point-count", points.to_string()),
                    ("x-request-id", request_id.clone()),
                ] {
                    if let Ok(v) = HeaderValue::from_str(&value) {
                        h.insert(name, v);
                    }
                }
                resp
            }
            Err(err) => {
                let m = err.mapping();
                state.engine.metrics.record_request("http", m.error_type);
                if let ServiceError::Internal(detail) = &err {
                    warn!(%detail, "internal error");
                } else {
                    info!(status = m.http, error = %err, "refused");
                }
                error_response(&err, &request_id)
            }
        }
    }
    .instrument(span)
    .await
}

/// Decodes a cloud without filtering it: its positions as little-endian
/// float32 x, y, z (12 bytes a point, in file order, NaN where the file has
/// no point), relative to `x-origin` so that georeferenced coordinates keep
/// their precision. The viewer draws clouds from this, in every format the
/// server reads, with the server's own decoders.
#[utoipa::path(post, path = "/v1/points", tag = "filter",
    params(("origin" = Option<String>, Query,
        description = "x,y,z subtracted from every point (default: the centre of the cloud's bounding box)",
        example = "0,0,0", pattern = r"^[^,]+,[^,]+,[^,]+$")),
    request_body(description = "A point cloud, as for /filter.",
        content(
            (Vec<u8> = "application/octet-stream"),
            (Vec<u8> = "application/ply"),
            (Vec<u8> = "application/vnd.las"),
            (Vec<u8> = "application/vnd.laszip"),
            (Vec<u8> = "application/x-pcd"))),
    responses(
        (status = 200, description = "float32 x, y, z per point, little-endian",
            content((Vec<u8> = "application/octet-stream")),
            headers(
                ("x-point-count" = u64, description = "Points in the cloud"),
                ("x-origin" = String, description = "x,y,z subtracted from every point"),
                ("x-format" = String, description = "The cloud's format (PLY, LAS, LAZ or PCD)"))),
        (status = 400, description = "Malformed cloud or query", body = ErrorBody),
        (status = 413, description = "Over the body, header or point limit", body = ErrorBody),
        (status = 415, description = "Not a format this server reads, or a Content-Type the body contradicts", body = ErrorBody),
        (status = 500, description = "Internal error (details in the server log)", body = ErrorBody),
    ))]
async fn points(
    State(state): State<Arc<AppState>>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: Body,
) -> Response {
    let request_id = super::new_request_id();
    let result = async {
        let declared = declared_format(&headers)?;
        let origin = parse_origin(query.as_deref())?;
        let bytes = read_body(body, &headers, state.limits.max_body_bytes).await?;
        let limits = ReadLimits {
            max_bytes: state.limits.max_body_bytes,
            max_header_bytes: state.limits.max_header_bytes,
            max_points: state.limits.max_points,
        };
        tokio::task::spawn_blocking(move || {
            let cloud = CloudFile::read(&bytes, &limits, declared)?;
            let positions = cloud.positions();
            let origin = origin.unwrap_or_else(|| box_centre(positions));
            let mut out = Vec::with_capacity(positions.len() * 12);
            for p in positions {
                for (c, o) in p.iter().zip(origin) {
                    out.extend_from_slice(&((c - o) as f32).to_le_bytes());
                }
            }
            Ok::<_, ServiceError>((out, positions.len(), origin, cloud.format()))
        })
        .await
        .map_err(|e| ServiceError::Internal(e.to_string()))?
    }
    .await;
    match result {
        Ok((bytes, n, origin, format)) => {
            let mut resp = Response::new(Body::from(bytes));
            let h = resp.headers_mut();
            h.insert(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/octet-stream"),
            );
            h.insert("x-point-count", HeaderValue::from(n));
            h.insert("x-format", HeaderValue::from_static(format.name()));
            if let Ok(v) =
                HeaderValue::from_str(&format!("{},{},{}", origin[0], origin[1], origin[2]))
            {
                h.insert("x-origin", v);
            }
            resp
        }
        Err(e) => error_response(&e, &request_id),
    }
}

/// `origin=x,y,z` (the only parameter of `/v1/points`).
fn parse_origin(query: Option<&str>) -> Result<Option<[f64; 3]>, ServiceError> {
    let mut origin = None;
    for (key, value) in crate::server::query::pairs(query) {
        if key != "origin" {
            return Err(ServiceError::Malformed(format!(
                "unknown query parameter '{key}'"
            )));
        }
        let c: Vec<f64> = value
            .split(',')
            .map(|c| c.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .filter(|c: &Vec<f64>| c.len() == 3)
            .ok_or_else(|| {
                ServiceError::Malformed(format!("origin '{value}' is not three numbers x,y,z"))
            })?;
        origin = Some([c[0], c[1], c[2]]);
    }
    Ok(origin)
}

/// The centre of the finite points' bounding box (0 for none).
fn box_centre(points: &[[f64; 3]]) -> [f64; 3] {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points.iter().filter(|p| p.iter().all(|c| c.is_finite())) {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    std::array::from_fn(|i| {
        if lo[i] <= hi[i] {
            0.5 * (lo[i] + hi[i])
        } else {
            0.0
        }
    })
}

struct Filtered {
    bytes: Vec<u8>,
    points: usize,
    timings: hybridpf_engine::Timings,
    /// The request's own media type, or application/octet-stream where it named none.
    media_type: &'static str,
    /// LAS/LAZ: points whose move was under half the file's scale.
    unmovable: Option<usize>,
    /// Where the outlier test ran: what it found and what went.
    outliers: Option<FilterReport>,
}

async fn handle_filter(
    state: &Arc<AppState>,
    query: Option<&str>,
    headers: &HeaderMap,
    body: Body,
) -> Result<Filtered, ServiceError> {
    let declared = declared_format(headers)?;
    let (options, file) = parse_query(query)?;
    let bytes = read_body(body, headers, state.limits.max_body_bytes).await?;
    let limits = ReadLimits {
        max_bytes: state.limits.max_body_bytes,
        max_header_bytes: state.limits.max_header_bytes,
        max_points: state.limits.max_points,
    };
    // Decoding and the outlier test (a k-d tree over the cloud) run off the
    // async workers.
    let (mut cloud, points, original, selection) = tokio::task::spawn_blocking(move || {
        let mut cloud = CloudFile::read(&bytes, &limits, declared)?;
        let points = cloud.point_count();
        let original = cloud.take_positions();
        let classes = file.classes.as_ref().map(ClassList::as_slice);
        let selection = cloud.select(&original, &file.outliers, classes)?;
        Ok::<_, ServiceError>((cloud, points, original, selection))
    })
    .await
    .map_err(|e| ServiceError::Internal(e.to_string()))??;
    let (to_filter, original) = selection.split(original, file.displacement);
    let (filtered, timings) = if to_filter.is_empty() && file.classes.is_some() {
        // No point of the classes asked for: the file comes back as it was.
        (Vec::new(), Default::default())
    } else {
        state.filter(to_filter, options).await?
    };
    let (written, report) = tokio::task::spawn_blocking(move || {
        let report = cloud.apply_filtered(
            &original,
            &selection,
            filtered,
            &file.outliers,
            file.displacement,
        )?;
        Ok::<_, ServiceError>((cloud.write(None, None)?, report))
    })
    .await
    .map_err(|e| ServiceError::Internal(e.to_string()))??;
    Ok(Filtered {
        bytes: written.bytes,
        points,
        timings,
        media_type: declared.map_or("application/octet-stream", |f| f.media_type()),
        unmovable: written.quantisation.map(|q| q.unmovable),
        outliers: (file.outliers.action != OutlierAction::Keep).then_some(report),
    })
}

fn jobs(state: &AppState) -> Result<&Arc<super::jobs::Jobs>, ServiceError> {
    state.jobs.get().ok_or_else(|| {
        ServiceError::Unavailable(
            "the jobs API is off: its spool directory could not be opened".into(),
        )
    })
}

fn json_response(status: StatusCode, value: serde_json::Value) -> Response {
    (status, axum::Json(value)).into_response()
}

fn job_json(r: &super::jobs::JobRecord) -> serde_json::Value {
    let answer = JobAnswer {
        job: r.clone(),
        url: format!("/v1/jobs/{}", r.id),
        result_url: (r.state == super::jobs::JobState::Done)
            .then(|| format!("/v1/jobs/{}/result", r.id)),
    };
    serde_json::to_value(answer).unwrap_or_default()
}

/// Submits a cloud as a job (the body and query of `/filter`): answered at
/// once with 202; the cloud is filtered tile by tile in the background.
#[utoipa::path(post, path = "/v1/jobs", tag = "jobs",
    params(FilterQuery),
    request_body(description = "A point cloud: PLY (ascii or binary), LAS 1.0–1.4, LAZ or PCD v0.7. \
        The bytes decide the format under application/octet-stream; a named type must match them.",
        content(
            (Vec<u8> = "application/octet-stream"),
            (Vec<u8> = "application/ply"),
            (Vec<u8> = "application/vnd.las"),
            (Vec<u8> = "application/vnd.laszip"),
            (Vec<u8> = "application/x-pcd"))),
    responses(
        (status = 202, description = "Accepted", body = JobAnswer,
            headers(("location" = String, description = "The job's status URL"))),
        (status = 400, description = "Malformed query", body = ErrorBody),
        (status = 413, description = "Over the spool's quota or the job size limit", body = ErrorBody),
        (status = 415, description = "A Content-Type this server does not read", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody),
        (status = 503, description = "Not ready, or the jobs API is off", body = ErrorBody),
    ))]
async fn create_job(
    State(state): State<Arc<AppState>>,
    axum::Extension(caller): axum::Extension<Caller>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: Body,
) -> Response {
    let request_id = super::new_request_id();
    let result = async {
        if !state.is_ready() {
            return Err(ServiceError::Unavailable("the server is not ready".into()));
        }
        let jobs = jobs(&state)?;
        // Refuse what /filter would refuse before spooling anything.
        let declared = declared_format(&headers)?;
        parse_query(query.as_deref())?;
        let media_type = declared.map(|f| f.media_type().to_string());
        let len = headers
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok());
        jobs.submit(
            query.unwrap_or_default(),
            media_type,
            len,
            body,
            caller.owner(),
        )
        .await
    }
    .await;
    match result {
        Ok(record) => {
            info!(id = %record.id, bytes = record.input_bytes, "job accepted");
            let mut resp = json_response(StatusCode::ACCEPTED, job_json(&record));
            if let Ok(v) = HeaderValue::from_str(&format!("/v1/jobs/{}", record.id)) {
                resp.headers_mut().insert(header::LOCATION, v);
            }
            resp
        }
        Err(e) => error_response(&e, &request_id),
    }
}

/// A job's state and progress.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "The job's id")),
    responses(
        (status = 200, description = "The job", body = JobAnswer),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 503, description = "The jobs API is off", body = ErrorBody),
    ))]
async fn job_status(
    State(state): State<Arc<AppState>>,
    axum::Extension(caller): axum::Extension<Caller>,
    axum::extract::Path(id): axum::extract::Path<String>,
) -> Response {
    match jobs(&state).and_then(|j| {
        j.get(&id, &caller)
            .ok_or_else(|| ServiceError::NotFound(format!("no job '{id}'")))
    }) {
        Ok(r) => json_response(StatusCode::OK, job_json(&r)),
        Err(e) => error_response(&e, &super::new_request_id()),
    }
}

/// Cancels a job (a finished one stays as it is) and answers its state.
#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs",
    params(("id" = String, Path, description = "The job's id")),
    responses(
        (status = 200, description = "The job", body = JobAnswer),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 503, description = "The jobs API is off", body = ErrorBody),
    ))]
async fn cancel_job(
    State(state): State<Arc<AppState>>,
    axum::Extension(caller): axum::Extension<Caller>,
    axum::extract::Path(id): axum::extract::Path<String>,
) -> Response {
    match jobs(&state).and_then(|j| {
        j.cancel(&id, &caller)
            .ok_or_else(|| ServiceError::NotFound(format!("no job '{id}'")))
    }) {
        Ok(r) => json_response(StatusCode::OK, job_json(&r)),
        Err(e) => error_response(&e, &super::new_request_id()),
    }
}

/// A finished job's filtered cloud, in the submitted Content-Type.
#[utoipa::path(get, path = "/v1/jobs/{id}/result", tag = "jobs",
    params(("id" = String, Path, description = "The job's id")),
    responses(
        (status = 200, description = "The filtered cloud",
            content(
                (Vec<u8> = "application/octet-stream"),
                (Vec<u8> = "application/ply"),
                (Vec<u8> = "application/vnd.las"),
                (Vec<u8> = "application/vnd.laszip"),
                (Vec<u8> = "application/x-pcd"))),
        (status = 409, description = "Not done (queued, running, failed or cancelled)", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 503, description = "The jobs API is off", body = ErrorBody),
    ))]
async fn job_result(
    State(state): State<Arc<AppState>>,
    axum::Extension(caller): axum::Extension<Caller>,
    axum::extract::Path(id): axum::extract::Path<String>,
) -> Response {
    let result = match jobs(&state) {
        Ok(j) => {
            let j = j.clone();
            tokio::task::spawn_blocking(move || j.result(&id, &caller))
                .await
                .unwrap_or_else(|e| Err(ServiceError::Internal(e.to_string())))
        }
        Err(e) => Err(e),
    };
    match result {
        Ok((bytes, media_type)) => {
            let mut resp = Response::new(Body::from(bytes));
            if let Ok(v) = HeaderValue::from_str(&media_type) {
                resp.headers_mut().insert(header::CONTENT_TYPE, v);
            }
            resp
        }
        Err(e) => error_response(&e, &super::new_request_id()),
    }
}
