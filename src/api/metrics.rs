//! Counters of the API itself, and `/metrics` in the Prometheus text format (version 0.0.4): the
//! API's counters plus what the telemetry hub knows of the fleet.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use crate::actors::supervisor::MissionRecord;
use crate::actors::telemetry::FleetSnapshot;
use crate::report::latency::{LatencyHistogram, Stage, StageLatencies};

/// Upper bounds (seconds) of the latency histograms' Prometheus buckets.
const LATENCY_BUCKETS_S: [f64; 12] = [0.0001, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 5.0];

/// One stage's histogram in the Prometheus text format, its cumulative counts from the log-spaced
/// buckets (exact at the powers of ten, else low by at most the durations within 6 % below).
fn render_stage(out: &mut String, name: &str, stage: Stage, h: &LatencyHistogram) {
    let stage = stage.name();
    for b in LATENCY_BUCKETS_S {
        let _ = writeln!(out, "{name}_bucket{{stage=\"{stage}\",le=\"{b}\"}} {}", h.count_at_most(b * 1e9));
    }
    let count = h.count();
    let _ = writeln!(out, "{name}_bucket{{stage=\"{stage}\",le=\"+Inf\"}} {count}");
    let _ = writeln!(out, "{name}_sum{{stage=\"{stage}\"}} {}", h.sum_ns() * 1e-9);
    let _ = writeln!(out, "{name}_count{{stage=\"{stage}\"}} {count}");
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
    /// From the hub's broadcast to the frame written to a client's socket (wall time).
    pub stream_latency: Mutex<LatencyHistogram>,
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

/// The whole `/metrics` page; `pipeline`: the stages of the latest mission's observations, and
/// the stream's.
pub fn render(
    api: &ApiMetrics,
    fleet: &FleetSnapshot,
    missions: &[MissionRecord],
    pipeline: &StageLatencies,
) -> String {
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
        "fleetloc_pipeline_latency_seconds",
        "histogram",
        "A member observation's way by stage, from the frame's capture to the estimate streamed (the \
         latest mission's, on its clock; published_to_streamed over the server's life, wall time).",
    );
    for (stage, h) in pipeline.iter() {
        render_stage(&mut out, "fleetloc_pipeline_latency_seconds", stage, h);
    }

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
    fn stage_histograms_are_cumulative_with_the_stage_as_label() {
        let mut h = LatencyHistogram::default();
        for ms in [0.05, 0.8, 0.9, 7.0, 2000.0, 9000.0] {
            h.record((ms * 1e6) as i64);
        }
        let mut out = String::new();
        render_stage(&mut out, "x", Stage::CaptureToDetection, &h);
        let at = |le: &str| format!("x_bucket{{stage=\"capture_to_detection\",le=\"{le}\"}} ");
        for (le, n) in [("0.0001", 1), ("0.001", 3), ("0.01", 4), ("1", 4), ("5", 5), ("+Inf", 6)] {
            assert!(out.contains(&format!("{}{n}\n", at(le))), "le {le}: {out}");
        }
        assert!(out.contains("x_count{stage=\"capture_to_detection\"} 6\n"), "{out}");
        assert!(out.contains("x_sum{stage=\"capture_to_detection\"} 11.00"), "{out}");
    }

    #[test]
    fn label_values_are_escaped() {
        assert_eq!(label("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
    }
}
