//! What a finished mission leaves: its tracks (from the mission store) and its recording (the
//! MCAP file), each served once the mission has ended, and the recording replayed as a mission.

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;

use std::sync::Arc;

use serde::Deserialize;

use super::auth::{Authorized, CanRead};
use super::error::ApiError;
use super::extract::StrictJson;
use super::launch::{launch, refuse_if_busy};
use super::rest::{find_mission, mission_id};
use super::ApiState;
use crate::actors::mission::{MissionMsg, MissionRequest};
use crate::actors::supervisor::MissionRecord;
use crate::config::overrides::{Overrides, TimeScale};
use crate::drivers::recorded::playback::Recording;
use crate::store::MissionTracks;

/// Mission `raw`, if it has ended; while it runs, 409 saying that its `what` comes when it has.
async fn ended_mission(state: &ApiState, raw: &str, what: &str) -> Result<MissionRecord, ApiError> {
    let id = mission_id(raw)?;
    let record = find_mission(state, id).await?;
    if !record.state.is_finished() {
        return Err(ApiError::conflict(format!(
            "mission {id} is still {:?}: its {what} can be had once it has ended",
            record.state
        )));
    }
    Ok(record)
}

/// `GET /api/missions/{id}/tracks`: a finished mission's tracks from the store, a running one's
/// so far from the mission itself (409 in the moment it ends: they are on their way to the store).
pub async fn mission_tracks(
    _: CanRead,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
) -> Result<Json<MissionTracks>, ApiError> {
    let id = mission_id(&raw)?;
    let record = find_mission(&state, id).await?;
    if !record.state.is_finished() {
        let Some(actor) = record.actor else {
            return Ok(Json(MissionTracks::from_samples(id, &Default::default())));
        };
        let tracks = ractor::call_t!(actor, MissionMsg::Tracks, 5_000).map_err(|_| {
            ApiError::conflict(format!(
                "mission {id} did not answer within 5 s (it is busy starting, or ending): ask again"
            ))
        })?;
        return Ok(Json(MissionTracks::from_samples(id, &tracks)));
    }
    let store = state.store().ok_or_else(|| {
        ApiError::not_found(format!(
            "no tracks of mission {id}: this server keeps none (it has no mission store)"
        ))
    })?;
    let tracks = store.tracks(id).await.map_err(|e| ApiError::internal("reading a mission's tracks", e))?;
    tracks.map(Json).ok_or_else(|| ApiError::not_found(format!("no tracks of mission {id} in the store")))
}

/// A finished mission's recording, or why there is none to be had: 409 while it runs or when it
/// was not recorded (the mission is there), 404 when its file is gone.
async fn recording_of(state: &ApiState, raw: &str, what: &str) -> Result<(u64, String), ApiError> {
    let record = ended_mission(state, raw, what).await?;
    let id = record.id;
    let path = record.recording.ok_or_else(|| {
        ApiError::conflict(format!("mission {id} was not recorded (start a mission with \"record\": true)"))
    })?;
    if !std::path::Path::new(&path).is_file() {
        return Err(ApiError::not_found(format!("mission {id}'s recording {path} is gone")));
    }
    Ok((id, path))
}

/// `POST /api/missions/{id}/replay`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayRequest {
    /// Sim seconds per wall-clock second (default 1).
    pub time_scale: Option<f64>,
}

/// `POST /api/missions/{id}/replay`: a finished mission's recording run through the fleet again,
/// as a new mission (streamed like any; its report compares its estimates with the recorded).
pub async fn replay_mission(
    _: Authorized,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
    StrictJson(request): StrictJson<ReplayRequest>,
) -> Result<Response, ApiError> {
    let overrides = Overrides { time_scale: request.time_scale.map(TimeScale::Factor), ..Default::default() };
    overrides.check(true).map_err(|e| ApiError::invalid(e.field, e.message))?;
    let (id, path) = recording_of(&state, &raw, "recording (to replay)").await?;
    // Refused now rather than after the file is read.
    refuse_if_busy(&state).await?;
    // Tens of megabytes to read and decode: off the async threads.
    let read = tokio::task::spawn_blocking(move || Recording::open(std::path::Path::new(&path)))
        .await
        .map_err(|e| ApiError::internal("reading a recording", e))?;
    let recording =
        read.map_err(|e| ApiError::conflict(format!("mission {id}'s recording cannot be replayed: {e}")))?;
    launch(&state, MissionRequest::replay(Arc::new(recording), request.time_scale.unwrap_or(1.0))).await
}

/// `GET /api/missions/{id}/recording`: a finished mission's MCAP file.
pub async fn mission_recording(
    _: CanRead,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
) -> Result<Response, ApiError> {
    let (id, path) = recording_of(&state, &raw, "recording").await?;
    let unreadable = |e: std::io::Error| {
        ApiError::not_found(format!("mission {id}'s recording {path} cannot be read: {e}"))
    };
    let file = tokio::fs::File::open(&path).await.map_err(unreadable)?;
    let length = file.metadata().await.map_err(unreadable)?.len();
    // Streamed: a recording is tens of megabytes a minute.
    let body = axum::body::Body::from_stream(tokio_util::io::ReaderStream::new(file));
    let headers = [
        (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
        (header::CONTENT_LENGTH, length.to_string()),
        (header::CONTENT_DISPOSITION, format!("attachment; filename=\"fleetloc-mission-{id}.mcap\"")),
    ];
    Ok((headers, body).into_response())
}
