//! The boundary to the world: one trait per kind of device, with mock, simulated, recorded and
//! real implementations behind it. Every sample carries the time it was valid (`stamp_ns`) in the
//! clock of the robot that took it; drivers never stamp with "now" at the consumer.
//!
//! Drivers are polled: `poll` returns every sample produced since the last call (possibly none) or a
//! typed error. They may also panic or stall; they do not hide failures — the actors' supervisor
//! restarts them.

pub mod arcos;
pub mod clock;
pub mod link;
pub mod mock;
pub mod net;
pub mod provider;
pub mod recorded;
pub mod scip;
pub mod sim;
pub mod transport;
pub mod video;
pub mod visca;

use opencv::core::Mat;
use serde::{Deserialize, Serialize};

use crate::model::laser::LaserScan;
use crate::model::stamped::Stamped;

/// Why a driver could not deliver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    #[error("device disconnected: {0}")]
    Disconnected(String),
    #[error("device timed out: {0}")]
    Timeout(String),
    #[error("corrupt data from device: {0}")]
    Corrupt(String),
    #[error("device fault: {0}")]
    Fault(String),
}

/// Wheel speeds from the odometer (average over the interval that ends at the stamp).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OdometerSample {
    pub stamp_ns: i64,
    pub left_mps: f64,
    pub right_mps: f64,
}

/// Forward and angular velocity of a robot whose base reports (or was commanded) a unicycle
/// velocity rather than wheel speeds; holds from its stamp until the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VelocitySample {
    pub stamp_ns: i64,
    pub v_mps: f64,
    pub w_rad_s: f64,
}

/// Yaw rate from the gyro (average over the interval that ends at the stamp).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GyroSample {
    pub stamp_ns: i64,
    pub yaw_rate_rad_s: f64,
}

/// One laser scan (beam `i` at `LaserSpec::beam_angle_rad(i)` in the scanner frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaserSample {
    pub stamp_ns: i64,
    pub scan: LaserScan,
}

impl Stamped for LaserSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}

pub use crate::model::sonar::SonarReading;

/// One reading per sonar of the array, in the array's order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SonarSample {
    pub stamp_ns: i64,
    pub readings: Vec<SonarReading>,
}

/// The pan angle η of the PTZ unit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PanSample {
    pub stamp_ns: i64,
    pub pan_rad: f64,
}

impl Stamped for PanSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}

/// A camera frame (BGR, 8 bits per channel) stamped with its capture time.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    pub stamp_ns: i64,
    pub image: Mat,
}

/// A device that produces samples of type `T`.
pub trait Source<T>: Send {
    /// Every sample produced since the last call, oldest first.
    fn poll(&mut self) -> Result<Vec<T>, DriverError>;

    /// Problems since the last call that did not stop the device (a corrupt packet dropped, a
    /// command the device refused): the sensor actor reports each as a health warning. Fatal
    /// problems are `poll`'s errors instead.
    fn notices(&mut self) -> Vec<String> {
        Vec::new()
    }
}

/// Wheel odometer (§III.B).
pub trait Odometer: Source<OdometerSample> {}
impl<S: Source<OdometerSample>> Odometer for S {}
/// Gyroscope (§III.B).
pub trait Gyro: Source<GyroSample> {}
impl<S: Source<GyroSample>> Gyro for S {}
/// Laser scanner (§III.A.1).
pub trait Laser: Source<LaserSample> {}
impl<S: Source<LaserSample>> Laser for S {}
/// Sonar array (§III.A.2).
pub trait SonarArray: Source<SonarSample> {}
impl<S: Source<SonarSample>> SonarArray for S {}
/// Camera (§III.A.3).
pub trait Camera: Source<CameraFrame> {}
impl<S: Source<CameraFrame>> Camera for S {}

/// The pan unit: reports its angle and accepts a commanded one.
pub trait Ptz: Source<PanSample> {
    /// Where the unit should turn to (it moves there at its own rate, within its limits).
    fn command_pan(&mut self, pan_rad: f64) -> Result<(), DriverError>;
}

/// Where the actors put the pan they want (the gaze); the PTZ driver picks it up at its next poll.
/// It lives outside the driver so that a restarted driver still gets the latest command.
pub type PanCommand = std::sync::Arc<std::sync::Mutex<Option<f64>>>;

/// A PTZ driver that applies the latest wanted pan before each poll.
pub struct CommandedPtz {
    pub inner: Box<dyn Ptz>,
    pub command: PanCommand,
}

impl Source<PanSample> for CommandedPtz {
    fn poll(&mut self) -> Result<Vec<PanSample>, DriverError> {
        let wanted = crate::sync::lock(&self.command).take();
        if let Some(pan) = wanted {
            self.inner.command_pan(pan)?;
        }
        self.inner.poll()
    }

    fn notices(&mut self) -> Vec<String> {
        self.inner.notices()
    }
}
