//! The supervisor: owns the telemetry hub and the missions, and is the parent of every driver
//! actor so that it sees their failures.
//!
//! Restart policy (from `[supervision]`): a driver actor that fails — its driver returned an
//! error, panicked, or went silent past its staleness limit — is restarted after a backoff that
//! starts at `initial_backoff_ms` and doubles with each restart inside the last `window_s`, capped
//! at `max_backoff_ms`. A driver that needs more than `max_restarts` restarts inside the window has
//! spent its budget: the supervisor escalates as `on_exhausted` says (fail the mission, or leave
//! the driver down and go on). Every failure, restart and escalation is a health event.

use std::collections::{BTreeMap, VecDeque};
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use ractor::{Actor, ActorCell, ActorProcessingErr, ActorRef, RpcReplyPort, SupervisionEvent};

use super::mission::{MissionActor, MissionArgs, MissionMsg, MissionRequest};
use super::replay::mission::{DatasetMission, DatasetMissionActor, DatasetMissionArgs};

mod record;
mod run;

use super::telemetry::{
    health, publish, HealthKind, HubMsg, MissionEvent, SourceId, TelemetryEvent, TelemetryHub,
};
use super::{tell, ActorResult, Timebase};
use crate::config::{Escalation, SupervisionConfig};
use crate::report::Report;
pub use record::{LandmarkView, MapView, MissionRecord, MissionState, RobotInfo};
pub use run::{run_mission, run_mission_until, run_mission_with_progress, RunError};

/// Spawns a driver actor linked to the given supervisor cell.
pub type SpawnFn = Arc<
    dyn Fn(ActorCell) -> Pin<Box<dyn Future<Output = Result<ActorCell, SpawnError>> + Send>> + Send + Sync,
>;

/// Why a driver's actor could not be (re)started.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpawnError {
    /// (the driver's error is part of the message, not a source: printed once)
    #[error("the driver could not be opened: {0}")]
    Driver(crate::drivers::DriverError),
    #[error("its actor could not be spawned: {0}")]
    Actor(String),
    #[error("the supervisor did not answer: {0}")]
    Unreachable(String),
}

/// Why a mission could not be stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StopError {
    #[error("no mission {0}")]
    NoSuchMission(u64),
}

/// A driver the supervisor keeps running for a mission.
#[derive(Clone)]
pub struct DriverSpec {
    pub mission: u64,
    pub name: SourceId,
    pub spawn: SpawnFn,
    pub policy: SupervisionConfig,
    pub timebase: Timebase,
}

/// Why a mission did not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartError {
    #[error("mission {id} is still {state:?}: stop it first")]
    Busy { id: u64, state: MissionState },
    #[error("mission could not start: {0}")]
    Spawn(String),
}

/// Milliseconds since the Unix epoch, now.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

pub enum SupervisorMsg {
    StartMission(Box<MissionRequest>, RpcReplyPort<Result<u64, StartError>>),
    /// A recorded dataset replayed as a mission.
    StartDatasetMission(Box<DatasetMission>, RpcReplyPort<Result<u64, StartError>>),
    StopMission(u64, RpcReplyPort<Result<(), StopError>>),
    /// Answered when mission `id` has finished and its actor has stopped (at once if so), with
    /// its final record; `None` for a mission the supervisor never had.
    AwaitMission(u64, RpcReplyPort<Option<MissionRecord>>),
    Missions(RpcReplyPort<Vec<MissionRecord>>),
    /// Why no mission may start now, if one may not (asked before a costly start is prepared).
    Busy(RpcReplyPort<Option<StartError>>),
    Mission(u64, RpcReplyPort<Option<MissionRecord>>),
    /// From a mission: its state changed. The final one is a call, answered once recorded, so
    /// that it is in before the mission actor's termination is seen.
    MissionUpdate {
        id: u64,
        state: MissionState,
        report: Option<Report>,
        error: Option<String>,
        ack: Option<RpcReplyPort<()>>,
    },
    /// From a mission, every second: simulated time since it began.
    MissionProgress {
        id: u64,
        elapsed_s: f64,
    },
    /// From a mission, before its final update: every robot's track, for the journal.
    MissionTracks {
        id: u64,
        tracks: Tracks,
    },
    SpawnDriver(DriverSpec, RpcReplyPort<Result<(), SpawnError>>),
    StopDrivers(u64, RpcReplyPort<()>),
    Respawn(u64),
    Hub(RpcReplyPort<ActorRef<HubMsg>>),
}

struct DriverSlot {
    spec: DriverSpec,
    cell: Option<ActorCell>,
    restarts: VecDeque<i64>,
    total_restarts: u64,
    stopping: bool,
}

pub struct Supervisor;

/// Every robot's track of a mission (estimates against the truth), by robot id.
pub type Tracks = BTreeMap<String, Vec<crate::report::TrackSample>>;

/// Where the supervisor keeps its missions beyond the process (`crate::store` is one). Told of
/// every change of a mission's record and, at its end, of its tracks; called from the supervisor's
/// handler, so it must hand the work on (to a thread of its own), never do it there.
pub trait MissionJournal: Send + Sync + 'static {
    fn record(&self, record: &MissionRecord);
    fn tracks(&self, mission: u64, tracks: Tracks);
}

/// A journal for the supervisor, and the first mission id it may use (ids go on from the
/// journal's earlier missions).
#[derive(Clone)]
pub struct Journal {
    pub journal: Arc<dyn MissionJournal>,
    pub first_id: u64,
    /// The finished missions the journal keeps: the supervisor forgets older ones as it does.
    pub keep_finished: usize,
}

pub struct SupervisorState {
    hub: ActorRef<HubMsg>,
    drivers: BTreeMap<u64, DriverSlot>,
    next_slot: u64,
    missions: BTreeMap<u64, MissionRecord>,
    /// Callers of `AwaitMission` waiting for a mission to finish.
    waiting: BTreeMap<u64, Vec<RpcReplyPort<Option<MissionRecord>>>>,
    journal: Option<Arc<dyn MissionJournal>>,
    keep_finished: usize,
}

/// Mission ids are unique in the process (actor names contain them).
static NEXT_MISSION: AtomicU64 = AtomicU64::new(1);

impl SupervisorState {
    /// Tells the journal (if any) of mission `id`'s record as it is now.
    fn save(&self, id: u64) {
        if let (Some(journal), Some(m)) = (&self.journal, self.missions.get(&id)) {
            journal.record(m);
        }
    }

    fn slot_of(&self, cell: &ActorCell) -> Option<u64> {
        self.drivers
            .iter()
            .find(|(_, s)| s.cell.as_ref().is_some_and(|c| c.get_id() == cell.get_id()))
            .map(|(k, _)| *k)
    }

    fn mission_of(&self, cell: &ActorCell) -> Option<u64> {
        self.missions
            .iter()
            .find(|(_, m)| m.actor.as_ref().is_some_and(|a| a.get_id() == cell.get_id()))
            .map(|(k, _)| *k)
    }

    /// Why no mission may start now: one is running, or the last one's actor has not stopped
    /// (its session may hold the port).
    fn busy(&self) -> Option<StartError> {
        let running = self.missions.values().find(|m| !m.state.is_finished() || m.actor.is_some())?;
        let shown = if running.state.is_finished() { MissionState::Stopping } else { running.state };
        Some(StartError::Busy { id: running.id, state: shown })
    }

    /// Keeps a mission whose actor was spawned (or says why it was not) and answers its starter.
    fn launched(
        &mut self,
        record: MissionRecord,
        spawned: Result<ActorRef<MissionMsg>, ractor::SpawnErr>,
        reply: RpcReplyPort<Result<u64, StartError>>,
    ) {
        match spawned {
            Ok(actor) => {
                let id = record.id;
                self.missions.insert(id, MissionRecord { actor: Some(actor), ..record });
                self.save(id);
                let _ = reply.send(Ok(id));
            }
            Err(e) => {
                let _ = reply.send(Err(StartError::Spawn(e.to_string())));
            }
        }
    }

    /// Answers those waiting for mission `id` once it has finished and its actor has stopped
    /// (its session closed, its last telemetry out): a process that exits on the answer loses
    /// nothing of the mission.
    fn answer_waiting(&mut self, id: u64) {
        let record = self.missions.get(&id).cloned();
        if record.as_ref().is_some_and(|m| !m.state.is_finished() || m.actor.is_some()) {
            return;
        }
        for reply in self.waiting.remove(&id).unwrap_or_default() {
            let _ = reply.send(record.clone());
        }
    }

    async fn stop_drivers(&mut self, mission: u64) {
        let ids: Vec<u64> =
            self.drivers.iter().filter(|(_, s)| s.spec.mission == mission).map(|(k, _)| *k).collect();
        for id in ids {
            if let Some(mut slot) = self.drivers.remove(&id) {
                slot.stopping = true;
                if let Some(cell) = slot.cell.take() {
                    let _ = cell
                        .stop_and_wait(
                            Some("mission stopped".into()),
                            Some(std::time::Duration::from_secs(5)),
                        )
                        .await;
                }
            }
        }
    }
}

impl Supervisor {
    /// Starts a supervisor with its telemetry hub.
    pub async fn start() -> Result<ActorRef<SupervisorMsg>, ractor::SpawnErr> {
        let (sup, _) = Actor::spawn(None, Supervisor, None).await?;
        Ok(sup)
    }

    /// Starts a supervisor that tells `journal` of its missions.
    pub async fn start_with(journal: Journal) -> Result<ActorRef<SupervisorMsg>, ractor::SpawnErr> {
        let (sup, _) = Actor::spawn(None, Supervisor, Some(journal)).await?;
        Ok(sup)
    }
}

impl Actor for Supervisor {
    type Msg = SupervisorMsg;
    type State = SupervisorState;
    type Arguments = Option<Journal>;

    async fn pre_start(
        &self,
        myself: ActorRef<SupervisorMsg>,
        journal: Option<Journal>,
    ) -> Result<SupervisorState, ActorProcessingErr> {
        if let Some(j) = &journal {
            NEXT_MISSION.fetch_max(j.first_id, Ordering::SeqCst);
        }
        let (hub, _) = Actor::spawn_linked(None, TelemetryHub, (), myself.get_cell()).await?;
        Ok(SupervisorState {
            hub,
            drivers: BTreeMap::new(),
            next_slot: 1,
            missions: BTreeMap::new(),
            waiting: BTreeMap::new(),
            keep_finished: journal.as_ref().map_or(usize::MAX, |j| j.keep_finished),
            journal: journal.map(|j| j.journal),
        })
    }

    async fn post_stop(&self, _: ActorRef<SupervisorMsg>, state: &mut SupervisorState) -> ActorResult {
        let missions: Vec<u64> = state.missions.keys().copied().collect();
        for m in missions {
            if let Some(a) = state.missions.get(&m).and_then(|r| r.actor.clone()) {
                a.stop(Some("supervisor stopping".into()));
            }
            state.stop_drivers(m).await;
        }
        Ok(())
    }

    async fn handle(
        &self,
        myself: ActorRef<SupervisorMsg>,
        msg: SupervisorMsg,
        state: &mut SupervisorState,
    ) -> ActorResult {
        match msg {
            SupervisorMsg::StartMission(mut request, reply) => {
                if let Some(busy) = state.busy() {
                    let _ = reply.send(Err(busy));
                    return Ok(());
                }
                let id = NEXT_MISSION.fetch_add(1, Ordering::SeqCst);
                request.record = request.record.map(|r| r.for_mission(id));
                let cfg = &request.config;
                let robots = cfg
                    .robots
                    .iter()
                    .map(|r| RobotInfo { id: r.id.clone(), role: r.role, platform: r.platform })
                    .collect();
                let (scenario, seed, duration_s) =
                    (cfg.scenario.name.clone(), cfg.scenario.seed, cfg.scenario.duration_s);
                let latency = crate::actors::LatencyBoard::default();
                let record = MissionRecord {
                    recording: request.record.as_ref().map(|r| r.path.display().to_string()),
                    config: Some(Arc::new(cfg.clone())),
                    latency: Some(latency.clone()),
                    ..MissionRecord::pending(id, scenario, seed, duration_s, request.time_factor(), robots)
                };
                let (supervisor, hub) = (myself.clone(), state.hub.clone());
                let args = MissionArgs { id, request: *request, supervisor, hub, latency };
                tell(&state.hub, HubMsg::Clear);
                let spawned = Actor::spawn_linked(
                    Some(format!("m{id}/mission")),
                    MissionActor,
                    args,
                    myself.get_cell(),
                )
                .await;
                state.launched(record, spawned.map(|(a, _)| a), reply);
            }
            SupervisorMsg::StartDatasetMission(mission, reply) => {
                if let Some(busy) = state.busy() {
                    let _ = reply.send(Err(busy));
                    return Ok(());
                }
                let id = NEXT_MISSION.fetch_add(1, Ordering::SeqCst);
                let (name, robots) = (mission.name.clone(), mission.robots.clone());
                let record = MissionRecord {
                    map: mission.map.clone().map(Arc::new),
                    ..MissionRecord::pending(
                        id,
                        name,
                        0,
                        mission.duration_s(),
                        mission.time_scale.factor(),
                        robots,
                    )
                };
                let (supervisor, hub) = (myself.clone(), state.hub.clone());
                let args = DatasetMissionArgs { id, mission: *mission, supervisor, hub };
                tell(&state.hub, HubMsg::Clear);
                let spawned = Actor::spawn_linked(
                    Some(format!("m{id}/mission")),
                    DatasetMissionActor,
                    args,
                    myself.get_cell(),
                )
                .await;
                state.launched(record, spawned.map(|(a, _)| a), reply);
            }
            SupervisorMsg::StopMission(id, reply) => {
                let result = match state.missions.get_mut(&id) {
                    None => Err(StopError::NoSuchMission(id)),
                    Some(m) if m.state.is_finished() => Ok(()),
                    Some(m) => {
                        if let Some(a) = &m.actor {
                            tell(a, MissionMsg::Stop);
                        }
                        m.stop_requested = true;
                        Ok(())
                    }
                };
                let _ = reply.send(result);
            }
            SupervisorMsg::AwaitMission(id, reply) => match state.missions.get(&id) {
                Some(m) if !m.state.is_finished() || m.actor.is_some() => {
                    state.waiting.entry(id).or_default().push(reply)
                }
                m => {
                    let _ = reply.send(m.cloned());
                }
            },
            SupervisorMsg::Busy(reply) => {
                let _ = reply.send(state.busy());
            }
            SupervisorMsg::Missions(reply) => {
                let _ = reply.send(state.missions.values().cloned().collect());
            }
            SupervisorMsg::Mission(id, reply) => {
                let _ = reply.send(state.missions.get(&id).cloned());
            }
            SupervisorMsg::MissionUpdate { id, state: new_state, report, error, ack } => {
                let updated =
                    state.missions.get_mut(&id).is_some_and(|m| m.update(new_state, report, error.clone()));
                if updated {
                    publish(
                        &state.hub,
                        TelemetryEvent::Mission(MissionEvent {
                            mission_id: id,
                            state: new_state,
                            message: error.unwrap_or_default(),
                        }),
                    );
                    state.save(id);
                }
                if updated && new_state.is_finished() {
                    state.stop_drivers(id).await;
                    state.answer_waiting(id);
                    record::forget_beyond(&mut state.missions, state.keep_finished);
                }
                if let Some(ack) = ack {
                    let _ = ack.send(());
                }
            }
            SupervisorMsg::MissionTracks { id, tracks } => {
                if let Some(journal) = &state.journal {
                    journal.tracks(id, tracks);
                }
            }
            SupervisorMsg::MissionProgress { id, elapsed_s } => {
                if let Some(m) = state.missions.get_mut(&id) {
                    m.elapsed_s = elapsed_s;
                }
            }
            SupervisorMsg::SpawnDriver(spec, reply) => {
                let result = (spec.spawn)(myself.get_cell()).await;
                match result {
                    Ok(cell) => {
                        let slot = state.next_slot;
                        state.next_slot += 1;
                        state.drivers.insert(
                            slot,
                            DriverSlot {
                                spec,
                                cell: Some(cell),
                                restarts: VecDeque::new(),
                                total_restarts: 0,
                                stopping: false,
                            },
                        );
                        let _ = reply.send(Ok(()));
                    }
                    Err(e) => {
                        let _ = reply.send(Err(e));
                    }
                }
            }
            SupervisorMsg::StopDrivers(mission, reply) => {
                state.stop_drivers(mission).await;
                let _ = reply.send(());
            }
            SupervisorMsg::Respawn(slot_id) => {
                let Some(slot) = state.drivers.get_mut(&slot_id) else { return Ok(()) };
                if slot.stopping || slot.cell.is_some() {
                    return Ok(());
                }
                match (slot.spec.spawn)(myself.get_cell()).await {
                    Ok(cell) => {
                        slot.cell = Some(cell);
                        slot.total_restarts += 1;
                        health(
                            &state.hub,
                            &slot.spec.name,
                            HealthKind::Restarted,
                            format!("restart {}", slot.total_restarts),
                        );
                    }
                    Err(e) => {
                        health(
                            &state.hub,
                            &slot.spec.name,
                            HealthKind::Failed,
                            format!("restart failed: {e}"),
                        );
                        schedule_restart(&myself, state, slot_id);
                    }
                }
            }
            SupervisorMsg::Hub(reply) => {
                let _ = reply.send(state.hub.clone());
            }
        }
        Ok(())
    }

    async fn handle_supervisor_evt(
        &self,
        myself: ActorRef<SupervisorMsg>,
        event: SupervisionEvent,
        state: &mut SupervisorState,
    ) -> ActorResult {
        match event {
            SupervisionEvent::ActorFailed(cell, err) => {
                if let Some(slot_id) = state.slot_of(&cell) {
                    if let Some(slot) = state.drivers.get_mut(&slot_id) {
                        slot.cell = None;
                        tracing::warn!(driver = %slot.spec.name, %err, "driver failed");
                        health(&state.hub, &slot.spec.name, HealthKind::Failed, err.to_string());
                    }
                    schedule_restart(&myself, state, slot_id);
                } else if let Some(id) = state.mission_of(&cell) {
                    tracing::error!(mission = id, %err, "mission failed");
                    if let Some(m) = state.missions.get_mut(&id) {
                        m.state = MissionState::Failed;
                        m.error = Some(err.to_string());
                        m.finished_unix_ms.get_or_insert_with(unix_ms);
                        m.actor = None;
                    }
                    // Followers, and its telemetry forwarder, wait for its end.
                    let message = err.to_string();
                    let event = MissionEvent { mission_id: id, state: MissionState::Failed, message };
                    publish(&state.hub, TelemetryEvent::Mission(event));
                    state.save(id);
                    state.stop_drivers(id).await;
                    state.answer_waiting(id);
                }
            }
            SupervisionEvent::ActorTerminated(cell, _, _) => {
                if let Some(id) = state.mission_of(&cell) {
                    if let Some(m) = state.missions.get_mut(&id) {
                        if !m.state.is_finished() {
                            m.state = MissionState::Failed;
                            let message = m.error.get_or_insert_with(|| "stopped before finishing".into());
                            let message = message.clone();
                            m.finished_unix_ms.get_or_insert_with(unix_ms);
                            let event = MissionEvent { mission_id: id, state: MissionState::Failed, message };
                            publish(&state.hub, TelemetryEvent::Mission(event));
                        }
                        m.actor = None;
                    }
                    state.save(id);
                    state.stop_drivers(id).await;
                    state.answer_waiting(id);
                } else if let Some(slot_id) = state.slot_of(&cell) {
                    // A driver actor that stopped by itself without failing: treat it as failed.
                    if let Some(slot) = state.drivers.get_mut(&slot_id) {
                        slot.cell = None;
                        health(&state.hub, &slot.spec.name, HealthKind::Failed, "stopped unexpectedly");
                    }
                    schedule_restart(&myself, state, slot_id);
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// Applies the restart policy to a failed driver: schedule its restart, or escalate.
fn schedule_restart(myself: &ActorRef<SupervisorMsg>, state: &mut SupervisorState, slot_id: u64) {
    let Some(slot) = state.drivers.get_mut(&slot_id) else { return };
    let p = &slot.spec.policy;
    let now = slot.spec.timebase.now_ns();
    let window_ns = crate::model::time::secs_to_ns(p.window_s);
    while slot.restarts.front().is_some_and(|t| now - t > window_ns) {
        slot.restarts.pop_front();
    }
    if slot.restarts.len() as u32 >= p.max_restarts {
        let name = slot.spec.name.clone();
        let mission = slot.spec.mission;
        let escalation = p.on_exhausted;
        slot.stopping = true;
        tracing::error!(driver = %name, "restart budget spent");
        health(
            &state.hub,
            &name,
            HealthKind::Escalated,
            format!("{} restarts in {} s: budget spent ({escalation:?})", p.max_restarts, p.window_s),
        );
        if escalation == Escalation::FailMission {
            if let Some(a) = state.missions.get(&mission).and_then(|m| m.actor.clone()) {
                tell(&a, MissionMsg::Fail(format!("driver {name} spent its restart budget")));
            }
        }
        return;
    }
    let backoff_ms = (p.initial_backoff_ms * 2f64.powi(slot.restarts.len() as i32)).min(p.max_backoff_ms);
    slot.restarts.push_back(now);
    let delay = slot.spec.timebase.real((backoff_ms * 1e6) as i64);
    myself.send_after(delay, move || SupervisorMsg::Respawn(slot_id));
}
