//! Scoring a replay of recorded data against its ground truth: interpolated Vicon poses, position
//! and heading RMSE, NEES, dead reckoning on the same window, and CoLo's "mean position error"
//! (Chen & Mehta, ICRA 2019) — the error pooled over all robots in 1 s bins, then averaged.
//!
//! (Over 600 lines with its unit tests; the scoring and its presentation read best together.)

use std::collections::BTreeMap;

use crate::actors::replay::{robot_id, ReplayOutcome};
use crate::config::replay::Protocol;
use crate::drivers::recorded::mrclam::Dataset;
use crate::drivers::VelocitySample;
use crate::model::angle::wrap_angle;
use crate::model::motion::{arc_step, velocity_input, VelocityNoise};
use crate::model::pose::Pose2;
pub use crate::report::dataset::{OverallScore, PoseErrors, ReplayReport, ReplayRobotReport, RobotScore};
use crate::report::{mean, rms, EstimateSample, TrackSample};

/// Ground-truth samples further apart than this are a gap: nothing is scored inside it.
pub const MAX_TRUTH_GAP_NS: i64 = 250_000_000;

/// A robot's ground truth, interpolated between samples (heading across the wrap).
#[derive(Debug, Clone, Default)]
pub struct GroundTruth {
    samples: Vec<(i64, Pose2)>,
}

impl GroundTruth {
    /// `samples` sorted by stamp, without repeated stamps.
    pub fn new(samples: Vec<(i64, Pose2)>) -> Self {
        Self { samples }
    }

    /// The pose at `t_ns`, or `None` outside the recording or inside a gap.
    pub fn at(&self, t_ns: i64) -> Option<Pose2> {
        let i = self.samples.partition_point(|(t, _)| *t <= t_ns);
        if i == 0 {
            return None;
        }
        let (t0, a) = self.samples[i - 1];
        if t0 == t_ns {
            return Some(a);
        }
        let (t1, b) = *self.samples.get(i)?;
        if t1 - t0 > MAX_TRUTH_GAP_NS {
            return None;
        }
        Some(a.lerp(&b, (t_ns - t0) as f64 / (t1 - t0) as f64))
    }

    /// Gaps longer than [`MAX_TRUTH_GAP_NS`] inside `[from, to]`: how many, and their total length.
    pub fn gaps_within(&self, from_ns: i64, to_ns: i64) -> (u64, f64) {
        let mut n = 0;
        let mut total_s = 0.0;
        for w in self.samples.windows(2) {
            let (a, b) = (w[0].0.max(from_ns), w[1].0.min(to_ns));
            if w[1].0 - w[0].0 > MAX_TRUTH_GAP_NS && b > a {
                n += 1;
                total_s += (b - a) as f64 * 1e-9;
            }
        }
        (n, total_s)
    }

    pub fn first_ns(&self) -> Option<i64> {
        self.samples.first().map(|s| s.0)
    }

    pub fn last_ns(&self) -> Option<i64> {
        self.samples.last().map(|s| s.0)
    }
}

/// Scores one robot's track (samples whose truth exists).
pub fn score_robot(track: &[TrackSample], unscored_s: f64) -> RobotScore {
    let pos: Vec<f64> = track.iter().map(|s| s.ar.pose().distance_to(&s.truth)).collect();
    let head: Vec<f64> = track.iter().map(|s| wrap_angle(s.ar.mean.z - s.truth.heading_rad)).collect();
    let dr: Vec<(f64, f64)> = track
        .iter()
        .filter_map(|s| {
            s.br.map(|b| (b.pose().distance_to(&s.truth), wrap_angle(b.mean.z - s.truth.heading_rad)))
        })
        .collect();
    let (dr_pos, dr_head): (Vec<f64>, Vec<f64>) = dr.into_iter().unzip();
    let nees: Vec<f64> = track.iter().filter_map(|s| s.ar.nees(&s.truth)).collect();
    let within = track.iter().filter(|s| s.ar.holds(&s.truth, 2.0)).count();
    let estimate = PoseErrors::of(&pos, &head);
    let dead_reckoning = PoseErrors::of(&dr_pos, &dr_head);
    RobotScore {
        rmse_ratio_to_dead_reckoning: if dead_reckoning.position_rmse_m > 0.0 {
            estimate.position_rmse_m / dead_reckoning.position_rmse_m
        } else {
            0.0
        },
        estimate,
        dead_reckoning,
        nees_mean: mean(&nees),
        nees_band: crate::model::chi2::mean_band_95(3, nees.len()),
        within_2sigma: if track.is_empty() { 0.0 } else { within as f64 / track.len() as f64 },
        scored_samples: track.len(),
        unscored_s,
    }
}

/// A bound for evaluation only: dead reckoning restarted from the true pose at every correction
/// the robot received, scored at the track's samples — what a filter that turned each correction
/// into a perfect pose (position and heading) would achieve with this odometry. No estimator sees it.
pub fn perfect_fix_rmse(
    odometry: &[VelocitySample],
    truth: &GroundTruth,
    corrections: &[i64],
    track: &[TrackSample],
    start_ns: i64,
) -> Option<f64> {
    // Events: 0 = a command, 1 = a correction, 2 = a sample; at one stamp in that order.
    let first = odometry.partition_point(|o| o.stamp_ns <= start_ns);
    // (standing before the first command, as the replay assumes)
    let mut command = first.checked_sub(1).map(|i| odometry[i]);
    let mut events: Vec<(i64, u8, usize)> =
        odometry[first..].iter().enumerate().map(|(k, o)| (o.stamp_ns, 0, first + k)).collect();
    events.extend(corrections.iter().map(|&t| (t, 1, 0)));
    events.extend(track.iter().enumerate().map(|(k, s)| (s.t_ns, 2, k)));
    events.sort_unstable();
    let mut pose = truth.at(start_ns)?.to_vector();
    let mut t = start_ns;
    let mut errors = Vec::with_capacity(track.len());
    for (te, kind, k) in events {
        if te > t {
            if let Some(c) = command {
                let u = velocity_input(c.v_mps, c.w_rad_s, (te - t) as f64 * 1e-9, &VelocityNoise::default());
                pose = arc_step(&pose, &u.input);
            }
            t = te;
        }
        match kind {
            0 => command = Some(odometry[k]),
            1 => {
                if let Some(p) = truth.at(te) {
                    pose = p.to_vector();
                }
            }
            _ => errors.push(Pose2::from_vector(&pose).distance_to(&track[k].truth)),
        }
    }
    Some(rms(&errors))
}

/// CoLo's "mean position error": the position errors of all robots, pooled in 1 s bins from
/// `start_ns`, averaged per bin, then over the full bins (bins that end by `end_ns` and hold a
/// sample). Returns the mean and the number of bins.
pub fn binned_mean_position_error(tracks: &[&[TrackSample]], start_ns: i64, end_ns: i64) -> (f64, usize) {
    let mut bins: BTreeMap<i64, (f64, u64)> = BTreeMap::new();
    let full = (end_ns - start_ns) / 1_000_000_000;
    for s in tracks.iter().flat_map(|t| t.iter()) {
        let k = (s.t_ns - start_ns).div_euclid(1_000_000_000);
        if (0..full).contains(&k) {
            let b = bins.entry(k).or_default();
            b.0 += s.ar.pose().distance_to(&s.truth);
            b.1 += 1;
        }
    }
    let means: Vec<f64> = bins.values().map(|(sum, n)| sum / *n as f64).collect();
    (mean(&means), means.len())
}

/// The longest interval of `[start, end]` that holds none of the sorted `stamps`.
pub fn longest_gap_s(stamps: &[i64], start_ns: i64, end_ns: i64) -> f64 {
    let mut prev = start_ns;
    let mut longest = 0;
    for &t in stamps.iter().chain(std::iter::once(&end_ns)) {
        longest = longest.max(t - prev);
        prev = prev.max(t);
    }
    longest as f64 * 1e-9
}

/// CoLo GS-CI on Dataset 6 (Chen & Mehta, ICRA 2019, re-run from its public code).
pub const PUBLISHED_BEST_D6_M: f64 = 0.147;

/// The published figure a replay of the published window's start can be compared with: only
/// Dataset 6 (by its directory's name), the colo protocol and the published 600 s window have one.
pub fn published_best(dataset_dir: &std::path::Path, protocol: Protocol, window_s: f64) -> Option<f64> {
    let is_d6 = dataset_dir.file_name().is_some_and(|n| n.to_string_lossy().eq_ignore_ascii_case("Dataset6"));
    (is_d6 && protocol == Protocol::Colo && (window_s - 600.0).abs() < 1.0).then_some(PUBLISHED_BEST_D6_M)
}

/// Everything a replay report says that comes from the tracks: overall scores.
pub fn overall_score(tracks: &[&[TrackSample]], start_ns: i64, end_ns: i64) -> OverallScore {
    let (mean_position_error_m, bins) = binned_mean_position_error(tracks, start_ns, end_ns);
    let all: Vec<&TrackSample> = tracks.iter().flat_map(|t| t.iter()).collect();
    let pos: Vec<f64> = all.iter().map(|s| s.ar.pose().distance_to(&s.truth)).collect();
    let head: Vec<f64> = all.iter().map(|s| wrap_angle(s.ar.mean.z - s.truth.heading_rad)).collect();
    let dr: Vec<f64> = all.iter().filter_map(|s| s.br.map(|b| b.pose().distance_to(&s.truth))).collect();
    OverallScore {
        mean_position_error_m,
        bins,
        position_rmse_m: rms(&pos),
        heading_rmse_deg: rms(&head).to_degrees(),
        dead_reckoning_position_rmse_m: rms(&dr),
        dead_reckoning_mean_position_error_m: mean(&dr),
    }
}

/// The estimates with the ground truth at their stamps and the true path travelled so far;
/// estimates where the truth has a gap are left out.
pub fn track_of(estimates: &[EstimateSample], truth: &GroundTruth) -> Vec<TrackSample> {
    let mut path_m = 0.0;
    let mut previous: Option<Pose2> = None;
    let mut track = Vec::with_capacity(estimates.len());
    for e in estimates {
        let Some(t) = truth.at(e.stamp_ns) else { continue };
        if let Some(p) = previous {
            path_m += t.distance_to(&p);
        }
        previous = Some(t);
        track.push(TrackSample { t_ns: e.stamp_ns, path_m, truth: t, ar: e.ar, br: e.br });
    }
    track
}

/// What a replay needs besides its outcome to be reported.
#[derive(Debug, Clone, Copy)]
pub struct ReplayWindow {
    pub protocol: Protocol,
    pub start_ns: i64,
    pub end_ns: i64,
    pub sample_hz: f64,
    /// Wall clock: loading the dataset, and the replay itself.
    pub load_s: f64,
    pub wall_s: f64,
}

/// Scores a replay against the dataset's ground truth: the report, and the tracks it was
/// computed from (for plots).
pub fn replay_report(
    dataset: &Dataset,
    outcome: &ReplayOutcome,
    w: &ReplayWindow,
) -> (ReplayReport, Vec<Vec<TrackSample>>) {
    let window_s = (w.end_ns - w.start_ns) as f64 * 1e-9;
    let mut robots = Vec::new();
    let mut tracks = Vec::new();
    for (r, log) in dataset.robots.iter().enumerate() {
        let truth = GroundTruth::new(log.truth.clone());
        let track = track_of(&outcome.estimates[r], &truth);
        let (truth_gaps, gap_s) = truth.gaps_within(w.start_ns, w.end_ns);
        let beyond_s = truth.last_ns().map_or(window_s, |l| (w.end_ns - l).max(0) as f64 * 1e-9);
        let score = score_robot(&track, gap_s + beyond_s);
        let corrections = &outcome.corrections[r];
        let perfect_fix_rmse_m = perfect_fix_rmse(&log.odometry, &truth, corrections, &track, w.start_ns);
        let c = &outcome.counters[r];
        robots.push(ReplayRobotReport {
            id: robot_id(r),
            uses_landmarks: w.protocol.uses_landmarks(r),
            perfect_fix_ratio_to_dead_reckoning: perfect_fix_rmse_m
                .filter(|_| score.dead_reckoning.position_rmse_m > 0.0)
                .map(|b| b / score.dead_reckoning.position_rmse_m),
            perfect_fix_rmse_m,
            score,
            fused: c.fused,
            nis_per_dof: c.nis_per_dof().map(|(n, _)| n),
            rejected: c.rejected.clone(),
            readings: outcome.readings[r].clone(),
            truth_gaps,
            corrections: corrections.len() as u64,
            longest_without_correction_s: longest_gap_s(corrections, w.start_ns, w.end_ns),
        });
        tracks.push(track);
    }
    let slices: Vec<&[TrackSample]> = tracks.iter().map(Vec::as_slice).collect();
    let report = ReplayReport {
        dataset: dataset.dir.display().to_string(),
        protocol: w.protocol.name().to_owned(),
        window_start_unix_s: w.start_ns as f64 * 1e-9,
        window_s,
        wall_s: w.wall_s,
        load_s: w.load_s,
        speedup: window_s / w.wall_s.max(1e-9),
        sample_hz: w.sample_hz,
        robots,
        overall: overall_score(&slices, w.start_ns, w.end_ns),
        quirks: dataset.quirks.clone(),
        published_best_mean_position_error_m: (w.start_ns == dataset.window_start_ns())
            .then(|| published_best(&dataset.dir, w.protocol, window_s))
            .flatten(),
    };
    (report, tracks)
}

/// The columns of the per-robot table, shared by the terminal summary and report.md.
const ROBOT_COLUMNS: [&str; 15] = [
    "robot",
    "landmarks",
    "mean error m",
    "RMSE m",
    "heading RMSE °",
    "DR RMSE m",
    "DR heading RMSE °",
    "RMSE / DR",
    "NEES (3 dof)",
    "in 2σ %",
    "NIS / dof",
    "fused",
    "gated",
    "longest uncorrected s",
    "perfect-fix bound / DR",
];

/// One robot's cells of that table.
fn robot_cells(x: &ReplayRobotReport) -> [String; 15] {
    let s = &x.score;
    [
        x.id.clone(),
        if x.uses_landmarks { "yes" } else { "no" }.into(),
        format!("{:.3}", s.estimate.position_mean_m),
        format!("{:.3}", s.estimate.position_rmse_m),
        format!("{:.1}", s.estimate.heading_rmse_deg),
        format!("{:.3}", s.dead_reckoning.position_rmse_m),
        format!("{:.1}", s.dead_reckoning.heading_rmse_deg),
        format!("{:.2}", s.rmse_ratio_to_dead_reckoning),
        format!("{:.1}", s.nees_mean),
        format!("{:.0}", s.within_2sigma * 100.0),
        x.nis_per_dof.map_or("-".into(), |n| format!("{n:.2}")),
        x.fused.to_string(),
        x.rejected.get("gated").copied().unwrap_or(0).to_string(),
        format!("{:.0}", x.longest_without_correction_s),
        x.perfect_fix_ratio_to_dead_reckoning.map_or("-".into(), |r| format!("{r:.2}")),
    ]
}

fn overall_line(r: &ReplayReport) -> String {
    let o = &r.overall;
    let published = match r.published_best_mean_position_error_m {
        Some(m) => format!("best published on Dataset 6 {m:.3} m (CoLo GS-CI, heading from ground truth)"),
        None => {
            "no published figure for this replay (there is one for Dataset 6, colo protocol, the first 600 \
                 s)"
            .to_owned()
        }
    };
    format!(
        "Mean position error (CoLo's metric, {} one-second bins) {:.3} m — {published}; position RMSE over all \
         robots {:.3} m, heading RMSE {:.1}°; dead reckoning on the same window: RMSE {:.3} m, mean {:.3} m",
        o.bins,
        o.mean_position_error_m,
        o.position_rmse_m,
        o.heading_rmse_deg,
        o.dead_reckoning_position_rmse_m,
        o.dead_reckoning_mean_position_error_m
    )
}

/// A human summary of a replay report (the terminal's): one line per robot, then all together.
pub fn replay_summary(r: &ReplayReport) -> String {
    let mut out = format!(
        "replay of {} ({} protocol): {:.0} s of data in {:.2} s ({:.0}× real time; loading {:.2} s)\n",
        r.dataset, r.protocol, r.window_s, r.wall_s, r.speedup, r.load_s
    );
    let rows: Vec<[String; 15]> = r.robots.iter().map(robot_cells).collect();
    let widths: Vec<usize> = (0..ROBOT_COLUMNS.len())
        .map(|k| {
            rows.iter()
                .map(|c| c[k].chars().count())
                .chain([ROBOT_COLUMNS[k].chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String]| {
        let padded: Vec<String> = cells.iter().zip(&widths).map(|(c, w)| format!("{c:>w$}")).collect();
        format!("  {}\n", padded.join("  "))
    };
    out.push_str(&line(&ROBOT_COLUMNS.map(String::from)));
    for row in &rows {
        out.push_str(&line(row));
    }
    out.push_str(&format!("  all: {}\n", overall_line(r)));
    out
}

/// Every `k`-th sample so that a series has at most `max` points.
fn thin<T>(v: &[T], max: usize) -> impl Iterator<Item = &T> {
    let k = v.len().div_ceil(max.max(1)).max(1);
    v.iter().step_by(k)
}

/// The report's plots as (file name, SVG): trajectories, and errors over the window.
pub fn replay_plots(
    report: &ReplayReport,
    tracks: &[Vec<TrackSample>],
    landmarks: &[(f64, f64)],
) -> Vec<(String, String)> {
    use super::plot::{Plot, Series, Style, PALETTE};
    let t0 = report.window_start_unix_s;
    let secs = |s: &TrackSample| s.t_ns as f64 * 1e-9 - t0;
    let mut map = Plot::new(
        format!("MRCLAM, {} protocol: estimated (solid) and true (dashed) paths", report.protocol),
        "x [m]",
        "y [m]",
    );
    map.equal_aspect = true;
    let mut pos = Plot::new("Position error of the estimate", "time in window [s]", "error [m]");
    let mut head = Plot::new("Heading error of the estimate", "time in window [s]", "|error| [deg]");
    let mut dr =
        Plot::new("Position error of dead reckoning (same odometry)", "time in window [s]", "error [m]");
    for (r, track) in tracks.iter().enumerate() {
        let c = PALETTE[r % PALETTE.len()];
        let id = robot_id(r);
        map.series.push(Series::new(
            format!("{id} true"),
            c,
            Style::Dashed,
            thin(track, 3000).map(|s| (s.truth.x_m, s.truth.y_m)).collect(),
        ));
        map.series.push(Series::new(
            format!("{id} estimate"),
            c,
            Style::Line,
            thin(track, 3000).map(|s| (s.ar.mean.x, s.ar.mean.y)).collect(),
        ));
        pos.series.push(Series::new(
            id.clone(),
            c,
            Style::Line,
            thin(track, 2000).map(|s| (secs(s), s.ar.pose().distance_to(&s.truth))).collect(),
        ));
        head.series.push(Series::new(
            id.clone(),
            c,
            Style::Line,
            thin(track, 2000)
                .map(|s| (secs(s), wrap_angle(s.ar.mean.z - s.truth.heading_rad).abs().to_degrees()))
                .collect(),
        ));
        dr.series.push(Series::new(
            id,
            c,
            Style::Line,
            thin(track, 2000)
                .filter_map(|s| s.br.map(|b| (secs(s), b.pose().distance_to(&s.truth))))
                .collect(),
        ));
    }
    map.series.push(Series::new("landmarks", "#000000", Style::Marks, landmarks.to_vec()));
    vec![
        ("trajectories.svg".into(), map.to_svg(900.0, 760.0)),
        ("position_error.svg".into(), pos.to_svg(900.0, 420.0)),
        ("heading_error.svg".into(), head.to_svg(900.0, 420.0)),
        ("dead_reckoning_error.svg".into(), dr.to_svg(900.0, 420.0)),
    ]
}

/// The report as Markdown, with the plots written next to it.
pub fn replay_markdown(r: &ReplayReport, plots: &[(String, String)]) -> String {
    let mut md = format!(
        "# MRCLAM replay: {} protocol\n\nDataset `{}`; window of {:.0} s from Unix time {:.3} (5 s after the latest \
         first ground-truth time); {:.2} s of replay ({:.0}× real time), {:.2} s to load. Every robot starts at \
         its ground-truth pose at the window start (as in the published protocol) and estimates its heading; ground \
         truth is used for nothing else but scoring, sampled at {} Hz.\n\n",
        r.protocol, r.dataset, r.window_s, r.window_start_unix_s, r.wall_s, r.speedup, r.load_s, r.sample_hz
    );
    md.push_str(&format!("**{}.**\n\n", overall_line(r)));
    md.push_str(&format!("| {} | unscored s |\n", ROBOT_COLUMNS.join(" | ")));
    md.push_str(&format!("|{}\n", "---|".repeat(ROBOT_COLUMNS.len() + 1)));
    for x in &r.robots {
        md.push_str(&format!("| {} | {:.1} |\n", robot_cells(x).join(" | "), x.score.unscored_s));
    }
    md.push_str(
        "\n*Perfect-fix bound*: dead reckoning restarted from the true pose at every correction the robot \
         received, as a share of plain dead reckoning's RMSE — what a filter that made each correction \
         exact in position and heading would reach with this odometry (ground truth, evaluation only).\n",
    );
    md.push_str("\n## Readings\n\n| robot | in window | of landmarks used | of robots used | unknown barcode | own barcode | implausible | unused by protocol |\n|---|---|---|---|---|---|---|---|\n");
    for x in &r.robots {
        let c = &x.readings;
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            x.id,
            c.total,
            c.of_landmarks,
            c.of_robots,
            c.unknown_barcode,
            c.own_barcode,
            c.implausible,
            c.unused_by_protocol
        ));
    }
    let q = &r.quirks;
    md.push_str(&format!(
        "\nData quirks repaired while reading (whole dataset): {} odometry rows sharing a stamp (last kept), {} \
         ground-truth rows sharing a stamp, {} rows out of order, {} odometry gaps over 0.1 s (longest {:.2} s); \
         ground-truth gaps inside the window: {}.\n\n",
        q.odometry_duplicate_stamps,
        q.truth_duplicate_stamps,
        q.rows_out_of_order,
        q.odometry_gaps,
        q.longest_odometry_gap_s,
        r.robots.iter().map(|x| format!("{} {}", x.id, x.truth_gaps)).collect::<Vec<_>>().join(", ")
    ));
    for (name, _) in plots {
        md.push_str(&format!("![{name}]({name})\n\n"));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::belief::Belief;
    use nalgebra::Matrix3;

    /// The published figure is claimed only for what it was published on.
    #[test]
    fn the_published_figure_is_for_dataset_6_colo_600_s_only() {
        use std::path::Path;
        let d6 = Path::new("../shared/data/mrclam/Dataset6");
        assert_eq!(published_best(d6, Protocol::Colo, 600.0), Some(PUBLISHED_BEST_D6_M));
        assert_eq!(
            published_best(Path::new("/data/dataset6/"), Protocol::Colo, 600.2),
            Some(PUBLISHED_BEST_D6_M)
        );
        assert_eq!(published_best(Path::new("/data/Dataset3"), Protocol::Colo, 600.0), None);
        assert_eq!(published_best(d6, Protocol::Leader, 600.0), None);
        assert_eq!(published_best(d6, Protocol::Colo, 120.0), None);
        assert_eq!(published_best(d6, Protocol::Colo, 1500.0), None);
    }

    #[test]
    fn a_window_is_seconds_or_all() {
        use crate::eval::run::WindowLength;
        assert_eq!("600".parse::<WindowLength>(), Ok(WindowLength::Seconds(600.0)));
        assert_eq!("ALL".parse::<WindowLength>(), Ok(WindowLength::All));
        for bad in ["0", "-5", "nan", "inf", "ten"] {
            let e = bad.parse::<WindowLength>().unwrap_err();
            assert!(e.contains("positive number of seconds or `all`"), "{bad}: {e}");
        }
    }

    fn at(t_s: f64, err_m: f64) -> TrackSample {
        TrackSample {
            t_ns: (t_s * 1e9) as i64,
            path_m: 0.0,
            truth: Pose2::new(0.0, 0.0, 0.0),
            ar: Belief::new(Pose2::new(err_m, 0.0, 0.1), Matrix3::identity() * 0.01),
            br: Some(Belief::new(Pose2::new(0.0, 2.0 * err_m, -0.2), Matrix3::identity())),
        }
    }

    #[test]
    fn truth_is_interpolated_across_the_heading_wrap_and_not_across_gaps() {
        let pi = std::f64::consts::PI;
        let g = GroundTruth::new(vec![
            (0, Pose2::new(0.0, 0.0, pi - 0.1)),
            (100_000_000, Pose2::new(1.0, 2.0, -pi + 0.1)),
            (1_000_000_000, Pose2::new(5.0, 5.0, 0.0)),
        ]);
        let mid = g.at(50_000_000).unwrap();
        assert!((mid.x_m - 0.5).abs() < 1e-12 && (mid.y_m - 1.0).abs() < 1e-12);
        // Halfway between π − 0.1 and −π + 0.1 the short way round is ±π, not 0.
        assert!((mid.heading_rad.abs() - pi).abs() < 1e-9, "{}", mid.heading_rad);
        assert_eq!(g.at(0), Some(Pose2::new(0.0, 0.0, pi - 0.1)));
        assert_eq!(g.at(500_000_000), None, "inside a 0.9 s gap");
        assert_eq!(g.at(-1), None);
        assert_eq!(g.at(1_000_000_001), None);
        let (n, s) = g.gaps_within(0, 2_000_000_000);
        assert_eq!(n, 1);
        assert!((s - 0.9).abs() < 1e-9);
    }

    #[test]
    fn scores_by_hand() {
        let track: Vec<TrackSample> = (0..4).map(|k| at(k as f64, [0.1, 0.3, 0.1, 0.3][k])).collect();
        let s = score_robot(&track, 0.0);
        assert!((s.estimate.position_mean_m - 0.2).abs() < 1e-12);
        assert!((s.estimate.position_rmse_m - 0.05f64.sqrt()).abs() < 1e-12);
        assert!((s.estimate.heading_rmse_deg - 0.1f64.to_degrees()).abs() < 1e-9);
        assert!((s.dead_reckoning.position_rmse_m - 2.0 * 0.05f64.sqrt()).abs() < 1e-12);
        assert!((s.rmse_ratio_to_dead_reckoning - 0.5).abs() < 1e-12);
        // NEES: (e² + 0.1²)/0.01 averaged: e² averages 0.05.
        assert!((s.nees_mean - (0.05 + 0.01) / 0.01).abs() < 1e-9, "{}", s.nees_mean);
    }

    #[test]
    fn perfect_fixes_restart_dead_reckoning_from_the_truth() {
        // Truth: along +x at 1 m/s for 10 s. Odometry says 1.1 m/s: dead reckoning gains 0.1 m/s.
        let truth = GroundTruth::new(
            (0..=100).map(|k| (k * 100_000_000, Pose2::new(0.1 * k as f64, 0.0, 0.0))).collect(),
        );
        let odometry = [VelocitySample { stamp_ns: 0, v_mps: 1.1, w_rad_s: 0.0 }];
        let track: Vec<TrackSample> = [2, 6, 10]
            .iter()
            .map(|&s| TrackSample {
                t_ns: s * 1_000_000_000,
                truth: truth.at(s * 1_000_000_000).unwrap(),
                ..at(0.0, 0.0)
            })
            .collect();
        // Without fixes: errors 0.2, 0.6, 1.0 m. With a fix at 5 s: 0.2, 0.1, 0.5 m.
        let plain = perfect_fix_rmse(&odometry, &truth, &[], &track, 0).unwrap();
        assert!((plain - ((0.04 + 0.36 + 1.0) / 3.0f64).sqrt()).abs() < 1e-9, "{plain}");
        let fixed = perfect_fix_rmse(&odometry, &truth, &[5_000_000_000], &track, 0).unwrap();
        assert!((fixed - ((0.04 + 0.01 + 0.25) / 3.0f64).sqrt()).abs() < 1e-9, "{fixed}");
    }

    #[test]
    fn longest_gap_counts_the_ends_of_the_window() {
        assert_eq!(longest_gap_s(&[], 0, 5_000_000_000), 5.0);
        assert_eq!(longest_gap_s(&[1_000_000_000, 2_000_000_000], 0, 5_000_000_000), 3.0);
        assert_eq!(longest_gap_s(&[4_000_000_000], 0, 5_000_000_000), 4.0);
    }

    #[test]
    fn binned_mean_weights_bins_not_samples() {
        // Bin 0: one robot, errors 0.1 and 0.3 (mean 0.2); bin 1: one sample of 1.0; bin 2 is
        // past the end (not full) and bin −1 before the start: both ignored.
        let a = [at(0.2, 0.1), at(0.7, 0.3), at(1.5, 1.0), at(2.5, 9.0)];
        let b = [at(-0.5, 9.0)];
        let (m, bins) = binned_mean_position_error(&[&a, &b], 0, 2_400_000_000);
        assert_eq!(bins, 2);
        assert!((m - 0.6).abs() < 1e-12, "{m}");
    }
}
