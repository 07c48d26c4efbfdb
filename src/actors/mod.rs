//! The actor runtime (ractor on tokio): one process on the leader that runs the paper's two phases
//! over the drivers. Actors own drivers and filters and pass messages; the math is in `model`.
//!
//! ```text
//! Supervisor ─┬─ MissionActor ─┬─ RobotActor (leader)      proprioceptive KF + EKF of the leader
//!             │                ├─ MemberProxy × N ──link── MemberAgent × N (onboard logic)
//!             │                ├─ DetectorActor             frames → bearings (OpenCV off-thread)
//!             │                ├─ FusionActor               bearing + laser range → observations
//!             │                └─ BlockageResolver          hidden member → sonar relay
//!             ├─ SensorActor × drivers                      (restarted by the supervisor)
//!             └─ TelemetryHub                               pose / health / mission fan-out
//! ```

pub mod blockage;
pub mod detector;
pub mod fusion;
pub mod graph;
pub mod member;
pub mod mission;
pub mod pilot;
pub mod recorder;
pub mod replay;
pub mod robot;
pub mod sensor;
pub mod supervisor;
pub mod telemetry;
#[cfg(test)]
mod test_actors;
pub mod truth;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::drivers::clock::Clock;
use crate::report::EstimateSample;

/// The mission's notion of time: a clock (sim time, ns) and how fast it runs against tokio's time,
/// so that periods given in sim time can be turned into timer durations.
#[derive(Debug, Clone)]
pub struct Timebase {
    pub clock: Arc<dyn Clock>,
    /// Sim seconds per tokio second.
    pub factor: f64,
}

impl Timebase {
    pub fn now_ns(&self) -> i64 {
        self.clock.now_ns()
    }

    /// The tokio duration of `sim_ns` of sim time (at least 1 µs, so intervals never spin).
    pub fn real(&self, sim_ns: i64) -> Duration {
        Duration::from_nanos(((sim_ns.max(1) as f64) / self.factor).max(1_000.0) as u64)
    }
}

/// The latest estimate of every robot, for scoring in simulation: each robot's estimator actor (the
/// leader's robot actor, each member's agent) writes its own entry; the mission's recorder reads
/// them all. Shared state rather than messages on purpose: the recorder samples every robot at one
/// instant of the mission clock, which a round of calls could not (each would be answered behind
/// that robot's mailbox backlog, at a later estimate). One writer per entry, one reader; members'
/// entries are stamped in their own clocks.
#[derive(Debug, Clone, Default)]
pub struct EstimateBoard(Arc<Mutex<BTreeMap<String, EstimateSample>>>);

impl EstimateBoard {
    /// Writes `robot`'s estimate, taking over a lock poisoned by a panicking writer.
    pub fn post(&self, robot: &str, sample: EstimateSample) {
        crate::sync::lock(&self.0).insert(robot.to_owned(), sample);
    }

    pub fn get(&self, robot: &str) -> Option<EstimateSample> {
        crate::sync::lock(&self.0).get(robot).cloned()
    }

    /// Every robot's latest estimate, by id.
    pub fn snapshot(&self) -> BTreeMap<String, EstimateSample> {
        crate::sync::lock(&self.0).clone()
    }
}

/// The stages of a mission's member observations as timed so far: the fusion actor and the
/// proxies record into it, the report and the API read it without asking a busy actor.
#[derive(Debug, Clone, Default)]
pub struct LatencyBoard(Arc<Mutex<crate::report::latency::StageLatencies>>);

impl LatencyBoard {
    pub fn record(&self, stage: crate::report::latency::Stage, ns: i64) {
        crate::sync::lock(&self.0).record(stage, ns);
    }

    pub fn snapshot(&self) -> crate::report::latency::StageLatencies {
        crate::sync::lock(&self.0).clone()
    }
}

/// Messages sent to an actor and not yet handled (ractor keeps no queue length): senders count
/// what they cast, the actor counts what it handles. Shown in health as the mailbox backlog.
#[derive(Debug, Clone, Default)]
pub struct Backlog(Arc<std::sync::atomic::AtomicI64>);

impl Backlog {
    pub fn sent(&self) {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    pub fn handled(&self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
    }

    pub fn get(&self) -> i64 {
        self.0.load(std::sync::atomic::Ordering::Relaxed).max(0)
    }
}

/// A short error for actor results.
pub type ActorResult = Result<(), ractor::ActorProcessingErr>;

/// Messages cast to actors that had already stopped (see [`tell`]).
static LOST_MESSAGES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Casts `msg` to `to`. A cast fails only when the actor has stopped — a mission winding down, or
/// an actor that failed and is reported by its supervisor — so the message is dropped, counted
/// ([`lost_messages`]) and logged at debug: never silently, never as an error of its own.
pub fn tell<M: ractor::Message>(to: &ractor::ActorRef<M>, msg: M) {
    if to.cast(msg).is_err() {
        let n = LOST_MESSAGES.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        tracing::debug!(actor = ?to.get_name(), lost = n, "message to a stopped actor dropped");
    }
}

/// How many messages [`tell`] has dropped in this process.
pub fn lost_messages() -> u64 {
    LOST_MESSAGES.load(std::sync::atomic::Ordering::Relaxed)
}
