//! Sony VISCA pan-tilt cameras (EVI-D30/D31, EVI-D70/P, EVI-D100/P) over RS-232 and over IP.
//! [`codec`] frames packets and codes positions, [`ip`] is the VISCA-over-IP header, [`models`]
//! holds each model's ranges, units and speeds, [`client`] is the PTZ driver ([`ViscaPtz`]),
//! [`session`] its connection task and [`wire`] the line under it, [`emulator`] (with [`camera`])
//! an emulated camera for tests and `fleetloc emulate-visca`. Facts from `protocols/visca.md`.
//!
//! Signs: fleetloc's pan η is counter-clockwise positive (to the left); VISCA's positive pan is
//! to the right. The driver converts; everything below it speaks VISCA's sign.

pub mod camera;
pub mod client;
pub mod codec;
pub mod emulator;
pub mod ip;
pub mod models;
pub mod session;
#[cfg(test)]
mod tests;
pub mod wire;

pub use client::{ViscaConfig, ViscaError, ViscaPtz, ViscaStatus};
pub use models::ViscaModel;
