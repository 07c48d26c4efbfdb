//! Time units: the one conversion from seconds (config, reports) to the nanosecond stamps used
//! everywhere inside.

/// `s` seconds in nanoseconds, rounded to the nearest (so that 0.1 s is exactly 100 000 000 ns
/// although 0.1 · 1e9 is not an integer in binary floating point). Saturates beyond ±292 years.
pub fn secs_to_ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_to_the_nearest_nanosecond() {
        assert_eq!(secs_to_ns(0.1), 100_000_000);
        // 1.001 · 1e9 is 1 000 999 999.999… in binary: truncation would lose a nanosecond.
        assert_eq!(secs_to_ns(1.001), 1_001_000_000);
        assert_eq!(secs_to_ns(-0.25), -250_000_000);
        assert_eq!(secs_to_ns(1.5e-9), 2);
        assert_eq!(secs_to_ns(0.0), 0);
    }
}
