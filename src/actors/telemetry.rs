//! The telemetry hub: every pose, health and mission event goes through here to a bounded
//! broadcast (a slow subscriber loses old events, it never stalls the fleet), and the hub keeps the
//! latest state of each robot and each source's health for snapshots.

use std::collections::BTreeMap;
use std::sync::Arc;

use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use serde::Serialize;
use tokio::sync::broadcast;

use super::{tell, ActorResult};
use crate::drivers::provider::DriverKind;
use crate::model::observation::ObservationKind;

/// A robot's pose as the fleet knows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseEvent {
    pub robot: String,
    /// Stamp in the robot's own clock.
    pub stamp_ns: i64,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    /// Row-major 3×3 covariance of (x, y, θ).
    pub cov: [f64; 9],
    /// The proprioceptive-only (BR) estimate, if the robot keeps one.
    pub dead_reckoning: Option<[f64; 3]>,
    /// Ground truth, in simulation only.
    pub truth: Option<[f64; 3]>,
}

/// Per-robot localization health.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct RobotStatus {
    pub robot: String,
    pub initialized: bool,
    /// How old its estimate's last correction is (a fix, an observation fused).
    pub last_fix_age_s: Option<f64>,
    /// A member's: no observation of it fused for 2 s (`actors::member::UNCORRECTED_AFTER_NS`),
    /// so it dead-reckons on its own. Never set for the leader, which no one observes.
    pub uncorrected: bool,
    pub fused: u64,
    pub rejected: BTreeMap<String, u64>,
    pub last_nis: Option<f64>,
    pub clock_offset_ms: Option<f64>,
    pub link_rtt_ms: Option<f64>,
    pub blocked: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HealthKind {
    Failed,
    Restarted,
    Stale,
    Escalated,
    Sample,
    /// A condition an operator should see that is not a failure (a robot's stall, e-stop, battery).
    Warning,
}

impl HealthKind {
    pub const ALL: [HealthKind; 6] = [
        HealthKind::Failed,
        HealthKind::Restarted,
        HealthKind::Stale,
        HealthKind::Escalated,
        HealthKind::Sample,
        HealthKind::Warning,
    ];

    /// Its name as serialized.
    pub fn as_str(self) -> &'static str {
        match self {
            HealthKind::Failed => "failed",
            HealthKind::Restarted => "restarted",
            HealthKind::Stale => "stale",
            HealthKind::Escalated => "escalated",
            HealthKind::Sample => "sample",
            HealthKind::Warning => "warning",
        }
    }
}

/// What a health event is about: a device driver of a robot, one of the actors that stand for
/// it, or its base's own report. Written `robot/part` (`leader/laser`, `amigo-1/agent`) wherever
/// it is shown.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SourceId {
    pub robot: String,
    pub part: SourcePart,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SourcePart {
    Driver(DriverKind),
    /// The in-process estimator (the leader's robot actor).
    Robot,
    Proxy,
    Agent,
    Fusion,
    Detector,
    Blockage,
    /// The robot's ARCOS base (stall, e-stop, battery).
    Arcos,
    /// The mission's pilot of a robot it drives: its safety stops.
    Pilot,
}

impl SourcePart {
    pub fn as_str(self) -> &'static str {
        match self {
            SourcePart::Driver(k) => k.as_str(),
            SourcePart::Robot => "robot",
            SourcePart::Proxy => "proxy",
            SourcePart::Agent => "agent",
            SourcePart::Fusion => "fusion",
            SourcePart::Detector => "detector",
            SourcePart::Blockage => "blockage",
            SourcePart::Arcos => "arcos",
            SourcePart::Pilot => "pilot",
        }
    }
}

impl SourceId {
    pub fn new(robot: &str, part: SourcePart) -> Self {
        SourceId { robot: robot.to_owned(), part }
    }

    /// The driver of device `kind` of `robot`.
    pub fn driver(robot: &str, kind: DriverKind) -> Self {
        SourceId::new(robot, SourcePart::Driver(kind))
    }
}

impl std::fmt::Display for SourceId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.robot, self.part.as_str())
    }
}

impl Serialize for SourceId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// Something about an actor or a driver.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HealthEvent {
    pub source: SourceId,
    pub kind: HealthKind,
    pub message: String,
    /// For `Sample` reports: samples per second and age of the last one.
    pub rate_hz: Option<f64>,
    pub last_sample_age_s: Option<f64>,
    /// Messages waiting in the actor's mailbox.
    pub backlog: Option<i64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MissionEvent {
    pub mission_id: u64,
    pub state: super::supervisor::MissionState,
    pub message: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObservationEvent {
    pub robot: String,
    pub stamp_ns: i64,
    pub kind: ObservationKind,
    pub fused: bool,
    pub reason: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum TelemetryEvent {
    Pose(PoseEvent),
    Status(RobotStatus),
    Health(HealthEvent),
    Mission(MissionEvent),
    Observation(ObservationEvent),
}

impl TelemetryEvent {
    /// Its `type` as it is serialized.
    pub fn type_name(&self) -> &'static str {
        match self {
            TelemetryEvent::Pose(_) => "pose",
            TelemetryEvent::Status(_) => "status",
            TelemetryEvent::Health(_) => "health",
            TelemetryEvent::Mission(_) => "mission",
            TelemetryEvent::Observation(_) => "observation",
        }
    }

    /// The robot it is about (for health, the robot part of its source), if any.
    pub fn robot(&self) -> Option<&str> {
        match self {
            TelemetryEvent::Pose(e) => Some(&e.robot),
            TelemetryEvent::Status(e) => Some(&e.robot),
            TelemetryEvent::Health(e) => Some(&e.source.robot),
            TelemetryEvent::Mission(_) => None,
            TelemetryEvent::Observation(e) => Some(&e.robot),
        }
    }
}

/// Publishes every event the hub broadcasts on the group's zenoh session, as the JSON the
/// WebSocket streams, until mission `mission_id` has reached its last state (that event
/// published) or the hub's channel closes. Events this falls behind on are dropped by the
/// channel, and said so.
pub async fn forward_to_zenoh(
    mut events: broadcast::Receiver<Published>,
    publisher: crate::drivers::net::TelemetryPublisher,
    mission_id: u64,
) {
    loop {
        match events.recv().await {
            Ok(p) => {
                let Ok(json) = serde_json::to_string(&p.event) else { continue };
                publisher.publish(p.event.robot(), p.event.type_name(), json).await;
                if matches!(&p.event, TelemetryEvent::Mission(m) if m.mission_id == mission_id && m.state.is_finished())
                {
                    break;
                }
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!("telemetry on zenoh fell behind: {n} events dropped");
            }
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
}

/// Health of one source as the hub has seen it.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct SourceHealth {
    pub alive: bool,
    pub restarts: u64,
    pub failures: u64,
    pub rate_hz: Option<f64>,
    pub last_sample_age_s: Option<f64>,
    pub backlog: Option<i64>,
    /// Non-fatal problems it reported (corrupt packets dropped, commands refused, safety stops).
    pub warnings: u64,
    /// The last thing it said (rate reports say nothing and leave it).
    pub last_message: String,
}

/// The latest of everything.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct FleetSnapshot {
    pub poses: BTreeMap<String, PoseEvent>,
    pub status: BTreeMap<String, RobotStatus>,
    pub health: BTreeMap<String, SourceHealth>,
    /// The mission's last [`MAX_ALERTS`] alerts, oldest first.
    pub alerts: std::collections::VecDeque<Alert>,
}

/// Alerts kept for operators who open the dashboard mid-mission.
pub const MAX_ALERTS: usize = 200;

/// A health event worth an operator's attention (a warning, a failure, a restart), with when.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Alert {
    /// Wall-clock time the hub got it, milliseconds since the Unix epoch.
    pub unix_ms: u64,
    pub source: String,
    pub kind: HealthKind,
    pub message: String,
}

/// An event as the hub broadcast it, with the moment it did (for latency measurements).
#[derive(Debug, Clone)]
pub struct Published {
    pub at: std::time::Instant,
    pub event: TelemetryEvent,
}

/// Ground truth of a robot at a stamp in that robot's own clock: in simulation only, and only for
/// display and scoring. The hub attaches it to pose events; no estimator ever sees it.
pub type TruthFn = Arc<dyn Fn(&str, i64) -> Option<[f64; 3]> + Send + Sync>;

pub enum HubMsg {
    Publish(TelemetryEvent),
    Snapshot(RpcReplyPort<FleetSnapshot>),
    Subscribe(RpcReplyPort<broadcast::Receiver<Published>>),
    /// Where ground truth comes from (a simulated mission), or `None` (real robots).
    SetTruth(Option<TruthFn>),
    /// Forget robots, sources and the truth source (a new mission starts).
    Clear,
}

pub struct TelemetryHub;

pub struct HubState {
    tx: broadcast::Sender<Published>,
    snapshot: FleetSnapshot,
    truth: Option<TruthFn>,
}

/// Events buffered per subscriber before the oldest are dropped.
pub const BROADCAST_CAPACITY: usize = 4096;

impl Actor for TelemetryHub {
    type Msg = HubMsg;
    type State = HubState;
    type Arguments = ();

    async fn pre_start(&self, _: ActorRef<HubMsg>, _: ()) -> Result<HubState, ActorProcessingErr> {
        let (tx, _) = broadcast::channel(BROADCAST_CAPACITY);
        Ok(HubState { tx, snapshot: FleetSnapshot::default(), truth: None })
    }

    async fn handle(&self, _: ActorRef<HubMsg>, msg: HubMsg, state: &mut HubState) -> ActorResult {
        match msg {
            HubMsg::Publish(mut event) => {
                if let (TelemetryEvent::Pose(p), Some(truth)) = (&mut event, &state.truth) {
                    if p.truth.is_none() {
                        p.truth = truth(&p.robot, p.stamp_ns);
                    }
                }
                let snap = &mut state.snapshot;
                match &event {
                    TelemetryEvent::Pose(p) => {
                        snap.poses.insert(p.robot.clone(), p.clone());
                    }
                    TelemetryEvent::Status(s) => {
                        snap.status.insert(s.robot.clone(), s.clone());
                    }
                    TelemetryEvent::Health(h) => {
                        let entry = snap.health.entry(h.source.to_string()).or_default();
                        match h.kind {
                            HealthKind::Failed | HealthKind::Stale | HealthKind::Escalated => {
                                entry.alive = false;
                                entry.failures += 1;
                            }
                            HealthKind::Restarted => {
                                entry.alive = true;
                                entry.restarts += 1;
                            }
                            HealthKind::Warning => entry.warnings += 1,
                            HealthKind::Sample => {
                                entry.alive = true;
                                entry.rate_hz = h.rate_hz.or(entry.rate_hz);
                                entry.last_sample_age_s = h.last_sample_age_s.or(entry.last_sample_age_s);
                                entry.backlog = h.backlog;
                            }
                        }
                        if !h.message.is_empty() {
                            entry.last_message = h.message.clone();
                        }
                        if h.kind != HealthKind::Sample {
                            if snap.alerts.len() == MAX_ALERTS {
                                snap.alerts.pop_front();
                            }
                            let unix_ms = std::time::SystemTime::now()
                                .duration_since(std::time::UNIX_EPOCH)
                                .map_or(0, |d| d.as_millis() as u64);
                            let (source, message) = (h.source.to_string(), h.message.clone());
                            snap.alerts.push_back(Alert { unix_ms, source, kind: h.kind, message });
                        }
                    }
                    TelemetryEvent::Mission(_) | TelemetryEvent::Observation(_) => {}
                }
                // No subscribers is not an error: nobody is watching.
                let _ = state.tx.send(Published { at: std::time::Instant::now(), event });
            }
            HubMsg::Snapshot(reply) => {
                let _ = reply.send(state.snapshot.clone());
            }
            HubMsg::Subscribe(reply) => {
                let _ = reply.send(state.tx.subscribe());
            }
            HubMsg::SetTruth(truth) => state.truth = truth,
            HubMsg::Clear => {
                state.snapshot = FleetSnapshot::default();
                state.truth = None;
            }
        }
        Ok(())
    }
}

/// Publishes an event; a hub that is gone (shutdown) is not an error for the publisher.
pub fn publish(hub: &ActorRef<HubMsg>, event: TelemetryEvent) {
    tell(hub, HubMsg::Publish(event));
}

/// Publishes a health event.
pub fn health(hub: &ActorRef<HubMsg>, source: &SourceId, kind: HealthKind, message: impl Into<String>) {
    publish(
        hub,
        TelemetryEvent::Health(HealthEvent {
            source: source.clone(),
            kind,
            message: message.into(),
            rate_hz: None,
            last_sample_age_s: None,
            backlog: None,
        }),
    );
}

/// A pose event from a belief.
pub fn pose_event(
    robot: &str,
    stamp_ns: i64,
    belief: &crate::model::belief::Belief,
    dead_reckoning: Option<&crate::model::belief::Belief>,
) -> PoseEvent {
    let mut cov = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            cov[3 * r + c] = belief.cov[(r, c)];
        }
    }
    PoseEvent {
        robot: robot.to_owned(),
        stamp_ns,
        x_m: belief.mean.x,
        y_m: belief.mean.y,
        heading_rad: belief.mean.z,
        cov,
        dead_reckoning: dead_reckoning.map(|b| [b.mean.x, b.mean.y, b.mean.z]),
        truth: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `as_str` is what serde writes, for every health kind and mission state (the store reads
    /// states back through serde).
    #[test]
    fn names_are_the_serialized_names() {
        for kind in HealthKind::ALL {
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
        }
        for state in super::super::supervisor::MissionState::ALL {
            assert_eq!(serde_json::to_value(state).unwrap(), state.as_str());
        }
    }

    /// The type a zenoh key and a stream filter name is the one in the JSON.
    #[test]
    fn an_events_type_name_is_its_serialized_type() {
        let mission = TelemetryEvent::Mission(MissionEvent {
            mission_id: 3,
            state: super::super::supervisor::MissionState::Running,
            message: String::new(),
        });
        let health = TelemetryEvent::Health(HealthEvent {
            source: SourceId::new("amigo-1", SourcePart::Proxy),
            kind: HealthKind::Warning,
            message: "x".into(),
            rate_hz: None,
            last_sample_age_s: None,
            backlog: None,
        });
        for (event, robot) in [(mission, None), (health, Some("amigo-1"))] {
            let json = serde_json::to_value(&event).unwrap();
            assert_eq!(json["type"], event.type_name());
            assert_eq!(event.robot(), robot);
        }
    }

    #[tokio::test]
    async fn alerts_are_kept_for_late_viewers_samples_are_not_and_a_new_mission_clears_them() {
        let (hub, _) = Actor::spawn(None, TelemetryHub, ()).await.unwrap();
        let source = SourceId::new("leader", SourcePart::Robot);
        health(&hub, &source, HealthKind::Sample, "");
        health(&hub, &source, HealthKind::Restarted, "after a panic");
        for i in 0..MAX_ALERTS {
            health(&hub, &source, HealthKind::Warning, format!("warning {i}"));
        }
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        assert_eq!(snap.alerts.len(), MAX_ALERTS, "bounded");
        assert_eq!(snap.alerts[0].message, "warning 0", "the oldest dropped first: the restart");
        assert_eq!(snap.alerts[MAX_ALERTS - 1].message, format!("warning {}", MAX_ALERTS - 1));
        assert!(snap.alerts.iter().all(|a| a.kind == HealthKind::Warning && a.source == "leader/robot"));
        assert!(snap.alerts[0].unix_ms > 1_700_000_000_000);
        hub.cast(HubMsg::Clear).unwrap();
        assert!(ractor::call!(hub, HubMsg::Snapshot).unwrap().alerts.is_empty());
        hub.stop(None);
    }
}
