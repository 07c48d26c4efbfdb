//! What a mission or a replay produces, below the actors that produce it and the evaluation that
//! reads it: estimates against ground truth along each robot's track, the counters of what was fused
//! and rejected, and the mission report with the paper's scoring (deviation sampled every 150 mm of
//! travelled path, before revision "BR" and after "AR"). Pure data and arithmetic: no actors, no I/O.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

pub mod dataset;
pub mod latency;
mod localized;
mod recording;
pub mod replayed;

pub use localized::{why_not_localized, CameraTallies};
pub use recording::RecordingSummary;

use crate::model::belief::Belief;
use crate::model::pose::Pose2;

/// One moment of one robot: where it really was, and what its estimators said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackSample {
    pub t_ns: i64,
    pub path_m: f64,
    pub truth: Pose2,
    pub ar: Belief,
    pub br: Option<Belief>,
}

/// What a robot's estimators said at one instant: the corrected estimate (AR) and, where kept,
/// dead reckoning (BR). Stamped in the robot's own clock.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateSample {
    pub stamp_ns: i64,
    /// The same instant in the leader's clock, for a member on a clock of its own once its clock
    /// estimate is known (else `None`): how old the estimate is, wherever it was made.
    pub stamp_leader_ns: Option<i64>,
    pub ar: Belief,
    pub br: Option<Belief>,
}

/// What became of one robot's camera readings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ReadingCounts {
    /// Readings in the window.
    pub total: u64,
    /// Sent to an estimator as an observation (the estimators count fused and gated).
    pub of_landmarks: u64,
    pub of_robots: u64,
    /// Barcodes in no list (misreads), and a robot reading its own barcode.
    pub unknown_barcode: u64,
    pub own_barcode: u64,
    /// Range not in (0, max_range_m] or bearing beyond ±π.
    pub implausible: u64,
    /// Readings the protocol does not use (robots 4 and 5 and landmarks in `colo`, members' in `leader`).
    pub unused_by_protocol: u64,
    /// Reference robot's belief unavailable at the stamp.
    pub no_reference: u64,
}

/// Errors of the corrected estimate (AR).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ArMetrics {
    pub rmse_m: f64,
    pub max_m: f64,
    pub final_m: f64,
    pub heading_rmse_rad: f64,
    pub nees_mean: f64,
    /// Points scored (one every 150 mm of path).
    pub samples: usize,
    /// 95 % band of `nees_mean` if consistent, the points taken as independent (they are not).
    #[serde(default)]
    pub nees_band: Option<(f64, f64)>,
    /// Share of the points inside the dashboard's 2σ ellipse (86.5 % if consistent).
    #[serde(default)]
    pub within_2sigma: f64,
}

/// Errors of the proprioceptive-only estimate (BR).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct BrMetrics {
    pub rmse_m: f64,
    pub max_m: f64,
    pub final_m: f64,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObservationCounts {
    pub fused: u64,
    pub rejected: BTreeMap<String, u64>,
    /// Times the estimate was taken for lost (a run of gated observations) and started again
    /// from the leader's fix.
    #[serde(default)]
    pub reinitialized: u64,
    /// Mean NIS per dof of what was fused (1 if consistent, a little less under the gate) and its
    /// 95 % band: the leader's landmark sightings; the leader's readings of a member, its relays.
    #[serde(default)]
    pub nis_per_dof: Option<f64>,
    #[serde(default)]
    pub nis_band: Option<(f64, f64)>,
}

/// What the leader's camera pipeline made of one target (a landmark or a member's column): how
/// often it was detected, how many detections became observations (or fixes), and why the rest
/// did not.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TargetTally {
    pub detected: u64,
    pub used: u64,
    /// Of those used, how many were a landmark's bearing alone (the laser found no range on it).
    #[serde(default)]
    pub bearing_only: u64,
    pub rejected: BTreeMap<String, u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotReport {
    pub id: String,
    pub role: String,
    /// Whether the robot had an estimate at any time of the run phase. A robot that never had one
    /// has no errors to report (`ar`, `br` and the trend are null), not errors of zero.
    pub localized: bool,
    /// Why a robot that was never localized was not: what the leader's camera saw of it (or of
    /// the landmarks, for the leader).
    pub not_localized_because: Option<String>,
    /// Position error at the end of the initialization phase (the paper: < 10 mm).
    pub init_error_m: Option<f64>,
    pub path_length_m: f64,
    pub ar: Option<ArMetrics>,
    /// Null also where no dead reckoning was kept.
    pub br: Option<BrMetrics>,
    pub observations: ObservationCounts,
    /// What the leader's camera made of this member's column (members only).
    pub sightings: Option<TargetTally>,
    pub blocked_s: f64,
    /// Seconds of the run this robot was stopped for safety (stale data or an uncertain pose:
    /// robots on ARCOS only), the group waiting for it.
    #[serde(default)]
    pub stopped_s: f64,
    /// Slope of the AR error against distance over the run (m per m): ≈ 0 when not cumulative.
    pub ar_error_trend_m_per_m: Option<f64>,
    /// Error of the member's estimate of the leader's clock at its last report (simulation only).
    pub clock_offset_error_ms: Option<f64>,
    /// That estimate itself, and when it was read (members only).
    #[serde(default)]
    pub clock_offset: Option<ClockOffsetEstimate>,
    /// The scored points (one every 150 mm of path), for plots.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub points: Vec<ScoredPoint>,
}

/// A member's estimate of the leader's clock, as its last pose report gave it: leader − member
/// (ms) at the report's stamp, read by the mission at `read_at_s` of the leader's clock (the report
/// is at most one report period and the link's delay older).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClockOffsetEstimate {
    pub leader_minus_member_ms: f64,
    pub read_at_s: f64,
}

/// One scored point: where the robot was, and where AR and BR put it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoredPoint {
    pub t_s: f64,
    pub path_m: f64,
    pub truth: [f64; 3],
    pub ar: [f64; 3],
    pub br: Option<[f64; 3]>,
    pub ar_deviation_m: f64,
    pub br_deviation_m: Option<f64>,
    /// NEES of the AR estimate here (3 dof; `None` if its covariance is singular).
    #[serde(default)]
    pub ar_nees: Option<f64>,
}

impl ScoredPoint {
    pub fn of(s: &TrackSample) -> Self {
        let v = |b: &Belief| [b.mean.x, b.mean.y, b.mean.z];
        ScoredPoint {
            t_s: s.t_ns as f64 * 1e-9,
            path_m: s.path_m,
            truth: [s.truth.x_m, s.truth.y_m, s.truth.heading_rad],
            ar: v(&s.ar),
            br: s.br.as_ref().map(v),
            ar_deviation_m: s.ar.pose().distance_to(&s.truth),
            br_deviation_m: s.br.as_ref().map(|b| b.pose().distance_to(&s.truth)),
            ar_nees: s.ar.nees(&s.truth),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct HealthReport {
    pub restarts: BTreeMap<String, u64>,
}

/// The mission report (`--report FILE`, and `GET /api/missions/{id}` when done).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    /// Seconds of the run phase: the scenario's duration, or less for a mission stopped early.
    pub duration_s: f64,
    pub robots: Vec<RobotReport>,
    pub health: HealthReport,
    pub relayed_ranges: u64,
    /// Frames and detections that did not become observations, by reason (detector and fusion).
    pub fusion_rejected: BTreeMap<String, u64>,
    /// What the leader's camera made of each landmark.
    pub landmarks: BTreeMap<String, TargetTally>,
    /// What the camera pipeline did.
    pub detection: DetectionReport,
    /// How long the stages of a member observation's way took: p50, p99, mean, max (ms) of the
    /// frame's capture to its detections, those to the observation handed to the member's proxy,
    /// the member's part (sent → taken by its estimator, taken → its estimate published) and the
    /// spans capture → sent and observed → taken (`report::latency::Stage`) — the mission's clock
    /// (real time: what this machine took; `--time-scale max`: the modelled delays only,
    /// computation taking no time on the paused clock).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub latency: BTreeMap<String, latency::StageLatency>,
    /// The MCAP file the mission was recorded to, if it was (`--record`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<Box<RecordingSummary>>,
    /// For a replay of a recording (`fleetloc replay mcap`): its estimates against the recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<Box<replayed::ReplayCheck>>,
    /// For a replay of a recorded dataset (MRCLAM) run as a mission: its scores against the
    /// dataset's ground truth, as `fleetloc replay mrclam --report` writes them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset: Option<Box<dataset::ReplayReport>>,
}

impl Report {
    /// The robots that were never localized, with the reason.
    pub fn not_localized(&self) -> Vec<(&str, &str)> {
        self.robots
            .iter()
            .filter(|r| !r.localized)
            .map(|r| (r.id.as_str(), r.not_localized_because.as_deref().unwrap_or("no estimate")))
            .collect()
    }
}

/// The twin-imaging detector's work over a mission.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DetectionReport {
    /// Frames detected (not dropped).
    pub frames: u64,
    /// Frames for which stage 1 (the whole frame) ran; the rest were measured in tracked regions only.
    pub stage1_frames: u64,
    pub detections: u64,
    /// Detections found in a region tracked from the previous frame.
    pub tracked: u64,
    /// Targets reported hidden behind a nearer one.
    pub occluded: u64,
    /// Mean compute time of stage 1 per frame it ran, and of stage 2 per target (µs, wall clock).
    pub stage1_mean_us: f64,
    pub stage2_mean_us: f64,
    /// §IV.A: observations whose worst-case bearing deviation atan(v·t/D), for the detection time t,
    /// exceeded the target's angular half-width, and the largest such deviation (degrees).
    pub deviation_exceeds_half_width: u64,
    pub max_deviation_deg: f64,
}

/// What a mission produced, for its report: every robot's track against the truth, what its
/// estimator fused and rejected, and what the leader's pipeline and the supervisor counted.
#[derive(Debug, Clone, Default)]
pub struct MissionOutcome {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    /// Every robot of the scenario: id and role (`leader`, `member`).
    pub robots: Vec<(String, String)>,
    pub tracks: BTreeMap<String, Vec<TrackSample>>,
    /// When the run phase began (scoring starts there).
    pub init_end_ns: i64,
    pub counters: BTreeMap<String, crate::model::estimator::Counters>,
    pub blocked_s: BTreeMap<String, f64>,
    /// Seconds of the run each robot was stopped for safety.
    pub stopped_s: BTreeMap<String, f64>,
    pub relayed_ranges: u64,
    pub clock_offset_error_ms: BTreeMap<String, f64>,
    pub clock_offsets: BTreeMap<String, ClockOffsetEstimate>,
    pub restarts: BTreeMap<String, u64>,
    pub fusion_rejected: BTreeMap<String, u64>,
    /// What the leader's camera made of the targets (`None`: no camera pipeline ran).
    pub camera: Option<CameraTallies>,
    pub detection: DetectionReport,
    /// Per stage of a member observation's way (`capture_to_detection`, …), on the mission's clock.
    pub latency: BTreeMap<String, latency::StageLatency>,
}

/// The paper's spacing of scored points along the path.
pub const SCORE_SPACING_M: f64 = 0.15;

impl MissionOutcome {
    /// The mission report: each robot's track scored every 150 mm of path from the run phase on.
    pub fn report(&self) -> Report {
        let mut robots: Vec<RobotReport> = Vec::new();
        for (id, role) in &self.robots {
            let track = self.tracks.get(id).map(Vec::as_slice).unwrap_or(&[]);
            let scored = score(track, SCORE_SPACING_M, self.init_end_ns);
            let init_error_m =
                track.iter().find(|s| s.t_ns >= self.init_end_ns).map(|s| s.ar.pose().distance_to(&s.truth));
            let c = self.counters.get(id);
            let nis = c.and_then(|c| c.nis_per_dof());
            let sightings = self.camera.as_ref().and_then(|c| c.members.get(id).cloned());
            let not_localized_because =
                scored.is_none().then(|| why_not_localized(self.camera.as_ref(), id, role == "leader"));
            robots.push(RobotReport {
                id: id.clone(),
                role: role.clone(),
                localized: scored.is_some(),
                not_localized_because,
                init_error_m,
                path_length_m: track.last().map_or(0.0, |s| s.path_m),
                ar: scored.as_ref().map(|s| s.ar.clone()),
                br: scored.as_ref().and_then(|s| s.br.clone()),
                sightings,
                observations: ObservationCounts {
                    fused: c.map_or(0, |c| c.fused),
                    reinitialized: c.map_or(0, |c| c.reinitializations),
                    nis_per_dof: nis.map(|(n, _)| n),
                    nis_band: nis.map(|(_, b)| b),
                    rejected: c.map(|c| c.rejected.clone()).unwrap_or_default(),
                },
                blocked_s: self.blocked_s.get(id).copied().unwrap_or(0.0),
                stopped_s: self.stopped_s.get(id).copied().unwrap_or(0.0),
                ar_error_trend_m_per_m: scored.as_ref().map(|s| s.trend_m_per_m),
                clock_offset_error_ms: self.clock_offset_error_ms.get(id).copied(),
                clock_offset: self.clock_offsets.get(id).copied(),
                points: sample_by_path(track, SCORE_SPACING_M, self.init_end_ns)
                    .into_iter()
                    .map(ScoredPoint::of)
                    .collect(),
            });
        }
        robots.sort_by(|a, b| a.id.cmp(&b.id));
        Report {
            scenario: self.scenario.clone(),
            seed: self.seed,
            duration_s: self.duration_s,
            robots,
            health: HealthReport { restarts: self.restarts.clone() },
            relayed_ranges: self.relayed_ranges,
            fusion_rejected: self.fusion_rejected.clone(),
            landmarks: self.camera.as_ref().map(|c| c.landmarks.clone()).unwrap_or_default(),
            detection: self.detection.clone(),
            latency: self.latency.clone(),
            recording: None,
            replay: None,
            dataset: None,
        }
    }
}

/// The paper's sampling: the samples at which the travelled path crosses each multiple of
/// `spacing_m`, from `start_ns` on.
pub fn sample_by_path(track: &[TrackSample], spacing_m: f64, start_ns: i64) -> Vec<&TrackSample> {
    let mut out = Vec::new();
    let mut next: Option<f64> = None;
    for s in track.iter().filter(|s| s.t_ns >= start_ns) {
        let mark = *next.get_or_insert(s.path_m);
        // (a hair of slack: paths that land on a mark up to rounding count as reaching it)
        if s.path_m >= mark - 1e-9 {
            out.push(s);
            next =
                Some(mark + spacing_m * ((s.path_m - mark) / spacing_m + 1e-9).floor().max(0.0) + spacing_m);
        }
    }
    out
}

/// Tracks as CSV (for plots and debugging): robot, time, path, truth, AR, BR, σ of AR.
pub fn tracks_csv(tracks: &[(String, &[TrackSample])]) -> String {
    let mut out = String::from("robot,t_s,path_m,x,y,th,ar_x,ar_y,ar_th,br_x,br_y,br_th,sx,sy,sth\n");
    for (id, track) in tracks {
        for s in *track {
            let br = s.br.map_or([f64::NAN; 3], |b| [b.mean.x, b.mean.y, b.mean.z]);
            out.push_str(&format!(
                "{id},{:.3},{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5}\n",
                s.t_ns as f64 * 1e-9,
                s.path_m,
                s.truth.x_m,
                s.truth.y_m,
                s.truth.heading_rad,
                s.ar.mean.x,
                s.ar.mean.y,
                s.ar.mean.z,
                br[0],
                br[1],
                br[2],
                s.ar.cov[(0, 0)].sqrt(),
                s.ar.cov[(1, 1)].sqrt(),
                s.ar.cov[(2, 2)].sqrt()
            ));
        }
    }
    out
}

/// The mean (0 for none).
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Root mean square (0 for none).
pub fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }
}

/// Least-squares slope of `y` against `x`.
fn slope(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    if x.len() < 2 {
        return 0.0;
    }
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

/// A track's scores: AR, BR where dead reckoning was kept, and the trend of the AR error with
/// distance (m per m).
#[derive(Debug, Clone, PartialEq)]
pub struct Scored {
    pub ar: ArMetrics,
    pub br: Option<BrMetrics>,
    pub trend_m_per_m: f64,
}

/// AR and BR metrics of one track, sampled every `spacing_m` of path from `start_ns`, plus the
/// trend of the AR error with distance; `None` for a track with no estimate in that time.
pub fn score(track: &[TrackSample], spacing_m: f64, start_ns: i64) -> Option<Scored> {
    let points = sample_by_path(track, spacing_m, start_ns);
    if points.is_empty() {
        return None;
    }
    let err = |b: &Belief, t: &Pose2| b.pose().distance_to(t);
    let ar: Vec<f64> = points.iter().map(|s| err(&s.ar, &s.truth)).collect();
    let heading: Vec<f64> =
        points.iter().map(|s| crate::model::angle::wrap_angle(s.ar.mean.z - s.truth.heading_rad)).collect();
    let nees: Vec<f64> = points.iter().filter_map(|s| s.ar.nees(&s.truth)).collect();
    let within = points.iter().filter(|s| s.ar.holds(&s.truth, 2.0)).count();
    let br: Vec<f64> = points.iter().filter_map(|s| s.br.as_ref().map(|b| err(b, &s.truth))).collect();
    let paths: Vec<f64> = points.iter().map(|s| s.path_m).collect();
    Some(Scored {
        ar: ArMetrics {
            rmse_m: rms(&ar),
            max_m: ar.iter().copied().fold(0.0, f64::max),
            final_m: ar.last().copied().unwrap_or(0.0),
            heading_rmse_rad: rms(&heading),
            nees_mean: if nees.is_empty() { 0.0 } else { nees.iter().sum::<f64>() / nees.len() as f64 },
            samples: points.len(),
            nees_band: crate::model::chi2::mean_band_95(3, nees.len()),
            within_2sigma: within as f64 / points.len() as f64,
        },
        br: (!br.is_empty()).then(|| BrMetrics {
            rmse_m: rms(&br),
            max_m: br.iter().copied().fold(0.0, f64::max),
            final_m: br.last().copied().unwrap_or(0.0),
        }),
        trend_m_per_m: slope(&paths, &ar),
    })
}

#[cfg(test)]
mod tests;
