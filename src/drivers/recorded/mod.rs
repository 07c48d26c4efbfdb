//! Recorded data played back through the same actors as the simulator and real devices.

pub mod mcap;
pub mod mrclam;
