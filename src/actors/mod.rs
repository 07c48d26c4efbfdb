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
pub mod member;
pub mod mission;
pub mod replay;
pub mod robot;
pub mod sensor;
pub mod supervisor;
pub mod telemetry;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::drivers::clock::Clock;
use crate::model::belief::Belief;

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

/// What each robot's estimator says now, shared for evaluation in simulation only: the mission
/// scores these against ground truth. Members' entries are stamped in their own clocks.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardEntry {
    pub stamp_ns: i64,
    pub ar: Belief,
    pub br: Option<Belief>,
}

pub type EstimateBoard = Arc<Mutex<BTreeMap<String, BoardEntry>>>;

/// Writes an estimate to the board, taking over a lock poisoned by a panicking writer.
pub fn post_estimate(board: &EstimateBoard, robot: &str, entry: BoardEntry) {
    crate::sync::lock(board).insert(robot.to_owned(), entry);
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
