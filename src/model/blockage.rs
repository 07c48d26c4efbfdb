//! Observation blockage (§IV.C, Fig. 7): whether a member is hidden behind another, and the relay
//! distance `D_13 = √(D_12² + D_23² − 2·D_12·D_23·cos θ_123)` through the middle member's sonar.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

/// A round obstacle on the line of sight (a robot's body).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Disc {
    pub centre: Point2<f64>,
    pub radius_m: f64,
}

/// The first disc (nearest the observer) that the segment observer → target passes through,
/// ignoring discs that contain either end. `None` when the line of sight is clear.
pub fn first_occluder(observer: &Point2<f64>, target: &Point2<f64>, discs: &[Disc]) -> Option<usize> {
    let d = target - observer;
    let len2 = d.norm_squared();
    if len2 < 1e-18 {
        return None;
    }
    discs
        .iter()
        .enumerate()
        .filter(|(_, disc)| {
            (disc.centre - observer).norm() > disc.radius_m && (disc.centre - target).norm() > disc.radius_m
        })
        .filter_map(|(i, disc)| {
            let t = ((disc.centre - observer).dot(&d) / len2).clamp(0.0, 1.0);
            let closest = observer + d * t;
            ((disc.centre - closest).norm() < disc.radius_m).then_some((i, t))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// Why the relay distance cannot be computed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RelayError {
    #[error("distances must be positive and finite, variances non-negative")]
    BadInput,
    #[error("the relayed robots coincide (D_13 ≈ 0): no range to send")]
    Degenerate,
}

/// `D_13` and its variance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RelayRange {
    pub range_m: f64,
    pub var_m2: f64,
}

/// §IV.C: the leader-to-hidden-member distance from the leader–middle distance D_12 (laser), the
/// middle–hidden distance D_23 (the middle member's sonar) and the angle θ_123 at the middle member,
/// with first-order variance propagation (inputs independent).
pub fn relay_range(
    d12_m: f64,
    d12_var: f64,
    d23_m: f64,
    d23_var: f64,
    theta_123_rad: f64,
    theta_var: f64,
) -> Result<RelayRange, RelayError> {
    let all_finite = [d12_m, d12_var, d23_m, d23_var, theta_123_rad, theta_var].iter().all(|v| v.is_finite());
    if !all_finite || d12_m <= 0.0 || d23_m <= 0.0 || d12_var < 0.0 || d23_var < 0.0 || theta_var < 0.0 {
        return Err(RelayError::BadInput);
    }
    let (s, c) = theta_123_rad.sin_cos();
    let d13 = (d12_m * d12_m + d23_m * d23_m - 2.0 * d12_m * d23_m * c).max(0.0).sqrt();
    if d13 < 1e-6 {
        return Err(RelayError::Degenerate);
    }
    let j12 = (d12_m - d23_m * c) / d13;
    let j23 = (d23_m - d12_m * c) / d13;
    let jt = d12_m * d23_m * s / d13;
    Ok(RelayRange { range_m: d13, var_m2: j12 * j12 * d12_var + j23 * j23 * d23_var + jt * jt * theta_var })
}

/// What the relay of §IV.C case 2 knows: the estimates of the leader (R1), the middle member (R2) and
/// the hidden one (R3); the laser range R1→R2 if a recent one exists; and R2's sonar echo toward R3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelayMeasurements {
    pub leader: super::belief::Belief,
    pub middle: super::belief::Belief,
    pub hidden: super::belief::Belief,
    /// D_12 from the laser, with its variance; `None` to take it from the estimates.
    pub laser_d12: Option<(f64, f64)>,
    /// Range from R2's centre to the echo off R3's surface, with its variance.
    pub sonar_echo: (f64, f64),
    pub hidden_radius_m: f64,
}

/// §IV.C case 2 as an observation of the hidden member: D_13 by the law of cosines, as a range from
/// the leader's (uncertain) position. θ_123 comes from the estimates, its variance from the two
/// members' position uncertainty over D_23.
pub fn relayed_range(m: &RelayMeasurements) -> Result<super::observation::RangeToPoint, RelayError> {
    let (p1, p2, p3) = (m.leader.pose().position(), m.middle.pose().position(), m.hidden.pose().position());
    // The echo is off the hidden member's surface: its centre is one radius further.
    let d23 = m.sonar_echo.0 + m.hidden_radius_m;
    // D_12 is measured (the laser) or estimated; θ_123 is always estimated. The variance is linear
    // in its parts: what the sensors add and what the estimates add are kept apart, the latter
    // being correlated with the estimates (the hidden member's own among them).
    let (d12, d12_var, d12_estimated) = match m.laser_d12 {
        Some((d, var)) => (d, var, false),
        None => ((p2 - p1).norm(), m.middle.position_cov().trace(), true),
    };
    let theta = angle_at(&p2, &p1, &p3);
    let theta_var =
        (m.middle.position_cov().trace() + m.hidden.position_cov().trace()) / d23.powi(2).max(1e-6);
    let (sensed_d12_var, estimated_d12_var) = if d12_estimated { (0.0, d12_var) } else { (d12_var, 0.0) };
    let sensed = relay_range(d12, sensed_d12_var, d23, m.sonar_echo.1, theta, 0.0)?;
    let estimated = relay_range(d12, estimated_d12_var, d23, 0.0, theta, theta_var)?;
    Ok(super::observation::RangeToPoint {
        point: p1,
        point_cov: m.leader.position_cov(),
        range_m: sensed.range_m,
        range_var_m2: sensed.var_m2,
        estimated_var_m2: estimated.var_m2,
    })
}

/// The angle at `vertex` between the directions to `a` and `b` (θ_123 with vertex = R2), in [0, π].
pub fn angle_at(vertex: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let (u, v) = (a - vertex, b - vertex);
    u.perp(&v).abs().atan2(u.dot(&v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    #[test]
    fn fig7_three_in_a_row() {
        // R1 at origin, R2 at 2 m, R3 at 3.5 m on the same line: R2 hides R3.
        let r1 = Point2::origin();
        let discs = [
            Disc { centre: Point2::new(2.0, 0.0), radius_m: 0.2 },
            Disc { centre: Point2::new(3.5, 0.05), radius_m: 0.2 },
        ];
        assert_eq!(first_occluder(&r1, &discs[1].centre, &discs), Some(0));
        assert_eq!(first_occluder(&r1, &discs[0].centre, &discs), None);
        assert_eq!(first_occluder(&r1, &Point2::new(3.5, 1.0), &discs), None);
        // Collinear: θ_123 = π and D_13 = D_12 + D_23.
        let theta = angle_at(&Point2::new(2.0, 0.0), &r1, &Point2::new(3.5, 0.0));
        assert_abs_diff_eq!(theta, std::f64::consts::PI, epsilon = 1e-12);
        let relay = relay_range(2.0, 1e-4, 1.5, 2.25e-4, theta, 0.0).unwrap();
        assert_abs_diff_eq!(relay.range_m, 3.5, epsilon = 1e-12);
        // Collinear: ∂D13/∂D12 = ∂D13/∂D23 = 1, so the variances add.
        assert_abs_diff_eq!(relay.var_m2, 1e-4 + 2.25e-4, epsilon = 1e-12);
    }

    #[test]
    fn relayed_range_observation_for_three_in_a_row() {
        use crate::model::belief::Belief;
        use crate::model::pose::Pose2;
        use nalgebra::Matrix3;
        let b = |x: f64| Belief::new(Pose2::new(x, 0.0, 0.0), Matrix3::identity() * 1e-4);
        let m = RelayMeasurements {
            leader: b(0.0),
            middle: b(2.0),
            hidden: b(3.5),
            laser_d12: Some((2.0, 1e-4)),
            // echo 1.32 m from R2's centre off R3's surface (radius 0.18): centres 1.5 m apart
            sonar_echo: (1.32, 1e-4),
            hidden_radius_m: 0.18,
        };
        let obs = relayed_range(&m).unwrap();
        assert_abs_diff_eq!(obs.range_m, 3.5, epsilon = 1e-9);
        assert_eq!(obs.point, Point2::origin());
        assert_abs_diff_eq!(obs.point_cov[(0, 0)], 1e-4);
        // Collinear: the two range variances add (θ's does not count at cos θ = −1).
        assert_abs_diff_eq!(obs.range_var_m2, 2e-4, epsilon = 1e-9);
        assert_abs_diff_eq!(obs.estimated_var_m2, 0.0, epsilon = 1e-12);
        // Without a laser range D_12 comes from the estimates (the middle's position variance,
        // trace 2e-4): that part is estimated, only the sonar's is sensed.
        let obs = relayed_range(&RelayMeasurements { laser_d12: None, ..m }).unwrap();
        assert_abs_diff_eq!(obs.range_var_m2, 1e-4, epsilon = 1e-9);
        assert_abs_diff_eq!(obs.estimated_var_m2, 2e-4, epsilon = 1e-9);
    }

    #[test]
    fn relay_errors() {
        assert_eq!(relay_range(-1.0, 0.0, 1.0, 0.0, 1.0, 0.0), Err(RelayError::BadInput));
        assert_eq!(relay_range(1.0, 0.0, 1.0, 0.0, 0.0, 0.0), Err(RelayError::Degenerate));
        assert_eq!(relay_range(1.0, f64::NAN, 1.0, 0.0, 0.0, 0.0), Err(RelayError::BadInput));
    }

    proptest! {
        #[test]
        fn relay_matches_positions_and_finite_differences(
            p2 in (-5.0..5.0f64, -5.0..5.0f64), p3 in (-5.0..5.0f64, -5.0..5.0f64),
        ) {
            let (r1, r2, r3) = (Point2::origin(), Point2::new(p2.0, p2.1), Point2::new(p3.0, p3.1));
            prop_assume!((r2 - r1).norm() > 0.2 && (r3 - r2).norm() > 0.2 && (r3 - r1).norm() > 0.2);
            let th = angle_at(&r2, &r1, &r3);
            let relay = relay_range((r2 - r1).norm(), 1e-4, (r3 - r2).norm(), 1e-4, th, 1e-4).unwrap();
            prop_assert!((relay.range_m - (r3 - r1).norm()).abs() < 1e-9);
            let f = |a: f64, b: f64, t: f64| relay_range(a, 0.0, b, 0.0, t, 0.0).unwrap().range_m;
            let (a, b, h) = ((r2 - r1).norm(), (r3 - r2).norm(), 1e-6);
            let ja = (f(a + h, b, th) - f(a - h, b, th)) / (2.0 * h);
            let jb = (f(a, b + h, th) - f(a, b - h, th)) / (2.0 * h);
            let jt = (f(a, b, th + h) - f(a, b, th - h)) / (2.0 * h);
            let expected = 1e-4 * (ja * ja + jb * jb + jt * jt);
            prop_assert!((relay.var_m2 - expected).abs() < 1e-8);
        }
    }
}
