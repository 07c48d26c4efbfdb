//! Running evaluations: a scenario (and the blockage case) over seeds on the paused clock, and a
//! window of an MRCLAM recording through the actors, each written as report.md, report.json and
//! plots. The command line parses its flags into these options and calls them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::experiment::{
    course_lines, eval_markdown, eval_plots, scenario_summary, EvalReport, PlottedScenario,
};
use super::replay::{
    replay_markdown, replay_plots, replay_report, replay_summary, track_of, GroundTruth, ReplayReport,
    ReplayWindow,
};
use crate::actors::mission::MissionRequest;
use crate::actors::replay::mission::{DatasetMission, DatasetScoring};
use crate::actors::replay::{replay, robot_id, ReplayDrive, ReplayError, ReplayOutcome, ReplayRequest};
use crate::actors::supervisor::{run_mission_with_progress, RunError};
use crate::actors::supervisor::{LandmarkView, MapView, RobotInfo, Tracks};
use crate::actors::telemetry::TruthFn;
use crate::config::overrides::TimeScale;
use crate::config::replay::{Protocol, ReplayConfig};
use crate::config::{Config, Platform, Role};
use crate::drivers::recorded::mrclam::{DataError, Dataset};
use crate::model::time::secs_to_ns;
use crate::report::{tracks_csv, EstimateSample, MissionOutcome, Report, TrackSample};

/// Where a long evaluation tells how far it got (a terminal's progress bar, a log).
pub trait Progress {
    /// `done` seconds of simulated time of the total, `what` running now.
    fn show(&self, done_s: f64, what: &str);
    /// A step finished.
    fn step(&self, line: &str);
}

/// Why an evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{0}")]
    Invalid(String),
    /// An option that cannot work: its name as the API spells it (`start_s`; `--start-s` on the
    /// command line), and why.
    #[error("--{} {message}", name.replace('_', "-"))]
    Option { name: &'static str, message: String },
    #[error("mission {what}: {error}")]
    Mission { what: String, error: RunError },
    #[error("a runtime for the missions: {0}")]
    Runtime(std::io::Error),
    #[error("writing {path}: {error}")]
    Write { path: PathBuf, error: std::io::Error },
    #[error("serializing the report: {0}")]
    Json(#[from] serde_json::Error),
    #[error("{0}")]
    Dataset(#[from] DataError),
    #[error("replay: {0}")]
    Replay(#[from] ReplayError),
}

/// `fleetloc eval`: what to run.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub scenario: Config,
    /// The blockage case (Fig. 12–13), run as many times; none to skip it.
    pub blockage: Option<Config>,
    pub runs: u32,
    pub first_seed: u64,
    /// Overrides the scenarios' mission length.
    pub duration_s: Option<f64>,
    pub out: PathBuf,
}

impl EvalOptions {
    /// Simulated seconds the whole evaluation runs (for a progress bar).
    pub fn simulated_s(&self) -> f64 {
        std::iter::once(&self.scenario)
            .chain(&self.blockage)
            .map(|c| self.duration_s.unwrap_or(c.scenario.duration_s) * f64::from(self.runs))
            .sum()
    }
}

/// Runs the scenario over `runs` seeds and the blockage case as many times, each on a paused
/// clock; writes report.md, report.json and the plots into `out`.
pub fn run_eval(options: &EvalOptions, progress: &dyn Progress) -> Result<EvalReport, EvalError> {
    if options.runs < 1 {
        return Err(EvalError::Invalid("--runs must be at least 1".into()));
    }
    let mut scenarios: Vec<Config> =
        std::iter::once(options.scenario.clone()).chain(options.blockage.clone()).collect();
    if let Some(d) = options.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return Err(EvalError::Invalid("--duration-s must be a positive number of seconds".into()));
        }
        for c in &mut scenarios {
            c.scenario.duration_s = d;
        }
    }
    let began = std::time::Instant::now();
    let mut done = 0.0;
    let mut results: Vec<Vec<Report>> = Vec::new();
    for cfg in &scenarios {
        let mut reports = Vec::new();
        for k in 0..options.runs {
            let mut c = cfg.clone();
            c.scenario.seed = options.first_seed + u64::from(k);
            let what = format!("{} seed {}", c.scenario.name, c.scenario.seed);
            let duration = c.scenario.duration_s;
            let runtime = paused_runtime()?;
            let request = MissionRequest::new(c, 1.0);
            let report = runtime
                .block_on(run_mission_with_progress(request, |t| progress.show(done + t, &what)))
                .map_err(|error| EvalError::Mission { what: what.clone(), error })?;
            done += duration;
            let worst =
                report.robots.iter().filter_map(|r| r.ar.as_ref()).map(|a| a.rmse_m).fold(0.0, f64::max);
            let missing = report.not_localized();
            let misses = if missing.is_empty() {
                String::new()
            } else {
                format!(
                    ", never localized: {}",
                    missing.iter().map(|(id, _)| *id).collect::<Vec<_>>().join(", ")
                )
            };
            progress.step(&format!("{what}: done, worst AR RMSE {:.1} mm{misses}", worst * 1e3));
            reports.push(report);
        }
        results.push(reports);
    }
    let mut results = results.into_iter();
    let runs = results.next().unwrap_or_default();
    let blockage_runs = results.next().unwrap_or_default();
    let report = EvalReport {
        paper: scenario_summary(&runs, false),
        blockage: (!blockage_runs.is_empty()).then(|| scenario_summary(&blockage_runs, true)),
        wall_s: began.elapsed().as_secs_f64(),
        runs,
        blockage_runs,
    };
    // Plots are named after the scenario (the blockage case's are "blockage_…").
    let main_name = match report.paper.scenario.as_str() {
        "blockage" => "main",
        name => name,
    };
    let mut named =
        vec![PlottedScenario { name: main_name, runs: &report.runs, lines: course_lines(&scenarios[0]) }];
    if let Some(blockage) = scenarios.get(1) {
        named.push(PlottedScenario {
            name: "blockage",
            runs: &report.blockage_runs,
            lines: course_lines(blockage),
        });
    }
    let plots = eval_plots(&named);
    let md = eval_markdown(&report, &plots);
    write_report_dir(&options.out, &md, &serde_json::to_string_pretty(&report)?, &plots)?;
    Ok(report)
}

/// A runtime on tokio's paused clock, where a mission runs as fast as the machine allows and
/// reproducibly.
pub(super) fn paused_runtime() -> Result<tokio::runtime::Runtime, EvalError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .map_err(EvalError::Runtime)
}

/// How much of a recording to replay: seconds from the window start, or all of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WindowLength {
    Seconds(f64),
    All,
}

impl std::str::FromStr for WindowLength {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.eq_ignore_ascii_case("all") {
            return Ok(WindowLength::All);
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(WindowLength::Seconds(v)),
            _ => Err(format!("expected a positive number of seconds or `all`, got `{s}`")),
        }
    }
}

/// `fleetloc replay mrclam`: what to replay.
#[derive(Debug, Clone)]
pub struct MrclamOptions {
    pub dir: PathBuf,
    pub protocol: Protocol,
    /// Seconds after the published window's start where this window starts (0: the published).
    pub start_s: f64,
    pub window: WindowLength,
    pub config: ReplayConfig,
}

/// A replay's report, the tracks it was computed from and the landmarks (for plots).
pub struct ReplayRun {
    pub report: ReplayReport,
    pub tracks: Vec<Vec<TrackSample>>,
    pub landmarks: Vec<(f64, f64)>,
}

/// A window of a loaded MRCLAM dataset, ready to replay: every robot starts at its ground-truth
/// pose at the window start, as the published protocol does.
struct PreparedMrclam {
    dataset: Arc<Dataset>,
    request: ReplayRequest,
    load_s: f64,
}

fn prepare_mrclam(options: &MrclamOptions) -> Result<PreparedMrclam, EvalError> {
    let refuse = |name, message| Err(EvalError::Option { name, message });
    if let WindowLength::Seconds(s) = options.window {
        if !(s.is_finite() && s > 0.0) {
            return refuse("window_s", format!("must be a positive number of seconds or `all`, got {s}"));
        }
    }
    if !(options.start_s.is_finite() && options.start_s >= 0.0) {
        return refuse(
            "start_s",
            format!("must be zero or a positive number of seconds, got {}", options.start_s),
        );
    }
    let loading = std::time::Instant::now();
    let dataset = Arc::new(Dataset::load(&options.dir)?);
    let load_s = loading.elapsed().as_secs_f64();
    // In seconds first: a start or window past the recording's end is no stamp to compute.
    let recorded_s = (dataset.end_ns() - dataset.window_start_ns()) as f64 * 1e-9;
    if options.start_s >= recorded_s {
        return refuse(
            "start_s",
            format!(
                "{} is past the end of the recording ({recorded_s:.0} s after the published window's start)",
                options.start_s
            ),
        );
    }
    let start_ns = dataset.window_start_ns() + secs_to_ns(options.start_s);
    let end_ns = match options.window {
        WindowLength::Seconds(s) if s < recorded_s - options.start_s => start_ns + secs_to_ns(s),
        WindowLength::Seconds(_) | WindowLength::All => dataset.end_ns(),
    };
    let start_poses = dataset
        .robots
        .iter()
        .enumerate()
        .map(|(r, log)| {
            GroundTruth::new(log.truth.clone()).at(start_ns).ok_or_else(|| {
                EvalError::Invalid(format!(
                    "robot {} has no ground truth at the window start to start from",
                    r + 1
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let request = ReplayRequest {
        dataset: dataset.clone(),
        protocol: options.protocol,
        start_ns,
        end_ns,
        start_poses,
        config: options.config.clone(),
    };
    Ok(PreparedMrclam { dataset, request, load_s })
}

/// Loads an MRCLAM dataset and replays a window of it through the actors (on one core), as fast
/// as the machine allows.
pub fn run_mrclam(options: &MrclamOptions) -> Result<ReplayRun, EvalError> {
    let PreparedMrclam { dataset, request, load_s } = prepare_mrclam(options)?;
    let (start_ns, end_ns) = (request.start_ns, request.end_ns);
    let runtime =
        tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(EvalError::Runtime)?;
    let began = std::time::Instant::now();
    let outcome = runtime.block_on(replay(request, ReplayDrive::default()))?;
    let window = ReplayWindow {
        protocol: options.protocol,
        start_ns,
        end_ns,
        sample_hz: options.config.sample_hz,
        load_s,
        wall_s: began.elapsed().as_secs_f64(),
    };
    let (report, tracks) = replay_report(&dataset, &outcome, &window);
    let landmarks = dataset.landmarks.values().map(|l| (l.x_m, l.y_m)).collect();
    Ok(ReplayRun { report, tracks, landmarks })
}

/// A window of an MRCLAM dataset to replay as a mission under a supervisor (the server's: its
/// robots' poses stream to the dashboard) at `time_scale` of the recording's pace.
pub fn mrclam_mission(options: &MrclamOptions, time_scale: TimeScale) -> Result<DatasetMission, EvalError> {
    let PreparedMrclam { dataset, request, load_s } = prepare_mrclam(options)?;
    let protocol = options.protocol;
    let name = match dataset.dir.file_name() {
        Some(dir) => format!("MRCLAM {} ({})", dir.to_string_lossy(), protocol.name()),
        None => format!("MRCLAM ({})", protocol.name()),
    };
    let robots: Vec<RobotInfo> = (0..dataset.robots.len())
        .map(|r| RobotInfo {
            id: robot_id(r),
            role: if protocol == Protocol::Leader && r == 0 { Role::Leader } else { Role::Member },
            platform: Platform::Generic,
        })
        .collect();
    let scoring = MrclamScoring {
        roles: robots.iter().map(|r| (r.id.clone(), r.role.as_str().to_owned())).collect(),
        truths: dataset.robots.iter().map(|log| Arc::new(GroundTruth::new(log.truth.clone()))).collect(),
        name: name.clone(),
        start_ns: request.start_ns,
        sample_hz: options.config.sample_hz,
        load_s,
        protocol,
        dataset: dataset.clone(),
    };
    Ok(DatasetMission {
        name,
        map: Some(dataset_map(&dataset)),
        request,
        time_scale,
        robots,
        scoring: Arc::new(scoring),
    })
}

/// Its landmarks, in an arena that holds them and every robot's true path (with 0.5 m to spare).
fn dataset_map(dataset: &Dataset) -> MapView {
    let points = dataset
        .landmarks
        .values()
        .map(|l| (l.x_m, l.y_m))
        .chain(dataset.robots.iter().flat_map(|log| log.truth.iter().map(|(_, p)| (p.x_m, p.y_m))));
    let mut arena = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for (x, y) in points {
        arena = [arena[0].min(x), arena[1].min(y), arena[2].max(x), arena[3].max(y)];
    }
    if !arena.iter().all(|v| v.is_finite()) {
        arena = [0.0; 4];
    }
    MapView {
        landmarks: dataset
            .landmarks
            .values()
            .map(|l| LandmarkView {
                id: format!("L{}", l.subject),
                x_m: l.x_m,
                y_m: l.y_m,
                radius_m: MRCLAM_LANDMARK_RADIUS_M,
            })
            .collect(),
        course: Vec::new(),
        arena: [arena[0] - 0.5, arena[1] - 0.5, arena[2] + 0.5, arena[3] + 0.5],
    }
}

/// As drawn: the dataset's landmarks are barcoded tubes about 10 cm across.
const MRCLAM_LANDMARK_RADIUS_M: f64 = 0.05;

/// An MRCLAM replay's ground truth, kept from the replay (see `DatasetScoring`).
struct MrclamScoring {
    dataset: Arc<Dataset>,
    truths: Vec<Arc<GroundTruth>>,
    /// Each robot's id and role, as the mission lists them.
    roles: Vec<(String, String)>,
    name: String,
    protocol: Protocol,
    start_ns: i64,
    sample_hz: f64,
    load_s: f64,
}

impl DatasetScoring for MrclamScoring {
    fn truth(&self) -> TruthFn {
        let by_id: BTreeMap<String, Arc<GroundTruth>> =
            self.truths.iter().enumerate().map(|(r, t)| (robot_id(r), t.clone())).collect();
        Arc::new(move |robot: &str, t_ns: i64| {
            let p = by_id.get(robot)?.at(t_ns)?;
            Some([p.x_m, p.y_m, p.heading_rad])
        })
    }

    fn tracks(&self, estimates: &[Vec<EstimateSample>]) -> Tracks {
        estimates
            .iter()
            .zip(&self.truths)
            .enumerate()
            .map(|(r, (e, truth))| (robot_id(r), track_of(e, truth)))
            .collect()
    }

    fn report(&self, outcome: &ReplayOutcome, wall_s: f64) -> Report {
        let window = ReplayWindow {
            protocol: self.protocol,
            start_ns: self.start_ns,
            end_ns: outcome.end_ns,
            sample_hz: self.sample_hz,
            load_s: self.load_s,
            wall_s,
        };
        let (scores, tracks) = replay_report(&self.dataset, outcome, &window);
        let ids: Vec<String> = (0..tracks.len()).map(robot_id).collect();
        let mission = MissionOutcome {
            scenario: self.name.clone(),
            seed: 0,
            duration_s: (outcome.end_ns - self.start_ns) as f64 * 1e-9,
            robots: self.roles.clone(),
            tracks: ids.iter().cloned().zip(tracks).collect(),
            init_end_ns: self.start_ns,
            counters: ids.iter().cloned().zip(outcome.counters.iter().cloned()).collect(),
            ..MissionOutcome::default()
        };
        // Stopped before its first sample, it replayed nothing to score (not a perfect score).
        let dataset = (outcome.end_ns > self.start_ns).then(|| Box::new(scores));
        Report { dataset, ..mission.report() }
    }
}

impl ReplayRun {
    /// The terminal summary.
    pub fn summary(&self) -> String {
        replay_summary(&self.report)
    }

    /// report.md, report.json, the plots and tracks.csv into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), EvalError> {
        let plots = replay_plots(&self.report, &self.tracks, &self.landmarks);
        let md = replay_markdown(&self.report, &plots);
        write_report_dir(dir, &md, &serde_json::to_string_pretty(&self.report)?, &plots)?;
        let named: Vec<(String, &[TrackSample])> =
            self.tracks.iter().enumerate().map(|(r, t)| (robot_id(r), t.as_slice())).collect();
        write_file(&dir.join("tracks.csv"), &tracks_csv(&named))
    }
}

fn write_file(path: &Path, text: &str) -> Result<(), EvalError> {
    std::fs::write(path, text).map_err(|error| EvalError::Write { path: path.to_owned(), error })
}

/// Writes `report.md`, `report.json` and the plots into `dir` (created if missing).
pub fn write_report_dir(
    dir: &Path,
    md: &str,
    json: &str,
    plots: &[(String, String)],
) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir).map_err(|error| EvalError::Write { path: dir.to_owned(), error })?;
    write_file(&dir.join("report.md"), md)?;
    write_file(&dir.join("report.json"), json)?;
    for (name, svg) in plots {
        write_file(&dir.join(name), svg)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dataset6() -> PathBuf {
        crate::drivers::recorded::mrclam::locate_dataset6(Path::new(env!("CARGO_MANIFEST_DIR")))
            .unwrap_or_else(|tried| {
                panic!("MRCLAM Dataset 6 not found in {tried:?}: set FLEETLOC_MRCLAM_DIR")
            })
    }

    #[test]
    fn a_dataset_mission_stopped_before_its_first_sample_claims_no_scores() {
        let options = MrclamOptions {
            dir: dataset6(),
            protocol: Protocol::Colo,
            start_s: 0.0,
            window: WindowLength::Seconds(10.0),
            config: ReplayConfig::shipped().unwrap(),
        };
        let m = mrclam_mission(&options, TimeScale::Factor(1.0)).unwrap();
        let n = m.robots.len();
        let nothing = ReplayOutcome {
            estimates: vec![Vec::new(); n],
            counters: vec![Default::default(); n],
            readings: vec![Default::default(); n],
            corrections: vec![Vec::new(); n],
            end_ns: m.request.start_ns,
        };
        let report = m.scoring.report(&nothing, 0.0);
        assert!(report.dataset.is_none(), "no scores of zero for nothing replayed");
        assert!(report.robots.iter().all(|r| !r.localized && r.ar.is_none()), "{:?}", report.robots);
        assert_eq!(report.duration_s, 0.0);
        // The truth it shows beside the poses: each robot's own (the start poses are the truth
        // at the window start), and none for a robot the dataset does not have.
        let truth = m.scoring.truth();
        for (r, p) in m.request.start_poses.iter().enumerate() {
            let shown = truth(&robot_id(r), m.request.start_ns).unwrap();
            assert_eq!(shown, [p.x_m, p.y_m, p.heading_rad]);
        }
        assert!(truth(&robot_id(n), m.request.start_ns).is_none());
        assert!(truth("leader", m.request.start_ns).is_none());
    }
}
