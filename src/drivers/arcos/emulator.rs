//! A small ARCOS server for tests: it answers the handshake, sends SIPs every 100 ms from its own
//! kinematics, obeys ENABLE, VEL, RVEL, VEL2, STOP and SETO, stops the motors when no command came
//! for its watchdog time (as ARCOS does), logs every command, and on request drops its
//! connections, restarts with fresh position counters (a power cycle), pauses its SIPs, sends
//! corrupt packets or garbage, and reports only the sonars that fired (a few per SIP, like a real
//! ring).
//!
//! The robot's true pose (`x_mm`, `y_mm`, `th_rad`) and its odometry differ by the odometry's
//! origin: the SIPs report the pose relative to where the odometry was last reset (start, SETO or
//! a restart).
//!
//! Like MobileSim it also serves a laser and SIMSTAT in-band (see [`super::emulator_world`]): the
//! laser raycasts `EmulatorOptions::columns` from the true pose.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

use super::client::cmd;
use super::codec::{frame, int_arg, Decoder};
use super::emulator_world::{self as world, SimDevices};
use super::sip::{PlatformParams, Sip};
use nalgebra::Vector3;
use rand::SeedableRng;

use crate::model::angle::wrap_angle;
use crate::model::motion::{arc_step, ArcInput};
use crate::sync::lock;

#[derive(Debug, Clone)]
pub struct EmulatorOptions {
    pub platform: PlatformParams,
    pub name: String,
    pub subclass: String,
    /// Where the robot starts (mm, mm, rad), in its own odometry frame.
    pub start: (f64, f64, f64),
    pub wheel_base_mm: f64,
    pub sip_period: Duration,
    /// The range every sonar reports (mm).
    pub sonar_range_mm: u16,
    /// Sonars reported per SIP, in firing order (`None`: all of them in every SIP).
    pub sonars_per_sip: Option<usize>,
    /// No command for this long stops the motors (ARCOS's default is 2 s).
    pub watchdog: Duration,
    /// The firmware's top wheel speed (mm/s): faster commands are capped, as ARCOS does.
    pub max_speed_mm_s: f64,
    /// The world the in-band laser sees: columns (x mm, y mm, radius mm) in the true frame (the
    /// landmarks and the other robots' bodies).
    pub columns: Vec<(f64, f64, f64)>,
    /// The laser's range noise σ (mm) and its range (mm; sent when a beam hits nothing).
    pub laser_sigma_mm: f64,
    pub laser_max_range_mm: f64,
    /// Seeds the laser noise (each connection starts the same sequence).
    pub seed: u64,
}

impl EmulatorOptions {
    pub fn amigo() -> Self {
        Self {
            platform: PlatformParams::amigo(),
            name: "emulator".into(),
            subclass: "amigo".into(),
            start: (0.0, 0.0, 0.0),
            wheel_base_mm: 280.0,
            sip_period: Duration::from_secs_f64(1.0 / super::sip::SIP_RATE_HZ),
            sonar_range_mm: 1200,
            sonars_per_sip: None,
            watchdog: Duration::from_secs(2),
            max_speed_mm_s: 750.0,
            columns: Vec::new(),
            laser_sigma_mm: 0.0,
            laser_max_range_mm: 32_000.0,
            seed: 1,
        }
    }
}

/// The emulated robot, shared with the test.
#[derive(Debug, Clone, Default)]
pub struct EmuState {
    pub x_mm: f64,
    pub y_mm: f64,
    pub th_rad: f64,
    pub v_mm_s: f64,
    pub w_rad_s: f64,
    /// Wheel speeds from VEL2 (mm/s), which override VEL/RVEL until the next of those.
    pub wheels: Option<(f64, f64)>,
    pub enabled: bool,
    /// Every command received: (id, integer argument).
    pub commands: Vec<(u8, Option<i32>)>,
    pub connections: u32,
    pub sips_sent: u64,
    /// Conditions the SIPs report: wheels stalled, emergency stop (the robot does not move), and
    /// the battery in decivolts (0: 12.8 V).
    pub stalled: bool,
    pub estop: bool,
    pub battery_dv: u8,
    /// Where the odometry's zero is, in the true frame (mm, mm, rad).
    pub odometry_origin: (f64, f64, f64),
    /// Corrupt SIPs sent (bad checksums).
    pub corrupted: u64,
    /// The watchdog stopped the motors (until the next motion command).
    pub watchdog_stopped: bool,
    /// Connections refused (closed at once) while the robot was unreachable.
    pub refused: u32,
    /// The in-band laser and SIMSTAT.
    pub sim: SimDevices,
    drop_now: bool,
    garbage_now: bool,
    corrupt_next: u32,
    /// Cycles still to hold back and send with a later one ([`Emulator::hold_sips`]).
    hold_next: u32,
    refuse_until: Option<tokio::time::Instant>,
    paused_until: Option<tokio::time::Instant>,
    last_command_at: Option<tokio::time::Instant>,
    next_sonar: usize,
}

pub struct Emulator {
    addr: SocketAddr,
    options: EmulatorOptions,
    state: Arc<Mutex<EmuState>>,
    task: tokio::task::JoinHandle<()>,
}

impl Emulator {
    /// Listens on 127.0.0.1 (a free port).
    pub async fn start(options: EmulatorOptions) -> std::io::Result<Emulator> {
        Self::start_on("127.0.0.1:0", options).await
    }

    /// Listens on `bind` (e.g. `127.0.0.1:8101`, where MobileSim would).
    pub async fn start_on(bind: &str, options: EmulatorOptions) -> std::io::Result<Emulator> {
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let addr = listener.local_addr()?;
        let (x, y, th) = options.start;
        let state = Arc::new(Mutex::new(EmuState { x_mm: x, y_mm: y, th_rad: th, ..EmuState::default() }));
        let (s, o) = (state.clone(), options.clone());
        let task = tokio::spawn(async move {
            while let Ok((stream, _)) = listener.accept().await {
                let mut state = lock(&s);
                if state.refuse_until.is_some_and(|t| tokio::time::Instant::now() < t) {
                    state.refused += 1;
                    continue;
                }
                state.connections += 1;
                drop(state);
                tokio::spawn(serve(stream, o.clone(), s.clone()));
            }
        });
        Ok(Emulator { addr, options, state, task })
    }

    /// Serves one more connection on any byte stream (a serial line, say), on the same robot.
    pub fn serve_on<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(&self, stream: S) {
        lock(&self.state).connections += 1;
        tokio::spawn(serve(stream, self.options.clone(), self.state.clone()));
    }

    pub fn address(&self) -> String {
        format!("tcp://{}", self.addr)
    }

    pub fn state(&self) -> EmuState {
        lock(&self.state).clone()
    }

    /// Closes every open connection at its next tick.
    pub fn drop_connections(&self) {
        lock(&self.state).drop_now = true;
    }

    /// Sets what the SIPs report: stall, e-stop, battery (decivolts).
    pub fn set_conditions(&self, stalled: bool, estop: bool, battery_dv: u8) {
        let mut s = lock(&self.state);
        (s.stalled, s.estop, s.battery_dv) = (stalled, estop, battery_dv);
    }

    /// Sends a burst of junk bytes (and a corrupt packet) at the next tick.
    pub fn send_garbage(&self) {
        lock(&self.state).garbage_now = true;
    }

    /// A power cycle: every connection drops, and the position counters and heading start again
    /// from zero where the robot stands.
    pub fn restart(&self) {
        let mut s = lock(&self.state);
        s.drop_now = true;
        s.odometry_origin = (s.x_mm, s.y_mm, s.th_rad);
        (s.v_mm_s, s.w_rad_s, s.wheels, s.enabled) = (0.0, 0.0, None, false);
    }

    /// The robot is unreachable for `duration` (out of radio range): every connection drops now
    /// and new ones are closed at once until then. The robot keeps what it was doing until its
    /// watchdog stops it.
    pub fn outage(&self, duration: Duration) {
        let mut s = lock(&self.state);
        s.drop_now = true;
        s.refuse_until = Some(tokio::time::Instant::now() + duration);
    }

    /// Sends no SIP for `duration` (the connection stays open; the robot keeps moving).
    pub fn pause(&self, duration: Duration) {
        lock(&self.state).paused_until = Some(tokio::time::Instant::now() + duration);
    }

    /// Sends the next `n` SIPs with a bad checksum.
    pub fn corrupt_sips(&self, n: u32) {
        lock(&self.state).corrupt_next = n;
    }

    /// Holds the next `n` cycles back and sends them with the one after, in one write: what a
    /// host receives when it read late (busy, or behind a serial adapter's buffer), several SIPs
    /// at once.
    pub fn hold_sips(&self, n: u32) {
        lock(&self.state).hold_next = n;
    }

    /// Sends the next `n` laser packets with a bad checksum (their readings are listed in
    /// `EmuState::sim.corrupted_laser`).
    pub fn corrupt_laser_packets(&self, n: u32) {
        lock(&self.state).sim.corrupt_laser_next = n;
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn integrate(s: &mut EmuState, dt: f64, o: &EmulatorOptions) {
    let now = tokio::time::Instant::now();
    if s.last_command_at.is_some_and(|t| now - t > o.watchdog) && !s.watchdog_stopped {
        s.watchdog_stopped = true;
        (s.v_mm_s, s.w_rad_s, s.wheels) = (0.0, 0.0, None);
    }
    if !s.enabled || s.estop {
        return;
    }
    let wheel_base_mm = o.wheel_base_mm;
    let (l, r) = wheel_speeds(s, o);
    let (v, w) = (0.5 * (l + r), (r - l) / wheel_base_mm);
    // The robot drives the exact arc of eq. 5 (in mm: the model is linear in distance).
    let pose = Vector3::new(s.x_mm, s.y_mm, s.th_rad);
    let next = arc_step(&pose, &ArcInput { distance_m: v * dt, turn_rad: w * dt });
    (s.x_mm, s.y_mm, s.th_rad) = (next.x, next.y, wrap_angle(next.z));
}

/// The wheel speeds (mm/s) the robot drives: VEL2's, or VEL/RVEL's, capped at the top speed (both
/// scaled so that the arc is kept).
fn wheel_speeds(s: &EmuState, o: &EmulatorOptions) -> (f64, f64) {
    let (l, r) = match s.wheels {
        Some(w) => w,
        None => (s.v_mm_s - 0.5 * s.w_rad_s * o.wheel_base_mm, s.v_mm_s + 0.5 * s.w_rad_s * o.wheel_base_mm),
    };
    let peak = l.abs().max(r.abs());
    let k = if peak > o.max_speed_mm_s { o.max_speed_mm_s / peak } else { 1.0 };
    (l * k, r * k)
}

/// The pose the robot's odometry reports: its true pose relative to the odometry's origin.
pub(super) fn odometry_of(s: &EmuState) -> (f64, f64, f64) {
    let (ox, oy, oth) = s.odometry_origin;
    let (dx, dy) = (s.x_mm - ox, s.y_mm - oy);
    let (c, sn) = (oth.cos(), oth.sin());
    (c * dx + sn * dy, -sn * dx + c * dy, wrap_angle(s.th_rad - oth))
}

fn sip_of(s: &mut EmuState, o: &EmulatorOptions) -> Vec<u8> {
    let p = &o.platform;
    let count = |mm: f64| ((mm / p.dist_conv_mm).round() as i64).rem_euclid(0x8000) as u16;
    let (x_mm, y_mm, th_rad) = odometry_of(s);
    let n = p.sonars.len();
    let fired: Vec<u8> = match o.sonars_per_sip {
        None => (0..n as u8).collect(),
        Some(k) => {
            let first = s.next_sonar;
            s.next_sonar = (first + k.max(1)) % n.max(1);
            (0..k.min(n)).map(|j| ((first + j) % n) as u8).collect()
        }
    };
    let (l, r) = if s.enabled && !s.estop { wheel_speeds(s, o) } else { (0.0, 0.0) };
    let vel = |mm_s: f64| (mm_s / p.vel_conv).round().clamp(-32768.0, 32767.0) as i16;
    Sip {
        moving: s.enabled && (l != 0.0 || r != 0.0),
        x_count: count(x_mm),
        y_count: count(y_mm),
        heading_count: (th_rad / p.angle_conv_rad).round() as i16,
        left_vel: vel(l),
        right_vel: vel(r),
        battery_dv: if s.battery_dv == 0 { 128 } else { s.battery_dv },
        stall_bumpers: if s.stalled { 0x0101 } else { 0 },
        flags: u16::from(s.enabled) | if s.estop { 0x0020 } else { 0 },
        sonars: fired.into_iter().map(|i| (i, (o.sonar_range_mm as f64 / p.range_conv_mm) as u16)).collect(),
        ..Sip::default()
    }
    .encode()
}

async fn serve<S: AsyncRead + AsyncWrite + Unpin>(
    mut stream: S,
    o: EmulatorOptions,
    state: Arc<Mutex<EmuState>>,
) {
    let mut decoder = Decoder::default();
    let (mut synced, mut opened) = (false, false);
    let mut buf = [0u8; 512];
    let mut tick = tokio::time::interval(o.sip_period);
    let mut last = tokio::time::Instant::now();
    let mut held: Vec<u8> = Vec::new();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(o.seed);
    loop {
        tokio::select! {
            n = stream.read(&mut buf) => {
                let n = match n {
                    Ok(n) => n,
                    // A pseudo-terminal's master reads EIO while nothing holds the other end open:
                    // the cable is not plugged in yet.
                    Err(e) if e.raw_os_error() == Some(5) && !opened => {
                        tokio::time::sleep(Duration::from_millis(10)).await;
                        continue;
                    }
                    Err(_) => return,
                };
                if n == 0 {
                    return;
                }
                decoder.push(&buf[..n]);
                while let Some(p) = decoder.next_packet() {
                    let arg = int_arg(&p.data);
                    let reply = {
                        let mut s = lock(&state);
                        s.commands.push((p.id, arg));
                        s.last_command_at = Some(tokio::time::Instant::now());
                        if matches!(p.id, cmd::VEL | cmd::RVEL | cmd::VEL2) {
                            s.watchdog_stopped = false;
                        }
                        match (p.id, arg) {
                            // SYNC0 and SYNC1 are echoed (OPEN, id 1 with no data after SYNC2, opens).
                            (0 | 1, _) if !synced && p.data.is_empty() => {
                                Some(frame(p.id, &[]))
                            }
                            (2, None) if !opened => {
                                synced = true;
                                let mut data = Vec::new();
                                for part in [o.name.as_str(), "Pioneer", o.subclass.as_str()] {
                                    data.extend_from_slice(part.as_bytes());
                                    data.push(0);
                                }
                                Some(frame(2, &data))
                            }
                            (cmd::ENABLE, Some(v)) => {
                                s.enabled = v != 0;
                                None
                            }
                            (cmd::VEL, Some(v)) => {
                                s.v_mm_s = v as f64;
                                s.wheels = None;
                                None
                            }
                            (cmd::RVEL, Some(v)) => {
                                s.w_rad_s = (v as f64).to_radians();
                                s.wheels = None;
                                None
                            }
                            (cmd::VEL2, Some(v)) => {
                                let (hi, lo) = (((v >> 8) & 0xFF) as u8 as i8, (v & 0xFF) as u8 as i8);
                                let d = o.platform.vel2_divisor;
                                s.wheels = Some((hi as f64 * d, lo as f64 * d));
                                None
                            }
                            (cmd::STOP, _) => {
                                (s.v_mm_s, s.w_rad_s, s.wheels) = (0.0, 0.0, None);
                                None
                            }
                            (cmd::SETO, _) => {
                                s.odometry_origin = (s.x_mm, s.y_mm, s.th_rad);
                                None
                            }
                            (cmd::CLOSE, _) if opened => return,
                            (230..=233 | 237, _) => world::command(&mut s, &o, p.id, arg),
                            _ => None,
                        }
                    };
                    if p.id == cmd::OPEN && p.data.is_empty() && synced {
                        opened = true;
                    }
                    if let Some(r) = reply {
                        if stream.write_all(&r).await.is_err() {
                            return;
                        }
                    }
                }
            }
            _ = tick.tick() => {
                let now = tokio::time::Instant::now();
                let dt = (now - last).as_secs_f64();
                last = now;
                let (packet, drop_now, garbage, hold) = {
                    let mut s = lock(&state);
                    integrate(&mut s, dt, &o);
                    let drop_now = std::mem::take(&mut s.drop_now);
                    let garbage = std::mem::take(&mut s.garbage_now);
                    let paused = s.paused_until.is_some_and(|t| now < t);
                    let packet = (opened && !paused).then(|| {
                        s.sips_sent += 1;
                        let mut cycle = world::before_sip(&mut s, &o, (dt * 1e3).round() as u16);
                        let mut sip = sip_of(&mut s, &o);
                        if s.corrupt_next > 0 {
                            s.corrupt_next -= 1;
                            s.corrupted += 1;
                            if let Some(last) = sip.last_mut() {
                                *last ^= 0x5A;
                            }
                        }
                        cycle.extend_from_slice(&sip);
                        cycle.extend_from_slice(&world::after_sip(&mut s, &o, &mut rng));
                        cycle
                    });
                    let hold = packet.is_some() && s.hold_next > 0;
                    if hold {
                        s.hold_next -= 1;
                    }
                    (packet, drop_now, garbage, hold)
                };
                if drop_now {
                    return;
                }
                if garbage {
                    let mut junk = vec![0xFA, 0x00, 0xFB, 0xFA, 0xFB, 0x05, 0x33, 1, 2, 9, 9, 0x17, 0x42];
                    junk.extend((0..64u8).map(|i| i.wrapping_mul(37)));
                    if stream.write_all(&junk).await.is_err() {
                        return;
                    }
                }
                if let Some(p) = packet {
                    held.extend_from_slice(&p);
                    if !hold && stream.write_all(&std::mem::take(&mut held)).await.is_err() {
                        return;
                    }
                }
            }
        }
    }
}
