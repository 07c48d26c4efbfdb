//! `fleetloc eval --generated N`: N scenarios from the generator (`config::generate`), each run
//! once on the paused clock and held to the targets for groups nobody tuned fleetloc for. Every
//! scenario file is kept next to its report, so that any miss can be run again on its own.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::run::{paused_runtime, write_report_dir, EvalError, Progress};
use crate::actors::mission::MissionRequest;
use crate::actors::supervisor::{run_mission_with_progress, RunError};
use crate::config::generate::{generate, to_toml, GenerateOptions};
use crate::report::RobotReport;

/// The targets of generated scenarios (issue #14), per robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeneratedTargets {
    /// Position error when the run phase starts.
    pub init_error_m: f64,
    pub leader_ar_rmse_m: f64,
    /// For a member visible (not hidden behind another) for at least `visible_fraction` of the run.
    pub member_ar_rmse_m: f64,
    pub visible_fraction: f64,
    /// AR RMSE at most this fraction of BR RMSE.
    pub ar_over_br: f64,
    /// No scored point further off than this, unless the robot was taken for lost and started
    /// again in that run.
    pub max_point_error_m: f64,
}

pub const GENERATED_TARGETS: GeneratedTargets = GeneratedTargets {
    init_error_m: 0.020,
    leader_ar_rmse_m: 0.020,
    member_ar_rmse_m: 0.050,
    visible_fraction: 0.8,
    ar_over_br: 1.0 / 3.0,
    max_point_error_m: 0.5,
};

/// What to run.
#[derive(Debug, Clone)]
pub struct GeneratedOptions {
    pub count: u32,
    pub first_seed: u64,
    pub duration_s: f64,
    pub generate: GenerateOptions,
    pub out: PathBuf,
}

/// One robot of one generated scenario against the targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratedRobot {
    pub id: String,
    pub role: String,
    pub localized: bool,
    pub init_error_m: Option<f64>,
    pub ar_rmse_m: Option<f64>,
    pub br_rmse_m: Option<f64>,
    pub ar_over_br: Option<f64>,
    /// Share of the run not hidden behind another member (by the blockage resolver's geometry).
    pub visible_fraction: f64,
    pub points_over_limit: usize,
    pub reinitialized: u64,
    /// Every target this robot missed, with the figure (empty: all met).
    pub misses: Vec<String>,
}

/// One generated scenario's run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratedRun {
    pub seed: u64,
    /// The scenario file (next to the report), to run the case again.
    pub scenario_file: String,
    pub members: usize,
    /// The mission's failure, if it failed (what it measured until then is still scored).
    pub failure: Option<String>,
    pub robots: Vec<GeneratedRobot>,
}

impl GeneratedRun {
    pub fn met(&self) -> bool {
        self.failure.is_none() && self.robots.iter().all(|r| r.misses.is_empty())
    }
}

/// `report.json` of `eval --generated`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratedReport {
    pub targets: GeneratedTargets,
    pub duration_s: f64,
    pub runs: Vec<GeneratedRun>,
    pub wall_s: f64,
}

impl GeneratedReport {
    /// Scenarios in which every robot met every target.
    pub fn met(&self) -> usize {
        self.runs.iter().filter(|r| r.met()).count()
    }
}

/// One robot's report against the targets.
pub fn judge(r: &RobotReport, duration_s: f64, t: &GeneratedTargets) -> GeneratedRobot {
    let ar = r.ar.as_ref().map(|a| a.rmse_m);
    let br = r.br.as_ref().map(|b| b.rmse_m);
    let ar_over_br = match (ar, br) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    };
    let visible_fraction =
        if duration_s > 0.0 { (1.0 - r.blocked_s / duration_s).clamp(0.0, 1.0) } else { 1.0 };
    let points_over_limit = r.points.iter().filter(|p| p.ar_deviation_m > t.max_point_error_m).count();
    let mut misses = Vec::new();
    if !r.localized {
        misses.push(format!(
            "never localized: {}",
            r.not_localized_because.as_deref().unwrap_or("no estimate")
        ));
    } else {
        let mm = |v: f64| v * 1e3;
        match r.init_error_m {
            Some(e) if e < t.init_error_m => {}
            Some(e) => misses.push(format!("init {:.1} mm ≥ {:.0}", mm(e), mm(t.init_error_m))),
            None => misses.push("localized only after the run began".into()),
        }
        let limit = if r.role == "leader" {
            Some(t.leader_ar_rmse_m)
        } else {
            (visible_fraction >= t.visible_fraction).then_some(t.member_ar_rmse_m)
        };
        if let (Some(limit), Some(a)) = (limit, ar) {
            if a > limit {
                misses.push(format!("AR {:.1} mm > {:.0}", mm(a), mm(limit)));
            }
        }
        match ar_over_br {
            Some(q) if q <= t.ar_over_br => {}
            Some(q) => misses.push(format!("AR/BR {q:.2} > {:.2}", t.ar_over_br)),
            None => misses.push("no dead reckoning to compare with".into()),
        }
        if points_over_limit > 0 && r.observations.reinitialized == 0 {
            misses.push(format!(
                "{points_over_limit} points off by > {} m, never taken for lost",
                t.max_point_error_m
            ));
        }
    }
    GeneratedRobot {
        id: r.id.clone(),
        role: r.role.clone(),
        localized: r.localized,
        init_error_m: r.init_error_m,
        ar_rmse_m: ar,
        br_rmse_m: br,
        ar_over_br,
        visible_fraction,
        points_over_limit,
        reinitialized: r.observations.reinitialized,
        misses,
    }
}

/// Generates `count` scenarios from `first_seed` on, runs each once and judges it; writes each
/// scenario (`generated-SEED.toml`) and its mission report (`generated-SEED.json`) into `out`, and
/// the table of all of them as report.md and report.json.
pub fn run_generated(
    options: &GeneratedOptions,
    progress: &dyn Progress,
) -> Result<GeneratedReport, EvalError> {
    if options.count < 1 {
        return Err(EvalError::Invalid("--generated must be at least 1".into()));
    }
    if !(options.duration_s.is_finite() && options.duration_s > 0.0) {
        return Err(EvalError::Invalid("--duration-s must be a positive number of seconds".into()));
    }
    std::fs::create_dir_all(&options.out)
        .map_err(|error| EvalError::Write { path: options.out.clone(), error })?;
    let began = std::time::Instant::now();
    let mut runs = Vec::new();
    for k in 0..options.count {
        let seed = options.first_seed + u64::from(k);
        let mut config = generate(seed, &options.generate)
            .map_err(|e| EvalError::Invalid(format!("generating scenario {seed}: {e}")))?;
        config.scenario.duration_s = options.duration_s;
        let file = format!("generated-{seed}.toml");
        let toml =
            to_toml(&config).map_err(|e| EvalError::Invalid(format!("scenario {seed} as TOML: {e}")))?;
        write(&options.out.join(&file), &toml)?;
        let members = config.robots.len().saturating_sub(1);
        let what = format!("generated {seed} ({members} members)");
        let runtime = paused_runtime()?;
        let done = f64::from(k) * options.duration_s;
        let request = MissionRequest::new(config, 1.0);
        let outcome =
            runtime.block_on(run_mission_with_progress(request, |t| progress.show(done + t, &what)));
        // A failed mission is a result of this evaluation, not the end of it: what it measured
        // until then is judged too.
        let (report, failure) = match outcome {
            Ok(report) => (Some(report), None),
            Err(RunError::Failed { error, report }) => (report.map(|r| *r), Some(error)),
            Err(error) => (None, Some(error.to_string())),
        };
        if let Some(report) = &report {
            write(
                &options.out.join(format!("generated-{seed}.json")),
                &serde_json::to_string_pretty(report)?,
            )?;
        }
        let robots =
            report.iter().flat_map(|r| r.robots.iter().map(|x| judge(x, r.duration_s, &GENERATED_TARGETS)));
        let run = GeneratedRun { seed, scenario_file: file, members, failure, robots: robots.collect() };
        let verdict = if run.met() { "every target met".to_owned() } else { summary_of_misses(&run) };
        progress.step(&format!("{what}: {verdict}"));
        runs.push(run);
    }
    let report = GeneratedReport {
        targets: GENERATED_TARGETS,
        duration_s: options.duration_s,
        runs,
        wall_s: began.elapsed().as_secs_f64(),
    };
    write_report_dir(
        &options.out,
        &generated_markdown(&report),
        &serde_json::to_string_pretty(&report)?,
        &[],
    )?;
    Ok(report)
}

fn write(path: &Path, text: &str) -> Result<(), EvalError> {
    std::fs::write(path, text).map_err(|error| EvalError::Write { path: path.to_owned(), error })
}

/// "amigo-2: AR 61.0 mm > 50; leader: init 23.1 mm ≥ 20".
pub fn summary_of_misses(run: &GeneratedRun) -> String {
    let mut parts: Vec<String> = run.failure.iter().map(|f| format!("mission failed: {f}")).collect();
    parts.extend(
        run.robots
            .iter()
            .filter(|r| !r.misses.is_empty())
            .map(|r| format!("{}: {}", r.id, r.misses.join(", "))),
    );
    parts.join("; ")
}

/// The table of every generated scenario and robot, misses and their reasons included.
pub fn generated_markdown(r: &GeneratedReport) -> String {
    let t = &r.targets;
    let mut md = format!(
        "# fleetloc evaluation: {} generated scenarios\n\n{} s each on the paused clock; {} of {} met every target \
         ({:.0} s of wall clock). Targets per robot: initialization error < {:.0} mm; leader AR RMSE ≤ {:.0} mm; a \
         member visible ≥ {:.0} % of the run ≤ {:.0} mm; AR ≤ BR × {:.2}; no scored point off by more than {} m unless \
         the robot was taken for lost and started again. Each scenario is `generated-SEED.toml` here (run it with \
         `fleetloc run --headless --time-scale max --config generated-SEED.toml`), its report `generated-SEED.json`.\n\n",
        r.runs.len(),
        r.duration_s,
        r.met(),
        r.runs.len(),
        r.wall_s,
        t.init_error_m * 1e3,
        t.leader_ar_rmse_m * 1e3,
        t.visible_fraction * 100.0,
        t.member_ar_rmse_m * 1e3,
        t.ar_over_br,
        t.max_point_error_m
    );
    md.push_str(
        "| seed | members | robot | init mm | AR RMSE mm | BR RMSE mm | AR / BR | visible % | points > limit | re-init | result |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let f = |v: Option<f64>, scale: f64, digits: usize| {
        v.map_or("–".into(), |v| format!("{:.*}", digits, v * scale))
    };
    for run in &r.runs {
        if let Some(failure) = &run.failure {
            md.push_str(&format!(
                "| {} | {} | (mission) | | | | | | | | **failed**: {} |\n",
                run.seed,
                run.members,
                failure.replace('|', "/")
            ));
        }
        for x in &run.robots {
            let result =
                if x.misses.is_empty() { "met".to_owned() } else { format!("**{}**", x.misses.join("; ")) };
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {:.0} | {} | {} | {} |\n",
                run.seed,
                run.members,
                x.id,
                f(x.init_error_m, 1e3, 1),
                f(x.ar_rmse_m, 1e3, 1),
                f(x.br_rmse_m, 1e3, 0),
                f(x.ar_over_br, 1.0, 3),
                x.visible_fraction * 100.0,
                x.points_over_limit,
                x.reinitialized,
                result.replace('|', "/")
            ));
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{ArMetrics, BrMetrics, ObservationCounts, ScoredPoint};

    fn robot(role: &str, ar_m: f64, br_m: f64) -> RobotReport {
        RobotReport {
            id: "r".into(),
            role: role.into(),
            localized: true,
            not_localized_because: None,
            init_error_m: Some(0.005),
            path_length_m: 40.0,
            ar: Some(ArMetrics { rmse_m: ar_m, samples: 200, ..Default::default() }),
            br: Some(BrMetrics { rmse_m: br_m, ..Default::default() }),
            observations: ObservationCounts::default(),
            sightings: None,
            blocked_s: 0.0,
            stopped_s: 0.0,
            ar_error_trend_m_per_m: Some(0.0),
            clock_offset_error_ms: None,
            clock_offset: None,
            points: Vec::new(),
        }
    }

    #[test]
    fn each_target_is_judged_with_its_figure() {
        let t = &GENERATED_TARGETS;
        assert!(judge(&robot("leader", 0.015, 0.2), 120.0, t).misses.is_empty());
        assert_eq!(judge(&robot("leader", 0.025, 0.2), 120.0, t).misses, ["AR 25.0 mm > 20"]);
        // A member gets 50 mm, but only when it was visible for 80 % of the run.
        assert!(judge(&robot("member", 0.045, 0.3), 120.0, t).misses.is_empty());
        let mut hidden = robot("member", 0.07, 0.3);
        assert_eq!(judge(&hidden, 120.0, t).misses, ["AR 70.0 mm > 50"]);
        hidden.blocked_s = 30.0;
        let j = judge(&hidden, 120.0, t);
        assert!((j.visible_fraction - 0.75).abs() < 1e-12 && j.misses.is_empty(), "{j:?}");
        // AR must beat BR by three.
        assert_eq!(judge(&robot("member", 0.03, 0.06), 120.0, t).misses, ["AR/BR 0.50 > 0.33"]);
        // Initialization.
        let mut late = robot("leader", 0.01, 0.2);
        late.init_error_m = Some(0.021);
        assert_eq!(judge(&late, 120.0, t).misses, ["init 21.0 mm ≥ 20"]);
        // A point far off counts unless the robot was taken for lost and started again.
        let mut far = robot("member", 0.03, 0.3);
        let p = ScoredPoint {
            t_s: 1.0,
            path_m: 1.0,
            truth: [0.0; 3],
            ar: [0.6, 0.0, 0.0],
            br: None,
            ar_deviation_m: 0.6,
            br_deviation_m: None,
            ar_nees: None,
        };
        far.points = vec![p; 2];
        assert_eq!(judge(&far, 120.0, t).misses, ["2 points off by > 0.5 m, never taken for lost"]);
        far.observations.reinitialized = 1;
        assert!(judge(&far, 120.0, t).misses.is_empty());
        // Never localized: one miss, the reason, and no figures.
        let mut never = robot("member", 0.0, 0.0);
        never.localized = false;
        never.not_localized_because = Some("never detected by the leader's camera".into());
        (never.ar, never.br, never.init_error_m) = (None, None, None);
        let j = judge(&never, 120.0, t);
        assert_eq!(j.misses, ["never localized: never detected by the leader's camera"]);
        assert_eq!((j.ar_rmse_m, j.ar_over_br), (None, None));
    }

    #[test]
    fn the_table_lists_every_robot_and_the_misses_with_their_reasons() {
        let met = robot("leader", 0.01, 0.2);
        let mut bad = robot("member", 0.09, 0.3);
        bad.id = "amigo-2".into();
        let runs = vec![GeneratedRun {
            seed: 4,
            scenario_file: "generated-4.toml".into(),
            members: 1,
            failure: None,
            robots: vec![judge(&met, 120.0, &GENERATED_TARGETS), judge(&bad, 120.0, &GENERATED_TARGETS)],
        }];
        let report = GeneratedReport { targets: GENERATED_TARGETS, duration_s: 120.0, runs, wall_s: 1.0 };
        assert_eq!(report.met(), 0);
        assert_eq!(summary_of_misses(&report.runs[0]), "amigo-2: AR 90.0 mm > 50");
        let md = generated_markdown(&report);
        assert!(md.contains("0 of 1 met every target"), "{md}");
        assert!(md.contains("| 4 | 1 | r | 5.0 | 10.0 | 200 | 0.050 | 100 | 0 | 0 | met |"), "{md}");
        assert!(
            md.contains("| 4 | 1 | amigo-2 | 5.0 | 90.0 | 300 | 0.300 | 100 | 0 | 0 | **AR 90.0 mm > 50** |"),
            "{md}"
        );
    }
}
