//! The ARCOS driver against the in-process emulator over loopback TCP: handshake, driving,
//! sonar, counter wrap-around, garbage, a dropped connection and its reconnection, a stale robot,
//! and the clean close.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::wait_until;

use std::sync::Arc;
use std::time::Duration;

use std::sync::atomic::{AtomicUsize, Ordering};

use fleetloc::actors::sensor::{supervised, SensorSpec};
use fleetloc::actors::supervisor::{DriverSpec, Supervisor, SupervisorMsg};
use fleetloc::actors::telemetry::HubMsg;
use fleetloc::actors::telemetry::SourceId;
use fleetloc::actors::Timebase;
use fleetloc::config::{Escalation, SupervisionConfig};
use fleetloc::drivers::arcos::client::{cmd, ArcosConfig, ArcosRobot, Link};
use fleetloc::drivers::arcos::emulator::{Emulator, EmulatorOptions};
use fleetloc::drivers::arcos::sip::PlatformParams;
use fleetloc::drivers::clock::{Clock, ScaledClock};
use fleetloc::drivers::provider::{DriverFactory, DriverKind};
use fleetloc::drivers::{DriverError, Source};
use fleetloc::drivers::{OdometerSample, SonarReading};

fn clock() -> Arc<dyn Clock> {
    Arc::new(ScaledClock::new(1.0))
}

async fn emulator(options: EmulatorOptions) -> Emulator {
    Emulator::start(options).await.unwrap()
}

/// Waits until the link has received `n` more SIPs.
async fn sips(link: &Link, n: u64) {
    let start = link.shared.lock().unwrap().state.sips;
    for _ in 0..300 {
        if link.shared.lock().unwrap().state.sips >= start + n {
            return;
        }
        assert!(link.failed().is_none(), "{:?}", link.failed());
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("no SIPs: {:?}", link.failed());
}

/// The arcos-example scenario on `emu` (its ARCOS member reached there), `duration_s` long.
fn example_on(emu: &Emulator, duration_s: f64) -> fleetloc::config::Config {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/arcos-example.toml")).unwrap();
    let text = text.replace("tcp://127.0.0.1:8101", &emu.address());
    let mut config = fleetloc::config::Config::from_toml_str(&text, "arcos-example").unwrap();
    config.scenario.duration_s = duration_s;
    config
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connects_drives_a_square_and_follows_the_robot_within_a_millimetre() {
    let emu = emulator(EmulatorOptions::amigo()).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::amigo()), clock());
    let mut odo = robot.odometer();
    let link = odo.link().clone();
    sips(&link, 2).await;
    let identity = link.shared.lock().unwrap().identity.clone().unwrap();
    assert_eq!(
        (identity.name.as_str(), identity.class.as_str(), identity.subclass.as_str()),
        ("emulator", "Pioneer", "amigo")
    );
    let setup: Vec<u8> = emu.state().commands.iter().map(|c| c.0).collect();
    assert_eq!(&setup[..7], &[0, 1, 2, cmd::OPEN, cmd::CONFIG, cmd::ENABLE, cmd::SONAR], "{setup:?}");
    // A square: 0.5 m sides at 500 mm/s, 90° turns at 180°/s.
    for _ in 0..4 {
        link.drive(500, 0);
        tokio::time::sleep(Duration::from_millis(1000)).await;
        link.drive(0, 180);
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    link.drive(0, 0);
    tokio::time::sleep(Duration::from_millis(300)).await;
    sips(&link, 2).await;
    let truth = emu.state();
    let seen = link.shared.lock().unwrap().state.clone();
    assert!(
        (seen.x_mm - truth.x_mm).abs() <= 1.0 && (seen.y_mm - truth.y_mm).abs() <= 1.0,
        "{seen:?} vs {truth:?}"
    );
    let dth = (seen.heading_rad - truth.th_rad).sin().abs().asin().to_degrees();
    assert!(dth <= 0.1, "heading off by {dth}°");
    // (A square closes: the end is near the start; that it moved shows in the wheel speeds below.)
    // The odometer delivered wheel velocities: forward (equal wheels) and turning (opposite).
    let samples = odo.poll().unwrap();
    assert!(samples.len() > 40, "{} samples", samples.len());
    assert!(samples.iter().any(|s| (s.left_mps - 0.5).abs() < 0.01 && (s.right_mps - 0.5).abs() < 0.01));
    assert!(samples.iter().any(|s| s.left_mps < -0.3 && s.right_mps > 0.3));
    assert!(seen.motors_on && !seen.estop);
    // Sonar: all eight of the AmigoBot's, at the emulator's 1.2 m.
    let mut sonar = robot.sonar();
    let rings = sonar.poll().unwrap();
    assert!(!rings.is_empty());
    assert_eq!(rings[0].readings, vec![SonarReading::Echo(1.2); 8]);
    // VEL2: wheel speeds in units of 20 mm/s. The samples are the counters' motion over the
    // arrival intervals (which jitter): over a second they average the wheel speeds.
    link.drive_wheels(200.0, 400.0, 20.0);
    tokio::time::sleep(Duration::from_millis(300)).await;
    odo.poll().unwrap();
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let s = odo.poll().unwrap();
    let mean = |f: fn(&OdometerSample) -> f64| s.iter().map(f).sum::<f64>() / s.len() as f64;
    let (l, r) = (mean(|s| s.left_mps), mean(|s| s.right_mps));
    assert!(s.len() >= 8 && (l - 0.2).abs() < 0.01 && (r - 0.4).abs() < 0.01, "{l} {r} over {}", s.len());
    // Closing: ENABLE 0 then CLOSE reach the robot.
    link.close().await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let tail: Vec<(u8, Option<i32>)> = emu.state().commands.iter().rev().take(2).cloned().collect();
    assert_eq!(tail, [(cmd::CLOSE, None), (cmd::ENABLE, Some(0))]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn position_counters_wrap_without_a_jump() {
    // 40 counts before the 15-bit wrap of x.
    let p = PlatformParams::amigo();
    let start_x = (0x7FFF - 40) as f64 * p.dist_conv_mm;
    let emu = emulator(EmulatorOptions { start: (start_x, 0.0, 0.0), ..EmulatorOptions::amigo() }).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), p), clock());
    let link = robot.link();
    sips(&link, 2).await;
    let x0 = emu.state().x_mm;
    link.drive(300, 0);
    tokio::time::sleep(Duration::from_millis(600)).await;
    link.drive(0, 0);
    tokio::time::sleep(Duration::from_millis(300)).await;
    sips(&link, 2).await;
    let moved = emu.state().x_mm - x0;
    let seen = link.shared.lock().unwrap().state.x_mm;
    assert!(moved > 100.0, "crossed the wrap: {moved} mm");
    assert!((seen - moved).abs() <= 1.0, "odometry {seen} mm, truth {moved} mm");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_is_skipped_a_dropped_connection_fails_the_driver_and_a_new_one_reconnects() {
    let emu = emulator(EmulatorOptions::amigo()).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::amigo()), clock());
    let mut odo = robot.odometer();
    sips(odo.link(), 2).await;
    emu.send_garbage();
    sips(odo.link(), 3).await;
    let stats = odo.link().shared.lock().unwrap().decode;
    assert!(stats.skipped_bytes > 0, "{stats:?}");
    assert!(odo.poll().is_ok(), "garbage does not fail the driver");
    emu.drop_connections();
    let mut failed = None;
    for _ in 0..100 {
        if let Err(e) = odo.poll() {
            failed = Some(e);
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(matches!(failed, Some(DriverError::Disconnected(_))), "{failed:?}");
    // What the supervisor does: a new driver from the factory, on a new connection.
    let mut again = robot.odometer();
    sips(again.link(), 2).await;
    assert!(!again.poll().unwrap().is_empty());
    assert_eq!(emu.state().connections, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_stops_sending_is_stale_and_a_missing_one_fails_to_connect() {
    let emu =
        emulator(EmulatorOptions { sip_period: Duration::from_secs(30), ..EmulatorOptions::amigo() }).await;
    let config = ArcosConfig {
        stale_after: Duration::from_millis(300),
        ..ArcosConfig::new(emu.address(), PlatformParams::amigo())
    };
    let robot = ArcosRobot::new(config, clock());
    let mut odo = robot.odometer();
    tokio::time::sleep(Duration::from_millis(700)).await;
    assert!(matches!(odo.poll(), Err(DriverError::Timeout(_))), "{:?}", odo.link().failed());
    // Nobody listening.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let robot = ArcosRobot::new(
        ArcosConfig::new(format!("tcp://127.0.0.1:{port}"), PlatformParams::amigo()),
        clock(),
    );
    let mut odo = robot.odometer();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let e = odo.poll().unwrap_err();
    assert!(matches!(e, DriverError::Disconnected(_)), "{e}");
    let bad = ArcosRobot::new(ArcosConfig::new("udp://127.0.0.1:8101", PlatformParams::amigo()), clock());
    let mut odo = bad.odometer();
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(odo.poll().unwrap_err().to_string().contains("tcp://host:port"));
    let missing =
        ArcosRobot::new(ArcosConfig::new("serial:///dev/no-such-tty", PlatformParams::amigo()), clock());
    let mut odo = missing.odometer();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let e = odo.poll().unwrap_err();
    assert!(matches!(e, DriverError::Disconnected(_)) && e.to_string().contains("/dev/no-such-tty"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_supervisor_restarts_the_driver_of_a_dropped_connection_and_samples_continue() {
    let emu = emulator(EmulatorOptions::amigo()).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::amigo()), clock());
    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let tb = Timebase { clock: clock(), factor: 1.0 };
    let delivered = Arc::new(AtomicUsize::new(0));
    let r = robot.clone();
    let make: DriverFactory<OdometerSample> =
        Arc::new(move || Ok(Box::new(r.odometer()) as Box<dyn Source<_>>));
    let d = delivered.clone();
    let sensor = SensorSpec {
        name: SourceId::driver("amigo-1", DriverKind::Odometer),
        actor_name: None,
        poll_every_ns: 20_000_000,
        stale_after_ns: 1_000_000_000,
        timebase: tb.clone(),
        sink: Arc::new(move |v: Vec<OdometerSample>| {
            d.fetch_add(v.len(), Ordering::SeqCst);
        }),
        blocking: false,
        hub: hub.clone(),
    };
    let spawn = supervised(sensor, make);
    let policy = SupervisionConfig {
        initial_backoff_ms: 100.0,
        max_backoff_ms: 1000.0,
        max_restarts: 5,
        window_s: 60.0,
        on_exhausted: Escalation::ContinueDegraded,
        stale_periods: 10.0,
        min_stale_ms: 1000.0,
    };
    let spec = DriverSpec {
        mission: 0,
        name: SourceId::driver("amigo-1", DriverKind::Odometer),
        spawn,
        policy,
        timebase: tb,
    };
    ractor::call!(sup, SupervisorMsg::SpawnDriver, spec).unwrap().unwrap();
    tokio::time::sleep(Duration::from_millis(600)).await;
    let before = delivered.load(Ordering::SeqCst);
    assert!(before >= 3, "{before} samples before the drop");
    emu.drop_connections();
    let mut restarts = 0;
    for _ in 0..100 {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        restarts = snap.health.get("amigo-1/odometer").map_or(0, |h| h.restarts);
        if restarts >= 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(restarts, 1, "one restart for one dropped connection");
    let at_restart = delivered.load(Ordering::SeqCst);
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert!(delivered.load(Ordering::SeqCst) >= at_restart + 3, "samples flow again after the restart");
    assert_eq!(emu.state().connections, 2);
    sup.stop(None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mission_with_a_member_on_arcos_drives_it_and_localizes_it() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/arcos-example.toml")).unwrap();
    let probe = fleetloc::config::Config::from_toml_str(&text, "arcos-example").unwrap();
    let member = probe.robots.iter().find(|r| r.arcos.is_some()).unwrap().clone();
    // The emulated AmigoBot has the configured geometry, and starts its odometry at zero.
    let emu = emulator(EmulatorOptions {
        wheel_base_mm: member.beta * member.wheel_base_m * 1e3,
        ..EmulatorOptions::amigo()
    })
    .await;
    let text = text.replace("tcp://127.0.0.1:8101", &emu.address());
    let mut config = fleetloc::config::Config::from_toml_str(&text, "arcos-example").unwrap();
    config.scenario.duration_s = 8.0;
    let request = fleetloc::actors::mission::MissionRequest { config, time_factor: 1.0, faults: Vec::new() };
    let report = fleetloc::actors::supervisor::run_mission(request).await.unwrap();
    println!("{}", fleetloc::cli::summarize(&report));
    let r = report.robots.iter().find(|r| r.id == member.id).unwrap();
    // It was driven along its course (8 s at 0.4 m/s) and localized by the leader's observations.
    let commands = emu.state().commands;
    assert!(commands.iter().any(|c| c.0 == cmd::VEL && c.1.is_some_and(|v| v > 200)), "driven with VEL");
    assert!(r.path_length_m > 2.0, "{} m driven", r.path_length_m);
    assert!(r.observations.fused > 10, "{:?}", r.observations);
    let ar = r.ar.as_ref().expect("the member was localized");
    assert!(ar.rmse_m < 0.05, "AR RMSE {} m", ar.rmse_m);
    assert!(!report.health.restarts.contains_key(&format!("{}/odometer", member.id)), "{:?}", report.health);
    // The mission's end closed the connection politely.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let last: Vec<u8> = emu.state().commands.iter().rev().take(2).map(|c| c.0).collect();
    assert_eq!(
        last,
        [cmd::CLOSE, cmd::ENABLE],
        "{:?}",
        &emu.state().commands[emu.state().commands.len().saturating_sub(5)..]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_on_a_serial_line_connects_and_reports() {
    use tokio_serial::SerialPort;
    let emu = emulator(EmulatorOptions::amigo()).await;
    // A pseudo-terminal pair stands for the cable: the emulator on one end, the driver opens the other.
    let (robot_end, host_end) = tokio_serial::SerialStream::pair().unwrap();
    let path = host_end.name().unwrap();
    drop(host_end);
    emu.serve_on(robot_end);
    let robot = ArcosRobot::new(
        ArcosConfig::new(format!("serial://{path}?baud=38400"), PlatformParams::amigo()),
        clock(),
    );
    let mut odo = robot.odometer();
    sips(odo.link(), 3).await;
    assert_eq!(odo.link().shared.lock().unwrap().identity.as_ref().unwrap().subclass, "amigo");
    assert!(!odo.poll().unwrap().is_empty());
    odo.link().close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stall_an_emergency_stop_a_low_battery_and_a_dropped_connection_in_a_mission() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/arcos-example.toml")).unwrap();
    let emu = emulator(EmulatorOptions::amigo()).await;
    let text = text.replace("tcp://127.0.0.1:8101", &emu.address());
    let mut config = fleetloc::config::Config::from_toml_str(&text, "arcos-example").unwrap();
    config.scenario.duration_s = 30.0;
    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let request = fleetloc::actors::mission::MissionRequest { config, time_factor: 1.0, faults: Vec::new() };
    let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request)).unwrap().unwrap();
    let arcos_health = async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        snap.health.get("amigo-1/arcos").map(|h| h.last_message.clone())
    };
    tokio::time::sleep(Duration::from_millis(1500)).await;
    emu.set_conditions(true, true, 105);
    let mut seen = None;
    for _ in 0..40 {
        seen = arcos_health().await;
        if seen.as_deref().is_some_and(|m| m.contains("emergency stop")) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(seen.as_deref(), Some("stalled, emergency stop, battery low (10.5 V)"));
    emu.set_conditions(false, false, 0);
    for _ in 0..40 {
        seen = arcos_health().await;
        if seen.as_deref() == Some("ok") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(seen.as_deref(), Some("ok"));
    // The connection drops mid-mission: the supervisor restarts the member's drivers, they
    // reconnect, and the mission goes on to its report.
    emu.drop_connections();
    let mut restarts = 0;
    for _ in 0..60 {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        restarts = snap.health.get("amigo-1/odometer").map_or(0, |h| h.restarts);
        if restarts >= 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(restarts >= 1, "the odometer driver was restarted");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(emu.state().connections >= 2, "reconnected");
    // Into the run, and a little of it.
    for _ in 0..100 {
        let r = ractor::call!(sup, SupervisorMsg::Mission, id).unwrap().unwrap();
        if r.state == fleetloc::actors::supervisor::MissionState::Running {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(2000)).await;
    ractor::call!(sup, SupervisorMsg::StopMission, id).unwrap().unwrap();
    let mut record = None;
    for _ in 0..100 {
        record = ractor::call!(sup, SupervisorMsg::Mission, id).unwrap();
        if record.as_ref().is_some_and(|r| r.state.is_finished()) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let record = record.unwrap();
    assert_eq!(record.state, fleetloc::actors::supervisor::MissionState::Done, "{:?}", record.error);
    let report = record.report.unwrap();
    let member = report.robots.iter().find(|r| r.id == "amigo-1").unwrap();
    assert!(report.health.restarts.get("amigo-1/odometer").is_some_and(|n| *n >= 1), "{:?}", report.health);
    assert!(member.localized && member.ar.as_ref().is_some_and(|a| a.samples > 0), "{member:?}");
    sup.stop(None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dead_reckoning_from_the_odometer_samples_follows_the_robots_own_counters() {
    // The samples are the counters' motion between SIPs: integrated on the arc model with the
    // same base they land where the robot's odometry is, whatever the arrival jitter.
    let emu = emulator(EmulatorOptions { wheel_base_mm: 280.0, ..EmulatorOptions::amigo() }).await;
    let config =
        ArcosConfig { effective_base_m: 0.28, ..ArcosConfig::new(emu.address(), PlatformParams::amigo()) };
    let robot = ArcosRobot::new(config, clock());
    let mut odo = robot.odometer();
    let link = odo.link().clone();
    sips(&link, 3).await;
    for (vel, rvel, ms) in [(300, 30, 1500), (-200, -45, 1000), (0, 90, 700), (400, 0, 800)] {
        link.drive(vel, rvel);
        tokio::time::sleep(Duration::from_millis(ms)).await;
    }
    link.drive(0, 0);
    tokio::time::sleep(Duration::from_millis(400)).await;
    sips(&link, 2).await;
    let samples = odo.poll().unwrap();
    let mut pose = nalgebra::Vector3::zeros();
    for w in samples.windows(2) {
        let dt = (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9;
        let (l, r) = (w[1].left_mps, w[1].right_mps);
        let input = fleetloc::model::motion::ArcInput {
            distance_m: 0.5 * (l + r) * dt,
            turn_rad: (r - l) / 0.28 * dt,
        };
        pose = fleetloc::model::motion::arc_step(&pose, &input);
    }
    let truth = emu.state();
    let (dx, dy) = (pose.x * 1e3 - truth.x_mm, pose.y * 1e3 - truth.y_mm);
    let dth = fleetloc::model::angle::wrap_angle(pose.z - truth.th_rad).to_degrees();
    println!(
        "dead reckoning off the robot's odometry by {:.2} mm, {dth:.3}° after {} samples",
        dx.hypot(dy),
        samples.len()
    );
    assert!(
        dx.hypot(dy) < 3.0 && dth.abs() < 0.3,
        "off by ({dx:.1}, {dy:.1}) mm, {dth:.2}° after {} samples",
        samples.len()
    );
    assert!(truth.x_mm.hypot(truth.y_mm) > 300.0, "it drove: {truth:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_connection_counts_its_own_sips_and_a_robot_of_another_platform_is_refused() {
    let emu = emulator(EmulatorOptions::amigo()).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::amigo()), clock());
    let first = robot.link();
    sips(&first, 5).await;
    first.drive(300, 0);
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(first.shared.lock().unwrap().state.connection, 1);
    // A power cycle: the connection drops, and the counters start again from zero.
    emu.restart();
    assert!(wait_until(Duration::from_secs(3), || first.failed().is_some()).await);
    // Nothing but a driver opens a new connection.
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(Arc::ptr_eq(&robot.current().unwrap(), &first));
    assert_eq!(emu.state().connections, 1);
    let second = robot.link();
    sips(&second, 2).await;
    let s = second.shared.lock().unwrap().state.clone();
    assert_eq!(s.connection, 2);
    assert!(s.sips <= 4, "a new connection counts from 1: {}", s.sips);
    assert!(s.x_mm.abs() < 1.0 && s.heading_rad.abs() < 1e-3, "fresh counters: {s:?}");
    assert!(emu.state().x_mm > 100.0, "the robot did move before the restart");
    // The robot says it is an AmigoBot; the scenario says Pioneer 3-AT.
    let p3 = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::p3at()), clock());
    let link = p3.link();
    assert!(wait_until(Duration::from_secs(3), || link.failed().is_some()).await);
    let e = link.failed().unwrap();
    assert_eq!(
        e,
        fleetloc::drivers::arcos::client::ArcosError::WrongPlatform {
            address: emu.address(),
            configured: "p3at".into(),
            reported: "amigo".into()
        }
    );
    assert!(e.to_string().contains("set its `arcos.platform`"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupt_packets_are_reported_and_unfired_sonars_are_not_read_as_no_echo() {
    // A ring that fires two sonars per SIP, in order, like a real one.
    let emu = emulator(EmulatorOptions { sonars_per_sip: Some(2), ..EmulatorOptions::amigo() }).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::amigo()), clock());
    let mut odo = robot.odometer();
    let mut sonar = robot.sonar();
    sips(odo.link(), 3).await;
    assert!(odo.notices().is_empty());
    emu.corrupt_sips(3);
    let link = odo.link().clone();
    assert!(
        wait_until(Duration::from_secs(3), || link.shared.lock().unwrap().decode.bad_checksums >= 3).await
    );
    assert_eq!(
        odo.notices(),
        ["3 corrupt ARCOS packet(s) dropped (3 bad checksums, 0 bad lengths on this connection)"]
    );
    assert!(odo.notices().is_empty(), "each drop is reported once");
    assert!(odo.poll().is_ok(), "a corrupt packet does not fail the driver");
    sips(&link, 4).await;
    let rings = sonar.poll().unwrap();
    assert!(rings.len() >= 4);
    let fired = |s: &fleetloc::drivers::SonarSample| -> Vec<usize> {
        s.readings.iter().enumerate().filter(|(_, r)| **r != SonarReading::NotRead).map(|(i, _)| i).collect()
    };
    for s in &rings {
        assert_eq!(fired(s).len(), 2, "{s:?}");
        assert!(s.readings.iter().all(|r| matches!(r, SonarReading::NotRead | SonarReading::Echo(_))));
    }
    // Consecutive SIPs fire the next pair.
    let (a, b) = (fired(&rings[0]), fired(&rings[1]));
    assert_eq!((a[0] + 2) % 8, b[0], "{a:?} then {b:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mission_whose_robot_cannot_be_reached_or_is_another_platform_fails_and_says_why() {
    // Nobody listening at the member's address.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let emu = emulator(EmulatorOptions::amigo()).await;
    let mut config = example_on(&emu, 5.0);
    for r in &mut config.robots {
        if let Some(a) = &mut r.arcos {
            a.address = format!("tcp://127.0.0.1:{port}");
        }
    }
    let request = fleetloc::actors::mission::MissionRequest { config, time_factor: 1.0, faults: Vec::new() };
    let e = fleetloc::actors::supervisor::run_mission(request).await.unwrap_err().to_string();
    assert!(
        e.contains("amigo-1") && e.contains(&format!("127.0.0.1:{port}")) && e.contains("did not connect"),
        "{e}"
    );
    // An emulated Pioneer where the scenario has an AmigoBot.
    let pioneer = emulator(EmulatorOptions {
        subclass: "p3at".into(),
        platform: PlatformParams::p3at(),
        ..EmulatorOptions::amigo()
    })
    .await;
    let request = fleetloc::actors::mission::MissionRequest {
        config: example_on(&pioneer, 5.0),
        time_factor: 1.0,
        faults: Vec::new(),
    };
    let e = fleetloc::actors::supervisor::run_mission(request).await.unwrap_err().to_string();
    assert!(e.contains("amigo-1") && e.contains("\"p3at\"") && e.contains("arcos.platform"), "{e}");
    assert_eq!(emu.state().connections, 0);
}

/// One look at the member during a mission: when, where the world has it at its estimate's stamp,
/// the estimate, its σ, what the pilot last said, and the stamp.
struct Look {
    at: tokio::time::Instant,
    world: [f64; 3],
    estimate: [f64; 3],
    sigma: f64,
    said: String,
    stamp_ns: i64,
    /// The emulated robot's true position then (its own frame, m).
    emulated: [f64; 2],
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_out_of_reach_is_stopped_held_in_place_and_localized_again_after_it_returns() {
    // One after the other, not as two tests: two real-time missions side by side in one process
    // starve each other on a 2-core machine (the worst error after the reconnection went from
    // 24–32 mm to 59 mm once in CI).
    // On odometry. Measured 7–8 mm: what the robot drove between its last SIP and the power cycle
    // (up to one SIP period: 40 mm at 0.4 m/s) is seen by nobody but a simulator's truth.
    outage_mission(false, 0.05).await;
    // On SIMSTAT the world follows the simulator's truth, not the robot's odometry: measured
    // 0.0 mm from the emulated robot after its power cycle reset the odometry (SIMSTAT is in mm).
    outage_mission(true, 0.005).await;
}

/// A mission with amigo-1 on the emulator (its truth from SIMSTAT if `simstat`), power-cycled and
/// out of reach for 3 s mid-run; the world mirror must be within `mirror_bound_m` of the emulated
/// robot after the reconnection.
async fn outage_mission(simstat: bool, mirror_bound_m: f64) {
    let probe = example_on(&emulator(EmulatorOptions::amigo()).await, 1.0);
    let member = probe.robots.iter().find(|r| r.arcos.is_some()).unwrap().clone();
    let emu = emulator(EmulatorOptions {
        wheel_base_mm: member.beta * member.wheel_base_m * 1e3,
        ..EmulatorOptions::amigo()
    })
    .await;
    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let request = fleetloc::actors::mission::MissionRequest {
        config: {
            let mut c = example_on(&emu, 26.0);
            c.robots.iter_mut().filter_map(|r| r.arcos.as_mut()).for_each(|a| a.simstat = simstat);
            c
        },
        time_factor: 1.0,
        faults: Vec::new(),
    };
    let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request)).unwrap().unwrap();
    // (when, world pose as mirrored at the estimate's stamp, estimate, σ, pilot's last word, stamp)
    let mut log: Vec<Look> = Vec::new();
    let start = tokio::time::Instant::now();
    let mut outage_at = None;
    let mut back_at = None;
    while start.elapsed() < Duration::from_secs(40) {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        if let Some(p) = snap.poses.get(&member.id) {
            let said = snap
                .health
                .get(&format!("{}/pilot", member.id))
                .map(|h| h.last_message.clone())
                .unwrap_or_default();
            let sigma = (p.cov[0].max(p.cov[4])).sqrt();
            log.push(Look {
                at: tokio::time::Instant::now(),
                world: p.truth.unwrap(),
                estimate: [p.x_m, p.y_m, p.heading_rad],
                sigma,
                said,
                stamp_ns: p.stamp_ns,
                emulated: {
                    let e = emu.state();
                    [e.x_mm * 1e-3, e.y_mm * 1e-3]
                },
            });
        }
        // 10 s in (6 s into the run): a power cycle and 3 s out of reach.
        if outage_at.is_none() && start.elapsed() > Duration::from_secs(10) {
            emu.restart();
            emu.outage(Duration::from_secs(3));
            outage_at = Some(tokio::time::Instant::now());
        }
        if back_at.is_none() && outage_at.is_some() && emu.state().connections >= 2 {
            back_at = Some(tokio::time::Instant::now());
        }
        let done =
            ractor::call!(sup, SupervisorMsg::Mission, id).unwrap().is_some_and(|r| r.state.is_finished());
        if done {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (outage_at, back_at) = (outage_at.unwrap(), back_at.expect("reconnected"));
    // The emulated robot's position in the world frame: its frame starts where the mirror had
    // it before the run, with the heading it had there.
    let start_pose = log[0].world;
    let emulated_in_world = |l: &Look| {
        let (c, sn) = (start_pose[2].cos(), start_pose[2].sin());
        let [dx, dy] = l.emulated;
        [start_pose[0] + c * dx - sn * dy, start_pose[1] + sn * dx + c * dy]
    };
    for l in &log {
        let em = emulated_in_world(l);
        println!(
            "{:6.1} s  truth ({:6.3}, {:6.3})  emulated ({:6.3}, {:6.3})  error {:6.3} m  σ {:6.3}  stamp {:6.2} s  {}",
            (l.at - start).as_secs_f64(),
            l.world[0],
            l.world[1],
            em[0],
            em[1],
            (l.estimate[0] - l.world[0]).hypot(l.estimate[1] - l.world[1]),
            l.sigma,
            l.stamp_ns as f64 * 1e-9,
            l.said
        );
    }
    println!(
        "outage at {:.1} s, back at {:.1} s",
        (outage_at - start).as_secs_f64(),
        (back_at - start).as_secs_f64()
    );
    let record = ractor::call!(sup, SupervisorMsg::Mission, id).unwrap().unwrap();
    assert_eq!(record.state, fleetloc::actors::supervisor::MissionState::Done, "{:?}", record.error);
    println!("{:?}", record.report.as_ref().unwrap().robots.iter().find(|r| r.id == member.id));
    let s = emu.state();
    // Reconnections were paced by the supervisor's backoff, not attempted every pilot step.
    println!("{} connection attempts while out of reach", s.refused);
    assert!(s.refused <= 8, "{} connection attempts while out of reach", s.refused);
    let during: Vec<_> =
        log.iter().filter(|l| l.at > outage_at + Duration::from_millis(800) && l.at < back_at).collect();
    assert!(
        !during.is_empty() && during.iter().all(|l| l.said.starts_with("stopped: ")),
        "{:?}",
        during.iter().map(|l| &l.said).collect::<Vec<_>>()
    );
    // Held where it was (it stood still: power cycled), and no jump when the new connection's
    // counters start from zero: around the outage, never faster than the robot's top speed
    // (0.75 m/s) between looks, give or take 5 cm of the mirror's carrying between SIPs (whose
    // arrival jitters on a loaded machine).
    let around =
        |l: &Look| l.at > outage_at - Duration::from_millis(500) && l.at < back_at + Duration::from_secs(3);
    let near: Vec<&Look> = log.iter().filter(|l| around(l)).collect();
    for w in near.windows(2) {
        let jump = (w[1].world[0] - w[0].world[0]).hypot(w[1].world[1] - w[0].world[1]);
        let reach = 0.75 * (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9 + 0.05;
        assert!(jump < reach, "the world pose jumped {jump:.3} m (> {reach:.3}) at {:?}", w[1].at - start);
    }
    // The world mirror against the emulator's truth, as the robot stood still after the
    // reconnection (power cycled: its new counters start from zero): the start pose is where
    // the mirror had it before the run, with the heading it had there.
    // The last look before it drove again (later stops, e.g. for σ, find it moving).
    let last_stopped = log
        .iter()
        .filter(|l| l.at > back_at)
        .take_while(|l| l.said.starts_with("stopped"))
        .last()
        .expect("stopped after the reconnection");
    let [ex, ey] = emulated_in_world(last_stopped);
    let off = (last_stopped.world[0] - ex).hypot(last_stopped.world[1] - ey);
    println!("world mirror vs emulated truth after the reconnection: {off:.3} m");
    assert!(off < mirror_bound_m, "the mirror is {off:.3} m off the robot after the reconnection");
    // Localized again, and driving, within 5 s of the reconnection (measured: 0.9–1.5 s).
    let resumed =
        log.iter().find(|l| l.at > back_at && l.said == "driving: localized").map(|l| l.at - back_at);
    println!("driving again {resumed:?} after the reconnection");
    assert!(resumed.is_some_and(|d| d < Duration::from_secs(5)), "resumed after {resumed:?}");
    // Settled: from 5 s to 12 s after the reconnection (later, near the end of the course, the
    // leader loses sight of the member for a while and the error grows with its σ: below).
    let error = |l: &Look| (l.estimate[0] - l.world[0]).hypot(l.estimate[1] - l.world[1]);
    let settled: Vec<f64> = log
        .iter()
        .filter(|l| l.at > back_at + Duration::from_secs(5) && l.at < back_at + Duration::from_secs(12))
        .map(error)
        .collect();
    let worst = settled.iter().cloned().fold(0.0, f64::max);
    let mut sorted = settled.clone();
    sorted.sort_by(f64::total_cmp);
    let p95 = sorted.get(sorted.len() * 95 / 100).copied().unwrap_or(f64::NAN);
    println!(
        "settled after the reconnect: position error 95th percentile {p95:.3} m, worst {worst:.3} m over {} samples",
        settled.len()
    );
    // Measured: 95th percentile 9–18 mm, worst 12–21 mm (five runs, four beside two busy processes).
    assert!(
        settled.len() > 20 && p95 < 0.03 && worst < 0.08,
        "95th percentile {p95:.3} m, worst {worst:.3} m"
    );
    // From its re-localization to the end, the estimate is never further off than it says: 3σ,
    // give or take the 5 cm by which the mirror lags a robot starting off from standstill.
    let relocalized = resumed.map_or(back_at, |d| back_at + d);
    for l in log.iter().filter(|l| l.at > relocalized) {
        let (e, bound) = (error(l), 3.0 * l.sigma + 0.05);
        assert!(e < bound, "{:.1} s: error {e:.3} m > 3σ + 5 cm ({bound:.3})", (l.at - start).as_secs_f64());
    }
    sup.stop(None);
}
