//! The VISCA driver against the emulator: over an in-memory pipe (the serial protocol, on tokio's
//! paused clock), over loopback UDP (VISCA over IP, paused clock too) and over a pseudo-terminal
//! (a real serial device, real time).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::time::Duration;

use tokio::time::Instant;

use super::codec::{self, CameraError, Version};
use super::emulator::{EmulatorOptions, Endpoint, ViscaEmulator};
use super::{ViscaConfig, ViscaError, ViscaModel, ViscaPtz};
use crate::drivers::clock::Clock;
use crate::drivers::{DriverError, PanSample, Ptz, Source};
use crate::model::camera::PanUnit;

/// The robot's clock: nanoseconds of tokio time since `start`.
#[derive(Debug)]
struct TokioClock {
    start: Instant,
}

impl Clock for TokioClock {
    fn now_ns(&self) -> i64 {
        self.start.elapsed().as_nanos() as i64
    }
}

fn clock() -> (Arc<dyn Clock>, Instant) {
    let start = Instant::now();
    (Arc::new(TokioClock { start }), start)
}

/// ±45° of pan at 30 °/s, position asked for every 50 ms.
fn config(address: &str, model: ViscaModel) -> ViscaConfig {
    let limits = PanUnit { min_pan_rad: -45f64.to_radians(), max_pan_rad: 45f64.to_radians() };
    ViscaConfig { retries: 2, ..ViscaConfig::new(address, model, limits, 30f64.to_radians()) }
}

fn serial(options: EmulatorOptions, config: ViscaConfig) -> (ViscaEmulator, ViscaPtz, Instant) {
    let emu = ViscaEmulator::new(options);
    let (camera_end, host_end) = tokio::io::duplex(1024);
    emu.serve_on(camera_end);
    let (clock, start) = clock();
    (emu, ViscaPtz::over_stream(host_end, config, clock).unwrap(), start)
}

async fn udp(
    options: EmulatorOptions,
    config: impl FnOnce(&str) -> ViscaConfig,
) -> (ViscaEmulator, ViscaPtz, Instant) {
    let emu = ViscaEmulator::new(options);
    let address = emu.open(&Endpoint::Udp("127.0.0.1:0".into())).await.unwrap();
    let (clock, start) = clock();
    let ptz = ViscaPtz::spawn(config(&address), clock).unwrap();
    (emu, ptz, start)
}

/// Polls the driver into `samples` until `done` holds, for up to `secs` of tokio time.
async fn until(
    what: &str,
    secs: f64,
    ptz: &mut ViscaPtz,
    samples: &mut Vec<PanSample>,
    mut done: impl FnMut(&ViscaPtz, &[PanSample]) -> bool,
) {
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    loop {
        samples.extend(ptz.poll().unwrap_or_else(|e| panic!("{what}: {e}")));
        if done(ptz, samples) {
            return;
        }
        assert!(Instant::now() < deadline, "{what}: not within {secs} s; {:?}", ptz.status());
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The driver's error, once it fails (within `secs`).
async fn failure(ptz: &mut ViscaPtz, secs: f64) -> DriverError {
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    loop {
        if let Err(e) = ptz.poll() {
            return e;
        }
        assert!(Instant::now() < deadline, "still running: {:?}", ptz.status());
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn near_deg(s: Option<&PanSample>, deg: f64) -> bool {
    s.is_some_and(|s| (s.pan_rad.to_degrees() - deg).abs() < 0.2)
}

fn motion_commands(requests: &[Vec<u8>]) -> Vec<&Vec<u8>> {
    requests.iter().filter(|r| r.get(1..4) == Some(&[0x01, 0x06, 0x02][..])).collect()
}

#[test]
fn pan_codes_are_clamped_and_the_sign_flips() {
    let d30 = config("serial:///dev/x", ViscaModel::EviD30);
    // η = +30° is 30° to the left: a negative VISCA code.
    assert_eq!(d30.pan_code(30f64.to_radians()), -264);
    assert!((d30.pan_rad(-264).to_degrees() - 30.0).abs() < 1e-9);
    // The scenario's limits first …
    assert_eq!(d30.pan_code(80f64.to_radians()), -396);
    assert_eq!(d30.pan_code(-80f64.to_radians()), 396);
    // … then the model's range.
    let wide = PanUnit { min_pan_rad: -3.0, max_pan_rad: 3.0 };
    let d30 = ViscaConfig::new("serial:///dev/x", ViscaModel::EviD30, wide, 1.0);
    assert_eq!(d30.pan_code(150f64.to_radians()), -880);
    let d70 = ViscaConfig::new("udp://cam", ViscaModel::EviD70, wide, 1.0);
    assert_eq!(d70.pan_code(-175f64.to_radians()), 2267);
    // 30 °/s on a D30: VV 9; the tilt's 2.5 °/s steps: WW 12.
    assert_eq!(config("serial:///dev/x", ViscaModel::EviD30).speeds(), (9, 12, true));
    assert!(matches!(
        ViscaPtz::spawn(
            ViscaConfig { camera: 9, ..config("serial:///dev/x", ViscaModel::EviD30) },
            clock().0
        ),
        Err(ViscaError::Config(_))
    ));
    assert!(matches!(
        ViscaPtz::spawn(config("tcp://cam:5678", ViscaModel::EviD30), clock().0),
        Err(ViscaError::Address(_))
    ));
    // Outside a tokio runtime: an error, not a panic.
    let e = ViscaPtz::spawn(config("udp://127.0.0.1:52381", ViscaModel::EviD30), clock().0).err();
    assert!(matches!(&e, Some(ViscaError::Config(m)) if m.contains("runtime")), "{e:?}");
}

#[tokio::test(start_paused = true)]
async fn serial_opens_reads_the_version_and_pans_at_the_configured_rate_within_the_limits() {
    let (emu, mut ptz, _) =
        serial(EmulatorOptions::new(ViscaModel::EviD30), config("pipe", ViscaModel::EviD30));
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    let snap = emu.snapshot();
    assert_eq!(
        snap.requests[..3],
        [codec::address_set(), codec::if_clear_broadcast(), codec::version_inq(1)]
    );
    let status = ptz.status();
    assert_eq!(status.version, Some(Version { vendor: 0x0020, model: 0x0402, rom: 0x0100, max_socket: 2 }));
    assert_eq!(status.cameras_on_ring, Some(1));
    assert!(ptz.notices().is_empty());
    // 30° to the left.
    ptz.command_pan(30f64.to_radians()).unwrap();
    until("pan 30°", 5.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), 30.0)).await;
    let snap = emu.snapshot();
    assert_eq!(snap.pan_code, -264, "to the left is negative in VISCA");
    let sent = motion_commands(&snap.requests);
    assert_eq!(sent.len(), 1);
    assert_eq!(sent[0][4], 9, "VV 9 is 30 °/s on a D30");
    // The rate between samples stays within 30 °/s (plus a code's quantisation over 50 ms) and
    // the move took about a second.
    let rates: Vec<f64> = samples
        .windows(2)
        .map(|w| (w[1].pan_rad - w[0].pan_rad).to_degrees() / ((w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9))
        .collect();
    let fastest = rates.iter().cloned().fold(0.0, f64::max);
    assert!(fastest <= 30.0 + 2.5 && fastest > 25.0, "{fastest} °/s; {rates:?}");
    let moving = samples.iter().filter(|s| s.pan_rad > 0.01 && s.pan_rad < 29.9f64.to_radians()).count();
    assert!((17..=22).contains(&moving), "{moving} samples while moving");
    // Beyond the scenario's limit: the camera stops at 45°.
    ptz.command_pan(80f64.to_radians()).unwrap();
    until("pan 45°", 5.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), 45.0)).await;
    assert_eq!(emu.snapshot().pan_code, -396);
    until("completions", 1.0, &mut ptz, &mut samples, |p, _| p.status().stats.completions == 2).await;
    assert!(ptz.notices().is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_target_that_changes_while_one_executes_goes_out_after_the_ack_and_no_flood() {
    let (emu, mut ptz, _) =
        serial(EmulatorOptions::new(ViscaModel::EviD30), config("pipe", ViscaModel::EviD30));
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    // A gaze that moves on every poll, faster than the unit can follow.
    for i in 1..=40 {
        ptz.command_pan((i as f64).to_radians()).unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
        samples.extend(ptz.poll().unwrap());
    }
    until("pan 40°", 5.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), 40.0)).await;
    let snap = emu.snapshot();
    // Never a third command while two execute: no "buffer full", and fewer commands than targets.
    assert_eq!(snap.camera.errors.get(&0x03), None, "{:?}", snap.camera.errors);
    let sent = motion_commands(&snap.requests).len();
    assert!(sent < 40, "{sent} commands for 40 targets");
    assert!(ptz.notices().is_empty());
}

#[tokio::test(start_paused = true)]
async fn samples_are_stamped_at_the_midpoint_of_inquiry_and_reply_less_the_latency() {
    let options = EmulatorOptions {
        transit_delay: Duration::from_millis(40),
        ..EmulatorOptions::new(ViscaModel::EviD70)
    };
    let config = ViscaConfig {
        latency_ns: 5_000_000,
        reply_timeout: Duration::from_millis(300),
        ..config("pipe", ViscaModel::EviD70)
    };
    let (emu, mut ptz, start) = serial(options, config);
    let mut samples = Vec::new();
    ptz.command_pan(-20f64.to_radians()).unwrap();
    until("samples", 5.0, &mut ptz, &mut samples, |_, s| s.len() >= 8).await;
    let reads: Vec<(i64, i16)> = emu
        .snapshot()
        .camera
        .position_reads
        .iter()
        .map(|(at, code)| (at.duration_since(start).as_nanos() as i64, *code))
        .collect();
    assert!(reads.len() >= samples.len());
    // Each request travels 40 ms, the camera reads its position, the reply travels 40 ms.
    for (s, (read_ns, code)) in samples.iter().zip(&reads) {
        assert_eq!(s.stamp_ns, read_ns - 5_000_000, "{samples:?} vs {reads:?}");
        assert_eq!(s.pan_rad, -ViscaModel::EviD70.pan().deg(*code).to_radians());
    }
}

#[tokio::test(start_paused = true)]
async fn serial_refusals_are_notices_a_syntax_error_is_a_fault_silence_a_timeout_a_closed_line_a_disconnect()
{
    let (emu, mut ptz, _) =
        serial(EmulatorOptions::new(ViscaModel::EviD30), config("pipe", ViscaModel::EviD30));
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    // Not executable: a notice; the next target goes through.
    emu.refuse_next(1, CameraError::NotExecutable);
    ptz.command_pan(10f64.to_radians()).unwrap();
    until("refusal", 2.0, &mut ptz, &mut samples, |p, _| p.status().stats.camera_errors == 1).await;
    let notices = ptz.notices();
    assert!(notices.iter().any(|n| n.contains("not executable")), "{notices:?}");
    ptz.command_pan(12f64.to_radians()).unwrap();
    until("pan 12°", 3.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), 12.0)).await;
    // Buffer full: a notice, and the same target is sent again.
    emu.refuse_next(1, CameraError::BufferFull);
    ptz.command_pan(-5f64.to_radians()).unwrap();
    until("pan −5°", 3.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), -5.0)).await;
    assert!(ptz.notices().iter().any(|n| n.contains("buffer full")));
    // Garbage on the line is counted and skipped.
    emu.send_garbage();
    until("garbage", 1.0, &mut ptz, &mut samples, |p, _| p.status().stats.bad_input >= 2).await;
    // A syntax error on our own command is a bug: the driver fails.
    emu.refuse_next(1, CameraError::Syntax);
    ptz.command_pan(0.0).unwrap();
    let e = failure(&mut ptz, 2.0).await;
    assert!(matches!(&e, DriverError::Fault(m) if m.contains("syntax")), "{e}");

    let (emu, mut ptz, _) =
        serial(EmulatorOptions::new(ViscaModel::EviD30), config("pipe", ViscaModel::EviD30));
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    emu.set_silent(true);
    let e = failure(&mut ptz, 2.0).await;
    assert!(matches!(&e, DriverError::Timeout(m) if m.contains("Pan-tiltPosInq")), "{e}");
    assert_eq!(ptz.status().stats.retransmits, 0, "a serial line does not retransmit");

    let (emu, mut ptz, _) =
        serial(EmulatorOptions::new(ViscaModel::EviD30), config("pipe", ViscaModel::EviD30));
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    drop(emu);
    let e = failure(&mut ptz, 2.0).await;
    assert!(matches!(&e, DriverError::Disconnected(_)), "{e}");
}

#[tokio::test(start_paused = true)]
async fn over_ip_reset_then_sequence_numbers_from_one_and_the_sheets_d70_move() {
    let (emu, mut ptz, _) = udp(EmulatorOptions::new(ViscaModel::EviD70), |a| ViscaConfig {
        tilt_rad: -10f64.to_radians(),
        max_pan_rate_rad_s: 1000f64.to_radians(),
        min_pan_rad: -3.0,
        max_pan_rad: 3.0,
        ..config(a, ViscaModel::EviD70)
    })
    .await;
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| s.len() >= 2).await;
    assert_eq!(ptz.status().version.map(|v| v.model), Some(0x040E));
    // 90° to the right (η = −90°), tilt −10°.
    ptz.command_pan(-90f64.to_radians()).unwrap();
    until("pan −90°", 5.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), -90.0)).await;
    let snap = emu.snapshot();
    assert_eq!(snap.resets, 1);
    let n = snap.seqs.len() as u32;
    assert_eq!(snap.seqs, (1..=n).collect::<Vec<u32>>(), "one number per message from 1");
    let sent = motion_commands(&snap.requests);
    assert_eq!(sent.len(), 1);
    // The sheet's frame but for the tilt speed (the fastest the D70 has, 17, as 1000 °/s is allowed).
    assert_eq!(
        sent[0],
        &[0x81, 0x01, 0x06, 0x02, 0x18, 0x17, 0x00, 0x04, 0x0B, 0x00, 0x0F, 0x0F, 0x07, 0x0B, 0xFF]
    );
    assert_eq!((snap.pan_code, snap.tilt_code), (1200, -133));
    assert!(ptz.notices().is_empty());
}

#[tokio::test(start_paused = true)]
async fn over_ip_a_lost_ack_is_retransmitted_with_the_same_seq_and_the_move_runs_once() {
    let (emu, mut ptz, _) =
        udp(EmulatorOptions::new(ViscaModel::EviD30), |a| config(a, ViscaModel::EviD30)).await;
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    emu.drop_acks(1);
    ptz.command_pan(20f64.to_radians()).unwrap();
    until("pan 20°", 5.0, &mut ptz, &mut samples, |_, s| near_deg(s.last(), 20.0)).await;
    until("completion", 1.0, &mut ptz, &mut samples, |p, _| p.status().stats.completions == 1).await;
    let snap = emu.snapshot();
    assert_eq!(snap.camera.motion_commands, 1, "executed once");
    assert_eq!((snap.replies_dropped, snap.repeated_seqs), (1, 1));
    // The retransmission carried the same number: it is in the log once, answered 0F 01.
    let stats = ptz.status().stats;
    assert_eq!((stats.retransmits, stats.sequence_errors, stats.stale_replies), (1, 1, 0), "{stats:?}");
    assert!(ptz.notices().iter().any(|n| n.contains("sent again")));
    // A lost position reply: the retransmission learns it was served; no sample, no failure.
    let before = ptz.status().stats.samples;
    emu.drop_replies(1);
    until("lost reply", 2.0, &mut ptz, &mut samples, |p, _| p.status().stats.sequence_errors == 2).await;
    until("samples again", 1.0, &mut ptz, &mut samples, |p, _| p.status().stats.samples > before + 3).await;
    assert!(ptz.notices().iter().any(|n| n.contains("lost")));
}

#[tokio::test(start_paused = true)]
async fn over_ip_garbage_and_foreign_datagrams_are_counted_and_silence_is_a_timeout() {
    let (emu, mut ptz, _) =
        udp(EmulatorOptions::new(ViscaModel::EviD100), |a| config(a, ViscaModel::EviD100)).await;
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    // The D100's version reply carries no model ID we know: no complaint about it.
    assert!(ptz.notices().is_empty());
    emu.send_garbage();
    let stranger = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let driver = emu.snapshot().udp_peer.unwrap();
    let reply = super::ip::Datagram::new(super::ip::PayloadType::Reply, 2, vec![0x90, 0x41, 0xFF]);
    stranger.send_to(&reply.encode().unwrap(), driver).await.unwrap();
    until("counted", 2.0, &mut ptz, &mut samples, |p, _| {
        let s = p.status().stats;
        s.bad_input >= 2 && s.stale_replies >= 1 && s.foreign_datagrams == 1
    })
    .await;
    let count = samples.len();
    until("samples go on", 1.0, &mut ptz, &mut samples, |_, s| s.len() > count + 3).await;
    // Silence: sent three times in all, then a timeout.
    emu.set_silent(true);
    let e = failure(&mut ptz, 3.0).await;
    assert!(matches!(&e, DriverError::Timeout(m) if m.contains("3 tries")), "{e}");
    assert_eq!(ptz.status().stats.retransmits, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_camera_on_a_serial_line_opens_and_pans() {
    let emu = ViscaEmulator::new(EmulatorOptions::new(ViscaModel::EviD100));
    let address = emu.open(&Endpoint::SerialPty).await.unwrap();
    assert!(address.starts_with("serial:///dev/") && address.ends_with("?baud=9600"), "{address}");
    let (clock, _) = clock();
    // A real pty on the real clock: a reply may take longer than the 200 ms default on a loaded
    // machine (this test is about the line, not its timing; the timeouts are tested on a pipe).
    let patient =
        ViscaConfig { reply_timeout: Duration::from_secs(2), ..config(&address, ViscaModel::EviD100) };
    let mut ptz = ViscaPtz::spawn(patient, clock).unwrap();
    let mut samples = Vec::new();
    until("open", 20.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    assert_eq!(ptz.status().version.map(|v| v.max_socket), Some(2));
    ptz.command_pan(-15f64.to_radians()).unwrap();
    until("pan −15°", 20.0, &mut ptz, &mut samples, |p, _| p.status().pan_code == Some(216)).await;
    assert!(near_deg(samples.last(), -15.0), "15° to the right on a D100: {:?}", samples.last());
    assert_eq!(emu.snapshot().pan_code, 216);
    // A device that is not there.
    let mut missing =
        ViscaPtz::spawn(config("serial:///dev/no-such-tty", ViscaModel::EviD30), clock_only()).unwrap();
    let e = failure(&mut missing, 2.0).await;
    assert!(matches!(&e, DriverError::Disconnected(m) if m.contains("/dev/no-such-tty")), "{e}");
}

fn clock_only() -> Arc<dyn Clock> {
    clock().0
}

#[tokio::test(start_paused = true)]
async fn a_camera_that_is_not_the_configured_model_is_a_notice() {
    let (_emu, mut ptz, _) =
        serial(EmulatorOptions::new(ViscaModel::EviD70), config("pipe", ViscaModel::EviD30));
    let mut samples = Vec::new();
    until("open", 2.0, &mut ptz, &mut samples, |_, s| !s.is_empty()).await;
    let notices = ptz.notices();
    assert!(notices.iter().any(|n| n.contains("model 040E, not a Sony evi-d30 (0402)")), "{notices:?}");
}

/// Reads from `stream` until `want` bytes came (or a second of tokio time passed).
async fn read_n(stream: &mut (impl tokio::io::AsyncRead + Unpin), want: usize) -> Vec<u8> {
    use tokio::io::AsyncReadExt;
    let mut got = Vec::new();
    let mut buf = [0u8; 64];
    while got.len() < want {
        match tokio::time::timeout(Duration::from_secs(1), stream.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => got.extend_from_slice(&buf[..n]),
            _ => break,
        }
    }
    got
}

#[tokio::test(start_paused = true)]
async fn the_emulator_answers_bad_packets_per_the_checklist() {
    use tokio::io::AsyncWriteExt;
    let emu = ViscaEmulator::new(EmulatorOptions::new(ViscaModel::EviD30));
    let (camera_end, mut host) = tokio::io::duplex(256);
    emu.serve_on(camera_end);
    // Too long (17 bytes to the terminator): 01. Unknown: 02. Third motion command: 03.
    let mut long = vec![0x81, 0x01];
    long.extend([0x00; 14]);
    long.push(0xFF);
    host.write_all(&long).await.unwrap();
    assert_eq!(read_n(&mut host, 4).await, [0x90, 0x60, 0x01, 0xFF]);
    host.write_all(&[0x81, 0x01, 0x06, 0x77, 0xFF]).await.unwrap();
    assert_eq!(read_n(&mut host, 4).await, [0x90, 0x60, 0x02, 0xFF]);
    let far = codec::absolute_position(1, 1, 1, 800, 0);
    for _ in 0..3 {
        host.write_all(&far).await.unwrap();
    }
    assert_eq!(read_n(&mut host, 10).await, [0x90, 0x41, 0xFF, 0x90, 0x42, 0xFF, 0x90, 0x60, 0x03, 0xFF]);

    // Over IP: RESET is acknowledged, the sequence number is copied, a repeat is not executed.
    use super::ip::{Datagram, PayloadType};
    let addr = emu.bind_udp("127.0.0.1:0").await.unwrap();
    let udp = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let exchange = |bytes: Vec<u8>| {
        let udp = &udp;
        async move {
            udp.send_to(&bytes, addr).await.unwrap();
            let mut buf = [0u8; 64];
            let (n, _) =
                tokio::time::timeout(Duration::from_secs(1), udp.recv_from(&mut buf)).await.unwrap().unwrap();
            Datagram::decode(&buf[..n]).unwrap()
        }
    };
    let reset = Datagram::new(PayloadType::Control, 0, [0x01]).encode().unwrap();
    assert_eq!(exchange(reset).await, Datagram::new(PayloadType::ControlReply, 0, [0x01]));
    let inq = Datagram::new(PayloadType::Inquiry, 1, codec::max_speed_inq(1)).encode().unwrap();
    assert_eq!(
        exchange(inq.clone()).await,
        Datagram::new(PayloadType::Reply, 1, [0x90, 0x50, 0x18, 0x14, 0xFF])
    );
    assert_eq!(exchange(inq).await, Datagram::new(PayloadType::Control, 1, [0x0F, 0x01]));
    assert_eq!(exchange(vec![0x01, 0x00, 0x00, 0x09]).await.payload, [0x0F, 0x02]);
    let snap = emu.snapshot();
    assert_eq!(
        (snap.resets, snap.repeated_seqs, snap.bad_datagrams, snap.camera.motion_commands),
        (1, 1, 1, 2)
    );
}
