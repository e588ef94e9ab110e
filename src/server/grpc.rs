//! gRPC (tonic): `hybridpf.v1.Denoiser` with unary, frame-streaming and
//! chunked calls, standard health and reflection.

use std::pin::Pin;
use std::sync::Arc;

use futures_util::{Stream, StreamExt};
use hybridpf_engine::Timings;
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::{Request, Response, Status, Streaming};
use tracing::{Instrument, info, info_span};

use hybridpf_pointcloud::cloud::dist2;
use hybridpf_pointcloud::outliers::{OutlierAction, OutlierOptions, inliers, merge_inliers};

use super::auth::ApiKeys;
use super::errors::ServiceError;
use super::state::{AppState, FilterOptions};
use tonic::service::interceptor::InterceptedService;

use hybridpf_proto::cloud::{ChunkLayout, MessageError, decode_positions, encode_positions};
use hybridpf_proto::pb;

use pb::denoiser_server::{Denoiser, DenoiserServer};
use pb::{CloudChunk, FilterRequest, FilterResponse, cloud_chunk};

/// Bytes per chunk the server sends back on FilterChunked.
pub const CHUNK_BYTES: usize = 1 << 20;

/// Largest declared size of one point on FilterChunked (positions and attributes).
pub const MAX_BYTES_PER_POINT: u64 = 1024;

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Self {
        let mut status = Status::new(e.mapping().grpc, e.public_message());
        if let Some(seconds) = e.retry_after_s() {
            // As HTTP's Retry-After, and gRPC's own retry pushback.
            let meta = status.metadata_mut();
            meta.insert("retry-after", seconds.into());
            meta.insert("grpc-retry-pushback-ms", (seconds * 1000).into());
        }
        status
    }
}

impl From<MessageError> for ServiceError {
    fn from(e: MessageError) -> Self {
        match e {
            MessageError::TooLarge(m) => ServiceError::TooLarge(m),
            MessageError::Malformed(m) => ServiceError::Malformed(m),
        }
    }
}

fn options(o: Option<&pb::FilterOptions>) -> FilterOptions {
    FilterOptions {
        alpha: o.and_then(|o| o.alpha).filter(|a| *a != 0.0),
        iterations: o.and_then(|o| o.iterations),
    }
}

/// The outlier and displacement options of a request, validated.
fn file_options(o: Option<&pb::FilterOptions>) -> Result<(OutlierOptions, bool), ServiceError> {
    let mut out = OutlierOptions::default();
    let Some(o) = o else {
        return Ok((out, false));
    };
    out.action = match pb::OutlierAction::try_from(o.outliers) {
        Ok(pb::OutlierAction::Unspecified | pb::OutlierAction::Keep) => OutlierAction::Keep,
        Ok(pb::OutlierAction::Classify) => OutlierAction::Classify,
        Ok(pb::OutlierAction::Remove) => OutlierAction::Remove,
        Err(_) => {
            return Err(ServiceError::Malformed(format!(
                "outliers {} is not an OutlierAction",
                o.outliers
            )));
        }
    };
    if let Some(k) = o.outlier_k {
        if !(1..=64).contains(&k) {
            return Err(ServiceError::Malformed(format!(
                "outlier_k {k} is not 1 to 64"
            )));
        }
        out.test.k = k as usize;
    }
    if let Some(m) = o.outlier_multiplier {
        if !(m.is_finite() && m >= 0.0) {
            return Err(ServiceError::Malformed(format!(
                "outlier_multiplier {m} is not a non-negative number"
            )));
        }
        out.test.multiplier = m as f64;
    }
    if let Some(c) = o.outlier_class {
        out.class = u8::try_from(c)
            .map_err(|_| ServiceError::Malformed(format!("outlier_class {c} is not 0 to 255")))?;
    }
    Ok((out, o.emit_displacement))
}

/// Classifies or removes the flagged points of a message cloud's attributes
/// (positions are handled by the caller).
fn apply_outliers(cloud: &mut pb::Cloud, flags: &[bool], options: &OutlierOptions) {
    match options.action {
        OutlierAction::Keep => {}
        OutlierAction::Classify => {
            let existing = cloud.attributes.iter_mut().find(|a| {
                a.name == "classification"
                    && a.r#type == pb::ScalarType::Uint8 as i32
                    && a.components <= 1
            });
            match existing {
                Some(a) => {
                    let mut data = a.data.to_vec();
                    for (i, _) in flags.iter().enumerate().filter(|(_, f)| **f) {
                        data[i] = options.class;
                    }
                    a.data = data.into();
                }
                None => cloud.attributes.push(pb::Attribute {
                    name: "classification".into(),
                    r#type: pb::ScalarType::Uint8 as i32,
                    components: 1,
                    data: flags
                        .iter()
                        .map(|&f| if f { options.class } else { 0 })
                        .collect::<Vec<u8>>()
                        .into(),
                }),
            }
        }
        OutlierAction::Remove => {
            for a in &mut cloud.attributes {
                let width = a.data.len() / flags.len().max(1);
                let kept: Vec<u8> = a
                    .data
                    .chunks_exact(width.max(1))
                    .zip(flags)
                    .filter(|(_, f)| !**f)
                    .flat_map(|(c, _)| c.iter().copied())
                    .collect();
                a.data = kept.into();
            }
            cloud.num_points = flags.iter().filter(|f| !**f).count() as u32;
        }
    }
}

fn timings(t: &Timings) -> pb::Timings {
    pb::Timings {
        queue_seconds: t.queue,
        inference_seconds: t.inference,
        total_seconds: t.total,
    }
}

pub struct DenoiserService {
    state: Arc<AppState>,
    stream_window: usize,
}

impl DenoiserService {
    async fn filter_one(
        state: &AppState,
        req: FilterRequest,
    ) -> Result<FilterResponse, ServiceError> {
        let cloud = req
            .cloud
            .ok_or_else(|| ServiceError::Malformed("the request has no cloud".into()))?;
        let points = decode_positions(&cloud, state.limits.max_points)?;
        let (outliers, displacement) = file_options(req.options.as_ref())?;
        let (points, flags) = if outliers.action == OutlierAction::Keep {
            (points, None)
        } else {
            tokio::task::spawn_blocking(move || {
                let flags = outliers.flag(&points);
                (points, flags)
            })
            .await
            .map_err(|e| ServiceError::Internal(e.to_string()))?
        };
        // The originals are needed only to merge around outliers or to
        // measure displacements; otherwise they go to the filter uncopied.
        let (to_filter, points) = match &flags {
            Some(f) => (inliers(&points, f), points),
            None if displacement => (points.clone(), points),
            None => (points, Vec::new()),
        };
        let (filtered, t) = state
            .filter(to_filter, options(req.options.as_ref()))
            .await?;
        let mut positions = match &flags {
            Some(f) => {
                let mut p = points.clone();
                merge_inliers(&mut p, f, &filtered);
                p
            }
            None => filtered,
        };
        let mut out = cloud;
        if displacement {
            let moved: Vec<u8> = positions
                .iter()
                .zip(&points)
                .flat_map(|(a, b)| (dist2(a, b).sqrt() as f32).to_le_bytes())
                .collect();
            out.attributes.push(pb::Attribute {
                name: "displacement".into(),
                r#type: pb::ScalarType::Float32 as i32,
                components: 1,
                data: moved.into(),
            });
        }
        if let Some(f) = &flags {
            apply_outliers(&mut out, f, &outliers);
            if outliers.action == OutlierAction::Remove {
                positions = inliers(&positions, f);
            }
        }
        out.positions = encode_positions(&positions, out.positions_f64).into();
        Ok(FilterResponse {
            frame_id: req.frame_id,
            cloud: Some(out),
            timings: Some(timings(&t)),
        })
    }

    fn record(state: &AppState, r: &Result<impl Sized, ServiceError>) {
        let outcome = match r {
            Ok(_) => "ok",
            Err(e) => e.mapping().error_type,
        };
        state.engine.metrics.record_request("grpc", outcome);
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl Denoiser for DenoiserService {
    async fn filter(
        &self,
        request: Request<FilterRequest>,
    ) -> Result<Response<FilterResponse>, Status> {
        let span = info_span!("filter", protocol = "grpc", request_id = %super::new_request_id());
        let state = self.state.clone();
        async move {
            let r = Self::filter_one(&state, request.into_inner()).await;
            Self::record(&state, &r);
            let resp = r?;
            let t = resp.timings.unwrap_or_default();
            let mut response = Response::new(resp);
            for (k, v) in [
                ("x-queue-time", t.queue_seconds),
                ("x-inference-time", t.inference_seconds),
                ("x-total-time", t.total_seconds),
            ] {
                if let Ok(v) = format!("{v:.6}").parse() {
                    response.metadata_mut().insert(k, v);
                }
            }
            info!("filtered");
            Ok(response)
        }
        .instrument(span)
        .await
    }

    type StreamFramesStream = BoxStream<FilterResponse>;

    async fn stream_frames(
        &self,
        request: Request<Streaming<FilterRequest>>,
    ) -> Result<Response<Self::StreamFramesStream>, Status> {
        let state = self.state.clone();
        let window = self.stream_window.max(1);
        // `buffered` keeps at most `window` frames in flight and yields them in order.
        let out = request
            .into_inner()
            .map(move |frame| {
                let state = state.clone();
                async move {
                    let frame = frame?;
                    let r = Self::filter_one(&state, frame).await;
                    Self::record(&state, &r);
                    r.map_err(Status::from)
                }
            })
            .buffered(window);
        Ok(Response::new(Box::pin(out)))
    }

    type FilterChunkedStream = BoxStream<CloudChunk>;

    async fn filter_chunked(
        &self,
        request: Request<Streaming<CloudChunk>>,
    ) -> Result<Response<Self::FilterChunkedStream>, Status> {
        let state = self.state.clone();
        let mut incoming = request.into_inner();
        let header = match incoming.next().await {
            Some(Ok(CloudChunk {
                part: Some(cloud_chunk::Part::Header(h)),
            })) => h,
            Some(Ok(_)) => {
                return Err(
                    ServiceError::Malformed("the first chunk must be the header".into()).into(),
                );
            }
            Some(Err(s)) => return Err(s),
            None => return Err(ServiceError::Malformed("no chunks".into()).into()),
        };
        let mut cloud = header
            .cloud
            .clone()
            .ok_or_else(|| Status::invalid_argument("the header has no cloud"))?;
        let layout = ChunkLayout::of(&cloud, state.limits.max_points, MAX_BYTES_PER_POINT)
            .map_err(ServiceError::from)?;
        let expected = layout.total;
        // Grows with the data actually received, from a modest start.
        let mut data = Vec::with_capacity(expected.min(16 << 20) as usize);
        while let Some(chunk) = incoming.next().await {
            match chunk?.part {
                Some(cloud_chunk::Part::Data(bytes)) => {
                    if data.len() as u64 + bytes.len() as u64 > expected {
                        return Err(ServiceError::Malformed(format!(
                            "more data than the header declares ({expected} bytes)"
                        ))
                        .into());
                    }
                    data.extend_from_slice(&bytes);
                }
                _ => return Err(ServiceError::Malformed("a second header chunk".into()).into()),
            }
        }
        if data.len() as u64 != expected {
            return Err(ServiceError::Malformed(format!(
                "got {} data bytes, the header declares {expected}",
                data.len()
            ))
            .into());
        }
        layout
            .assemble(&mut cloud, &data)
            .map_err(ServiceError::from)?;
        drop(data);
        let request = FilterRequest {
            frame_id: header.frame_id.clone(),
            cloud: Some(cloud),
            options: header.options,
        };
        let r = Self::filter_one(&state, request).await;
        Self::record(&state, &r);
        let resp = r?;
        let mut cloud = resp.cloud.expect("filter_one returns a cloud");
        let mut payload: Vec<u8> = cloud.positions.to_vec();
        for a in &mut cloud.attributes {
            payload.extend_from_slice(&a.data);
            a.data = Default::default();
        }
        cloud.positions = Default::default();
        let head = CloudChunk {
            part: Some(cloud_chunk::Part::Header(pb::ChunkHeader {
                frame_id: resp.frame_id,
                cloud: Some(cloud),
                options: header.options,
                timings: resp.timings,
            })),
        };
        let chunks: Vec<Result<CloudChunk, Status>> = std::iter::once(Ok(head))
            .chain(payload.chunks(CHUNK_BYTES).map(|c| {
                Ok(CloudChunk {
                    part: Some(cloud_chunk::Part::Data(c.to_vec().into())),
                })
            }))
            .collect();
        Ok(Response::new(Box::pin(futures_util::stream::iter(chunks))))
    }
}

/// Serves gRPC on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: TcpListener,
    state: Arc<AppState>,
    max_message_bytes: usize,
    stream_window: usize,
    keys: Option<Arc<ApiKeys>>,
    tls: Option<tonic::transport::ServerTlsConfig>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), String> {
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter
        .set_serving::<DenoiserServer<DenoiserService>>()
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| e.to_string())?;
    let service = DenoiserServer::new(DenoiserService {
        state: state.clone(),
        stream_window,
    })
    .max_decoding_message_size(max_message_bytes)
    .max_encoding_message_size(max_message_bytes);
    let watcher_state = state.clone();
    let watcher_reporter = reporter.clone();
    // Health follows readiness: NOT_SERVING once draining starts.
    tokio::spawn(async move {
        loop {
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            if !watcher_state.is_ready() {
                watcher_reporter
                    .set_not_serving::<DenoiserServer<DenoiserService>>()
                    .await;
                break;
            }
        }
    });
    let mut server = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        server = server.tls_config(tls).map_err(|e| e.to_string())?;
    }
    // Health answers without a key, as /healthz does; the Denoiser and
    // reflection (which describes the API) need one when keys are set.
    server
        .add_service(health)
        .add_service(InterceptedService::new(reflection, KeyCheck(keys.clone())))
        .add_service(InterceptedService::new(service, KeyCheck(keys)))
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown)
        .await
        .map_err(|e| e.to_string())
}

/// Refuses a call without a valid key in its `authorization` metadata
/// (UNAUTHENTICATED) before the service sees it.
#[derive(Clone)]
struct KeyCheck(Option<Arc<ApiKeys>>);

impl tonic::service::Interceptor for KeyCheck {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(keys) = &self.0 else {
            return Ok(request);
        };
        let value = request
            .metadata()
            .get("authorization")
            .map(|v| v.as_bytes());
        keys.check(value).map_err(Status::from)?;
        Ok(request)
    }
}
