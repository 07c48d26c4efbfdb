//! SE(2) poses and the landmark frame of the paper (§III.C.2b: origin at LM_A, x axis toward LM_B).

use nalgebra::{Matrix3, Point2, Rotation2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;

/// A planar pose: position in metres and heading in radians (counter-clockwise from +x).
///
/// Read `a.compose(&b)` as `a_from_c = a_from_b ∘ b_from_c`: the pose `b`, expressed in
/// the frame `a` is expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
}

impl Pose2 {
    /// Builds a pose, wrapping the heading to (-π, π].
    pub fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        Self { x_m, y_m, heading_rad: wrap_angle(heading_rad) }
    }

    pub fn identity() -> Self {
        Self::new(0.0, 0.0, 0.0)
    }

    /// The state vector `X = [x, y, θ]ᵀ` of the EKF (§III.C.1).
    pub fn to_vector(&self) -> Vector3<f64> {
        Vector3::new(self.x_m, self.y_m, self.heading_rad)
    }

    pub fn from_vector(v: &Vector3<f64>) -> Self {
        Self::new(v.x, v.y, v.z)
    }

    /// The pose a fraction `f` of the way from this one to `to`: position along the straight line,
    /// heading along the shorter arc (so that 170° and −170° meet at 180°, not at 0°).
    pub fn lerp(&self, to: &Pose2, f: f64) -> Pose2 {
        use super::stamped::{lerp, lerp_angle};
        Pose2::new(
            lerp(self.x_m, to.x_m, f),
            lerp(self.y_m, to.y_m, f),
            lerp_angle(self.heading_rad, to.heading_rad, f),
        )
    }

    /// Its heading as a unit quaternion `[x, y, z, w]` (a turn about z, the axis out of the
    /// floor), as 3D tools and file formats give orientations.
    pub fn orientation_quaternion(&self) -> [f64; 4] {
        let half = 0.5 * self.heading_rad;
        [0.0, 0.0, half.sin(), half.cos()]
    }

    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.x_m, self.y_m)
    }

    fn rotation(&self) -> Rotation2<f64> {
        Rotation2::new(self.heading_rad)
    }

    /// `self ∘ other`: `other` is given in the frame of `self`.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let p = self.transform_point(&other.position());
        Pose2::new(p.x, p.y, self.heading_rad + other.heading_rad)
    }

    /// The inverse transform: if `self` is `world_from_robot`, this is `robot_from_world`.
    pub fn inverse(&self) -> Pose2 {
        let r_inv = self.rotation().inverse();
        let t = r_inv * -Vector2::new(self.x_m, self.y_m);
        Pose2::new(t.x, t.y, -self.heading_rad)
    }

    /// Maps a point given in this pose's frame into the parent frame.
    pub fn transform_point(&self, p: &Point2<f64>) -> Point2<f64> {
        Point2::from(self.rotation() * p.coords + Vector2::new(self.x_m, self.y_m))
    }

    /// Range and bearing (relative to this pose's heading) of a point in the parent frame.
    pub fn range_bearing_to(&self, p: &Point2<f64>) -> (f64, f64) {
        let d = p - self.position();
        (d.norm(), wrap_angle(d.y.atan2(d.x) - self.heading_rad))
    }

    /// Euclidean distance between the positions of two poses.
    pub fn distance_to(&self, other: &Pose2) -> f64 {
        (other.position() - self.position()).norm()
    }

    /// The 3×3 homogeneous matrix of this transform.
    pub fn to_homogeneous(&self) -> Matrix3<f64> {
        let (s, c) = self.heading_rad.sin_cos();
        Matrix3::new(c, -s, self.x_m, s, c, self.y_m, 0.0, 0.0, 1.0)
    }
}

/// Why two landmarks cannot define the landmark frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LandmarkFrameError {
    #[error("landmarks A and B are {distance_m:.4} m apart; they must be at least {min_m} m apart to define a frame")]
    TooClose { distance_m: f64, min_m: f64 },
    #[error("landmark coordinates must be finite")]
    NotFinite,
}

/// The world frame of the paper (§III.C.2b, condition 1): origin at landmark A, x axis along the
/// directed line from A to B. Built from the two landmarks given in any surveyed frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandmarkFrame {
    /// `surveyed_from_world`: maps landmark-frame coordinates into the surveyed frame.
    surveyed_from_world: Pose2,
    /// D_AB, the distance between the landmarks.
    baseline_m: f64,
}

impl LandmarkFrame {
    /// Minimum landmark separation we accept; closer than this the fix is meaningless.
    pub const MIN_BASELINE_M: f64 = 0.1;

    pub fn from_landmarks(
        a_in_surveyed: Point2<f64>,
        b_in_surveyed: Point2<f64>,
    ) -> Result<Self, LandmarkFrameError> {
        if !(a_in_surveyed.coords.iter().chain(b_in_surveyed.coords.iter())).all(|v| v.is_finite()) {
            return Err(LandmarkFrameError::NotFinite);
        }
        let d = b_in_surveyed - a_in_surveyed;
        let baseline_m = d.norm();
        if baseline_m < Self::MIN_BASELINE_M {
            return Err(LandmarkFrameError::TooClose { distance_m: baseline_m, min_m: Self::MIN_BASELINE_M });
        }
        Ok(Self {
            surveyed_from_world: Pose2::new(a_in_surveyed.x, a_in_surveyed.y, d.y.atan2(d.x)),
            baseline_m,
        })
    }

    /// D_AB.
    pub fn baseline_m(&self) -> f64 {
        self.baseline_m
    }

    /// Landmark B in the world frame: `(D_AB, 0)`.
    pub fn landmark_b(&self) -> Point2<f64> {
        Point2::new(self.baseline_m, 0.0)
    }

    pub fn world_from_surveyed(&self, pose_in_surveyed: &Pose2) -> Pose2 {
        self.surveyed_from_world.inverse().compose(pose_in_surveyed)
    }

    pub fn surveyed_from_world(&self, pose_in_world: &Pose2) -> Pose2 {
        self.surveyed_from_world.compose(pose_in_world)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn lerp_goes_straight_and_turns_the_short_way() {
        let a = super::Pose2::new(0.0, 2.0, 170f64.to_radians());
        let b = super::Pose2::new(1.0, 0.0, (-170f64).to_radians());
        let q = a.lerp(&b, 0.25);
        assert!((q.x_m - 0.25).abs() < 1e-12 && (q.y_m - 1.5).abs() < 1e-12, "{q:?}");
        assert!((q.heading_rad - 175f64.to_radians()).abs() < 1e-12, "{q:?}");
        assert_eq!(a.lerp(&b, 0.0), a);
    }

    #[test]
    fn a_heading_as_a_quaternion() {
        let q = |deg: f64| Pose2::new(1.0, 2.0, deg.to_radians()).orientation_quaternion();
        assert_eq!(q(0.0), [0.0, 0.0, 0.0, 1.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let [x, y, z, w] = q(90.0);
        assert!(x == 0.0 && y == 0.0 && (z - h).abs() < 1e-15 && (w - h).abs() < 1e-15, "{z} {w}");
        // −90°: the other way round the same axis.
        let [_, _, z, w] = q(-90.0);
        assert!((z + h).abs() < 1e-15 && (w - h).abs() < 1e-15, "{z} {w}");
    }

    use super::*;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;
    use std::f64::consts::FRAC_PI_2;

    fn assert_pose_eq(a: &Pose2, b: &Pose2, eps: f64) {
        assert_abs_diff_eq!(a.x_m, b.x_m, epsilon = eps);
        assert_abs_diff_eq!(a.y_m, b.y_m, epsilon = eps);
        assert_abs_diff_eq!(wrap_angle(a.heading_rad - b.heading_rad), 0.0, epsilon = eps);
    }

    #[test]
    fn compose_by_hand() {
        // Robot at (1, 2) facing +y; a point 1 m ahead of it is at (1, 3).
        let world_from_robot = Pose2::new(1.0, 2.0, FRAC_PI_2);
        let ahead = world_from_robot.compose(&Pose2::new(1.0, 0.0, FRAC_PI_2));
        assert_pose_eq(&ahead, &Pose2::new(1.0, 3.0, std::f64::consts::PI), 1e-12);
        let (r, b) = world_from_robot.range_bearing_to(&Point2::new(0.0, 2.0));
        assert_abs_diff_eq!(r, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(b, FRAC_PI_2, epsilon = 1e-12); // to its left
    }

    #[test]
    fn landmark_frame_puts_a_at_origin_and_b_on_x() {
        let frame = LandmarkFrame::from_landmarks(Point2::new(2.0, 1.0), Point2::new(2.0, 5.0)).unwrap();
        assert_abs_diff_eq!(frame.baseline_m(), 4.0);
        let a = frame.world_from_surveyed(&Pose2::new(2.0, 1.0, 0.0));
        let b = frame.world_from_surveyed(&Pose2::new(2.0, 5.0, FRAC_PI_2));
        assert_pose_eq(&a, &Pose2::new(0.0, 0.0, -FRAC_PI_2), 1e-12);
        assert_pose_eq(&b, &Pose2::new(4.0, 0.0, 0.0), 1e-12);
        assert!(matches!(
            LandmarkFrame::from_landmarks(Point2::new(0.0, 0.0), Point2::new(0.01, 0.0)),
            Err(LandmarkFrameError::TooClose { .. })
        ));
        assert_eq!(
            LandmarkFrame::from_landmarks(Point2::new(f64::NAN, 0.0), Point2::new(1.0, 0.0)),
            Err(LandmarkFrameError::NotFinite)
        );
    }

    fn pose() -> impl Strategy<Value = Pose2> {
        (-50.0..50.0f64, -50.0..50.0f64, -10.0..10.0f64).prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    proptest! {
        #[test]
        fn inverse_then_compose_is_identity(p in pose(), q in pose()) {
            assert_pose_eq(&p.compose(&p.inverse()), &Pose2::identity(), 1e-9);
            assert_pose_eq(&p.inverse().compose(&p.compose(&q)), &q, 1e-9);
            let h = p.to_homogeneous() * q.to_homogeneous();
            let pq = p.compose(&q);
            prop_assert!((h - pq.to_homogeneous()).abs().max() < 1e-9);
        }

        #[test]
        fn frame_round_trip(a in (-20.0..20.0f64, -20.0..20.0f64), d in (0.5..10.0f64, -3.2..3.2f64), p in pose()) {
            let a = Point2::new(a.0, a.1);
            let b = a + Vector2::new(d.0 * d.1.cos(), d.0 * d.1.sin());
            let frame = LandmarkFrame::from_landmarks(a, b).unwrap();
            assert_pose_eq(&frame.surveyed_from_world(&frame.world_from_surveyed(&p)), &p, 1e-9);
            let b_world = frame.world_from_surveyed(&Pose2::new(b.x, b.y, 0.0));
            prop_assert!((b_world.position() - frame.landmark_b()).norm() < 1e-9);
        }
    }
}
