//! Members on their own computers: the leader–member link, and the simulator's samples for a
//! member in another process, over zenoh (the transport of ROS 2's `rmw_zenoh`).
//!
//! Key space, for a group `G` and a member `R`:
//!
//! ```text
//! fleetloc/G/R/to_member        leader → member: sync replies, initialization, observations, sonar requests
//! fleetloc/G/R/to_leader        member → leader: sync requests, pose reports, sonar replies
//! fleetloc/G/R/alive/leader     liveliness token of the member's proxy (the leader is there)
//! fleetloc/G/R/alive/member     liveliness token of the member's agent
//! fleetloc/G/R/sim/<device>     the leader's simulated world → a member's odometer, gyro, sonar
//! fleetloc/G/telemetry/**       the leader's telemetry, as JSON (see [`telemetry`])
//! ```
//!
//! Every payload is a 4-byte header — `F` `L` `W` and the wire version — then the message in
//! CBOR (RFC 8949). A message without the header is foreign, one of another version is refused
//! (never misread), one that does not decode or carries a non-finite number is malformed; each is
//! counted by reason and reported as a notice, none panics.

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicI64, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

use super::clock::Clock;
use super::link::{LinkEndpoint, LinkError, Peer, Received};
use super::provider::{AnyFactory, DriverFactory, DriverKind, DriverProvider, Provided};
use super::{DriverError, Source};
use crate::config::{valid_id, RobotConfig};
use crate::sync::lock;

pub mod telemetry;
pub use telemetry::{TelemetryFeed, TelemetryPublisher};

/// The version of every message's layout; a peer with another one is refused. 2: observations
/// carry when they were sent, pose reports the observations taken (for the latency stages).
pub const WIRE_VERSION: u8 = 2;
const MAGIC: &[u8; 3] = b"FLW";
/// Messages waiting for a poll, beyond which the oldest are dropped (and counted).
const INBOX_LIMIT: usize = 10_000;

/// Why a received payload was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("not a fleetloc message (no FLW header): something else publishes on fleetloc's keys")]
    Foreign,
    #[error(
        "a peer speaks wire version {0}, this fleetloc speaks {WIRE_VERSION}: run one fleetloc release on \
         the leader and every member"
    )]
    Version(u8),
    #[error("malformed message: {0}")]
    Malformed(String),
}

impl WireError {
    /// The counter it is counted under.
    pub fn reason(&self) -> &'static str {
        match self {
            WireError::Foreign => "foreign",
            WireError::Version(_) => "wire_version",
            WireError::Malformed(_) => "malformed",
        }
    }
}

/// The header and `msg` in CBOR.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(128);
    out.extend_from_slice(MAGIC);
    out.push(WIRE_VERSION);
    ciborium::into_writer(msg, &mut out).map_err(|e| e.to_string())?;
    Ok(out)
}

/// A message from its bytes, refusing foreign, other-version, malformed and non-finite ones.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, WireError> {
    let body = match bytes {
        [b'F', b'L', b'W', v, body @ ..] if *v == WIRE_VERSION => body,
        [b'F', b'L', b'W', v, ..] => return Err(WireError::Version(*v)),
        _ => return Err(WireError::Foreign),
    };
    let value: ciborium::Value =
        ciborium::from_reader(body).map_err(|e| WireError::Malformed(e.to_string()))?;
    if let Some(path) = non_finite(&value) {
        let at = if path.is_empty() { "the message".to_owned() } else { path };
        return Err(WireError::Malformed(format!("a non-finite number at {at}")));
    }
    value.deserialized().map_err(|e| WireError::Malformed(e.to_string()))
}

/// The path in `v` to a NaN or infinity (no estimator takes one), `""` for `v` itself.
fn non_finite(v: &ciborium::Value) -> Option<String> {
    use ciborium::Value as V;
    match v {
        V::Float(f) if !f.is_finite() => Some(String::new()),
        V::Array(items) => {
            items.iter().enumerate().find_map(|(i, x)| non_finite(x).map(|p| format!("[{i}]{p}")))
        }
        V::Map(entries) => entries.iter().find_map(|(k, x)| {
            let name = k.as_text().unwrap_or("?");
            non_finite(x).map(|p| format!(".{name}{p}"))
        }),
        V::Tag(_, inner) => non_finite(inner),
        _ => None,
    }
}

/// Publishes `msg` (header and CBOR) on `publisher`. zenoh queues the put (a message it cannot
/// queue under congestion is dropped, not waited for), so this does not block an actor.
fn put<T: Serialize>(publisher: &zenoh::pubsub::Publisher<'static>, msg: &T) -> Result<(), NetError> {
    let bytes = encode(msg).map_err(NetError::Zenoh)?;
    publisher.put(bytes).wait().map_err(zenoh_err)
}

/// Why the network could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NetError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("{what} {value:?} cannot be part of a zenoh key (use letters, digits, '-' and '_')")]
    Key { what: &'static str, value: String },
}

fn zenoh_err(e: impl std::fmt::Display) -> NetError {
    NetError::Zenoh(e.to_string())
}

/// A group's keys.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    group: String,
}

impl Keys {
    pub fn new(group: &str) -> Result<Self, NetError> {
        // An id of the scenario's kind is one chunk of a key: no separators, no wildcards.
        if !valid_id(group) {
            return Err(NetError::Key { what: "group", value: group.to_owned() });
        }
        Ok(Self { group: group.to_owned() })
    }

    /// `fleetloc/<group>/<robot>/<leaf>`.
    pub fn of(&self, robot: &str, leaf: &str) -> Result<String, NetError> {
        if !valid_id(robot) {
            return Err(NetError::Key { what: "robot id", value: robot.to_owned() });
        }
        Ok(format!("fleetloc/{}/{robot}/{leaf}", self.group))
    }
}

/// How a process joins the group's zenoh network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetConfig {
    pub group: String,
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`): the leader's.
    pub listen: Vec<String>,
    /// Endpoints to connect to (retried until they answer): a member's, the leader's address.
    pub connect: Vec<String>,
}

/// An open zenoh session and the group's keys.
#[derive(Clone)]
pub struct Net {
    pub session: zenoh::Session,
    pub keys: Keys,
}

impl std::fmt::Debug for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Net").field("zid", &self.session.zid().to_string()).field("keys", &self.keys).finish()
    }
}

impl Net {
    /// Opens a peer session: only the given endpoints (no multicast or gossip scouting, so a group
    /// never joins a stranger's and its members reach each other only through the leader), a 1 s lease so a peer that is gone is known within a second, and
    /// reconnection every second while the other end is away.
    pub async fn open(cfg: &NetConfig) -> Result<Self, NetError> {
        let keys = Keys::new(&cfg.group)?;
        let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        let mut c = zenoh::Config::default();
        for (key, value) in [
            ("mode", "\"peer\"".to_owned()),
            ("scouting/multicast/enabled", "false".into()),
            // A star through the leader, as the paper's network: members do not find each other.
            ("scouting/gossip/enabled", "false".into()),
            ("listen/endpoints", json(&cfg.listen)),
            ("connect/endpoints", json(&cfg.connect)),
            ("connect/timeout_ms", "1000".into()),
            ("connect/exit_on_failure", "false".into()),
            ("connect/retry", "{period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2}".into()),
            ("transport/link/tx/lease", "1000".into()),
            ("transport/link/tx/keep_alive", "4".into()),
        ] {
            c.insert_json5(key, &value).map_err(|e| NetError::Zenoh(format!("{key} = {value}: {e}")))?;
        }
        let session = zenoh::open(c).await.map_err(zenoh_err)?;
        Ok(Self { session, keys })
    }
}

/// Which end of a member's link this process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The member's proxy, in the leader's process.
    Leader,
    /// The member's agent, on its own computer.
    Member,
}

impl Side {
    fn name(self) -> &'static str {
        match self {
            Side::Leader => "leader",
            Side::Member => "member",
        }
    }

    fn other(self) -> Side {
        match self {
            Side::Leader => Side::Member,
            Side::Member => Side::Leader,
        }
    }

    fn outbox(self) -> &'static str {
        match self {
            Side::Leader => "to_member",
            Side::Member => "to_leader",
        }
    }
}

/// What a receiver has refused, and what it has to say about it.
#[derive(Debug, Default)]
struct Refusals {
    counts: BTreeMap<&'static str, u64>,
    notices: Vec<String>,
}

impl Refusals {
    /// Counts `e`; a notice for the first of each reason and whenever its count doubles.
    fn refuse(&mut self, what: &str, e: &WireError) {
        self.count(e.reason(), || format!("{what}: {e}"));
    }

    /// Counts one refusal for `reason`, with the same notices.
    fn count(&mut self, reason: &'static str, say: impl FnOnce() -> String) {
        let n = self.counts.entry(reason).or_default();
        *n += 1;
        if n.is_power_of_two() {
            self.notices.push(format!("{} ({n} refused)", say()));
        }
    }
}

/// What a subscriber's callback has received and refused, until the next poll.
#[derive(Debug)]
struct Inbox<T> {
    queue: std::collections::VecDeque<T>,
    refusals: Refusals,
    /// What it receives, for its notices (e.g. "amigo-1's leader").
    from: String,
}

impl<T> Inbox<T> {
    fn new(from: String) -> Arc<Mutex<Self>> {
        Arc::new(Mutex::new(Inbox { queue: Default::default(), refusals: Refusals::default(), from }))
    }

    /// Queues `items`; past [`INBOX_LIMIT`] (nobody polls) the oldest are dropped, counted.
    fn push(&mut self, items: impl IntoIterator<Item = T>) {
        for item in items {
            if self.queue.len() >= INBOX_LIMIT {
                self.queue.pop_front();
                let from = &self.from;
                self.refusals.count("overflow", || format!("{from}: not polled, the oldest dropped"));
            }
            self.queue.push_back(item);
        }
    }

    fn refuse(&mut self, e: &WireError) {
        self.refusals.refuse(&self.from, e);
    }

    fn take(&mut self) -> Vec<T> {
        std::mem::take(&mut self.queue).into()
    }

    fn notices(&mut self) -> Vec<String> {
        std::mem::take(&mut self.refusals.notices)
    }
}

/// One end of a member's link over zenoh: publishes `Out` on its side's key, receives `In` from
/// the other's, each arrival stamped in this end's clock as it is delivered (not when polled).
pub struct ZenohEndpoint<Out, In> {
    publisher: zenoh::pubsub::Publisher<'static>,
    inbox: Arc<Mutex<Inbox<Received<In>>>>,
    peer: Arc<AtomicU8>,
    departures: Arc<AtomicU64>,
    clock: Arc<dyn Clock>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
    _peer_watch: zenoh::pubsub::Subscriber<()>,
    _out: PhantomData<fn(Out)>,
}

impl<Out, In: DeserializeOwned + Send + 'static> ZenohEndpoint<Out, In> {
    /// `side`'s end of member `robot`'s link on `net`, stamping arrivals with `clock`.
    pub async fn open(net: &Net, robot: &str, side: Side, clock: Arc<dyn Clock>) -> Result<Self, NetError> {
        let s = &net.session;
        let publisher = s.declare_publisher(net.keys.of(robot, side.outbox())?).await.map_err(zenoh_err)?;
        let inbox = Inbox::new(format!("{robot}'s {}", side.other().name()));
        let (to, stamp) = (inbox.clone(), clock.clone());
        let subscriber = s
            .declare_subscriber(net.keys.of(robot, side.other().outbox())?)
            .callback(move |sample: Sample| {
                let arrived_ns = stamp.now_ns();
                let mut inbox = lock(&to);
                match decode::<In>(&sample.payload().to_bytes()) {
                    Ok(msg) => inbox.push([Received { arrived_ns, msg }]),
                    Err(e) => inbox.refuse(&e),
                }
            })
            .await
            .map_err(zenoh_err)?;
        let token = s.liveliness().declare_token(net.keys.of(robot, &format!("alive/{}", side.name()))?);
        let token = token.await.map_err(zenoh_err)?;
        let peer = Arc::new(AtomicU8::new(Peer::Unknown as u8));
        let departures = Arc::new(AtomicU64::new(0));
        let (seen, gone) = (peer.clone(), departures.clone());
        let peer_watch = s
            .liveliness()
            .declare_subscriber(net.keys.of(robot, &format!("alive/{}", side.other().name()))?)
            .history(true)
            .callback(move |sample: Sample| {
                let state = if sample.kind() == SampleKind::Delete {
                    gone.fetch_add(1, Ordering::SeqCst);
                    Peer::Gone
                } else {
                    Peer::Alive
                };
                seen.store(state as u8, Ordering::SeqCst);
            })
            .await
            .map_err(zenoh_err)?;
        Ok(Self {
            publisher,
            inbox,
            peer,
            departures,
            clock,
            _subscriber: subscriber,
            _token: token,
            _peer_watch: peer_watch,
            _out: PhantomData,
        })
    }

    /// Messages refused so far, by reason (`foreign`, `wire_version`, `malformed`, `overflow`,
    /// `send_failed`).
    pub fn refused(&self) -> BTreeMap<&'static str, u64> {
        lock(&self.inbox).refusals.counts.clone()
    }
}

impl<Out: Serialize + Send, In: Send> LinkEndpoint<Out, In> for ZenohEndpoint<Out, In> {
    fn send(&mut self, msg: Out) -> Result<(), LinkError> {
        // Sent whether or not the other end is there: zenoh drops what nobody subscribes to, and
        // a member that is away is not an error for its sender (it dead-reckons meanwhile). A
        // failure is counted and told as the refusals are.
        if let Err(e) = put(&self.publisher, &msg) {
            lock(&self.inbox).refusals.count("send_failed", || format!("a message could not be sent: {e}"));
        }
        Ok(())
    }

    fn poll(&mut self) -> Vec<Received<In>> {
        lock(&self.inbox).take()
    }

    fn now_ns(&self) -> i64 {
        self.clock.now_ns()
    }

    fn peer(&self) -> Peer {
        match self.peer.load(Ordering::SeqCst) {
            x if x == Peer::Alive as u8 => Peer::Alive,
            x if x == Peer::Gone as u8 => Peer::Gone,
            _ => Peer::Unknown,
        }
    }

    fn departures(&self) -> u64 {
        self.departures.load(Ordering::SeqCst)
    }

    fn notices(&mut self) -> Vec<String> {
        lock(&self.inbox).notices()
    }
}

// ------------------------------------------------------------------------------------------------
// The simulator across processes.

/// One batch of a simulated device's samples, with the world's clock origin: the member's process
/// keeps its clock on the world's from it, and a new origin means a new world (a new mission).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimBatch<T> {
    /// Unix time (ns) of the world clock's zero.
    pub epoch_unix_ns: i64,
    pub samples: Vec<T>,
}

/// Nanoseconds since the Unix epoch, by this machine's clock.
pub fn unix_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// A world clock read in another process: the time since the world's origin, once the origin is
/// known (0 until then). Unix time is read once, when the origin is set; from then on the
/// monotonic clock runs it, as it runs the world's, so a step of the wall clock (NTP, an
/// operator) does not move it. On one machine it is the world's clock to the microsecond; across
/// machines it is as good as their NTP when the member started.
#[derive(Debug, Clone, Default)]
pub struct WorldClock {
    /// The origin (Unix ns), and this clock's reading at an instant of the monotonic clock.
    origin: Arc<Mutex<Option<(i64, i64, std::time::Instant)>>>,
}

impl WorldClock {
    /// The world's origin (Unix ns), if it has been set.
    pub fn epoch(&self) -> Option<i64> {
        lock(&self.origin).map(|(e, _, _)| e)
    }

    pub fn set_epoch(&self, epoch_unix_ns: i64) {
        let (unix, at) = (unix_now_ns(), std::time::Instant::now());
        *lock(&self.origin) = Some((epoch_unix_ns, unix.saturating_sub(epoch_unix_ns), at));
    }
}

impl Clock for WorldClock {
    fn now_ns(&self) -> i64 {
        lock(&self.origin).map_or(0, |(_, then_ns, at)| then_ns + at.elapsed().as_nanos() as i64)
    }
}

/// Publishes a simulated device's samples for a member in another process.
#[derive(Clone)]
pub struct SamplePublisher {
    publisher: Arc<zenoh::pubsub::Publisher<'static>>,
    epoch_unix_ns: i64,
}

impl SamplePublisher {
    /// On `robot`'s `device` key; `epoch_unix_ns` is the world clock's origin in Unix time.
    pub async fn open(net: &Net, robot: &str, device: &str, epoch_unix_ns: i64) -> Result<Self, NetError> {
        let key = net.keys.of(robot, &format!("sim/{device}"))?;
        let publisher = net.session.declare_publisher(key).await.map_err(zenoh_err)?;
        Ok(Self { publisher: Arc::new(publisher), epoch_unix_ns })
    }

    pub fn publish<T: Serialize>(&self, samples: Vec<T>) {
        let batch = SimBatch { epoch_unix_ns: self.epoch_unix_ns, samples };
        if let Err(e) = put(&self.publisher, &batch) {
            tracing::warn!(error = %e, "simulated samples for a member could not be published");
        }
    }
}

/// The newest world origin any of a member's simulated devices has been published with: the
/// member's process waits for it before it starts, and starts over when it changes (the leader
/// began a new mission, or was restarted).
#[derive(Clone)]
pub struct WorldWatch {
    latest: Arc<AtomicI64>,
    _subscriber: Arc<zenoh::pubsub::Subscriber<()>>,
}

impl WorldWatch {
    pub async fn open(net: &Net, robot: &str) -> Result<Self, NetError> {
        let latest = Arc::new(AtomicI64::new(0));
        let seen = latest.clone();
        let subscriber = net
            .session
            .declare_subscriber(net.keys.of(robot, "sim/*")?)
            .callback(move |sample: Sample| {
                if let Ok(b) = decode::<SimBatch<serde::de::IgnoredAny>>(&sample.payload().to_bytes()) {
                    seen.store(b.epoch_unix_ns, Ordering::SeqCst);
                }
            })
            .await
            .map_err(zenoh_err)?;
        Ok(Self { latest, _subscriber: Arc::new(subscriber) })
    }

    /// The latest world origin heard of (Unix ns).
    pub fn latest(&self) -> Option<i64> {
        Some(self.latest.load(Ordering::SeqCst)).filter(|&e| e != 0)
    }
}

/// A member's simulated device in another process: the samples the leader's world publishes for
/// it, those of the world its [`WorldClock`] follows (batches of another world are dropped).
pub struct SampleSource<T> {
    inbox: Arc<Mutex<Inbox<T>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl<T: DeserializeOwned + Send + 'static> SampleSource<T> {
    pub fn open(net: &Net, robot: &str, device: &str, clock: WorldClock) -> Result<Self, DriverError> {
        let fault = |e: String| DriverError::Fault(e);
        let key = net.keys.of(robot, &format!("sim/{device}")).map_err(|e| fault(e.to_string()))?;
        let inbox = Inbox::new(format!("the simulator's {device} for {robot}"));
        let to = inbox.clone();
        let subscriber = net
            .session
            .declare_subscriber(key)
            .callback(move |sample: Sample| {
                let mut inbox = lock(&to);
                match decode::<SimBatch<T>>(&sample.payload().to_bytes()) {
                    Ok(batch) if clock.epoch() == Some(batch.epoch_unix_ns) => inbox.push(batch.samples),
                    Ok(_) => {
                        let from = inbox.from.clone();
                        inbox
                            .refusals
                            .count("other_world", || format!("{from}: samples of another world dropped"))
                    }
                    Err(e) => inbox.refuse(&e),
                }
            })
            .wait()
            .map_err(|e| fault(format!("zenoh: {e}")))?;
        Ok(Self { inbox, _subscriber: subscriber })
    }
}

impl<T: Send> Source<T> for SampleSource<T> {
    fn poll(&mut self) -> Result<Vec<T>, DriverError> {
        Ok(lock(&self.inbox).take())
    }

    fn notices(&mut self) -> Vec<String> {
        lock(&self.inbox).notices()
    }
}

/// A member's simulated odometer, gyro and sonar in its own process: the samples the leader's
/// world publishes for it.
#[derive(Clone)]
pub struct NetSimProvider {
    pub net: Net,
    pub clock: WorldClock,
}

impl DriverProvider for NetSimProvider {
    fn provide(&self, robot: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        fn of<T: DeserializeOwned + Send + 'static>(
            p: &NetSimProvider,
            robot: &str,
            kind: DriverKind,
        ) -> DriverFactory<T> {
            let (p, robot) = (p.clone(), robot.to_owned());
            Arc::new(move || {
                Ok(Box::new(SampleSource::<T>::open(&p.net, &robot, kind.as_str(), p.clock.clone())?)
                    as Box<dyn Source<T>>)
            })
        }
        let id = robot.id.as_str();
        let factory = match kind {
            DriverKind::Odometer => AnyFactory::Odometer(of(self, id, kind)),
            DriverKind::Gyro => AnyFactory::Gyro(of(self, id, kind)),
            DriverKind::Sonar => AnyFactory::Sonar(of(self, id, kind)),
            _ => return Ok(None),
        };
        Ok(Some(Provided { factory, rate_hz: None }))
    }
}

#[cfg(test)]
mod tests;
