//! `GET /api/openapi.json`: the OpenAPI 3 document of this API (kept next to the code; a test
//! checks that it parses and names every route).

use axum::http::header;
use axum::response::IntoResponse;

pub const DOCUMENT: &str = include_str!("openapi.json");

pub async fn document() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], DOCUMENT)
}
