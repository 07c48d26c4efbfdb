//! An ARCOS connection: the SYNC0/1/2 + OPEN handshake with retries, set-up, keep-alive, SIPs
//! turned into odometer and sonar samples, motion commands, and the clean close (ENABLE 0, CLOSE).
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
use super::sip::{CounterOdometry, PlatformParams, Sip, NO_ECHO};
use crate::drivers::clock::Clock;
use crate::drivers::{DriverError, OdometerSample, SonarSample, Source};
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
    /// Subtracted from a SIP's receipt time to stamp its samples.
    pub latency_ns: i64,
    pub handshake_timeout: Duration,
    pub handshake_retries: u32,
    /// No SIP for this long: the robot is stale and the connection is dropped.
    pub stale_after: Duration,
    /// Sent when nothing else was for this long (the robot's watchdog stops the motors after ~2 s).
    pub keepalive: Duration,
}

impl ArcosConfig {
    pub fn new(address: impl Into<String>, platform: PlatformParams) -> Self {
        Self {
            address: address.into(),
            platform,
            latency_ns: 20_000_000,
            handshake_timeout: Duration::from_millis(500),
            handshake_retries: 4,
            stale_after: Duration::from_millis(1500),
            keepalive: Duration::from_millis(400),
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
    pub fn spawn(config: ArcosConfig, clock: Arc<dyn Clock>) -> Link {
        let shared = Arc::new(Mutex::new(Shared::default()));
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
    lock(shared).identity = Some(identity);
    for (id, arg) in [
        (cmd::OPEN, Arg::None),
        (cmd::CONFIG, Arg::Int(1)),
        (cmd::ENABLE, Arg::Int(1)),
        (cmd::SONAR, Arg::Int(1)),
    ] {
        conn.send(id, &arg).await?;
    }
    let p = &config.platform;
    let mut odometry = CounterOdometry::default();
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
                while let Some(Packet { id, data }) = conn.decoder.next_packet() {
                    let Ok(sip) = Sip::decode(id, &data) else { continue };
                    last_sip = tokio::time::Instant::now();
                    let stamp_ns = clock.now_ns() - config.latency_ns;
                    odometry.update(&sip, p);
                    let mut s = lock(shared);
                    s.decode = conn.decoder.stats;
                    let v = |c: i16| c as f64 * p.vel_conv * 1e-3;
                    s.odometer.push_back(OdometerSample { stamp_ns, left_mps: v(sip.left_vel), right_mps: v(sip.right_vel) });
                    if !sip.sonars.is_empty() {
                        let mut ranges = vec![None; p.sonars.len()];
                        for (i, r) in &sip.sonars {
                            if let Some(slot) = ranges.get_mut(*i as usize) {
                                *slot = (*r < NO_ECHO).then_some(*r as f64 * p.range_conv_mm * 1e-3);
                            }
                        }
                        s.sonar.push_back(SonarSample { stamp_ns, ranges_m: ranges });
                    }
                    while s.odometer.len() > QUEUE { s.odometer.pop_front(); }
                    while s.sonar.len() > QUEUE { s.sonar.pop_front(); }
                    s.state = RobotState {
                        x_mm: odometry.x_mm,
                        y_mm: odometry.y_mm,
                        heading_rad: sip.heading_count as f64 * p.angle_conv_rad,
                        battery_v: sip.battery_dv as f64 * 0.1,
                        stalled: sip.left_stall() || sip.right_stall(),
                        estop: sip.estop(),
                        motors_on: sip.motors_on(),
                        sips: s.state.sips + 1,
                        left_mps: v(sip.left_vel),
                        right_mps: v(sip.right_vel),
                        received_at: Some(last_sip),
                    };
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

/// A byte stream to a robot: TCP or a serial line.
pub trait Transport: AsyncRead + AsyncWrite + Unpin + Send {}
impl<T: AsyncRead + AsyncWrite + Unpin + Send> Transport for T {}

async fn open_transport(config: &ArcosConfig) -> Result<Box<dyn Transport>, ArcosError> {
    let name = config.address.clone();
    let io = |e: std::io::Error| ArcosError::Io(name.clone(), e.to_string());
    if let Some(addr) = config.address.strip_prefix("tcp://") {
        let stream = tokio::time::timeout(config.handshake_timeout * 4, tokio::net::TcpStream::connect(addr))
            .await
            .map_err(|_| ArcosError::Io(name.clone(), "connect timed out".into()))?
            .map_err(io)?;
        stream.set_nodelay(true).map_err(io)?;
        return Ok(Box::new(stream));
    }
    let (path, baud) = crate::config::parse_serial_address(&config.address)
        .ok_or_else(|| ArcosError::Address(name.clone()))?;
    use tokio_serial::SerialPortBuilderExt;
    let port = tokio_serial::new(path, baud)
        .open_native_async()
        .map_err(|e| ArcosError::Io(name.clone(), e.to_string()))?;
    Ok(Box::new(port))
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
    link: Mutex<Option<Arc<Link>>>,
}

impl ArcosRobot {
    pub fn new(config: ArcosConfig, clock: Arc<dyn Clock>) -> Arc<Self> {
        Arc::new(Self { config, clock, link: Mutex::new(None) })
    }

    /// The live connection, or a new one if there is none or it failed. Needs a tokio runtime.
    pub fn link(&self) -> Arc<Link> {
        let mut slot = lock(&self.link);
        match slot.as_ref() {
            Some(l) if l.failed().is_none() => l.clone(),
            _ => {
                let l = Arc::new(Link::spawn(self.config.clone(), self.clock.clone()));
                *slot = Some(l.clone());
                l
            }
        }
    }

    pub fn odometer(&self) -> ArcosOdometer {
        ArcosOdometer { link: self.link() }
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

/// The odometer side of an ARCOS robot: wheel velocities from every SIP.
pub struct ArcosOdometer {
    link: Arc<Link>,
}

impl ArcosOdometer {
    pub fn link(&self) -> &Arc<Link> {
        &self.link
    }
}

impl Source<OdometerSample> for ArcosOdometer {
    fn poll(&mut self) -> Result<Vec<OdometerSample>, DriverError> {
        let mut s = lock(&self.link.shared);
        if let Some(e) = &s.error {
            return Err(failure(e));
        }
        Ok(s.odometer.drain(..).collect())
    }
}

/// The sonar side: the ring's readings (metres, `None` for no echo) from every SIP that has any.
pub struct ArcosSonar {
    link: Arc<Link>,
}

impl Source<SonarSample> for ArcosSonar {
    fn poll(&mut self) -> Result<Vec<SonarSample>, DriverError> {
        let mut s = lock(&self.link.shared);
        if let Some(e) = &s.error {
            return Err(failure(e));
        }
        Ok(s.sonar.drain(..).collect())
    }
}
