//! The laser–vision fusion of one detection (§II, §III.C.2, §IV): where to look for a target in the
//! laser scans, where it was at the frame's capture time, and the checks a range passes before it
//! becomes an observation of the leader (a landmark) or of a member.
//!
//! Frames: the robot frame of the leader at the capture time unless a name says otherwise
//! (`_in_world` for the landmark frame of the paper).

use std::collections::BTreeMap;

use nalgebra::{Matrix2, Point2, Vector2};
use serde::Serialize;

use super::belief::Belief;
use super::blockage::Disc;
use super::camera::range_from_angular_width;
use super::laser::{
    cartesian_to_polar, detection_deviation_rad, locate_target, median_range_sigma_m, nearer_beside,
    LaserScan, LaserSpec, Located,
};
use super::observation::BearingToPoint;
use super::pose::Pose2;
use super::stamped::fraction;

/// Why a detection (or a scan it needed) did not become an observation. `as_str()` is the counter
/// key of the mission report, and what the enum serializes as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionReject {
    /// The column touches the image's left or right border: its centre, and bearing, may be biased.
    CutByImageBorder,
    /// No laser return along the camera's bearing fits the target.
    NoLaserRange,
    /// The laser's range disagrees with the range the column's angular width implies.
    LaserVisionMismatch,
    /// The laser sees something nearer than the target at an edge of its column: in front of it
    /// (partly hiding it, its bearing biased towards the part in view) or just beside it.
    NearerAtAnEdge,
    /// A member was seen before the leader has an estimate to observe it from.
    LeaderNotFixed,
    /// The range lands on another member's body (§IV.C).
    OccludedByMember,
    /// Before a member has an estimate, the range fits another member's planned place better.
    FitsAnotherMember,
    /// The headings the two landmarks imply for the leader disagree too much for a fix.
    InconsistentLandmarkFix,
    /// The law of cosines found no fix in the landmark sightings (§III.C.2b).
    LandmarkFixFailed,
    /// A scan with a number of ranges other than the scanner's beams.
    MalformedScan,
    /// A scan not newer than the newest one kept.
    ScanOutOfOrder,
}

impl FusionReject {
    pub const ALL: [FusionReject; 11] = [
        FusionReject::CutByImageBorder,
        FusionReject::NoLaserRange,
        FusionReject::LaserVisionMismatch,
        FusionReject::NearerAtAnEdge,
        FusionReject::LeaderNotFixed,
        FusionReject::OccludedByMember,
        FusionReject::FitsAnotherMember,
        FusionReject::InconsistentLandmarkFix,
        FusionReject::LandmarkFixFailed,
        FusionReject::MalformedScan,
        FusionReject::ScanOutOfOrder,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            FusionReject::CutByImageBorder => "cut_by_image_border",
            FusionReject::NoLaserRange => "no_laser_range",
            FusionReject::LaserVisionMismatch => "laser_vision_mismatch",
            FusionReject::NearerAtAnEdge => "nearer_at_an_edge",
            FusionReject::LeaderNotFixed => "leader_not_fixed",
            FusionReject::OccludedByMember => "occluded_by_member",
            FusionReject::FitsAnotherMember => "fits_another_member",
            FusionReject::InconsistentLandmarkFix => "inconsistent_landmark_fix",
            FusionReject::LandmarkFixFailed => "landmark_fix_failed",
            FusionReject::MalformedScan => "malformed_scan",
            FusionReject::ScanOutOfOrder => "scan_out_of_order",
        }
    }
}

impl std::fmt::Display for FusionReject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Range noise added for the target's shape (the disc model of a body is approximate).
pub const SHAPE_SIGMA_M: f64 = 0.01;

/// The noise `R` of a range–bearing observation made by the fusion (eqs. 6–7): the laser's range
/// noise plus the shape's, and the camera's bearing noise.
pub fn measurement_cov(range_sigma_m: f64, bearing_sigma_rad: f64) -> Matrix2<f64> {
    let r = range_sigma_m.powi(2) + SHAPE_SIGMA_M.powi(2);
    Matrix2::new(r, 0.0, 0.0, bearing_sigma_rad.powi(2))
}

/// The noise of one laser–vision reading: its range the median of `beams_used` beams of σ
/// `beam_sigma_m` each; its bearing as sure as its frame showed it (`detection_sigma_rad`) and what
/// no frame shows (`other_sigma_rad`: the calibration and the pan reading), independent.
pub fn reading_cov(
    beam_sigma_m: f64,
    beams_used: usize,
    detection_sigma_rad: f64,
    other_sigma_rad: f64,
) -> Matrix2<f64> {
    measurement_cov(
        median_range_sigma_m(beam_sigma_m, beams_used),
        detection_sigma_rad.hypot(other_sigma_rad),
    )
}

/// The range a column's angular width implies, and how far from it a true range can be (an
/// anti-aliased, noisy edge is a fraction of a pixel off: several per cent of a far column's width).
pub fn vision_range(column_radius_m: f64, angular_width_rad: f64) -> Option<(f64, f64)> {
    range_from_angular_width(column_radius_m, angular_width_rad).map(|d| (d, 0.35 * d + 0.15))
}

/// Whether the laser's range agrees with the range the column's angular width implies: a laser
/// return off another object — a member standing in front of a landmark, say — does not.
pub fn consistent_with_vision(laser_range_m: f64, column_radius_m: f64, angular_width_rad: f64) -> bool {
    vision_range(column_radius_m, angular_width_rad).is_some_and(|(d, tol)| (laser_range_m - d).abs() <= tol)
}

/// Where to look in the scan: the estimate's prediction (position, tolerance), or else along the
/// camera ray from `camera` at `bearing_rad`, at the vision range (range, tolerance).
pub fn prior(
    predicted: Option<(Point2<f64>, f64)>,
    camera: &Point2<f64>,
    bearing_rad: f64,
    vision: Option<(f64, f64)>,
) -> Option<(Point2<f64>, f64)> {
    predicted.or_else(|| {
        vision.map(|(d, tol)| (camera + Vector2::new(bearing_rad.cos(), bearing_rad.sin()) * d, tol))
    })
}

/// Where the leader's estimate puts a landmark (robot frame), and how far from there it may be: its
/// size plus three σ of the leader's position and of its heading carried out to the landmark.
pub fn landmark_prediction(
    leader: &Belief,
    landmark_in_world: &Point2<f64>,
    radius_m: f64,
) -> (Point2<f64>, f64) {
    let sigma = leader.position_cov().trace().sqrt()
        + leader.cov[(2, 2)].sqrt() * (landmark_in_world - leader.pose().position()).norm();
    (leader.pose().inverse().transform_point(landmark_in_world), 2.0 * radius_m + 3.0 * sigma)
}

/// A landmark's bearing from the robot's centre (robot frame), from the camera's bearing
/// `camera_bearing_rad` to it seen from the camera at `camera` (robot frame), with the landmark
/// taken at the range the leader's belief predicts from the camera (`predicted`, robot frame).
/// The camera's offset from the centre makes the two bearings differ by up to offset / range
/// (0.7° for 0.1 m at 8 m); the predicted range resolves that to offset·δr / r² (1e-5 rad for a
/// range off by 5 cm at 8 m). For a landmark the laser does not range (too far, or the beam
/// misses it), so that its bearing alone still holds the leader's heading.
pub fn centre_bearing(camera: &Point2<f64>, camera_bearing_rad: f64, predicted: &Point2<f64>) -> f64 {
    let r = (predicted - camera).norm();
    let p = camera + Vector2::new(camera_bearing_rad.cos(), camera_bearing_rad.sin()) * r;
    p.y.atan2(p.x)
}

/// The bearing-only observation of landmark `point` (world frame) seen by the camera at `camera`
/// (robot frame) along `camera_bearing_rad`, for a leader believed at `leader` ([`centre_bearing`]).
pub fn landmark_bearing(
    leader: &Belief,
    camera: &Point2<f64>,
    camera_bearing_rad: f64,
    point: &Point2<f64>,
    bearing_sigma_rad: f64,
) -> BearingToPoint {
    let predicted = leader.pose().inverse().transform_point(point);
    BearingToPoint {
        point: *point,
        point_cov: Matrix2::zeros(),
        bearing_rad: centre_bearing(camera, camera_bearing_rad, &predicted),
        bearing_var_rad2: bearing_sigma_rad.powi(2),
    }
}

/// How far a member may be from its last estimate beyond its size and the estimates' σ: the
/// estimate the fusion holds is the member's latest report, not its position at the frame's time.
pub const MEMBER_MARGIN_M: f64 = 0.2;

/// Where the estimates put a member (robot frame of the leader), and how far from there it may be:
/// its size, [`MEMBER_MARGIN_M`], and three σ of both robots' positions.
pub fn member_prediction(leader: &Belief, member: &Belief, body_radius_m: f64) -> (Point2<f64>, f64) {
    let sigma = (member.position_cov().trace() + leader.position_cov().trace()).sqrt();
    (
        leader.pose().inverse().transform_point(&member.pose().position()),
        2.0 * body_radius_m + MEMBER_MARGIN_M + 3.0 * sigma,
    )
}

/// What is known of a detected target before the laser is read: where the estimates put it, the
/// radius of the column the camera sees, and that of the body the laser sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPrior {
    /// Position (robot frame at the capture) and tolerance (m), when an estimate exists.
    pub predicted: Option<(Point2<f64>, f64)>,
    pub column_radius_m: f64,
    pub body_radius_m: f64,
}

/// A target located by laser and vision: its position, range and bearing from the robot's origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ranged {
    pub position: Point2<f64>,
    pub range_m: f64,
    pub bearing_rad: f64,
    /// Laser beams whose median gave the range.
    pub beams_used: usize,
}

impl TargetPrior {
    /// Where to look in the scan for a column seen from `camera` at `bearing_rad`, `angular_width_rad`
    /// wide ([`prior`] with the [`vision_range`]).
    pub fn where_to_look(
        &self,
        camera: &Point2<f64>,
        bearing_rad: f64,
        angular_width_rad: f64,
    ) -> Option<(Point2<f64>, f64)> {
        prior(self.predicted, camera, bearing_rad, vision_range(self.column_radius_m, angular_width_rad))
    }

    /// The located position as a range and bearing (eq. 1), if the range agrees with the column's
    /// angular width.
    pub fn check(&self, located: Located, angular_width_rad: f64) -> Result<Ranged, FusionReject> {
        let position = located.position;
        let (range_m, bearing_rad) = cartesian_to_polar(&position);
        if !consistent_with_vision(range_m, self.column_radius_m, angular_width_rad) {
            return Err(FusionReject::LaserVisionMismatch);
        }
        Ok(Ranged { position, range_m, bearing_rad, beams_used: located.beams_used })
    }
}

/// A body of the group the fusion knows of: a robot at its estimate (robot frame at the capture),
/// and how high its top is above the camera (negative: below).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownBody {
    pub disc: Disc,
    pub top_above_camera_m: f64,
}

impl KnownBody {
    /// Whether, seen from `camera`, it can hide any of a column's measured band whose bottom is
    /// `band_bottom_above_camera_m` up at `range_m` from the camera: whether the line of sight to
    /// the band's bottom passes below its top anywhere over its depth (the line is straight: its
    /// lowest there is over the body's near or far side).
    pub fn can_hide(&self, camera: &Point2<f64>, range_m: f64, band_bottom_above_camera_m: f64) -> bool {
        let far = ((self.disc.centre - camera).norm() + self.disc.radius_m).min(range_m);
        let near = ((self.disc.centre - camera).norm() - self.disc.radius_m).max(0.0);
        let sight_at = |d: f64| band_bottom_above_camera_m * d / range_m.max(1e-9);
        sight_at(far).min(sight_at(near)) < self.top_above_camera_m
    }
}

/// What the fusion knows of what may stand between the camera and a column: the group's bodies,
/// and where the camera measures the column (its band's bottom above the camera; `None` when the
/// column's heights are not known: then nothing nearer is explained away).
#[derive(Debug, Clone, Copy, Default)]
pub struct InFront<'a> {
    pub known: &'a [KnownBody],
    pub band_bottom_above_camera_m: Option<f64>,
}

/// The leader's laser and camera as mounted on it (robot frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rig {
    pub laser: LaserSpec,
    pub laser_mount: Pose2,
    pub camera_mount: Pose2,
}

/// A scan taken near a frame's capture time, with the leader's pose (world) when it was taken, if
/// the leader's estimate knows it.
#[derive(Debug, Clone, Copy)]
pub struct ScanAt<'a> {
    pub stamp_ns: i64,
    pub scan: &'a LaserScan,
    pub leader_pose: Option<Pose2>,
}

/// The robot's motion from the capture to a scan: the robot frame at the capture expressed in the
/// frame at the scan (`scan_from_capture`); identity when either pose is unknown.
pub fn scan_from_capture(at_capture: Option<Pose2>, at_scan: Option<Pose2>) -> Pose2 {
    match (at_capture, at_scan) {
        (Some(c), Some(s)) => s.inverse().compose(&c),
        _ => Pose2::identity(),
    }
}

impl Rig {
    /// The target's position (robot frame) at the capture time `capture_ns` of a frame that saw it
    /// at `camera_bearing_rad`, from the scans around that time (§II).
    ///
    /// The scans were taken a little before and after the frame, while the robot moved: each scan
    /// is read in its own robot frame, with the camera ray and the expected position carried into
    /// that frame by the robot's motion between the two times ([`scan_from_capture`]), and the
    /// results are carried back to the capture time and interpolated. `None` when no scan has it.
    pub fn locate_at_capture(
        &self,
        capture_ns: i64,
        leader_at_capture: Option<Pose2>,
        scans: &[ScanAt<'_>],
        camera_bearing_rad: f64,
        width_m: f64,
        expected: Option<(Point2<f64>, f64)>,
    ) -> Option<Located> {
        let each = self.located_in_each(leader_at_capture, scans, camera_bearing_rad, width_m, expected);
        Self::at_capture(capture_ns, leader_at_capture, scans, &each)
    }

    /// The target as each scan located it (index of the scan, position in that scan's robot frame).
    fn located_in_each(
        &self,
        leader_at_capture: Option<Pose2>,
        scans: &[ScanAt<'_>],
        camera_bearing_rad: f64,
        width_m: f64,
        expected: Option<(Point2<f64>, f64)>,
    ) -> Vec<(usize, Located)> {
        let camera = self.camera_mount.position();
        let mut located = Vec::with_capacity(scans.len());
        for (i, scan) in scans.iter().enumerate() {
            let scan_from_capture = scan_from_capture(leader_at_capture, scan.leader_pose);
            let cam = scan_from_capture.transform_point(&camera);
            let b = scan_from_capture.heading_rad + camera_bearing_rad;
            let exp = expected.map(|(p, t)| (scan_from_capture.transform_point(&p), t));
            if let Ok(l) = locate_target(&self.laser, scan.scan, &self.laser_mount, &cam, b, width_m, exp) {
                located.push((i, l));
            }
        }
        located
    }

    /// The scans' locations carried back to the capture's frame and interpolated at its time.
    fn at_capture(
        capture_ns: i64,
        leader_at_capture: Option<Pose2>,
        scans: &[ScanAt<'_>],
        each: &[(usize, Located)],
    ) -> Option<Located> {
        let located: Vec<(i64, Located)> = each
            .iter()
            .map(|&(i, l)| {
                let capture_from_scan = scan_from_capture(leader_at_capture, scans[i].leader_pose).inverse();
                (scans[i].stamp_ns, Located { position: capture_from_scan.transform_point(&l.position), ..l })
            })
            .collect();
        // Two scans interpolated: as sure as the one read from fewer beams (claimed no surer).
        match located.as_slice() {
            [] => None,
            [(_, l)] => Some(*l),
            [(ta, a), (tb, b), ..] => Some(Located {
                position: a.position + (b.position - a.position) * fraction(capture_ns, *ta, *tb),
                beams_used: a.beams_used.min(b.beams_used),
            }),
        }
    }

    /// The path every detection takes, landmark or member (§II): where to look ([`TargetPrior`]),
    /// the laser's range along the camera's bearing at the capture time, its agreement with the
    /// column's angular width, and nothing in front of the column at its edges.
    #[allow(clippy::too_many_arguments)]
    pub fn range(
        &self,
        capture_ns: i64,
        leader_at_capture: Option<Pose2>,
        scans: &[ScanAt<'_>],
        camera_bearing_rad: f64,
        angular_width_rad: f64,
        prior: &TargetPrior,
        in_front: InFront<'_>,
    ) -> Result<Ranged, FusionReject> {
        let camera = self.camera_mount.position();
        let expected = prior.where_to_look(&camera, camera_bearing_rad, angular_width_rad);
        let width_m = 2.0 * prior.body_radius_m;
        let each = self.located_in_each(leader_at_capture, scans, camera_bearing_rad, width_m, expected);
        let located = Self::at_capture(capture_ns, leader_at_capture, scans, &each)
            .ok_or(FusionReject::NoLaserRange)?;
        let ranged = prior.check(located, angular_width_rad)?;
        let half = 0.5 * angular_width_rad;
        let range_from_camera = (ranged.position - camera).norm();
        // A return on a body of the group that cannot reach the measured band is that body.
        let harmless: Vec<KnownBody> = match in_front.band_bottom_above_camera_m {
            Some(z) => in_front
                .known
                .iter()
                .filter(|b| !b.can_hide(&camera, range_from_camera, z))
                .copied()
                .collect(),
            None => Vec::new(),
        };
        // Each scan against the target where that scan saw it (it may have moved between them),
        // its edges as the camera would have seen them from there.
        let blocked = each.iter().any(|&(i, target)| {
            let scan = &scans[i];
            let scan_from_capture = scan_from_capture(leader_at_capture, scan.leader_pose);
            let cam = scan_from_capture.transform_point(&camera);
            let to_target = target.position - cam;
            let b = to_target.y.atan2(to_target.x);
            let capture_from_scan = scan_from_capture.inverse();
            let explained = |p: &Point2<f64>| {
                let p = capture_from_scan.transform_point(p);
                harmless.iter().any(|k| (k.disc.centre - p).norm() < k.disc.radius_m + BODY_MARGIN_M)
            };
            nearer_beside(
                &self.laser,
                scan.scan,
                &self.laser_mount,
                &cam,
                [b + half, b - half],
                &target.position,
                prior.body_radius_m,
                half,
                &explained,
            )
        });
        if blocked {
            return Err(FusionReject::NearerAtAnEdge);
        }
        Ok(ranged)
    }
}

/// A laser return this close to a body's edge (beyond its radius) is on the body: the return is
/// off its surface, and the body's estimate is a few centimetres off.
pub const BODY_MARGIN_M: f64 = 0.1;

/// Whether a range that located a member at `p_in_world` landed on one of the `bodies` (the other
/// members') instead (§IV.C: the camera still sees the column above a nearer body, the laser does
/// not see behind it).
pub fn lands_on_a_body(p_in_world: &Point2<f64>, bodies: impl IntoIterator<Item = Disc>) -> bool {
    bodies.into_iter().any(|b| (b.centre - p_in_world).norm() < b.radius_m + BODY_MARGIN_M)
}

/// Whether `p_in_world` is nearer member `id`'s planned place than any other member's (a tie is
/// not); true when `id` has no planned place. Before a member has an estimate, a range that fits
/// another's place better is that other member, seen in its stead.
pub fn fits_plan(planned: &BTreeMap<String, Point2<f64>>, id: &str, p_in_world: &Point2<f64>) -> bool {
    let Some(own) = planned.get(id) else { return true };
    let d_own = (own - p_in_world).norm();
    planned.iter().all(|(other, q)| other == id || (q - p_in_world).norm() > d_own)
}

/// §IV.A: the worst-case bearing deviation `atan(v·t/D)` of a target moving at up to
/// `max_speed_mps`, seen at `range_m` by a detection that took `detection_s`, and whether it
/// exceeds the target's angular half-width `atan(ρ/D)` (the paper's condition for the laser to
/// still hit it).
pub fn detection_deviation(max_speed_mps: f64, detection_s: f64, range_m: f64, radius_m: f64) -> (f64, bool) {
    let deviation = detection_deviation_rad(max_speed_mps, detection_s, range_m);
    (deviation, deviation > (radius_m / range_m).atan())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::laser::disc_scan;
    use approx::assert_abs_diff_eq;
    use nalgebra::Matrix3;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_3};

    #[test]
    fn reasons_keep_their_report_names() {
        let names: Vec<&str> = FusionReject::ALL.iter().map(|r| r.as_str()).collect();
        assert_eq!(
            names,
            [
                "cut_by_image_border",
                "no_laser_range",
                "laser_vision_mismatch",
                "nearer_at_an_edge",
                "leader_not_fixed",
                "occluded_by_member",
                "fits_another_member",
                "inconsistent_landmark_fix",
                "landmark_fix_failed",
                "malformed_scan",
                "scan_out_of_order",
            ]
        );
        for r in FusionReject::ALL {
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{r}\""));
        }
    }

    #[test]
    fn measurement_noise_by_hand() {
        // (2 cm)² + (1 cm)² in range, (0.01 rad)² in bearing.
        let r = measurement_cov(0.02, 0.01);
        assert_abs_diff_eq!(r, Matrix2::new(0.0005, 0.0, 0.0, 0.0001), epsilon = 1e-15);
    }

    #[test]
    fn vision_range_by_hand() {
        // A 0.5 m-radius column spanning 60° is 0.5 / sin 30° = 1 m away, give or take 0.35 + 0.15.
        let (d, tol) = vision_range(0.5, FRAC_PI_3).unwrap();
        assert_abs_diff_eq!(d, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(tol, 0.5, epsilon = 1e-12);
        // A 0.1 m-radius column spanning 2·asin(0.1/4) is 4 m away, ± 1.55 m.
        let (d, tol) = vision_range(0.1, 2.0 * (0.1f64 / 4.0).asin()).unwrap();
        assert_abs_diff_eq!(d, 4.0, epsilon = 1e-12);
        assert_abs_diff_eq!(tol, 1.55, epsilon = 1e-12);
        assert_eq!(vision_range(0.1, 0.0), None);
        assert_eq!(vision_range(0.1, std::f64::consts::PI), None);
    }

    #[test]
    fn laser_vision_consistency() {
        // 1 m ± 0.5 m.
        assert!(consistent_with_vision(1.45, 0.5, FRAC_PI_3));
        assert!(consistent_with_vision(0.55, 0.5, FRAC_PI_3));
        assert!(!consistent_with_vision(1.55, 0.5, FRAC_PI_3));
        assert!(!consistent_with_vision(0.45, 0.5, FRAC_PI_3));
        // 4 m ± 1.55 m; the laser hit a robot 1.1 m away in front of it.
        let alpha = 2.0 * (0.1f64 / 4.0).asin();
        assert!(consistent_with_vision(4.6, 0.1, alpha));
        assert!(!consistent_with_vision(1.1, 0.1, alpha));
        // No width, no range to agree with.
        assert!(!consistent_with_vision(4.0, 0.1, 0.0));
    }

    #[test]
    fn prior_prefers_the_estimate_then_the_camera_ray() {
        let camera = Point2::new(0.1, 0.05);
        let predicted = Some((Point2::new(3.0, 1.0), 0.4));
        assert_eq!(prior(predicted, &camera, FRAC_PI_2, Some((2.0, 0.85))), predicted);
        // Straight left of the camera, 2 m out.
        let (p, tol) = prior(None, &camera, FRAC_PI_2, Some((2.0, 0.85))).unwrap();
        assert_abs_diff_eq!(p, Point2::new(0.1, 2.05), epsilon = 1e-12);
        assert_eq!(tol, 0.85);
        assert_eq!(prior(None, &camera, FRAC_PI_2, None), None);
        // Through a target: 60° wide, 0.5 m radius → 1 m ahead along the ray.
        let t = TargetPrior { predicted: None, column_radius_m: 0.5, body_radius_m: 0.3 };
        let (p, tol) = t.where_to_look(&camera, 0.0, FRAC_PI_3).unwrap();
        assert_abs_diff_eq!(p, Point2::new(1.1, 0.05), epsilon = 1e-12);
        assert_abs_diff_eq!(tol, 0.5, epsilon = 1e-12);
    }

    #[test]
    fn check_turns_a_position_into_range_and_bearing() {
        let t = TargetPrior { predicted: None, column_radius_m: 0.5, body_radius_m: 0.3 };
        // (0.6, 0.8): 1 m at atan2(0.8, 0.6), as the column's width says.
        let at = |x, y| Located { position: Point2::new(x, y), beams_used: 5 };
        let r = t.check(at(0.6, 0.8), FRAC_PI_3).unwrap();
        assert_abs_diff_eq!(r.range_m, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(r.bearing_rad, 0.8f64.atan2(0.6), epsilon = 1e-12);
        assert_eq!(r.beams_used, 5);
        assert_eq!(t.check(at(1.8, 2.4), FRAC_PI_3), Err(FusionReject::LaserVisionMismatch));
    }

    /// A leader at (1, 0) facing +y, σ_x² + σ_y² = 0.04 m², σ_θ = 0.02 rad.
    fn leader() -> Belief {
        Belief::new(
            Pose2::new(1.0, 0.0, FRAC_PI_2),
            Matrix3::from_diagonal(&nalgebra::Vector3::new(0.01, 0.03, 0.0004)),
        )
    }

    #[test]
    fn centre_bearing_by_hand() {
        // A camera 0.1 m ahead of the centre sees a landmark at (3, 4) (robot frame) along
        // atan2(4, 2.9); from the centre it lies along atan2(4, 3).
        let camera = Point2::new(0.1, 0.0);
        let b = centre_bearing(&camera, 4f64.atan2(2.9), &Point2::new(3.0, 4.0));
        assert_abs_diff_eq!(b, 4f64.atan2(3.0), epsilon = 1e-12);
        // Predicted 5 cm too far along the same line of sight: off by offset·sin·δr/r² only.
        let far = Point2::new(3.0, 4.0) + (Point2::new(3.0, 4.0) - camera).normalize() * 0.05;
        let b_far = centre_bearing(&camera, 4f64.atan2(2.9), &far);
        assert!((b_far - b).abs() < 2e-4, "{}", b_far - b);
        // The bearing seen from the camera is 0.0155 rad off the centre's: what it would cost.
        assert!((4f64.atan2(2.9) - b).abs() > 0.015);
    }

    #[test]
    fn landmark_prediction_by_hand() {
        // The landmark 5 m straight ahead; σ = 0.2 + 0.02·5 = 0.3, tolerance 2·0.1 + 3·0.3.
        let (p, tol) = landmark_prediction(&leader(), &Point2::new(1.0, 5.0), 0.1);
        assert_abs_diff_eq!(p, Point2::new(5.0, 0.0), epsilon = 1e-12);
        assert_abs_diff_eq!(tol, 1.1, epsilon = 1e-12);
    }

    #[test]
    fn member_prediction_by_hand() {
        // The member 3 m ahead, 1 m to the right; σ = √(0.05 + 0.04), tolerance 2·0.2 + 0.2 + 3·0.3.
        let member = Belief::new(
            Pose2::new(2.0, 3.0, 0.0),
            Matrix3::from_diagonal(&nalgebra::Vector3::new(0.02, 0.03, 0.1)),
        );
        let (p, tol) = member_prediction(&leader(), &member, 0.2);
        assert_abs_diff_eq!(p, Point2::new(3.0, -1.0), epsilon = 1e-12);
        assert_abs_diff_eq!(tol, 1.5, epsilon = 1e-12);
    }

    #[test]
    fn motion_from_capture_to_scan() {
        // The robot stood 1 m further along x at the capture: the capture's origin is at (1, 0) in
        // the scan's frame.
        let m = scan_from_capture(Some(Pose2::new(1.0, 0.0, 0.0)), Some(Pose2::identity()));
        assert_abs_diff_eq!(m.position(), Point2::new(1.0, 0.0), epsilon = 1e-12);
        // It turned right by 90° since: what was ahead at the capture is on its left.
        let m = scan_from_capture(Some(Pose2::new(2.0, 1.0, FRAC_PI_2)), Some(Pose2::new(2.0, 1.0, 0.0)));
        assert_abs_diff_eq!(
            m.transform_point(&Point2::new(1.0, 0.0)),
            Point2::new(0.0, 1.0),
            epsilon = 1e-12
        );
        assert_eq!(scan_from_capture(None, Some(Pose2::new(2.0, 1.0, 0.0))), Pose2::identity());
        assert_eq!(scan_from_capture(Some(Pose2::new(2.0, 1.0, 0.0)), None), Pose2::identity());
    }

    fn rig() -> Rig {
        Rig {
            laser: LaserSpec::leuze_rod4(),
            laser_mount: Pose2::new(0.2, 0.0, 0.0),
            camera_mount: Pose2::new(0.1, 0.05, 0.0),
        }
    }

    /// A scan of a disc of radius 0.18 at `p` (robot frame), seen by the rig's laser.
    fn scan_of(rig: &Rig, p: Point2<f64>) -> LaserScan {
        let (d, b) = cartesian_to_polar(&rig.laser_mount.inverse().transform_point(&p));
        disc_scan(&rig.laser, d, b, 0.18, 20.0)
    }

    fn camera_bearing(rig: &Rig, p: Point2<f64>) -> f64 {
        let c = rig.camera_mount.position();
        (p.y - c.y).atan2(p.x - c.x)
    }

    #[test]
    fn a_scan_taken_after_the_robot_moved_is_read_in_its_own_frame() {
        let rig = rig();
        // At the capture the robot is at the origin, the target at (3, 1); by the scan the robot
        // had driven 0.3 m and turned 0.1 rad, so the scan sees the target elsewhere.
        let target = Point2::new(3.0, 1.0);
        let at_scan = Pose2::new(0.3, 0.02, 0.1);
        let scan = scan_of(&rig, at_scan.inverse().transform_point(&target));
        let bearing = camera_bearing(&rig, target);
        let scans = [ScanAt { stamp_ns: 40, scan: &scan, leader_pose: Some(at_scan) }];
        let p =
            rig.locate_at_capture(0, Some(Pose2::identity()), &scans, bearing, 0.36, None).unwrap().position;
        assert!((p - target).norm() < 0.01, "{p}");
        // Without the poses the scan is taken as if from the capture's frame: the target is missed
        // or misplaced.
        let scans = [ScanAt { leader_pose: None, ..scans[0] }];
        let p = rig.locate_at_capture(0, Some(Pose2::identity()), &scans, bearing, 0.36, None);
        assert!(p.is_none_or(|l| (l.position - target).norm() > 0.1), "{p:?}");
    }

    #[test]
    fn a_detection_is_ranged_only_when_its_width_agrees_and_nothing_is_in_front_at_its_edges() {
        let rig = rig();
        // A member's body (0.18 m, what the laser sees) at (3, 1), its column 0.04 m.
        let target = Point2::new(3.0, 1.0);
        let scan = scan_of(&rig, target);
        let bearing = camera_bearing(&rig, target);
        let range = (target - rig.camera_mount.position()).norm();
        let width = 2.0 * (0.04 / range).asin();
        let prior = TargetPrior { predicted: None, column_radius_m: 0.04, body_radius_m: 0.18 };
        let ranged = |scan: &LaserScan, width: f64| {
            let scans = [ScanAt { stamp_ns: 0, scan, leader_pose: None }];
            rig.range(0, None, &scans, bearing, width, &prior, InFront::default())
        };
        let r = ranged(&scan, width).unwrap();
        assert!((r.position - target).norm() < 0.01, "{:?}", r.position);
        // A column twice as wide says 1.5 m: looked for at 1.5 ± 0.7 m, the laser has nothing there.
        assert_eq!(ranged(&scan, 2.0 * width), Err(FusionReject::NoLaserRange));
        // A body 1.5 m away standing just past the column's left edge, in front of the target.
        let mut hidden = scan.clone();
        let left = rig.laser_mount.inverse().transform_point(
            &(rig.camera_mount.position()
                + Vector2::new((bearing + 0.5 * width).cos(), (bearing + 0.5 * width).sin()) * range),
        );
        let left_bearing = left.y.atan2(left.x);
        for (i, r) in hidden.ranges_m.iter_mut().enumerate() {
            let a = rig.laser.beam_angle_rad(i);
            if a > left_bearing + 0.5 * rig.laser.step_rad && a < left_bearing + 0.05 {
                *r = Some(1.5);
            }
        }
        assert_eq!(ranged(&hidden, width), Err(FusionReject::NearerAtAnEdge));
        // Known for a robot of the group too low to hide the column where the camera measures it.
        let body = |top| KnownBody {
            disc: Disc {
                centre: rig
                    .laser_mount
                    .transform_point(&Point2::new(1.5 * left_bearing.cos(), 1.5 * left_bearing.sin())),
                radius_m: 0.05,
            },
            top_above_camera_m: top,
        };
        let scans = [ScanAt { stamp_ns: 0, scan: &hidden, leader_pose: None }];
        let with = |known: &[KnownBody]| {
            let in_front = InFront { known, band_bottom_above_camera_m: Some(-0.5) };
            rig.range(0, None, &scans, bearing, width, &prior, in_front)
        };
        assert!(with(&[body(-0.55)]).is_ok());
        assert_eq!(with(&[body(0.5)]), Err(FusionReject::NearerAtAnEdge));
        // No return where the camera looks: no range.
        let empty = LaserScan { ranges_m: vec![None; rig.laser.beams] };
        assert_eq!(ranged(&empty, width), Err(FusionReject::NoLaserRange));
    }

    #[test]
    fn a_body_hides_a_column_only_where_it_rises_above_the_line_of_sight_to_it() {
        // The camera 0.8 m up; a member's body 0.25 m tall (top 0.55 m below the camera), 0.18 m
        // in radius; a landmark's band from 0.3 m up (0.5 m below the camera) at 3 m.
        let camera = Point2::origin();
        let at = |x: f64, top| KnownBody {
            disc: Disc { centre: Point2::new(x, 0.0), radius_m: 0.18 },
            top_above_camera_m: top,
        };
        // At 1.5 m the sight line passes 0.5·1.68/3 = 0.28 m below the camera over its far side.
        assert!(!at(1.5, -0.55).can_hide(&camera, 3.0, -0.5));
        assert!(at(1.5, -0.2).can_hide(&camera, 3.0, -0.5));
        // Right before the column the line is as low as the band's bottom: 0.5 m below.
        assert!(!at(2.9, -0.55).can_hide(&camera, 3.0, -0.5));
        assert!(at(2.9, -0.45).can_hide(&camera, 3.0, -0.5));
        // A band above the camera: the line is lowest at the body's near side.
        assert!(at(1.5, 0.3).can_hide(&camera, 3.0, 0.5));
        assert!(!at(1.5, 0.1).can_hide(&camera, 3.0, 0.5));
    }

    #[test]
    fn the_scans_before_and_after_are_interpolated_at_the_capture() {
        let rig = rig();
        // A member crossing left at 1 m/s; scans at 0 and 100 ms, the frame at 25 ms.
        let (at_0, at_100) = (Point2::new(3.0, 1.0), Point2::new(3.0, 1.1));
        let (s0, s1) = (scan_of(&rig, at_0), scan_of(&rig, at_100));
        let at_capture = Point2::new(3.0, 1.025);
        let bearing = camera_bearing(&rig, at_capture);
        let still = Some(Pose2::identity());
        let scans = [
            ScanAt { stamp_ns: 0, scan: &s0, leader_pose: still },
            ScanAt { stamp_ns: 100_000_000, scan: &s1, leader_pose: still },
        ];
        let located =
            |scans: &[ScanAt<'_>]| rig.locate_at_capture(25_000_000, still, scans, bearing, 0.36, None);
        let p = located(&scans).unwrap().position;
        assert!((p - at_capture).norm() < 0.01, "{p}");
        // Each alone puts it on the camera ray at that scan's range.
        let only_first = located(&scans[..1]).unwrap().position;
        let only_second = located(&scans[1..]).unwrap();
        assert_abs_diff_eq!(p, only_first + (only_second.position - only_first) * 0.25, epsilon = 1e-12);
        // A scan that does not see it does not count; none at all, no position.
        let empty = LaserScan { ranges_m: vec![None; rig.laser.beams] };
        let scans = [ScanAt { stamp_ns: 0, scan: &empty, leader_pose: still }, scans[1]];
        assert_eq!(rig.locate_at_capture(25_000_000, still, &scans, bearing, 0.36, None), Some(only_second));
        assert_eq!(rig.locate_at_capture(25_000_000, still, &[], bearing, 0.36, None), None);
    }

    #[test]
    fn a_range_on_another_body_is_occluded() {
        let bodies = [
            Disc { centre: Point2::new(2.0, 0.0), radius_m: 0.2 },
            Disc { centre: Point2::new(0.0, 3.0), radius_m: 0.25 },
        ];
        // 0.25 m from the first's centre: within 0.2 + 0.1.
        assert!(lands_on_a_body(&Point2::new(2.25, 0.0), bodies));
        assert!(!lands_on_a_body(&Point2::new(2.35, 0.0), bodies));
        assert!(lands_on_a_body(&Point2::new(0.0, 3.3), bodies));
        assert!(!lands_on_a_body(&Point2::new(1.0, 1.0), bodies));
        assert!(!lands_on_a_body(&Point2::new(2.0, 0.0), []));
    }

    #[test]
    fn plan_fit_by_hand() {
        let planned: BTreeMap<String, Point2<f64>> =
            [("a".to_owned(), Point2::new(0.0, 0.0)), ("b".to_owned(), Point2::new(2.0, 0.0))].into();
        // 0.9 m from a's place, 1.1 m from b's.
        assert!(fits_plan(&planned, "a", &Point2::new(0.9, 0.0)));
        assert!(!fits_plan(&planned, "b", &Point2::new(0.9, 0.0)));
        // Halfway: neither.
        assert!(!fits_plan(&planned, "a", &Point2::new(1.0, 0.0)));
        assert!(!fits_plan(&planned, "b", &Point2::new(1.0, 0.0)));
        // A member without a planned place fits anywhere.
        assert!(fits_plan(&planned, "c", &Point2::new(0.0, 0.0)));
    }

    #[test]
    fn deviation_against_half_width() {
        // §IV.A: 600 mm/s for 40 ms at 3 m is atan(0.008), well inside a 0.18 m body's atan(0.06).
        let (dev, exceeds) = detection_deviation(0.6, 0.04, 3.0, 0.18);
        assert_abs_diff_eq!(dev, 0.008f64.atan(), epsilon = 1e-15);
        assert!(!exceeds);
        // A 250 ms first stage at 1 m: atan(0.15) > atan(0.1) for a 0.1 m column.
        let (dev, exceeds) = detection_deviation(0.6, 0.25, 1.0, 0.1);
        assert_abs_diff_eq!(dev, 0.15f64.atan(), epsilon = 1e-15);
        assert!(exceeds);
        // 310 ms at 0.5 m: atan(0.372) is past a 0.18 m body's atan(0.36) (though not past 0.36).
        let (dev, exceeds) = detection_deviation(0.6, 0.31, 0.5, 0.18);
        assert_abs_diff_eq!(dev, 0.372f64.atan(), epsilon = 1e-15);
        assert!(exceeds);
    }
}
