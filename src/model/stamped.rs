//! A bounded buffer of samples in stamp order, and the lookups around a stamp that delayed data needs.
//!
//! A detection is valid at its frame's capture time, which falls between two laser scans and two
//! PTZ reports (DESIGN.md, "Data flow of one observation"): the fusion and detector actors keep the
//! recent samples here and ask for the ones just before and after that time.

use std::collections::VecDeque;

use super::angle::wrap_angle;

/// A sample valid at one instant (ns, the clock of whoever stamped it).
pub trait Stamped {
    fn stamp_ns(&self) -> i64;
}

/// A sample not newer than the newest one kept: refused, so that the buffer stays in stamp order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stamp {stamp_ns} ns is not after the newest kept ({newest_ns} ns)")]
pub struct OutOfOrder {
    pub stamp_ns: i64,
    pub newest_ns: i64,
}

/// The samples just before (at or before) and just after a stamp.
#[derive(Debug)]
pub struct Around<'a, T> {
    pub before: Option<&'a T>,
    pub after: Option<&'a T>,
}

impl<'a, T> Around<'a, T> {
    /// `before`, then `after`, whichever exist.
    pub fn iter(&self) -> impl Iterator<Item = &'a T> {
        self.before.into_iter().chain(self.after)
    }
}

/// The last `capacity` samples, strictly increasing in stamp.
#[derive(Debug, Clone)]
pub struct StampedBuffer<T> {
    samples: VecDeque<T>,
    capacity: usize,
}

impl<T: Stamped> StampedBuffer<T> {
    pub fn new(capacity: usize) -> Self {
        Self { samples: VecDeque::new(), capacity }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    pub fn newest(&self) -> Option<&T> {
        self.samples.back()
    }

    pub fn iter(&self) -> impl Iterator<Item = &T> {
        self.samples.iter()
    }

    /// Appends a sample newer than every kept one, dropping the oldest beyond the capacity.
    pub fn push(&mut self, sample: T) -> Result<(), OutOfOrder> {
        if let Some(newest) = self.samples.back() {
            if sample.stamp_ns() <= newest.stamp_ns() {
                return Err(OutOfOrder { stamp_ns: sample.stamp_ns(), newest_ns: newest.stamp_ns() });
            }
        }
        self.samples.push_back(sample);
        while self.samples.len() > self.capacity {
            self.samples.pop_front();
        }
        Ok(())
    }

    /// How many kept samples are at or before `stamp_ns` (the index of the first one after it).
    fn split(&self, stamp_ns: i64) -> usize {
        self.samples.partition_point(|s| s.stamp_ns() <= stamp_ns)
    }

    /// The last sample at or before `stamp_ns` and the first after it, however far they are.
    pub fn bracket(&self, stamp_ns: i64) -> Around<'_, T> {
        let i = self.split(stamp_ns);
        Around { before: i.checked_sub(1).and_then(|j| self.samples.get(j)), after: self.samples.get(i) }
    }

    /// [`bracket`](Self::bracket), keeping only the samples within `max_gap_ns` of `stamp_ns`: one
    /// further away says too little about that instant.
    pub fn around(&self, stamp_ns: i64, max_gap_ns: u64) -> Around<'_, T> {
        let near = |s: &&T| s.stamp_ns().abs_diff(stamp_ns) <= max_gap_ns;
        let Around { before, after } = self.bracket(stamp_ns);
        Around { before: before.filter(near), after: after.filter(near) }
    }

    /// A scalar `value` of the samples at `stamp_ns`: interpolated between the samples around it
    /// ([`lerp`]), or the nearest one when the stamp is outside the kept span; `None` when empty.
    pub fn interpolate(&self, stamp_ns: i64, value: impl Fn(&T) -> f64) -> Option<f64> {
        self.interpolate_with(stamp_ns, value, lerp)
    }

    /// [`interpolate`](Self::interpolate) for an angle (rad): along the shorter way round
    /// ([`lerp_angle`]), so that 179° and −179° meet at 180°, not at 0°.
    pub fn interpolate_angle(&self, stamp_ns: i64, value: impl Fn(&T) -> f64) -> Option<f64> {
        self.interpolate_with(stamp_ns, value, lerp_angle)
    }

    fn interpolate_with(
        &self,
        stamp_ns: i64,
        value: impl Fn(&T) -> f64,
        mix: fn(f64, f64, f64) -> f64,
    ) -> Option<f64> {
        match self.bracket(stamp_ns) {
            Around { before: Some(a), after: Some(b) } => {
                Some(mix(value(a), value(b), fraction(stamp_ns, a.stamp_ns(), b.stamp_ns())))
            }
            Around { before: Some(a), after: None } => Some(value(a)),
            Around { before: None, after: Some(b) } => Some(value(b)),
            Around { before: None, after: None } => None,
        }
    }

    /// How fast a scalar `value` changes around `stamp_ns` (per second, unsigned): the difference
    /// between the sample before the last one at or before the stamp and the sample after the first
    /// one after it (that one itself at the end), over their time apart. The window reaches one
    /// sample further than [`bracket`](Self::bracket) on each side, so that a change that starts or
    /// ends next to the stamp is seen. `None` without two such samples.
    pub fn rate_around(&self, stamp_ns: i64, value: impl Fn(&T) -> f64) -> Option<f64> {
        let i = self.split(stamp_ns);
        let a = i.checked_sub(2).and_then(|j| self.samples.get(j));
        let b = self.samples.get(i + 1).or_else(|| self.samples.get(i));
        match (a, b) {
            (Some(a), Some(b)) if b.stamp_ns() > a.stamp_ns() => {
                Some((value(b) - value(a)).abs() / ((b.stamp_ns() - a.stamp_ns()) as f64 * 1e-9))
            }
            _ => None,
        }
    }
}

/// Where `stamp_ns` lies between `from_ns` and `to_ns`: 0 at `from_ns`, 1 at `to_ns`, clamped to
/// [0, 1] (and no division by zero when the two coincide).
pub fn fraction(stamp_ns: i64, from_ns: i64, to_ns: i64) -> f64 {
    let f = (stamp_ns - from_ns) as f64 / (to_ns - from_ns).max(1) as f64;
    f.clamp(0.0, 1.0)
}

/// Linear interpolation `a + (b − a)·f`: `a` at `f = 0`, `b` at `f = 1`.
pub fn lerp(a: f64, b: f64, f: f64) -> f64 {
    a + (b - a) * f
}

/// Linear interpolation of angles (rad) along the shorter arc from `a` to `b`, wrapped to (−π, π].
pub fn lerp_angle(a_rad: f64, b_rad: f64, f: f64) -> f64 {
    wrap_angle(a_rad + wrap_angle(b_rad - a_rad) * f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    #[derive(Debug, Clone, Copy, PartialEq)]
    struct S(i64, f64);

    impl Stamped for S {
        fn stamp_ns(&self) -> i64 {
            self.0
        }
    }

    fn buffer(samples: &[(i64, f64)], capacity: usize) -> StampedBuffer<S> {
        let mut b = StampedBuffer::new(capacity);
        for &(t, v) in samples {
            b.push(S(t, v)).unwrap();
        }
        b
    }

    #[test]
    fn push_keeps_order_and_capacity() {
        let mut b = buffer(&[(10, 0.0), (20, 1.0), (30, 2.0)], 3);
        assert_eq!(b.push(S(30, 9.0)), Err(OutOfOrder { stamp_ns: 30, newest_ns: 30 }));
        assert_eq!(b.push(S(25, 9.0)), Err(OutOfOrder { stamp_ns: 25, newest_ns: 30 }));
        b.push(S(40, 3.0)).unwrap();
        assert_eq!(b.iter().map(|s| s.0).collect::<Vec<_>>(), [20, 30, 40]);
        assert_eq!(b.newest(), Some(&S(40, 3.0)));
        assert_eq!(b.len(), 3);
    }

    #[test]
    fn around_a_stamp() {
        let b = buffer(&[(100, 0.0), (200, 1.0), (300, 2.0)], 8);
        let stamps = |a: Around<'_, S>| (a.before.map(|s| s.0), a.after.map(|s| s.0));
        assert_eq!(stamps(b.bracket(250)), (Some(200), Some(300)));
        // A sample at the stamp is the one before it.
        assert_eq!(stamps(b.bracket(200)), (Some(200), Some(300)));
        assert_eq!(stamps(b.bracket(50)), (None, Some(100)));
        assert_eq!(stamps(b.bracket(350)), (Some(300), None));
        // 260 is 60 after 200 and 40 before 300.
        assert_eq!(stamps(b.around(260, 50)), (None, Some(300)));
        assert_eq!(stamps(b.around(260, 60)), (Some(200), Some(300)));
        assert_eq!(stamps(b.around(260, 30)), (None, None));
        assert_eq!(b.around(260, 60).iter().map(|s| s.0).collect::<Vec<_>>(), [200, 300]);
    }

    #[test]
    fn interpolation_by_hand() {
        let b = buffer(&[(100, 1.0), (200, 3.0)], 8);
        // A quarter of the way from 1 to 3.
        assert_eq!(b.interpolate(125, |s| s.1), Some(1.5));
        // Outside the span: the nearest sample.
        assert_eq!(b.interpolate(50, |s| s.1), Some(1.0));
        assert_eq!(b.interpolate(900, |s| s.1), Some(3.0));
        assert_eq!(buffer(&[], 8).interpolate(0, |s| s.1), None);
        // 170° to −170° is 20° through 180°: halfway is ±180°, a quarter is 175°.
        let a = buffer(&[(0, 170f64.to_radians()), (100, -170f64.to_radians())], 8);
        assert!((a.interpolate_angle(50, |s| s.1).unwrap().abs() - PI).abs() < 1e-12);
        assert!((a.interpolate_angle(25, |s| s.1).unwrap() - 175f64.to_radians()).abs() < 1e-12);
        assert!((a.interpolate_angle(75, |s| s.1).unwrap() + 175f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn rate_by_hand() {
        // 0.1 rad every 0.1 s, then still.
        let s = 100_000_000;
        let b = buffer(&[(0, 0.0), (s, 0.1), (2 * s, 0.2), (3 * s, 0.2), (4 * s, 0.2)], 8);
        // At 1.5 s: from the sample at 0 to the one at 3 s: 0.2 rad in 0.3 s.
        assert!((b.rate_around(s + s / 2, |x| x.1).unwrap() - 0.2 / 0.3).abs() < 1e-12);
        // At 3.5 s: from 2 s to the newest, 4 s (there is no second one after): still.
        assert_eq!(b.rate_around(3 * s + s / 2, |x| x.1), Some(0.0));
        // Before the second sample there is no sample before the one before.
        assert_eq!(b.rate_around(s / 2, |x| x.1), None);
        assert_eq!(buffer(&[(0, 0.0)], 8).rate_around(10, |x| x.1), None);
    }

    #[test]
    fn fraction_by_hand() {
        assert_eq!(fraction(150, 100, 200), 0.5);
        assert_eq!(fraction(100, 100, 200), 0.0);
        assert_eq!(fraction(250, 100, 200), 1.0);
        assert_eq!(fraction(50, 100, 200), 0.0);
        assert_eq!(fraction(100, 100, 100), 0.0);
    }

    /// Stamps strictly increasing from `t0`, with values.
    fn samples() -> impl Strategy<Value = Vec<(i64, f64)>> {
        (-1_000_000_000i64..1_000_000_000, prop::collection::vec((1i64..50_000_000, -10.0..10.0f64), 1..20))
            .prop_map(|(t0, steps)| {
                steps
                    .into_iter()
                    .scan(t0, |t, (dt, v)| {
                        *t += dt;
                        Some((*t, v))
                    })
                    .collect()
            })
    }

    proptest! {
        #[test]
        fn interpolation_at_a_sample_returns_it(s in samples(), k in 0usize..20) {
            let b = buffer(&s, 32);
            let (t, v) = s[k % s.len()];
            prop_assert_eq!(b.interpolate(t, |x| x.1), Some(v));
        }

        #[test]
        fn interpolation_stays_between_neighbours(s in samples(), u in 0.0..1.0f64) {
            let b = buffer(&s, 32);
            let (first, last) = (s[0].0, s[s.len() - 1].0);
            let t = first + ((last - first) as f64 * u) as i64;
            let v = b.interpolate(t, |x| x.1).unwrap();
            let around = b.bracket(t);
            let lo = around.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
            let hi = around.iter().map(|x| x.1).fold(f64::NEG_INFINITY, f64::max);
            // Within rounding: `a + (b − a)·f` may land an ulp past `b`.
            let eps = 4.0 * f64::EPSILON * lo.abs().max(hi.abs());
            prop_assert!(lo - eps <= v && v <= hi + eps, "{} not in [{}, {}]", v, lo, hi);
        }

        #[test]
        fn angle_interpolation_takes_the_short_way(a in -PI..PI, d in -3.1..3.1f64, f in 0.0..1.0f64) {
            // From a, d radians round (|d| < π, so that is the short way), across ±π or not.
            let b = wrap_angle(a + d);
            let m = lerp_angle(a, b, f);
            prop_assert!(m > -PI && m <= PI);
            prop_assert!(wrap_angle(m - (a + f * d)).abs() < 1e-9, "{} vs {}", m, a + f * d);
            prop_assert!(wrap_angle(m - a).abs() <= d.abs() + 1e-9);
        }

        #[test]
        fn around_holds_only_near_samples(s in samples(), u in -0.2..1.2f64, gap in 0u64..60_000_000) {
            let b = buffer(&s, 32);
            let (first, last) = (s[0].0, s[s.len() - 1].0);
            let t = first + ((last - first) as f64 * u) as i64;
            let near = b.around(t, gap);
            if let Some(x) = near.before { prop_assert!(x.0 <= t && t - x.0 <= gap as i64); }
            if let Some(x) = near.after { prop_assert!(x.0 > t && x.0 - t <= gap as i64); }
            // They are the stamp's neighbours: no kept sample lies between either and the stamp.
            if let Some(x) = near.before { prop_assert!(s.iter().all(|y| y.0 <= x.0 || y.0 > t)); }
            if let Some(x) = near.after { prop_assert!(s.iter().all(|y| y.0 <= t || y.0 >= x.0)); }
            // And a sample within reach is not left out.
            let reach = |y: &(i64, f64)| y.0.abs_diff(t) <= gap;
            if near.before.is_none() { prop_assert!(!s.iter().any(|y| y.0 <= t && reach(y) && s.iter().all(|z| z.0 <= y.0 || z.0 > t))); }
            if near.after.is_none() { prop_assert!(!s.iter().any(|y| y.0 > t && reach(y) && s.iter().all(|z| z.0 <= t || z.0 >= y.0))); }
        }
    }
}
