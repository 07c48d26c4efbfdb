//! Where the leader's camera should look next. The PTZ camera sees 60°, the laser 190° ahead, and
//! the leader must keep revising itself from the landmarks and observing every member: point the
//! camera where the most overdue targets are, among those the laser can also range.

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

/// A sweep for when nothing is known yet: pans stepping across the laser's field.
pub fn sweep_pan(step: u64, half_view_rad: f64, laser_half_fov_rad: f64) -> f64 {
    let span = (laser_half_fov_rad - half_view_rad * 0.5).max(0.0);
    let n = ((2.0 * span) / half_view_rad).ceil().max(1.0) as u64;
    -span + (step % (n + 1)) as f64 * (2.0 * span / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(b_deg: f64, overdue_s: f64) -> GazeCandidate {
        GazeCandidate { bearing_rad: b_deg.to_radians(), laser_bearing_rad: b_deg.to_radians(), overdue_s }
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
}
