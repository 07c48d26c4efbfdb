//! The paper's experiment repeated over seeds (`fleetloc eval`): per-robot figures averaged over the
//! runs, deviation against distance (Fig. 9–11), the blockage case (Fig. 12–13), each checked
//! against the targets the actor runtime was built to meet, and the report with its plots.

use serde::{Deserialize, Serialize};

use super::plot::{Plot, Series, Style, PALETTE};
use crate::report::Report;

/// The targets of the actor runtime's issue, for the paper's 120 s runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Targets {
    /// Position error when initialization ends (the paper: < 10 mm).
    pub init_error_m: f64,
    pub leader_ar_rmse_m: f64,
    pub member_ar_rmse_m: f64,
    /// AR RMSE at most this fraction of BR RMSE.
    pub ar_over_br: f64,
    /// The hidden member of the blockage case, with the sonar relay.
    pub hidden_member_ar_rmse_m: f64,
    /// The paper's claim that the AR error does not grow with distance (Fig. 9–11): the
    /// least-squares slope of a run's AR error against its travelled path, at most this (m per m).
    /// A negative slope (the error shrinking) meets it.
    pub ar_trend_m_per_m: f64,
}

pub const TARGETS: Targets = Targets {
    init_error_m: 0.010,
    leader_ar_rmse_m: 0.020,
    member_ar_rmse_m: 0.040,
    ar_over_br: 0.2,
    hidden_member_ar_rmse_m: 0.060,
    // 0.25 mm per metre: twice the steepest slope the README's 120 s runs measured (+0.13 mm/m,
    // seeds 1–5), a twentieth of what dead reckoning drifts (BR ≈ 120–260 mm over ≈ 50 m).
    ar_trend_m_per_m: 0.000_25,
};

/// One robot over all runs of a scenario. The figures are over the runs in which it was
/// localized (`None` when it was in none); the runs in which it never was are counted as misses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSummary {
    pub id: String,
    pub role: String,
    pub runs: usize,
    /// Runs in which the robot was never localized.
    pub not_localized_runs: usize,
    pub ar_rmse_mean_m: Option<f64>,
    pub ar_rmse_worst_m: Option<f64>,
    pub br_rmse_mean_m: Option<f64>,
    pub ar_max_worst_m: Option<f64>,
    pub init_error_worst_m: Option<f64>,
    /// Mean over runs of AR RMSE / BR RMSE.
    pub ar_over_br_mean: Option<f64>,
    pub heading_rmse_mean_deg: Option<f64>,
    pub nees_mean: Option<f64>,
    /// Where `nees_mean` falls for a consistent filter: the 95 % band over all runs' points, as if
    /// independent (`model::chi2::mean_band_95`).
    #[serde(default)]
    pub nees_band: Option<(f64, f64)>,
    /// Mean over runs of the share of points inside the dashboard's 2σ ellipse (86.5 % if consistent).
    #[serde(default)]
    pub within_2sigma_mean: Option<f64>,
    /// Mean over runs of the NIS per degree of freedom of the observations fused (1 if consistent).
    #[serde(default)]
    pub nis_per_dof_mean: Option<f64>,
    /// The steepest slope of the AR error against distance over the runs (m per m).
    #[serde(default)]
    pub ar_trend_worst_m_per_m: Option<f64>,
    pub blocked_s_mean: f64,
    pub fused_mean: f64,
}

/// A target and what was measured against it (`None`: nothing to measure, which misses it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetCheck {
    pub what: String,
    pub measured: Option<f64>,
    pub limit: f64,
    pub met: bool,
}

impl TargetCheck {
    /// A check that `measured` stays at or below `limit` (`below`: strictly).
    fn at_most(what: String, measured: Option<f64>, limit: f64, strictly: bool) -> Self {
        let met = measured.is_some_and(|m| if strictly { m < limit } else { m <= limit });
        TargetCheck { what, measured, limit, met }
    }
}

/// One scenario over its runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioSummary {
    pub scenario: String,
    pub seeds: Vec<u64>,
    pub duration_s: f64,
    pub robots: Vec<RobotSummary>,
    pub checks: Vec<TargetCheck>,
}

/// `fleetloc eval`'s `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub paper: ScenarioSummary,
    pub blockage: Option<ScenarioSummary>,
    pub wall_s: f64,
    pub runs: Vec<Report>,
    pub blockage_runs: Vec<Report>,
}

/// Mean, `None` for none.
fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// Largest, `None` for none.
fn worst(v: impl Iterator<Item = f64>) -> Option<f64> {
    v.fold(None, |w: Option<f64>, x| Some(w.map_or(x, |w| w.max(x))))
}

/// Per-robot figures over the runs (robots matched by id, in the first run's order).
pub fn summarize(runs: &[Report]) -> Vec<RobotSummary> {
    let Some(first) = runs.first() else { return Vec::new() };
    first
        .robots
        .iter()
        .map(|r0| {
            let all: Vec<&crate::report::RobotReport> =
                runs.iter().filter_map(|run| run.robots.iter().find(|r| r.id == r0.id)).collect();
            let ar: Vec<&crate::report::ArMetrics> = all.iter().filter_map(|r| r.ar.as_ref()).collect();
            let br = || all.iter().filter_map(|r| r.br.as_ref());
            let ratios = all.iter().filter_map(|r| match (&r.ar, &r.br) {
                (Some(a), Some(b)) if b.rmse_m > 0.0 => Some(a.rmse_m / b.rmse_m),
                _ => None,
            });
            RobotSummary {
                id: r0.id.clone(),
                role: r0.role.clone(),
                runs: all.len(),
                not_localized_runs: all.iter().filter(|r| !r.localized).count(),
                ar_rmse_mean_m: mean(ar.iter().map(|a| a.rmse_m)),
                ar_rmse_worst_m: worst(ar.iter().map(|a| a.rmse_m)),
                br_rmse_mean_m: mean(br().map(|b| b.rmse_m)),
                ar_max_worst_m: worst(ar.iter().map(|a| a.max_m)),
                init_error_worst_m: worst(all.iter().filter_map(|r| r.init_error_m)),
                ar_over_br_mean: mean(ratios),
                heading_rmse_mean_deg: mean(ar.iter().map(|a| a.heading_rmse_rad.to_degrees())),
                nees_mean: mean(ar.iter().map(|a| a.nees_mean)),
                nees_band: crate::model::chi2::mean_band_95(3, ar.iter().map(|a| a.samples).sum()),
                within_2sigma_mean: mean(ar.iter().map(|a| a.within_2sigma)),
                nis_per_dof_mean: mean(all.iter().filter_map(|r| r.observations.nis_per_dof)),
                ar_trend_worst_m_per_m: worst(all.iter().filter_map(|r| r.ar_error_trend_m_per_m)),
                blocked_s_mean: mean(all.iter().map(|r| r.blocked_s)).unwrap_or(0.0),
                fused_mean: mean(all.iter().map(|r| r.observations.fused as f64)).unwrap_or(0.0),
            }
        })
        .collect()
}

/// The check that a robot was localized in every run: a miss fails it, whatever the others scored.
fn localized_every_run(r: &RobotSummary) -> TargetCheck {
    TargetCheck::at_most(
        format!("{} runs never localized (of {})", r.id, r.runs),
        Some(r.not_localized_runs as f64),
        0.0,
        false,
    )
}

/// The paper experiment's targets against the per-robot figures.
pub fn check_paper(robots: &[RobotSummary], t: &Targets) -> Vec<TargetCheck> {
    let mut checks = Vec::new();
    for r in robots {
        let limit = if r.role == "leader" { t.leader_ar_rmse_m } else { t.member_ar_rmse_m };
        checks.push(localized_every_run(r));
        checks.push(TargetCheck::at_most(
            format!("{} AR RMSE (worst run) [m]", r.id),
            r.ar_rmse_worst_m,
            limit,
            false,
        ));
        checks.push(TargetCheck::at_most(
            format!("{} AR / BR RMSE (mean)", r.id),
            r.ar_over_br_mean,
            t.ar_over_br,
            false,
        ));
        checks.push(TargetCheck::at_most(
            format!("{} initialization error (worst run) [m]", r.id),
            r.init_error_worst_m,
            t.init_error_m,
            true,
        ));
        checks.push(TargetCheck::at_most(
            format!("{} AR error slope against distance (worst run) [m/m]", r.id),
            r.ar_trend_worst_m_per_m,
            t.ar_trend_m_per_m,
            false,
        ));
    }
    checks
}

/// The blockage case's target: the member hidden longest stays within its bound.
pub fn check_blockage(robots: &[RobotSummary], t: &Targets) -> Vec<TargetCheck> {
    let Some(hidden) = robots.iter().max_by(|a, b| a.blocked_s_mean.total_cmp(&b.blocked_s_mean)) else {
        return Vec::new();
    };
    let mut checks: Vec<TargetCheck> = robots.iter().map(localized_every_run).collect();
    checks.push(TargetCheck::at_most(
        format!("hidden member {} AR RMSE (worst run) [m]", hidden.id),
        hidden.ar_rmse_worst_m,
        t.hidden_member_ar_rmse_m,
        false,
    ));
    checks.push(TargetCheck::at_most(
        format!("hidden member {} AR / BR RMSE (mean)", hidden.id),
        hidden.ar_over_br_mean,
        t.ar_over_br,
        false,
    ));
    checks
}

pub fn scenario_summary(runs: &[Report], blockage: bool) -> ScenarioSummary {
    let robots = summarize(runs);
    let checks = if blockage { check_blockage(&robots, &TARGETS) } else { check_paper(&robots, &TARGETS) };
    ScenarioSummary {
        scenario: runs.first().map(|r| r.scenario.clone()).unwrap_or_default(),
        seeds: runs.iter().map(|r| r.seed).collect(),
        duration_s: runs.first().map_or(0.0, |r| r.duration_s),
        robots,
        checks,
    }
}

/// The paper's Fig. 9–11: deviation at the k-th 150 mm mark after initialization, averaged over
/// the runs that reach it: `(distance since initialization m, mean AR deviation, mean BR deviation)`.
pub fn deviation_by_distance(runs: &[Report], robot: &str) -> Vec<(f64, f64, f64)> {
    let tracks: Vec<&[crate::report::ScoredPoint]> = runs
        .iter()
        .filter_map(|r| r.robots.iter().find(|x| x.id == robot))
        .map(|x| x.points.as_slice())
        .filter(|t| !t.is_empty())
        .collect();
    let longest = tracks.iter().map(|t| t.len()).max().unwrap_or(0);
    (0..longest)
        .map(|k| {
            let at: Vec<(f64, &crate::report::ScoredPoint)> =
                tracks.iter().filter_map(|t| t.get(k).map(|p| (t[0].path_m, p))).collect();
            (
                mean(at.iter().map(|(s0, p)| p.path_m - s0)).unwrap_or(0.0),
                mean(at.iter().map(|(_, p)| p.ar_deviation_m)).unwrap_or(0.0),
                mean(at.iter().filter_map(|(_, p)| p.br_deviation_m)).unwrap_or(f64::NAN),
            )
        })
        .collect()
}

/// The lanes of a scenario's robots (the course shifted by each one's formation offset), one
/// series with a break between lanes, for drawing under the paths.
pub fn course_lines(config: &crate::config::Config) -> Vec<(f64, f64)> {
    let course = config.course.course();
    let length = course.lap_length_m();
    let steps = (length / 0.05).ceil().max(1.0) as usize;
    let mut out = Vec::new();
    for r in &config.robots {
        let (ahead, left) = (r.formation.ahead_m, r.formation.left_m);
        out.extend((0..=steps).map(|k| {
            let p = course.offset_pose(length * k as f64 / steps as f64, ahead, left);
            (p.x_m, p.y_m)
        }));
        out.push((f64::NAN, f64::NAN));
    }
    out
}

fn points_of(r: &Report, robot: &str) -> Vec<crate::report::ScoredPoint> {
    r.robots.iter().find(|x| x.id == robot).map(|x| x.points.clone()).unwrap_or_default()
}

/// A scenario's runs as the plots need them.
pub struct PlottedScenario<'a> {
    /// Prefix of the plots' file names.
    pub name: &'a str,
    pub runs: &'a [Report],
    /// Course lines to draw under the paths ([`course_lines`]).
    pub lines: Vec<(f64, f64)>,
}

/// The plots of an evaluation: per scenario (its name, runs and course lines), the first run's
/// paths (truth, AR, BR) over the course lines, deviation against distance averaged over runs, and
/// AR error over time of the first run.
pub fn eval_plots(scenarios: &[PlottedScenario]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for PlottedScenario { name, runs, lines } in scenarios {
        let Some(first) = runs.first() else { continue };
        let mut map = Plot::new(
            format!(
                "{name}, seed {}: true path (dashed), AR (solid), BR (dashed, second colour)",
                first.seed
            ),
            "x [m]",
            "y [m]",
        );
        map.equal_aspect = true;
        map.series.push(Series::new("course lines", "#c8c8c8", Style::Line, lines.clone()));
        let mut time = Plot::new(
            format!("{name}, seed {}: AR deviation over time", first.seed),
            "time [s]",
            "deviation [mm]",
        );
        // Consistency over time (#17): each point's NEES against 3, its mean for an honest filter,
        // and the 97.5 % point of one χ²(3) value (9.35).
        let mut nees = Plot::new(
            format!(
                "{name}, seed {}: NEES over time (3 dof; dashed: 3 and the χ² 97.5 % point 9.35)",
                first.seed
            ),
            "time [s]",
            "NEES",
        );
        let span = first.robots.iter().flat_map(|r| r.points.iter().map(|p| p.t_s));
        let (t0, t1) = span.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| (a.min(t), b.max(t)));
        if t0 < t1 {
            let top = crate::model::chi2::chi2_quantile(0.975, 3).unwrap_or(9.348);
            for level in [3.0, top] {
                nees.series.push(Series::new(
                    format!("{level:.2}"),
                    "#888888",
                    Style::Dashed,
                    vec![(t0, level), (t1, level)],
                ));
            }
        }
        for (k, r) in first.robots.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            let p = points_of(first, &r.id);
            map.series.push(Series::new(
                format!("{} true", r.id),
                c,
                Style::Dashed,
                p.iter().map(|q| (q.truth[0], q.truth[1])).collect(),
            ));
            map.series.push(Series::new(
                format!("{} AR", r.id),
                c,
                Style::Line,
                p.iter().map(|q| (q.ar[0], q.ar[1])).collect(),
            ));
            map.series.push(Series::new(
                format!("{} BR", r.id),
                PALETTE[(k + 4) % PALETTE.len()],
                Style::Dashed,
                p.iter().filter_map(|q| q.br.map(|b| (b[0], b[1]))).collect(),
            ));
            time.series.push(Series::new(
                r.id.clone(),
                c,
                Style::Line,
                p.iter().map(|q| (q.t_s, q.ar_deviation_m * 1e3)).collect(),
            ));
            nees.series.push(Series::new(
                r.id.clone(),
                c,
                Style::Line,
                p.iter().filter_map(|q| q.ar_nees.map(|n| (q.t_s, n))).collect(),
            ));
        }
        out.push((format!("{name}_paths.svg"), map.to_svg(900.0, 700.0)));
        out.push((format!("{name}_error_over_time.svg"), time.to_svg(900.0, 420.0)));
        out.push((format!("{name}_nees_over_time.svg"), nees.to_svg(900.0, 420.0)));
        // Fig. 9–11: AR per robot (BR, metres off, would flatten it), and BR of all in one plot.
        let mut br = Plot::new(
            format!("{name}: deviation before revision (BR) vs distance, mean of {} runs", runs.len()),
            "distance travelled [m]",
            "deviation [mm]",
        );
        for (k, r) in first.robots.iter().enumerate() {
            let d = deviation_by_distance(runs, &r.id);
            let plot = Plot::new(
                format!(
                    "{name}: {} deviation after revision (AR) vs distance, mean of {} runs",
                    r.id,
                    runs.len()
                ),
                "distance travelled [m]",
                "deviation [mm]",
            )
            .with(Series::new(
                "AR",
                PALETTE[k % PALETTE.len()],
                Style::Line,
                d.iter().map(|p| (p.0, p.1 * 1e3)).collect(),
            ));
            out.push((format!("{name}_{}_deviation.svg", r.id), plot.to_svg(900.0, 340.0)));
            br.series.push(Series::new(
                r.id.clone(),
                PALETTE[k % PALETTE.len()],
                Style::Dashed,
                d.iter().map(|p| (p.0, p.2 * 1e3)).collect(),
            ));
        }
        out.push((format!("{name}_br_deviation.svg"), br.to_svg(900.0, 380.0)));
        // Fig. 12–13: the member hidden longest against the member hidden least.
        let members: Vec<&crate::report::RobotReport> =
            first.robots.iter().filter(|r| r.role == "member").collect();
        let hidden = members.iter().max_by(|a, b| a.blocked_s.total_cmp(&b.blocked_s));
        let visible = members.iter().min_by(|a, b| a.blocked_s.total_cmp(&b.blocked_s));
        // (only where a member was hidden for a while: a second behind another is no experiment)
        if let (Some(h), Some(v), true) = (hidden, visible, hidden.is_some_and(|h| h.blocked_s >= 5.0)) {
            let (dh, dv) = (deviation_by_distance(runs, &h.id), deviation_by_distance(runs, &v.id));
            let plot = Plot::new(
                format!(
                    "{name}: AR deviation of the hidden {} and the visible {}, mean of {} runs",
                    h.id,
                    v.id,
                    runs.len()
                ),
                "distance travelled [m]",
                "deviation [mm]",
            )
            .with(Series::new(
                format!("{} (hidden {:.0} s)", h.id, h.blocked_s),
                PALETTE[1],
                Style::Line,
                dh.iter().map(|p| (p.0, p.1 * 1e3)).collect(),
            ))
            .with(Series::new(
                format!("{} (visible)", v.id),
                PALETTE[0],
                Style::Line,
                dv.iter().map(|p| (p.0, p.1 * 1e3)).collect(),
            ));
            out.push((format!("{name}_hidden_vs_visible.svg"), plot.to_svg(900.0, 380.0)));
        }
    }
    out
}

/// A figure of a check: four decimals, or three significant digits for one below 0.01 (the
/// slopes, in m per m, would all read 0.0000).
fn figure(v: f64) -> String {
    if v != 0.0 && v.abs() < 0.01 {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

fn check_table(checks: &[TargetCheck]) -> String {
    let mut md = String::from("| target | measured | limit | met |\n|---|---|---|---|\n");
    for c in checks {
        md.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            c.what,
            c.measured.map_or("none".into(), figure),
            figure(c.limit),
            if c.met { "yes" } else { "**no**" }
        ));
    }
    md
}

fn robot_table(robots: &[RobotSummary]) -> String {
    let mut md = String::from(
        "| robot | role | AR RMSE mm (mean / worst) | AR max mm (worst) | BR RMSE mm | AR / BR | init mm (worst) | heading RMSE ° | NEES (95 % band) | in 2σ % | NIS / dof | hidden s | fused | not localized |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    // Figures missing (a robot never localized) show as "–", never as 0.
    let f = |v: Option<f64>, scale: f64, digits: usize| {
        v.map_or("–".into(), |v| format!("{:.*}", digits, v * scale))
    };
    for r in robots {
        md.push_str(&format!(
            "| {} | {} | {} / {} | {} | {} | {} | {} | {} | {} {} | {} | {} | {:.1} | {:.0} | {} of {} |\n",
            r.id,
            r.role,
            f(r.ar_rmse_mean_m, 1e3, 1),
            f(r.ar_rmse_worst_m, 1e3, 1),
            f(r.ar_max_worst_m, 1e3, 1),
            f(r.br_rmse_mean_m, 1e3, 1),
            f(r.ar_over_br_mean, 1.0, 3),
            f(r.init_error_worst_m, 1e3, 1),
            f(r.heading_rmse_mean_deg, 1.0, 2),
            f(r.nees_mean, 1.0, 1),
            r.nees_band.map_or(String::new(), |(lo, hi)| format!("({lo:.1}–{hi:.1})")),
            f(r.within_2sigma_mean, 100.0, 0),
            f(r.nis_per_dof_mean, 1.0, 2),
            r.blocked_s_mean,
            r.fused_mean,
            r.not_localized_runs,
            r.runs
        ));
    }
    md
}

/// The evaluation as Markdown, the plots next to it.
pub fn eval_markdown(e: &EvalReport, plots: &[(String, String)]) -> String {
    let p = &e.paper;
    let mut md = format!(
        "# fleetloc evaluation: the paper's experiment in simulation\n\nScenario `{}`, {} runs (seeds {:?}), {:.0} s each; \
         deviations sampled every 150 mm of travelled path after initialization, before revision (BR: \
         proprioceptive only) and after (AR). {:.1} s of wall clock in all.\n\n## Per robot\n\n",
        p.scenario,
        p.seeds.len(),
        p.seeds,
        p.duration_s,
        e.wall_s
    );
    md.push_str(&robot_table(&p.robots));
    md.push_str("\n## Against the targets\n\n");
    md.push_str(&check_table(&p.checks));
    if let Some(b) = &e.blockage {
        md.push_str(&format!(
            "\n## Blocked line of sight (§IV.C, Fig. 12–13)\n\nScenario `{}`, {} runs (seeds {:?}), {:.0} s each: the far \
             member drives hidden behind the near one on the straights and is ranged through the near one's sonar \
             (law of cosines).\n\n",
            b.scenario,
            b.seeds.len(),
            b.seeds,
            b.duration_s
        ));
        md.push_str(&robot_table(&b.robots));
        md.push('\n');
        md.push_str(&check_table(&b.checks));
    }
    md.push_str("\n## Plots\n\n");
    for (name, _) in plots {
        md.push_str(&format!("![{name}]({name})\n\n"));
    }
    md
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::model::belief::Belief;
    use crate::model::pose::Pose2;
    use crate::report::{MissionOutcome, TrackSample};
    use std::collections::BTreeMap;

    /// A run whose one robot drives 30 m along x with an AR error of `e0 + slope·path` (BR ten
    /// times that), sampled every centimetre.
    fn run(slope: f64) -> Report {
        let track: Vec<TrackSample> = (0..=3000)
            .map(|k| {
                let path_m = k as f64 * 0.01;
                let err = 0.005 + slope * path_m;
                TrackSample {
                    t_ns: k * 10_000_000,
                    path_m,
                    truth: Pose2::new(path_m, 0.0, 0.0),
                    ar: Belief::new(Pose2::new(path_m, err, 0.0), nalgebra::Matrix3::identity() * 1e-4),
                    br: Some(Belief::new(Pose2::new(path_m, 10.0 * err, 0.0), nalgebra::Matrix3::identity())),
                }
            })
            .collect();
        MissionOutcome {
            robots: vec![("leader".into(), "leader".into())],
            tracks: BTreeMap::from([("leader".to_owned(), track)]),
            ..Default::default()
        }
        .report()
    }

    fn slope_check(s: &ScenarioSummary) -> &TargetCheck {
        s.checks.iter().find(|c| c.what.contains("slope")).expect("a slope check")
    }

    #[test]
    fn the_ar_error_slope_against_distance_is_judged_against_its_limit() {
        // Errors growing by 0.1 mm per metre (5 → 8 mm over 30 m): the slope is that, and met.
        let flat = scenario_summary(&[run(0.000_1)], false);
        let c = slope_check(&flat);
        assert!((c.measured.unwrap() - 0.000_1).abs() < 1e-9, "{c:?}");
        assert!(c.met && c.limit == 0.000_25, "{c:?}");
        // 0.5 mm per metre (an error that adds 15 mm over the 30 m): missed.
        let growing = scenario_summary(&[run(0.000_5)], false);
        let c = slope_check(&growing);
        assert!((c.measured.unwrap() - 0.000_5).abs() < 1e-9 && !c.met, "{c:?}");
        // The worst of the runs is the one judged; a shrinking error meets it.
        let both = scenario_summary(&[run(-0.000_1), run(0.000_5)], false);
        assert_eq!(both.robots[0].ar_trend_worst_m_per_m, growing.robots[0].ar_trend_worst_m_per_m);
        assert!(!slope_check(&both).met);
        assert!(slope_check(&scenario_summary(&[run(-0.000_1)], false)).met);
        // And the table shows it in figures that are not all zeros.
        let md = check_table(&growing.checks);
        assert!(md.contains("| 5.00e-4 | 2.50e-4 | **no** |"), "{md}");
    }
}
