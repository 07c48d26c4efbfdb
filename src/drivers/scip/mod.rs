//! Hokuyo SCIP 2.0 laser scanners (URG-04LX, UTM-30LX, UST-10LX) over USB/serial or TCP.
//! [`codec`] frames and checks the sensor's replies, [`command`] builds and parses requests,
//! [`params`] reads `PP` and fits a configured [`LaserSpec`](crate::model::laser::LaserSpec) to the
//! sensor, [`stamp`] turns sensor time into robot time, [`setup`] and [`client`] are the driver
//! ([`ScipLaser`]), [`emulator`] (with [`sensor`] and [`scene`]) an in-process sensor for tests and
//! `fleetloc emulate-scip`. Facts from `protocols/scip2.md`.

pub mod client;
pub mod codec;
pub mod command;
pub mod emulator;
pub mod params;
pub mod scene;
pub mod sensor;
pub mod setup;
pub mod stamp;

pub use client::{ScanStamp, ScipConfig, ScipError, ScipLaser, ScipTimeouts, SensorInfo};
pub use emulator::{EmulatorOptions, ScipEmulator};
pub use params::{ScipModel, ScipParams};
pub use scene::{Circle, Scene};

#[cfg(test)]
mod tests;
