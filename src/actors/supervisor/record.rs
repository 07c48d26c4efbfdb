//! What the supervisor knows of each mission, as operators and the mission store see it.

use std::sync::Arc;

use ractor::ActorRef;
use serde::{Deserialize, Serialize};

use crate::actors::mission::MissionMsg;
use crate::config::{Platform, Role};
use crate::report::Report;

/// Where a mission is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionState {
    Pending,
    Initializing,
    Running,
    Stopping,
    Done,
    Failed,
    /// Read back from the mission store: the process ended while the mission was not finished.
    Interrupted,
}

impl MissionState {
    pub const ALL: [MissionState; 7] = [
        MissionState::Pending,
        MissionState::Initializing,
        MissionState::Running,
        MissionState::Stopping,
        MissionState::Done,
        MissionState::Failed,
        MissionState::Interrupted,
    ];

    /// The states a mission ends in.
    pub const FINISHED: [MissionState; 3] =
        [MissionState::Done, MissionState::Failed, MissionState::Interrupted];

    pub fn is_finished(self) -> bool {
        Self::FINISHED.contains(&self)
    }

    /// Its name as serialized (the API's, the store's, a recording's log line).
    pub fn as_str(self) -> &'static str {
        match self {
            MissionState::Pending => "pending",
            MissionState::Initializing => "initializing",
            MissionState::Running => "running",
            MissionState::Stopping => "stopping",
            MissionState::Done => "done",
            MissionState::Failed => "failed",
            MissionState::Interrupted => "interrupted",
        }
    }
}

/// A robot of a mission as listed to operators.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotInfo {
    pub id: String,
    pub role: Role,
    pub platform: Platform,
}

/// What the dashboard draws under the robots, in the world (landmark) frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapView {
    pub landmarks: Vec<LandmarkView>,
    /// The leader's course, one lap sampled along its length (empty where there is none).
    pub course: Vec<[f64; 2]>,
    /// The arena: min x, min y, max x, max y.
    pub arena: [f64; 4],
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LandmarkView {
    pub id: String,
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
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
    /// The map of a mission without a scenario (a dataset replay's landmarks).
    #[serde(skip)]
    pub map: Option<Arc<MapView>>,
    #[serde(skip)]
    pub actor: Option<ActorRef<MissionMsg>>,
    /// Its observations' stages as timed so far (this process's missions).
    #[serde(skip)]
    pub latency: Option<crate::actors::LatencyBoard>,
}

impl MissionRecord {
    /// Takes a mission's new state (and its report or error, if it says one), unless it has
    /// already finished: its first end stands (a stop that crossed the end on its way is late).
    /// Whether it took it.
    pub fn update(&mut self, state: MissionState, report: Option<Report>, error: Option<String>) -> bool {
        if self.state.is_finished() {
            tracing::debug!(mission = self.id, ?state, "an update after the mission's end, ignored");
            return false;
        }
        self.state = state;
        if state.is_finished() {
            self.finished_unix_ms = Some(super::unix_ms());
        }
        if report.is_some() {
            self.report = report;
        }
        if error.is_some() {
            self.error = error;
        }
        true
    }

    /// A mission about to start: listed by `scenario`, its `robots` sorted by id.
    pub fn pending(
        id: u64,
        scenario: String,
        seed: u64,
        duration_s: f64,
        time_scale: f64,
        mut robots: Vec<RobotInfo>,
    ) -> Self {
        robots.sort_by(|a, b| a.id.cmp(&b.id));
        MissionRecord {
            id,
            scenario,
            seed,
            duration_s,
            time_scale,
            state: MissionState::Pending,
            robots,
            started_unix_ms: super::unix_ms(),
            finished_unix_ms: None,
            elapsed_s: 0.0,
            stop_requested: false,
            error: None,
            recording: None,
            report: None,
            config: None,
            map: None,
            actor: None,
            latency: None,
        }
    }
}

/// Forgets the oldest finished missions beyond the newest `keep` (as the mission store deletes
/// them), so that a long-lived server's memory and listings stay bounded; running ones stay.
pub fn forget_beyond(missions: &mut std::collections::BTreeMap<u64, MissionRecord>, keep: usize) {
    let finished: Vec<u64> = missions.values().filter(|m| m.state.is_finished()).map(|m| m.id).collect();
    for id in finished.iter().take(finished.len().saturating_sub(keep)) {
        missions.remove(id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mission(id: u64, state: MissionState) -> MissionRecord {
        MissionRecord { state, ..MissionRecord::pending(id, "paper".into(), 7, 60.0, 1.0, Vec::new()) }
    }

    #[test]
    fn a_mission_s_first_end_stands() {
        let mut m = mission(1, MissionState::Running);
        assert!(m.update(MissionState::Stopping, None, None));
        let report =
            crate::report::MissionOutcome { scenario: "paper".into(), ..Default::default() }.report();
        assert!(m.update(MissionState::Done, Some(report.clone()), None));
        assert!(m.finished_unix_ms.is_some());
        // A stop that crossed the end, then a failure of the actor's last moments: both late.
        assert!(!m.update(MissionState::Stopping, None, None));
        assert!(!m.update(MissionState::Failed, None, Some("late".into())));
        assert_eq!((m.state, m.error.as_deref(), m.report), (MissionState::Done, None, Some(report)));
    }

    #[test]
    fn the_oldest_finished_missions_are_forgotten_and_running_ones_kept() {
        let states = [MissionState::Done, MissionState::Running, MissionState::Failed, MissionState::Done];
        let mut missions: std::collections::BTreeMap<u64, MissionRecord> =
            states.iter().enumerate().map(|(i, s)| (i as u64 + 1, mission(i as u64 + 1, *s))).collect();
        forget_beyond(&mut missions, usize::MAX);
        assert_eq!(missions.len(), 4, "no limit: all kept");
        forget_beyond(&mut missions, 2);
        assert_eq!(missions.keys().copied().collect::<Vec<_>>(), [2, 3, 4], "1 went; 2 runs");
        forget_beyond(&mut missions, 1);
        assert_eq!(missions.keys().copied().collect::<Vec<_>>(), [2, 4]);
    }
}
