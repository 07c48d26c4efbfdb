//! What the supervisor knows of each mission, as operators and the mission store see it.

use std::sync::Arc;

use ractor::ActorRef;
use serde::{Deserialize, Serialize};

use super::MissionState;
use crate::actors::mission::MissionMsg;
use crate::config::{Platform, Role};
use crate::report::Report;

/// A robot of a mission as listed to operators.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotInfo {
    pub id: String,
    pub role: Role,
    pub platform: Platform,
}

/// What the supervisor knows of a mission.
#[derive(Debug, Clone, Serialize)]
pub struct MissionRecord {
    pub id: u64,
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    /// Sim seconds per wall-clock second.
    pub time_scale: f64,
    pub state: MissionState,
    /// Robots sorted by id.
    pub robots: Vec<RobotInfo>,
    /// Wall-clock start and end, milliseconds since the Unix epoch.
    pub started_unix_ms: u64,
    pub finished_unix_ms: Option<u64>,
    /// Simulated seconds since the mission began (initialization included).
    pub elapsed_s: f64,
    pub stop_requested: bool,
    pub error: Option<String>,
    /// The MCAP file it is recorded to (`GET /api/missions/{id}/recording` serves it).
    pub recording: Option<String>,
    pub report: Option<Report>,
    /// The scenario it runs (for maps and views; the mission has its own copy). `None` for a
    /// stored mission whose scenario no longer reads with this version's schema.
    #[serde(skip)]
    pub config: Option<Arc<crate::config::Config>>,
    #[serde(skip)]
    pub actor: Option<ActorRef<MissionMsg>>,
}
