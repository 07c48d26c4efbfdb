//! An ARCOS connection: the SYNC0/1/2 + OPEN handshake with retries, the robot's identity checked
//! against the configured platform, set-up, keep-alive, SIPs turned into odometer and sonar
//! samples, motion commands, and the clean close (ENABLE 0, CLOSE).
//!
//! The odometer samples come from the robot's own position counters and heading (what it
//! integrated at its wheel encoders' rate), not from the wheel velocities a SIP samples: each is
//! the average wheel speed over the interval since the previous SIP that reproduces that motion
//! exactly on the arc model (eq. 5) with the robot's effective wheel base β·D_RL.
//!
//! One connection per robot runs as a tokio task ([`ArcosRobot`]); the odometer and sonar drivers
//! read what it receives. A lost connection, a handshake that fails or a robot that stops sending
//! SIPs ends the task with an error, which the drivers report as their failure: the supervisor
//! restarts them, and the next driver opens a new connection.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::mpsc;

use super::codec::{command, Arg, Decoder, Packet};
use super::sim_link::{self, InBandLaser, SimReceiver, SimTruth};
use super::sip::{CounterOdometry, PlatformParams, Sip, NO_ECHO};
use crate::drivers::clock::Clock;
pub use crate::drivers::transport::Transport;
use crate::drivers::{DriverError, LaserSample, OdometerSample, SonarReading, SonarSample, Source};
use crate::model::angle::wrap_angle;
use crate::model::pose::Pose2;
use crate::sync::lock;

pub mod cmd {
    pub const PULSE: u8 = 0;
    pub const OPEN: u8 = 1;
    pub const CLOSE: u8 = 2;
    pub const ENABLE: u8 = 4;
    pub const SETO: u8 = 7;
    pub const VEL: u8 = 11;
    pub const CONFIG: u8 = 18;
    pub const RVEL: u8 = 21;
    pub const SONAR: u8 = 28;
    pub const STOP: u8 = 29;
    pub const VEL2: u8 = 32;
}

/// How to reach a robot and what it is.
#[derive(Debug, Clone)]
pub struct ArcosConfig {
    /// `tcp://host:port` (a robot's wireless serial bridge, or MobileSim / AMRISim), or
    /// `serial:///dev/ttyS0?baud=9600` (a serial line; 9600 baud when not given).
    pub address: String,
    pub platform: PlatformParams,
    /// β·D_RL (m): turns the heading change between SIPs into a wheel-speed difference the
    /// estimator turns back with the same factor.
    pub effective_base_m: f64,
    /// Subtracted from a SIP's receipt time to stamp its samples.
    pub latency_ns: i64,
    pub handshake_timeout: Duration,
    pub handshake_retries: u32,
    /// No SIP for this long: the robot is stale and the connection is dropped.
    pub stale_after: Duration,
    /// Sent when nothing else was for this long (the robot's watchdog stops the motors after ~2 s).
    pub keepalive: Duration,
    /// A simulator's laser, carried on this connection (read by [`ArcosRobot::laser`]).
    pub laser: Option<InBandLaser>,
    /// Ask a simulator for a SIMSTAT before every SIP: [`Shared::sim_truth`], for scoring only.
    pub sim_stat: bool,
}

impl ArcosConfig {
    pub fn new(address: impl Into<String>, platform: PlatformParams) -> Self {
        Self {
            address: address.into(),
            platform,
            effective_base_m: 0.28,
            latency_ns: 20_000_000,
            handshake_timeout: Duration::from_millis(500),
            handshake_retries: 4,
            stale_after: Duration::from_millis(1500),
            keepalive: Duration::from_millis(400),
            laser: None,
            sim_stat: false,
        }
    }
}

/// What SYNC2 says the robot is.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RobotIdentity {
    pub name: String,
    pub class: String,
    pub subclass: String,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArcosError {
    #[error("address {0:?}: use tcp://host:port or serial:///dev/ttyS0?baud=9600")]
    Address(String),
    #[error("{0}: {1}")]
    Io(String, String),
    #[error("{0}: no answer to SYNC{1} after {2} tries")]
    Handshake(String, u8, u32),
    #[error("{0}: no SIP for {1} ms")]
    Stale(String, u128),
    #[error("{0}: the robot closed the connection")]
    Closed(String),
    #[error(
        "{address}: the robot says it is a {reported:?}, the scenario says {configured:?}: set its `arcos.platform` to what it is"
    )]
    WrongPlatform { address: String, configured: String, reported: String },
}

/// Where the robot's own odometry (from its position counters and heading) puts it, and its state.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotState {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_rad: f64,
    pub battery_v: f64,
    pub stalled: bool,
    pub estop: bool,
    pub motors_on: bool,
    pub sips: u64,
    /// Which connection to the robot this is (1 for the first): each starts its own counts and
    /// its own odometry frame.
    pub connection: u64,
    /// Wheel velocities of the last SIP (m/s) and when it arrived.
    pub left_mps: f64,
    pub right_mps: f64,
    pub received_at: Option<tokio::time::Instant>,
}

/// What the connection task shares with the drivers.
#[derive(Debug, Default)]
pub struct Shared {
    pub identity: Option<RobotIdentity>,
    pub odometer: VecDeque<OdometerSample>,
    pub sonar: VecDeque<SonarSample>,
    pub state: RobotState,
    /// Why the connection ended (`None` while it lives).
    pub error: Option<ArcosError>,
    pub decode: super::codec::DecodeStats,
    /// A simulator's in-band laser scans, notices on its packets, and SIMSTAT's true
    /// pose: ground truth for scoring only, never an estimator's input ([`super::sim_link`]).
    pub laser: VecDeque<LaserSample>,
    pub sim_notices: VecDeque<String>,
    pub sim_truth: Option<SimTruth>,
}

/// Queued samples kept per driver before the oldest are dropped (a driver not polled).
const QUEUE: usize = 1024;

enum Command {
    Send(u8, Arg),
    Close,
}

/// A live connection: the task and its shared state.
pub struct Link {
    pub shared: Arc<Mutex<Shared>>,
    commands: mpsc::UnboundedSender<Command>,
    task: tokio::task::JoinHandle<()>,
}

impl Link {
    /// Connects in the background (the first samples arrive after the handshake).
    pub fn spawn(config: ArcosConfig, clock: Arc<dyn Clock>, connection: u64) -> Link {
        let shared = Arc::new(Mutex::new(Shared::default()));
        lock(&shared).state.connection = connection;
        let (tx, rx) = mpsc::unbounded_channel();
        let s = shared.clone();
        let task = tokio::spawn(async move {
            let result = run(&config, clock, &s, rx).await;
            if let Err(e) = result {
                tracing::warn!(robot = %config.address, %e, "ARCOS connection ended");
                lock(&s).error = Some(e);
            } else {
                lock(&s).error = Some(ArcosError::Closed(config.address.clone()));
            }
        });
        Link { shared, commands: tx, task }
    }

    pub fn failed(&self) -> Option<ArcosError> {
        lock(&self.shared).error.clone()
    }

    /// What a driver of this connection polls: everything in `queue` since the last call, or
    /// why the connection ended.
    pub fn take<T>(
        &self,
        queue: impl FnOnce(&mut Shared) -> &mut VecDeque<T>,
    ) -> Result<Vec<T>, DriverError> {
        let mut s = lock(&self.shared);
        if let Some(e) = &s.error {
            return Err(failure(e));
        }
        Ok(queue(&mut s).drain(..).collect())
    }

    pub fn send(&self, id: u8, arg: Arg) {
        let _ = self.commands.send(Command::Send(id, arg));
    }

    /// Translational (mm/s) and rotational (deg/s, counter-clockwise) velocity: VEL + RVEL.
    pub fn drive(&self, vel_mm_s: i32, rvel_deg_s: i32) {
        self.send(cmd::VEL, Arg::Int(vel_mm_s));
        self.send(cmd::RVEL, Arg::Int(rvel_deg_s));
    }

    /// Wheel velocities (mm/s) as VEL2, in units of the platform's Vel2Divisor.
    pub fn drive_wheels(&self, left_mm_s: f64, right_mm_s: f64, divisor: f64) {
        let unit = |v: f64| ((v / divisor).round().clamp(-128.0, 127.0) as i8) as u8;
        self.send(cmd::VEL2, Arg::Int(((unit(left_mm_s) as i32) << 8) | unit(right_mm_s) as i32));
    }

    /// ENABLE 0, CLOSE, and the end of the task (waited for up to 2 s).
    pub async fn close(&self) {
        let _ = self.commands.send(Command::Close);
        for _ in 0..200 {
            if self.task.is_finished() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        // A link dropped without `close` still tries to stop the robot's motors politely.
        let _ = self.commands.send(Command::Close);
    }
}

async fn run(
    config: &ArcosConfig,
    clock: Arc<dyn Clock>,
    shared: &Arc<Mutex<Shared>>,
    mut commands: mpsc::UnboundedReceiver<Command>,
) -> Result<(), ArcosError> {
    let io = |e: std::io::Error| ArcosError::Io(config.address.clone(), e.to_string());
    let stream = open_transport(config).await?;
    let mut conn = Connection { stream, decoder: Decoder::default(), name: config.address.clone() };
    let identity = conn.handshake(config.handshake_timeout, config.handshake_retries).await?;
    tracing::info!(robot = %config.address, ?identity, "ARCOS connected");
    // The platform's factors turn counts into metres: a robot of another kind would be driven and
    // localized metres off. (An `-sh` controller reports its own subclass, e.g. "p3at-sh".)
    if !identity.subclass.eq_ignore_ascii_case(config.platform.name) {
        let _ = conn.send(cmd::CLOSE, &Arg::None).await;
        return Err(ArcosError::WrongPlatform {
            address: config.address.clone(),
            configured: config.platform.name.to_owned(),
            reported: identity.subclass,
        });
    }
    lock(shared).identity = Some(identity);
    for (id, arg) in [
        (cmd::OPEN, Arg::None),
        (cmd::CONFIG, Arg::Int(1)),
        (cmd::ENABLE, Arg::Int(1)),
        (cmd::SONAR, Arg::Int(1)),
    ]
    .into_iter()
    .chain(sim_link::setup_commands(config))
    {
        conn.send(id, &arg).await?;
    }
    let mut sim = SimReceiver::new(config.laser.clone());
    let p = &config.platform;
    let mut odometry = CounterOdometry::default();
    let mut previous: Option<(i64, Pose2)> = None;
    let mut last_sip = tokio::time::Instant::now();
    let mut last_sent = tokio::time::Instant::now();
    let mut buf = [0u8; 512];
    loop {
        let keepalive_at = last_sent + config.keepalive;
        let stale_at = last_sip + config.stale_after;
        tokio::select! {
            n = conn.stream.read(&mut buf) => {
                let n = n.map_err(io)?;
                if n == 0 {
                    return Err(ArcosError::Closed(config.address.clone()));
                }
                conn.decoder.push(&buf[..n]);
                // What arrived together is stamped together and makes one odometer sample: SIPs
                // read at once (by a host that read late) would give intervals of ~0 s whose
                // speeds the estimator rejects as impossible, and their motion would be lost.
                let stamp_ns = clock.now_ns() - config.latency_ns;
                let mut newest = None;
                while let Some(Packet { id, data }) = conn.decoder.next_packet() {
                    if sim.on_packet(id, &data, stamp_ns, &mut lock(shared)) {
                        continue;
                    }
                    let Ok(sip) = Sip::decode(id, &data) else { continue };
                    last_sip = tokio::time::Instant::now();
                    odometry.update(&sip, p);
                    let heading_rad = sip.heading_count as f64 * p.angle_conv_rad;
                    let pose = Pose2::new(odometry.x_mm * 1e-3, odometry.y_mm * 1e-3, heading_rad);
                    let mut s = lock(shared);
                    s.decode = conn.decoder.stats;
                    sim.on_sip(stamp_ns, &mut s);
                    newest = Some(pose);
                    if !sip.sonars.is_empty() {
                        let mut readings = vec![SonarReading::NotRead; p.sonars.len()];
                        for (i, r) in &sip.sonars {
                            if let Some(slot) = readings.get_mut(*i as usize) {
                                *slot = SonarReading::fired((*r < NO_ECHO).then_some(*r as f64 * p.range_conv_mm * 1e-3));
                            }
                        }
                        s.sonar.push_back(SonarSample { stamp_ns, readings });
                    }
                    let v = |c: i16| c as f64 * p.vel_conv * 1e-3;
                    while s.sonar.len() > QUEUE { s.sonar.pop_front(); }
                    s.state = RobotState {
                        x_mm: odometry.x_mm,
                        y_mm: odometry.y_mm,
                        heading_rad,
                        battery_v: sip.battery_dv as f64 * 0.1,
                        stalled: sip.left_stall() || sip.right_stall(),
                        estop: sip.estop(),
                        motors_on: sip.motors_on(),
                        sips: s.state.sips + 1,
                        connection: s.state.connection,
                        left_mps: v(sip.left_vel),
                        right_mps: v(sip.right_vel),
                        received_at: Some(last_sip),
                    };
                }
                // The first SIP of a connection only starts the intervals; an interval of no time
                // waits for the next read, its motion kept.
                if let Some(pose) = newest {
                    let dt_s = previous.map_or(0.0, |(t0, _)| (stamp_ns - t0) as f64 * 1e-9);
                    let speeds = previous.and_then(|(_, from)| wheel_speeds_between(&from, &pose, dt_s, config.effective_base_m));
                    if let Some((left_mps, right_mps)) = speeds {
                        let mut s = lock(shared);
                        s.odometer.push_back(OdometerSample { stamp_ns, left_mps, right_mps });
                        while s.odometer.len() > QUEUE { s.odometer.pop_front(); }
                    }
                    if previous.is_none() || speeds.is_some() { previous = Some((stamp_ns, pose)); }
                }
            }
            c = commands.recv() => match c {
                Some(Command::Send(id, arg)) => {
                    conn.send(id, &arg).await?;
                    last_sent = tokio::time::Instant::now();
                }
                Some(Command::Close) | None => {
                    conn.send(cmd::ENABLE, &Arg::Int(0)).await?;
                    conn.send(cmd::CLOSE, &Arg::None).await?;
                    return Ok(());
                }
            },
            _ = tokio::time::sleep_until(keepalive_at) => {
                conn.send(cmd::PULSE, &Arg::None).await?;
                last_sent = tokio::time::Instant::now();
            }
            _ = tokio::time::sleep_until(stale_at) => {
                return Err(ArcosError::Stale(config.address.clone(), config.stale_after.as_millis()));
            }
        }
    }
}

/// The wheel speeds (left, right; m/s) that drive the arc from `from` to `to` in `dt_s` with an
/// effective wheel base of `base_m`: the arc's length is its chord over sinc(Δθ/2), signed by
/// whether the chord points along the mid-arc heading (forward) or against it. `None` for an
/// interval that is not positive.
pub fn wheel_speeds_between(from: &Pose2, to: &Pose2, dt_s: f64, base_m: f64) -> Option<(f64, f64)> {
    if !(dt_s > 0.0) {
        return None;
    }
    let turn = wrap_angle(to.heading_rad - from.heading_rad);
    let (dx, dy) = (to.x_m - from.x_m, to.y_m - from.y_m);
    let mid = from.heading_rad + 0.5 * turn;
    let along = dx * mid.cos() + dy * mid.sin();
    let half = 0.5 * turn;
    let arc_over_chord = if half.abs() > 1e-9 { half / half.sin() } else { 1.0 };
    let (v, w) = (along * arc_over_chord / dt_s, turn / dt_s);
    Some((v - 0.5 * w * base_m, v + 0.5 * w * base_m))
}

async fn open_transport(config: &ArcosConfig) -> Result<Box<dyn Transport>, ArcosError> {
    crate::drivers::transport::open(&config.address, config.handshake_timeout * 4).await.map_err(
        |e| match e {
            crate::drivers::transport::OpenError::Address => ArcosError::Address(config.address.clone()),
            crate::drivers::transport::OpenError::Io(e) => ArcosError::Io(config.address.clone(), e),
        },
    )
}

/// The byte stream and its decoder.
struct Connection<S> {
    stream: S,
    decoder: Decoder,
    name: String,
}

impl<S: AsyncRead + AsyncWrite + Unpin> Connection<S> {
    async fn send(&mut self, id: u8, arg: &Arg) -> Result<(), ArcosError> {
        self.stream
            .write_all(&command(id, arg))
            .await
            .map_err(|e| ArcosError::Io(self.name.clone(), e.to_string()))
    }

    /// The next packet with id `want`, within `timeout`.
    async fn expect(&mut self, want: u8, timeout: Duration) -> Result<Option<Packet>, ArcosError> {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut buf = [0u8; 256];
        loop {
            while let Some(p) = self.decoder.next_packet() {
                if p.id == want {
                    return Ok(Some(p));
                }
            }
            match tokio::time::timeout_at(deadline, self.stream.read(&mut buf)).await {
                Err(_) => return Ok(None),
                Ok(Ok(0)) => return Err(ArcosError::Closed(self.name.clone())),
                Ok(Ok(n)) => self.decoder.push(&buf[..n]),
                Ok(Err(e)) => return Err(ArcosError::Io(self.name.clone(), e.to_string())),
            }
        }
    }

    /// SYNC0 → echo, SYNC1 → echo, SYNC2 → the robot's name, class and subclass; any step that
    /// gets no answer starts over from SYNC0, up to `retries` times.
    async fn handshake(&mut self, timeout: Duration, retries: u32) -> Result<RobotIdentity, ArcosError> {
        let mut failed_at = 0;
        for _ in 0..retries.max(1) {
            let mut ok = true;
            for step in 0u8..3 {
                self.send(step, &Arg::None).await?;
                match self.expect(step, timeout).await? {
                    Some(p) if step == 2 => {
                        let mut parts =
                            p.data.split(|b| *b == 0).map(|s| String::from_utf8_lossy(s).into_owned());
                        return Ok(RobotIdentity {
                            name: parts.next().unwrap_or_default(),
                            class: parts.next().unwrap_or_default(),
                            subclass: parts.next().unwrap_or_default(),
                        });
                    }
                    Some(_) => {}
                    None => {
                        failed_at = step;
                        ok = false;
                        break;
                    }
                }
            }
            if ok {
                break;
            }
        }
        Err(ArcosError::Handshake(self.name.clone(), failed_at, retries.max(1)))
    }
}

/// One robot over ARCOS: the connection (opened again when the last one failed) and the drivers
/// that read it.
pub struct ArcosRobot {
    config: ArcosConfig,
    clock: Arc<dyn Clock>,
    /// The newest connection and its number.
    link: Mutex<(Option<Arc<Link>>, u64)>,
}

impl ArcosRobot {
    pub fn new(config: ArcosConfig, clock: Arc<dyn Clock>) -> Arc<Self> {
        Arc::new(Self { config, clock, link: Mutex::new((None, 0)) })
    }

    pub fn config(&self) -> &ArcosConfig {
        &self.config
    }

    /// Now, on the robot's clock (the one its samples are stamped in).
    pub fn now_ns(&self) -> i64 {
        self.clock.now_ns()
    }

    /// The live connection, or a new one if there is none or it failed. Needs a tokio runtime.
    /// Only drivers open connections (their supervisor paces the retries); everything else uses
    /// [`ArcosRobot::current`].
    pub fn link(&self) -> Arc<Link> {
        let mut slot = lock(&self.link);
        match slot.0.as_ref() {
            Some(l) if l.failed().is_none() => l.clone(),
            _ => {
                slot.1 += 1;
                let l = Arc::new(Link::spawn(self.config.clone(), self.clock.clone(), slot.1));
                slot.0 = Some(l.clone());
                l
            }
        }
    }

    /// The newest connection, live or failed, without opening one.
    pub fn current(&self) -> Option<Arc<Link>> {
        lock(&self.link).0.clone()
    }

    pub fn odometer(&self) -> ArcosOdometer {
        ArcosOdometer { link: self.link(), reported_bad: 0 }
    }

    pub fn sonar(&self) -> ArcosSonar {
        ArcosSonar { link: self.link() }
    }
}

fn failure(e: &ArcosError) -> DriverError {
    match e {
        ArcosError::Stale(..) => DriverError::Timeout(e.to_string()),
        _ => DriverError::Disconnected(e.to_string()),
    }
}

/// The odometer side of an ARCOS robot: the motion between consecutive SIPs as wheel speeds. It
/// also reports what the connection's decoder dropped (the sonar side shares the connection).
pub struct ArcosOdometer {
    link: Arc<Link>,
    /// Dropped packets already reported.
    reported_bad: u64,
}

impl ArcosOdometer {
    pub fn link(&self) -> &Arc<Link> {
        &self.link
    }
}

impl Source<OdometerSample> for ArcosOdometer {
    fn poll(&mut self) -> Result<Vec<OdometerSample>, DriverError> {
        self.link.take(|s| &mut s.odometer)
    }

    fn notices(&mut self) -> Vec<String> {
        let stats = lock(&self.link.shared).decode;
        let bad = stats.bad_checksums + stats.bad_counts;
        if bad <= self.reported_bad {
            return Vec::new();
        }
        let new = bad - std::mem::replace(&mut self.reported_bad, bad);
        vec![format!(
            "{new} corrupt ARCOS packet(s) dropped ({} bad checksums, {} bad lengths on this connection)",
            stats.bad_checksums, stats.bad_counts
        )]
    }
}

/// The sonar side: the readings of the sonars that fired, from every SIP that has any.
pub struct ArcosSonar {
    link: Arc<Link>,
}

impl Source<SonarSample> for ArcosSonar {
    fn poll(&mut self) -> Result<Vec<SonarSample>, DriverError> {
        self.link.take(|s| &mut s.sonar)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::motion::{arc_step, ArcInput};

    #[test]
    fn wheel_speeds_reproduce_the_arc_between_two_poses() {
        use std::f64::consts::FRAC_PI_2;
        // A quarter circle of radius 1 m to the left in 1 s: arc length π/2, turn π/2. With a
        // 0.5 m base the wheels run at π/2·(1 ∓ 0.25).
        let (l, r) =
            wheel_speeds_between(&Pose2::identity(), &Pose2::new(1.0, 1.0, FRAC_PI_2), 1.0, 0.5).unwrap();
        assert!((l - 0.75 * FRAC_PI_2).abs() < 1e-12 && (r - 1.25 * FRAC_PI_2).abs() < 1e-12, "{l} {r}");
        // Backwards in a straight line: both wheels negative.
        let (l, r) = wheel_speeds_between(
            &Pose2::new(1.0, 2.0, 0.3),
            &Pose2::new(1.0 - 0.3f64.cos() * 0.2, 2.0 - 0.3f64.sin() * 0.2, 0.3),
            0.5,
            0.3,
        )
        .unwrap();
        assert!((l + 0.4).abs() < 1e-12 && (r + 0.4).abs() < 1e-12, "{l} {r}");
        assert_eq!(wheel_speeds_between(&Pose2::identity(), &Pose2::identity(), 0.0, 0.3), None);
        // Any arc: driving the speeds on the arc model lands on the end pose.
        let from = Pose2::new(0.4, -1.0, 2.9);
        for (d, turn) in [(0.3, 0.0), (0.05, 0.4), (-0.2, -0.9), (0.0, 1.5)] {
            let to =
                Pose2::from_vector(&arc_step(&from.to_vector(), &ArcInput { distance_m: d, turn_rad: turn }));
            let (l, r) = wheel_speeds_between(&from, &to, 0.1, 0.28).unwrap();
            let input = ArcInput { distance_m: 0.05 * (l + r), turn_rad: 0.1 * (r - l) / 0.28 };
            let back = Pose2::from_vector(&arc_step(&from.to_vector(), &input));
            assert!((back.to_vector() - to.to_vector()).norm() < 1e-9, "{d} {turn}: {back:?} vs {to:?}");
        }
    }
}
