//! What the emulated scanner sees: round posts in front of a far wall (a circle around the
//! scanner), or any function of the bearing.

use std::sync::Arc;

/// A round post, centred at (x, y) in the scanner frame (x ahead, y to the left), metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
}

impl Circle {
    /// Distance along the ray at `angle_rad` from the origin to the post's near side; `None` if
    /// the ray misses it or the scanner is inside it.
    pub fn hit_m(&self, angle_rad: f64) -> Option<f64> {
        let (dx, dy) = (angle_rad.cos(), angle_rad.sin());
        let along = dx * self.x_m + dy * self.y_m;
        let centre_sq = self.x_m * self.x_m + self.y_m * self.y_m;
        let disc = along * along - (centre_sq - self.radius_m * self.radius_m);
        let t = along - disc.sqrt();
        (disc >= 0.0 && centre_sq > self.radius_m * self.radius_m && t > 0.0).then_some(t)
    }
}

/// A range for every bearing (scanner frame, counter-clockwise, 0 ahead), `None` for no return.
#[derive(Clone)]
pub enum Scene {
    Circles { circles: Vec<Circle>, far_wall_m: Option<f64> },
    Function(Arc<dyn Fn(f64) -> Option<f64> + Send + Sync>),
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scene::Circles { circles, far_wall_m } => {
                f.debug_struct("Circles").field("circles", circles).field("far_wall_m", far_wall_m).finish()
            }
            Scene::Function(_) => f.write_str("Function(..)"),
        }
    }
}

impl Scene {
    /// Nothing but a wall all round at `range_m`.
    pub fn wall(range_m: f64) -> Scene {
        Scene::Circles { circles: Vec::new(), far_wall_m: Some(range_m) }
    }

    /// Two posts (one ahead-left, one right) in a room whose wall is at `wall_m`.
    pub fn posts(wall_m: f64) -> Scene {
        let post = |x_m, y_m| Circle { x_m, y_m, radius_m: 0.1 };
        Scene::Circles {
            circles: vec![post(0.4 * wall_m, 0.2 * wall_m), post(0.3 * wall_m, -0.3 * wall_m)],
            far_wall_m: Some(wall_m),
        }
    }

    pub fn range_m(&self, angle_rad: f64) -> Option<f64> {
        match self {
            Scene::Circles { circles, far_wall_m } => {
                circles.iter().filter_map(|c| c.hit_m(angle_rad)).chain(*far_wall_m).reduce(f64::min)
            }
            Scene::Function(f) => f(angle_rad),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_the_near_side_of_posts_and_else_the_wall() {
        let scene = Scene::Circles {
            circles: vec![Circle { x_m: 2.0, y_m: 0.0, radius_m: 0.5 }],
            far_wall_m: Some(5.0),
        };
        assert!((scene.range_m(0.0).unwrap() - 1.5).abs() < 1e-12);
        assert_eq!(scene.range_m(1.0), Some(5.0));
        assert_eq!(scene.range_m(std::f64::consts::PI), Some(5.0));
        let behind = Circle { x_m: -2.0, y_m: 0.0, radius_m: 0.5 };
        assert_eq!(behind.hit_m(0.0), None);
        let around = Circle { x_m: 0.1, y_m: 0.0, radius_m: 0.5 };
        assert_eq!(around.hit_m(0.0), None);
        let f = Scene::Function(Arc::new(|a: f64| (a > 0.0).then_some(1.0)));
        assert_eq!((f.range_m(0.5), f.range_m(-0.5)), (Some(1.0), None));
    }
}
