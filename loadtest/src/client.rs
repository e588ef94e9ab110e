//! One request over each protocol, timed, with its outcome classified.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use tonic::transport::Channel;

use crate::check::Answer;
use crate::payload::Payload;
use crate::pb;
use crate::pb::denoiser_client::DenoiserClient;
use tonic::service::interceptor::InterceptedService;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// HTTP `POST /filter` with a PLY body.
    Http,
    /// gRPC `Filter` (one message).
    Grpc,
    /// gRPC `FilterChunked` (header, then 1 MiB data chunks).
    Chunked,
}

/// What one request came to.
pub struct Outcome {
    /// "http 200", "grpc Ok", "grpc ResourceExhausted", "transport: …".
    pub status: String,
    pub accepted: bool,
    pub latency: Duration,
    pub answer: Option<Result<Answer, String>>,
    /// HTTP Retry-After on a 429, seconds.
    pub retry_after: Option<f64>,
}

/// The gRPC client, sending the API key (when there is one) on every call.
pub type Grpc = DenoiserClient<InterceptedService<Channel, WithKey>>;

#[derive(Clone)]
pub struct Clients {
    pub http: reqwest::Client,
    pub filter_url: String,
    pub grpc: Option<Grpc>,
}

/// Adds `authorization: Bearer KEY` to a gRPC call's metadata.
#[derive(Clone)]
pub struct WithKey(Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>);

impl tonic::service::Interceptor for WithKey {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

/// Bytes a gRPC message may carry either way (the service's default limit).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;
const CHUNK_BYTES: usize = 1 << 20;

impl Clients {
    pub async fn connect(
        http_base: &str,
        grpc: Option<&str>,
        api_key: Option<&str>,
    ) -> Result<Self, String> {
        let bearer = api_key.map(|k| format!("Bearer {k}"));
        let mut headers = reqwest::header::HeaderMap::new();
        if let Some(b) = &bearer {
            let mut value = reqwest::header::HeaderValue::from_str(b)
                .map_err(|_| "the API key must be printable ASCII".to_string())?;
            value.set_sensitive(true);
            headers.insert(reqwest::header::AUTHORIZATION, value);
        }
        let metadata = bearer
            .map(|b| {
                b.parse()
                    .map_err(|_| "the API key must be printable ASCII".to_string())
            })
            .transpose()?;
        let http = reqwest::Client::builder()
            .pool_max_idle_per_host(64)
            .default_headers(headers)
            .build()
            .map_err(|e| e.to_string())?;
        let grpc = match grpc {
            Some(addr) => {
                let channel = Channel::from_shared(format!("http://{addr}"))
                    .map_err(|e| e.to_string())?
                    .connect_timeout(Duration::from_secs(3))
                    .connect_lazy();
                Some(
                    DenoiserClient::with_interceptor(channel, WithKey(metadata))
                        .max_decoding_message_size(MAX_MESSAGE_BYTES)
                        .max_encoding_message_size(MAX_MESSAGE_BYTES),
                )
            }
            None => None,
        };
        Ok(Self {
            http,
            filter_url: format!("{}/filter", http_base.trim_end_matches('/')),
            grpc,
        })
    }

    pub async fn send(&self, protocol: Protocol, payload: &Payload, frame_id: &str) -> Outcome {
        let started = Instant::now();
        match protocol {
            Protocol::Http => self.http_filter(payload, started).await,
            Protocol::Grpc => self.grpc_filter(payload, frame_id, started).await,
            Protocol::Chunked => self.grpc_chunked(payload, frame_id, started).await,
        }
    }

    async fn http_filter(&self, payload: &Payload, started: Instant) -> Outcome {
        let sent = self
            .http
            .post(&self.filter_url)
            .header("content-type", "application/octet-stream")
            .body(payload.ply.clone())
            .send()
            .await;
        let response = match sent {
            Ok(r) => r,
            Err(e) => return transport(started, reqwest_kind(&e)),
        };
        let status = response.status();
        let retry_after = response
            .headers()
            .get("retry-after")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse().ok());
        let body = response.bytes().await;
        let latency = started.elapsed();
        let accepted = status.is_success();
        Outcome {
            status: format!("http {}", status.as_u16()),
            accepted,
            latency,
            answer: accepted.then(|| match body {
                Ok(b) => Answer::from_ply(&b),
                Err(e) => Err(format!("reading the body: {e}")),
            }),
            retry_after,
        }
    }

    fn grpc_client(&self) -> Grpc {
        self.grpc.clone().expect("gRPC scenarios need --grpc")
    }

    async fn grpc_filter(&self, payload: &Payload, frame_id: &str, started: Instant) -> Outcome {
        let request = pb::FilterRequest {
            frame_id: frame_id.into(),
            cloud: Some(payload.cloud.clone()),
            options: None,
        };
        match self.grpc_client().filter(request).await {
            Ok(r) => {
                let latency = started.elapsed();
                let r = r.into_inner();
                Outcome {
                    status: "grpc Ok".into(),
                    accepted: true,
                    latency,
                    answer: Some(match r.cloud {
                        Some(c) if r.frame_id == frame_id => Answer::from_message(&c),
                        Some(_) => Err(format!("frame id '{}' for '{frame_id}'", r.frame_id)),
                        None => Err("no cloud in the answer".into()),
                    }),
                    retry_after: None,
                }
            }
            Err(s) => grpc_status(started, &s),
        }
    }

    async fn grpc_chunked(&self, payload: &Payload, frame_id: &str, started: Instant) -> Outcome {
        let mut header_cloud = payload.cloud.clone();
        let mut data: Vec<u8> = header_cloud.positions.to_vec();
        for a in &mut header_cloud.attributes {
            data.extend_from_slice(&a.data);
            a.data = Default::default();
        }
        header_cloud.positions = Default::default();
        let mut chunks = vec![pb::CloudChunk {
            part: Some(pb::cloud_chunk::Part::Header(pb::ChunkHeader {
                frame_id: frame_id.into(),
                cloud: Some(header_cloud),
                options: None,
                timings: None,
            })),
        }];
        chunks.extend(data.chunks(CHUNK_BYTES).map(|c| pb::CloudChunk {
            part: Some(pb::cloud_chunk::Part::Data(c.to_vec().into())),
        }));
        let mut stream = match self
            .grpc_client()
            .filter_chunked(futures_util::stream::iter(chunks))
            .await
        {
            Ok(r) => r.into_inner(),
            Err(s) => return grpc_status(started, &s),
        };
        let mut header: Option<pb::ChunkHeader> = None;
        let mut bytes = Vec::new();
        while let Some(chunk) = stream.next().await {
            match chunk {
                Ok(pb::CloudChunk {
                    part: Some(pb::cloud_chunk::Part::Header(h)),
                }) if header.is_none() => header = Some(h),
                Ok(pb::CloudChunk {
                    part: Some(pb::cloud_chunk::Part::Data(d)),
                }) if header.is_some() => bytes.extend_from_slice(&d),
                Ok(_) => {
                    return Outcome {
                        status: "grpc Ok".into(),
                        accepted: true,
                        latency: started.elapsed(),
                        answer: Some(Err("chunks out of order".into())),
                        retry_after: None,
                    };
                }
                Err(s) => return grpc_status(started, &s),
            }
        }
        let latency = started.elapsed();
        let answer = match header.and_then(|h| h.cloud) {
            None => Err("no header chunk".into()),
            Some(mut cloud) => {
                let width = if cloud.positions_f64 { 24 } else { 12 };
                let mut offset = (cloud.num_points as usize * width).min(bytes.len());
                cloud.positions = bytes[..offset].to_vec().into();
                let mut short = false;
                for a in &mut cloud.attributes {
                    let size = crate::scalar_size(a.r#type).unwrap_or(0)
                        * a.components.max(1) as usize
                        * cloud.num_points as usize;
                    let end = (offset + size).min(bytes.len());
                    short |= end - offset != size;
                    a.data = bytes[offset..end].to_vec().into();
                    offset = end;
                }
                if short || offset != bytes.len() {
                    Err(format!(
                        "{} data bytes do not match the header",
                        bytes.len()
                    ))
                } else {
                    Answer::from_message(&cloud)
                }
            }
        };
        Outcome {
            status: "grpc Ok".into(),
            accepted: true,
            latency,
            answer: Some(answer),
            retry_after: None,
        }
    }
}

fn reqwest_kind(e: &reqwest::Error) -> &'static str {
    if e.is_connect() {
        "connect error"
    } else if e.is_timeout() {
        "timeout"
    } else if e.is_body() || e.is_decode() {
        "body error"
    } else {
        "request error"
    }
}

fn transport(started: Instant, kind: &str) -> Outcome {
    Outcome {
        status: format!("transport: {kind}"),
        accepted: false,
        latency: started.elapsed(),
        answer: None,
        retry_after: None,
    }
}

fn grpc_status(started: Instant, s: &tonic::Status) -> Outcome {
    Outcome {
        status: format!("grpc {:?}", s.code()),
        accepted: false,
        latency: started.elapsed(),
        answer: None,
        retry_after: None,
    }
}
