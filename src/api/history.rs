//! What a finished mission leaves: its tracks (from the mission store) and its recording (the
//! MCAP file), each served once the mission has ended.

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::auth::CanRead;
use super::error::ApiError;
use super::rest::{find_mission, mission_id};
use super::ApiState;
use crate::actors::supervisor::MissionRecord;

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

/// `GET /api/missions/{id}/tracks`: a finished mission's tracks from the store (409 while it
/// runs: they are kept when it ends).
pub async fn mission_tracks(
    _: CanRead,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
) -> Result<Json<crate::store::MissionTracks>, ApiError> {
    let id = ended_mission(&state, &raw, "tracks").await?.id;
    let store = state.store().ok_or_else(|| {
        ApiError::not_found(format!(
            "no tracks of mission {id}: this server keeps none (it has no mission store)"
        ))
    })?;
    let tracks = store.tracks(id).await.map_err(|e| ApiError::internal("reading a mission's tracks", e))?;
    tracks.map(Json).ok_or_else(|| ApiError::not_found(format!("no tracks of mission {id} in the store")))
}

/// `GET /api/missions/{id}/recording`: a finished mission's MCAP file.
pub async fn mission_recording(
    _: CanRead,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
) -> Result<Response, ApiError> {
    let record = ended_mission(&state, &raw, "recording").await?;
    let id = record.id;
    // 409, not 404: the mission is there, it was started without a recording.
    let path = record.recording.ok_or_else(|| {
        ApiError::conflict(format!("mission {id} was not recorded (start a mission with \"record\": true)"))
    })?;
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
