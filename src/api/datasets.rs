//! `POST /api/replays/mrclam`: a window of a UTIAS MRCLAM dataset replayed as a mission, under the
//! supervisor like any other: listed, streamed to the dashboard (its robots' poses with the
//! dataset's ground truth beside them), stopped and reported (its report holds the dataset scores
//! `fleetloc replay mrclam` prints). The dataset must lie under one of `[api] media_dirs`.

use axum::extract::State;
use axum::response::Response;
use serde::Deserialize;

use super::auth::Authorized;
use super::error::ApiError;
use super::extract::StrictJson;
use super::launch::{refuse_if_busy, started};
use super::ApiState;
use crate::actors::supervisor::SupervisorMsg;
use crate::config::overrides::{Overrides, TimeScale};
use crate::config::replay::{Protocol, ReplayConfig};
use crate::eval::run::{mrclam_mission, EvalError, MrclamOptions, WindowLength};

/// The published window's length (CoLo's), the default.
pub const DEFAULT_WINDOW_S: f64 = 600.0;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MrclamReplayRequest {
    /// The dataset's directory (Barcodes.dat, Landmark_Groundtruth.dat, RobotN_*.dat).
    pub dataset: String,
    /// `colo` (every robot reads; robots 4 and 5 never use landmarks) or `leader` (robot 1 alone
    /// uses landmarks and corrects the others by reading them).
    pub protocol: String,
    /// Seconds of data from the window start (default 600).
    pub window_s: Option<f64>,
    /// Seconds after the published window's start where the window starts (default 0).
    pub start_s: Option<f64>,
    /// Data seconds per wall-clock second (default 1).
    pub time_scale: Option<f64>,
}

pub async fn replay_mrclam(
    _: Authorized,
    State(state): State<ApiState>,
    StrictJson(request): StrictJson<MrclamReplayRequest>,
) -> Result<Response, ApiError> {
    let protocol: Protocol =
        request.protocol.parse().map_err(|e: String| ApiError::invalid("protocol", e))?;
    let time_scale = TimeScale::Factor(request.time_scale.unwrap_or(1.0));
    let overrides = Overrides { time_scale: Some(time_scale), ..Default::default() };
    overrides.check(true).map_err(|e| ApiError::invalid(e.field, e.message))?;
    // (the window and its start are checked with the dataset's length, as the command line's are)
    let (window_s, start_s) = (request.window_s.unwrap_or(DEFAULT_WINDOW_S), request.start_s.unwrap_or(0.0));
    // Refused now rather than after the dataset is read.
    refuse_if_busy(&state).await?;
    let policy = state.devices().clone();
    // The file system is read (the directory resolved, then the dataset's tens of megabytes
    // parsed): off the async threads.
    let prepared = tokio::task::spawn_blocking(move || {
        let dir = policy
            .dataset_dir(std::path::Path::new(&request.dataset))
            .map_err(|why| ApiError::invalid("dataset", format!("{:?} {why}", request.dataset)))?;
        let config =
            ReplayConfig::shipped().map_err(|e| ApiError::internal("the shipped replay parameters", e))?;
        let options =
            MrclamOptions { dir, protocol, start_s, window: WindowLength::Seconds(window_s), config };
        mrclam_mission(&options, time_scale).map_err(|e| match e {
            EvalError::Dataset(e) => ApiError::invalid("dataset", format!("cannot be replayed: {e}")),
            EvalError::Option { name, message } => ApiError::invalid(name, message),
            e => ApiError::internal("preparing a dataset replay", e),
        })
    })
    .await
    .map_err(|e| ApiError::internal("reading a dataset", e))?;
    let mission = prepared?;
    started(&state, |reply| SupervisorMsg::StartDatasetMission(Box::new(mission), reply)).await
}
