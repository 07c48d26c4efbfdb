//! The ARCOS driver against the in-process emulator over loopback TCP: handshake, driving,
//! sonar, counter wrap-around, garbage, a dropped connection and its reconnection, a stale robot,
//! and the clean close.
#![allow(clippy::unwrap_used, clippy::expect_used)]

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
use fleetloc::drivers::OdometerSample;
use fleetloc::drivers::{DriverError, Source};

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
    assert_eq!(rings[0].ranges_m, vec![Some(1.2); 8]);
    // VEL2: wheel speeds in units of 20 mm/s.
    link.drive_wheels(200.0, 400.0, 20.0);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let last = odo.poll().unwrap().pop().unwrap();
    assert!((last.left_mps - 0.2).abs() < 0.005 && (last.right_mps - 0.4).abs() < 0.005, "{last:?}");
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
    assert!(r.ar.rmse_m < 0.05, "AR RMSE {} m", r.ar.rmse_m);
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
    assert!(member.ar.samples > 0, "{member:?}");
    sup.stop(None);
}
