//! Where the leader's camera should look next. The PTZ camera sees 60°, the laser 190° ahead, and
//! the leader must keep revising itself from the landmarks and observing every member: point the
//! camera where the most overdue targets are, among those the laser can also range.

use nalgebra::Point2;

use super::angle::wrap_angle;
use super::pose::Pose2;

/// A target the camera could look at, by its predicted bearings (robot frame) from the camera and
/// from the laser (they differ: the two sit at different places on the robot).
#[derive(Debug, Clone, PartialEq)]
pub struct GazeCandidate {
    pub bearing_rad: f64,
    pub laser_bearing_rad: f64,
    /// Seconds since it was last observed (large when never).
    pub overdue_s: f64,
}

/// The pan (robot frame, before the mount's heading) that covers the most overdue targets: each
/// candidate's bearing is tried as the view's centre, scored by the summed overdue time of the
/// targets inside the view and the laser's field. `None` when nothing is observable.
pub fn choose_pan(
    candidates: &[GazeCandidate],
    half_view_rad: f64,
    laser_half_fov_rad: f64,
    pan_limits: (f64, f64),
) -> Option<f64> {
    let observable: Vec<&GazeCandidate> =
        candidates.iter().filter(|c| c.laser_bearing_rad.abs() < laser_half_fov_rad).collect();
    let mut best: Option<(f64, f64)> = None;
    for centre in &observable {
        let pan = centre.bearing_rad.clamp(pan_limits.0, pan_limits.1);
        let score: f64 = observable
            .iter()
            .filter(|c| (c.bearing_rad - pan).abs() < half_view_rad)
            .map(|c| c.overdue_s)
            .sum();
        if best.is_none_or(|(_, s)| score > s) {
            best = Some((pan, score));
        }
    }
    best.map(|(p, _)| p)
}

/// Before the leader has a fix, where to look again: the most recent detection (robot-frame
/// bearing, `(stamp, bearing)` by landmark) of a landmark that has no usable sighting yet
/// (`sighted`), if it is recent enough to still point the right way. A landmark the camera found
/// at the edge of its view (cut by the border, so not ranged) is centred on the next look instead
/// of waiting for a sweep position that happens to frame it.
pub fn reacquire_pan<'a>(
    detected: impl IntoIterator<Item = (&'a str, (i64, f64))>,
    sighted: impl Fn(&str) -> bool,
    now_ns: i64,
    max_age_ns: i64,
    pan_limits: (f64, f64),
) -> Option<f64> {
    detected
        .into_iter()
        .filter(|(id, (t, _))| !sighted(id) && now_ns - t <= max_age_ns)
        .max_by_key(|(_, (t, _))| *t)
        .map(|(_, (_, bearing))| bearing.clamp(pan_limits.0, pan_limits.1))
}

/// A sweep for when nothing is known yet: pans stepping across the laser's field.
pub fn sweep_pan(step: u64, half_view_rad: f64, laser_half_fov_rad: f64) -> f64 {
    let span = (laser_half_fov_rad - half_view_rad * 0.5).max(0.0);
    let n = ((2.0 * span) / half_view_rad).ceil().max(1.0) as u64;
    -span + (step % (n + 1)) as f64 * (2.0 * span / n as f64)
}

/// How overdue a target never observed is (s): more than any target seen is, so that it is looked
/// for first.
pub const NEVER_SEEN_OVERDUE_S: f64 = 100.0;

/// Seconds from a target's last observation at `last_seen_ns` to `now_ns` (or
/// [`NEVER_SEEN_OVERDUE_S`]).
pub fn overdue_s(now_ns: i64, last_seen_ns: Option<i64>) -> f64 {
    last_seen_ns.map_or(NEVER_SEEN_OVERDUE_S, |t| (now_ns - t) as f64 * 1e-9)
}

/// A target at `p_in_world` as a candidate for the camera: its bearings from the camera and from
/// the laser as mounted on the robot (`robot_from_world` is the inverse of the robot's pose).
pub fn candidate(
    robot_from_world: &Pose2,
    camera_mount: &Pose2,
    laser_mount: &Pose2,
    p_in_world: &Point2<f64>,
    overdue_s: f64,
) -> GazeCandidate {
    let q = robot_from_world.transform_point(p_in_world);
    let from_camera = q - camera_mount.position();
    let from_laser = laser_mount.inverse().transform_point(&q);
    GazeCandidate {
        bearing_rad: from_camera.y.atan2(from_camera.x),
        laser_bearing_rad: from_laser.y.atan2(from_laser.x),
        overdue_s,
    }
}

/// The command for the pan unit (§III.C.2b: η, from the camera mount's axis) that points the camera
/// at `pan_rad` in the robot frame.
pub fn pan_command(pan_rad: f64, mount_heading_rad: f64) -> f64 {
    wrap_angle(pan_rad - mount_heading_rad)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(b_deg: f64, overdue_s: f64) -> GazeCandidate {
        GazeCandidate { bearing_rad: b_deg.to_radians(), laser_bearing_rad: b_deg.to_radians(), overdue_s }
    }

    #[test]
    fn an_unsighted_landmark_seen_recently_is_looked_at_again() {
        let s = 1_000_000_000;
        let limits = (-1.5, 1.5);
        // B was seen last (at 0.9 rad, 4 s), A before it; neither sighted: B.
        let seen = [("A", (3 * s, -0.4)), ("B", (4 * s, 0.9))];
        assert_eq!(reacquire_pan(seen, |_| false, 5 * s, 2 * s, limits), Some(0.9));
        // B sighted already: A, still recent enough.
        assert_eq!(reacquire_pan(seen, |id| id == "B", 5 * s, 2 * s, limits), Some(-0.4));
        // Too old to point the right way any more, or everything sighted: nothing.
        assert_eq!(reacquire_pan(seen, |id| id == "B", 6 * s, 2 * s, limits), None);
        assert_eq!(reacquire_pan(seen, |_| true, 5 * s, 2 * s, limits), None);
        // Beyond the pan's reach: as far as it goes.
        assert_eq!(reacquire_pan([("A", (s, 2.0))], |_| false, s, s, limits), Some(1.5));
    }

    #[test]
    fn looks_where_the_most_overdue_targets_are() {
        let half = 30f64.to_radians();
        let laser = 95f64.to_radians();
        let limits = (-170f64.to_radians(), 170f64.to_radians());
        // Three members ahead, fresh; a landmark to the left, long unseen: look at the landmark.
        let cands = [c(0.0, 0.2), c(10.0, 0.2), c(-8.0, 0.2), c(70.0, 3.0)];
        assert!((choose_pan(&cands, half, laser, limits).unwrap() - 70f64.to_radians()).abs() < 1e-12);
        // Members stale together outweigh one landmark.
        let cands = [c(0.0, 2.0), c(10.0, 2.0), c(-8.0, 2.0), c(70.0, 3.0)];
        let pan = choose_pan(&cands, half, laser, limits).unwrap();
        assert!(pan.abs() < 15f64.to_radians());
        // Behind the laser's field: not observable.
        assert_eq!(choose_pan(&[c(150.0, 9.0)], half, laser, limits), None);
        // Seen at 97° from the camera but 92° from the laser: observable, and looked at.
        let side = GazeCandidate {
            bearing_rad: 97f64.to_radians(),
            laser_bearing_rad: 92f64.to_radians(),
            overdue_s: 5.0,
        };
        assert!((choose_pan(&[side], half, laser, limits).unwrap() - 97f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn sweep_covers_the_field() {
        let half = 30f64.to_radians();
        let laser = 95f64.to_radians();
        let pans: Vec<f64> = (0..10).map(|k| sweep_pan(k, half, laser)).collect();
        assert!(pans.iter().any(|p| *p < -1.0) && pans.iter().any(|p| *p > 1.0));
        assert!(pans.iter().all(|p| p.abs() <= laser));
    }

    #[test]
    fn candidate_bearings_by_hand() {
        // The robot at (1, 1) facing +y; the point (0, 2) is 1 m ahead and 1 m to its left.
        let robot_from_world = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2).inverse();
        let camera = Pose2::new(0.1, 0.0, 0.0);
        let laser = Pose2::new(0.2, 0.0, 0.0);
        let c = candidate(&robot_from_world, &camera, &laser, &Point2::new(0.0, 2.0), 1.5);
        assert!((c.bearing_rad - 1f64.atan2(0.9)).abs() < 1e-12, "{c:?}");
        assert!((c.laser_bearing_rad - 1f64.atan2(0.8)).abs() < 1e-12, "{c:?}");
        assert_eq!(c.overdue_s, 1.5);
        // A laser turned 90° left sees it on its right: (0.8, 1) from the laser, rotated by −90°,
        // is (1, −0.8).
        let turned = Pose2::new(0.2, 0.0, std::f64::consts::FRAC_PI_2);
        let c = candidate(&robot_from_world, &camera, &turned, &Point2::new(0.0, 2.0), 1.5);
        assert!((c.laser_bearing_rad - (-0.8f64).atan2(1.0)).abs() < 1e-12, "{c:?}");
    }

    #[test]
    fn overdue_and_command_by_hand() {
        assert!((overdue_s(5_000_000_000, Some(3_500_000_000)) - 1.5).abs() < 1e-12);
        assert_eq!(overdue_s(5_000_000_000, None), NEVER_SEEN_OVERDUE_S);
        // 3 rad in the robot frame from a mount facing −0.5 rad: 3.5 rad, wrapped.
        assert!((pan_command(3.0, -0.5) - (3.5 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((pan_command(0.2, 0.1) - 0.1).abs() < 1e-12);
    }
}
