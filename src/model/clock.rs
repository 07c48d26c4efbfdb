//! Clock synchronization (§IV.B): the leader is the NTP server, members are clients. Offset and
//! round-trip delay from the four timestamps of one exchange, a minimum-delay filter over many
//! exchanges, and a drift (frequency error) estimate.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// One request/response exchange, each stamp in the clock that took it:
/// `t1` client sends, `t2` server receives, `t3` server replies, `t4` client receives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SyncExchange {
    pub t1_ns: i64,
    pub t2_ns: i64,
    pub t3_ns: i64,
    pub t4_ns: i64,
}

/// Why an exchange was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ClockError {
    #[error("timestamps out of order: the client's receive precedes its send, or the server's reply precedes its receive")]
    Unordered,
    #[error("negative round-trip delay ({0} ns): the server's turnaround exceeds the client's round trip")]
    NegativeDelay(i64),
    #[error("exchange is older than the last one accepted")]
    Stale,
}

impl SyncExchange {
    /// `θ = ((t2 − t1) + (t3 − t4)) / 2`: server clock minus client clock, exact when the two
    /// directions take equally long.
    pub fn offset_ns(&self) -> f64 {
        0.5 * ((self.t2_ns - self.t1_ns) as f64 + (self.t3_ns - self.t4_ns) as f64)
    }

    /// `δ = (t4 − t1) − (t3 − t2)`: time spent on the network, both ways.
    pub fn delay_ns(&self) -> i64 {
        (self.t4_ns - self.t1_ns) - (self.t3_ns - self.t2_ns)
    }

    pub fn validate(&self) -> Result<(), ClockError> {
        if self.t4_ns < self.t1_ns || self.t3_ns < self.t2_ns {
            return Err(ClockError::Unordered);
        }
        let d = self.delay_ns();
        if d < 0 {
            return Err(ClockError::NegativeDelay(d));
        }
        Ok(())
    }

    /// The client time at the middle of the exchange, where the offset estimate applies.
    fn client_mid_ns(&self) -> f64 {
        0.5 * (self.t1_ns as f64 + self.t4_ns as f64)
    }
}

/// The filtered estimate: `server = client + offset_ns + drift·(client − reference_ns)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClockEstimate {
    pub offset_ns: f64,
    /// Frequency error of the server relative to the client, in parts per million.
    pub drift_ppm: f64,
    pub reference_ns: f64,
    /// The smallest round trip seen in the window.
    pub min_delay_ns: i64,
    /// Exchanges the estimate rests on.
    pub samples_used: usize,
}

impl ClockEstimate {
    /// Server minus client at client time `t_client_ns`.
    pub fn offset_at(&self, t_client_ns: i64) -> f64 {
        self.offset_ns + self.drift_ppm * 1e-6 * (t_client_ns as f64 - self.reference_ns)
    }

    /// Converts a server (leader) stamp into the client's (member's) clock.
    pub fn server_to_client_ns(&self, t_server_ns: i64) -> i64 {
        // Solve c + offset(c) = s by fixed point: each step shrinks the error by the drift (≤ 1e-3).
        let mut c = t_server_ns as f64;
        for _ in 0..4 {
            c = t_server_ns as f64 - self.offset_at(c.round() as i64);
        }
        c.round() as i64
    }

    /// Converts a client stamp into the server's clock.
    pub fn client_to_server_ns(&self, t_client_ns: i64) -> i64 {
        (t_client_ns as f64 + self.offset_at(t_client_ns)).round() as i64
    }
}

/// NTP-style filter over the last `capacity` exchanges: keep the exchanges whose delay is in the
/// lowest `keep_fraction` (their two directions are most nearly symmetric, as NTP's clock filter
/// assumes), then fit offset and drift to them by least squares over time.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockFilter {
    window: VecDeque<SyncExchange>,
    capacity: usize,
    keep_fraction: f64,
    /// Below this span of time no drift is fitted (it would be noise).
    min_drift_span_ns: i64,
}

impl ClockFilter {
    pub fn new(capacity: usize, keep_fraction: f64, min_drift_span_ns: i64) -> Self {
        Self {
            window: VecDeque::with_capacity(capacity.max(1)),
            capacity: capacity.max(1),
            keep_fraction: keep_fraction.clamp(0.01, 1.0),
            min_drift_span_ns,
        }
    }

    pub fn len(&self) -> usize {
        self.window.len()
    }

    pub fn is_empty(&self) -> bool {
        self.window.is_empty()
    }

    pub fn add(&mut self, exchange: SyncExchange) -> Result<(), ClockError> {
        exchange.validate()?;
        if self.window.back().is_some_and(|last| exchange.t1_ns < last.t1_ns) {
            return Err(ClockError::Stale);
        }
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back(exchange);
        Ok(())
    }

    pub fn estimate(&self) -> Option<ClockEstimate> {
        let mut by_delay: Vec<&SyncExchange> = self.window.iter().collect();
        by_delay.sort_by_key(|e| e.delay_ns());
        let min_delay_ns = by_delay.first()?.delay_ns();
        let keep = ((by_delay.len() as f64 * self.keep_fraction).ceil() as usize).clamp(1, by_delay.len());
        let kept = &by_delay[..keep];
        let n = kept.len() as f64;
        let t_mean = kept.iter().map(|e| e.client_mid_ns()).sum::<f64>() / n;
        let o_mean = kept.iter().map(|e| e.offset_ns()).sum::<f64>() / n;
        let (t_lo, t_hi) = kept.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), e| {
            (lo.min(e.client_mid_ns()), hi.max(e.client_mid_ns()))
        });
        let drift = if kept.len() >= 3 && t_hi - t_lo >= self.min_drift_span_ns as f64 {
            let sxx: f64 = kept.iter().map(|e| (e.client_mid_ns() - t_mean).powi(2)).sum();
            let sxy: f64 = kept.iter().map(|e| (e.client_mid_ns() - t_mean) * (e.offset_ns() - o_mean)).sum();
            sxy / sxx
        } else {
            0.0
        };
        Some(ClockEstimate {
            offset_ns: o_mean,
            drift_ppm: drift * 1e6,
            reference_ns: t_mean,
            min_delay_ns,
            samples_used: kept.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    #[test]
    fn offset_and_delay_by_hand() {
        // Server 100 ms ahead; 10 ms each way; 1 ms turnaround.
        let e = SyncExchange { t1_ns: 0, t2_ns: 110_000_000, t3_ns: 111_000_000, t4_ns: 21_000_000 };
        assert_abs_diff_eq!(e.offset_ns(), 100e6);
        assert_eq!(e.delay_ns(), 20_000_000);
        assert_eq!(SyncExchange { t4_ns: -1, ..e }.validate(), Err(ClockError::Unordered));
        assert_eq!(
            SyncExchange { t3_ns: 150_000_000, ..e }.validate(),
            Err(ClockError::NegativeDelay(-19_000_000))
        );
    }

    /// xorshift64*: a deterministic stream of uniforms for the jitter.
    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Exchanges once per second against a server `offset` ahead drifting at `ppm`, with each
    /// direction's delay drawn from the same distribution (5–30 ms, 802.11b ad hoc).
    fn exchanges(seed: u64, offset_ns: f64, ppm: f64, n: usize) -> Vec<SyncExchange> {
        let mut rng = Rng(seed | 1);
        let server = |t_client: f64| t_client + offset_ns + ppm * 1e-6 * t_client;
        (0..n)
            .map(|k| {
                let t1 = 1e9 * k as f64 + 1e12;
                let up = 5e6 + 25e6 * rng.uniform();
                let turnaround = 0.2e6;
                let down = 5e6 + 25e6 * rng.uniform();
                let t2 = server(t1 + up);
                SyncExchange {
                    t1_ns: t1 as i64,
                    t2_ns: t2 as i64,
                    t3_ns: (t2 + turnaround) as i64,
                    t4_ns: (t1 + up + turnaround + down) as i64,
                }
            })
            .collect()
    }

    /// The error bound of an ideal estimator on these exchanges: the asymmetry (up − down)/2 of two
    /// uniform delays of width w has σ = w/√24; a line fitted to n points evenly spread over the
    /// window and read at `t` has σ_pred = σ·√(1/n + (t − t̄)²/Σ(tᵢ − t̄)²). We allow 5σ_pred with n
    /// the number of exchanges the filter kept (keeping the low-delay ones only narrows the
    /// asymmetry, so this is conservative).
    fn five_sigma_ns(est: &ClockEstimate, width_ns: f64, span_ns: f64, t_ns: f64, fit_drift: bool) -> f64 {
        let n = est.samples_used as f64;
        let sigma = width_ns / 24f64.sqrt();
        let sxx = n * span_ns * span_ns / 12.0;
        let lever = if fit_drift { (t_ns - est.reference_ns).powi(2) / sxx } else { 0.0 };
        5.0 * sigma * (1.0 / n + lever).sqrt()
    }

    proptest! {
        #[test]
        fn recovers_an_injected_offset_under_symmetric_jitter(seed in any::<u64>(), offset_ms in -5000.0..5000.0f64) {
            // No drift and drift fitting off: the offset is the mean of the kept exchanges.
            let mut f = ClockFilter::new(64, 0.5, i64::MAX);
            for e in exchanges(seed, offset_ms * 1e6, 0.0, 64) {
                f.add(e).unwrap();
            }
            let est = f.estimate().unwrap();
            let t = 1e12 + 64e9;
            let err = est.offset_at(t as i64) - offset_ms * 1e6;
            prop_assert!(err.abs() < five_sigma_ns(&est, 25e6, 64e9, t, false), "error {err} ns");
        }

        #[test]
        fn tracks_drift(seed in any::<u64>(), ppm in -100.0..100.0f64) {
            let mut f = ClockFilter::new(128, 0.5, 10_000_000_000);
            for e in exchanges(seed, 2.5e9, ppm, 128) {
                f.add(e).unwrap();
            }
            let est = f.estimate().unwrap();
            let t = 1e12 + 128e9;
            let truth = 2.5e9 + ppm * 1e-6 * t;
            let err = est.offset_at(t as i64) - truth;
            prop_assert!(err.abs() < five_sigma_ns(&est, 25e6, 128e9, t, true), "error {err} ns");
            // The slope of that fit has σ/√Σ(tᵢ − t̄)²: 5σ here is about 85 ppm.
            let n = est.samples_used as f64;
            let slope_5sigma_ppm = 5.0 * 25e6 / 24f64.sqrt() / (n * 128e9f64.powi(2) / 12.0).sqrt() * 1e6;
            prop_assert!((est.drift_ppm - ppm).abs() < slope_5sigma_ppm, "drift {} vs {ppm}", est.drift_ppm);
            // Conversions are inverse to each other.
            let s = est.client_to_server_ns(t as i64);
            prop_assert!((est.server_to_client_ns(s) - t as i64).abs() <= 1);
        }
    }

    #[test]
    fn refuses_bad_and_stale_exchanges() {
        let mut f = ClockFilter::new(8, 0.5, 1);
        assert!(f.estimate().is_none());
        let ex = exchanges(7, 0.0, 0.0, 2);
        f.add(ex[1]).unwrap();
        assert_eq!(f.add(ex[0]), Err(ClockError::Stale));
        assert_eq!(f.add(SyncExchange { t4_ns: 0, ..ex[1] }), Err(ClockError::Unordered));
        assert_eq!(f.len(), 1);
        let est = f.estimate().unwrap();
        assert_eq!(est.samples_used, 1);
        assert_eq!(est.drift_ppm, 0.0);
    }
}
