//! A small ARCOS server for tests: it answers the handshake, sends SIPs every 100 ms from its own
//! kinematics, obeys ENABLE, VEL, RVEL, VEL2, STOP and SETO, stops the motors when no command came
//! for its watchdog time (as ARCOS does), logs every command, and on request drops its
//! connections, restarts with fresh position counters (a power cycle), pauses its SIPs, sends
//! corrupt packets or garbage, and reports only the sonars that fired (a few per SIP, like a real
//! ring).
//!
//! The robot's true pose (`x_mm`, `y_mm`, `th_rad`) and its odometry are kept apart: the SIPs
//! report the odometry, integrated from where it was last reset (start, SETO or a restart) with
//! the encoders' scale errors and the firmware's idea of the wheel base (`odometry_scale_error`,
//! `odometry_base_mm`: none by default), so a robot's dead reckoning drifts from its truth as a
//! real one's does.
//!
//! Like MobileSim it also serves a laser and SIMSTAT in-band (see [`super::emulator_world`]): the
//! laser raycasts `EmulatorOptions::columns` from the true pose, and so do the sonars.
//!
//! Like MobileSim with several robots, [`Emulator::start_fleet`] serves robots side by side in one
//! world, one per port: each one's laser and sonars also see the others' bodies.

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
    /// The range a sonar reports when nothing in the world is nearer (mm): the room's walls.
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
    /// The radius of the robot's body, as the other robots' lasers and sonars see it (mm).
    pub body_radius_mm: f64,
    /// How much the left and right wheels' encoders read long (0.01: 1 %), and the wheel base
    /// the firmware's odometry turns with (mm; `None`: the true `wheel_base_mm`): what makes the
    /// odometry drift from the truth.
    pub odometry_scale_error: [f64; 2],
    pub odometry_base_mm: Option<f64>,
    /// The wheels' acceleration limit (mm/s²; `None`: commands take effect at once). ARCOS's
    /// defaults are a few hundred mm/s².
    pub max_accel_mm_s2: Option<f64>,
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
            body_radius_mm: 180.0,
            odometry_scale_error: [0.0; 2],
            odometry_base_mm: None,
            max_accel_mm_s2: None,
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
    /// The wheel speeds (mm/s) the motors drive now: what was commanded, reached at the
    /// acceleration limit.
    pub driven: (f64, f64),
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
    /// The pose the odometry reports (mm, mm, rad): integrated from its last reset with the
    /// encoders' scale errors.
    pub odometry: (f64, f64, f64),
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
    world: World,
    task: tokio::task::JoinHandle<()>,
}

/// One robot of a shared world: its state and its body's radius (mm).
type Body = (Arc<Mutex<EmuState>>, f64);

/// The robots that share a world.
#[derive(Debug, Clone, Default)]
struct World(Arc<Mutex<Vec<Body>>>);

impl World {
    /// The other robots' bodies (x mm, y mm, radius mm), each read under its own lock only, never
    /// while `me`'s is held (two robots ticking at once would otherwise wait for each other).
    fn bodies_except(&self, me: &Arc<Mutex<EmuState>>) -> Vec<(f64, f64, f64)> {
        let robots = lock(&self.0).clone();
        robots
            .iter()
            .filter(|(s, _)| !Arc::ptr_eq(s, me))
            .map(|(s, r)| {
                let s = lock(s);
                (s.x_mm, s.y_mm, *r)
            })
            .collect()
    }
}

impl Emulator {
    /// Listens on 127.0.0.1 (a free port).
    pub async fn start(options: EmulatorOptions) -> std::io::Result<Emulator> {
        Self::start_on("127.0.0.1:0", options).await
    }

    /// Listens on `bind` (e.g. `127.0.0.1:8101`, where MobileSim would).
    pub async fn start_on(bind: &str, options: EmulatorOptions) -> std::io::Result<Emulator> {
        let (x, y, th) = options.start;
        let state = EmuState { x_mm: x, y_mm: y, th_rad: th, odometry: (x, y, th), ..EmuState::default() };
        Self::listen(bind, options, state, World::default()).await
    }

    /// Robots side by side in one world, each on its own address (`127.0.0.1:0`: a free port):
    /// each one's laser and sonars see the others' bodies, and SIMSTAT reports each one's pose in
    /// that world. Every robot's odometry starts at zero where it stands, as a real robot's does
    /// when it is switched on (`start` is then its pose in the world, not in its odometry).
    pub async fn start_fleet(robots: Vec<(String, EmulatorOptions)>) -> std::io::Result<Vec<Emulator>> {
        let world = World::default();
        let mut fleet = Vec::new();
        for (bind, options) in robots {
            let (x, y, th) = options.start;
            let state = EmuState { x_mm: x, y_mm: y, th_rad: th, ..EmuState::default() };
            fleet.push(Self::listen(&bind, options, state, world.clone()).await?);
        }
        Ok(fleet)
    }

    async fn listen(
        bind: &str,
        options: EmulatorOptions,
        state: EmuState,
        world: World,
    ) -> std::io::Result<Emulator> {
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let addr = listener.local_addr()?;
        let state = Arc::new(Mutex::new(state));
        lock(&world.0).push((state.clone(), options.body_radius_mm));
        let (s, o, w) = (state.clone(), options.clone(), world.clone());
        let task = tokio::spawn(async move {
            while let Ok((stream, _)) = listener.accept().await {
                let mut state = lock(&s);
                if state.refuse_until.is_some_and(|t| tokio::time::Instant::now() < t) {
                    state.refused += 1;
                    continue;
                }
                state.connections += 1;
                drop(state);
                tokio::spawn(serve(stream, o.clone(), s.clone(), w.clone()));
            }
        });
        Ok(Emulator { addr, options, state, world, task })
    }

    /// Serves one more connection on any byte stream (a serial line, say), on the same robot.
    pub fn serve_on<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(&self, stream: S) {
        lock(&self.state).connections += 1;
        tokio::spawn(serve(stream, self.options.clone(), self.state.clone(), self.world.clone()));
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
        s.odometry = (0.0, 0.0, 0.0);
        (s.v_mm_s, s.w_rad_s, s.wheels, s.enabled, s.driven) = (0.0, 0.0, None, false, (0.0, 0.0));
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
        s.driven = (0.0, 0.0);
        return;
    }
    let target = wheel_speeds(s, o);
    // In steps of at most 10 ms, so that an acceleration limit ramps the wheels smoothly.
    let steps = (dt / 0.01).ceil().max(1.0);
    let h = dt / steps;
    for _ in 0..steps as usize {
        s.driven = match o.max_accel_mm_s2 {
            None => target,
            Some(a) => {
                let toward = |from: f64, to: f64| from + (to - from).clamp(-a * h, a * h);
                (toward(s.driven.0, target.0), toward(s.driven.1, target.1))
            }
        };
        let (l, r) = s.driven;
        let (v, w) = (0.5 * (l + r), (r - l) / o.wheel_base_mm);
        // The robot drives the exact arc of eq. 5 (in mm: the model is linear in distance).
        let pose = Vector3::new(s.x_mm, s.y_mm, s.th_rad);
        let next = arc_step(&pose, &ArcInput { distance_m: v * h, turn_rad: w * h });
        (s.x_mm, s.y_mm, s.th_rad) = (next.x, next.y, wrap_angle(next.z));
        // What the encoders count: each wheel's travel, read long by its scale error.
        let [el, er] = o.odometry_scale_error;
        let (l, r) = (l * (1.0 + el), r * (1.0 + er));
        let (v, w) = (0.5 * (l + r), (r - l) / o.odometry_base_mm.unwrap_or(o.wheel_base_mm));
        let (x, y, th) = s.odometry;
        let next = arc_step(&Vector3::new(x, y, th), &ArcInput { distance_m: v * h, turn_rad: w * h });
        s.odometry = (next.x, next.y, wrap_angle(next.z));
    }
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

fn sip_of(s: &mut EmuState, o: &EmulatorOptions, others: &[(f64, f64, f64)]) -> Vec<u8> {
    let p = &o.platform;
    let count = |mm: f64| ((mm / p.dist_conv_mm).round() as i64).rem_euclid(0x8000) as u16;
    let (x_mm, y_mm, th_rad) = s.odometry;
    let n = p.sonars.len();
    let fired: Vec<u8> = match o.sonars_per_sip {
        None => (0..n as u8).collect(),
        Some(k) => {
            let first = s.next_sonar;
            s.next_sonar = (first + k.max(1)) % n.max(1);
            (0..k.min(n)).map(|j| ((first + j) % n) as u8).collect()
        }
    };
    let (l, r) = if s.enabled && !s.estop { s.driven } else { (0.0, 0.0) };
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
        sonars: fired
            .into_iter()
            .map(|i| (i, (world::sonar_range_mm(s, o, i as usize, others) / p.range_conv_mm).round() as u16))
            .collect(),
        ..Sip::default()
    }
    .encode()
}

async fn serve<S: AsyncRead + AsyncWrite + Unpin>(
    mut stream: S,
    o: EmulatorOptions,
    state: Arc<Mutex<EmuState>>,
    fleet: World,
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
                                s.odometry = (0.0, 0.0, 0.0);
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
                let others = fleet.bodies_except(&state);
                let (packet, drop_now, garbage, hold) = {
                    let mut s = lock(&state);
                    integrate(&mut s, dt, &o);
                    let drop_now = std::mem::take(&mut s.drop_now);
                    let garbage = std::mem::take(&mut s.garbage_now);
                    let paused = s.paused_until.is_some_and(|t| now < t);
                    let packet = (opened && !paused).then(|| {
                        s.sips_sent += 1;
                        let mut cycle = world::before_sip(&mut s, &o, (dt * 1e3).round() as u16);
                        let mut sip = sip_of(&mut s, &o, &others);
                        if s.corrupt_next > 0 {
                            s.corrupt_next -= 1;
                            s.corrupted += 1;
                            if let Some(last) = sip.last_mut() {
                                *last ^= 0x5A;
                            }
                        }
                        cycle.extend_from_slice(&sip);
                        cycle.extend_from_slice(&world::after_sip(&mut s, &o, &mut rng, &others));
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
