//! Missions end to end on the simulator, through the supervisor, on tokio's paused clock (as fast
//! as the machine allows, deterministic timing): error bounds of the paper's experiment, the
//! failure drill, and a clean start → stop → start.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use std::time::Duration;

use fleetloc::actors::graph::FaultInjection;
use fleetloc::actors::mission::MissionRequest;
use fleetloc::actors::supervisor::run_mission;
use fleetloc::actors::supervisor::{MissionState, Supervisor, SupervisorMsg};
use fleetloc::config::{Config, Escalation, PoseConfig, SegmentConfig, SupervisionConfig};
use fleetloc::drivers::provider::DriverKind;
use fleetloc::report::{Report, RobotReport};

fn paper(duration_s: f64) -> Config {
    let mut c = Config::embedded_default().unwrap();
    c.scenario.duration_s = duration_s;
    c
}

fn check_paper_targets(r: &Report) {
    for robot in &r.robots {
        assert!(robot.localized, "{}: {:?}", robot.id, robot.not_localized_because);
        let (ar, br) = (robot.ar.as_ref().unwrap(), robot.br.as_ref().unwrap());
        eprintln!(
            "{}: init {:.2} mm, AR RMSE {:.2} mm, BR RMSE {:.2} mm, {} samples, {} fused",
            robot.id,
            robot.init_error_m.unwrap_or(f64::NAN) * 1e3,
            ar.rmse_m * 1e3,
            br.rmse_m * 1e3,
            ar.samples,
            robot.observations.fused
        );
        // Bounds at about twice what the paused-clock runs (deterministic) achieve: initialization
        // 0.9–4.3 mm; AR RMSE of the leader 7.1 (40 s), 7.0 (30 s, laser panicking) and 7.4 mm
        // (120 s), of the members 12.1–17.9 mm. (The paper's targets are 10/20/40 mm.)
        let init = robot.init_error_m.expect("initialized");
        assert!(init < 0.009, "{}: initialization error {:.1} mm ≥ 9 mm", robot.id, init * 1e3);
        let target = if robot.role == "leader" { 0.015 } else { 0.036 };
        assert!(
            ar.rmse_m <= target,
            "{}: AR RMSE {:.1} mm > {:.0} mm",
            robot.id,
            ar.rmse_m * 1e3,
            target * 1e3
        );
        assert!(ar.samples > 50, "{}: only {} scored points", robot.id, ar.samples);
        // At least one observation fused per second of the run.
        let fused = robot.observations.fused as f64;
        assert!(fused > r.duration_s, "{}: {} observations fused in {} s", robot.id, fused, r.duration_s);
    }
}

#[tokio::test(start_paused = true)]
async fn the_paper_experiment_meets_its_error_bounds() {
    let r = run_mission(MissionRequest::new(paper(40.0), 1.0)).await.unwrap();
    check_paper_targets(&r);
    // The AR course is closer than dead reckoning (BR) already after 40 s (the 1/5 target is for
    // the 120 s runs of the evaluation, when dead reckoning has drifted further).
    for robot in &r.robots {
        let (ar, br) = (robot.ar.as_ref().unwrap().rmse_m, robot.br.as_ref().unwrap().rmse_m);
        assert!(ar * 2.0 < br, "{}: AR {ar:.3} vs BR {br:.3}", robot.id);
    }
}

/// The paper's experiment through a real camera's defects (`config/degraded-camera.toml`: blur,
/// exposure steps, vignetting, white balance, MJPEG, rolling shutter) still meets the bounds.
#[tokio::test(start_paused = true)]
async fn through_a_degraded_camera_the_paper_experiment_still_meets_its_error_bounds() {
    let mut config = Config::shipped().unwrap().remove("degraded-camera").unwrap();
    let leader = config.leader().unwrap();
    let imaging = leader.sim.imaging.clone().expect("the scenario degrades the camera");
    assert!(
        imaging.jpeg_quality > 0
            && imaging.exposure_ms > 0.0
            && leader.camera.as_ref().unwrap().readout_ms > 0.0
    );
    config.scenario.duration_s = 40.0;
    let r = run_mission(MissionRequest::new(config, 1.0)).await.unwrap();
    check_paper_targets(&r);
}

/// Fig. 9–11 over the paper's 120 s: the AR error does not grow with distance (its slope against
/// the travelled path, recomputed here by least squares from the scored points, within eval's
/// limit), and each robot's NEES where it is.
#[tokio::test(start_paused = true)]
async fn over_the_papers_two_minutes_the_ar_error_does_not_grow_and_the_nees_is_where_measured() {
    let r = run_mission(MissionRequest::new(paper(120.0), 1.0)).await.unwrap();
    check_paper_targets(&r);
    // Measured slopes: leader +0.012, amigo-1 +0.199, amigo-2 −0.005, amigo-3 +0.026 mm/m; on
    // shorter runs the convergence after the initialization weighs more (amigo-1: +0.24 mm/m over
    // 60 s, +0.47 over 40 s), which is why the limit is for two minutes.
    let limit = fleetloc::eval::experiment::TARGETS.ar_trend_m_per_m;
    for robot in &r.robots {
        let slope = least_squares_slope(&robot.points);
        let reported = robot.ar_error_trend_m_per_m.expect("a trend");
        eprintln!("{}: AR error slope {:.4} mm/m (reported {:.4})", robot.id, slope * 1e3, reported * 1e3);
        assert!((slope - reported).abs() < 1e-9, "{}: slope {slope} vs reported {reported}", robot.id);
        assert!(slope <= limit, "{}: AR error grows {:.3} mm per metre", robot.id, slope * 1e3);
    }
    // NEES (3 dof) per robot. A consistent filter's mean over these 264–379 points would lie in
    // about [2.7, 3.3] if the points were independent (they are not: neighbours 150 mm apart share
    // most of their error, so the honest band is wider, but still around 3). No robot is above
    // it (over-confident); all are below it (conservative: the leader's configured bearing σ is
    // larger than what the detector delivers, README, and split CI does not let the leader's error
    // in every reading of a member average away; with the plain update the members measured 1.1,
    // 1.3 and 2.7). A known limitation (issue #17), held here where it is measured, within 25 %
    // (the run is deterministic; a factor of two would let a NEES doubled by a broken covariance
    // pass), so that a change in consistency shows.
    let measured = [("amigo-1", 0.416), ("amigo-2", 0.357), ("amigo-3", 0.971), ("leader", 0.409)];
    for (id, _) in measured {
        let ar = robot(&r, id).ar.as_ref().unwrap();
        let (lo, hi) = nees_band(ar.samples);
        eprintln!(
            "{id}: NEES {:.3} over {} points; 95 % band if independent [{lo:.3}, {hi:.3}]",
            ar.nees_mean, ar.samples
        );
    }
    for (id, nees) in measured {
        let ar = robot(&r, id).ar.as_ref().unwrap();
        let (_, hi) = nees_band(ar.samples);
        assert!(ar.nees_mean < hi, "{id}: NEES {:.3} above its band's top {hi:.3}: update #17", ar.nees_mean);
        assert!(
            (nees * 0.75..nees * 1.25).contains(&ar.nees_mean),
            "{id}: NEES {:.3}, measured {nees}",
            ar.nees_mean
        );
    }
}

/// Least-squares slope of the AR deviation against the travelled path, from the scored points.
fn least_squares_slope(points: &[fleetloc::report::ScoredPoint]) -> f64 {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.path_m).sum::<f64>() / n;
    let my = points.iter().map(|p| p.ar_deviation_m).sum::<f64>() / n;
    let sxy: f64 = points.iter().map(|p| (p.path_m - mx) * (p.ar_deviation_m - my)).sum();
    let sxx: f64 = points.iter().map(|p| (p.path_m - mx).powi(2)).sum();
    sxy / sxx
}

/// The two-sided 95 % band of the mean of `n` NEES values of a consistent 3-dof filter: if the n
/// were independent, n·mean would be χ²(3n); its quantiles by Wilson–Hilferty (accurate to < 1 %
/// for 3n ≥ 30).
fn nees_band(n: usize) -> (f64, f64) {
    fleetloc::model::chi2::mean_band_95(3, n).unwrap()
}

#[tokio::test(start_paused = true)]
async fn a_laser_that_panics_every_five_seconds_is_restarted_and_the_mission_holds() {
    let faults = vec![FaultInjection { robot: "leader".into(), kind: DriverKind::Laser, panic_every_s: 5.0 }];
    let r = run_mission(MissionRequest { faults, ..MissionRequest::new(paper(30.0), 1.0) }).await.unwrap();
    let restarts = r.health.restarts.get("leader/laser").copied().unwrap_or(0);
    assert!(restarts >= 5, "laser restarted {restarts} times in 30 s: {:?}", r.health);
    check_paper_targets(&r);
}

/// The paper's scenario with a laser that panics at every third second, and a budget of two
/// restarts (after 200 and 400 ms): the third panic, at 9 s, spends it.
fn laser_spending_its_budget(on_exhausted: Escalation) -> MissionRequest {
    let mut config = paper(20.0);
    config.supervision = SupervisionConfig {
        initial_backoff_ms: 200.0,
        max_backoff_ms: 400.0,
        max_restarts: 2,
        window_s: 60.0,
        on_exhausted,
        ..config.supervision
    };
    let faults = vec![FaultInjection { robot: "leader".into(), kind: DriverKind::Laser, panic_every_s: 3.0 }];
    MissionRequest { faults, ..MissionRequest::new(config, 1.0) }
}

#[tokio::test(start_paused = true)]
async fn a_driver_past_its_budget_fails_the_mission_under_fail_mission() {
    let sup = Supervisor::start().await.unwrap();
    let request = laser_spending_its_budget(Escalation::FailMission);
    let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request)).unwrap().unwrap();
    let m = sup.call(|reply| SupervisorMsg::AwaitMission(id, reply), None).await.unwrap().unwrap().unwrap();
    eprintln!("failed at {} s: {:?}", m.elapsed_s, m.error);
    assert_eq!(m.state, MissionState::Failed);
    assert_eq!(m.error.as_deref(), Some("driver leader/laser spent its restart budget"));
    // At 9 s (the last progress report before it is from 9 s at most), long before its 24 s.
    assert!((8.0..=9.0).contains(&m.elapsed_s), "failed at {} s", m.elapsed_s);
    let report = m.report.expect("what it measured until then");
    assert_eq!(report.health.restarts.get("leader/laser"), Some(&2), "{:?}", report.health);
    sup.stop(None);
}

#[tokio::test(start_paused = true)]
async fn a_driver_past_its_budget_stays_down_and_the_mission_goes_on_when_degraded() {
    let r = run_mission(laser_spending_its_budget(Escalation::ContinueDegraded)).await.unwrap();
    // Two restarts, then down: no more restarts though it would have panicked every 3 s of 24.
    assert_eq!(r.health.restarts.get("leader/laser"), Some(&2), "{:?}", r.health);
    assert_eq!(r.duration_s, 20.0);
    let leader = r.robots.iter().find(|x| x.id == "leader").unwrap();
    let ar = leader.ar.as_ref().expect("the leader was localized").rmse_m;
    eprintln!("degraded leader: AR {:.1} mm, {} fused", ar * 1e3, leader.observations.fused);
}

#[tokio::test(start_paused = true)]
async fn the_same_seed_gives_the_same_report_bit_for_bit() {
    // README: at --time-scale max (the paused clock) a run is reproducible, except the detector's
    // wall-clock stage times and the §IV.A deviation computed from them.
    let run = |seed: u64| {
        let mut config = paper(4.0);
        config.scenario.seed = seed;
        async move {
            let mut r = run_mission(MissionRequest::new(config, 1.0)).await.unwrap();
            r.detection.stage1_mean_us = 0.0;
            r.detection.stage2_mean_us = 0.0;
            r.detection.max_deviation_deg = 0.0;
            r
        }
    };
    let seed = paper(4.0).scenario.seed;
    let (a, b) = (run(seed).await, run(seed).await);
    assert!(a.robots.iter().all(|r| r.ar.as_ref().is_some_and(|a| a.samples > 5)), "scored: {:?}", a.robots);
    assert_eq!(a, b);
    // `==` on floats lets −0.0 pass for 0.0; the JSON (shortest round-trip digits) does not.
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    // And the seed matters.
    let c = run(seed + 1).await;
    assert_ne!(a.robots, c.robots);
}

#[tokio::test(start_paused = true)]
async fn start_stop_start_leaves_no_actor_behind() {
    let sup = Supervisor::start().await.unwrap();
    let request = MissionRequest::new(paper(60.0), 1.0);
    let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request.clone())).unwrap().unwrap();
    // A second mission while one runs is refused.
    assert!(ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request.clone())).unwrap().is_err());
    tokio::time::sleep(Duration::from_secs(6)).await;
    let during: Vec<String> =
        ractor::registry::registered().into_iter().filter(|n| n.starts_with(&format!("m{id}/"))).collect();
    assert!(during.len() > 10, "mission actors and drivers are up: {during:?}");
    // Health covers the actors (alive, mailbox backlog) and the drivers (rate, last-sample age).
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let health = ractor::call!(hub, fleetloc::actors::telemetry::HubMsg::Snapshot).unwrap().health;
    let robot = health.get("leader/robot").expect("the leader's robot actor reports");
    assert!(robot.alive && robot.backlog.is_some_and(|b| b < 100), "{robot:?}");
    let laser = health.get("leader/laser").expect("the laser driver reports");
    assert!(
        laser.rate_hz.is_some_and(|r| r > 5.0) && laser.last_sample_age_s.is_some_and(|a| a < 1.0),
        "{laser:?}"
    );
    assert!(
        health.contains_key("amigo-1/agent") && health.contains_key("amigo-1/odometer"),
        "{:?}",
        health.keys()
    );
    ractor::call!(sup, SupervisorMsg::StopMission, id).unwrap().unwrap();
    let mut finished = None;
    for _ in 0..200 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let m = ractor::call!(sup, SupervisorMsg::Mission, id).unwrap().unwrap();
        if m.state.is_finished() {
            finished = Some(m);
            break;
        }
    }
    let m = finished.expect("the mission stops");
    assert_eq!(m.state, MissionState::Done);
    assert!(m.report.is_some());
    // Stopping twice is fine.
    ractor::call!(sup, SupervisorMsg::StopMission, id).unwrap().unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let left: Vec<String> =
        ractor::registry::registered().into_iter().filter(|n| n.starts_with(&format!("m{id}/"))).collect();
    assert!(left.is_empty(), "actors left behind: {left:?}");
    // And a new mission starts.
    let id2 = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request)).unwrap().unwrap();
    assert_ne!(id, id2);
    ractor::call!(sup, SupervisorMsg::StopMission, id2).unwrap().unwrap();
    sup.stop(None);
}

#[tokio::test(start_paused = true)]
async fn members_estimate_the_leader_clock_within_a_millisecond_under_symmetric_jitter() {
    // ±8 ms of uniform jitter each way around 15 ms (σ ≈ 3.3 ms of asymmetry per exchange). With an
    // exchange every 100 ms and the last 512 all kept (symmetric jitter: averaging all is best; the
    // default keeps the faster half, against queueing delays), offset and drift fitted over the
    // window, the offset read at its end has σ = 3.3·2/√512 ≈ 0.3 ms.
    let mut c = paper(55.0);
    c.clock_sync.interval_s = 0.1;
    c.clock_sync.window = 512;
    c.clock_sync.keep_fraction = 1.0;
    let r = run_mission(MissionRequest::new(c, 1.0)).await.unwrap();
    let errors: Vec<(String, f64)> = r
        .robots
        .iter()
        .filter(|r| r.role == "member")
        .map(|r| (r.id.clone(), r.clock_offset_error_ms.expect("a clock estimate")))
        .collect();
    assert!(errors.iter().all(|(_, e)| *e < 1.0), "clock offset errors (ms): {errors:?}");
    // The mission's own "truth" aside: from the scenario's clock parameters, member time is
    // t + offset + drift·t at simulation (= leader) time t, so leader − member = −(offset + drift·t).
    // The estimate refers to the member's last pose report, stamped at most a report period and
    // the link's delay before it was read: drift × 1 s ≤ 0.045 ms of the margin.
    for robot in r.robots.iter().filter(|r| r.role == "member") {
        let cfg = &paper(55.0).robots.into_iter().find(|x| x.id == robot.id).unwrap().sim;
        let est = robot.clock_offset.expect("the member's clock estimate");
        let truth_ms = -(cfg.clock_offset_ms + cfg.clock_drift_ppm * 1e-6 * est.read_at_s * 1e3);
        let error_ms = est.leader_minus_member_ms - truth_ms;
        eprintln!(
            "{}: leader − member {:.4} ms at {:.2} s, truth {:.4} ms: error {:.4} ms",
            robot.id, est.leader_minus_member_ms, est.read_at_s, truth_ms, error_ms
        );
        assert!(error_ms.abs() < 1.0, "{}: {error_ms:.3} ms", robot.id);
    }
}

#[tokio::test(start_paused = true)]
async fn blockage_case_2_keeps_the_hidden_member_bounded() {
    // §IV.C, Fig. 12: r3 drives behind r2 on the straights. With the relay (case 2) the leader also
    // sends r3 ranges through r2's sonar; without it (case 1) r3 has only what the leader still sees
    // of it past r2's edges.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/blockage.toml");
    let mut c = Config::load(&path).unwrap();
    c.scenario.duration_s = 90.0;
    let (r1, r0) = with_and_without_relay(c).await;
    let r3 = |r: &Report| r.robots.iter().find(|x| x.id == "r3").unwrap().clone();
    let (a, b) = (r3(&r1), r3(&r0));
    let (a_ar, a_br, b_ar) =
        (a.ar.as_ref().unwrap().rmse_m, a.br.as_ref().unwrap().rmse_m, b.ar.as_ref().unwrap().rmse_m);
    eprintln!(
        "r3 with relay: AR {:.1} mm, BR {:.1} mm, hidden {:.1} s, {} relayed; without: AR {:.1} mm",
        a_ar * 1e3,
        a_br * 1e3,
        a.blocked_s,
        r1.relayed_ranges,
        b_ar * 1e3
    );
    // Measured: hidden 32.2 s, 141 relayed ranges.
    assert!(a.blocked_s > 20.0, "r3 hidden {} s", a.blocked_s);
    assert!(r1.relayed_ranges > 95, "{} relayed ranges", r1.relayed_ranges);
    assert_eq!(r0.relayed_ranges, 0);
    assert_relays_fused(&r1, &r0);
    // Measured 34.3 mm.
    assert!(a_ar < 0.06, "r3 AR RMSE {a_ar:.3} m with the relay");
    assert!(a_ar * 5.0 < a_br, "AR {a_ar:.3} vs BR {a_br:.3}");
    // On this course the laser still sees r3 past r2's edges and the camera its column above r2
    // (README), and the relay costs a little: 34.3 vs 29.9 mm (+15 %; +2 % with the plain update,
    // whose r3 is more sure of itself and so less moved by the relay's bias from θ_123, taken
    // from r3's own estimate). Held within 25 %; the fully hidden case below is where it matters.
    assert!(a_ar < 1.25 * b_ar, "the relay must not hurt much: {a_ar:.3} m vs {b_ar:.3} m");
}

/// The mission `with_relay` as given and again with the relay (§IV.C case 2) never started: the
/// two reports, each described.
async fn with_and_without_relay(with_relay: Config) -> (Report, Report) {
    let mut without = with_relay.clone();
    without.mission.relay_after_s = 1e6;
    let r1 = run_mission(MissionRequest::new(with_relay, 1.0)).await.unwrap();
    let r0 = run_mission(MissionRequest::new(without, 1.0)).await.unwrap();
    describe("with the relay", &r1);
    describe("without", &r0);
    (r1, r0)
}

/// The relayed ranges reached the hidden r3's estimator and were fused there. The report counts
/// what r3 fused in all, not by kind (a count of fused relays would be the estimator's, in
/// `model::estimator::Counters`); the two runs differ only in the relay, so r3's fused count with
/// it less that without it is what the relay added (a relayed range sent was fused, gated, lost
/// on the 2 %-loss link, or still waiting at the end).
fn assert_relays_fused(with: &Report, without: &Report) {
    let (a, b) = (robot(with, "r3"), robot(without, "r3"));
    let added = a.observations.fused as f64 - b.observations.fused as f64;
    let relayed = with.relayed_ranges as f64;
    eprintln!(
        "r3 fused {} with the relay, {} without: {added} of {relayed} relayed",
        a.observations.fused, b.observations.fused
    );
    // The gate may turn a relayed range away (r3, steering on its own estimate while hidden,
    // drifts off the line leader–r2 that the relay's geometry assumes): 30 of 132 measured in the
    // fully hidden case, none in blockage case 2.
    let gated = a.observations.rejected.get("gated").copied().unwrap_or(0) as f64;
    assert!(a.observations.rejected.keys().all(|k| k == "gated"), "{:?}", a.observations.rejected);
    assert!(gated <= 0.25 * relayed, "{gated} of {relayed} relayed ranges gated");
    assert!(added >= 0.7 * relayed, "r3 fused {added} more with the relay, of {relayed} relayed");
}

/// RMS of the AR error along the true heading and across it.
fn along_and_across(points: &[fleetloc::report::ScoredPoint]) -> (f64, f64) {
    let (mut along, mut across) = (0.0, 0.0);
    for p in points {
        let (dx, dy, th) = (p.ar[0] - p.truth[0], p.ar[1] - p.truth[1], p.truth[2]);
        along += (dx * th.cos() + dy * th.sin()).powi(2);
        across += (-dx * th.sin() + dy * th.cos()).powi(2);
    }
    let n = points.len() as f64;
    ((along / n).sqrt(), (across / n).sqrt())
}

fn robot<'a>(r: &'a Report, id: &str) -> &'a RobotReport {
    r.robots.iter().find(|x| x.id == id).unwrap()
}

fn describe(what: &str, r: &Report) {
    let x = robot(r, "r3");
    eprintln!(
        "{what}: r3 AR {:.1} mm, BR {:.1} mm, init {:.1} mm, hidden {:.1} s, fused {}, rejected {:?}, \
         reinitialized {}; {} relayed",
        x.ar.as_ref().map_or(f64::NAN, |a| a.rmse_m * 1e3),
        x.br.as_ref().map_or(f64::NAN, |b| b.rmse_m * 1e3),
        x.init_error_m.unwrap_or(f64::NAN) * 1e3,
        x.blocked_s,
        x.observations.fused,
        x.observations.rejected,
        x.observations.reinitialized,
        r.relayed_ranges
    );
}

/// `config/blockage.toml` made §IV.C's case 2 in earnest: r2 as wide and tall as a leader (0.3 m
/// radius, 0.8 m high), so that the laser sees nothing of r3 past its edges and the camera
/// (0.8 m up) nothing of r3's column above it once r3 is behind it; the straights 12 m long
/// (x = 0 to 12, the arcs around (12, 0) and (0, 0)) with a third landmark at (12, 0), and r3 starting 1 m to the right of its
/// place, where the leader sees it for its fix, to fall in behind r2 once the group moves.
fn fully_hidden(duration_s: f64) -> Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/blockage.toml");
    let mut c = Config::load(&path).unwrap();
    c.scenario.duration_s = duration_s;
    c.course.segments = vec![
        SegmentConfig::Line { length_m: 12.0 },
        SegmentConfig::Arc { radius_m: 2.0, sweep_deg: 180.0 },
        SegmentConfig::Line { length_m: 12.0 },
        SegmentConfig::Arc { radius_m: 2.0, sweep_deg: 180.0 },
    ];
    c.world.max_x_m = 15.0;
    // A third landmark at the far end, for the leader's laser (190°) to keep one in view on the
    // second half of the straights, where A and B are behind it.
    let mut far = c.landmarks[1].clone();
    (far.id, far.x_m, far.color_rgb) = ("C".into(), 12.0, [255, 255, 0]);
    c.landmarks.push(far);
    let r2 = c.robots.iter_mut().find(|r| r.id == "r2").unwrap();
    (r2.body_radius_m, r2.body_height_m) = (0.3, 0.8);
    let r3 = c.robots.iter_mut().find(|r| r.id == "r3").unwrap();
    r3.start = Some(PoseConfig { x_m: 3.0, y_m: -3.0, heading_deg: 0.0 });
    c
}

#[tokio::test(start_paused = true)]
async fn a_member_fully_hidden_for_half_a_minute_is_relayed_and_stays_bounded() {
    let (r1, r0) = with_and_without_relay(fully_hidden(40.0)).await;
    let (a, b) = (robot(&r1, "r3"), robot(&r0, "r3"));
    let (ar_with, ar_without) = (a.ar.as_ref().unwrap().rmse_m, b.ar.as_ref().unwrap().rmse_m);
    let ((along_with, across_with), (along_without, across_without)) =
        (along_and_across(&a.points), along_and_across(&b.points));
    eprintln!(
        "r3 AR RMSE {:.1} mm with the relay, {:.1} without; along its path {:.1} / {:.1}, across {:.1} / {:.1}",
        ar_with * 1e3,
        ar_without * 1e3,
        along_with * 1e3,
        along_without * 1e3,
        across_with * 1e3,
        across_without * 1e3
    );
    // Measured: hidden 33.9 s (33.9 s without: hiddenness is judged on the estimates), 132
    // relayed ranges, 96 more fused.
    assert!(a.blocked_s >= 20.0 && b.blocked_s >= 20.0, "hidden {} s / {} s", a.blocked_s, b.blocked_s);
    assert!(r1.relayed_ranges > 70, "{} relayed", r1.relayed_ranges);
    assert_eq!(r0.relayed_ranges, 0);
    assert_relays_fused(&r1, &r0);
    // The others are unaffected (measured: leader 4.0 mm, r2 7.1 mm).
    for (id, bound) in [("leader", 0.008), ("r2", 0.011)] {
        let ar = robot(&r1, id).ar.as_ref().unwrap().rmse_m;
        eprintln!("{id}: AR RMSE {:.1} mm", ar * 1e3);
        assert!(ar < bound, "{id}: AR RMSE {:.1} mm", ar * 1e3);
    }
    // What the relay does for r3 is not held here, because it does not hold: the relayed range
    // lies along the line leader–r2–r3, and r3, steering on its own estimate while hidden, drifts
    // off that line, where the angle at r2 in the law of cosines — taken from r3's estimate, off
    // across the path — is no longer where the cosine is flat (180°). Measured on this run (split
    // CI): along the path 102.6 mm with the relay against 54.6 without, across 162.7 against 69.6,
    // in all 192.3 against 88.5 mm (worse; 152.7 against 125.4 with the plain update); before
    // the leader fused landmark bearings without a range
    // the same test gave 144.0 against 176.3 mm (better), and while the simulated robots steered
    // on their true poses 109.9 against 205.9. A limit of §IV.C's case 2 (a range, not a
    // position; README, Known limits). What is held: r3 bounded with the relay, at about twice
    // what it measured.
    assert!(along_with < 0.13, "along the path {:.1} mm with the relay", along_with * 1e3);
    assert!(ar_with < 0.31, "r3 AR RMSE {:.1} mm with the relay", ar_with * 1e3);
    assert!(ar_without < 0.31, "r3 AR RMSE {:.1} mm without the relay", ar_without * 1e3);
}
