//! `GET /api/openapi.json`: the OpenAPI 3 document of this API, kept next to the code (a test
//! checks that it names every route, and `scripts/fuzz-api.sh` fuzzes the server from it). The
//! server fills in the names of the scenarios it can start.

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::ApiState;
use crate::config::overrides::{MAX_DURATION_S, MAX_SERVED_TIME_SCALE, MIN_TIME_SCALE};

pub const DOCUMENT: &str = include_str!("openapi.json");

/// The document with `scenario`'s names as an enum: the shipped ones and the server's own.
pub fn served<'a>(scenarios: impl Iterator<Item = &'a String>) -> anyhow::Result<String> {
    let mut doc: serde_json::Value = serde_json::from_str(DOCUMENT)?;
    let names: Vec<serde_json::Value> = scenarios.map(|n| serde_json::Value::String(n.clone())).collect();
    let by_name = doc
        .pointer_mut("/components/schemas/StartMission/properties/scenario/oneOf/0")
        .and_then(|v| v.as_object_mut())
        .ok_or_else(|| anyhow::anyhow!("openapi.json: StartMission.scenario has no name branch"))?;
    by_name.insert("enum".into(), serde_json::Value::Array(names));
    // The limits are the server's own constants, so the document cannot drift from them.
    for (pointer, limit) in [
        ("/components/schemas/StartMission/properties/time_scale", MAX_SERVED_TIME_SCALE),
        ("/components/schemas/StartMission/properties/duration_s", MAX_DURATION_S),
        ("/components/schemas/ReplayMission/properties/time_scale", MAX_SERVED_TIME_SCALE),
        ("/components/schemas/ReplayDataset/properties/time_scale", MAX_SERVED_TIME_SCALE),
    ] {
        let field = doc
            .pointer_mut(pointer)
            .and_then(|v| v.as_object_mut())
            .ok_or_else(|| anyhow::anyhow!("openapi.json: no {pointer}"))?;
        field.insert("maximum".into(), limit.into());
        if pointer.ends_with("/time_scale") {
            field.insert("minimum".into(), MIN_TIME_SCALE.into());
        }
    }
    let rate = doc
        .pointer_mut("/paths/~1api~1stream/get/parameters")
        .and_then(|v| v.as_array_mut())
        .and_then(|ps| ps.iter_mut().find(|p| p["name"] == "rate_hz"))
        .and_then(|p| p["schema"].as_object_mut())
        .ok_or_else(|| anyhow::anyhow!("openapi.json: the stream has no rate_hz"))?;
    rate.insert("maximum".into(), super::stream::MAX_RATE_HZ.into());
    Ok(serde_json::to_string(&doc)?)
}

pub async fn document(State(state): State<ApiState>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], state.openapi().to_owned())
}
