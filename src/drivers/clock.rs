//! Clocks: how drivers and actors read time. Real time, a simulation clock that runs at a factor of
//! real time (or, under tokio's paused clock, as fast as the machine allows), a manual clock for
//! tests, and a robot's own clock with an offset and drift from another.

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;

/// A source of the current time in nanoseconds.
pub trait Clock: Send + Sync + std::fmt::Debug {
    fn now_ns(&self) -> i64;
}

/// Nanoseconds of tokio's clock since `start`, times `factor`.
///
/// tokio's clock is the system's monotonic clock normally, and a virtual clock that jumps to the
/// next timer whenever the runtime is idle when the runtime starts paused: that is the "as fast as
/// possible" mode, deterministic and independent of machine speed.
#[derive(Debug, Clone)]
pub struct ScaledClock {
    start: tokio::time::Instant,
    factor: f64,
}

impl ScaledClock {
    pub fn new(factor: f64) -> Self {
        Self { start: tokio::time::Instant::now(), factor }
    }

    pub fn factor(&self) -> f64 {
        self.factor
    }

    /// The real (tokio) duration that corresponds to `sim_ns` of simulated time.
    pub fn real_duration(&self, sim_ns: i64) -> std::time::Duration {
        std::time::Duration::from_nanos((sim_ns.max(0) as f64 / self.factor) as u64)
    }
}

impl Clock for ScaledClock {
    fn now_ns(&self) -> i64 {
        (self.start.elapsed().as_nanos() as f64 * self.factor) as i64
    }
}

/// A clock that only moves when told to (tests, and stepping a world by hand).
#[derive(Debug, Default)]
pub struct ManualClock {
    now_ns: AtomicI64,
}

impl ManualClock {
    pub fn new(start_ns: i64) -> Self {
        Self { now_ns: AtomicI64::new(start_ns) }
    }

    pub fn set(&self, ns: i64) {
        self.now_ns.store(ns, Ordering::SeqCst);
    }

    pub fn advance(&self, ns: i64) {
        self.now_ns.fetch_add(ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> i64 {
        self.now_ns.load(Ordering::SeqCst)
    }
}

/// A robot's own clock: `base + offset + drift·base`. In simulation each member's clock is one
/// of these over the leader's, so time synchronization has something real to estimate.
#[derive(Debug, Clone)]
pub struct OffsetClock {
    base: Arc<dyn Clock>,
    offset_ns: i64,
    drift_ppm: f64,
}

impl OffsetClock {
    pub fn new(base: Arc<dyn Clock>, offset_ns: i64, drift_ppm: f64) -> Self {
        Self { base, offset_ns, drift_ppm }
    }

    /// This clock's reading at base time `t_base_ns`.
    pub fn at(&self, t_base_ns: i64) -> i64 {
        local_time(t_base_ns, self.offset_ns, self.drift_ppm)
    }
}

/// `t + offset + drift·t`: the reading of a clock with that offset and drift at base time `t`.
pub fn local_time(t_base_ns: i64, offset_ns: i64, drift_ppm: f64) -> i64 {
    t_base_ns + offset_ns + (t_base_ns as f64 * drift_ppm * 1e-6).round() as i64
}

impl Clock for OffsetClock {
    fn now_ns(&self) -> i64 {
        self.at(self.base.now_ns())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_and_offset_clocks() {
        let base = Arc::new(ManualClock::new(0));
        let member = OffsetClock::new(base.clone(), 120_000_000, 50.0);
        assert_eq!(member.now_ns(), 120_000_000);
        base.set(10_000_000_000);
        // 10 s at 50 ppm is 0.5 ms fast.
        assert_eq!(member.now_ns(), 10_000_000_000 + 120_000_000 + 500_000);
        base.advance(1);
        assert_eq!(base.now_ns(), 10_000_000_001);
    }

    #[tokio::test(start_paused = true)]
    async fn scaled_clock_runs_at_its_factor() {
        let clock = ScaledClock::new(10.0);
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        assert_eq!(clock.now_ns(), 1_000_000_000);
        assert_eq!(clock.real_duration(1_000_000_000), std::time::Duration::from_millis(100));
    }
}
