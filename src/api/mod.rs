//! The operator API: REST + a WebSocket stream (axum) over the actor runtime, and the dashboard
//! (`web/`, compiled in). Handlers talk to the supervisor and the telemetry hub by messages only;
//! nothing here estimates anything.
//!
//! ```text
//! GET  /api/fleet  /api/robots/{id}  /api/missions  /api/missions/{id}  /api/missions/{id}/tracks
//!      /api/missions/{id}/recording (MCAP)
//!      /api/health  /api/scenarios
//! POST /api/missions  /api/missions/{id}/stop          (Authorization: Bearer <operator token>)
//! GET  /api/stream (WebSocket)  /api/openapi.json  /metrics  /  (dashboard)  /favicon.svg
//! ```

pub mod auth;
pub mod datasets;
pub mod devices;
pub mod error;
pub mod extract;
pub mod history;
pub mod launch;
pub mod metrics;
pub mod openapi;
pub mod rest;
pub mod stream;
pub mod web;

#[cfg(test)]
mod access_tests;
#[cfg(test)]
mod dataset_tests;
#[cfg(test)]
mod recording_tests;
#[cfg(test)]
mod stream_tests;
#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, Request, State};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use ractor::ActorRef;
use tokio::sync::broadcast;

use crate::actors::supervisor::{MissionRecord, SupervisorMsg};
use crate::actors::telemetry::{FleetSnapshot, HubMsg};
use crate::config::Config;
use crate::report::latency::{Stage, StageLatencies};
use error::ApiError;
use metrics::ApiMetrics;
use stream::Frame;

/// Largest request body accepted (an inline scenario is a few KiB).
pub const MAX_BODY_BYTES: usize = 256 * 1024;
/// A request that takes longer is answered 408.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a handler waits for an actor to answer.
const ACTOR_TIMEOUT_MS: u64 = 2_000;

/// How the API is set up.
pub struct ApiOptions {
    /// The operator's token: reads, starts and stops.
    pub token: String,
    /// The viewers' token: reads only.
    pub read_token: Option<String>,
    /// Read-only endpoints need no token.
    pub open_reads: bool,
    /// Scenarios that `POST /api/missions` can start by name.
    pub scenarios: BTreeMap<String, Config>,
    /// The devices an inline scenario may name.
    pub devices: devices::DevicePolicy,
    /// Missions of earlier processes (and this one's, as the supervisor saves them).
    pub store: Option<crate::store::Store>,
    /// Where missions started with `"record": true` are recorded (`mission-<id>.mcap`); without
    /// it such a start is refused.
    pub recordings: Option<std::path::PathBuf>,
}

/// Shared by every handler.
#[derive(Clone)]
pub struct ApiState(Arc<Inner>);

struct Inner {
    supervisor: ActorRef<SupervisorMsg>,
    hub: ActorRef<HubMsg>,
    options: ApiOptions,
    metrics: ApiMetrics,
    /// Telemetry, serialized once, for every stream client.
    frames: broadcast::Sender<Arc<Frame>>,
    started: Instant,
    /// `openapi.json` with this server's scenario names filled in.
    openapi: String,
}

impl ApiState {
    /// Connects to a running supervisor and starts the stream fan-out.
    pub async fn start(supervisor: ActorRef<SupervisorMsg>, options: ApiOptions) -> anyhow::Result<Self> {
        let hub = ractor::call_t!(supervisor, SupervisorMsg::Hub, ACTOR_TIMEOUT_MS)
            .map_err(|e| anyhow::anyhow!("asking the supervisor for its telemetry hub: {e}"))?;
        let events = ractor::call_t!(hub, HubMsg::Subscribe, ACTOR_TIMEOUT_MS)
            .map_err(|e| anyhow::anyhow!("subscribing to telemetry: {e}"))?;
        let (frames, _) = broadcast::channel(stream::FANOUT_CAPACITY);
        let openapi = openapi::served(options.scenarios.keys())?;
        let state = ApiState(Arc::new(Inner {
            supervisor,
            hub,
            options,
            metrics: ApiMetrics::default(),
            frames,
            started: Instant::now(),
            openapi,
        }));
        tokio::spawn(stream::fan_out(events, state.clone()));
        Ok(state)
    }

    pub fn token(&self) -> &str {
        &self.0.options.token
    }

    pub fn read_token(&self) -> Option<&str> {
        self.0.options.read_token.as_deref()
    }

    pub fn devices(&self) -> &devices::DevicePolicy {
        &self.0.options.devices
    }

    pub fn openapi(&self) -> &str {
        &self.0.openapi
    }

    pub fn open_reads(&self) -> bool {
        self.0.options.open_reads
    }

    pub fn scenarios(&self) -> &BTreeMap<String, Config> {
        &self.0.options.scenarios
    }

    pub fn metrics(&self) -> &ApiMetrics {
        &self.0.metrics
    }

    pub fn frames(&self) -> &broadcast::Sender<Arc<Frame>> {
        &self.0.frames
    }

    pub fn supervisor(&self) -> &ActorRef<SupervisorMsg> {
        &self.0.supervisor
    }

    pub fn uptime(&self) -> Duration {
        self.0.started.elapsed()
    }

    /// The latest of everything the hub knows.
    pub async fn snapshot(&self) -> Result<FleetSnapshot, ApiError> {
        ractor::call_t!(self.0.hub, HubMsg::Snapshot, ACTOR_TIMEOUT_MS)
            .map_err(|e| ApiError::internal("reading the fleet state", e))
    }

    /// The latest mission's observation stages as timed so far (none for a mission of an earlier
    /// process: its report has them), and the stream's.
    pub fn pipeline_latency(&self, missions: &[MissionRecord]) -> StageLatencies {
        let mut out =
            missions.last().and_then(|m| m.latency.as_ref()).map(|l| l.snapshot()).unwrap_or_default();
        out.add(Stage::PublishedToStreamed, &crate::sync::lock(&self.0.metrics.stream_latency));
        out
    }

    /// Every mission of this process, oldest first.
    pub async fn missions(&self) -> Result<Vec<MissionRecord>, ApiError> {
        let mut m = ractor::call_t!(self.0.supervisor, SupervisorMsg::Missions, ACTOR_TIMEOUT_MS)
            .map_err(|e| ApiError::internal("listing missions", e))?;
        m.sort_by_key(|r| r.id);
        Ok(m)
    }

    pub fn store(&self) -> Option<&crate::store::Store> {
        self.0.options.store.as_ref()
    }

    pub fn recordings(&self) -> Option<&std::path::Path> {
        self.0.options.recordings.as_deref()
    }

    /// Every mission, of earlier processes (from the store) and of this one, oldest first; this
    /// process's as the supervisor has them now.
    pub async fn history(&self) -> Result<Vec<MissionRecord>, ApiError> {
        let live = self.missions().await?;
        let Some(store) = self.store() else { return Ok(live) };
        let stored = store.missions().await.map_err(|e| ApiError::internal("listing stored missions", e))?;
        let mut all: BTreeMap<u64, MissionRecord> = stored.into_iter().map(|m| (m.id, m)).collect();
        all.extend(live.into_iter().map(|m| (m.id, m)));
        Ok(all.into_values().collect())
    }

    /// One mission with its report: this process's from the supervisor, else from the store.
    pub async fn mission(&self, id: u64) -> Result<Option<MissionRecord>, ApiError> {
        let live = ractor::call_t!(self.0.supervisor, SupervisorMsg::Mission, ACTOR_TIMEOUT_MS, id)
            .map_err(|e| ApiError::internal("reading a mission", e))?;
        match (live, self.store()) {
            (Some(m), _) => Ok(Some(m)),
            (None, Some(store)) => {
                store.mission(id).await.map_err(|e| ApiError::internal("reading a stored mission", e))
            }
            (None, None) => Ok(None),
        }
    }
}

/// Counts every response by status (the `/metrics` page shows them).
async fn count_responses(State(state): State<ApiState>, request: Request, next: Next) -> Response {
    let response = next.run(request).await;
    state.metrics().count_response(response.status().as_u16());
    response
}

async fn not_found(request: Request) -> ApiError {
    ApiError::not_found(format!(
        "no such endpoint: {} {} (see /api/openapi.json)",
        request.method(),
        request.uri().path()
    ))
}

async fn method_not_allowed(request: Request) -> ApiError {
    ApiError::new(
        axum::http::StatusCode::METHOD_NOT_ALLOWED,
        format!("{} is not allowed on {} (see /api/openapi.json)", request.method(), request.uri().path()),
    )
}

fn on_panic(_: Box<dyn std::any::Any + Send + 'static>) -> Response {
    ApiError::internal("answering a request", "a handler panicked").into_response()
}

/// Every route of the API and the dashboard.
pub fn router(state: ApiState) -> Router {
    layered(routes(), state)
}

fn routes() -> Router<ApiState> {
    Router::new()
        .route("/api/fleet", get(rest::fleet))
        .route("/api/robots/{id}", get(rest::robot))
        .route("/api/missions", get(rest::missions).post(rest::start_mission))
        .route("/api/missions/{id}", get(rest::mission))
        .route("/api/missions/{id}/stop", post(rest::stop_mission))
        .route("/api/missions/{id}/tracks", get(history::mission_tracks))
        .route("/api/missions/{id}/recording", get(history::mission_recording))
        .route("/api/missions/{id}/replay", post(history::replay_mission))
        .route("/api/replays/mrclam", post(datasets::replay_mrclam))
        .route("/api/health", get(rest::health))
        .route("/api/scenarios", get(rest::scenarios))
        .route("/api/openapi.json", get(openapi::document))
        .route("/api/stream", get(stream::upgrade))
        .route("/metrics", get(rest::metrics))
        .route("/", get(web::index))
        .route("/app.js", get(web::script))
        .route("/history.js", get(web::history_script))
        .route("/style.css", get(web::style))
        .route("/favicon.svg", get(web::favicon))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
}

/// `routes` with the limits around them. Each `layer` wraps everything added before it, so the
/// response counter goes last: outermost, it also counts the 408 of a request the timeout cut off
/// and the 500 of a handler that panicked.
fn layered(routes: Router<ApiState>, state: ApiState) -> Router {
    routes
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            axum::http::StatusCode::REQUEST_TIMEOUT,
            REQUEST_TIMEOUT,
        ))
        .layer(tower_http::catch_panic::CatchPanicLayer::custom(on_panic))
        .layer(axum::middleware::from_fn_with_state(state.clone(), count_responses))
        .with_state(state)
}

/// Serves `router` on `listener` until `shutdown` completes.
pub async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router).with_graceful_shutdown(shutdown).await
}
