//! The VISCA PTZ driver the actors poll: its configuration (the scenario's pan limits and rate,
//! the camera's address and model), [`ViscaPtz`] (a [`Ptz`] whose connection runs as a tokio task,
//! see [`super::session`]), and the conversion between fleetloc's pan η (counter-clockwise, to the
//! left, positive) and the camera's codes (positive to the right).
//!
//! A failed connection ends the task with an error, which `poll` returns: the supervisor restarts
//! the driver, and the new one opens a new connection.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;

use super::codec::Version;
use super::models::ViscaModel;
use crate::config::PtzConfig;
use crate::drivers::clock::Clock;
use crate::drivers::{DriverError, PanSample, Ptz, Source};
use crate::model::camera::PanUnit;
use crate::sync::lock;

/// How to reach a VISCA camera and how to drive it.
#[derive(Debug, Clone, PartialEq)]
pub struct ViscaConfig {
    /// `serial:///dev/ttyUSB0?baud=9600` (RS-232; 9600 baud when not given), or
    /// `udp://host:52381` (VISCA over IP; `?local_port=52381` binds that local port, which some
    /// cameras require; any free port otherwise).
    pub address: String,
    pub model: ViscaModel,
    /// The camera's address on the serial ring (1–7, in ring order). Over IP it is always 1.
    pub camera: u8,
    /// The scenario's pan limits, in fleetloc's sign (counter-clockwise positive).
    pub min_pan_rad: f64,
    pub max_pan_rad: f64,
    /// The pan speed code is the fastest whose speed stays within this.
    pub max_pan_rate_rad_s: f64,
    /// The tilt every motion command holds, in VISCA's sign (up positive).
    pub tilt_rad: f64,
    /// How often the pan position is asked for (each reply is a [`PanSample`]).
    pub poll_interval: Duration,
    /// How long to wait for the answer (ACK, inquiry reply, error) to a request. Also the pace of
    /// retransmission over IP (libvisca-ip waits 100 ms, then 1 s).
    pub reply_timeout: Duration,
    /// Over IP: how many times a request that got no answer is sent again (same sequence number)
    /// before the driver fails with a timeout. A serial line does not lose replies: a missing one
    /// is a timeout at once.
    pub retries: u32,
    /// Subtracted from the midpoint of an inquiry's send and its reply's receipt to stamp samples.
    pub latency_ns: i64,
}

impl ViscaConfig {
    pub fn new(
        address: impl Into<String>,
        model: ViscaModel,
        limits: PanUnit,
        max_pan_rate_rad_s: f64,
    ) -> Self {
        Self {
            address: address.into(),
            model,
            camera: 1,
            min_pan_rad: limits.min_pan_rad,
            max_pan_rad: limits.max_pan_rad,
            max_pan_rate_rad_s,
            tilt_rad: 0.0,
            poll_interval: Duration::from_millis(50),
            reply_timeout: Duration::from_millis(200),
            retries: 2,
            latency_ns: 0,
        }
    }

    /// The scenario's PTZ section gives the limits, the rate and the poll interval (1 / rate_hz).
    pub fn from_ptz(address: impl Into<String>, model: ViscaModel, ptz: &PtzConfig) -> Self {
        let mut c = Self::new(address, model, ptz.pan_unit(), ptz.max_pan_rate_deg_s.to_radians());
        if ptz.rate_hz > 0.0 && ptz.rate_hz.is_finite() {
            c.poll_interval = Duration::from_secs_f64(1.0 / ptz.rate_hz);
        }
        c
    }

    pub fn validate(&self) -> Result<(), ViscaError> {
        let bad = |what: String| Err(ViscaError::Config(what));
        if !(1..=7).contains(&self.camera) {
            return bad(format!("camera address {} is not 1..=7", self.camera));
        }
        if !(self.min_pan_rad.is_finite()
            && self.max_pan_rad.is_finite()
            && self.min_pan_rad <= self.max_pan_rad)
        {
            return bad(format!("pan limits [{}, {}] rad", self.min_pan_rad, self.max_pan_rad));
        }
        if !(self.max_pan_rate_rad_s > 0.0) || !self.max_pan_rate_rad_s.is_finite() {
            return bad(format!("max pan rate {} rad/s", self.max_pan_rate_rad_s));
        }
        if !self.tilt_rad.is_finite() {
            return bad(format!("tilt {} rad", self.tilt_rad));
        }
        if self.poll_interval.is_zero() || self.reply_timeout.is_zero() {
            return bad("poll interval and reply timeout must be positive".into());
        }
        Ok(())
    }

    /// The pan code that points the camera at fleetloc's `pan_rad`: clamped to the scenario's
    /// limits, then to the model's range; the sign flips (VISCA pans right for positive codes).
    pub fn pan_code(&self, pan_rad: f64) -> i16 {
        let eta = pan_rad.clamp(self.min_pan_rad, self.max_pan_rad);
        self.model.pan().code(-eta.to_degrees())
    }

    /// fleetloc's pan of a camera pan code.
    pub fn pan_rad(&self, code: i16) -> f64 {
        -self.model.pan().deg(code).to_radians()
    }

    pub fn tilt_code(&self) -> i16 {
        self.model.tilt().code(self.tilt_rad.to_degrees())
    }

    /// Pan and tilt speed codes: the fastest within the configured pan rate (the tilt, which only
    /// moves to its held angle, at the same angular rate), and whether the pan one could be found.
    pub fn speeds(&self) -> (u8, u8, bool) {
        let rate_deg_s = self.max_pan_rate_rad_s.to_degrees();
        let (vv, ok) = self.model.pan_speed_within(rate_deg_s);
        let (ww, _) = self.model.tilt_speed_within(rate_deg_s);
        (vv, ww, ok)
    }
}

/// Why the connection failed (or could not start).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ViscaError {
    #[error("address {0:?}: use serial:///dev/ttyUSB0?baud=9600 or udp://host:52381")]
    Address(String),
    #[error("VISCA configuration: {0}")]
    Config(String),
    #[error("{0}: {1}")]
    Io(String, String),
    #[error("{0}: the line closed")]
    Closed(String),
    #[error("{0}: no answer to {1} after {2} tries")]
    Timeout(String, String, u32),
    /// The camera rejected our own packet as malformed: a bug in the driver, not a condition.
    #[error("{0}: the camera rejected {1} as malformed ({2})")]
    Protocol(String, String, String),
    #[error("{0}: camera {1} is not on the ring ({2} camera(s) answered AddressSet)")]
    NoCamera(String, u8, u8),
}

impl From<ViscaError> for DriverError {
    fn from(e: ViscaError) -> DriverError {
        match &e {
            ViscaError::Timeout(..) => DriverError::Timeout(e.to_string()),
            ViscaError::Io(..) | ViscaError::Closed(..) => DriverError::Disconnected(e.to_string()),
            ViscaError::Address(..)
            | ViscaError::Config(..)
            | ViscaError::Protocol(..)
            | ViscaError::NoCamera(..) => DriverError::Fault(e.to_string()),
        }
    }
}

/// Counters of the connection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionStats {
    /// Requests sent (retransmissions not included).
    pub requests: u64,
    pub retransmits: u64,
    pub motion_commands: u64,
    pub completions: u64,
    pub samples: u64,
    /// Error replies from the camera (any code).
    pub camera_errors: u64,
    /// Replies that belonged to nothing outstanding (late, or a sequence number never sent).
    pub stale_replies: u64,
    /// Datagrams from an address other than the camera's.
    pub foreign_datagrams: u64,
    /// Bytes or datagrams that did not decode.
    pub bad_input: u64,
    /// `0F 01` answers: a retransmitted request had already been served.
    pub sequence_errors: u64,
}

/// What the driver knows about the connection.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViscaStatus {
    /// CAM_VersionInq's answer, once the camera is open.
    pub version: Option<Version>,
    /// Serial: cameras on the ring (AddressSet's reply − 1).
    pub cameras_on_ring: Option<u8>,
    /// The last pan code read and the last target code sent.
    pub pan_code: Option<i16>,
    pub target_code: Option<i16>,
    pub pan_speed: u8,
    pub tilt_speed: u8,
    pub stats: SessionStats,
}

/// What the connection task shares with the driver.
#[derive(Debug, Default)]
pub struct Shared {
    pub samples: VecDeque<PanSample>,
    pub notices: Vec<String>,
    pub status: ViscaStatus,
    /// Why the connection ended (`None` while it lives).
    pub error: Option<ViscaError>,
}

/// Samples and notices kept for a driver that is not polled.
pub(super) const QUEUE: usize = 1024;

impl Shared {
    pub(super) fn notice(&mut self, text: String) {
        tracing::debug!(notice = %text, "VISCA");
        if self.notices.len() < QUEUE {
            self.notices.push(text);
        }
    }
}

/// A VISCA pan-tilt unit: reports its pan, turns to the commanded one.
pub struct ViscaPtz {
    config: ViscaConfig,
    shared: Arc<Mutex<Shared>>,
    target: watch::Sender<Option<i16>>,
    task: tokio::task::JoinHandle<()>,
}

impl ViscaPtz {
    /// Opens the connection in the background (samples arrive once the camera answers). Needs a
    /// tokio runtime (an error without one). Fails at once on a configuration it cannot use.
    pub fn spawn(config: ViscaConfig, clock: Arc<dyn Clock>) -> Result<ViscaPtz, ViscaError> {
        config.validate()?;
        super::wire::check_address(&config.address)?;
        Self::start(config, clock, None)
    }

    /// The serial protocol over any byte stream (an in-memory pipe to the emulator in tests);
    /// `config.address` only names it in messages.
    pub fn over_stream<S>(
        stream: S,
        config: ViscaConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<ViscaPtz, ViscaError>
    where
        S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
    {
        config.validate()?;
        Self::start(config, clock, Some(Box::new(stream)))
    }

    fn start(
        config: ViscaConfig,
        clock: Arc<dyn Clock>,
        stream: Option<Box<dyn super::wire::Transport>>,
    ) -> Result<Self, ViscaError> {
        let runtime = tokio::runtime::Handle::try_current()
            .map_err(|_| ViscaError::Config("the VISCA driver needs a tokio runtime".into()))?;
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (target, target_rx) = watch::channel(None);
        let (vv, _, ok) = config.speeds();
        if !ok {
            lock(&shared).notice(format!(
                "{}: even the slowest pan speed ({:.1} °/s) exceeds the configured {:.1} °/s",
                config.address,
                config.model.pan_speed_deg_s(vv),
                config.max_pan_rate_rad_s.to_degrees()
            ));
        }
        let (s, c) = (shared.clone(), config.clone());
        let task = runtime.spawn(async move {
            let result = super::session::run(c.clone(), clock, s.clone(), target_rx, stream).await;
            let error = match result {
                Err(e) => {
                    tracing::warn!(camera = %c.address, %e, "VISCA connection ended");
                    e
                }
                Ok(()) => ViscaError::Closed(c.address.clone()),
            };
            lock(&s).error = Some(error);
        });
        Ok(ViscaPtz { config, shared, target, task })
    }

    pub fn status(&self) -> ViscaStatus {
        lock(&self.shared).status.clone()
    }

    /// Why the connection ended, if it has.
    pub fn failed(&self) -> Option<ViscaError> {
        lock(&self.shared).error.clone()
    }

    pub fn config(&self) -> &ViscaConfig {
        &self.config
    }
}

impl Drop for ViscaPtz {
    fn drop(&mut self) {
        // The camera finishes (or holds) its last move by itself; the line is freed at once so
        // that a restarted driver can open it again.
        self.task.abort();
    }
}

impl Source<PanSample> for ViscaPtz {
    fn poll(&mut self) -> Result<Vec<PanSample>, DriverError> {
        let mut s = lock(&self.shared);
        if let Some(e) = &s.error {
            return Err(e.clone().into());
        }
        Ok(s.samples.drain(..).collect())
    }

    fn notices(&mut self) -> Vec<String> {
        std::mem::take(&mut lock(&self.shared).notices)
    }
}

impl Ptz for ViscaPtz {
    fn command_pan(&mut self, pan_rad: f64) -> Result<(), DriverError> {
        if !pan_rad.is_finite() {
            return Err(DriverError::Fault(format!("pan command {pan_rad} is not a finite angle")));
        }
        // The latest target replaces one not yet sent; the task sends it when it may.
        self.target.send_replace(Some(self.config.pan_code(pan_rad)));
        Ok(())
    }
}
