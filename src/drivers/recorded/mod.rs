//! Recorded data played back through the same actors as the simulator and real devices.

use crate::drivers::provider::DriverKind;

pub mod mcap;
pub mod mrclam;
pub mod playback;

/// The topic a device's samples are recorded on: `/<robot>/<device>`.
pub fn device_topic(robot: &str, kind: DriverKind) -> String {
    format!("/{robot}/{kind}")
}
