//! The laser scanner model of §III.A.1, eq. (1): a Leuze ROD4 (190° view, 0.36° step, 529 beams,
//! 50 m), polar ↔ Cartesian conversion, and the range of a target at a camera bearing (§II, §IV.A).

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;

/// Geometry and noise of a planar scanner. Beam `i` points at `first_beam_rad + i·step_rad` in the
/// scanner frame (counter-clockwise, 0 = straight ahead).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaserSpec {
    pub fov_rad: f64,
    pub step_rad: f64,
    pub beams: usize,
    pub min_range_m: f64,
    pub max_range_m: f64,
    pub range_sigma_m: f64,
}

impl LaserSpec {
    /// The paper's Leuze ROD4: 190°, 0.36°, 529 points, 50 m; range noise ≈ 10 mm.
    pub fn leuze_rod4() -> Self {
        Self {
            fov_rad: 190f64.to_radians(),
            step_rad: 0.36f64.to_radians(),
            beams: 529,
            min_range_m: 0.05,
            max_range_m: 50.0,
            range_sigma_m: 0.01,
        }
    }

    /// Angle of the first beam (the rightmost), so that the fan is centred on the scanner's axis N.
    pub fn first_beam_rad(&self) -> f64 {
        -0.5 * (self.beams.saturating_sub(1)) as f64 * self.step_rad
    }

    pub fn beam_angle_rad(&self, index: usize) -> f64 {
        self.first_beam_rad() + index as f64 * self.step_rad
    }

    /// The beam nearest a bearing in the scanner frame, if the bearing is inside the fan.
    pub fn beam_index(&self, bearing_rad: f64) -> Option<usize> {
        let i = ((wrap_angle(bearing_rad) - self.first_beam_rad()) / self.step_rad).round();
        (i >= 0.0 && i < self.beams as f64).then_some(i as usize)
    }

    /// A valid return: finite and within the scanner's range limits.
    pub fn is_valid_range(&self, range_m: f64) -> bool {
        range_m.is_finite() && range_m >= self.min_range_m && range_m <= self.max_range_m
    }
}

/// Eq. (1): `u_k = (d_k cos θ_k, d_k sin θ_k)`.
pub fn polar_to_cartesian(range_m: f64, angle_rad: f64) -> Point2<f64> {
    Point2::new(range_m * angle_rad.cos(), range_m * angle_rad.sin())
}

/// The inverse of eq. (1): `(d_k, θ_k)`.
pub fn cartesian_to_polar(p: &Point2<f64>) -> (f64, f64) {
    (p.coords.norm(), p.y.atan2(p.x))
}

/// One scan: a range per beam, `None` where there was no return.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    pub ranges_m: Vec<Option<f64>>,
}

impl LaserScan {
    /// The scan's returns as points in the scanner frame.
    pub fn points(&self, spec: &LaserSpec) -> Vec<Point2<f64>> {
        self.ranges_m
            .iter()
            .enumerate()
            .filter_map(|(i, r)| {
                r.filter(|r| spec.is_valid_range(*r)).map(|r| polar_to_cartesian(r, spec.beam_angle_rad(i)))
            })
            .collect()
    }
}

/// The range of a target read from a scan at a bearing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TargetRange {
    /// Range to the target's centre.
    pub range_m: f64,
    /// Beams that hit the target and were used.
    pub beams_used: usize,
    /// Half of the target's angular width at that range: `atan((width/2)/D)`.
    pub half_width_rad: f64,
}

/// Why no range could be read at a bearing.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RangeAtBearingError {
    #[error("bearing {0:.3} rad is outside the scanner's field of view")]
    OutsideFov(f64),
    #[error("scan has {got} beams, the scanner has {expected}")]
    WrongLength { got: usize, expected: usize },
    #[error("no valid return within the target's angular width")]
    NoReturn,
    #[error("target width must be positive")]
    BadWidth,
}

/// The range of a round target of `width_m` (its diameter) whose centre is at `bearing_rad`.
///
/// The paper reads the laser at the camera's bearing (§II); a single beam is fragile, so we use every
/// beam within the target's angular half-width `atan((w/2)/D)`, keep the cluster of the beams nearest
/// that bearing (beams at the target's edges may see a neighbour in front or the background behind),
/// and take the median of the centre ranges the beams imply.
/// With an expected range `(D, tolerance)`, returns further than the tolerance from it — an
/// occluder in front, the background behind — are not the target.
pub fn range_at_bearing(
    spec: &LaserSpec,
    scan: &LaserScan,
    bearing_rad: f64,
    width_m: f64,
    expected_range_m: Option<(f64, f64)>,
) -> Result<TargetRange, RangeAtBearingError> {
    if !(width_m > 0.0 && width_m.is_finite()) {
        return Err(RangeAtBearingError::BadWidth);
    }
    if scan.ranges_m.len() != spec.beams {
        return Err(RangeAtBearingError::WrongLength { got: scan.ranges_m.len(), expected: spec.beams });
    }
    let centre = spec.beam_index(bearing_rad).ok_or(RangeAtBearingError::OutsideFov(bearing_rad))?;
    let radius = 0.5 * width_m;
    let valid = |i: usize| scan.ranges_m[i].filter(|r| spec.is_valid_range(*r));
    // The angular half-width depends on the range: take it from the prior or from the centre beams.
    let rough = expected_range_m
        .map(|(d, _)| d)
        .or_else(|| {
            let lo = centre.saturating_sub(1);
            let hi = (centre + 1).min(spec.beams - 1);
            (lo..=hi).filter_map(valid).reduce(f64::min).map(|r| r + radius)
        })
        .ok_or(RangeAtBearingError::NoReturn)?;
    let half_width_rad = (radius / rough.max(radius)).atan();
    let span = (half_width_rad / spec.step_rad).floor() as usize;
    let lo = centre.saturating_sub(span);
    let hi = (centre + span).min(spec.beams - 1);
    // Each beam at offset φ from the bearing that hits a disc of radius ρ at surface range s puts the
    // centre at D = s·cos φ + √(ρ² − s²·sin² φ); the median of those is robust to a few bad beams.
    let mut centres: Vec<(f64, f64)> = (lo..=hi)
        .filter_map(|i| {
            let s = valid(i)?;
            let phi = spec.beam_angle_rad(i) - bearing_rad;
            let disc = radius * radius - (s * phi.sin()).powi(2);
            (disc >= 0.0).then(|| (phi.abs(), s * phi.cos() + disc.sqrt()))
        })
        .collect();
    if let Some((expected, tolerance)) = expected_range_m {
        centres.retain(|(_, d)| (d - expected).abs() <= tolerance);
    }
    // The target is what the beams nearest the camera's bearing hit: its edges may show a
    // neighbour in front of it, or the background behind, which the cluster leaves out.
    let (_, reference) =
        centres.iter().copied().min_by(|a, b| a.0.total_cmp(&b.0)).ok_or(RangeAtBearingError::NoReturn)?;
    let mut centres: Vec<f64> =
        centres.into_iter().map(|(_, d)| d).filter(|d| (d - reference).abs() <= radius).collect();
    centres.sort_by(f64::total_cmp);
    let median = centres[centres.len() / 2];
    Ok(TargetRange { range_m: median, beams_used: centres.len(), half_width_rad })
}

/// Where the laser put a target, and from how many beams (the range is their median).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Located {
    pub position: Point2<f64>,
    pub beams_used: usize,
}

/// σ of the median of `beams` independent ranges of σ `beam_sigma_m` each: σ·√(π / 2n) for a
/// normal sample (never more than one beam's). A surface's own bias, the same in every beam, is not
/// reduced, and is not modelled.
pub fn median_range_sigma_m(beam_sigma_m: f64, beams: usize) -> f64 {
    if beams <= 1 {
        return beam_sigma_m;
    }
    beam_sigma_m * (std::f64::consts::PI / (2.0 * beams as f64)).sqrt().min(1.0)
}

/// The laser–vision fusion of §II: where a target is (robot frame), from the camera's bearing of
/// it and the laser's range along that bearing.
///
/// The camera and the laser sit at different places on the robot, so the camera's bearing is not
/// the laser's: starting from a guess (the expected position, or the laser's range along the
/// camera's bearing), we read the laser at the guess's bearing from the scanner, intersect the
/// camera ray with the circle of that range around the scanner, and repeat. With an expected
/// position and its tolerance (metres), returns further than that from the expected range —
/// occluders in front, background behind — are ignored.
pub fn locate_target(
    spec: &LaserSpec,
    scan: &LaserScan,
    laser_mount: &super::pose::Pose2,
    camera_position: &Point2<f64>,
    camera_bearing_rad: f64,
    width_m: f64,
    expected: Option<(Point2<f64>, f64)>,
) -> Result<Located, RangeAtBearingError> {
    let dir = nalgebra::Vector2::new(camera_bearing_rad.cos(), camera_bearing_rad.sin());
    let origin = laser_mount.position();
    let to_laser = |p: &Point2<f64>| cartesian_to_polar(&laser_mount.inverse().transform_point(p));
    let tolerance = expected.map_or(width_m, |(_, t)| t.max(width_m));
    let mut guess = match expected {
        Some((p, _)) => p,
        None => {
            let along = wrap_angle(camera_bearing_rad - laser_mount.heading_rad);
            let r = range_at_bearing(spec, scan, along, width_m, None)?.range_m;
            camera_position + dir * r
        }
    };
    let mut beams_used = 0;
    for _ in 0..3 {
        let (expected_range, bearing) = to_laser(&guess);
        let read = range_at_bearing(spec, scan, bearing, width_m, Some((expected_range, tolerance)))?;
        let r = read.range_m;
        beams_used = read.beams_used;
        // |c + t·d − o|² = r²
        let oc = camera_position - origin;
        let b = dir.dot(&oc);
        let disc = b * b - (oc.norm_squared() - r * r);
        if disc < 0.0 {
            return Err(RangeAtBearingError::NoReturn);
        }
        guess = camera_position + dir * (-b + disc.sqrt());
    }
    Ok(Located { position: guess, beams_used })
}

/// How much nearer than a target's near surface a return must be to stand in front of it: the
/// returns' noise (three σ) and this much more (a body's surface is not a perfect circle).
pub const IN_FRONT_MARGIN_M: f64 = 0.1;

/// Whether something stands in front of a target just beyond an edge of the column the camera saw:
/// the camera's edge of the column is then the nearer thing's edge, the column is partly hidden and
/// the centre of what is seen of it (its bearing) is biased towards its visible part.
///
/// An edge the camera saw at bearing `e` (robot frame, from `camera_position`) lies at the target's
/// range along that ray; the laser is read outward of that point (in its own frame: the scanner
/// sits elsewhere on the robot), over `window_rad` but at least two beams. A valid return nearer
/// than the target's near surface (`target`, where the laser located it, less `laser_radius_m`, the
/// radius of what the laser sees of it) by more than [`IN_FRONT_MARGIN_M`] and three σ is in front
/// of it — unless `explained` (given the return's point, robot frame) knows it for something that
/// cannot hide the part of the column the camera measured (a robot of the group lower than the
/// camera's line of sight: the laser's plane is not the camera's). A neighbour beside the target,
/// nearer but not in front, is found the same way when it is within the window: the target is
/// then refused, never fused biased.
#[allow(clippy::too_many_arguments)]
pub fn nearer_beside(
    spec: &LaserSpec,
    scan: &LaserScan,
    laser_mount: &super::pose::Pose2,
    camera_position: &Point2<f64>,
    edges_rad: [f64; 2],
    target: &Point2<f64>,
    laser_radius_m: f64,
    window_rad: f64,
    explained: &dyn Fn(&Point2<f64>) -> bool,
) -> bool {
    if scan.ranges_m.len() != spec.beams {
        return false;
    }
    let in_laser = |p: &Point2<f64>| cartesian_to_polar(&laser_mount.inverse().transform_point(p));
    let (target_range, target_bearing) = in_laser(target);
    let in_front = target_range - laser_radius_m - IN_FRONT_MARGIN_M - 3.0 * spec.range_sigma_m.max(0.0);
    let range_from_camera = (target - camera_position).norm();
    let beams = ((window_rad / spec.step_rad).ceil() as usize).max(2);
    edges_rad.iter().any(|&e| {
        let edge = camera_position + nalgebra::Vector2::new(e.cos(), e.sin()) * range_from_camera;
        let (_, edge_bearing) = in_laser(&edge);
        let outward = wrap_angle(edge_bearing - target_bearing).signum();
        (1..=beams).any(|k| {
            let Some(i) = spec.beam_index(edge_bearing + outward * k as f64 * spec.step_rad) else {
                return false;
            };
            scan.ranges_m[i].is_some_and(|s| {
                spec.is_valid_range(s)
                    && s < in_front
                    && !explained(
                        &laser_mount.transform_point(&polar_to_cartesian(s, spec.beam_angle_rad(i))),
                    )
            })
        })
    })
}

/// §IV.A: the worst-case bearing deviation `atan(v·t/D)` of a target moving at `speed_mps` during a
/// detection that took `delay_s`, seen at range `range_m`.
pub fn detection_deviation_rad(speed_mps: f64, delay_s: f64, range_m: f64) -> f64 {
    (speed_mps * delay_s / range_m).atan()
}

/// For tests: a scan of a single disc of `radius` at `(d, bearing)` (scanner frame) in front of a
/// wall `wall_m` away.
#[cfg(test)]
pub(crate) fn disc_scan(spec: &LaserSpec, d: f64, bearing: f64, radius: f64, wall_m: f64) -> LaserScan {
    let ranges_m = (0..spec.beams)
        .map(|i| {
            let phi = spec.beam_angle_rad(i) - bearing;
            let s = d * phi.sin();
            if phi.cos() > 0.0 && s.abs() < radius {
                Some(d * phi.cos() - (radius * radius - s * s).sqrt())
            } else {
                Some(wall_m)
            }
        })
        .collect();
    LaserScan { ranges_m }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    #[test]
    fn rod4_geometry() {
        let spec = LaserSpec::leuze_rod4();
        assert_abs_diff_eq!(spec.beam_angle_rad(0), -95.04f64.to_radians(), epsilon = 1e-12);
        assert_abs_diff_eq!(spec.beam_angle_rad(264), 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(spec.beam_angle_rad(528), 95.04f64.to_radians(), epsilon = 1e-12);
        assert_eq!(spec.beam_index(0.0), Some(264));
        assert_eq!(spec.beam_index(0.36f64.to_radians()), Some(265));
        assert_eq!(spec.beam_index(100f64.to_radians()), None);
        assert_eq!(spec.beam_index(180f64.to_radians()), None);
    }

    #[test]
    fn eq1_by_hand() {
        let p = polar_to_cartesian(2.0, std::f64::consts::FRAC_PI_6);
        assert_abs_diff_eq!(p, Point2::new(3f64.sqrt(), 1.0), epsilon = 1e-12);
    }

    #[test]
    fn reads_the_centre_range_of_a_disc() {
        let spec = LaserSpec::leuze_rod4();
        let scan = disc_scan(&spec, 4.0, 0.3, 0.15, 10.0);
        let r = range_at_bearing(&spec, &scan, 0.3, 0.3, None).unwrap();
        // The median beam hits the near surface almost head-on: within a few mm of the centre range.
        assert_abs_diff_eq!(r.range_m, 4.0, epsilon = 0.005);
        assert!(r.beams_used >= 3);
        assert_abs_diff_eq!(r.half_width_rad, (0.15f64 / 4.0).atan(), epsilon = 1e-3);
    }

    #[test]
    fn ignores_an_occluder_in_front_when_the_range_is_expected() {
        let spec = LaserSpec::leuze_rod4();
        let mut scan = disc_scan(&spec, 4.0, 0.0, 0.15, 10.0);
        let c = spec.beam_index(0.0).unwrap();
        scan.ranges_m[c] = Some(1.0); // a thin pole in front of the target
        scan.ranges_m[c + 1] = None; // and a dropout
        let r = range_at_bearing(&spec, &scan, 0.0, 0.3, Some((4.0, 0.3))).unwrap();
        assert_abs_diff_eq!(r.range_m, 4.0, epsilon = 0.01);
    }

    #[test]
    fn something_nearer_at_an_edge_of_the_column_is_in_front_of_it() {
        use crate::model::pose::Pose2;
        // A landmark (radius 0.1 m) 3 m ahead of the camera; the scanner 0.2 m further forward.
        let spec = LaserSpec::leuze_rod4();
        let mount = Pose2::new(0.2, 0.0, 0.0);
        let camera = Point2::origin();
        let target = Point2::new(3.0, 0.0);
        let half = (0.1f64 / 3.0).asin();
        let whole = disc_scan(&spec, 2.8, 0.0, 0.1, 10.0);
        let window = half;
        let beside = |scan: &LaserScan, edges| {
            nearer_beside(&spec, scan, &mount, &camera, edges, &target, 0.1, window, &|_| false)
        };
        assert!(!beside(&whole, [half, -half]), "a whole column in front of a wall");
        // A body 1.5 m away hides its left 40 %: the camera sees its left edge at +0.4·(2·half) − half
        // … the laser, past that edge (to the left), returns 1.5 m.
        let left_edge = half - 0.4 * 2.0 * half;
        let mut hidden = whole.clone();
        let edge_in_laser = (3.0 * left_edge.sin()).atan2(3.0 * left_edge.cos() - 0.2);
        for (i, r) in hidden.ranges_m.iter_mut().enumerate() {
            let a = spec.beam_angle_rad(i);
            if a > edge_in_laser + 0.2 * spec.step_rad && a < edge_in_laser + 0.1 {
                *r = Some(1.5);
            }
        }
        assert!(beside(&hidden, [left_edge, -half]));
        // … unless that body is known for one that cannot hide the column where the camera looks.
        let known = |p: &Point2<f64>| ((p - Point2::new(0.2, 0.0)).norm() - 1.5).abs() < 0.05;
        assert!(!nearer_beside(
            &spec,
            &hidden,
            &mount,
            &camera,
            [left_edge, -half],
            &target,
            0.1,
            window,
            &known
        ));
        // The same body, but the camera saw the column whole (the body stands clear of it): farther
        // out than the window, it is not in front.
        let mut clear = whole.clone();
        for (i, r) in clear.ranges_m.iter_mut().enumerate() {
            let a = spec.beam_angle_rad(i);
            if a > half + 3.0 * window && a < 0.2 {
                *r = Some(1.5);
            }
        }
        assert!(!beside(&clear, [half, -half]));
        // A member: the camera sees its thin column (0.04 m), the laser its body (0.18 m) — the
        // body's own surface beside the column is not something in front.
        let body = disc_scan(&spec, 2.8, 0.0, 0.18, 10.0);
        let col = (0.04f64 / 3.0).asin();
        assert!(!nearer_beside(&spec, &body, &mount, &camera, [col, -col], &target, 0.18, col, &|_| false));
        // A scan of the wrong length says nothing.
        let short = LaserScan { ranges_m: vec![Some(1.0); 10] };
        assert!(!beside(&short, [left_edge, -half]));
    }

    #[test]
    fn a_neighbour_at_the_edge_does_not_capture_the_range() {
        // The target at 2.6 m; a nearer robot covers the left third of its beams.
        let spec = LaserSpec::leuze_rod4();
        let mut scan = disc_scan(&spec, 2.6, 0.0, 0.18, 10.0);
        let c = spec.beam_index(0.0).unwrap();
        for k in c + 4..c + 12 {
            scan.ranges_m[k] = Some(1.95);
        }
        let r = range_at_bearing(&spec, &scan, 0.0, 0.36, Some((2.6, 1.0))).unwrap();
        assert_abs_diff_eq!(r.range_m, 2.6, epsilon = 0.01);
    }

    #[test]
    fn errors_are_typed() {
        let spec = LaserSpec::leuze_rod4();
        let empty = LaserScan { ranges_m: vec![None; spec.beams] };
        assert_eq!(range_at_bearing(&spec, &empty, 0.0, 0.3, None), Err(RangeAtBearingError::NoReturn));
        assert!(matches!(
            range_at_bearing(&spec, &empty, 3.0, 0.3, None),
            Err(RangeAtBearingError::OutsideFov(_))
        ));
        let short = LaserScan { ranges_m: vec![Some(1.0); 10] };
        assert_eq!(
            range_at_bearing(&spec, &short, 0.0, 0.3, None),
            Err(RangeAtBearingError::WrongLength { got: 10, expected: 529 })
        );
        assert_eq!(range_at_bearing(&spec, &empty, 0.0, f64::NAN, None), Err(RangeAtBearingError::BadWidth));
        let nan = LaserScan { ranges_m: vec![Some(f64::NAN); spec.beams] };
        assert_eq!(range_at_bearing(&spec, &nan, 0.0, 0.3, None), Err(RangeAtBearingError::NoReturn));
    }

    #[test]
    fn paper_deviation_example() {
        // §IV.A: 600 mm/s for 40 ms at 3 m -> atan(24/3000).
        assert_abs_diff_eq!(
            detection_deviation_rad(0.6, 0.04, 3.0),
            (0.024f64 / 3.0).atan(),
            epsilon = 1e-15
        );
    }

    #[test]
    fn locates_a_target_despite_the_parallax_between_camera_and_laser() {
        use crate::model::pose::Pose2;
        let spec = LaserSpec::leuze_rod4();
        let laser_mount = Pose2::new(0.2, 0.0, 0.0);
        let camera = Point2::new(0.1, 0.05);
        // A disc of radius 0.18 at (1.5, 1.0) in the robot frame.
        let target = Point2::new(1.5, 1.0);
        let rel = laser_mount.inverse().transform_point(&target);
        let (d, b) = cartesian_to_polar(&rel);
        let scan = disc_scan(&spec, d, b, 0.18, 20.0);
        let cam_bearing = (target.y - camera.y).atan2(target.x - camera.x);
        // Without a prior, and with a rough one (20 cm off).
        for expected in [None, Some((Point2::new(1.6, 1.1), 0.4))] {
            let located =
                locate_target(&spec, &scan, &laser_mount, &camera, cam_bearing, 0.36, expected).unwrap();
            let p = located.position;
            assert!((p - target).norm() < 0.01, "{p} vs {target} (prior {expected:?})");
            // A 0.36 m disc 1.7 m away spans some 13° of the 0.36° beams: most of them hit it.
            assert!(located.beams_used > 20, "{located:?}");
        }
        // Taking the camera's bearing as the laser's would put it centimetres off.
        let naive = range_at_bearing(&spec, &scan, cam_bearing, 0.36, None).unwrap().range_m;
        let naive_p =
            laser_mount.position() + nalgebra::Vector2::new(cam_bearing.cos(), cam_bearing.sin()) * naive;
        assert!((naive_p - target).norm() > 0.03, "naive error {}", (naive_p - target).norm());
        // An occluder nearer than the expected position: no range rather than a wrong one.
        assert_eq!(
            locate_target(
                &spec,
                &scan,
                &laser_mount,
                &camera,
                cam_bearing,
                0.36,
                Some((Point2::new(3.0, 2.0), 0.4))
            ),
            Err(RangeAtBearingError::NoReturn)
        );
    }

    #[test]
    fn the_median_of_many_beams_is_surer_than_one() {
        assert_eq!(median_range_sigma_m(0.01, 1), 0.01);
        // 10 beams: 0.01·√(π/20).
        assert!((median_range_sigma_m(0.01, 10) - 0.003963).abs() < 1e-6);
        assert!(median_range_sigma_m(0.01, 2) <= 0.01);
    }

    proptest! {
        #[test]
        fn polar_round_trip(r in 0.01..50.0f64, a in -3.1..3.1f64) {
            let (r2, a2) = cartesian_to_polar(&polar_to_cartesian(r, a));
            prop_assert!((r - r2).abs() < 1e-9 && wrap_angle(a - a2).abs() < 1e-9);
        }

        #[test]
        fn disc_range_within_a_centimetre(d in 0.5..20.0f64, b in -1.5..1.5f64) {
            let spec = LaserSpec::leuze_rod4();
            let scan = disc_scan(&spec, d, b, 0.15, 40.0);
            let r = range_at_bearing(&spec, &scan, b, 0.3, None).unwrap();
            prop_assert!((r.range_m - d).abs() < 0.01, "{} vs {}", r.range_m, d);
        }
    }
}
