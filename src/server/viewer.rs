//! The web viewer: one page, its script and its style sheet, compiled into
//! the binary (no CDN, no build step). The page draws clouds with WebGL2
//! from `/v1/points` and filters them through `/filter` or the jobs API.

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

const PAGE: &str = include_str!("viewer/index.html");
const SCRIPT: &str = include_str!("viewer/viewer.js");
const STYLE: &str = include_str!("viewer/viewer.css");

/// Only the page's own script, style and the blobs it makes; nothing from
/// anywhere else, nothing inline.
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
     connect-src 'self'; img-src 'self' data: blob:; base-uri 'none'; form-action 'none'; \
     frame-ancestors 'none'";

fn asset(body: &'static str, content_type: &'static str) -> Response {
    let mut resp = body.into_response();
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    // The assets change with the binary: revalidate rather than cache stale.
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    resp
}

/// The viewer: open or drop a cloud, see it filtered.
#[utoipa::path(get, path = "/", tag = "viewer",
    responses((status = 200, description = "The viewer's page", body = String, content_type = "text/html")))]
pub async fn page() -> Response {
    asset(PAGE, "text/html; charset=utf-8")
}

/// The viewer's script.
#[utoipa::path(get, path = "/viewer.js", tag = "viewer",
    responses((status = 200, description = "The viewer's script", body = String, content_type = "text/javascript")))]
pub async fn script() -> Response {
    asset(SCRIPT, "text/javascript; charset=utf-8")
}

/// The viewer's style sheet.
#[utoipa::path(get, path = "/viewer.css", tag = "viewer",
    responses((status = 200, description = "The viewer's style sheet", body = String, content_type = "text/css")))]
pub async fn style() -> Response {
    asset(STYLE, "text/css; charset=utf-8")
}
