//! Angle helpers: wrapping to (-π, π] and circular means, used wherever angles are differenced.

use std::f64::consts::{PI, TAU};

/// Wraps an angle in radians to the half-open interval (-π, π].
///
/// Every innovation and every heading difference goes through this, so that a
/// heading of 179° compared with −179° is a 2° error, not 358°.
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let wrapped = (angle_rad + PI).rem_euclid(TAU) - PI;
    // rem_euclid maps +π to -π; the interval we promise is (-π, π].
    if wrapped <= -PI {
        wrapped + TAU
    } else {
        wrapped
    }
}

/// Mean of two or more angles on the circle (atan2 of the summed unit vectors).
///
/// Returns `None` for an empty slice or when the angles cancel (no defined mean).
pub fn circular_mean(angles_rad: &[f64]) -> Option<f64> {
    let (s, c) = angles_rad.iter().fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    if angles_rad.is_empty() || s.hypot(c) < 1e-12 {
        None
    } else {
        Some(s.atan2(c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    #[test]
    fn wraps_reference_values() {
        assert_abs_diff_eq!(wrap_angle(0.0), 0.0);
        assert_abs_diff_eq!(wrap_angle(PI), PI);
        assert_abs_diff_eq!(wrap_angle(-PI), PI);
        assert_abs_diff_eq!(wrap_angle(3.0 * PI / 2.0), -PI / 2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(wrap_angle(-7.0 * PI), PI, epsilon = 1e-12);
        assert_abs_diff_eq!(
            wrap_angle(179f64.to_radians() - (-179f64).to_radians()),
            -2f64.to_radians(),
            epsilon = 1e-12
        );
    }

    #[test]
    fn circular_mean_across_the_cut() {
        let m = circular_mean(&[179f64.to_radians(), -179f64.to_radians()]).unwrap();
        assert_abs_diff_eq!(wrap_angle(m - PI), 0.0, epsilon = 1e-12);
        assert!(circular_mean(&[]).is_none());
        assert!(circular_mean(&[0.0, PI]).is_none());
    }

    proptest! {
        #[test]
        fn wrap_is_in_range_and_congruent(a in -1e4f64..1e4) {
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI);
            let k = (a - w) / TAU;
            prop_assert!((k - k.round()).abs() < 1e-9);
        }
    }
}
