//! The scenario's device choice, end to end: the providers build the driver each `[robots.devices]`
//! entry names, against the in-process emulators over loopback — a leader on an emulated Pioneer
//! 3-AT with a SCIP laser, and a laser the sensor cannot produce refused with what to change.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::time::Duration;

use fleetloc::config::Config;
use fleetloc::drivers::arcos::emulator::{Emulator, EmulatorOptions};
use fleetloc::drivers::arcos::sip::PlatformParams;
use fleetloc::drivers::clock::ScaledClock;
use fleetloc::drivers::provider::{AnyFactory, DriverKind, Providers};
use fleetloc::drivers::scip::{self, ScipEmulator, ScipModel};
use fleetloc::drivers::sim::drivers::SimHandle;
use fleetloc::drivers::sim::world::SimWorld;

/// The arcos-example scenario with its leader on an ARCOS base at `base` and a SCIP laser at
/// `laser` whose fan is `step_deg` × `beams`.
fn leader_on_devices(base: &str, laser: &str, step_deg: f64, beams: usize) -> Config {
    leader_with(base, &format!("laser = {{ driver = \"scip\", address = \"{laser}\" }}"), step_deg, beams)
}

/// The arcos-example scenario with its leader on an ARCOS base at `base` and `devices`.
fn leader_with(base: &str, devices: &str, step_deg: f64, beams: usize) -> Config {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/arcos-example.toml")).unwrap();
    let leader = "id = \"leader\"";
    let text = text.replacen(
        leader,
        &format!(
            "{leader}\narcos = {{ address = \"{base}\", platform = \"p3at\" }}\ndevices = {{ {devices} }}"
        ),
        1,
    );
    let text = text.replacen("step_deg = 0.36", &format!("step_deg = {step_deg}"), 1).replacen(
        "beams = 529",
        &format!("beams = {beams}"),
        1,
    );
    Config::from_toml_str(&text, "leader-on-devices").unwrap()
}

/// The laser driver `p` gives the leader of `config`, started.
fn leader_laser(
    p: &Providers,
    config: &Config,
) -> Box<dyn fleetloc::drivers::Source<fleetloc::drivers::LaserSample>> {
    let Some(AnyFactory::Laser(make)) =
        p.provide(config.leader().unwrap(), DriverKind::Laser).unwrap().map(|d| d.factory)
    else {
        panic!("no laser driver")
    };
    make().unwrap()
}

/// The first scan of the laser `p` gives the leader of `config` (within 10 s).
async fn first_scan(p: &Providers, config: &Config) -> fleetloc::drivers::LaserSample {
    let mut driver = leader_laser(p, config);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(s) = driver.poll().unwrap().pop() {
            return s;
        }
        assert!(tokio::time::Instant::now() < deadline, "no scan from the laser");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn providers(config: &Config) -> Providers {
    let clock = Arc::new(ScaledClock::new(1.0));
    let sim = SimHandle::new(SimWorld::new(config).unwrap(), clock);
    Providers::for_scenario(config, &sim).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_leader_on_arcos_gets_its_base_and_its_scip_laser_from_the_scenario() {
    let base = Emulator::start(EmulatorOptions {
        platform: PlatformParams::p3at(),
        subclass: "p3at".into(),
        ..EmulatorOptions::amigo()
    })
    .await
    .unwrap();
    let laser = ScipEmulator::start(scip::EmulatorOptions::new(ScipModel::Utm30lx)).await.unwrap();
    // 190° in the UTM-30LX's own 0.25° steps.
    let config = leader_on_devices(&base.address(), &laser.address(), 0.25, 761);
    let p = providers(&config);
    let leader = config.leader().unwrap();
    assert!(p.arcos.contains_key("leader"), "the pilot drives the leader");
    let scan = first_scan(&p, &config).await;
    assert_eq!(scan.scan.ranges_m.len(), 761);
    assert!(scan.scan.ranges_m.iter().flatten().count() > 100, "the emulator's posts and wall are in it");
    // Its base: odometer and sonar from the P3-AT; no gyro by default.
    assert!(matches!(
        p.provide(leader, DriverKind::Odometer).unwrap().map(|d| d.factory),
        Some(AnyFactory::Odometer(_))
    ));
    assert!(p.provide(leader, DriverKind::Gyro).unwrap().is_none());
    // The camera and PTZ still come from the simulator.
    assert!(matches!(
        p.provide(leader, DriverKind::Camera).unwrap().map(|d| d.factory),
        Some(AnyFactory::Camera(_))
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_laser_fan_the_sensor_cannot_produce_is_refused_with_what_to_change() {
    let laser = ScipEmulator::start(scip::EmulatorOptions::new(ScipModel::Utm30lx)).await.unwrap();
    // The Leuze ROD4's 0.36° is no whole number of the UTM-30LX's 0.25° steps.
    let config = leader_on_devices("tcp://127.0.0.1:9", &laser.address(), 0.36, 529);
    let p = providers(&config);
    let mut driver = leader_laser(&p, &config);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    let e = loop {
        if let Err(e) = driver.poll() {
            break e.to_string();
        }
        assert!(tokio::time::Instant::now() < deadline, "the fan was accepted");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(e.contains("step_deg") && e.contains("0.25"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_leader_on_arcos_gets_its_visca_pan_unit_from_the_scenario_and_it_turns_where_told() {
    use fleetloc::drivers::visca::emulator::{EmulatorOptions, Endpoint, ViscaEmulator};
    use fleetloc::drivers::visca::ViscaModel;
    let camera = ViscaEmulator::new(EmulatorOptions::new(ViscaModel::EviD70));
    let address = camera.open(&Endpoint::Udp("udp://127.0.0.1:0".into())).await.unwrap();
    let devices = format!("ptz = {{ driver = \"visca\", address = \"{address}\", model = \"evi-d70\" }}");
    let config = leader_with("tcp://127.0.0.1:9", &devices, 0.36, 529);
    let p = providers(&config);
    let Some(AnyFactory::Ptz(make)) =
        p.provide(config.leader().unwrap(), DriverKind::Ptz).unwrap().map(|d| d.factory)
    else {
        panic!("no PTZ driver")
    };
    let mut ptz = make().unwrap();
    // 20° to the left (fleetloc's sign): the pan reported converges there.
    ptz.command_pan(20f64.to_radians()).unwrap();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    let mut last = None;
    while tokio::time::Instant::now() < deadline {
        if let Some(s) = ptz.poll().unwrap().pop() {
            last = Some(s.pan_rad.to_degrees());
            if (s.pan_rad.to_degrees() - 20.0).abs() < 0.2 {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(last.is_some_and(|d| (d - 20.0).abs() < 0.2), "the pan reached {last:?}°");
}

#[test]
fn every_visca_model_the_scenario_accepts_is_one_the_driver_knows() {
    for name in fleetloc::config::VISCA_MODELS {
        assert!(fleetloc::drivers::visca::ViscaModel::named(name).is_some(), "{name}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_leader_on_a_simulator_gets_its_in_band_laser_from_the_scenario() {
    // A column 2 m ahead and 1 m to the left of the emulated Pioneer (radius 0.1 m).
    let base = Emulator::start(EmulatorOptions {
        platform: PlatformParams::p3at(),
        subclass: "p3at".into(),
        columns: vec![(2000.0, 1000.0, 100.0)],
        ..EmulatorOptions::amigo()
    })
    .await
    .unwrap();
    // 190° in 0.5° steps (381 beams) from the simulator's laser: the ROD4's 0.36° does not divide
    // 190°, and a simulator's fan has a whole number of steps.
    let config = leader_with(&base.address(), "laser = \"arcos\"", 0.5, 381);
    let p = providers(&config);
    let scan = first_scan(&p, &config).await;
    let spec = config.leader().unwrap().laser.as_ref().unwrap().spec();
    assert_eq!(scan.scan.ranges_m.len(), 381);
    // The column's near side, √5 − 0.1 m away at atan2(1, 2): within a beam of where it is.
    let hits: Vec<(usize, f64)> =
        scan.scan.ranges_m.iter().enumerate().filter_map(|(i, r)| r.map(|r| (i, r))).collect();
    assert!(!hits.is_empty(), "the column is in the scan");
    let (i, r) = hits.iter().cloned().fold((0, f64::MAX), |a, b| if b.1 < a.1 { b } else { a });
    let bearing = spec.beam_angle_rad(i);
    assert!((bearing - 0.5f64.atan()).abs() < 0.5f64.to_radians() * 1.5, "at {:.2}°", bearing.to_degrees());
    assert!((r - (5f64.sqrt() - 0.1)).abs() < 0.01, "at {r:.3} m");
}
