//! The fusion's pure checks by hand: located targets, the scans around a capture, what stands in
//! front of a column, the reject reasons.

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
    let t = TargetPrior {
        predicted: None,
        column_radius_m: 0.5,
        body_radius_m: 0.3,
        band_bottom_above_camera_m: None,
    };
    let (p, tol) = t.where_to_look(&camera, 0.0, FRAC_PI_3).unwrap();
    assert_abs_diff_eq!(p, Point2::new(1.1, 0.05), epsilon = 1e-12);
    assert_abs_diff_eq!(tol, 0.5, epsilon = 1e-12);
}

#[test]
fn check_turns_a_position_into_range_and_bearing() {
    let t = TargetPrior {
        predicted: None,
        column_radius_m: 0.5,
        body_radius_m: 0.3,
        band_bottom_above_camera_m: None,
    };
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
    assert_abs_diff_eq!(m.transform_point(&Point2::new(1.0, 0.0)), Point2::new(0.0, 1.0), epsilon = 1e-12);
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
    let p = rig.locate_at_capture(0, Some(Pose2::identity()), &scans, bearing, 0.36, None).unwrap().position;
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
    let prior = TargetPrior {
        predicted: None,
        column_radius_m: 0.04,
        body_radius_m: 0.18,
        band_bottom_above_camera_m: Some(-0.5),
    };
    let ranged = |scan: &LaserScan, width: f64| {
        let scans = [ScanAt { stamp_ns: 0, scan, leader_pose: None }];
        rig.range(0, None, &scans, bearing, width, &prior, &[])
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
    let with = |known: &[KnownBody]| rig.range(0, None, &scans, bearing, width, &prior, known);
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
    let located = |scans: &[ScanAt<'_>]| rig.locate_at_capture(25_000_000, still, scans, bearing, 0.36, None);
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
