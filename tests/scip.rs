//! The SCIP 2.0 laser driver against the in-process emulator: over loopback TCP and a
//! pseudo-terminal in real time, and over an in-memory stream on tokio's paused clock where the
//! test is about time (stamps across the timer's wrap, drift, a timer reset, stalls).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::{until, PATIENCE};

use std::sync::Arc;
use std::time::Duration;

use tokio::time::Instant;

use fleetloc::drivers::clock::{Clock, ScaledClock};
use fleetloc::drivers::scip::emulator::EmuState;
use fleetloc::drivers::scip::stamp::TIMER_WRAP_MS;
use fleetloc::drivers::scip::{
    Circle, EmulatorOptions, ScanStamp, Scene, ScipConfig, ScipEmulator, ScipLaser, ScipModel,
};
use fleetloc::drivers::{DriverError, LaserSample, Source};
use fleetloc::model::laser::LaserSpec;

fn spec(step_deg: f64, beams: usize, max_range_m: f64) -> LaserSpec {
    LaserSpec {
        fov_rad: (beams as f64 - 1.0) * step_deg.to_radians(),
        step_rad: step_deg.to_radians(),
        beams,
        min_range_m: 0.05,
        max_range_m,
        range_sigma_m: 0.01,
    }
}

/// The robot's clock, and the tokio instant it reads 0 at.
fn clock() -> (Arc<dyn Clock>, Instant) {
    let c0 = Instant::now();
    (Arc::new(ScaledClock::new(1.0)), c0)
}

/// Polls `laser` every 10 ms until `n` samples came (collected into `into`), or fails after
/// `within` (tokio time: virtual under a paused clock).
async fn samples(laser: &mut ScipLaser, n: usize, within: Duration) -> Vec<LaserSample> {
    let deadline = Instant::now() + within;
    let mut got = Vec::new();
    while got.len() < n {
        got.extend(laser.poll().unwrap_or_else(|e| panic!("driver failed: {e}")));
        assert!(Instant::now() < deadline, "{} of {n} samples within {within:?}", got.len());
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    got
}

/// Polls until the driver fails, or fails the test after `within`.
async fn failure(laser: &mut ScipLaser, within: Duration) -> DriverError {
    let deadline = Instant::now() + within;
    loop {
        if let Err(e) = laser.poll() {
            return e;
        }
        assert!(Instant::now() < deadline, "the driver did not fail within {within:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The worst |stamp − truth| (ms) over samples, the truth being the centre beam's time of the
/// emulator's scan nearest to each stamp.
fn worst_stamp_error_ms(emu: &ScipEmulator, c0: Instant, centre: Duration, got: &[LaserSample]) -> f64 {
    let truth: Vec<i64> =
        emu.scans().iter().map(|r| (r.step0 + centre).duration_since(c0).as_nanos() as i64).collect();
    got.iter()
        .map(|s| {
            let at = truth.partition_point(|t| *t < s.stamp_ns);
            let around = [at.checked_sub(1), Some(at)].into_iter().flatten().filter_map(|i| truth.get(i));
            around.map(|t| (s.stamp_ns - t).abs()).min().unwrap() as f64 / 1e6
        })
        .fold(0.0, f64::max)
}

/// The UTM's centre beam (step 540) is measured 540 steps of 60/(2400·1440) s after step 0.
const UTM_CENTRE: Duration = Duration::from_nanos(9_375_000);

fn commands(state: &EmuState) -> Vec<&str> {
    state.commands.iter().map(String::as_str).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connects_sets_up_and_streams_the_configured_fan_in_beam_order() {
    // A post 2 m away at +60° (left), a wall at 5 m all round; 1 cm noise.
    let post =
        Circle { x_m: 2.1 * 60f64.to_radians().cos(), y_m: 2.1 * 60f64.to_radians().sin(), radius_m: 0.1 };
    let emu = ScipEmulator::start(EmulatorOptions {
        scene: Scene::Circles { circles: vec![post], far_wall_m: Some(5.0) },
        noise_sigma_m: 0.01,
        ..EmulatorOptions::new(ScipModel::Utm30lx)
    })
    .await
    .unwrap();
    let (clock, c0) = clock();
    let laser_spec = spec(0.25, 1081, 30.0);
    let mut laser = ScipLaser::connect(ScipConfig::new(emu.address(), laser_spec), clock).unwrap();
    let got = samples(&mut laser, 8, PATIENCE).await;
    let info = laser.info().unwrap();
    assert_eq!(info.params, ScipModel::Utm30lx.params());
    assert_eq!(info.version.get("PROD").map(String::as_str), Some("SOKUIKI Sensor TOP-URG UTM-30LX-EW"));
    assert_eq!((info.plan.start, info.plan.end, info.plan.cluster), (0, 1080, 1));
    assert!(!info.was_scip11 && !info.was_adjusting);
    let sent = emu.state();
    let setup = commands(&sent);
    assert_eq!(&setup[..4], ["QT", "VV", "PP", "TM0"]);
    assert_eq!(setup.iter().filter(|c| **c == "TM1").count(), 10);
    assert_eq!(setup[14..16], ["TM2", "MD0000108001000"]);
    // Beam order: the post is to the left, so at high indices (beam 780 = +60°).
    for s in &got {
        let r = &s.scan.ranges_m;
        assert_eq!(r.len(), 1081);
        let at_post = laser_spec.beam_index(60f64.to_radians()).unwrap();
        assert_eq!(at_post, 780);
        assert!((r[at_post].unwrap() - 2.0).abs() < 0.05, "{:?}", r[at_post]);
        let mirrored = laser_spec.beam_index(-60f64.to_radians()).unwrap();
        assert!((r[mirrored].unwrap() - 5.0).abs() < 0.05);
        let near: Vec<usize> = (0..1081).filter(|i| r[*i].is_some_and(|d| d < 4.0)).collect();
        assert!(!near.is_empty() && near.iter().all(|i| (765..=795).contains(i)), "{near:?}");
        let off_post: Vec<f64> = (0..700).map(|i| r[i].unwrap() - 5.0).collect();
        let sd = (off_post.iter().map(|e| e * e).sum::<f64>() / off_post.len() as f64).sqrt();
        assert!((0.005..0.015).contains(&sd), "noise sd {sd}");
    }
    // Stamps: the centre beam's time, through the clock sync, in real time.
    let worst = worst_stamp_error_ms(&emu, c0, UTM_CENTRE, &got);
    println!("worst stamp error in real time over TCP: {worst:.3} ms");
    assert!(worst < 2.0, "stamp error {worst} ms");
    assert!(got.windows(2).all(|w| (w[1].stamp_ns - w[0].stamp_ns - 25_000_000).abs() < 1_000_000));
    assert!(laser.notices().is_empty());
    // Dropping the driver stops the sensor politely.
    drop(laser);
    until("QT after the drop", || {
        let s = emu.state();
        s.commands.last().map(String::as_str) == Some("QT") && !s.laser_on
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn sensor_stamps_stay_within_2_ms_across_the_timer_wrap_and_a_100_ppm_drift() {
    // The timer wraps 3 s after the start; it runs 100 ppm fast: 60 ms over the 10 minutes.
    let emu = ScipEmulator::new(EmulatorOptions {
        timer_start_ms: (TIMER_WRAP_MS - 3_000) as u32,
        clock_ppm: 100.0,
        ..EmulatorOptions::new(ScipModel::Utm30lx)
    });
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let (clock, c0) = clock();
    let mut laser =
        ScipLaser::over(host, ScipConfig::new("duplex", spec(0.25, 41, 30.0)), clock.clone()).unwrap();
    let mut worst_after_8_s: f64 = 0.0;
    let mut total = 0;
    let mut last_stamp = 0;
    while Instant::now() < c0 + Duration::from_secs(600) {
        let got = samples(&mut laser, 400, Duration::from_secs(30)).await;
        total += got.len();
        let late: Vec<LaserSample> = got.into_iter().filter(|s| s.stamp_ns > 8_000_000_000).collect();
        if let Some(s) = late.last() {
            last_stamp = s.stamp_ns;
        }
        worst_after_8_s = worst_after_8_s.max(worst_stamp_error_ms(&emu, c0, UTM_CENTRE, &late));
    }
    assert!(total > 23_000, "{total} scans in 10 minutes at 40 Hz");
    println!("worst stamp error after 8 s: {worst_after_8_s:.3} ms over {total} scans");
    assert!(worst_after_8_s < 2.0, "worst stamp error {worst_after_8_s} ms");
    // The wrap was crossed, and the drift mattered: the sync offset alone would be off by ~60 ms.
    assert!(emu.timer_ms(Instant::now()) < 1_000_000);
    let info = laser.info().unwrap();
    let latest = emu.scans().last().copied().unwrap();
    let unwrapped_ms = latest.timestamp_ms as i64 + TIMER_WRAP_MS;
    let sync_only_ns = unwrapped_ms * 1_000_000 - info.clock_offset_ns + UTM_CENTRE.as_nanos() as i64;
    let truth = (latest.step0 + UTM_CENTRE).duration_since(c0).as_nanos() as i64;
    let sync_only_ms = (sync_only_ns - truth) as f64 / 1e6;
    println!("the sync offset alone would be {sync_only_ms:.1} ms off by the end");
    assert!(sync_only_ms.abs() > 50.0, "{sync_only_ms} ms");
    assert!(last_stamp > 590_000_000_000);
    assert!(laser.notices().is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_timer_reset_is_noticed_and_stamps_stay_right() {
    let emu = ScipEmulator::new(EmulatorOptions {
        timer_start_ms: 4_000_000,
        ..EmulatorOptions::new(ScipModel::Utm30lx)
    });
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let (clock, c0) = clock();
    let mut laser = ScipLaser::over(host, ScipConfig::new("duplex", spec(0.25, 41, 30.0)), clock).unwrap();
    let before = samples(&mut laser, 800, Duration::from_secs(30)).await;
    // Off the millisecond grid that everything else is on under the paused clock.
    tokio::time::advance(Duration::from_micros(370)).await;
    emu.reset_timer();
    let after = samples(&mut laser, 400, Duration::from_secs(30)).await;
    let notices = laser.notices();
    assert!(notices.iter().any(|n| n.contains("timer jumped")), "{notices:?}");
    let worst = worst_stamp_error_ms(&emu, c0, UTM_CENTRE, &[before, after].concat());
    println!("worst stamp error around a timer reset: {worst:.3} ms");
    assert!(worst < 2.0, "{worst} ms");
}

#[tokio::test(start_paused = true)]
async fn arrival_stamps_take_off_the_latency_and_the_rest_of_the_scan() {
    let emu = ScipEmulator::new(EmulatorOptions::new(ScipModel::Ust10lx));
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let (clock, c0) = clock();
    let config = ScipConfig {
        stamp: ScanStamp::Arrival,
        latency_ns: 0,
        ..ScipConfig::new("duplex", spec(0.25, 1081, 25.0))
    };
    let mut laser = ScipLaser::over(host, config, clock).unwrap();
    let got = samples(&mut laser, 100, Duration::from_secs(10)).await;
    // The emulator sends a scan when its last step is measured (tokio's timer: within 1 ms).
    let worst = worst_stamp_error_ms(&emu, c0, UTM_CENTRE, &got);
    assert!(worst < 1.5, "{worst} ms");
}

#[tokio::test(start_paused = true)]
async fn a_spec_the_sensor_cannot_produce_is_refused_with_what_to_change() {
    let emu = ScipEmulator::new(EmulatorOptions::new(ScipModel::Urg04lx));
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let (clock, _) = clock();
    // The UTM's 0.25° on an URG-04LX.
    let mut laser =
        ScipLaser::over(host, ScipConfig::new("duplex", spec(0.25, 681, 5.0)), clock.clone()).unwrap();
    let e = failure(&mut laser, Duration::from_secs(5)).await;
    let text = e.to_string();
    assert!(matches!(e, DriverError::Fault(_)), "{e:?}");
    assert!(
        text.contains("step_deg 0.25 is not a whole number of the URG-04LX's 0.3515625° steps")
            && text.contains("e.g. 0.3515625"),
        "{text}"
    );
    assert!(!emu.state().commands.iter().any(|c| c.starts_with("MD")));
    // Ranges beyond the sensor's.
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let mut laser =
        ScipLaser::over(host, ScipConfig::new("duplex", spec(360.0 / 1024.0, 681, 10.0)), clock).unwrap();
    let text = failure(&mut laser, Duration::from_secs(5)).await.to_string();
    assert!(text.contains("set max_range_m ≤ 5.6"), "{text}");
}

#[tokio::test(start_paused = true)]
async fn bad_checksums_garbage_and_error_statuses_drop_scans_with_notices() {
    let emu = ScipEmulator::new(EmulatorOptions::new(ScipModel::Ust10lx));
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let (clock, _) = clock();
    let mut laser = ScipLaser::over(host, ScipConfig::new("duplex", spec(0.25, 1081, 25.0)), clock).unwrap();
    samples(&mut laser, 4, Duration::from_secs(5)).await;
    let sent_before = emu.state().scans_sent;
    emu.corrupt_next_scans(2);
    emu.unstable_next_scans(1);
    let got = samples(&mut laser, 20, Duration::from_secs(5)).await;
    assert!(got.iter().all(|s| s.scan.ranges_m.len() == 1081), "never a partial scan");
    let notices = laser.notices();
    assert_eq!(notices.iter().filter(|n| n.contains("bad checksum")).count(), 2, "{notices:?}");
    assert_eq!(notices.iter().filter(|n| n.contains("status 0M")).count(), 1, "{notices:?}");
    assert_eq!(laser.stats().bad_checksums, 2);
    assert!(emu.state().scans_sent - sent_before >= 22, "the corrupt scans were sent, and dropped");
    emu.send_garbage();
    samples(&mut laser, 10, Duration::from_secs(5)).await;
    let notices = laser.notices();
    assert!(notices.iter().any(|n| n.contains("malformed")), "{notices:?}");
    assert!(laser.stats().malformed >= 1);
}

#[tokio::test(start_paused = true)]
async fn a_stalled_sensor_times_out() {
    let emu = ScipEmulator::new(EmulatorOptions::new(ScipModel::Utm30lx));
    let (host, sensor) = tokio::io::duplex(1 << 16);
    emu.serve_on(sensor);
    let (clock, _) = clock();
    let mut laser = ScipLaser::over(host, ScipConfig::new("duplex", spec(0.25, 41, 30.0)), clock).unwrap();
    samples(&mut laser, 3, Duration::from_secs(5)).await;
    emu.set_stalled(true);
    let stalled_at = Instant::now();
    let e = failure(&mut laser, Duration::from_secs(3)).await;
    assert!(matches!(e, DriverError::Timeout(_)) && e.to_string().contains("no scan for 1000 ms"), "{e}");
    assert!(Instant::now() - stalled_at >= Duration::from_millis(950));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_connection_fails_the_driver_and_a_new_one_reconnects() {
    let emu = ScipEmulator::start(EmulatorOptions::new(ScipModel::Utm30lx)).await.unwrap();
    let (clock, _) = clock();
    let config = ScipConfig::new(emu.address(), spec(0.5, 381, 30.0));
    let mut laser = ScipLaser::connect(config.clone(), clock.clone()).unwrap();
    samples(&mut laser, 3, PATIENCE).await;
    emu.drop_connections();
    let e = failure(&mut laser, PATIENCE).await;
    assert!(matches!(e, DriverError::Disconnected(_)), "{e:?}");
    // What the supervisor does: a new driver, on a new connection.
    let mut again = ScipLaser::connect(config, clock.clone()).unwrap();
    let got = samples(&mut again, 3, PATIENCE).await;
    assert_eq!(got[0].scan.ranges_m.len(), 381);
    assert_eq!(emu.state().connections, 2);
    // Nobody listening, and an address that is neither TCP nor serial.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut none = ScipLaser::connect(
        ScipConfig::new(format!("tcp://127.0.0.1:{port}"), spec(0.5, 381, 30.0)),
        clock.clone(),
    )
    .unwrap();
    assert!(matches!(failure(&mut none, PATIENCE).await, DriverError::Disconnected(_)));
    let mut bad =
        ScipLaser::connect(ScipConfig::new("udp://127.0.0.1:10940", spec(0.5, 381, 30.0)), clock).unwrap();
    assert!(failure(&mut bad, PATIENCE).await.to_string().contains("tcp://host:port"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scip11_boot_and_a_sensor_left_in_adjust_mode_are_recovered() {
    let emu = ScipEmulator::start(EmulatorOptions {
        boot_scip11: true,
        ..EmulatorOptions::new(ScipModel::Urg04lx)
    })
    .await
    .unwrap();
    let (clock, _) = clock();
    let urg = spec(360.0 / 1024.0, 681, 5.6);
    let mut laser = ScipLaser::connect(ScipConfig::new(emu.address(), urg), clock.clone()).unwrap();
    let got = samples(&mut laser, 2, PATIENCE).await;
    assert_eq!(got[0].scan.ranges_m.len(), 681);
    assert!(laser.info().unwrap().was_scip11);
    assert_eq!(&commands(&emu.state())[..3], ["QT", "SCIP2.0", "QT"]);
    laser.close().await;
    // A host that died mid-sync left the sensor in the adjust mode: QT answers 0E, TM2 fixes it.
    emu.enter_adjust_mode();
    let mut laser = ScipLaser::connect(ScipConfig::new(emu.address(), urg), clock).unwrap();
    samples(&mut laser, 2, PATIENCE).await;
    let info = laser.info().unwrap();
    assert!(info.was_adjusting && !info.was_scip11);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sensor_on_a_serial_line_streams() {
    use tokio_serial::SerialPort;
    let emu = ScipEmulator::new(EmulatorOptions::new(ScipModel::Urg04lx));
    // A pseudo-terminal pair stands for the USB cable: the emulator on one end, the driver
    // opens the other by its path.
    let (sensor_end, host_end) = tokio_serial::SerialStream::pair().unwrap();
    let path = host_end.name().unwrap();
    drop(host_end);
    emu.serve_on(sensor_end);
    let (clock, c0) = clock();
    let urg = spec(360.0 / 1024.0 * 2.0, 341, 5.6);
    let mut laser =
        ScipLaser::connect(ScipConfig::new(format!("serial://{path}?baud=115200"), urg), clock).unwrap();
    let got = samples(&mut laser, 3, PATIENCE).await;
    assert_eq!(got[0].scan.ranges_m.len(), 341);
    let plan = laser.info().unwrap().plan;
    assert_eq!((plan.start, plan.cluster), (384 - 340, 2));
    // The URG's centre step 384 is 384·60/(600·1024) s = 37.5 ms after step 0.
    let worst = worst_stamp_error_ms(&emu, c0, Duration::from_micros(37_500), &got);
    println!("worst stamp error over the pty: {worst:.3} ms");
    assert!(worst < 2.0, "{worst} ms");
    laser.close().await;
    assert_eq!(emu.state().commands.last().map(String::as_str), Some("QT"));
}

#[tokio::test(start_paused = true)]
async fn scans_queued_before_the_qt_echo_are_discarded() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let emu = ScipEmulator::new(EmulatorOptions::new(ScipModel::Utm30lx));
    let (mut host, sensor) = tokio::io::duplex(1 << 20);
    emu.serve_on(sensor);
    // A previous host started a stream and went away without QT: scans pile up in the link.
    host.write_all(b"MD0000108001000\n").await.unwrap();
    let mut ack = [0u8; 21];
    host.read_exact(&mut ack).await.unwrap();
    assert_eq!(&ack, b"MD0000108001000\n00P\n\n");
    until("seven scans queued in the link", || emu.state().scans_sent >= 7).await;
    let (clock, _) = clock();
    let mut laser = ScipLaser::over(host, ScipConfig::new("duplex", spec(0.25, 1081, 30.0)), clock).unwrap();
    samples(&mut laser, 3, Duration::from_secs(5)).await;
    assert!(laser.notices().is_empty(), "the stale scans were skipped silently");
    assert_eq!(laser.stats().bad_checksums + laser.stats().malformed, 0);
}
