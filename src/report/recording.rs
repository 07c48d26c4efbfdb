//! What a mission's recording holds: for the report, so that a reader of the file (Foxglove, the
//! Python `mcap` library, `fleetloc replay mcap`) can be checked against what the mission says it
//! wrote.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The MCAP file a mission was recorded to.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RecordingSummary {
    pub path: String,
    /// Size of the finished file.
    pub bytes: u64,
    /// Messages written, by topic (`/leader/odometer`, `/amigo-1/estimate`, `/log`, …).
    pub messages: BTreeMap<String, u64>,
    /// How camera frames were stored: `jpeg` (with its quality), `png` (lossless) or `none`.
    pub frames: String,
    /// Messages that never reached the file: the telemetry recorder fell behind the hub, or a
    /// write failed. Zero in a complete recording.
    pub lost: u64,
}

impl RecordingSummary {
    /// Messages written, over every topic.
    pub fn total_messages(&self) -> u64 {
        self.messages.values().sum()
    }
}
