//! Counters of the API itself, and `/metrics` in the Prometheus text format (version 0.0.4): the
//! API's counters plus what the telemetry hub knows of the fleet.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use crate::actors::supervisor::MissionRecord;
use crate::actors::telemetry::FleetSnapshot;

/// Upper bounds (seconds) of the stream-latency histogram buckets.
const LATENCY_BUCKETS_S: [f64; 10] = [0.0005, 0.001, 0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0];

/// A cumulative histogram with fixed buckets.
#[derive(Debug, Default)]
pub struct Histogram {
    counts: [AtomicU64; LATENCY_BUCKETS_S.len()],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

impl Histogram {
    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        if let Some(i) = LATENCY_BUCKETS_S.iter().position(|b| s <= *b) {
            self.counts[i].fetch_add(1, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
    }

    fn render(&self, out: &mut String, name: &str) {
        let mut cumulative = 0;
        for (b, c) in LATENCY_BUCKETS_S.iter().zip(&self.counts) {
            cumulative += c.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cumulative}");
        }
        let count = self.count.load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(out, "{name}_sum {}", self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9);
        let _ = writeln!(out, "{name}_count {count}");
    }
}

/// What the API counts about itself.
#[derive(Debug, Default)]
pub struct ApiMetrics {
    /// Responses by status code.
    pub responses: Mutex<BTreeMap<u16, u64>>,
    pub ws_clients: AtomicU64,
    pub ws_frames_sent: AtomicU64,
    /// Frames replaced by a newer one for the same robot before a slow client took them.
    pub ws_frames_superseded: AtomicU64,
    /// Frames lost because a client's queue of non-pose events was full, or the fan-out lagged.
    pub ws_frames_dropped: AtomicU64,
    /// From the hub's broadcast to the frame written to a client's socket.
    pub stream_latency: Histogram,
    /// Inline scenarios refused for a device the server does not allow, by kind of device.
    pub devices_refused: Mutex<BTreeMap<&'static str, u64>>,
}

impl ApiMetrics {
    pub fn count_response(&self, status: u16) {
        *crate::sync::lock(&self.responses).entry(status).or_default() += 1;
    }

    pub fn count_refused_device(&self, kind: &'static str) {
        *crate::sync::lock(&self.devices_refused).entry(kind).or_default() += 1;
    }
}

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// Escapes a label value (backslash, quote, newline).
fn label(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

/// The whole `/metrics` page.
pub fn render(api: &ApiMetrics, fleet: &FleetSnapshot, missions: &[MissionRecord]) -> String {
    let mut out = String::new();
    family(&mut out, "fleetloc_http_responses_total", "counter", "HTTP responses by status code.");
    for (code, n) in crate::sync::lock(&api.responses).iter() {
        let _ = writeln!(out, "fleetloc_http_responses_total{{code=\"{code}\"}} {n}");
    }
    family(
        &mut out,
        "fleetloc_api_devices_refused_total",
        "counter",
        "Missions refused for naming a device the server does not allow, by kind of device.",
    );
    for (kind, n) in crate::sync::lock(&api.devices_refused).iter() {
        let _ = writeln!(out, "fleetloc_api_devices_refused_total{{kind=\"{kind}\"}} {n}");
    }
    family(&mut out, "fleetloc_ws_clients", "gauge", "WebSocket stream clients connected.");
    let _ = writeln!(out, "fleetloc_ws_clients {}", api.ws_clients.load(Ordering::Relaxed));
    for (name, help, v) in [
        ("fleetloc_ws_frames_sent_total", "Frames written to stream clients.", &api.ws_frames_sent),
        (
            "fleetloc_ws_frames_superseded_total",
            "Frames replaced by a newer one for the same robot before a slow client took them.",
            &api.ws_frames_superseded,
        ),
        ("fleetloc_ws_frames_dropped_total", "Frames lost to full client queues.", &api.ws_frames_dropped),
    ] {
        family(&mut out, name, "counter", help);
        let _ = writeln!(out, "{name} {}", v.load(Ordering::Relaxed));
    }
    family(
        &mut out,
        "fleetloc_stream_latency_seconds",
        "histogram",
        "From a telemetry event's broadcast to its frame written to a stream client.",
    );
    api.stream_latency.render(&mut out, "fleetloc_stream_latency_seconds");

    family(&mut out, "fleetloc_missions", "gauge", "Missions by state.");
    let mut by_state: BTreeMap<String, u64> = BTreeMap::new();
    for m in missions {
        *by_state.entry(format!("{:?}", m.state).to_lowercase()).or_default() += 1;
    }
    for (s, n) in by_state {
        let _ = writeln!(out, "fleetloc_missions{{state=\"{s}\"}} {n}");
    }
    family(&mut out, "fleetloc_observations_fused_total", "counter", "Observations fused, per robot.");
    for (id, s) in &fleet.status {
        let _ = writeln!(out, "fleetloc_observations_fused_total{{robot=\"{}\"}} {}", label(id), s.fused);
    }
    family(
        &mut out,
        "fleetloc_observations_rejected_total",
        "counter",
        "Observations rejected, per robot and reason.",
    );
    for (id, s) in &fleet.status {
        for (reason, n) in &s.rejected {
            let _ = writeln!(
                out,
                "fleetloc_observations_rejected_total{{robot=\"{}\",reason=\"{}\"}} {n}",
                label(id),
                label(reason)
            );
        }
    }
    family(&mut out, "fleetloc_link_rtt_seconds", "gauge", "Round-trip time of each member's link.");
    for (id, s) in &fleet.status {
        if let Some(rtt) = s.link_rtt_ms {
            let _ = writeln!(out, "fleetloc_link_rtt_seconds{{robot=\"{}\"}} {}", label(id), rtt * 1e-3);
        }
    }
    family(&mut out, "fleetloc_position_sigma_meters", "gauge", "Position standard deviation (√(σx²+σy²)).");
    for (id, p) in &fleet.poses {
        let s = (p.cov[0] + p.cov[4]).max(0.0).sqrt();
        let _ = writeln!(out, "fleetloc_position_sigma_meters{{robot=\"{}\"}} {s}", label(id));
    }
    family(&mut out, "fleetloc_source_restarts_total", "counter", "Restarts of each driver.");
    for (src, h) in &fleet.health {
        let _ = writeln!(out, "fleetloc_source_restarts_total{{source=\"{}\"}} {}", label(src), h.restarts);
    }
    family(&mut out, "fleetloc_source_up", "gauge", "1 when the actor or driver is alive.");
    for (src, h) in &fleet.health {
        let _ = writeln!(out, "fleetloc_source_up{{source=\"{}\"}} {}", label(src), u8::from(h.alive));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let h = Histogram::default();
        for ms in [0.3, 0.8, 0.9, 7.0, 2000.0] {
            h.observe(Duration::from_secs_f64(ms * 1e-3));
        }
        let mut out = String::new();
        h.render(&mut out, "x");
        assert!(out.contains("x_bucket{le=\"0.0005\"} 1\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"0.001\"} 3\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"0.01\"} 4\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"1\"} 4\n"), "{out}");
        assert!(out.contains("x_bucket{le=\"+Inf\"} 5\n"), "{out}");
        assert!(out.contains("x_count 5\n"), "{out}");
    }

    #[test]
    fn label_values_are_escaped() {
        assert_eq!(label("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
    }
}
