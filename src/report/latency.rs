//! How long each stage of an observation's way took, from the frame's capture to the corrected
//! estimate on an operator's screen: a latency distribution in log-spaced buckets (bounded memory,
//! however long the mission; quantiles to within 3 % of the value), the stages by name, and the
//! summary the report gives per stage.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The stages of a member observation's way, in order, then the end-to-end spans. Each is timed
/// where both its ends are known in one clock: the leader's, with the member's fusion moment
/// converted by its clock estimate (so those stages carry its sync error, a few ms at most).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    /// The frame captured → its detections given out by the detector (its stage 1 and 2, and the
    /// wait for the PTZ report that dates the frame's pan).
    CaptureToDetection,
    /// Detections → the observation handed to the member's proxy (association, the laser's range
    /// at the bearing, the leader's pose at the capture).
    DetectionToObservation,
    /// The observation sent by the proxy → taken by the member's estimator: the link and the
    /// agent's polling. Taken means fused, or held (stamped ahead of the member's odometry) to be
    /// fused when the odometry gets there, at most one odometry period later; that wait is not
    /// in it, and a held observation later refused is still counted.
    ObservationToMember,
    /// Taken by the member → its corrected estimate published by the leader (the wait for the
    /// member's next pose report, the link back).
    MemberToPublished,
    /// Published → written to a dashboard's WebSocket (the server's, over all its missions; wall
    /// time).
    PublishedToStreamed,
    /// The leader's whole part: capture → observation sent.
    CaptureToObservation,
    /// The instant observed (the frame's capture; for a range relayed round a blocked line of
    /// sight, the sonar's reading) → taken by the member: the age its state history corrects for.
    ObservedToMember,
}

impl Stage {
    /// Its name in reports, `/metrics` and the dashboard.
    pub fn name(self) -> &'static str {
        match self {
            Stage::CaptureToDetection => "capture_to_detection",
            Stage::DetectionToObservation => "detection_to_observation",
            Stage::ObservationToMember => "observation_to_member",
            Stage::MemberToPublished => "member_to_published",
            Stage::PublishedToStreamed => "published_to_streamed",
            Stage::CaptureToObservation => "capture_to_observation",
            Stage::ObservedToMember => "observed_to_member",
        }
    }
}

/// A histogram per stage (the stages one actor times, or a mission's merged).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StageLatencies(BTreeMap<Stage, LatencyHistogram>);

impl StageLatencies {
    pub fn record(&mut self, stage: Stage, ns: i64) {
        self.0.entry(stage).or_default().record(ns);
    }

    /// Adds `h`'s durations to `stage`'s.
    pub fn add(&mut self, stage: Stage, h: &LatencyHistogram) {
        self.0.entry(stage).or_default().merge(h);
    }

    pub fn get(&self, stage: Stage) -> Option<&LatencyHistogram> {
        self.0.get(&stage)
    }

    /// The stages timed at least once, in order.
    pub fn iter(&self) -> impl Iterator<Item = (Stage, &LatencyHistogram)> {
        self.0.iter().filter(|(_, h)| h.count() > 0).map(|(s, h)| (*s, h))
    }

    /// The report's figures by stage name.
    pub fn summary(&self) -> BTreeMap<String, StageLatency> {
        self.iter().map(|(stage, h)| (stage.name().to_owned(), h.summary())).collect()
    }
}

/// Buckets per decade: neighbouring bucket bounds are 10^(1/40) ≈ 1.059 apart. Each bucket holds
/// the durations above its lower bound up to and including its upper one, so that a count "at
/// most" a bucket bound is exact (a modelled wait on the paused clock often is one).
const PER_DECADE: f64 = 40.0;
/// The first bucket's lower bound (1 µs); everything above 0 up to it shares one bucket.
const FLOOR_NS: f64 = 1_000.0;
/// Seven decades: 1 µs to 10 s, then one bucket for anything longer.
const BUCKETS: usize = 7 * PER_DECADE as usize;

/// A distribution of non-negative durations. Negative ones (clocks that disagree) are counted
/// as zero: the stage took no measurable time.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyHistogram {
    zero: u64,
    below_floor: u64,
    buckets: Vec<u64>,
    above: u64,
    count: u64,
    sum_ns: f64,
    max_ns: i64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            zero: 0,
            below_floor: 0,
            buckets: vec![0; BUCKETS],
            above: 0,
            count: 0,
            sum_ns: 0.0,
            max_ns: 0,
        }
    }
}

impl LatencyHistogram {
    pub fn record(&mut self, ns: i64) {
        let ns = ns.max(0);
        self.count += 1;
        self.sum_ns += ns as f64;
        self.max_ns = self.max_ns.max(ns);
        if ns == 0 {
            self.zero += 1;
        } else if (ns as f64) <= FLOOR_NS {
            self.below_floor += 1;
        } else {
            // (ns / floor in (10^(k/40), 10^((k+1)/40)]; an exact bound rounds into the lower)
            let k = ((ns as f64 / FLOOR_NS).log10() * PER_DECADE - 1e-9).ceil() as usize - 1;
            match self.buckets.get_mut(k) {
                Some(b) => *b += 1,
                None => self.above += 1,
            }
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn sum_ns(&self) -> f64 {
        self.sum_ns
    }

    /// Adds `other`'s durations to these.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        self.zero += other.zero;
        self.below_floor += other.below_floor;
        for (b, n) in self.buckets.iter_mut().zip(&other.buckets) {
            *b += n;
        }
        self.above += other.above;
        self.count += other.count;
        self.sum_ns += other.sum_ns;
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    /// How many durations are known to be at most `bound_ns`: those in buckets that end at or
    /// below it. A cumulative count for a Prometheus histogram at any bound, low by at most the
    /// durations within one bucket (6 %) below the bound; exact where a bound is a bucket edge
    /// (every power of ten from 1 µs, and the durations equal to it included).
    pub fn count_at_most(&self, bound_ns: f64) -> u64 {
        if bound_ns < 0.0 {
            return 0;
        }
        let mut n = self.zero;
        // Tolerance for the edges' floating-point rounding.
        let bound = bound_ns * (1.0 + 1e-9);
        if bound >= FLOOR_NS {
            n += self.below_floor;
        }
        for (k, b) in self.buckets.iter().enumerate() {
            if FLOOR_NS * 10f64.powf((k + 1) as f64 / PER_DECADE) > bound {
                break;
            }
            n += b;
        }
        n
    }

    /// The `q`-quantile (0 ≤ q ≤ 1) in ns: the geometric middle of the bucket it falls in (never
    /// above the largest value recorded); `None` when empty.
    pub fn quantile_ns(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        // The rank of the quantile's sample, 1-based.
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = self.zero;
        if seen >= rank {
            return Some(0.0);
        }
        seen += self.below_floor;
        if seen >= rank {
            return Some((FLOOR_NS / 2.0).min(self.max_ns as f64));
        }
        for (k, n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= rank {
                let middle = FLOOR_NS * 10f64.powf((k as f64 + 0.5) / PER_DECADE);
                return Some(middle.min(self.max_ns as f64));
            }
        }
        Some(self.max_ns as f64)
    }

    /// The report's figures, in milliseconds.
    pub fn summary(&self) -> StageLatency {
        let ms = |ns: Option<f64>| ns.unwrap_or(0.0) * 1e-6;
        StageLatency {
            count: self.count,
            p50_ms: ms(self.quantile_ns(0.5)),
            p99_ms: ms(self.quantile_ns(0.99)),
            mean_ms: if self.count == 0 { 0.0 } else { self.sum_ns / self.count as f64 * 1e-6 },
            max_ms: self.max_ns as f64 * 1e-6,
        }
    }
}

/// One stage's latency over a mission (the mission's clock: wall time at real time, the modelled
/// delays alone on the paused clock of `--time-scale max`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StageLatency {
    pub count: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
    pub max_ms: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_fall_within_a_bucket_of_the_true_ones() {
        let mut h = LatencyHistogram::default();
        // 1..=1000 ms: p50 is 500 ms, p99 990 ms.
        for ms in 1..=1000 {
            h.record(ms * 1_000_000);
        }
        let s = h.summary();
        assert_eq!(s.count, 1000);
        assert!((s.p50_ms / 500.0 - 1.0).abs() < 0.03, "{s:?}");
        assert!((s.p99_ms / 990.0 - 1.0).abs() < 0.03, "{s:?}");
        assert!((s.mean_ms - 500.5).abs() < 1e-9);
        assert_eq!(s.max_ms, 1000.0);
    }

    #[test]
    fn zeros_negatives_tiny_and_huge_values_are_counted_where_they_belong() {
        let mut h = LatencyHistogram::default();
        assert_eq!(h.quantile_ns(0.5), None);
        assert_eq!(h.summary(), StageLatency::default());
        for ns in [0, -5, 0, 300] {
            h.record(ns);
        }
        assert_eq!(h.quantile_ns(0.5), Some(0.0), "three of four took no time");
        assert_eq!(h.quantile_ns(1.0), Some(300.0), "below 1 µs: half the floor, capped at the max");
        h.record(60_000_000_000); // a minute: past the last bucket
        assert_eq!(h.quantile_ns(1.0), Some(60e9));
        assert_eq!(h.count(), 5);
    }

    #[test]
    fn cumulative_counts_are_exact_at_powers_of_ten_and_never_high_between() {
        let mut h = LatencyHistogram::default();
        for ns in [0, 500, 999_000, 1_000_000, 1_001_000, 5_000_000, 20_000_000_000] {
            h.record(ns);
        }
        assert_eq!(h.count_at_most(-1.0), 0);
        assert_eq!(h.count_at_most(0.0), 1, "only the zero");
        assert_eq!(h.count_at_most(1_000.0), 2, "the zero and the sub-µs one");
        assert_eq!(h.count_at_most(1e6), 4, "1 ms is a bucket edge: 0.999 ms and 1 ms itself in");
        assert_eq!(h.count_at_most(1e7), 6);
        assert_eq!(h.count_at_most(1e10), 6, "the 20 s one is past every bucket");
        // Between edges: never more than the true count (5 ms sits in a bucket ending above it).
        assert_eq!((h.count_at_most(5e6), h.count_at_most(5.5e6)), (5, 6));
        let bounds = [1e3, 1e4, 1e5, 1e6, 2e6, 5e6, 1e7, 1e9];
        assert!(bounds.windows(2).all(|w| h.count_at_most(w[0]) <= h.count_at_most(w[1])), "cumulative");
    }

    #[test]
    fn merged_histograms_are_the_histogram_of_both() {
        let (mut a, mut b, mut both) =
            (LatencyHistogram::default(), LatencyHistogram::default(), LatencyHistogram::default());
        for (i, ns) in [3_000, 40_000, 7_000_000, 0, 90_000_000].into_iter().enumerate() {
            let h: &mut LatencyHistogram = if i % 2 == 0 { &mut a } else { &mut b };
            h.record(ns);
            both.record(ns);
        }
        a.merge(&b);
        assert_eq!(a, both);
        let mut stages = StageLatencies::default();
        stages.record(Stage::ObservationToMember, 5);
        let mut group = StageLatencies::default();
        group.record(Stage::CaptureToDetection, 7);
        for _ in 0..2 {
            group.add(Stage::ObservationToMember, stages.get(Stage::ObservationToMember).unwrap());
        }
        let names: Vec<_> = group.summary().into_keys().collect();
        assert_eq!(names, ["capture_to_detection", "observation_to_member"]);
        assert_eq!(group.get(Stage::ObservationToMember).map(LatencyHistogram::count), Some(2));
    }
}
