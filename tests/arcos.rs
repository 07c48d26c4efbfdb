//! The ARCOS driver against the in-process emulator over loopback TCP: handshake, driving,
//! sonar, counter wrap-around, garbage, a dropped connection and its reconnection, a stale robot,
//! and the clean close.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::outage::{watch_outage, Look, Watched};
use common::{until, PATIENCE};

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

/// [`until`] for a condition that asks an actor.
async fn until_async(what: &str, mut cond: impl AsyncFnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while !cond().await {
        assert!(tokio::time::Instant::now() < deadline, "not within {PATIENCE:?}: {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits until the link has received `n` more SIPs.
async fn sips(link: &Link, n: u64) {
    let start = link.shared.lock().unwrap().state.sips;
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while link.shared.lock().unwrap().state.sips < start + n {
        assert!(link.failed().is_none(), "{:?}", link.failed());
        assert!(tokio::time::Instant::now() < deadline, "not within {PATIENCE:?}: {n} more SIPs");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Polls `odo` until it fails, failing the test after [`PATIENCE`].
async fn failure(odo: &mut impl Source<OdometerSample>, what: &str) -> DriverError {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        if let Err(e) = odo.poll() {
            return e;
        }
        assert!(tokio::time::Instant::now() < deadline, "not within {PATIENCE:?}: {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Half a position count and half a heading count of `p` (mm, °): the emulator rounds the true
/// pose to whole counts, so a driver that reads them right is never further off than this.
fn half_counts(p: &PlatformParams) -> (f64, f64) {
    (0.5 * p.dist_conv_mm + 1e-9, 0.5 * p.angle_conv_rad.to_degrees() + 1e-9)
}

/// How far the link's odometry is from the emulated robot's: (x mm, y mm, heading °).
fn odometry_off(emu: &Emulator, link: &Link) -> (f64, f64, f64) {
    let truth = emu.state();
    let seen = link.shared.lock().unwrap().state.clone();
    let dth = fleetloc::model::angle::wrap_angle(seen.heading_rad - truth.th_rad).to_degrees();
    ((seen.x_mm - truth.x_mm).abs(), (seen.y_mm - truth.y_mm).abs(), dth.abs())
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
    // A square: 0.5 m sides at 500 mm/s, 90° turns at 180°/s (the sleeps are how long each
    // command is held, not waits for a result). At each corner the robot stops and the driver's
    // odometry must come to the emulated pose within half a count (the emulator rounds to whole
    // counts): 0.254 mm, 0.044°. Measured at the corners: up to 0.25 mm and 0.04° (rounding).
    let (half_mm, half_deg) = half_counts(&PlatformParams::amigo());
    let mut corners = Vec::new();
    for corner in 1..=4 {
        link.drive(500, 0);
        tokio::time::sleep(Duration::from_millis(1000)).await;
        link.drive(0, 180);
        tokio::time::sleep(Duration::from_millis(500)).await;
        link.drive(0, 0);
        until(&format!("the SIPs caught up with the robot stopped at corner {corner}"), || {
            let t = emu.state();
            let (dx, dy, dth) = odometry_off(&emu, &link);
            t.v_mm_s == 0.0 && t.w_rad_s == 0.0 && dx <= half_mm && dy <= half_mm && dth <= half_deg
        })
        .await;
        let t = emu.state();
        corners.push((t.x_mm, t.y_mm, t.th_rad.to_degrees()));
    }
    println!("corners (mm, mm, °): {corners:?}");
    // Independently of the counters: each side is about 500 mm (±10 % for how long a command is
    // held on a loaded machine), so the corners are where a square puts them.
    let (x1, y1, _) = corners[0];
    assert!((x1 - 500.0).abs() < 100.0 && y1.abs() < 100.0, "first corner {corners:?}");
    let seen = link.shared.lock().unwrap().state.clone();
    // The odometer delivered wheel velocities: forward (equal wheels) and turning (opposite),
    // one sample per read that brought SIPs after the connection's first (which only starts the
    // intervals): one per SIP, or fewer when a late read took several at once.
    let (sips_seen, samples): (u64, Vec<OdometerSample>) = {
        let mut s = link.shared.lock().unwrap();
        (s.state.sips, s.odometer.drain(..).collect())
    };
    assert!(sips_seen > 40, "{sips_seen} SIPs");
    assert!((samples.len() as u64) < sips_seen && samples.len() > 40, "{} samples", samples.len());
    assert!(samples.iter().any(|s| (s.left_mps - 0.5).abs() < 0.01 && (s.right_mps - 0.5).abs() < 0.01));
    // Turning at 180°/s on the AmigoBot's 280 mm base: ∓π·0.14 = ∓0.440 m/s.
    assert!(samples.iter().any(|s| (s.left_mps + 0.44).abs() < 0.01 && (s.right_mps - 0.44).abs() < 0.01));
    assert!(seen.motors_on && !seen.estop);
    // Sonar: all eight of the AmigoBot's, at the emulator's 1.2 m, in every SIP so far.
    let mut sonar = robot.sonar();
    let rings = sonar.poll().unwrap();
    assert!(rings.len() as u64 >= sips_seen, "{} rings for {sips_seen} SIPs", rings.len());
    assert!(rings.iter().all(|r| r.readings == vec![SonarReading::Echo(1.2); 8]), "{:?}", rings[0]);
    // VEL2: wheel speeds in units of 20 mm/s. The samples are the counters' motion over the
    // arrival intervals (which jitter): weighted by their intervals they give the wheels' travel
    // over the time, whatever the jitter.
    link.drive_wheels(200.0, 400.0, 20.0);
    until("the emulator took VEL2", || emu.state().wheels == Some((200.0, 400.0))).await;
    sips(&link, 2).await;
    let mut s = odo.poll().unwrap();
    s.drain(..s.len() - 1);
    until("ten samples at constant wheel speeds", || {
        s.extend(odo.poll().unwrap());
        s.len() > 10
    })
    .await;
    let span_s = (s[s.len() - 1].stamp_ns - s[0].stamp_ns) as f64 * 1e-9;
    let travel = |f: fn(&OdometerSample) -> f64| {
        s.windows(2).map(|w| f(&w[1]) * (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9).sum::<f64>()
    };
    let (l, r) = (travel(|s| s.left_mps) / span_s, travel(|s| s.right_mps) / span_s);
    println!("VEL2 200, 400 mm/s: wheels {:.2}, {:.2} mm/s over {} samples", l * 1e3, r * 1e3, s.len());
    // Measured 0.0–0.43 mm/s off over four runs beside two busy builds (1 ms of arrival jitter at
    // either end of the ~1.1 s span is 0.36 mm/s at 400 mm/s).
    assert!((l - 0.2).abs() < 0.001 && (r - 0.4).abs() < 0.001, "{l} {r} over {}", s.len());
    // Closing: ENABLE 0 then CLOSE reach the robot, and nothing after them.
    link.close().await;
    let tail = || -> Vec<(u8, Option<i32>)> { emu.state().commands.iter().rev().take(2).cloned().collect() };
    until("ENABLE 0 then CLOSE at the robot", || tail() == [(cmd::CLOSE, None), (cmd::ENABLE, Some(0))])
        .await;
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
    until("across the wrap (40 counts, 20 mm)", || emu.state().x_mm - x0 > 100.0).await;
    link.drive(0, 0);
    // Stopped, the odometry comes to the robot's motion within half a count (the emulator rounds
    // the pose to whole counts: 0.254 mm); a wrap read as a jump would be 2¹⁵ counts (16.7 m) off.
    let (half_mm, _) = half_counts(&PlatformParams::amigo());
    let off = || (link.shared.lock().unwrap().state.x_mm - (emu.state().x_mm - x0)).abs();
    until("the SIPs caught up with the robot stopped beyond the wrap", || {
        emu.state().v_mm_s == 0.0 && off() <= half_mm
    })
    .await;
    let moved = emu.state().x_mm - x0;
    assert!(moved > 100.0, "crossed the wrap: {moved} mm");
    println!("{moved:.2} mm across the wrap, odometry off by {:.3} mm", off());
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
    let sips_seen = odo.link().shared.lock().unwrap().state.sips;
    let samples = odo.poll().expect("garbage does not fail the driver");
    assert!(
        !samples.is_empty() && samples.len() as u64 <= sips_seen,
        "{} samples for {sips_seen} SIPs",
        samples.len()
    );
    emu.drop_connections();
    let failed = failure(&mut odo, "the driver fails on the dropped connection").await;
    assert!(matches!(failed, DriverError::Disconnected(_)), "{failed:?}");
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
    let t0 = tokio::time::Instant::now();
    let mut odo = robot.odometer();
    let e = failure(&mut odo, "the silent robot is stale").await;
    let after = t0.elapsed();
    assert!(matches!(e, DriverError::Timeout(_)), "{e}");
    // Not before its 300 ms of silence (a loaded machine can only make it later).
    assert!(after >= Duration::from_millis(300), "stale after {after:?}");
    // Nobody listening.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address = format!("tcp://127.0.0.1:{port}");
    let robot = ArcosRobot::new(ArcosConfig::new(address.clone(), PlatformParams::amigo()), clock());
    let e = failure(&mut robot.odometer(), "no connection to a port nobody listens on").await;
    assert!(matches!(e, DriverError::Disconnected(_)) && e.to_string().contains(&address), "{e}");
    let bad = ArcosRobot::new(ArcosConfig::new("udp://127.0.0.1:8101", PlatformParams::amigo()), clock());
    let e = failure(&mut bad.odometer(), "a udp:// address refused").await;
    assert!(matches!(e, DriverError::Disconnected(_)) && e.to_string().contains("tcp://host:port"), "{e}");
    let missing =
        ArcosRobot::new(ArcosConfig::new("serial:///dev/no-such-tty", PlatformParams::amigo()), clock());
    let e = failure(&mut missing.odometer(), "a missing serial device refused").await;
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
    until("three samples delivered before the drop", || delivered.load(Ordering::SeqCst) >= 3).await;
    emu.drop_connections();
    let restarts = async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        snap.health.get("amigo-1/odometer").map_or(0, |h| h.restarts)
    };
    until_async("the odometer driver restarted after the drop", async || restarts().await >= 1).await;
    let at_restart = delivered.load(Ordering::SeqCst);
    until("three samples more after the restart", || delivered.load(Ordering::SeqCst) >= at_restart + 3)
        .await;
    // On the wall clock a loaded machine can make a driver look silent and restart it again, so
    // the count of restarts is not asserted exact here (tests/actors.rs does, on the paused
    // clock). What overload cannot change: every restart came from this supervisor and opened
    // one new connection, the drop made at least one, and the samples flow on the latest.
    // (Connections read first: a restart in between can only raise `n`.)
    let connections = emu.state().connections;
    let n = restarts().await;
    assert!(
        n >= 1 && connections >= 2 && u64::from(connections) <= 1 + n,
        "{n} restarts, {connections} connections"
    );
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
    let request = fleetloc::actors::mission::MissionRequest::new(config, 1.0);
    let report = fleetloc::actors::supervisor::run_mission(request).await.unwrap();
    println!("{}", fleetloc::cli::summarize(&report));
    let r = report.robots.iter().find(|r| r.id == member.id).unwrap();
    // It was driven along its course (8 s at 0.4 m/s) and localized by the leader's observations.
    let commands = emu.state().commands;
    assert!(commands.iter().any(|c| c.0 == cmd::VEL && c.1.is_some_and(|v| v > 200)), "driven with VEL");
    assert!(r.path_length_m > 2.0, "{} m driven", r.path_length_m);
    assert!(r.observations.fused > 10, "{:?}", r.observations);
    let ar = r.ar.as_ref().expect("the member was localized");
    println!("AR RMSE {:.4} m over {} samples", ar.rmse_m, ar.samples);
    // Measured 13.6 and 13.8 mm over 21 samples (two runs beside the other missions and builds).
    assert!(ar.rmse_m < 0.03, "AR RMSE {} m", ar.rmse_m);
    // (Whether its drivers were restarted is not asserted: on the wall clock, a loaded machine can
    // make a driver look silent. tests/actors.rs counts restarts on the paused clock.)
    // The mission's end closed the connection politely, and nothing came after.
    let last = || -> Vec<u8> { emu.state().commands.iter().rev().take(2).map(|c| c.0).collect() };
    until("ENABLE then CLOSE at the end of the mission", || last() == [cmd::CLOSE, cmd::ENABLE]).await;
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
    let request = fleetloc::actors::mission::MissionRequest::new(config, 1.0);
    let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request)).unwrap().unwrap();
    let arcos_health = async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        snap.health.get("amigo-1/arcos").map(|h| h.last_message.clone())
    };
    // (The pilot reports the conditions when they change, so there is nothing to read before.)
    until_async("the pilot has the robot", async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        emu.state().connections >= 1 && snap.health.contains_key("amigo-1/pilot")
    })
    .await;
    emu.set_conditions(true, true, 105);
    until_async("the stall, emergency stop and low battery reported", async || {
        arcos_health().await.as_deref().is_some_and(|m| m.contains("emergency stop"))
    })
    .await;
    assert_eq!(arcos_health().await.as_deref(), Some("stalled, emergency stop, battery low (10.5 V)"));
    emu.set_conditions(false, false, 0);
    until_async("the robot's conditions back to ok", async || arcos_health().await.as_deref() == Some("ok"))
        .await;
    // The connection drops mid-mission: the supervisor restarts the member's drivers, they
    // reconnect, and the mission goes on to its report.
    emu.drop_connections();
    until_async("the odometer driver restarted", async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        snap.health.get("amigo-1/odometer").is_some_and(|h| h.restarts >= 1)
    })
    .await;
    until("reconnected", || emu.state().connections >= 2).await;
    // Into the run, and a little of it: the member localized again after the reconnection.
    let mission = async || ractor::call!(sup, SupervisorMsg::Mission, id).unwrap().unwrap();
    until_async("the mission running", async || {
        mission().await.state == fleetloc::actors::supervisor::MissionState::Running
    })
    .await;
    let mut localized_at_ns = None;
    until_async("the member localized after the reconnection", async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        let driving =
            snap.health.get("amigo-1/pilot").is_some_and(|h| h.last_message == "driving: localized");
        localized_at_ns = snap.poses.get("amigo-1").filter(|_| driving).map(|p| p.stamp_ns);
        localized_at_ns.is_some()
    })
    .await;
    // Two seconds of the mission's time on from there (however long that takes on this machine).
    let from_ns = localized_at_ns.unwrap();
    until_async("two seconds of the run after the re-localization", async || {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        snap.poses.get("amigo-1").is_some_and(|p| p.stamp_ns >= from_ns + 2_000_000_000)
    })
    .await;
    ractor::call!(sup, SupervisorMsg::StopMission, id).unwrap().unwrap();
    until_async("the stopped mission finished", async || mission().await.state.is_finished()).await;
    let record = mission().await;
    assert_eq!(record.state, fleetloc::actors::supervisor::MissionState::Done, "{:?}", record.error);
    let report = record.report.unwrap();
    let member = report.robots.iter().find(|r| r.id == "amigo-1").unwrap();
    assert!(report.health.restarts.get("amigo-1/odometer").is_some_and(|n| *n >= 1), "{:?}", report.health);
    println!("AR over {:?} samples", member.ar.as_ref().map(|a| a.samples));
    // Two seconds of the run after the re-localization: measured 5 samples.
    assert!(member.localized && member.ar.as_ref().is_some_and(|a| a.samples >= 3), "{member:?}");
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
    let (half_mm, half_deg) = half_counts(&PlatformParams::amigo());
    until("the SIPs caught up with the robot stopped", || {
        let t = emu.state();
        let (dx, dy, dth) = odometry_off(&emu, &link);
        t.v_mm_s == 0.0 && t.w_rad_s == 0.0 && dx <= half_mm && dy <= half_mm && dth <= half_deg
    })
    .await;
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
    let counters = link.shared.lock().unwrap().state.clone();
    let (cx, cy) = (pose.x * 1e3 - counters.x_mm, pose.y * 1e3 - counters.y_mm);
    let cth = fleetloc::model::angle::wrap_angle(pose.z - counters.heading_rad).to_degrees();
    println!(
        "dead reckoning off the robot by {:.3} mm, {dth:.4}°, off its counters by {:.2e} mm, {cth:.2e}° after {} samples",
        dx.hypot(dy),
        cx.hypot(cy),
        samples.len()
    );
    // The turns are the heading counts' differences: they add up to the counters' heading
    // exactly, so the heading is off the robot by the counters' rounding at most (half a count,
    // 0.044°). The distances are the chords' components along the mid heading: the counters'
    // rounding across the chord is dropped, which leaves the position a little off the counters
    // (measured 0.11–0.45 mm, five runs) and off the robot (0.14–0.43 mm).
    assert!(cth.abs() < 1e-9, "heading off the counters by {cth:e}°");
    assert!(dth.abs() <= half_deg, "heading off the robot by {dth:.4}°");
    assert!(
        cx.hypot(cy) < 1.0 && dx.hypot(dy) < 0.9,
        "off the counters by ({cx:.3}, {cy:.3}) mm, off the robot by ({dx:.3}, {dy:.3}) mm after {} samples",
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
    until("the robot drove 100 mm", || emu.state().x_mm > 100.0).await;
    sips(&first, 1).await;
    let first_sips = first.shared.lock().unwrap().state.sips;
    assert_eq!(first.shared.lock().unwrap().state.connection, 1);
    // A power cycle: the connection drops, and the counters start again from zero.
    emu.restart();
    until("the first connection failed on the power cycle", || first.failed().is_some()).await;
    // Nothing but a driver opens a new connection: nothing has, a while later (a loaded machine
    // can only make this check weaker, never fail it).
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(Arc::ptr_eq(&robot.current().unwrap(), &first));
    assert_eq!(emu.state().connections, 1);
    let opened = tokio::time::Instant::now();
    let second = robot.link();
    sips(&second, 2).await;
    let s = second.shared.lock().unwrap().state.clone();
    let since_s = opened.elapsed().as_secs_f64();
    assert_eq!(s.connection, 2);
    // A new connection counts from 1: no more SIPs than its emulator can have sent at 10 Hz since
    // (the first connection had counted to 6 or more).
    let most = (since_s * fleetloc::drivers::arcos::sip::SIP_RATE_HZ).ceil() as u64 + 1;
    assert!(s.sips >= 2 && s.sips <= most, "{} SIPs in {since_s:.2} s on the new connection", s.sips);
    assert!(first_sips >= 6, "{first_sips} SIPs on the first connection");
    // Fresh counters, and the robot stood still since the power cycle: exactly zero.
    assert_eq!((s.x_mm, s.y_mm, s.heading_rad), (0.0, 0.0, 0.0), "fresh counters: {s:?}");
    assert!(emu.state().x_mm > 100.0, "the robot did move before the restart");
    // The robot says it is an AmigoBot; the scenario says Pioneer 3-AT.
    let p3 = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::p3at()), clock());
    let link = p3.link();
    until("the Pioneer's connection refused", || link.failed().is_some()).await;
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
    until("three bad checksums", || link.shared.lock().unwrap().decode.bad_checksums >= 3).await;
    assert_eq!(
        odo.notices(),
        ["3 corrupt ARCOS packet(s) dropped (3 bad checksums, 0 bad lengths on this connection)"]
    );
    assert!(odo.notices().is_empty(), "each drop is reported once");
    let samples = odo.poll().expect("a corrupt packet does not fail the driver");
    assert!(!samples.is_empty(), "the good SIPs around the corrupt ones still make samples");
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
    let request = fleetloc::actors::mission::MissionRequest::new(config, 1.0);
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
    let request = fleetloc::actors::mission::MissionRequest::new(example_on(&pioneer, 5.0), 1.0);
    let e = fleetloc::actors::supervisor::run_mission(request).await.unwrap_err().to_string();
    assert!(e.contains("amigo-1") && e.contains("\"p3at\"") && e.contains("arcos.platform"), "{e}");
    assert_eq!(emu.state().connections, 0);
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
    let mut config = example_on(&emu, 26.0);
    config.robots.iter_mut().filter_map(|r| r.arcos.as_mut()).for_each(|a| a.simstat = simstat);
    let request = fleetloc::actors::mission::MissionRequest::new(config, 1.0);
    let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request)).unwrap().unwrap();
    // 10 s in (6 s into the run): a power cycle and 3 s out of reach.
    let watched = watch_outage(
        &sup,
        &hub,
        id,
        &member.id,
        &emu,
        (Duration::from_secs(10), Duration::from_secs(3)),
        Duration::from_secs(40),
    )
    .await;
    let Watched { log, start, outage_at, back_at } = &watched;
    let (start, outage_at, back_at) = (*start, *outage_at, *back_at);
    // The emulated robot's position in the world frame: its frame starts where the mirror had
    // it before the run, with the heading it had there.
    let start_pose = log[0].world;
    let emulated_in_world = |l: &Look| {
        let (c, sn) = (start_pose[2].cos(), start_pose[2].sin());
        let [dx, dy] = l.emulated;
        [start_pose[0] + c * dx - sn * dy, start_pose[1] + sn * dx + c * dy]
    };
    for l in log {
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
    watched.assert_stopped_while_out_of_reach();
    watched.assert_no_jump();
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
    let resumed = watched.resumed_after();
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sips_read_at_once_make_one_sample_at_the_speed_driven_and_lose_no_motion() {
    // A host that reads late (busy, or behind a serial adapter's buffer) gets several SIPs in
    // one read. Stamped one by one they made intervals of microseconds and samples of ~10⁴ m/s,
    // which the estimator rejects as impossible: the motion between them was lost.
    let emu = emulator(EmulatorOptions::amigo()).await;
    let robot = ArcosRobot::new(ArcosConfig::new(emu.address(), PlatformParams::amigo()), clock());
    let mut odo = robot.odometer();
    let link = odo.link().clone();
    sips(&link, 2).await;
    link.drive(300, 0);
    until("driving at 300 mm/s", || emu.state().v_mm_s == 300.0).await;
    sips(&link, 2).await;
    let mut got = odo.poll().unwrap();
    let sent = emu.state().sips_sent;
    // Three cycles held and sent with the fourth, in one write; then as before.
    emu.hold_sips(3);
    until("the held SIPs and five more", || {
        got.extend(odo.poll().unwrap());
        emu.state().sips_sent >= sent + 9
    })
    .await;
    link.drive(0, 0);
    let (half_mm, half_deg) = half_counts(&PlatformParams::amigo());
    until("the SIPs caught up with the robot stopped", || {
        let t = emu.state();
        let (dx, dy, dth) = odometry_off(&emu, &link);
        t.v_mm_s == 0.0 && dx <= half_mm && dy <= half_mm && dth <= half_deg
    })
    .await;
    got.extend(odo.poll().unwrap());
    let fastest = got.iter().map(|s| s.left_mps.abs().max(s.right_mps.abs())).fold(0.0, f64::max);
    // The samples' travel (the first one's interval was before it drove) against the counters.
    let travel_mm: f64 = got
        .windows(2)
        .map(|w| 0.5 * (w[1].left_mps + w[1].right_mps) * (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-6)
        .sum();
    let x_mm = link.shared.lock().unwrap().state.x_mm;
    println!("fastest sample {fastest:.3} m/s; travel {travel_mm:.2} mm, counters {x_mm:.2} mm");
    // Driven at 0.3 m/s: arrival jitter can shorten an interval, never by a factor of ten
    // thousand; the estimator rejects beyond three times the top speed.
    assert!(fastest < 1.0, "a sample at {fastest} m/s");
    assert!((travel_mm - x_mm).abs() < 0.5 && x_mm > 200.0, "travel {travel_mm} mm, counters {x_mm} mm");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_stopped_longer_than_the_safety_limit_fails_the_mission_and_says_why() {
    // amigo-1 goes out of reach 6 s in (2 s into the run) for longer than the mission; the group
    // waits for it, and after safety.max_stopped_s (3 s here) the mission fails instead of
    // standing still to its end.
    let emu = emulator(EmulatorOptions::amigo()).await;
    let mut config = example_on(&emu, 40.0);
    config.safety.max_stopped_s = 3.0;
    let request = fleetloc::actors::mission::MissionRequest::new(config, 1.0);
    let drop = async {
        tokio::time::sleep(Duration::from_secs(6)).await;
        emu.outage(Duration::from_secs(120));
        std::future::pending::<()>().await
    };
    let started = tokio::time::Instant::now();
    let outcome = tokio::select! {
        r = fleetloc::actors::supervisor::run_mission(request) => r,
        _ = drop => unreachable!(),
    };
    let e = outcome.unwrap_err().to_string();
    println!("{e} (after {:.1} s)", started.elapsed().as_secs_f64());
    assert!(e.contains("robot amigo-1 has been stopped for") && e.contains("no data from the robot"), "{e}");
    assert!(e.contains("safety.max_stopped_s"), "{e}");
    // Well before the mission's 40 s: 6 s in, 3 s stopped, and the stale limit before that.
    assert!(started.elapsed() < Duration::from_secs(20), "failed after {:?}", started.elapsed());
}
