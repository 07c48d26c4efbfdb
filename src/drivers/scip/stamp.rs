//! Sensor time to robot time: the 24-bit millisecond timer unwrapped (across its wrap every
//! 4 h 39 min and across a reset), the offset from the TM1 round trips, and the drift of the
//! sensor's crystal against the robot's clock tracked from the scans' arrival times.

use std::collections::VecDeque;

/// The timer counts milliseconds modulo 2^24.
pub const TIMER_WRAP_MS: i64 = 1 << 24;
/// A sensor time this far from where the robot's clock puts it is a timer reset (RS, another
/// host's TM, a reboot), not jitter. Bigger than any plausible transfer delay, far below the wrap.
pub const RESET_TOLERANCE_MS: i64 = 3_000;
/// The drift estimate takes the lowest transfer delay of each window this long.
pub const DRIFT_WINDOW_NS: i64 = 2_000_000_000;
/// The correction moves at most this fast: crystals drift by tens of ppm; anything faster is a
/// change of the link's delay, which must not be taken for drift.
pub const MAX_DRIFT_PPM: f64 = 200.0;

/// One TM1 exchange: when it was sent and answered (robot clock) and what the timer said.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundTrip {
    pub sent_ns: i64,
    pub sensor_ms: u32,
    pub received_ns: i64,
}

/// Unwraps 24-bit timer readings: of the values `raw + k·2^24` it takes the one nearest to
/// where the robot's clock says the timer should be now (the last value plus the robot time
/// since), which is right across any number of wraps as long as readings come more often than
/// every 2^23 ms; a value far from the prediction is reported as a jump.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unwrapper {
    last: Option<(i64, i64)>,
}

impl Unwrapper {
    /// The unwrapped time (ms) of a reading taken at robot time `host_ns`, and whether the timer
    /// jumped (was reset).
    pub fn unwrap(&mut self, raw_ms: u32, host_ns: i64) -> (i64, bool) {
        let raw = raw_ms as i64 & (TIMER_WRAP_MS - 1);
        let Some((last_ms, last_ns)) = self.last else {
            self.last = Some((raw, host_ns));
            return (raw, false);
        };
        let predicted = last_ms + (host_ns - last_ns).div_euclid(1_000_000);
        let k = (predicted - raw + TIMER_WRAP_MS / 2).div_euclid(TIMER_WRAP_MS);
        let unwrapped = raw + k * TIMER_WRAP_MS;
        self.last = Some((unwrapped, host_ns));
        (unwrapped, (unwrapped - predicted).abs() > RESET_TOLERANCE_MS)
    }
}

/// The median of `sensor − midpoint(sent, received)` over the round trips (robot ns), after
/// unwrapping the readings in order; `None` without round trips.
pub fn sync_offset_ns(trips: &[RoundTrip], unwrapper: &mut Unwrapper) -> Option<i64> {
    let mut offsets: Vec<i64> = trips
        .iter()
        .map(|t| {
            let mid = t.sent_ns + (t.received_ns - t.sent_ns) / 2;
            let (ms, _) = unwrapper.unwrap(t.sensor_ms, mid);
            ms * 1_000_000 - mid
        })
        .collect();
    offsets.sort_unstable();
    let n = offsets.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => offsets.get(n / 2).copied(),
        _ => Some((offsets.get(n / 2 - 1)? + offsets.get(n / 2)?) / 2),
    }
}

/// How the correction for drift evolves: a line through the latest window's point.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Line {
    at_ns: i64,
    correction_ns: i64,
    rate: f64,
}

/// The drift between the sensor's timer and the robot's clock, from arrival times.
///
/// Why this estimator: re-running TM0/TM1/TM2 every few minutes would stop the scan stream
/// each time (adjust mode turns the laser off), and a single TM1 answer is as noisy as its round
/// trip. Every scan, though, says when it was measured (sensor time) and we know when it arrived
/// (robot time): `arrival − sensor time = transfer delay − clock error`. The transfer delay is
/// never below its floor and often at it, so the *minimum* of that difference over a window
/// (here 2 s, 20–80 scans) follows the clock error alone. A least-squares line through the last
/// [`FIT_WINDOWS`] minima (half a minute) gives the trend without the noise of any one of them
/// (two minima can be a scan apart, so a slope between two would be noise). The sync fixes the
/// clock error to 0 at its time, so the floor delay is that line carried back to the sync once
/// [`FLOOR_WINDOWS`] minima are in; from then on the line less the floor is the correction.
/// Until then (8 s) there is none: the stamps carry the drift since the sync (0.4 ms at 50 ppm).
///
/// It is bounded: the correction moves at most [`MAX_DRIFT_PPM`], so a link whose delay grows
/// (a busy USB hub, a congested network) is absorbed slowly instead of shifting the stamps at
/// once, and a stream that pauses does not extrapolate the slope for longer than two windows.
#[derive(Debug, Clone, Default)]
pub struct Drift {
    /// When the sync offset was measured (robot time).
    sync_ns: i64,
    /// The last windows' minima and when they were seen.
    points: VecDeque<(i64, i64)>,
    /// The floor delay, as at the sync.
    floor_ns: Option<i64>,
    window_start_ns: Option<i64>,
    /// The window's lowest difference, and when it was seen.
    window_min: Option<(i64, i64)>,
    line: Option<Line>,
    /// The next window's point is taken as it is (after a re-anchoring).
    settle: bool,
}

/// Windows whose minima the trend is fitted through.
pub const FIT_WINDOWS: usize = 16;
/// Windows before the floor delay is fixed.
pub const FLOOR_WINDOWS: usize = 4;

fn bounded_rate(rate: f64) -> f64 {
    rate.clamp(-MAX_DRIFT_PPM * 1e-6, MAX_DRIFT_PPM * 1e-6)
}

/// The least-squares line through the points: its value at `at_ns` and its slope (bounded).
fn fit(points: &VecDeque<(i64, i64)>, at_ns: i64, default_rate: f64) -> Option<(f64, f64)> {
    let &(t0, _) = points.back()?;
    let n = points.len() as f64;
    let (mut st, mut sm) = (0.0, 0.0);
    for (t, m) in points {
        st += (t - t0) as f64;
        sm += *m as f64;
    }
    let (mt, mm) = (st / n, sm / n);
    let (mut stt, mut stm) = (0.0, 0.0);
    for (t, m) in points {
        let dt = (t - t0) as f64 - mt;
        stt += dt * dt;
        stm += dt * (*m as f64 - mm);
    }
    let rate = if points.len() >= 2 && stt > 0.0 { bounded_rate(stm / stt) } else { default_rate };
    Some((mm + rate * ((at_ns - t0) as f64 - mt), rate))
}

impl Drift {
    pub fn new(sync_ns: i64) -> Self {
        Drift { sync_ns, ..Drift::default() }
    }

    /// Adds one scan's `arrival − sensor time (converted with the sync offset only)`.
    pub fn observe(&mut self, difference_ns: i64, arrival_ns: i64) {
        let start = *self.window_start_ns.get_or_insert(arrival_ns);
        if self.window_min.is_none_or(|(m, _)| difference_ns < m) {
            self.window_min = Some((difference_ns, arrival_ns));
        }
        if arrival_ns - start < DRIFT_WINDOW_NS {
            return;
        }
        let Some((min_ns, min_at)) = self.window_min.take() else { return };
        self.window_start_ns = Some(arrival_ns);
        self.points.push_back((min_at, min_ns));
        while self.points.len() > FIT_WINDOWS {
            self.points.pop_front();
        }
        let prev_rate = self.line.map_or(0.0, |l| l.rate);
        let Some(floor) = self.floor_ns else {
            if self.points.len() >= FLOOR_WINDOWS {
                if let Some((at_sync, rate)) = fit(&self.points, self.sync_ns, 0.0) {
                    let floor = at_sync as i64;
                    self.floor_ns = Some(floor);
                    let c = fit(&self.points, min_at, rate).map_or(0, |(v, _)| v as i64 - floor);
                    self.line = Some(Line { at_ns: min_at, correction_ns: c, rate });
                }
            }
            return;
        };
        let Some((value, rate)) = fit(&self.points, min_at, prev_rate) else { return };
        let target = value as i64 - floor;
        let correction_ns = match self.line {
            Some(prev) if !self.settle => {
                let bound = (MAX_DRIFT_PPM * 1e-6 * (min_at - prev.at_ns).max(1) as f64) as i64;
                target.clamp(prev.correction_ns - bound, prev.correction_ns + bound)
            }
            _ => target,
        };
        self.settle = false;
        self.line = Some(Line { at_ns: min_at, correction_ns, rate });
    }

    /// What to add to a stamp converted with the sync offset, at robot time `at_ns`.
    pub fn correction_ns(&self, at_ns: i64) -> i64 {
        self.line.map_or(0, |l| {
            let ahead = (at_ns - l.at_ns).clamp(0, 2 * DRIFT_WINDOW_NS);
            l.correction_ns + (l.rate * ahead as f64) as i64
        })
    }

    /// The floor delay the offset is anchored with (a first guess before it is known).
    fn floor_guess_ns(&self) -> i64 {
        self.floor_ns
            .or(self.points.front().map(|(_, m)| *m))
            .or(self.window_min.map(|(m, _)| m))
            .unwrap_or(0)
    }

    /// After the offset was anchored again: the trend starts over, its first point taken as is.
    fn restart(&mut self, at_ns: i64) {
        self.settle = self.floor_ns.is_some();
        self.points.clear();
        if self.floor_ns.is_none() {
            // Not far enough to know the floor: as if the sync had been now.
            self.sync_ns = at_ns;
        }
        self.window_start_ns = None;
        self.window_min = None;
    }
}

/// When a scan was measured, in robot time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanTime {
    /// At the scan's centre beam.
    pub stamp_ns: i64,
    /// The timer jumped: the offset was re-anchored from the arrival time.
    pub reset: bool,
}

/// The sensor's clock as seen from the robot: sync offset, unwrapping and drift.
#[derive(Debug, Clone)]
pub struct SensorClock {
    unwrapper: Unwrapper,
    /// Sensor time minus robot time (ns) at the sync, or at the last re-anchoring.
    offset_ns: i64,
    drift: Drift,
}

impl SensorClock {
    /// From the TM1 round trips (the median offset); `None` without any.
    pub fn from_round_trips(trips: &[RoundTrip]) -> Option<SensorClock> {
        let mut unwrapper = Unwrapper::default();
        let offset_ns = sync_offset_ns(trips, &mut unwrapper)?;
        let (first, last) = (trips.first()?, trips.last()?);
        let sync_ns = first.sent_ns + (last.received_ns - first.sent_ns) / 2;
        Some(SensorClock { unwrapper, offset_ns, drift: Drift::new(sync_ns) })
    }

    pub fn offset_ns(&self) -> i64 {
        self.offset_ns
    }

    /// The drift correction at robot time `at_ns`.
    pub fn drift_ns(&self, at_ns: i64) -> i64 {
        self.drift.correction_ns(at_ns)
    }

    /// A scan whose timer read `raw_ms` at step 0, whose centre beam was measured `centre_ms` and
    /// last step `end_ms` later, and that arrived at `arrival_ns`.
    pub fn scan(&mut self, raw_ms: u32, centre_ms: f64, end_ms: f64, arrival_ns: i64) -> ScanTime {
        let (step0_ms, reset) = self.unwrapper.unwrap(raw_ms, arrival_ns);
        let end_ns = ((step0_ms as f64 + end_ms) * 1e6) as i64;
        if reset {
            // Anchor again so that this scan's delay is the floor delay (plus the drift so far);
            // the next window's minimum corrects this one scan's jitter.
            let correction = self.drift.correction_ns(arrival_ns);
            self.offset_ns = end_ns - arrival_ns + self.drift.floor_guess_ns() + correction;
            self.drift.restart(arrival_ns);
        }
        self.drift.observe(arrival_ns - (end_ns - self.offset_ns), arrival_ns);
        let centre_ns = ((step0_ms as f64 + centre_ms) * 1e6) as i64;
        ScanTime { stamp_ns: centre_ns - self.offset_ns + self.drift.correction_ns(arrival_ns), reset }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn readings_unwrap_across_the_wrap_and_a_reset_is_a_jump() {
        let mut u = Unwrapper::default();
        let near = (TIMER_WRAP_MS - 30) as u32;
        assert_eq!(u.unwrap(near, 0), (TIMER_WRAP_MS - 30, false));
        assert_eq!(u.unwrap(near + 25, 25_000_000), (TIMER_WRAP_MS - 5, false));
        // 25 ms later the timer reads 20: it wrapped.
        assert_eq!(u.unwrap(20, 50_000_000), (TIMER_WRAP_MS + 20, false));
        assert_eq!(u.unwrap(45, 75_000_000), (TIMER_WRAP_MS + 45, false));
        // A reset to 0 half way through the timer's range: far from where it should be.
        let mut u = Unwrapper::default();
        u.unwrap(8_000_000, 0);
        let (_, jumped) = u.unwrap(10, 25_000_000);
        assert!(jumped);
        // Readings keep unwrapping from the new value.
        assert!(!u.unwrap(35, 50_000_000).1);
    }

    #[test]
    fn the_sync_offset_is_the_median_over_round_trips() {
        // The sensor reads robot time + 5 s; one round trip is slow and skewed.
        let trips: Vec<RoundTrip> = [(0, 1), (10, 11), (20, 60), (30, 31), (40, 41)]
            .iter()
            .map(|&(s, r)| RoundTrip {
                sent_ns: s * 1_000_000,
                received_ns: r * 1_000_000,
                sensor_ms: (5000 + s as u32 + if r - s > 5 { 38 } else { 0 }),
            })
            .collect();
        let offset = sync_offset_ns(&trips, &mut Unwrapper::default()).unwrap();
        assert!((offset - 5_000_000_000).abs() <= 500_000, "{offset}");
        assert_eq!(sync_offset_ns(&[], &mut Unwrapper::default()), None);
    }

    /// A sensor whose timer runs `ppm` fast, read by scans every 25 ms that arrive after 2 ms
    /// plus an exponential delay (and `extra_ms` more from `step_at_s` on), for `hours`: the
    /// worst stamp error after the first 20 s, outside the 20 s after a timer reset at `reset_at_s`.
    fn worst_error_ms(
        ppm: f64,
        hours: f64,
        start_ms: i64,
        reset_at_s: Option<f64>,
        step: Option<(f64, f64)>,
    ) -> f64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let sensor_ms = |t_ns: i64, anchor_ns: i64, start: i64| {
            let ms = ((t_ns - anchor_ns) as f64 * (1.0 + ppm * 1e-6) / 1e6).floor() as i64;
            (start + ms) & (TIMER_WRAP_MS - 1)
        };
        let trips: Vec<RoundTrip> = (0..8)
            .map(|k| {
                let sent = k * 3_370_000;
                let sensor_ms = sensor_ms(sent + 150_000, 0, start_ms) as u32;
                RoundTrip { sent_ns: sent, sensor_ms, received_ns: sent + 300_000 }
            })
            .collect();
        let mut clock = SensorClock::from_round_trips(&trips).unwrap();
        let (mut anchor, mut start) = (0, start_ms);
        let mut worst: f64 = 0.0;
        let scans = (hours * 3600.0 * 40.0) as i64;
        let after_reset = |t: f64| reset_at_s.is_some_and(|s| t >= s && t < s + 20.0);
        for n in 0..scans {
            let step0 = 100_000_000 + n * 25_000_000;
            let t_s = step0 as f64 / 1e9;
            if reset_at_s.is_some_and(|s| t_s >= s) && anchor == 0 {
                (anchor, start) = (step0, 0);
            }
            let raw = sensor_ms(step0, anchor, start) as u32;
            let extra = step.filter(|(at, _)| t_s >= *at).map_or(0.0, |(_, ms)| ms * 1e6) as i64;
            let delay = 2_000_000 + extra + (-(1.0 - rng.gen::<f64>()).ln() * 1.5e6) as i64;
            let arrival = step0 + 18_750_000 + delay;
            let t = clock.scan(raw, 9.375, 18.75, arrival);
            let truth = step0 + 9_375_000;
            if t_s > 20.0 && !after_reset(t_s) {
                worst = worst.max((t.stamp_ns - truth).abs() as f64 / 1e6);
            }
        }
        worst
    }

    #[test]
    fn the_drift_is_tracked_for_hours_across_the_wrap() {
        // 5 h is past one wrap whatever the start; 150 ppm would be 2.7 s off by then.
        for ppm in [-150.0, 0.0, 40.0, 150.0] {
            let worst = worst_error_ms(ppm, 5.0, 12_345_678, None, None);
            assert!(worst < 1.5, "{ppm} ppm: {worst} ms");
        }
    }

    #[test]
    fn a_timer_reset_is_re_anchored_from_arrival_times() {
        let worst = worst_error_ms(100.0, 0.2, 1_000, Some(300.0), None);
        assert!(worst < 1.5, "{worst} ms");
    }

    #[test]
    fn a_longer_link_delay_is_not_taken_for_drift_at_once() {
        // 10 ms more delay from 60 s on: within the next 4 s the stamps move by at most
        // 200 ppm·4 s (+ the quantisation), not by 10 ms.
        let worst = worst_error_ms(0.0, 64.0 / 3600.0, 5_000, None, Some((60.0, 10.0)));
        assert!(worst < 2.0, "{worst} ms");
    }
}
