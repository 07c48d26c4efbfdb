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
/// radius of the column the camera sees, that of the body the laser sees, and where the camera
/// measures the column.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPrior {
    /// Position (robot frame at the capture) and tolerance (m), when an estimate exists.
    pub predicted: Option<(Point2<f64>, f64)>,
    pub column_radius_m: f64,
    pub body_radius_m: f64,
    /// The bottom of the band of the column the detector measures, above the camera (m); `None`
    /// when the column's heights are not known (then no body nearer is let pass as harmless).
    pub band_bottom_above_camera_m: Option<f64>,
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
    /// column's angular width, and nothing in front of the column at its edges but `known` bodies
    /// of the group that cannot hide it.
    #[allow(clippy::too_many_arguments)]
    pub fn range(
        &self,
        capture_ns: i64,
        leader_at_capture: Option<Pose2>,
        scans: &[ScanAt<'_>],
        camera_bearing_rad: f64,
        angular_width_rad: f64,
        prior: &TargetPrior,
        known: &[KnownBody],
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
        let harmless: Vec<&KnownBody> = match prior.band_bottom_above_camera_m {
            Some(z) => known.iter().filter(|b| !b.can_hide(&camera, range_from_camera, z)).collect(),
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
mod tests;
