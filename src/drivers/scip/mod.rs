//! Hokuyo SCIP 2.0 laser scanners (URG-04LX, UTM-30LX, UST-10LX) over USB/serial or TCP.
//! [`codec`] frames and checks the sensor's replies, [`command`] builds and parses requests,
//! [`params`] reads `PP` and fits a configured [`LaserSpec`](crate::model::laser::LaserSpec) to the
//! sensor, [`stamp`] turns sensor time into robot time, [`client`] is the driver
//! ([`ScipLaser`](client::ScipLaser)), [`emulator`] an in-process sensor for tests and
//! `fleetloc emulate-scip`. Facts from `protocols/scip2.md`.

pub mod codec;
pub mod command;
pub mod params;
pub mod stamp;

#[cfg(test)]
mod tests;
