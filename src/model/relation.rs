//! The relation model of §III.C.2b: the leader's pose from its laser ranges and camera bearings of
//! the two landmarks (law of cosines), and a member's position from the leader's observation of it,
//! each with first-order covariance propagation.
//!
//! Frame (condition 1): landmark A at the origin, B at `(D_AB, 0)`. Bearings are robot-frame angles,
//! counter-clockwise from the course N: for the camera, `η_k` (pan) plus the angle in the image.

use nalgebra::{Matrix2, Matrix3x4, Point2, SMatrix, Vector4};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::belief::{symmetrize, Belief};
use super::observation::PositionFix;
use super::pose::Pose2;

/// What the leader measures of one landmark: laser range D_A1 (or D_B1) and bearing, with noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sighting {
    pub range_m: f64,
    pub bearing_rad: f64,
    pub range_var_m2: f64,
    pub bearing_var_rad2: f64,
}

/// Why a fix could not be computed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RelationError {
    #[error("a range, bearing or variance is not finite or not positive")]
    BadInput,
    #[error(
        "ranges break the triangle inequality by {excess_m:.4} m (D_A1, D_B1, D_AB cannot form a triangle)"
    )]
    TriangleViolated { excess_m: f64 },
    #[error("robot is nearly collinear with the landmarks ({offset_m:.4} m off the line): the fix is ill-conditioned")]
    Collinear { offset_m: f64 },
}

/// Closer to the landmark line than this fraction of D_AB, the position's y is ill-conditioned.
const MIN_OFFSET_FRACTION: f64 = 1e-3;

/// The paper's polar coordinate of the leader: `(D_A1, θ_1AB)` with
/// `θ_1AB = arccos((D_A1² + D_AB² − D_B1²)/(2·D_A1·D_AB))` — unsigned, in [0, π].
pub fn leader_polar(d_a1_m: f64, d_b1_m: f64, d_ab_m: f64) -> Result<(f64, f64), RelationError> {
    if ![d_a1_m, d_b1_m, d_ab_m].iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(RelationError::BadInput);
    }
    let c = (d_a1_m.powi(2) + d_ab_m.powi(2) - d_b1_m.powi(2)) / (2.0 * d_a1_m * d_ab_m);
    if c.abs() > 1.0 {
        // |cos| > 1 ⇔ one side is longer than the other two together.
        let excess_m =
            (d_b1_m - d_a1_m - d_ab_m).max(d_a1_m - d_b1_m - d_ab_m).max(d_ab_m - d_a1_m - d_b1_m).max(0.0);
        return Err(RelationError::TriangleViolated { excess_m });
    }
    Ok((d_a1_m, c.acos()))
}

/// The law of cosines for the third side: `√(a² + b² − 2ab·cos γ)`. With a = D_12, b = D_A1 and γ
/// the angle 2-1-A seen at the leader this is the paper's D_A2 (the paper's text prints D_B1 here,
/// paired with the angle to A; the geometry needs the side adjacent to that angle).
pub fn third_side(a_m: f64, b_m: f64, gamma_rad: f64) -> f64 {
    (a_m * a_m + b_m * b_m - 2.0 * a_m * b_m * gamma_rad.cos()).max(0.0).sqrt()
}

/// The leader's pose fixed from its sightings of landmarks A and B.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LandmarkFix {
    pub belief: Belief,
    /// The paper's polar coordinate `(D_A1, θ_1AB)`, θ signed by the side of AB the robot is on.
    pub polar: (f64, f64),
    /// How far apart the headings implied by A and by B are: a consistency check for callers.
    pub heading_disagreement_rad: f64,
}

/// Fixes the leader from two landmark sightings (§II initialization, §III.C.2b).
///
/// Position by the law of cosines in Cartesian form, `x = (D_A1² + D_AB² − D_B1²)/(2·D_AB)`,
/// `y = ±√(D_A1² − x²)`, the side taken from the bearings (B appears counter-clockwise of A from the
/// robot exactly when y > 0). The course is the mean over both landmarks of
/// `atan2(L − p) − bearing_L`, which is the paper's `θ_1AB + η_k − θ_C1A` written with signed angles
/// (the direction from the robot to A is θ_1AB + π).
pub fn fix_from_landmarks(d_ab_m: f64, a: &Sighting, b: &Sighting) -> Result<LandmarkFix, RelationError> {
    let inputs = [a.range_m, b.range_m, a.bearing_rad, b.bearing_rad, d_ab_m];
    let vars = [a.range_var_m2, b.range_var_m2, a.bearing_var_rad2, b.bearing_var_rad2];
    if !inputs.iter().all(|v| v.is_finite())
        || !vars.iter().all(|v| v.is_finite() && *v >= 0.0)
        || a.range_m <= 0.0
        || b.range_m <= 0.0
        || d_ab_m <= 0.0
    {
        return Err(RelationError::BadInput);
    }
    let (ra, rb, d) = (a.range_m, b.range_m, d_ab_m);
    let (_, theta_1ab) = leader_polar(ra, rb, d)?;
    let x = (ra * ra + d * d - rb * rb) / (2.0 * d);
    let w = (ra * ra - x * x).max(0.0).sqrt();
    if w < MIN_OFFSET_FRACTION * d {
        return Err(RelationError::Collinear { offset_m: w });
    }
    let side = if wrap_angle(b.bearing_rad - a.bearing_rad) > 0.0 { 1.0 } else { -1.0 };
    let y = side * w;

    let to_a = Point2::new(-x, -y);
    let to_b = Point2::new(d - x, -y);
    let heading_a = to_a.y.atan2(to_a.x) - a.bearing_rad;
    let heading_b = to_b.y.atan2(to_b.x) - b.bearing_rad;
    let disagreement = wrap_angle(heading_b - heading_a);
    let heading = wrap_angle(heading_a + 0.5 * disagreement);

    // Jacobian of (x, y, θ) with respect to (D_A1, D_B1, bearing_A, bearing_B).
    let (dx_da, dx_db) = (ra / d, -rb / d);
    let (dy_da, dy_db) = (side * (ra - x * dx_da) / w, side * (-x * dx_db) / w);
    let ra2 = to_a.coords.norm_squared();
    let rb2 = to_b.coords.norm_squared();
    // ∂atan2(L − p)/∂p = [(L_y − y), −(L_x − x)]/r², averaged over the two landmarks.
    let dth_dx = 0.5 * (to_a.y / ra2 + to_b.y / rb2);
    let dth_dy = -0.5 * (to_a.x / ra2 + to_b.x / rb2);
    let j = Matrix3x4::new(
        dx_da,
        dx_db,
        0.0,
        0.0,
        dy_da,
        dy_db,
        0.0,
        0.0,
        dth_dx * dx_da + dth_dy * dy_da,
        dth_dx * dx_db + dth_dy * dy_db,
        -0.5,
        -0.5,
    );
    let cov = j * SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::from(vars)) * j.transpose();
    Ok(LandmarkFix {
        belief: Belief::new(Pose2::new(x, y, heading), symmetrize(&cov)),
        polar: (ra, side * theta_1ab),
        heading_disagreement_rad: disagreement,
    })
}

/// A member's position from the leader's range D_12 and bearing θ_21 of it (§III.C.2b), with the
/// leader's pose uncertainty and the measurement noise propagated to first order.
pub fn member_position(
    leader: &Belief,
    range_m: f64,
    bearing_rad: f64,
    cov: &Matrix2<f64>,
) -> Result<PositionFix, RelationError> {
    if !(range_m.is_finite() && range_m > 0.0 && bearing_rad.is_finite() && cov.iter().all(|v| v.is_finite()))
    {
        return Err(RelationError::BadInput);
    }
    let phi = leader.mean.z + bearing_rad;
    let (s, c) = phi.sin_cos();
    let position = Point2::new(leader.mean.x + range_m * c, leader.mean.y + range_m * s);
    // ∂p/∂(x1, y1, θ1) and ∂p/∂(range, bearing).
    let j_leader = SMatrix::<f64, 2, 3>::new(1.0, 0.0, -range_m * s, 0.0, 1.0, range_m * c);
    let j_meas = Matrix2::new(c, -range_m * s, s, range_m * c);
    Ok(PositionFix {
        position,
        cov: symmetrize(&(j_meas * cov * j_meas.transpose())),
        reference_cov: symmetrize(&(j_leader * leader.cov * j_leader.transpose())),
    })
}

/// The belief of a member placed by the leader's fix, with a heading from elsewhere (the plan, a
/// hint, its last estimate) of σ `heading_sigma_rad`: what in it comes from the leader's pose
/// uncertainty may be correlated with the leader's later readings; the sighting's own noise and
/// the heading are not.
pub fn placed_at(
    fix: &PositionFix,
    heading_rad: f64,
    heading_sigma_rad: f64,
) -> super::intersection::SplitBelief {
    let var = heading_sigma_rad * heading_sigma_rad;
    let mut cov = nalgebra::Matrix3::zeros();
    cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&fix.total_cov());
    cov[(2, 2)] = var;
    let mut independent = nalgebra::Matrix3::zeros();
    independent.fixed_view_mut::<2, 2>(0, 0).copy_from(&fix.cov);
    independent[(2, 2)] = var;
    let pose = Pose2::new(fix.position.x, fix.position.y, heading_rad);
    super::intersection::SplitBelief { belief: Belief::new(pose, cov), independent }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::belief::is_symmetric_psd;
    use approx::assert_abs_diff_eq;
    use nalgebra::Matrix3;
    use proptest::prelude::*;

    fn sight(pose: &Pose2, landmark: Point2<f64>) -> Sighting {
        let (range_m, bearing_rad) = pose.range_bearing_to(&landmark);
        Sighting { range_m, bearing_rad, range_var_m2: 1e-4, bearing_var_rad2: 1e-6 }
    }

    #[test]
    fn paper_polar_by_hand() {
        // A 3-4-5 triangle: A=(0,0), B=(4,0), robot at (4,3): D_A1 = 5, D_B1 = 3, θ_1AB = atan(3/4).
        let (r, t) = leader_polar(5.0, 3.0, 4.0).unwrap();
        assert_abs_diff_eq!(r, 5.0);
        assert_abs_diff_eq!(t, (3.0f64 / 4.0).atan(), epsilon = 1e-12);
        assert!(
            matches!(leader_polar(1.0, 6.0, 4.0), Err(RelationError::TriangleViolated { excess_m }) if (excess_m - 1.0).abs() < 1e-12)
        );
        assert_eq!(leader_polar(f64::NAN, 1.0, 1.0), Err(RelationError::BadInput));
    }

    #[test]
    fn third_side_by_hand() {
        assert_abs_diff_eq!(third_side(3.0, 4.0, std::f64::consts::FRAC_PI_2), 5.0, epsilon = 1e-12);
        assert_abs_diff_eq!(third_side(3.0, 4.0, std::f64::consts::PI), 7.0, epsilon = 1e-12);
        assert_abs_diff_eq!(third_side(3.0, 3.0, 0.0), 0.0);
    }

    #[test]
    fn collinear_and_bad_inputs_are_errors() {
        let d = 4.0;
        let on_line = Pose2::new(6.0, 0.0, 0.3);
        let r =
            fix_from_landmarks(d, &sight(&on_line, Point2::origin()), &sight(&on_line, Point2::new(d, 0.0)));
        assert!(matches!(r, Err(RelationError::Collinear { .. })));
        let mut bad = sight(&Pose2::new(1.0, 1.0, 0.0), Point2::origin());
        bad.range_var_m2 = -1.0;
        assert_eq!(fix_from_landmarks(d, &bad, &bad), Err(RelationError::BadInput));
    }

    fn pose() -> impl Strategy<Value = Pose2> {
        (-8.0..12.0f64, prop_oneof![-8.0..-0.5f64, 0.5..8.0f64], -3.1..3.1f64)
            .prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    proptest! {
        #[test]
        fn fix_recovers_the_pose_without_noise(p in pose(), d in 1.0..10.0f64) {
            let fix = fix_from_landmarks(d, &sight(&p, Point2::origin()), &sight(&p, Point2::new(d, 0.0))).unwrap();
            let got = fix.belief.pose();
            prop_assert!((got.x_m - p.x_m).abs() < 1e-9 && (got.y_m - p.y_m).abs() < 1e-9);
            prop_assert!(wrap_angle(got.heading_rad - p.heading_rad).abs() < 1e-9);
            prop_assert!(fix.heading_disagreement_rad.abs() < 1e-9);
            prop_assert!(is_symmetric_psd(&fix.belief.cov));
            // The paper's polar form describes the same point.
            let (r, t) = fix.polar;
            prop_assert!((r * t.cos() - p.x_m).abs() < 1e-9 && (r * t.sin() - p.y_m).abs() < 1e-9);
        }

        #[test]
        fn fix_covariance_matches_finite_differences(p in pose(), d in 2.0..10.0f64) {
            // The propagated covariance equals J Σ Jᵀ with J from central differences.
            let sa = sight(&p, Point2::origin());
            let sb = sight(&p, Point2::new(d, 0.0));
            let fix = fix_from_landmarks(d, &sa, &sb).unwrap();
            let h = 1e-6;
            let eval = |k: usize, e: f64| {
                let (mut a, mut b) = (sa, sb);
                match k { 0 => a.range_m += e, 1 => b.range_m += e, 2 => a.bearing_rad += e, _ => b.bearing_rad += e }
                fix_from_landmarks(d, &a, &b).unwrap().belief.mean
            };
            let mut j = Matrix3x4::zeros();
            for k in 0..4 {
                let mut diff = eval(k, h) - eval(k, -h);
                diff.z = wrap_angle(diff.z);
                j.set_column(k, &(diff / (2.0 * h)));
            }
            let sigma = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(1e-4, 1e-4, 1e-6, 1e-6));
            let numeric = j * sigma * j.transpose();
            prop_assert!((numeric - fix.belief.cov).abs().max() < 1e-6 * (1.0 + numeric.abs().max()));
        }

        #[test]
        fn member_position_agrees_with_the_law_of_cosines(l in pose(), m in pose(), d in 1.0..10.0f64) {
            prop_assume!(l.distance_to(&m) > 0.1);
            let leader = Belief::new(l, Matrix3::identity() * 1e-4);
            let (r, b) = l.range_bearing_to(&m.position());
            let fix = member_position(&leader, r, b, &Matrix2::new(1e-4, 0.0, 0.0, 1e-6)).unwrap();
            prop_assert!((fix.position - m.position()).norm() < 1e-9);
            prop_assert!(is_symmetric_psd(&fix.cov) && is_symmetric_psd(&fix.reference_cov));
            // §III.C.2b: D_A2 from D_12, D_A1 and the angle 2-1-A at the leader.
            let (d_a1, b_a) = l.range_bearing_to(&Point2::origin());
            let d_a2 = third_side(r, d_a1, wrap_angle(b - b_a));
            prop_assert!((d_a2 - m.position().coords.norm()).abs() < 1e-9);
            // θ_2AB from the paper's polar form, with D_B2 by the same law.
            let (d_b1, b_b) = l.range_bearing_to(&Point2::new(d, 0.0));
            let d_b2 = third_side(r, d_b1, wrap_angle(b - b_b));
            if let Ok((_, t)) = leader_polar(d_a2, d_b2, d) {
                prop_assert!((t - m.y_m.atan2(m.x_m).abs()).abs() < 1e-6);
            }
        }
    }
}
