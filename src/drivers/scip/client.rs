//! The SCIP laser driver: a tokio task per connection that sets the sensor up, streams `MD`
//! scans of the configured fan and turns them into stamped [`LaserSample`]s, which
//! [`ScipLaser::poll`](Source::poll) hands out.
//!
//! A connection that fails (refused, closed, no scan for a while, a sensor that cannot produce
//! the configured fan) ends its task with an error that `poll` returns from then on: the
//! supervisor restarts the driver, and the new `ScipLaser` opens a new connection. Scans that
//! are dropped (bad checksum, malformed, an error status) are reported through `notices`.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::oneshot;

use super::codec::{scan_data, DecodeStats, Dropped, Message};
use super::command::{describe_status, echo_matches, FieldTooWide};
use super::params::{ParamsError, ScanPlan, ScipParams, SpecMismatch};
use super::setup::{open_transport, Connection, Transport};
use super::stamp::SensorClock;
use crate::drivers::clock::Clock;
use crate::drivers::{DriverError, LaserSample, Source};
use crate::model::laser::{LaserScan, LaserSpec};
use crate::sync::lock;

/// Which time a scan is stamped with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScanStamp {
    /// The sensor's own time stamp of the scan (converted with the clock sync and the drift
    /// estimate), at its centre beam: independent of transfer delays.
    Sensor,
    /// When the scan arrived, less `latency_ns` and the time from the centre beam to the last
    /// step: for sensors whose clock cannot be trusted.
    Arrival,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScipTimeouts {
    /// Opening the TCP connection.
    pub connect: Duration,
    /// The answer to one command of the set-up.
    pub reply: Duration,
    /// No scan for this long while streaming: the sensor is stale.
    pub no_scan: Duration,
}

impl Default for ScipTimeouts {
    fn default() -> Self {
        ScipTimeouts {
            connect: Duration::from_secs(3),
            reply: Duration::from_secs(1),
            no_scan: Duration::from_secs(1),
        }
    }
}

/// How to reach a sensor and what it must produce.
#[derive(Debug, Clone)]
pub struct ScipConfig {
    /// `tcp://192.168.0.10:10940` (UTM-30LX-EW, UST-10LX) or `serial:///dev/ttyACM0?baud=115200`
    /// (USB and RS-232 models; USB ignores the rate).
    pub address: String,
    /// The fan: its step must be a whole number of the sensor's steps, centred on the sensor's
    /// axis, inside its field of view and range (checked against `PP` at connection).
    pub spec: LaserSpec,
    pub stamp: ScanStamp,
    /// [`ScanStamp::Arrival`] only: from the end of the scan's last step to its arrival (the
    /// sensor's processing and the transfer; ~2–3 ms over USB or Ethernet, ~0.3 s for a
    /// full UTM scan at 115 200 bit/s).
    pub latency_ns: i64,
    pub timeouts: ScipTimeouts,
    /// TM1 round trips whose median offset syncs the clocks.
    pub sync_round_trips: usize,
}

impl ScipConfig {
    pub fn new(address: impl Into<String>, spec: LaserSpec) -> Self {
        ScipConfig {
            address: address.into(),
            spec,
            stamp: ScanStamp::Sensor,
            latency_ns: 2_000_000,
            timeouts: ScipTimeouts::default(),
            sync_round_trips: 10,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScipError {
    #[error("address {0:?}: use tcp://host:port or serial:///dev/ttyACM0?baud=115200")]
    Address(String),
    #[error("{0}: {1}")]
    Io(String, String),
    #[error("{address}: no answer to {command} within {timeout_ms} ms")]
    NoAnswer { address: String, command: String, timeout_ms: u128 },
    #[error("{address}: {command} refused with status {status:?} ({meaning})")]
    Refused { address: String, command: String, status: String, meaning: &'static str },
    #[error("{0}: {1}")]
    Params(String, ParamsError),
    #[error("{address}: the configured laser does not fit the sensor: {mismatch}")]
    Spec { address: String, mismatch: SpecMismatch },
    #[error("{0}: {1}")]
    Request(String, FieldTooWide),
    #[error("{0}: no scan for {1} ms")]
    Stale(String, u128),
    #[error("{0}: the sensor closed the connection")]
    Closed(String),
}

impl ScipError {
    pub fn driver_error(&self) -> DriverError {
        match self {
            ScipError::Stale(..) | ScipError::NoAnswer { .. } => DriverError::Timeout(self.to_string()),
            ScipError::Address(_) | ScipError::Io(..) | ScipError::Closed(_) => {
                DriverError::Disconnected(self.to_string())
            }
            _ => DriverError::Fault(self.to_string()),
        }
    }
}

/// What the set-up found out.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorInfo {
    pub params: ScipParams,
    /// The `VV` lines (VEND, PROD, FIRM, PROT, SERI).
    pub version: BTreeMap<String, String>,
    /// The `MD` request streamed.
    pub plan: ScanPlan,
    /// The sensor answered in SCIP 1.1 and was switched to 2.0.
    pub was_scip11: bool,
    /// The sensor was in the time adjust mode and was taken out of it.
    pub was_adjusting: bool,
    /// Sensor time minus robot time at the sync.
    pub clock_offset_ns: i64,
}

/// What the connection task shares with the driver.
#[derive(Debug, Default)]
pub struct Shared {
    pub info: Option<SensorInfo>,
    pub samples: VecDeque<LaserSample>,
    pub notices: VecDeque<String>,
    /// Notices beyond the kept maximum (`NOTICES`) that were counted, not kept.
    pub notices_dropped: u64,
    /// Why the connection ended (`None` while it lives).
    pub error: Option<ScipError>,
    pub decode: DecodeStats,
    pub scans: u64,
}

/// Samples kept before the oldest are dropped (a driver not polled).
const QUEUE: usize = 256;
/// Notices kept between two calls of `notices`.
const NOTICES: usize = 64;

impl Shared {
    fn notice(&mut self, text: String) {
        if self.notices.len() < NOTICES {
            self.notices.push_back(text);
        } else {
            self.notices_dropped += 1;
        }
    }
}

/// A Hokuyo over SCIP 2.0: one connection, opened when the driver is made.
pub struct ScipLaser {
    shared: Arc<Mutex<Shared>>,
    close: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<()>,
}

impl ScipLaser {
    /// Connects to `config.address` in the background (on the current tokio runtime): the
    /// first scans arrive after the set-up.
    pub fn connect(config: ScipConfig, clock: Arc<dyn Clock>) -> Result<ScipLaser, DriverError> {
        Self::spawn(config, clock, None)
    }

    /// The same over a byte stream opened elsewhere (`config.address` only names it).
    pub fn over(
        stream: impl Transport + 'static,
        config: ScipConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<ScipLaser, DriverError> {
        Self::spawn(config, clock, Some(Box::new(stream)))
    }

    fn spawn(
        config: ScipConfig,
        clock: Arc<dyn Clock>,
        stream: Option<Box<dyn Transport>>,
    ) -> Result<ScipLaser, DriverError> {
        let runtime = tokio::runtime::Handle::try_current().map_err(|_| {
            DriverError::Fault(format!("{}: the SCIP driver needs a tokio runtime", config.address))
        })?;
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (close, closed) = oneshot::channel();
        let s = shared.clone();
        let task = runtime.spawn(async move {
            let result = run(&config, clock, &s, closed, stream).await;
            let error = match result {
                Err(e) => {
                    tracing::warn!(laser = %config.address, %e, "SCIP connection ended");
                    e
                }
                Ok(()) => ScipError::Closed(config.address.clone()),
            };
            lock(&s).error = Some(error);
        });
        Ok(ScipLaser { shared, close: Some(close), task })
    }

    /// What the set-up found (once it is done).
    pub fn info(&self) -> Option<SensorInfo> {
        lock(&self.shared).info.clone()
    }

    pub fn stats(&self) -> DecodeStats {
        lock(&self.shared).decode
    }

    /// Scans delivered so far.
    pub fn scans(&self) -> u64 {
        lock(&self.shared).scans
    }

    pub fn failed(&self) -> Option<ScipError> {
        lock(&self.shared).error.clone()
    }

    /// QT, and the end of the connection (waited for up to 2 s).
    pub async fn close(mut self) {
        if let Some(c) = self.close.take() {
            let _ = c.send(());
        }
        let _ = tokio::time::timeout(Duration::from_secs(2), &mut self.task).await;
    }
}

impl Drop for ScipLaser {
    fn drop(&mut self) {
        // The task sends QT and ends (dropping the sender wakes it just the same).
        if let Some(c) = self.close.take() {
            let _ = c.send(());
        }
    }
}

impl Source<LaserSample> for ScipLaser {
    fn poll(&mut self) -> Result<Vec<LaserSample>, DriverError> {
        let mut s = lock(&self.shared);
        if let Some(e) = &s.error {
            return Err(e.driver_error());
        }
        Ok(s.samples.drain(..).collect())
    }

    fn notices(&mut self) -> Vec<String> {
        let mut s = lock(&self.shared);
        let mut out: Vec<String> = s.notices.drain(..).collect();
        let dropped = std::mem::take(&mut s.notices_dropped);
        if dropped > 0 {
            out.push(format!("{dropped} more notices like these"));
        }
        out
    }
}

async fn run(
    config: &ScipConfig,
    clock: Arc<dyn Clock>,
    shared: &Arc<Mutex<Shared>>,
    mut closed: oneshot::Receiver<()>,
    stream: Option<Box<dyn Transport>>,
) -> Result<(), ScipError> {
    let stream = match stream {
        Some(s) => s,
        None => open_transport(config).await?,
    };
    let mut conn = Connection::new(stream, config.address.clone());
    let setup = tokio::select! {
        r = conn.setup(config, clock.as_ref()) => Some(r),
        _ = &mut closed => None,
    };
    let Some(setup) = setup else {
        conn.quit(config.timeouts.reply).await;
        return Ok(());
    };
    let (info, sensor_clock) = setup?;
    let request = info.plan.request();
    let line = request.line().map_err(|e| ScipError::Request(config.address.clone(), e))?;
    lock(shared).info = Some(info.clone());
    let md = format!("{line}\n").into_bytes();
    let ack = conn.request(&md, config.timeouts.reply).await?;
    if ack.status != "00" {
        return Err(conn.refused(&md, &ack.status));
    }
    let mut scans = Scans { config, info, line, clock: sensor_clock, shared };
    let no_scan = config.timeouts.no_scan;
    let mut last_scan = tokio::time::Instant::now();
    loop {
        while let Some(frame) = conn.decoder.next_frame() {
            if scans.take(frame, clock.now_ns()) {
                last_scan = tokio::time::Instant::now();
            }
        }
        lock(shared).decode = conn.decoder.stats;
        tokio::select! {
            r = conn.read_some() => r?,
            _ = tokio::time::sleep_until(last_scan + no_scan) => {
                return Err(ScipError::Stale(config.address.clone(), no_scan.as_millis()));
            }
            _ = &mut closed => {
                conn.quit(config.timeouts.reply).await;
                return Ok(());
            }
        }
    }
}

/// Streamed replies to samples and notices.
struct Scans<'a> {
    config: &'a ScipConfig,
    info: SensorInfo,
    /// The `MD` request line, which every scan's echo starts with.
    line: String,
    clock: SensorClock,
    shared: &'a Arc<Mutex<Shared>>,
}

impl Scans<'_> {
    /// Handles one frame that arrived (was decoded) at `arrival_ns`: true if it was a scan.
    fn take(&mut self, frame: Result<Message, Dropped>, arrival_ns: i64) -> bool {
        let m = match frame {
            Ok(m) => m,
            Err(d) => {
                lock(self.shared).notice(format!("scan dropped: {d}"));
                return false;
            }
        };
        if !echo_matches(&m.echo, &self.line) {
            lock(self.shared)
                .notice(format!("unexpected reply {:?} (status {:?}) ignored", m.echo, m.status));
            return false;
        }
        match m.status.as_str() {
            "99" => {}
            "00" => return false,
            s => {
                lock(self.shared).notice(format!("scan skipped: status {s} ({})", describe_status(s)));
                return false;
            }
        }
        let plan = self.info.plan;
        let data = match scan_data(&m, 3) {
            Some(d) if d.values.len() == plan.beams => d,
            Some(d) => {
                let n = d.values.len();
                lock(self.shared).notice(format!("scan dropped: {n} values, expected {}", plan.beams));
                return false;
            }
            None => {
                lock(self.shared).notice("scan dropped: malformed time stamp or data".to_owned());
                return false;
            }
        };
        let p = &self.info.params;
        let step_ms = p.step_time_s() * 1e3;
        let centre_ms = p.afrt as f64 * step_ms;
        let end_ms = plan.end as f64 * step_ms;
        let stamp_ns = match self.config.stamp {
            ScanStamp::Sensor => {
                let t = self.clock.scan(data.timestamp_ms, centre_ms, end_ms, arrival_ns);
                if t.reset {
                    lock(self.shared).notice(
                        "the sensor's timer jumped (reset by another host?): clock offset re-anchored from arrival times"
                            .to_owned(),
                    );
                }
                t.stamp_ns
            }
            ScanStamp::Arrival => arrival_ns - self.config.latency_ns - ((end_ms - centre_ms) * 1e6) as i64,
        };
        let spec = &self.config.spec;
        let ranges_m = data
            .values
            .iter()
            .map(|mm| {
                let in_sensor = (p.dmin_mm..=p.dmax_mm).contains(mm);
                let r = *mm as f64 / 1000.0;
                (in_sensor && spec.is_valid_range(r)).then_some(r)
            })
            .collect();
        let mut s = lock(self.shared);
        s.samples.push_back(LaserSample { stamp_ns, scan: LaserScan { ranges_m } });
        while s.samples.len() > QUEUE {
            s.samples.pop_front();
        }
        s.scans += 1;
        true
    }
}
