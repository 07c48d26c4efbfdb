//! Missions end to end on the simulator, through the supervisor, on tokio's paused clock (as fast
//! as the machine allows, deterministic timing): error bounds of the paper's experiment, the
//! failure drill, and a clean start → stop → start.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use std::time::Duration;

use fleetloc::actors::graph::FaultInjection;
use fleetloc::actors::mission::MissionRequest;
use fleetloc::actors::supervisor::run_mission;
use fleetloc::actors::supervisor::{MissionState, Supervisor, SupervisorMsg};
use fleetloc::config::{Config, Escalation, SupervisionConfig};
use fleetloc::drivers::provider::DriverKind;
use fleetloc::report::Report;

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
        // 0.9–4.3 mm; AR RMSE of the leader 4.0 (40 s) and 4.6 mm (30 s, laser panicking), of the
        // members 10.5–13.9 mm. (The paper's targets are 10/20/40 mm.)
        let init = robot.init_error_m.expect("initialized");
        assert!(init < 0.009, "{}: initialization error {:.1} mm ≥ 9 mm", robot.id, init * 1e3);
        let target = if robot.role == "leader" { 0.010 } else { 0.028 };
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
    let r =
        run_mission(MissionRequest { config: paper(40.0), time_factor: 1.0, faults: vec![] }).await.unwrap();
    check_paper_targets(&r);
    // The AR course is closer than dead reckoning (BR) already after 40 s (the 1/5 target is for
    // the 120 s runs of the evaluation, when dead reckoning has drifted further).
    for robot in &r.robots {
        let (ar, br) = (robot.ar.as_ref().unwrap().rmse_m, robot.br.as_ref().unwrap().rmse_m);
        assert!(ar * 2.0 < br, "{}: AR {ar:.3} vs BR {br:.3}", robot.id);
    }
}

#[tokio::test(start_paused = true)]
async fn a_laser_that_panics_every_five_seconds_is_restarted_and_the_mission_holds() {
    let faults = vec![FaultInjection { robot: "leader".into(), kind: DriverKind::Laser, panic_every_s: 5.0 }];
    let r = run_mission(MissionRequest { config: paper(30.0), time_factor: 1.0, faults }).await.unwrap();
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
    MissionRequest { config, time_factor: 1.0, faults }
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
            let mut r =
                run_mission(MissionRequest { config, time_factor: 1.0, faults: vec![] }).await.unwrap();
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
    let request = MissionRequest { config: paper(60.0), time_factor: 1.0, faults: vec![] };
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
    let r = run_mission(MissionRequest { config: c, time_factor: 1.0, faults: vec![] }).await.unwrap();
    let errors: Vec<(String, f64)> = r
        .robots
        .iter()
        .filter(|r| r.role == "member")
        .map(|r| (r.id.clone(), r.clock_offset_error_ms.expect("a clock estimate")))
        .collect();
    assert!(errors.iter().all(|(_, e)| *e < 1.0), "clock offset errors (ms): {errors:?}");
}

#[tokio::test(start_paused = true)]
async fn blockage_case_2_keeps_the_hidden_member_bounded() {
    // §IV.C, Fig. 12: r3 drives behind r2 on the straights. With the relay (case 2) the leader also
    // sends r3 ranges through r2's sonar; without it (case 1) r3 has only what the leader still sees
    // of it past r2's edges.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/blockage.toml");
    let mut with_relay = Config::load(&path).unwrap();
    with_relay.scenario.duration_s = 90.0;
    let mut without = with_relay.clone();
    without.mission.relay_after_s = 1e6;
    let r1 =
        run_mission(MissionRequest { config: with_relay, time_factor: 1.0, faults: vec![] }).await.unwrap();
    let r0 = run_mission(MissionRequest { config: without, time_factor: 1.0, faults: vec![] }).await.unwrap();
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
    assert!(a.blocked_s > 10.0, "r3 hidden {} s", a.blocked_s);
    assert!(r1.relayed_ranges > 20, "{} relayed ranges", r1.relayed_ranges);
    assert_eq!(r0.relayed_ranges, 0);
    // Measured 31.9 mm.
    assert!(a_ar < 0.06, "r3 AR RMSE {a_ar:.3} m with the relay");
    assert!(a_ar * 5.0 < a_br, "AR {a_ar:.3} vs BR {a_br:.3}");
    assert!(a_ar < 1.2 * b_ar, "the relay must not hurt: {a_ar:.3} m vs {b_ar:.3} m");
}
