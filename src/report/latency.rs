//! How long each stage of an observation's way took, from the frame's capture to the observation
//! sent to its member: a latency distribution in log-spaced buckets (bounded memory, however long
//! the mission; quantiles to within 3 % of the value) and the summary the report gives per stage.

use serde::{Deserialize, Serialize};

/// Buckets per decade: neighbouring bucket bounds are 10^(1/40) ≈ 1.059 apart.
const PER_DECADE: f64 = 40.0;
/// The first bucket's lower bound (1 µs); everything above 0 and below it shares one bucket.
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
        } else if (ns as f64) < FLOOR_NS {
            self.below_floor += 1;
        } else {
            let k = ((ns as f64 / FLOOR_NS).log10() * PER_DECADE) as usize;
            match self.buckets.get_mut(k) {
                Some(b) => *b += 1,
                None => self.above += 1,
            }
        }
    }

    pub fn count(&self) -> u64 {
        self.count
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
}
