//! The REST handlers: fleet, robots, missions, health, scenarios, metrics.

use std::collections::BTreeMap;

use axum::extract::{Path, RawQuery, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

use super::auth::{Authorized, CanRead};
use super::error::ApiError;
use super::extract::StrictJson;
use super::ApiState;
use crate::actors::mission::MissionRequest;
use crate::actors::supervisor::{MissionRecord, MissionState, SupervisorMsg};
use crate::actors::telemetry::{FleetSnapshot, PoseEvent, RobotStatus, SourceHealth};
use crate::config::overrides::{Overrides, TimeScale};
use crate::config::{Config, Platform, Role};
use crate::drivers::recorded::mcap::{FrameFormat, RecordOptions};
use crate::model::belief::{position_ellipse, Ellipse};
use crate::report::latency::StageLatency;

/// A 2σ position radius up to this is `good`.
pub const GOOD_2SIGMA_M: f64 = 0.05;
/// Above this 2σ radius, or with no fix for [`LOST_FIX_AGE_S`], a robot is `lost`.
pub const LOST_2SIGMA_M: f64 = 0.25;
pub const LOST_FIX_AGE_S: f64 = 10.0;

/// How well a robot is localized, for operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Quality {
    Uninitialized,
    Good,
    /// Uncertain, its line of sight blocked (relayed fixes only), or uncorrected (a member no
    /// observation of which was fused for 2 s).
    Degraded,
    Lost,
}

/// The quality of a robot's localization from its 1σ ellipse and status.
pub fn quality(ellipse: Option<&Ellipse>, status: Option<&RobotStatus>) -> Quality {
    let Some(e) = ellipse else { return Quality::Uninitialized };
    let two_sigma = 2.0 * e.semi_major_m;
    let fix_age = status.and_then(|s| s.last_fix_age_s);
    if !two_sigma.is_finite() || two_sigma > LOST_2SIGMA_M || fix_age.is_some_and(|a| a > LOST_FIX_AGE_S) {
        Quality::Lost
    } else if two_sigma > GOOD_2SIGMA_M || status.is_some_and(|s| s.blocked || s.uncorrected) {
        Quality::Degraded
    } else {
        Quality::Good
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseView {
    /// In the robot's own clock.
    pub stamp_ns: i64,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
}

/// One robot, as `GET /api/fleet` and `GET /api/robots/{id}` show it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotView {
    pub id: String,
    pub role: Option<Role>,
    pub platform: Option<Platform>,
    pub pose: Option<PoseView>,
    /// Row-major 3×3 covariance of (x, y, θ).
    pub covariance: Option<[f64; 9]>,
    pub ellipse_1sigma: Option<Ellipse>,
    pub quality: Quality,
    /// Dead reckoning (x, y, θ): the proprioceptive-only estimate.
    pub dead_reckoning: Option<[f64; 3]>,
    /// Ground truth (x, y, θ) at the pose's stamp: simulation, or a recorded dataset's.
    pub truth: Option<[f64; 3]>,
    /// Distance of the estimate and of dead reckoning from the truth.
    pub error_m: Option<f64>,
    pub dead_reckoning_error_m: Option<f64>,
    pub status: Option<RobotStatus>,
    /// Actors and drivers of this robot (`<id>/<name>`).
    pub health: BTreeMap<String, SourceHealth>,
}

fn distance(a: [f64; 2], b: &[f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn robot_view(
    id: &str,
    info: Option<&crate::actors::supervisor::RobotInfo>,
    snap: &FleetSnapshot,
) -> RobotView {
    let pose: Option<&PoseEvent> = snap.poses.get(id);
    let status = snap.status.get(id);
    let ellipse =
        pose.map(|p| position_ellipse(&nalgebra::Matrix2::new(p.cov[0], p.cov[1], p.cov[3], p.cov[4])));
    let prefix = format!("{id}/");
    RobotView {
        id: id.to_owned(),
        role: info.map(|i| i.role),
        platform: info.map(|i| i.platform),
        pose: pose.map(|p| PoseView {
            stamp_ns: p.stamp_ns,
            x_m: p.x_m,
            y_m: p.y_m,
            heading_rad: p.heading_rad,
        }),
        covariance: pose.map(|p| p.cov),
        ellipse_1sigma: ellipse,
        quality: quality(ellipse.as_ref(), status),
        dead_reckoning: pose.and_then(|p| p.dead_reckoning),
        truth: pose.and_then(|p| p.truth),
        error_m: pose.and_then(|p| p.truth.map(|t| distance([p.x_m, p.y_m], &t))),
        dead_reckoning_error_m: pose
            .and_then(|p| Some(distance([p.dead_reckoning?[0], p.dead_reckoning?[1]], &p.truth?))),
        status: status.cloned(),
        health: snap
            .health
            .iter()
            .filter(|(k, _)| k.starts_with(&prefix))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect(),
    }
}

/// The robots of the latest mission (or, before any, those the hub has heard of), sorted by id.
fn robot_views(missions: &[MissionRecord], snap: &FleetSnapshot) -> Vec<RobotView> {
    match missions.last() {
        Some(m) => m.robots.iter().map(|r| robot_view(&r.id, Some(r), snap)).collect(),
        None => snap.poses.keys().map(|id| robot_view(id, None, snap)).collect(),
    }
}

#[derive(Debug, Serialize)]
pub struct FleetView {
    /// The latest mission, if any.
    pub mission: Option<MissionSummary>,
    pub robots: Vec<RobotView>,
}

#[derive(Debug, Serialize)]
pub struct MissionSummary {
    pub id: u64,
    pub scenario: String,
    pub state: MissionState,
}

pub async fn fleet(_: CanRead, State(state): State<ApiState>) -> Result<Json<FleetView>, ApiError> {
    let (missions, snap) = (state.missions().await?, state.snapshot().await?);
    Ok(Json(FleetView {
        mission: missions.last().map(|m| MissionSummary {
            id: m.id,
            scenario: m.scenario.clone(),
            state: m.state,
        }),
        robots: robot_views(&missions, &snap),
    }))
}

pub async fn robot(
    _: CanRead,
    State(state): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<RobotView>, ApiError> {
    let (missions, snap) = (state.missions().await?, state.snapshot().await?);
    let views = robot_views(&missions, &snap);
    let known: Vec<&str> = views.iter().map(|r| r.id.as_str()).collect();
    match views.iter().find(|r| r.id == id) {
        Some(r) => Ok(Json(r.clone())),
        None if known.is_empty() => {
            Err(ApiError::not_found(format!("no robot {id:?}: no mission has run yet")))
        }
        None => Err(ApiError::not_found(format!("no robot {id:?}; the robots are {}", known.join(", ")))),
    }
}

pub use crate::actors::supervisor::{LandmarkView, MapView};

pub const COURSE_STEP_M: f64 = 0.05;

/// The map of a scenario; `None` if its frame landmarks are unusable (validation prevents that).
pub fn map_of(config: &Config) -> Option<MapView> {
    use crate::model::pose::{LandmarkFrame, Pose2};
    let [a, b] = &config.world.frame_landmarks;
    let frame =
        LandmarkFrame::from_landmarks(config.landmark(a)?.position(), config.landmark(b)?.position()).ok()?;
    let to_world = |x: f64, y: f64| frame.world_from_surveyed(&Pose2::new(x, y, 0.0));
    let course = config.course.course();
    let steps = (course.lap_length_m() / COURSE_STEP_M).ceil().clamp(1.0, 100_000.0) as usize;
    let w = &config.world;
    let corners =
        [(w.min_x_m, w.min_y_m), (w.max_x_m, w.max_y_m), (w.min_x_m, w.max_y_m), (w.max_x_m, w.min_y_m)]
            .map(|(x, y)| to_world(x, y));
    Some(MapView {
        landmarks: config
            .landmarks
            .iter()
            .map(|l| {
                let p = to_world(l.x_m, l.y_m);
                LandmarkView { id: l.id.clone(), x_m: p.x_m, y_m: p.y_m, radius_m: l.radius_m }
            })
            .collect(),
        course: (0..=steps)
            .map(|i| {
                let p = frame
                    .world_from_surveyed(&course.pose_at(course.lap_length_m() * i as f64 / steps as f64));
                [p.x_m, p.y_m]
            })
            .collect(),
        arena: [
            corners.iter().map(|p| p.x_m).fold(f64::INFINITY, f64::min),
            corners.iter().map(|p| p.y_m).fold(f64::INFINITY, f64::min),
            corners.iter().map(|p| p.x_m).fold(f64::NEG_INFINITY, f64::max),
            corners.iter().map(|p| p.y_m).fold(f64::NEG_INFINITY, f64::max),
        ],
    })
}

/// Live figures of a running mission, per robot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveRobot {
    pub quality: Quality,
    /// Major semi-axis of the 1σ position ellipse.
    pub sigma_m: Option<f64>,
    pub error_m: Option<f64>,
    pub dead_reckoning_error_m: Option<f64>,
    pub fused: u64,
    pub rejected: u64,
    pub blocked: bool,
}

/// A mission as the API shows it: the supervisor's record, and live figures while it runs.
#[derive(Debug, Serialize)]
pub struct MissionView {
    #[serde(flatten)]
    pub record: MissionRecord,
    pub live: Option<BTreeMap<String, LiveRobot>>,
    /// Landmarks, course and arena (only in `GET /api/missions/{id}`).
    pub map: Option<MapView>,
}

pub(super) fn mission_view(record: MissionRecord, snap: &FleetSnapshot, with_report: bool) -> MissionView {
    let live = (!record.state.is_finished()).then(|| {
        record
            .robots
            .iter()
            .map(|r| {
                let v = robot_view(&r.id, Some(r), snap);
                let s = v.status.as_ref();
                (
                    r.id.clone(),
                    LiveRobot {
                        quality: v.quality,
                        sigma_m: v.ellipse_1sigma.map(|e| e.semi_major_m),
                        error_m: v.error_m,
                        dead_reckoning_error_m: v.dead_reckoning_error_m,
                        fused: s.map_or(0, |s| s.fused),
                        rejected: s.map_or(0, |s| s.rejected.values().sum()),
                        blocked: s.is_some_and(|s| s.blocked),
                    },
                )
            })
            .collect()
    });
    let map = match (with_report, &record.map) {
        (false, _) => None,
        (true, Some(map)) => Some((**map).clone()),
        (true, None) => record.config.as_deref().and_then(map_of),
    };
    let record = if with_report { record } else { MissionRecord { report: None, ..record } };
    MissionView { record, live, map }
}

/// `GET /api/missions[?limit=N]`: every mission (earlier processes' too), or the newest `N`,
/// oldest first, without their reports (ask for one mission).
pub async fn missions(
    _: CanRead,
    State(state): State<ApiState>,
    RawQuery(query): RawQuery,
) -> Result<Json<Vec<MissionView>>, ApiError> {
    let limit = missions_limit(query.as_deref().unwrap_or(""))?;
    let (missions, snap) = (state.history().await?, state.snapshot().await?);
    let older = limit.map_or(0, |n| missions.len().saturating_sub(n));
    Ok(Json(missions.into_iter().skip(older).map(|m| mission_view(m, &snap, false)).collect()))
}

/// The most missions one listing gives.
pub const MAX_MISSIONS_LISTED: usize = 10_000;

fn missions_limit(query: &str) -> Result<Option<usize>, ApiError> {
    let mut limit = None;
    for (k, v) in super::auth::form_pairs(query) {
        match k.as_str() {
            "limit" => {
                let n = v.parse::<usize>().ok().filter(|n| (1..=MAX_MISSIONS_LISTED).contains(n));
                limit = Some(n.ok_or_else(|| {
                    ApiError::invalid(
                        "limit",
                        format!("must be a whole number from 1 to {MAX_MISSIONS_LISTED}"),
                    )
                })?);
            }
            "token" => {}
            other => {
                return Err(ApiError::invalid(
                    other,
                    "unknown parameter; GET /api/missions takes limit (the newest N)",
                ))
            }
        }
    }
    Ok(limit)
}

pub(super) fn mission_id(raw: &str) -> Result<u64, ApiError> {
    raw.parse().map_err(|_| ApiError::not_found(format!("no mission {raw:?}: mission ids are whole numbers")))
}

pub(super) async fn find_mission(state: &ApiState, id: u64) -> Result<MissionRecord, ApiError> {
    state
        .mission(id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no mission {id} (GET /api/missions lists them)")))
}

pub async fn mission(
    _: CanRead,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
) -> Result<Json<MissionView>, ApiError> {
    let record = find_mission(&state, mission_id(&raw)?).await?;
    Ok(Json(mission_view(record, &state.snapshot().await?, true)))
}

/// `POST /api/missions`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartRequest {
    /// A shipped scenario's name, or a whole scenario as a JSON object (the TOML schema).
    pub scenario: serde_json::Value,
    pub duration_s: Option<f64>,
    pub seed: Option<u64>,
    /// Sim seconds per wall-clock second (default 1).
    pub time_scale: Option<f64>,
    /// Record the mission to MCAP (`GET /api/missions/{id}/recording` then serves it).
    #[serde(default)]
    pub record: bool,
}

/// Turns a start request into the scenario to run, or says which field is wrong.
pub fn scenario_of(request: &StartRequest, shipped: &BTreeMap<String, Config>) -> Result<Config, ApiError> {
    let names = shipped.keys().cloned().collect::<Vec<_>>().join(", ");
    let mut config = match &request.scenario {
        serde_json::Value::String(name) => shipped.get(name).cloned().ok_or_else(|| {
            ApiError::invalid("scenario", format!("no scenario {name:?}; the shipped ones are {names}"))
        })?,
        serde_json::Value::Object(_) => {
            let config: Config = serde_path_to_error::deserialize(request.scenario.clone()).map_err(|e| {
                // The path of the scenario's own level is ".".
                let field = match e.path().to_string().as_str() {
                    "." => "scenario".to_owned(),
                    path => format!("scenario.{path}"),
                };
                ApiError::invalid(field, e.into_inner().to_string())
            })?;
            let problems = config.problems();
            if let Some(first) = problems.first() {
                let message = format!("the scenario has {} problem(s): {first}", problems.len());
                let field = format!("scenario.{}", first.field);
                return Err(ApiError { problems: problems.clone(), ..ApiError::invalid(field, message) });
            }
            config
        }
        _ => {
            return Err(ApiError::invalid(
                "scenario",
                format!("give a scenario name ({names}) or a scenario object"),
            ))
        }
    };
    let overrides = request.overrides();
    overrides.check(true).map_err(|e| ApiError::invalid(e.field, e.message))?;
    config = overrides.apply(config);
    Ok(config)
}

impl StartRequest {
    /// The request's changes to the scenario, checked like the command line's.
    pub fn overrides(&self) -> Overrides {
        Overrides {
            duration_s: self.duration_s,
            seed: self.seed,
            time_scale: self.time_scale.map(TimeScale::Factor),
        }
    }
}

pub async fn start_mission(
    _: Authorized,
    State(state): State<ApiState>,
    StrictJson(request): StrictJson<StartRequest>,
) -> Result<Response, ApiError> {
    let config = scenario_of(&request, state.scenarios())?;
    // A shipped scenario is the process's own choice; an inline one may open only what it allows.
    if request.scenario.is_object() {
        allowed_devices(&state, &config).await?;
    }
    let time_scale = request.time_scale.unwrap_or(1.0);
    let record = match (request.record, state.recordings()) {
        (false, _) => None,
        (true, None) => {
            return Err(ApiError::invalid(
                "record",
                "this server keeps no recordings (it has no mission store): leave \"record\" out",
            ))
        }
        (true, Some(dir)) => Some(RecordOptions {
            path: dir.join(crate::store::RECORDING_NAME),
            frames: FrameFormat::default(),
        }),
    };
    super::launch::launch(&state, MissionRequest { record, ..MissionRequest::new(config, time_scale) }).await
}

/// 422 for the first device of `config` the server does not allow, counted and logged. The check
/// reads the file system (files are resolved), so it runs off the async threads.
async fn allowed_devices(state: &ApiState, config: &Config) -> Result<(), ApiError> {
    let (policy, scenario) = (state.devices().clone(), config.clone());
    let checked = tokio::task::spawn_blocking(move || policy.check(&scenario))
        .await
        .map_err(|e| ApiError::internal("checking a scenario's devices", e))?;
    checked.map_err(|r| {
        state.metrics().count_refused_device(r.kind);
        tracing::warn!(field = %r.field, device = %r.device, "refused a mission: {}", r.message);
        ApiError::invalid(r.field, r.message)
    })
}

/// `POST /api/missions/{id}/stop`: 202 while it stops, 200 if it had already ended.
pub async fn stop_mission(
    _: Authorized,
    State(state): State<ApiState>,
    Path(raw): Path<String>,
) -> Result<Response, ApiError> {
    let id = mission_id(&raw)?;
    let record = find_mission(&state, id).await?;
    let status = if record.state.is_finished() { StatusCode::OK } else { StatusCode::ACCEPTED };
    // (a finished mission, perhaps of an earlier process, has nothing to stop)
    if !record.state.is_finished() {
        ractor::call_t!(state.supervisor(), SupervisorMsg::StopMission, 5_000, id)
            .map_err(|e| ApiError::internal("stopping a mission", e))?
            .map_err(|e| ApiError::not_found(e.to_string()))?;
    }
    let view = mission_view(find_mission(&state, id).await?, &state.snapshot().await?, true);
    Ok((status, Json(view)).into_response())
}

#[derive(Debug, Serialize)]
pub struct HealthView {
    pub mission: Option<MissionSummary>,
    /// Every actor and driver, by name (`<robot>/<name>`).
    pub sources: BTreeMap<String, SourceHealth>,
    /// The mission's latest alerts (warnings, failures, restarts), oldest first.
    pub alerts: std::collections::VecDeque<crate::actors::telemetry::Alert>,
    /// A member observation's way by stage (`report/latency.rs`): the latest mission's of this
    /// process, so far; `published_to_streamed` over the server's life.
    pub latency: BTreeMap<String, StageLatency>,
    pub api: ApiHealth,
}

#[derive(Debug, Serialize)]
pub struct ApiHealth {
    pub uptime_s: f64,
    pub stream_clients: u64,
}

pub async fn health(_: CanRead, State(state): State<ApiState>) -> Result<Json<HealthView>, ApiError> {
    let (missions, snap) = (state.missions().await?, state.snapshot().await?);
    let latency = state.pipeline_latency(&missions).summary();
    Ok(Json(HealthView {
        mission: missions.last().map(|m| MissionSummary {
            id: m.id,
            scenario: m.scenario.clone(),
            state: m.state,
        }),
        sources: snap.health,
        alerts: snap.alerts,
        latency,
        api: ApiHealth {
            uptime_s: state.uptime().as_secs_f64(),
            stream_clients: state.metrics().ws_clients.load(std::sync::atomic::Ordering::Relaxed),
        },
    }))
}

#[derive(Debug, Serialize)]
pub struct ScenarioView {
    pub name: String,
    pub description: String,
    pub duration_s: f64,
    pub seed: u64,
    pub robots: usize,
}

pub async fn scenarios(_: CanRead, State(state): State<ApiState>) -> Json<Vec<ScenarioView>> {
    Json(
        state
            .scenarios()
            .iter()
            .map(|(name, c)| ScenarioView {
                name: name.clone(),
                description: c.scenario.description.clone(),
                duration_s: c.scenario.duration_s,
                seed: c.scenario.seed,
                robots: c.robots.len(),
            })
            .collect(),
    )
}

pub async fn metrics(_: CanRead, State(state): State<ApiState>) -> Result<Response, ApiError> {
    let (missions, snap) = (state.missions().await?, state.snapshot().await?);
    let pipeline = state.pipeline_latency(&missions);
    let body = super::metrics::render(state.metrics(), &snap, &missions, &pipeline);
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], body).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(sigma: f64) -> Ellipse {
        Ellipse { semi_major_m: sigma, semi_minor_m: sigma, orientation_rad: 0.0 }
    }

    #[test]
    fn the_paper_map_has_its_landmarks_and_a_closed_course() {
        let map = map_of(&Config::embedded_default().unwrap()).unwrap();
        let ids: Vec<(&str, f64, f64)> =
            map.landmarks.iter().map(|l| (l.id.as_str(), l.x_m, l.y_m)).collect();
        assert_eq!(ids, [("A", 0.0, 0.0), ("B", 4.0, 0.0)]);
        let (first, last) = (map.course[0], map.course[map.course.len() - 1]);
        assert!((first[0] - 0.0).abs() < 1e-9 && (first[1] + 1.25).abs() < 1e-9, "{first:?}");
        assert!((first[0] - last[0]).hypot(first[1] - last[1]) < 0.02, "the lap closes: {first:?} {last:?}");
        for w in map.course.windows(2) {
            assert!((w[0][0] - w[1][0]).hypot(w[0][1] - w[1][1]) <= COURSE_STEP_M + 1e-9);
        }
        assert!(map.arena[0] < -1.0 && map.arena[2] > 5.0, "{:?}", map.arena);
    }

    #[test]
    fn quality_follows_the_two_sigma_radius_the_fix_age_blockage_and_corrections() {
        assert_eq!(quality(None, None), Quality::Uninitialized);
        assert_eq!(quality(Some(&circle(0.02)), None), Quality::Good);
        assert_eq!(quality(Some(&circle(0.03)), None), Quality::Degraded);
        assert_eq!(quality(Some(&circle(0.2)), None), Quality::Lost);
        assert_eq!(quality(Some(&circle(f64::NAN)), None), Quality::Lost);
        let blocked = RobotStatus { blocked: true, ..Default::default() };
        assert_eq!(quality(Some(&circle(0.01)), Some(&blocked)), Quality::Degraded);
        let uncorrected = RobotStatus { uncorrected: true, last_fix_age_s: Some(2.5), ..Default::default() };
        assert_eq!(quality(Some(&circle(0.01)), Some(&uncorrected)), Quality::Degraded);
        let stale = RobotStatus { last_fix_age_s: Some(11.0), ..Default::default() };
        assert_eq!(quality(Some(&circle(0.01)), Some(&stale)), Quality::Lost);
    }
}
