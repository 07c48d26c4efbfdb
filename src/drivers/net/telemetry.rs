//! The leader's telemetry on zenoh: every event its WebSocket streams (poses, status, health,
//! observations, mission states), as the same JSON, so that a second dashboard or any zenoh
//! client can follow the group wherever it runs.
//!
//! ```text
//! fleetloc/G/telemetry/<robot>/<type>   an event about one robot: pose, status, health, observation
//! fleetloc/G/telemetry/<type>           one about none: mission (and health of no robot's part)
//! ```
//!
//! The payload is the event's JSON, zenoh encoding `application/json`, with its `type` field as in
//! the key. Telemetry yields to the group's own traffic: it is published at low priority and
//! dropped, not queued, under congestion — except a mission's states, few and each one a follower
//! must see (its end above all), which wait for room at data priority.

use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};

use super::*;

impl Keys {
    /// The key of a telemetry event of type `kind` about `robot` (a name that cannot be one key
    /// chunk is taken as no robot's).
    pub fn telemetry(&self, robot: Option<&str>, kind: &str) -> String {
        match robot.filter(|r| valid_id(r)) {
            Some(r) => format!("fleetloc/{}/telemetry/{r}/{kind}", self.group),
            None => format!("fleetloc/{}/telemetry/{kind}", self.group),
        }
    }

    /// Every telemetry key of the group.
    pub fn all_telemetry(&self) -> String {
        format!("fleetloc/{}/telemetry/**", self.group)
    }
}

/// Publishes the leader's telemetry on the group's session.
pub struct TelemetryPublisher {
    net: Net,
    failures: Mutex<Refusals>,
}

impl TelemetryPublisher {
    pub fn new(net: &Net) -> Self {
        Self { net: net.clone(), failures: Mutex::default() }
    }

    /// Publishes `json`, an event of type `kind` about `robot`. A put zenoh refuses is counted and
    /// logged (the first and at every doubling); it never stops the telemetry.
    pub async fn publish(&self, robot: Option<&str>, kind: &str, json: String) {
        let key = self.net.keys.telemetry(robot, kind);
        let (priority, congestion) = match kind {
            "mission" => (Priority::Data, CongestionControl::Block),
            _ => (Priority::DataLow, CongestionControl::Drop),
        };
        let put = self
            .net
            .session
            .put(key, json)
            .encoding(Encoding::APPLICATION_JSON)
            .priority(priority)
            .congestion_control(congestion);
        if let Err(e) = put.await {
            let mut failures = lock(&self.failures);
            failures.count("send_failed", || format!("telemetry could not be published on zenoh: {e}"));
            for notice in std::mem::take(&mut failures.notices) {
                tracing::warn!("{notice}");
            }
        }
    }
}

/// A follower of a group's telemetry (a second dashboard, a test): each event's key and JSON,
/// in the order they arrive. A payload that is not JSON is refused and counted as malformed.
pub struct TelemetryFeed {
    inbox: Arc<Mutex<Inbox<(String, serde_json::Value)>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl TelemetryFeed {
    pub async fn open(net: &Net) -> Result<Self, NetError> {
        let inbox = Inbox::new(format!("group {}'s telemetry", net.keys.group));
        let into = inbox.clone();
        let subscriber = net
            .session
            .declare_subscriber(net.keys.all_telemetry())
            .callback(move |sample: Sample| {
                let key = sample.key_expr().as_str().to_owned();
                let mut inbox = lock(&into);
                match serde_json::from_slice(&sample.payload().to_bytes()) {
                    Ok(event) => inbox.push([(key, event)]),
                    Err(e) => inbox.refuse(&WireError::Malformed(format!("{key}: {e}"))),
                }
            })
            .await
            .map_err(zenoh_err)?;
        Ok(Self { inbox, _subscriber: subscriber })
    }

    /// The events received since the last call.
    pub fn take(&self) -> Vec<(String, serde_json::Value)> {
        lock(&self.inbox).take()
    }

    /// What was refused, said once per reason and at every doubling.
    pub fn notices(&self) -> Vec<String> {
        lock(&self.inbox).notices()
    }
}
