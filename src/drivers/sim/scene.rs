//! What the simulated sensors can hit: round bodies and columns, and the arena's walls; ray casts
//! against them for the laser and the sonar.

use nalgebra::{Point2, Vector2};

use crate::model::laser::{LaserScan, LaserSpec};
use crate::model::pose::Pose2;

/// Height of the simulated laser's scan plane above the floor (the sonar ring's is the world's).
pub const LASER_HEIGHT_M: f64 = 0.2;

/// A vertical cylinder standing on the floor (a robot body or a landmark column).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    pub centre: Point2<f64>,
    pub radius_m: f64,
    /// Bottom and top heights (a member's column stands on its body).
    pub z_bottom_m: f64,
    pub z_top_m: f64,
    pub color_rgb: [u8; 3],
    /// Index of the robot this belongs to, if any (so a robot's sensors ignore its own body).
    pub owner: Option<usize>,
}

/// The arena: an axis-aligned rectangle of walls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arena {
    pub min: Point2<f64>,
    pub max: Point2<f64>,
}

/// Distance along a unit ray from `origin` to the first cylinder (at the laser's height, so only
/// cylinders spanning `z_m`) or wall, if within `max_m`.
pub fn cast_ray(
    origin: &Point2<f64>,
    direction_rad: f64,
    z_m: f64,
    cylinders: &[Cylinder],
    arena: &Arena,
    ignore_owner: Option<usize>,
    max_m: f64,
) -> Option<f64> {
    let d = Vector2::new(direction_rad.cos(), direction_rad.sin());
    let mut best = f64::INFINITY;
    for c in cylinders {
        if (ignore_owner.is_some() && c.owner == ignore_owner) || z_m < c.z_bottom_m || z_m > c.z_top_m {
            continue;
        }
        // |o + t d − c|² = r²  →  t² + 2 b t + k = 0
        let oc = origin - c.centre;
        let b = oc.dot(&d);
        let k = oc.norm_squared() - c.radius_m * c.radius_m;
        let disc = b * b - k;
        if disc < 0.0 {
            continue;
        }
        let sq = disc.sqrt();
        let t = if -b - sq > 1e-9 { -b - sq } else { -b + sq };
        if t > 1e-9 && k > 0.0 && t < best {
            best = t;
        }
    }
    // Walls: x = min/max, y = min/max (the origin is inside the arena).
    for (o, dd, lo, hi) in
        [(origin.x, d.x, arena.min.x, arena.max.x), (origin.y, d.y, arena.min.y, arena.max.y)]
    {
        if dd.abs() > 1e-12 {
            let wall = if dd > 0.0 { hi } else { lo };
            let t = (wall - o) / dd;
            if t > 0.0 && t < best {
                best = t;
            }
        }
    }
    (best <= max_m).then_some(best)
}

/// A planar scan from a scanner at `origin` (world), at height `z_m`: each beam's [`cast_ray`] plus
/// `noise()`, `None` where nothing valid came back.
pub fn scan(
    spec: &LaserSpec,
    origin: &Pose2,
    z_m: f64,
    cylinders: &[Cylinder],
    arena: &Arena,
    ignore_owner: Option<usize>,
    mut noise: impl FnMut() -> f64,
) -> LaserScan {
    let ranges_m = (0..spec.beams)
        .map(|k| {
            let dir = origin.heading_rad + spec.beam_angle_rad(k);
            let hit =
                cast_ray(&origin.position(), dir, z_m, cylinders, arena, ignore_owner, spec.max_range_m)?;
            Some(hit + noise()).filter(|d| spec.is_valid_range(*d))
        })
        .collect();
    LaserScan { ranges_m }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    fn column(x: f64, y: f64, r: f64, owner: Option<usize>) -> Cylinder {
        Cylinder {
            centre: Point2::new(x, y),
            radius_m: r,
            z_bottom_m: 0.0,
            z_top_m: 1.0,
            color_rgb: [0; 3],
            owner,
        }
    }

    #[test]
    fn hits_known_objects_at_known_ranges() {
        let arena = Arena { min: Point2::new(-5.0, -5.0), max: Point2::new(5.0, 5.0) };
        let cyl = [column(3.0, 0.0, 0.5, None), column(-2.0, 0.0, 0.25, Some(1))];
        let o = Point2::origin();
        assert_abs_diff_eq!(cast_ray(&o, 0.0, 0.3, &cyl, &arena, None, 50.0).unwrap(), 2.5, epsilon = 1e-12);
        // Grazing the column at 45°: the wall at (5, 5) is 5√2 away.
        assert_abs_diff_eq!(
            cast_ray(&o, std::f64::consts::FRAC_PI_4, 0.3, &cyl, &arena, None, 50.0).unwrap(),
            50f64.sqrt(),
            epsilon = 1e-12
        );
        // A tangent-ish ray at the column's edge: offset 0.4 < r → hits at 3 − √(0.25 − 0.16)/cos.
        let dir = (0.4f64 / 3.0).atan();
        let expected = {
            let b = -3.0 * dir.cos();
            let k = 9.0 - 0.25;
            -b - (b * b - k).sqrt()
        };
        assert_abs_diff_eq!(
            cast_ray(&o, dir, 0.3, &cyl, &arena, None, 50.0).unwrap(),
            expected,
            epsilon = 1e-12
        );
        // Behind: robot 1's own body is ignored by its own sensors.
        assert_abs_diff_eq!(cast_ray(&o, std::f64::consts::PI, 0.3, &cyl, &arena, None, 50.0).unwrap(), 1.75);
        assert_abs_diff_eq!(
            cast_ray(&o, std::f64::consts::PI, 0.3, &cyl, &arena, Some(1), 50.0).unwrap(),
            5.0
        );
        // Above the column top, and beyond the maximum range.
        assert_abs_diff_eq!(cast_ray(&o, 0.0, 1.5, &cyl, &arena, None, 50.0).unwrap(), 5.0);
        assert_eq!(cast_ray(&o, 0.0, 1.5, &cyl, &arena, None, 4.0), None);
    }
}
