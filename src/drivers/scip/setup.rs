//! The driver's side of a connection: opening it (TCP or serial), one command and its reply
//! with retries, and the set-up before streaming — QT (with the SCIP 1.1 and adjust-mode
//! recoveries), VV, PP, the spec check, and the clock sync over TM0/TM1…/TM2.

use std::collections::BTreeMap;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use super::client::{ScipConfig, ScipError, SensorInfo};
use super::codec::{Decoder, Message};
use super::command::{describe_status, PP, QT, SCIP2, TM0, TM1, TM2, VV};
use super::params::ScipParams;
use super::stamp::{RoundTrip, SensorClock};
use crate::drivers::clock::Clock;

pub use crate::drivers::transport::Transport;

/// Tries per command of the set-up (no answer, or a corrupt one).
const ATTEMPTS: usize = 3;

pub async fn open_transport(config: &ScipConfig) -> Result<Box<dyn Transport>, ScipError> {
    crate::drivers::transport::open(&config.address, config.timeouts.connect).await.map_err(|e| match e {
        crate::drivers::transport::OpenError::Address => ScipError::Address(config.address.clone()),
        crate::drivers::transport::OpenError::Io(e) => ScipError::Io(config.address.clone(), e),
    })
}

/// The byte stream and its decoder.
pub struct Connection {
    stream: Box<dyn Transport>,
    pub decoder: Decoder,
    pub address: String,
    /// Replies thrown away while waiting for another (queued scans before QT's echo, say).
    pub discarded: u64,
}

fn text(command: &[u8]) -> String {
    String::from_utf8_lossy(command.strip_suffix(b"\n").unwrap_or(command)).into_owned()
}

impl Connection {
    pub fn new(stream: Box<dyn Transport>, address: String) -> Self {
        Connection { stream, decoder: Decoder::default(), address, discarded: 0 }
    }

    pub async fn send(&mut self, bytes: &[u8]) -> Result<(), ScipError> {
        self.stream.write_all(bytes).await.map_err(|e| ScipError::Io(self.address.clone(), e.to_string()))
    }

    /// Reads what is there into the decoder (waits for at least one byte).
    pub async fn read_some(&mut self) -> Result<(), ScipError> {
        let mut buf = [0u8; 4096];
        match self.stream.read(&mut buf).await {
            Ok(0) => Err(ScipError::Closed(self.address.clone())),
            Ok(n) => {
                self.decoder.push(buf.get(..n).unwrap_or_default());
                Ok(())
            }
            Err(e) => Err(ScipError::Io(self.address.clone(), e.to_string())),
        }
    }

    /// Sends `command` and returns the reply that echoes it, skipping any other; sent again
    /// when no reply (or a corrupt one) came within `timeout`.
    pub async fn request(&mut self, command: &[u8], timeout: Duration) -> Result<Message, ScipError> {
        let echo = text(command);
        for _ in 0..ATTEMPTS {
            self.send(command).await?;
            let deadline = tokio::time::Instant::now() + timeout;
            'wait: loop {
                while let Some(frame) = self.decoder.next_frame() {
                    match frame {
                        Ok(m) if m.echo == echo => return Ok(m),
                        Err(d) if d.echo == echo => {
                            tracing::debug!(laser = %self.address, %d, "corrupt reply, asking again");
                            break 'wait;
                        }
                        _ => self.discarded += 1,
                    }
                }
                match tokio::time::timeout_at(deadline, self.read_some()).await {
                    Err(_) => break 'wait,
                    Ok(r) => r?,
                }
            }
        }
        Err(ScipError::NoAnswer {
            address: self.address.clone(),
            command: echo,
            timeout_ms: timeout.as_millis(),
        })
    }

    /// A request whose reply must carry one of `ok` statuses.
    async fn expect(&mut self, command: &[u8], ok: &[&str], timeout: Duration) -> Result<Message, ScipError> {
        let m = self.request(command, timeout).await?;
        if ok.contains(&m.status.as_str()) {
            Ok(m)
        } else {
            Err(self.refused(command, &m.status))
        }
    }

    pub fn refused(&self, command: &[u8], status: &str) -> ScipError {
        ScipError::Refused {
            address: self.address.clone(),
            command: text(command),
            status: status.to_owned(),
            meaning: describe_status(status),
        }
    }

    /// QT, and its echo waited for (scans still queued are skipped): the polite goodbye.
    pub async fn quit(&mut self, timeout: Duration) {
        if let Err(e) = self.request(QT, timeout).await {
            tracing::debug!(laser = %self.address, %e, "no answer to the closing QT");
        }
    }

    /// QT until the sensor answers `00`: a SCIP 1.1 sensor (`E` or a bare echo) is switched to
    /// 2.0, one left in the adjust mode (`0E`) is taken out with TM2. Returns (was SCIP 1.1, was
    /// adjusting).
    async fn stop_and_recover(&mut self, timeout: Duration) -> Result<(bool, bool), ScipError> {
        let (mut scip11, mut adjusting) = (false, false);
        loop {
            let qt = self.request(QT, timeout).await?;
            match qt.status.as_str() {
                "00" => return Ok((scip11, adjusting)),
                "E" | "" if !scip11 => {
                    tracing::info!(laser = %self.address, "sensor speaks SCIP 1.1: switching it to 2.0");
                    scip11 = true;
                    let r = self.request(SCIP2, timeout).await?;
                    if !r.status.starts_with('0') {
                        return Err(self.refused(SCIP2, &r.status));
                    }
                }
                "0E" if !adjusting => {
                    tracing::warn!(laser = %self.address, "sensor was left in time adjust mode: leaving it (TM2)");
                    adjusting = true;
                    self.expect(TM2, &["00", "03"], timeout).await?;
                }
                s => return Err(self.refused(QT, s)),
            }
        }
    }

    /// Everything before `MD`: stop, identify, read and check the parameters, sync the clock.
    pub async fn setup(
        &mut self,
        config: &ScipConfig,
        clock: &dyn Clock,
    ) -> Result<(SensorInfo, SensorClock), ScipError> {
        let timeout = config.timeouts.reply;
        let (was_scip11, was_adjusting) = self.stop_and_recover(timeout).await?;
        let vv = self.request(VV, timeout).await?;
        let version: BTreeMap<String, String> =
            if vv.status == "00" { vv.key_values() } else { BTreeMap::new() };
        let field = |k: &str| version.get(k).map(String::as_str).unwrap_or("?");
        tracing::info!(
            laser = %self.address,
            product = field("PROD"),
            firmware = field("FIRM"),
            protocol = field("PROT"),
            serial = field("SERI"),
            "SCIP sensor"
        );
        let pp = self.expect(PP, &["00"], timeout).await?;
        let params = ScipParams::from_key_values(&pp.key_values())
            .map_err(|e| ScipError::Params(self.address.clone(), e))?;
        let plan = params
            .plan(&config.spec)
            .map_err(|mismatch| ScipError::Spec { address: self.address.clone(), mismatch })?;
        // Clock sync: the timer read over round trips in the adjust mode.
        self.expect(TM0, &["00", "02"], timeout).await?;
        let mut trips = Vec::with_capacity(config.sync_round_trips);
        for _ in 0..config.sync_round_trips.max(1) {
            let sent_ns = clock.now_ns();
            let m = self.expect(TM1, &["00"], timeout).await?;
            let received_ns = clock.now_ns();
            if let Some(sensor_ms) = m.timestamp_ms() {
                trips.push(RoundTrip { sent_ns, sensor_ms, received_ns });
            }
        }
        self.expect(TM2, &["00", "03"], timeout).await?;
        let sensor_clock = SensorClock::from_round_trips(&trips).ok_or_else(|| ScipError::NoAnswer {
            address: self.address.clone(),
            command: "TM1 (with a time stamp)".into(),
            timeout_ms: timeout.as_millis(),
        })?;
        let worst_rtt_us = trips.iter().map(|t| (t.received_ns - t.sent_ns) / 1000).max().unwrap_or(0);
        tracing::info!(
            laser = %self.address,
            offset_ms = sensor_clock.offset_ns() as f64 / 1e6,
            worst_rtt_us,
            "sensor clock synced"
        );
        let info = SensorInfo {
            params,
            version,
            plan,
            was_scip11,
            was_adjusting,
            clock_offset_ns: sensor_clock.offset_ns(),
        };
        Ok((info, sensor_clock))
    }
}
