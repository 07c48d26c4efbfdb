//! Starting a mission through the supervisor, for every endpoint that starts one: 201 with the
//! new mission, 409 while another runs (asked first where preparing the start reads files).

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::error::ApiError;
use super::rest::{find_mission, mission_view};
use super::ApiState;
use crate::actors::mission::MissionRequest;
use crate::actors::supervisor::{StartError, SupervisorMsg};

/// Has the supervisor start `request`: 201 with the new mission, 409 while another runs.
pub(super) async fn launch(state: &ApiState, request: MissionRequest) -> Result<Response, ApiError> {
    started(state, |reply| SupervisorMsg::StartMission(Box::new(request), reply)).await
}

/// 409 if no mission may start now (one runs, or the last one's actor has not stopped): asked
/// before a start that reads files is prepared, as the supervisor will answer at the start.
pub(super) async fn refuse_if_busy(state: &ApiState) -> Result<(), ApiError> {
    match ractor::call_t!(state.supervisor(), SupervisorMsg::Busy, 5_000) {
        Ok(None) => Ok(()),
        Ok(Some(busy)) => Err(ApiError::conflict(busy.to_string())),
        Err(e) => Err(ApiError::internal("asking the supervisor", e)),
    }
}

/// Has the supervisor start the mission `start` asks for: 201 with it, 409 while another runs.
pub(super) async fn started(
    state: &ApiState,
    start: impl FnOnce(ractor::RpcReplyPort<Result<u64, StartError>>) -> SupervisorMsg,
) -> Result<Response, ApiError> {
    let started = match state.supervisor().call(start, Some(std::time::Duration::from_secs(5))).await {
        Ok(ractor::rpc::CallResult::Success(started)) => started,
        Ok(_) => return Err(ApiError::internal("starting a mission", "the supervisor did not answer")),
        Err(e) => return Err(ApiError::internal("starting a mission", e)),
    };
    let id = match started {
        Ok(id) => id,
        Err(e @ StartError::Busy { .. }) => return Err(ApiError::conflict(e.to_string())),
        Err(e @ StartError::Spawn(_)) => return Err(ApiError::internal("starting a mission", e)),
    };
    let view = mission_view(find_mission(state, id).await?, &state.snapshot().await?, true);
    Ok((StatusCode::CREATED, [(header::LOCATION, format!("/api/missions/{id}"))], Json(view)).into_response())
}
