//! A replay of a recorded dataset scored against its ground truth (`fleetloc replay mrclam`'s
//! report, and the report of such a replay run as a mission): the figures only; scoring them is
//! `eval::replay`'s.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{mean, rms, ReadingCounts};

/// Errors of one estimate (the corrected one, or dead reckoning) over the scored window.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseErrors {
    pub position_rmse_m: f64,
    /// Time-averaged position error (not an RMSE).
    pub position_mean_m: f64,
    pub position_max_m: f64,
    pub heading_rmse_deg: f64,
}

impl PoseErrors {
    pub fn of(position: &[f64], heading: &[f64]) -> Self {
        PoseErrors {
            position_rmse_m: rms(position),
            position_mean_m: mean(position),
            position_max_m: position.iter().copied().fold(0.0, f64::max),
            heading_rmse_deg: rms(heading).to_degrees(),
        }
    }
}

/// One robot's scores over the window.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RobotScore {
    pub estimate: PoseErrors,
    pub dead_reckoning: PoseErrors,
    /// Estimate position RMSE over dead-reckoning position RMSE.
    pub rmse_ratio_to_dead_reckoning: f64,
    /// Mean NEES of the full pose (3 dof: 3 when the covariance is honest).
    pub nees_mean: f64,
    /// The 95 % band of `nees_mean` for a consistent filter over the samples, as if independent
    /// (at 20 Hz they are not: a guide, not a test).
    #[serde(default)]
    pub nees_band: Option<(f64, f64)>,
    /// Share of the samples whose true position lies inside the 2σ ellipse (86.5 % if consistent).
    #[serde(default)]
    pub within_2sigma: f64,
    /// Samples scored, and seconds of the window without ground truth.
    pub scored_samples: usize,
    pub unscored_s: f64,
}

/// One robot in a replay report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayRobotReport {
    pub id: String,
    pub uses_landmarks: bool,
    pub score: RobotScore,
    /// Observations fused into this robot's estimate, and rejected by reason (the χ² gate: `gated`).
    pub fused: u64,
    pub rejected: BTreeMap<String, u64>,
    /// Mean NIS per degree of freedom of the readings fused (1 if consistent).
    #[serde(default)]
    pub nis_per_dof: Option<f64>,
    /// This robot's own readings and what became of them.
    pub readings: ReadingCounts,
    /// Ground-truth gaps inside the window (nothing is scored there).
    pub truth_gaps: u64,
    /// Observations sent to this robot's estimator, and the longest stretch of the window
    /// without one (dead reckoning only).
    pub corrections: u64,
    pub longest_without_correction_s: f64,
    /// Evaluation bound: the RMSE of dead reckoning restarted from the true pose at every
    /// correction (`eval::replay::perfect_fix_rmse`), and its ratio to plain dead reckoning's.
    pub perfect_fix_rmse_m: Option<f64>,
    pub perfect_fix_ratio_to_dead_reckoning: Option<f64>,
}

/// All robots together.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct OverallScore {
    /// CoLo's metric: position error pooled over robots in 1 s bins, averaged over full bins.
    pub mean_position_error_m: f64,
    pub bins: usize,
    /// RMSE over every scored sample of every robot.
    pub position_rmse_m: f64,
    pub heading_rmse_deg: f64,
    pub dead_reckoning_position_rmse_m: f64,
    pub dead_reckoning_mean_position_error_m: f64,
}

/// `fleetloc replay`'s report (`--report FILE`, and `report.json` under `--out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    pub dataset: String,
    pub protocol: String,
    pub window_start_unix_s: f64,
    pub window_s: f64,
    /// Wall-clock time of the replay itself (loading excluded), and data seconds per wall second.
    pub wall_s: f64,
    pub load_s: f64,
    pub speedup: f64,
    pub sample_hz: f64,
    pub robots: Vec<ReplayRobotReport>,
    pub overall: OverallScore,
    pub quirks: Quirks,
    /// The best published result for this replay, where one exists: Dataset 6, colo protocol,
    /// the 600 s window (CoLo GS-CI, heading from ground truth).
    #[serde(default)]
    pub published_best_mean_position_error_m: Option<f64>,
}

/// Irregularities of the recordings, by kind, as repaired while reading.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Quirks {
    /// Odometry rows sharing a stamp with the previous row (the last one is kept).
    pub odometry_duplicate_stamps: u64,
    /// Ground-truth rows sharing a stamp with the previous row (the last one is kept).
    pub truth_duplicate_stamps: u64,
    /// Rows stamped before the previous one (re-sorted).
    pub rows_out_of_order: u64,
    /// Odometry intervals longer than 0.1 s.
    pub odometry_gaps: u64,
    pub longest_odometry_gap_s: f64,
}
