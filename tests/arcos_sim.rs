//! The simulators' in-band devices over ARCOS: hand-worked laser and SIMSTAT packets, and the
//! client's laser and ground truth against the emulator (a column where it should be, a lost
//! packet as a marked gap, SIMSTAT's true pose surviving a power cycle that resets odometry).
#![allow(clippy::unwrap_used, clippy::expect_used)]
// A list of index ranges with one element is what is meant.
#![allow(clippy::single_range_in_vec_init)]

mod common;
use common::{until, wait_until, PATIENCE};

use std::sync::Arc;

use fleetloc::drivers::arcos::client::{ArcosConfig, ArcosRobot, Link};
use fleetloc::drivers::arcos::emulator::{Emulator, EmulatorOptions};
use fleetloc::drivers::arcos::sim_link::InBandLaser;
use fleetloc::drivers::arcos::simulator::{LaserChunk, LaserPacket, SimStat};
use fleetloc::drivers::arcos::sip::PlatformParams;
use fleetloc::drivers::clock::{Clock, ScaledClock};
use fleetloc::drivers::{LaserSample, Source};

fn clock() -> Arc<dyn Clock> {
    Arc::new(ScaledClock::new(1.0))
}

fn sips(link: &Link) -> u64 {
    link.shared.lock().unwrap().state.sips
}

#[test]
fn a_laser_packet_and_a_simstat_byte_by_byte() {
    // 0x60: x 100 mm, y −2 mm, θ 90°, a scan of 2 readings from index 0: 1000 mm and 258 mm.
    // Checksum over 60 64 | 00 FE | FF 5A | 00 02 | 00 00 | 00 02 | E8 03 | 02 01:
    // 0x6064 + 0x00FE = 0x6162; + 0xFF5A = 0x60BC (carry dropped); + 2 = 0x60BE; + 0 + 2 = 0x60C0;
    // + 0xE803 = 0x48C3 (carry dropped); + 0x0201 = 0x4AC4. N = 1 id + 15 data + 2 = 0x12.
    let bytes = [
        0xFA, 0xFB, 0x12, 0x60, 0x64, 0x00, 0xFE, 0xFF, 0x5A, 0x00, 0x02, 0x00, 0x00, 0x00, 0x02, 0xE8, 0x03,
        0x02, 0x01, 0x4A, 0xC4,
    ];
    let packet = LaserPacket {
        x_mm: 100,
        y_mm: -2,
        th_deg: 90,
        chunk: LaserChunk { total: 2, first: 0, ranges_mm: vec![1000, 258] },
    };
    assert_eq!(packet.encode(), bytes);
    assert_eq!(LaserPacket::decode(bytes[3], &bytes[4..bytes.len() - 2]), Ok(packet));

    // 0x62: no flags, intervals 100, 100, 103 ms, true pose (1500, −250, 0) mm at 45°, no GPS.
    // 45 bytes of id + data (odd): the pairs 6200, 0064, 0064, 0067, 00DC, 0500, 0006, FFFF,
    // FF00, 002D, 00FF, FFFF sum to 0x693B (carries dropped); the last FF is XORed into the low
    // byte: 0x69C4. N = 45 + 2 = 0x2F.
    let mut bytes = vec![0xFA, 0xFB, 0x2F, 0x62, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00];
    bytes.extend_from_slice(&[0x64, 0x00, 0x64, 0x00, 0x67, 0x00]);
    bytes.extend_from_slice(&[0xDC, 0x05, 0x00, 0x00, 0x06, 0xFF, 0xFF, 0xFF]);
    bytes.extend_from_slice(&[0x00, 0x00, 0x00, 0x00, 0x2D, 0x00, 0x00, 0x00]);
    bytes.extend_from_slice(&[0x00; 12]);
    bytes.extend_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF, 0x69, 0xC4]);
    let stat = SimStat {
        flags: 0,
        sim_interval_ms: 100,
        real_interval_ms: 100,
        last_interval_ms: 103,
        x_mm: 1500,
        y_mm: -250,
        z_mm: 0,
        th_deg: 45,
        latitude: 0,
        longitude: 0,
        altitude_cm: 0,
        gps_quality: -1,
        odometry_error: None,
    };
    assert_eq!(stat.encode(), bytes);
    assert_eq!(SimStat::decode(bytes[3], &bytes[4..bytes.len() - 2]), Ok(stat));
}

/// Where a beam from the origin at `angle` meets a column (x, y, r), mm.
fn range_to(angle: f64, (x, y, r): (f64, f64, f64)) -> Option<f64> {
    let b = x * angle.cos() + y * angle.sin();
    let disc = b * b - (x * x + y * y - r * r);
    (disc >= 0.0).then(|| b - disc.sqrt())
}

const AHEAD_LEFT: (f64, f64, f64) = (2000.0, 1000.0, 100.0);
/// At −70°, 2 m away: in the first packet's readings (beams 0..32 of 181).
const RIGHT: (f64, f64, f64) = (684.0, -1879.0, 100.0);

async fn laser_robot() -> (Emulator, Arc<ArcosRobot>) {
    let emu = Emulator::start(EmulatorOptions {
        columns: vec![AHEAD_LEFT, RIGHT],
        laser_sigma_mm: 5.0,
        ..EmulatorOptions::amigo()
    })
    .await
    .unwrap();
    let config = ArcosConfig {
        laser: Some(InBandLaser { max_range_m: 10.0, ..InBandLaser::new(180.0, 1.0) }),
        ..ArcosConfig::new(emu.address(), PlatformParams::amigo())
    };
    (emu, ArcosRobot::new(config, clock()))
}

/// Polls `laser` until `n` scans arrived (or the deadline).
async fn scans(laser: &mut impl Source<LaserSample>, n: usize) -> Vec<LaserSample> {
    let mut got = Vec::new();
    let ok = wait_until(PATIENCE, || {
        got.extend(laser.poll().unwrap());
        got.len() >= n
    })
    .await;
    assert!(ok, "{} of {n} scans", got.len());
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_in_band_laser_sees_a_column_at_its_beam_and_range() {
    let (emu, robot) = laser_robot().await;
    let mut laser = robot.laser().expect("configured");
    let mut odo = robot.odometer();
    let spec = *laser.spec();
    assert_eq!(spec.beams, 181);
    let got = scans(&mut laser, 5).await;
    let setup: Vec<(u8, Option<i32>)> =
        emu.state().commands.into_iter().filter(|c| (230..=237).contains(&c.0)).collect();
    assert_eq!(setup, [(230, Some(1)), (231, Some(-90)), (232, Some(90)), (233, Some(100))]);
    let bearing = AHEAD_LEFT.1.atan2(AHEAD_LEFT.0);
    let beam = spec.beam_index(bearing).unwrap();
    assert_eq!(beam, 117); // 26.57° from beam 0 at −90°, 1° apart
    let want_mm = range_to(spec.beam_angle_rad(beam), AHEAD_LEFT).unwrap();
    for s in &got {
        assert_eq!(s.scan.ranges_m.len(), 181);
        let r = s.scan.ranges_m[beam].expect("the column") * 1e3;
        assert!((r - want_mm).abs() < 25.0, "{r} mm, {want_mm} mm expected");
        // Nothing but the two columns in view: the beams that miss both have no return.
        let hits = s.scan.ranges_m.iter().filter(|r| r.is_some()).count();
        assert!((6..=14).contains(&hits), "{hits} returns");
        assert_eq!(s.scan.ranges_m[90], None);
    }
    // Each scan is stamped with its cycle's SIP, as the odometer's samples are.
    let odo_stamps: Vec<i64> = odo.poll().unwrap().iter().map(|s| s.stamp_ns).collect();
    let matched = got.iter().filter(|s| odo_stamps.contains(&s.stamp_ns)).count();
    assert!(matched + 1 >= got.len(), "{matched} of {} scans at a SIP's stamp", got.len());
    assert!(laser.notices().is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupt_laser_packet_leaves_a_marked_gap_not_a_shifted_scan() {
    let (emu, robot) = laser_robot().await;
    let mut laser = robot.laser().expect("configured");
    let spec = *laser.spec();
    let right = spec.beam_index(RIGHT.1.atan2(RIGHT.0)).unwrap();
    let ahead = spec.beam_index(AHEAD_LEFT.1.atan2(AHEAD_LEFT.0)).unwrap();
    assert!(right < 32);
    let before = scans(&mut laser, 2).await;
    assert!(before.iter().all(|s| s.scan.ranges_m[right].is_some() && s.scan.ranges_m[ahead].is_some()));
    emu.corrupt_laser_packets(1);
    until("a laser packet corrupted", || !emu.state().sim.corrupted_laser.is_empty()).await;
    assert_eq!(emu.state().sim.corrupted_laser, vec![0..32]);
    let mut got = Vec::new();
    let mut gapped = None;
    let found = wait_until(PATIENCE, || {
        got.extend(laser.poll().unwrap());
        gapped = got.iter().find(|s| s.scan.ranges_m[..32].iter().all(Option::is_none)).cloned();
        gapped.is_some()
    })
    .await;
    assert!(found, "no scan with readings 0..32 missing");
    let gapped = gapped.unwrap();
    // The rest of the scan stays where it was: the column ahead at its beam and range.
    assert_eq!(gapped.scan.ranges_m.len(), 181);
    let want_mm = range_to(spec.beam_angle_rad(ahead), AHEAD_LEFT).unwrap();
    let r = gapped.scan.ranges_m[ahead].expect("the column ahead") * 1e3;
    assert!((r - want_mm).abs() < 25.0, "{r} mm vs {want_mm} mm");
    let notices = laser.notices();
    assert!(notices.iter().any(|n| n.contains("32 of 181") && n.contains("0..32")), "{notices:?}");
    // Later scans are whole again.
    let after = scans(&mut laser, 2).await;
    assert!(after.iter().all(|s| s.scan.ranges_m[right].is_some()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simstat_gives_the_true_pose_which_a_power_cycle_does_not_reset() {
    let emu = Emulator::start(EmulatorOptions { start: (500.0, -300.0, 0.5), ..EmulatorOptions::amigo() })
        .await
        .unwrap();
    let config = ArcosConfig { sim_stat: true, ..ArcosConfig::new(emu.address(), PlatformParams::amigo()) };
    let robot = ArcosRobot::new(config, clock());
    let odo = robot.odometer();
    let link = odo.link().clone();
    until("two SIPs", || sips(&link) >= 2).await;
    assert!(emu.state().commands.contains(&(237, Some(2))));
    // Drive off, stop, and compare once the robot stands.
    link.drive(300, 20);
    until("the robot drove 200 mm", || (emu.state().x_mm - 500.0).hypot(emu.state().y_mm + 300.0) > 200.0)
        .await;
    link.drive(0, 0);
    let truth_matches = |link: &Link| {
        let t = emu.state();
        let Some(seen) = link.shared.lock().unwrap().sim_truth else { return false };
        let dth = (seen.theta_rad - t.th_rad).sin().abs().asin().to_degrees();
        (seen.x_m * 1e3 - t.x_mm).abs() <= 1.0 && (seen.y_m * 1e3 - t.y_mm).abs() <= 1.0 && dth <= 0.5
    };
    until("SIMSTAT's pose matching the stopped robot", || truth_matches(&link)).await;
    let moved = emu.state();
    assert!((moved.x_mm - 500.0).abs() > 100.0, "{moved:?}");
    // The power cycle: the connection drops, odometry starts again from zero, the truth does not.
    emu.restart();
    until("the connection failed on the power cycle", || link.failed().is_some()).await;
    let again = robot.odometer();
    let link = again.link().clone();
    until("SIMSTAT's pose after the power cycle", || sips(&link) >= 3 && truth_matches(&link)).await;
    let t = emu.state();
    let s = link.shared.lock().unwrap();
    let truth = s.sim_truth.unwrap();
    assert!((truth.x_m * 1e3 - moved.x_mm).abs() <= 1.0 && (truth.y_m * 1e3 - moved.y_mm).abs() <= 1.0);
    let odometry_off = (s.state.x_mm - t.x_mm).hypot(s.state.y_mm - t.y_mm);
    assert!(odometry_off > 400.0, "odometry {:?} vs truth {t:?}", s.state);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_served_side_by_side_see_each_other_and_count_odometry_from_where_they_stand() {
    // A at the origin facing +x with a laser; B 2 m ahead facing back at it. Columns: none.
    let b_at = (2000.0, 0.0, std::f64::consts::PI);
    let fleet = Emulator::start_fleet(vec![
        ("127.0.0.1:0".to_owned(), EmulatorOptions { sonar_range_mm: 5000, ..EmulatorOptions::amigo() }),
        (
            "127.0.0.1:0".to_owned(),
            EmulatorOptions {
                start: b_at,
                sonar_range_mm: 5000,
                body_radius_mm: 150.0,
                ..EmulatorOptions::amigo()
            },
        ),
    ])
    .await
    .unwrap();
    let a = ArcosRobot::new(
        ArcosConfig {
            laser: Some(InBandLaser { max_range_m: 10.0, ..InBandLaser::new(180.0, 1.0) }),
            ..ArcosConfig::new(fleet[0].address(), PlatformParams::amigo())
        },
        clock(),
    );
    let b = ArcosRobot::new(
        ArcosConfig { sim_stat: true, ..ArcosConfig::new(fleet[1].address(), PlatformParams::amigo()) },
        clock(),
    );
    let mut laser = a.laser().expect("configured");
    let mut b_sonar = b.sonar();
    let b_link = b.odometer().link().clone();
    // A's centre beam ends on B's body: 2000 − 150 mm.
    let got = scans(&mut laser, 3).await;
    let centre = laser.spec().beam_index(0.0).unwrap();
    for s in &got {
        let r = s.scan.ranges_m[centre].expect("B's body") * 1e3;
        assert!((r - 1850.0).abs() < 2.0, "{r} mm");
    }
    // B's front sonars (AmigoBot's 2 and 3, 150 mm ahead of its centre, ±15°) hear A's body
    // (180 mm) about 2000 − 150 − 180 = 1670 mm away; its rear ones hear nothing.
    let mut rings = Vec::new();
    until("a sonar ring from B", || {
        rings.extend(b_sonar.poll().unwrap());
        !rings.is_empty()
    })
    .await;
    for ring in &rings {
        for front in [2, 3] {
            let fleetloc::drivers::SonarReading::Echo(r) = ring.readings[front] else {
                panic!("sonar {front}: {:?}", ring.readings[front])
            };
            assert!((1.66..1.69).contains(&r), "sonar {front}: {r} m");
        }
        assert_eq!(ring.readings[6], fleetloc::drivers::SonarReading::NoEcho, "{ring:?}");
    }
    // B's odometry starts at zero where it stands; SIMSTAT says where that is.
    until("SIMSTAT from B", || b_link.shared.lock().unwrap().sim_truth.is_some()).await;
    let s = b_link.shared.lock().unwrap();
    let truth = s.sim_truth.unwrap();
    assert!((truth.x_m - 2.0).abs() < 1e-3 && truth.y_m.abs() < 1e-3, "{truth:?}");
    assert!(s.state.x_mm.abs() < 1.0 && s.state.y_mm.abs() < 1.0, "{:?}", s.state);
}
