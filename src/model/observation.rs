//! Observation models (§III.C.2c, eqs. 6–7), fused by the EKF update of [`super::intersection`]
//! (χ² gating, Joseph form, split covariance intersection).
//!
//! Every model gives the expected measurement `h(X)`, its Jacobian `H = ∂h/∂X` and the measurement
//! noise `R` in two parts: the sensor's own, and the first-order contribution of whatever uncertain
//! point or robot the measurement was taken from (so a member observed by an uncertain leader is
//! not over-trusted, and that part can be treated as correlated with the member's estimate).
//!
//! (Just over 600 lines with its unit tests, a third of it: every model's Jacobian and rejection
//! is tested next to the update that uses it.)

use nalgebra::{Matrix2, Matrix3, Point2, SMatrix, SVector, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::belief::Belief;
use super::chi2::Gates;
use super::intersection::{fuse, Correlation, SplitBelief};
use super::pose::Pose2;

/// Below this distance a range or bearing Jacobian is undefined (the robot sits on the point).
const MIN_RANGE_M: f64 = 1e-6;

/// Why an observation was not fused. Each variant is a rejection reason that is counted.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UpdateError {
    #[error("observation has a non-finite value")]
    NotFinite,
    #[error("observation noise must be a symmetric positive definite matrix")]
    BadNoise,
    #[error("robot is within {MIN_RANGE_M} m of the observed point: geometry undefined")]
    Degenerate,
    #[error("innovation covariance is not positive definite")]
    SingularInnovation,
    #[error("failed the χ² gate: NIS {nis:.2} > {threshold:.2}")]
    Gated { nis: f64, threshold: f64 },
}

impl UpdateError {
    /// A short stable name for counting rejections by reason.
    pub fn reason(&self) -> &'static str {
        match self {
            UpdateError::NotFinite => "not_finite",
            UpdateError::BadNoise => "bad_noise",
            UpdateError::Degenerate => "degenerate",
            UpdateError::SingularInnovation => "singular_innovation",
            UpdateError::Gated { .. } => "gated",
        }
    }
}

/// What a successful update did: the normalized innovation squared and its degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateReport {
    pub nis: f64,
    pub dof: usize,
}

/// One measurement model of dimension `M`.
pub trait ObservationModel<const M: usize> {
    /// Which components are angles (their innovation is wrapped).
    const ANGLES: [bool; M];
    /// The measured value z.
    fn measured(&self) -> SVector<f64, M>;
    /// `h(X)` and `H = ∂h/∂X` at the state.
    fn expected(&self, x: &Vector3<f64>) -> Result<(SVector<f64, M>, SMatrix<f64, M, 3>), UpdateError>;
    /// The sensor's own noise: independent of every estimate.
    fn sensor_noise(&self) -> SMatrix<f64, M, M>;
    /// The first-order contribution of the uncertain reference the measurement was taken from
    /// (another robot's position or pose) at the state: it is correlated with this robot's estimate
    /// wherever that estimate was corrected from the same reference before (see
    /// [`super::intersection`]). Zero for a known point.
    fn reference_noise(&self, _x: &Vector3<f64>) -> SMatrix<f64, M, M> {
        SMatrix::zeros()
    }
    /// The whole measurement noise `R` at the state.
    fn noise(&self, x: &Vector3<f64>) -> SMatrix<f64, M, M> {
        self.sensor_noise() + self.reference_noise(x)
    }
}

fn offset_to(x: &Vector3<f64>, p: &Point2<f64>) -> Result<(Vector2<f64>, f64), UpdateError> {
    let d = p.coords - x.xy();
    let r = d.norm();
    if r < MIN_RANGE_M {
        Err(UpdateError::Degenerate)
    } else {
        Ok((d, r))
    }
}

/// Eq. (6): distance from the robot to a known point, `z = √((x_k − x)² + (y_k − y)²) + v`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RangeToPoint {
    pub point: Point2<f64>,
    pub point_cov: Matrix2<f64>,
    pub range_m: f64,
    pub range_var_m2: f64,
    /// Variance of the range that came from other estimates rather than a sensor (the relay's
    /// angle at the middle member, taken from the members' estimates, §IV.C): part of the reference
    /// noise, since it is correlated with the estimates it came from.
    #[serde(default)]
    pub estimated_var_m2: f64,
}

impl ObservationModel<1> for RangeToPoint {
    const ANGLES: [bool; 1] = [false];
    fn measured(&self) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(self.range_m)
    }
    fn expected(&self, x: &Vector3<f64>) -> Result<(SVector<f64, 1>, SMatrix<f64, 1, 3>), UpdateError> {
        let (d, r) = offset_to(x, &self.point)?;
        Ok((SVector::<f64, 1>::new(r), SMatrix::<f64, 1, 3>::new(-d.x / r, -d.y / r, 0.0)))
    }
    fn sensor_noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(self.range_var_m2)
    }
    fn reference_noise(&self, x: &Vector3<f64>) -> SMatrix<f64, 1, 1> {
        let (d, r) = offset_to(x, &self.point).unwrap_or((Vector2::zeros(), 1.0));
        let j = d.transpose() / r; // ∂h/∂point
        j * self.point_cov * j.transpose() + SMatrix::<f64, 1, 1>::new(self.estimated_var_m2)
    }
}

/// Eq. (7): bearing of a known point relative to the robot's heading, `z = atan2(y_k − y, x_k − x) − θ + v`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BearingToPoint {
    pub point: Point2<f64>,
    pub point_cov: Matrix2<f64>,
    pub bearing_rad: f64,
    pub bearing_var_rad2: f64,
}

impl ObservationModel<1> for BearingToPoint {
    const ANGLES: [bool; 1] = [true];
    fn measured(&self) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(self.bearing_rad)
    }
    fn expected(&self, x: &Vector3<f64>) -> Result<(SVector<f64, 1>, SMatrix<f64, 1, 3>), UpdateError> {
        let (d, r) = offset_to(x, &self.point)?;
        let r2 = r * r;
        Ok((
            SVector::<f64, 1>::new(wrap_angle(d.y.atan2(d.x) - x.z)),
            SMatrix::<f64, 1, 3>::new(d.y / r2, -d.x / r2, -1.0),
        ))
    }
    fn sensor_noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(self.bearing_var_rad2)
    }
    fn reference_noise(&self, x: &Vector3<f64>) -> SMatrix<f64, 1, 1> {
        let (d, r) = offset_to(x, &self.point).unwrap_or((Vector2::zeros(), 1.0));
        let j = SMatrix::<f64, 1, 2>::new(-d.y, d.x) / (r * r);
        j * self.point_cov * j.transpose()
    }
}

/// Range and bearing of a known point (a landmark) seen from the robot: eqs. (6) and (7) stacked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RangeBearingToPoint {
    pub point: Point2<f64>,
    pub point_cov: Matrix2<f64>,
    pub range_m: f64,
    pub bearing_rad: f64,
    pub cov: Matrix2<f64>,
}

impl ObservationModel<2> for RangeBearingToPoint {
    const ANGLES: [bool; 2] = [false, true];
    fn measured(&self) -> Vector2<f64> {
        Vector2::new(self.range_m, self.bearing_rad)
    }
    fn expected(&self, x: &Vector3<f64>) -> Result<(Vector2<f64>, SMatrix<f64, 2, 3>), UpdateError> {
        let (d, r) = offset_to(x, &self.point)?;
        let r2 = r * r;
        Ok((
            Vector2::new(r, wrap_angle(d.y.atan2(d.x) - x.z)),
            SMatrix::<f64, 2, 3>::new(-d.x / r, -d.y / r, 0.0, d.y / r2, -d.x / r2, -1.0),
        ))
    }
    fn sensor_noise(&self) -> Matrix2<f64> {
        self.cov
    }
    fn reference_noise(&self, x: &Vector3<f64>) -> Matrix2<f64> {
        let (d, r) = offset_to(x, &self.point).unwrap_or((Vector2::zeros(), 1.0));
        let r2 = r * r;
        let j = Matrix2::new(d.x / r, d.y / r, -d.y / r2, d.x / r2);
        j * self.point_cov * j.transpose()
    }
}

/// This robot as observed by another (the leader's laser range and camera bearing of a member,
/// §III.C.2): `h(X) = [|p − p_o|, atan2(p − p_o) − θ_o]` with the observer's pose uncertainty folded
/// into R to first order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservedBy {
    pub observer: Belief,
    pub range_m: f64,
    pub bearing_rad: f64,
    pub cov: Matrix2<f64>,
}

impl ObservedBy {
    fn geometry(&self, x: &Vector3<f64>) -> Result<(Vector2<f64>, f64), UpdateError> {
        let d = x.xy() - self.observer.mean.xy();
        let r = d.norm();
        if r < MIN_RANGE_M {
            Err(UpdateError::Degenerate)
        } else {
            Ok((d, r))
        }
    }
}

impl ObservationModel<2> for ObservedBy {
    const ANGLES: [bool; 2] = [false, true];
    fn measured(&self) -> Vector2<f64> {
        Vector2::new(self.range_m, self.bearing_rad)
    }
    fn expected(&self, x: &Vector3<f64>) -> Result<(Vector2<f64>, SMatrix<f64, 2, 3>), UpdateError> {
        let (d, r) = self.geometry(x)?;
        let r2 = r * r;
        Ok((
            Vector2::new(r, wrap_angle(d.y.atan2(d.x) - self.observer.mean.z)),
            SMatrix::<f64, 2, 3>::new(d.x / r, d.y / r, 0.0, -d.y / r2, d.x / r2, 0.0),
        ))
    }
    fn sensor_noise(&self) -> Matrix2<f64> {
        self.cov
    }
    fn reference_noise(&self, x: &Vector3<f64>) -> Matrix2<f64> {
        let (d, r) = self.geometry(x).unwrap_or((Vector2::zeros(), 1.0));
        let r2 = r * r;
        let j_observer = SMatrix::<f64, 2, 3>::new(-d.x / r, -d.y / r, 0.0, d.y / r2, -d.x / r2, -1.0);
        j_observer * self.observer.cov * j_observer.transpose()
    }
}

/// What an observation is of, as telemetry names it (`as_str()`, and what it serializes as).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    /// The leader's range and bearing to a landmark (eqs. 6–7).
    Landmark,
    /// A robot's reading of another, fused by the reader ([`ReadingTarget::Reader`]).
    RobotSeen,
    /// A robot's reading of another, fused by the robot read ([`ReadingTarget::Read`]).
    SeenByRobot,
    /// A hidden member's range relayed through another member's sonar (§IV.C).
    SonarRelay,
}

impl ObservationKind {
    pub const ALL: [ObservationKind; 4] = [
        ObservationKind::Landmark,
        ObservationKind::RobotSeen,
        ObservationKind::SeenByRobot,
        ObservationKind::SonarRelay,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            ObservationKind::Landmark => "landmark",
            ObservationKind::RobotSeen => "robot_seen",
            ObservationKind::SeenByRobot => "seen_by_robot",
            ObservationKind::SonarRelay => "sonar_relay",
        }
    }
}

impl std::fmt::Display for ObservationKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which of two robots a reading of one by the other corrects; the other is the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadingTarget {
    /// The robot that took the reading (range–bearing to the other's uncertain position).
    Reader,
    /// The robot that was read (`ObservedBy` the reader, §III.C.2).
    Read,
}

impl ReadingTarget {
    /// The less certain of the two (the larger position covariance) is the one corrected: the
    /// reading then carries the most information, and is used once, not twice.
    pub fn less_certain(reader: &Belief, read: &Belief) -> Self {
        if reader.position_cov().trace() > read.position_cov().trace() {
            ReadingTarget::Reader
        } else {
            ReadingTarget::Read
        }
    }
}

/// A range and bearing measured by robot `reader` to robot `read`, as an observation of `target`
/// with the other's belief as the uncertain reference.
pub fn robot_reading(
    reader: &Belief,
    read: &Belief,
    range_m: f64,
    bearing_rad: f64,
    cov: Matrix2<f64>,
    target: ReadingTarget,
) -> Observation {
    match target {
        ReadingTarget::Reader => Observation::RangeBearing(RangeBearingToPoint {
            point: Point2::new(read.mean.x, read.mean.y),
            point_cov: read.position_cov(),
            range_m,
            bearing_rad,
            cov,
        }),
        ReadingTarget::Read => {
            Observation::ObservedBy(ObservedBy { observer: *reader, range_m, bearing_rad, cov })
        }
    }
}

/// A direct Cartesian position fix (from the relation model of §III.C.2b).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PositionFix {
    pub position: Point2<f64>,
    /// The measurement's own part of the fix's covariance.
    pub cov: Matrix2<f64>,
    /// The part from the reference it was taken from (the leader's pose uncertainty, for a member
    /// placed by the leader's range and bearing): the fix's covariance is `cov + reference_cov`.
    #[serde(default)]
    pub reference_cov: Matrix2<f64>,
}

impl PositionFix {
    /// A fix whose whole covariance is the measurement's.
    pub fn measured(position: Point2<f64>, cov: Matrix2<f64>) -> Self {
        Self { position, cov, reference_cov: Matrix2::zeros() }
    }

    /// The fix's whole covariance.
    pub fn total_cov(&self) -> Matrix2<f64> {
        self.cov + self.reference_cov
    }
}

impl ObservationModel<2> for PositionFix {
    const ANGLES: [bool; 2] = [false, false];
    fn measured(&self) -> Vector2<f64> {
        self.position.coords
    }
    fn expected(&self, x: &Vector3<f64>) -> Result<(Vector2<f64>, SMatrix<f64, 2, 3>), UpdateError> {
        Ok((x.xy(), SMatrix::<f64, 2, 3>::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0)))
    }
    fn sensor_noise(&self) -> Matrix2<f64> {
        self.cov
    }
    fn reference_noise(&self, _: &Vector3<f64>) -> Matrix2<f64> {
        self.reference_cov
    }
}

/// A full pose fix (the leader's triangulation from two landmarks, §III.C.2b).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseFix {
    pub pose: Pose2,
    pub cov: Matrix3<f64>,
}

impl ObservationModel<3> for PoseFix {
    const ANGLES: [bool; 3] = [false, false, true];
    fn measured(&self) -> Vector3<f64> {
        self.pose.to_vector()
    }
    fn expected(&self, x: &Vector3<f64>) -> Result<(Vector3<f64>, Matrix3<f64>), UpdateError> {
        Ok((*x, Matrix3::identity()))
    }
    fn sensor_noise(&self) -> Matrix3<f64> {
        self.cov
    }
}

/// Any observation a robot's EKF can fuse. Stored as-is in the state history so that it can be
/// re-linearized when a delayed observation forces a replay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Observation {
    Range(RangeToPoint),
    Bearing(BearingToPoint),
    RangeBearing(RangeBearingToPoint),
    ObservedBy(ObservedBy),
    Position(PositionFix),
    Pose(PoseFix),
}

impl Observation {
    /// The EKF update of `belief` with this observation, gated with `gates`.
    pub fn update(&self, belief: &Belief, gates: &Gates) -> Result<(Belief, UpdateReport), UpdateError> {
        self.fuse(&SplitBelief::dependent(*belief), gates, Correlation::Independent)
            .map(|(b, r)| (b.belief, r))
    }

    /// The update of a split belief, with the correlation treated as `correlation` says
    /// ([`super::intersection`]).
    pub fn fuse(
        &self,
        prior: &SplitBelief,
        gates: &Gates,
        correlation: Correlation,
    ) -> Result<(SplitBelief, UpdateReport), UpdateError> {
        match self {
            Observation::Range(o) => fuse(prior, o, gates, correlation),
            Observation::Bearing(o) => fuse(prior, o, gates, correlation),
            Observation::RangeBearing(o) => fuse(prior, o, gates, correlation),
            Observation::ObservedBy(o) => fuse(prior, o, gates, correlation),
            Observation::Position(o) => fuse(prior, o, gates, correlation),
            Observation::Pose(o) => fuse(prior, o, gates, correlation),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_kinds_keep_their_telemetry_names() {
        let names: Vec<&str> = ObservationKind::ALL.iter().map(|k| k.as_str()).collect();
        assert_eq!(names, ["landmark", "robot_seen", "seen_by_robot", "sonar_relay"]);
        for k in ObservationKind::ALL {
            assert_eq!(serde_json::to_string(&k).unwrap(), format!("\"{k}\""));
        }
    }

    #[test]
    fn a_robot_reading_corrects_the_less_certain_robot_and_agrees_both_ways() {
        let reader = Belief::new(Pose2::new(0.0, 0.0, 0.5), Matrix3::identity() * 1e-4);
        let read = Belief::new(Pose2::new(3.0, 4.0, -1.0), Matrix3::identity() * 1e-2);
        assert_eq!(ReadingTarget::less_certain(&reader, &read), ReadingTarget::Read);
        assert_eq!(ReadingTarget::less_certain(&read, &reader), ReadingTarget::Reader);
        // An exact reading (range 5, bearing atan2(4, 3) − 0.5) has zero innovation either way.
        let (r, b) = (5.0, 4f64.atan2(3.0) - 0.5);
        let cov = Matrix2::identity() * 1e-4;
        let gates = Gates::new(0.99).unwrap();
        for (target, belief) in [(ReadingTarget::Read, &read), (ReadingTarget::Reader, &reader)] {
            let (after, report) =
                robot_reading(&reader, &read, r, b, cov, target).update(belief, &gates).unwrap();
            assert!(report.nis < 1e-12, "{target:?}: NIS {}", report.nis);
            assert!((after.mean - belief.mean).norm() < 1e-9);
        }
    }
    use crate::model::belief::{is_symmetric_pd, is_symmetric_psd};
    use crate::model::intersection::innovation;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    fn numeric_h<const M: usize, O: ObservationModel<M>>(o: &O, x: &Vector3<f64>) -> SMatrix<f64, M, 3> {
        let eps = 1e-6;
        let mut jac = SMatrix::<f64, M, 3>::zeros();
        for j in 0..3 {
            let (mut xp, mut xm) = (*x, *x);
            xp[j] += eps;
            xm[j] -= eps;
            let d = innovation(&o.expected(&xp).unwrap().0, &o.expected(&xm).unwrap().0, &O::ANGLES);
            jac.set_column(j, &(d / (2.0 * eps)));
        }
        jac
    }

    fn state() -> impl Strategy<Value = Vector3<f64>> {
        (-10.0..10.0f64, -10.0..10.0f64, -3.1..3.1f64).prop_map(|(x, y, t)| Vector3::new(x, y, t))
    }

    fn far_point(x: &Vector3<f64>, dx: f64, dy: f64) -> Point2<f64> {
        // keep the point at least 0.5 m away so the Jacobian is well conditioned for differencing
        let p = Point2::new(x.x + dx, x.y + dy);
        if (p.coords - x.xy()).norm() < 0.5 {
            Point2::new(x.x + 1.0, x.y)
        } else {
            p
        }
    }

    proptest! {
        #[test]
        fn jacobians_match_finite_differences(x in state(), dx in -5.0..5.0f64, dy in -5.0..5.0f64, ot in -3.1..3.1f64) {
            let p = far_point(&x, dx, dy);
            let z = Matrix2::zeros();
            let range = RangeToPoint { point: p, point_cov: z, range_m: 0.0, range_var_m2: 1.0, estimated_var_m2: 0.0 };
            let bearing = BearingToPoint { point: p, point_cov: z, bearing_rad: 0.0, bearing_var_rad2: 1.0 };
            let rb = RangeBearingToPoint { point: p, point_cov: z, range_m: 0.0, bearing_rad: 0.0, cov: Matrix2::identity() };
            let by = ObservedBy { observer: Belief::new(Pose2::new(p.x, p.y, ot), Matrix3::identity()), range_m: 0.0, bearing_rad: 0.0, cov: Matrix2::identity() };
            prop_assert!((range.expected(&x).unwrap().1 - numeric_h(&range, &x)).abs().max() < 1e-6);
            prop_assert!((bearing.expected(&x).unwrap().1 - numeric_h(&bearing, &x)).abs().max() < 1e-6);
            prop_assert!((rb.expected(&x).unwrap().1 - numeric_h(&rb, &x)).abs().max() < 1e-6);
            prop_assert!((by.expected(&x).unwrap().1 - numeric_h(&by, &x)).abs().max() < 1e-6);
        }

        #[test]
        fn update_keeps_covariance_psd_and_shrinks_it(
            x in state(), dx in -5.0..5.0f64, dy in -5.0..5.0f64,
            p in prop::array::uniform3(1e-6..4.0f64), rr in 1e-6..1.0f64, rb in 1e-8..0.1f64,
        ) {
            let pt = far_point(&x, dx, dy);
            let belief = Belief { mean: x, cov: Matrix3::from_diagonal(&Vector3::from(p)) };
            let (r0, b0) = Pose2::from_vector(&x).range_bearing_to(&pt);
            let obs = Observation::RangeBearing(RangeBearingToPoint {
                point: pt, point_cov: Matrix2::zeros(), range_m: r0 + 0.01, bearing_rad: b0 - 0.01, cov: Matrix2::new(rr, 0.0, 0.0, rb),
            });
            let (post, _) = obs.update(&belief, &Gates::open()).unwrap();
            prop_assert!(is_symmetric_psd(&post.cov));
            prop_assert!(post.cov.trace() <= belief.cov.trace() * (1.0 + 1e-9));
        }
    }

    #[test]
    fn scalar_position_update_by_hand() {
        // P = diag(4, 4, 1), position fix with R = diag(4, 1) at (2, 5) from (0, 0):
        // K = P/(P+R): x gain 0.5 -> x = 1, var 2; y gain 0.8 -> y = 4, var 0.8.
        let belief = Belief::new(Pose2::identity(), Matrix3::from_diagonal(&Vector3::new(4.0, 4.0, 1.0)));
        let fix = Observation::Position(PositionFix {
            position: Point2::new(2.0, 5.0),
            cov: Matrix2::new(4.0, 0.0, 0.0, 1.0),
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        let (post, report) = fix.update(&belief, &Gates::open()).unwrap();
        assert_abs_diff_eq!(post.mean, Vector3::new(1.0, 4.0, 0.0), epsilon = 1e-12);
        assert_abs_diff_eq!(post.cov, Matrix3::from_diagonal(&Vector3::new(2.0, 0.8, 1.0)), epsilon = 1e-12);
        // NIS = 2²/8 + 5²/5 = 0.5 + 5
        assert_abs_diff_eq!(report.nis, 5.5, epsilon = 1e-12);
        assert_eq!(report.dof, 2);
    }

    #[test]
    fn bearing_innovation_wraps() {
        // The landmark is behind-left at 179°; measured at -179°: a 2° innovation, not 358°.
        let belief = Belief::new(Pose2::identity(), Matrix3::identity() * 0.01);
        let p = Point2::new((179f64).to_radians().cos(), (179f64).to_radians().sin());
        let obs = Observation::Bearing(BearingToPoint {
            point: p,
            point_cov: Matrix2::zeros(),
            bearing_rad: (-179f64).to_radians(),
            bearing_var_rad2: 1e-4,
        });
        let (_, report) = obs.update(&belief, &Gates::new(0.999).unwrap()).unwrap();
        // H = [Δy/r², −Δx/r², −1] with r = 1: HPHᵀ = 0.01·2, S = 0.0201, NIS = (2° in rad)²/S ≈ 0.0606
        // (an unwrapped 358° would give ≈ 1947).
        assert_abs_diff_eq!(report.nis, 2f64.to_radians().powi(2) / 0.0201, epsilon = 1e-9);
    }

    #[test]
    fn observer_uncertainty_inflates_noise() {
        let x = Vector3::new(3.0, 0.0, 0.0);
        let certain = ObservedBy {
            observer: Belief::new(Pose2::identity(), Matrix3::zeros()),
            range_m: 3.0,
            bearing_rad: 0.0,
            cov: Matrix2::identity() * 1e-4,
        };
        let mut unsure = certain;
        unsure.observer.cov = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.001));
        let r0 = certain.noise(&x);
        let r1 = unsure.noise(&x);
        assert_abs_diff_eq!(r0, Matrix2::identity() * 1e-4, epsilon = 1e-15);
        // range gains the x variance; bearing gains y/r² and the heading variance.
        assert_abs_diff_eq!(r1[(0, 0)], 1e-4 + 0.01, epsilon = 1e-12);
        assert_abs_diff_eq!(r1[(1, 1)], 1e-4 + 0.01 / 9.0 + 0.001, epsilon = 1e-12);
    }

    #[test]
    fn rejections_are_typed() {
        let belief = Belief::new(Pose2::identity(), Matrix3::identity() * 0.01);
        let gates = Gates::new(0.99).unwrap();
        let nan = Observation::Position(PositionFix {
            position: Point2::new(f64::NAN, 0.0),
            cov: Matrix2::identity(),
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        assert_eq!(nan.update(&belief, &gates).unwrap_err(), UpdateError::NotFinite);
        let on_top = Observation::Range(RangeToPoint {
            point: Point2::origin(),
            point_cov: Matrix2::zeros(),
            range_m: 1.0,
            range_var_m2: 0.01,
            estimated_var_m2: 0.0,
        });
        assert_eq!(on_top.update(&belief, &gates).unwrap_err(), UpdateError::Degenerate);
        let far = Observation::Position(PositionFix {
            position: Point2::new(5.0, 0.0),
            cov: Matrix2::identity() * 0.01,
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        assert!(matches!(far.update(&belief, &gates).unwrap_err(), UpdateError::Gated { .. }));
        // A noiseless fix of a certain belief: R and S both singular; R is the one to blame.
        let singular = Observation::Pose(PoseFix { pose: Pose2::identity(), cov: Matrix3::zeros() });
        let certain = Belief::new(Pose2::identity(), Matrix3::zeros());
        assert_eq!(singular.update(&certain, &gates).unwrap_err(), UpdateError::BadNoise);
        let negative = Observation::Range(RangeToPoint {
            point: Point2::new(1.0, 0.0),
            point_cov: Matrix2::zeros(),
            range_m: 1.0,
            range_var_m2: -1.0,
            estimated_var_m2: 0.0,
        });
        assert_eq!(negative.update(&belief, &gates).unwrap_err(), UpdateError::BadNoise);
    }

    /// A positive diagonal is not yet a covariance: a negative or zero eigenvalue claims a direction
    /// measured better than perfectly, and the update would shrink the covariance below zero there.
    #[test]
    fn noise_that_is_not_positive_definite_is_rejected() {
        // An uncertain belief: S = P + R is still positive definite for each R below.
        let belief = Belief::new(Pose2::identity(), Matrix3::identity() * 10.0);
        let fix = |cov: Matrix2<f64>| {
            Observation::Position(PositionFix {
                position: Point2::new(0.1, 0.1),
                cov,
                reference_cov: nalgebra::Matrix2::zeros(),
            })
            .update(&belief, &Gates::open())
        };
        // Eigenvalues 3 and −1; 2 and 0 (certain along x − y); not symmetric.
        for r in [
            Matrix2::new(1.0, 2.0, 2.0, 1.0),
            Matrix2::new(1.0, 1.0, 1.0, 1.0),
            Matrix2::new(1.0, 0.5, -0.5, 1.0),
        ] {
            assert_eq!(fix(r).unwrap_err(), UpdateError::BadNoise, "{r}");
        }
        // The same sizes, correlated but definite (eigenvalues 1.9 and 0.1): fused.
        assert!(is_symmetric_pd(&fix(Matrix2::new(1.0, 0.9, 0.9, 1.0)).unwrap().0.cov));
    }
}
