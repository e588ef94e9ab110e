//! The HTTP API's OpenAPI 3.1 document (`GET /openapi.json`).
//!
//! Operations are declared on the handlers (`#[utoipa::path]` in `http.rs`)
//! and registered with their routes by `utoipa_axum`, so a route cannot be
//! served without being described. This module holds what the handlers
//! share: the query parameters of `/filter` and `/v1/jobs`, the error body,
//! the job answer, the document's header, and the served copy.

use std::sync::OnceLock;

use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::openapi::{InfoBuilder, OpenApi, OpenApiBuilder};
use utoipa::{IntoParams, ToSchema};

use super::jobs::JobRecord;

/// The query of `POST /filter` and `POST /v1/jobs`. It only describes them:
/// `query::parse_query` reads the raw query (its own error messages, and
/// unknown parameters refused); a test checks the two agree.
#[derive(IntoParams)]
#[into_params(parameter_in = Query)]
#[allow(dead_code)]
pub struct FilterQuery {
    /// Step size: `auto` (the default: from each patch's estimated noise
    /// level and the model's schedule) or a positive number.
    #[param(example = "auto")]
    pub alpha: Option<String>,
    /// Denoising steps per patch (default: the model's schedule; 0 returns
    /// the cloud unchanged).
    #[param(minimum = 0, maximum = 32)]
    pub iterations: Option<u32>,
    /// Accepted and ignored (the body's bytes and Content-Type decide the format).
    pub format: Option<String>,
    /// What to do with isolated points (statistical outlier test): keep
    /// them (default), `classify` them (LAS/LAZ classification,
    /// `outlier_class`) or `remove` them from the answer.
    #[param(inline)]
    pub outliers: Option<OutlierAction>,
    /// Neighbours of the outlier test.
    #[param(minimum = 1, maximum = 64)]
    pub outlier_k: Option<u32>,
    /// How far beyond the typical neighbour distance a point must be to be an outlier.
    #[param(minimum = 0.0)]
    pub outlier_multiplier: Option<f64>,
    /// The class code `outliers=classify` writes (default 7, ASPRS low noise).
    #[param(minimum = 0, maximum = 255)]
    pub outlier_class: Option<u8>,
    /// Filter only points of these classes (LAS/LAZ), comma-separated, at
    /// most 8 codes; the others are returned as they were.
    #[param(example = "2,6", pattern = r"^[0-9]{1,3}(,[0-9]{1,3}){0,7}$")]
    pub classes: Option<String>,
    /// `displacement`: add a per-point `displacement` attribute (how far
    /// each point moved, in the cloud's units).
    #[param(inline)]
    pub emit: Option<Emit>,
}

/// `outliers=`.
#[derive(ToSchema)]
#[schema(rename_all = "snake_case")]
#[allow(dead_code)]
pub enum OutlierAction {
    Keep,
    Classify,
    Remove,
}

/// `emit=`.
#[derive(ToSchema)]
#[schema(rename_all = "snake_case")]
#[allow(dead_code)]
pub enum Emit {
    Displacement,
}

/// The body of every error answer.
#[derive(Serialize, ToSchema)]
pub struct ErrorBody {
    /// What went wrong, in words meant for the user.
    pub error: String,
    /// `malformed_input` (400), `not_found` (404), `conflict` (409),
    /// `too_large` (413), `unsupported_format` (415), `queue_full` (429),
    /// `internal` (500), `unavailable` (503), `deadline_exceeded` (504).
    pub error_type: String,
}

/// A job as `POST /v1/jobs`, `GET` and `DELETE /v1/jobs/{id}` answer it.
#[derive(Serialize, ToSchema)]
pub struct JobAnswer {
    #[serde(flatten)]
    pub job: JobRecord,
    /// This job's status URL.
    pub url: String,
    /// Where the result is, once the job is done.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub result_url: Option<String>,
}

/// The document's header; the routes add the paths.
pub fn base() -> OpenApi {
    OpenApiBuilder::new()
        .info(
            InfoBuilder::new()
                .title("hybridpf")
                .version(env!("CARGO_PKG_VERSION"))
                .description(Some(
                    "Point-cloud denoising: POST a PLY, LAS, LAZ or PCD cloud to /filter and get \
                     the same file back with every point moved onto the surface, every other \
                     property and the point order unchanged. Large clouds go through the jobs \
                     API. The gRPC service (proto/hybridpf.proto) offers the same on its own port.",
                ))
                .build(),
        )
        .build()
}

static DOCUMENT: OnceLock<String> = OnceLock::new();

/// Keeps the document served at `/openapi.json` (the first one given: every
/// router of a process describes the same API).
pub fn publish(api: &OpenApi) {
    DOCUMENT.get_or_init(|| {
        with_access(api.clone())
            .to_pretty_json()
            .expect("the document serialises")
    });
}

/// The API key as the document declares it: a bearer scheme, and on every
/// operation but those of the open paths an optional requirement (a server
/// started without `--api-key` needs none) with its 401 answer.
fn with_access(mut api: OpenApi) -> OpenApi {
    use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityRequirement, SecurityScheme};
    use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
    api.components
        .get_or_insert_with(Default::default)
        .add_security_scheme(
            "api_key",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
    let unauthenticated = ResponseBuilder::new()
        .description(
            "The server requires an API key (`--api-key`) and the request has none, or one it \
             does not know (`WWW-Authenticate: Bearer`)",
        )
        .content(
            "application/json",
            ContentBuilder::new()
                .schema(Some(Ref::from_schema_name("ErrorBody")))
                .build(),
        )
        .build();
    for (path, item) in api.paths.paths.iter_mut() {
        if super::http::OPEN_PATHS.contains(&path.as_str()) {
            continue;
        }
        for operation in [&mut item.get, &mut item.post, &mut item.delete]
            .into_iter()
            .flatten()
        {
            operation.security = Some(vec![
                SecurityRequirement::default(),
                SecurityRequirement::new("api_key", Vec::<String>::new()),
            ]);
            operation
                .responses
                .responses
                .insert("401".into(), RefOr::T(unauthenticated.clone()));
        }
    }
    api
}

/// The OpenAPI 3.1 description of this API.
#[utoipa::path(
    get,
    path = "/openapi.json",
    tag = "operations",
    responses((status = 200, description = "This document", content_type = "application/json", body = Object))
)]
pub async fn openapi_json() -> Response {
    let body = DOCUMENT.get().cloned().unwrap_or_default();
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}
