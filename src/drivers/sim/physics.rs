//! How a simulated robot really moves: its own motion model, not the estimator's.
//!
//! Were the truth integrated with `model::motion::arc_step` and the configured β·D_RL, the
//! estimators would be handed their own model as the world, and only the wheel-scale error would
//! make dead reckoning drift. Three differences, each a reason real dead reckoning drifts:
//! - the turn comes from the robot's *true* effective wheel base, β·D_RL × (1 + `base_error`),
//!   which its estimator does not know (it is configured with β·D_RL);
//! - in a turn the body slips sideways, outward, in proportion to its centripetal acceleration
//!   (`lateral_slip_s`: sideslip speed per m/s² of v·ω), which no wheel and no gyro measures;
//! - the motion is integrated by the midpoint rule over each physics step, not as an exact arc.

use crate::model::pose::Pose2;

/// What the body of one robot does with its wheels' speeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chassis {
    /// The true effective wheel base (m): wheel speed difference → turn rate.
    pub base_m: f64,
    /// Sideways speed (m/s, outward) per m/s² of centripetal acceleration.
    pub lateral_slip_s: f64,
}

/// A body's velocity in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyVelocity {
    pub forward_mps: f64,
    /// Positive to the left.
    pub sideways_mps: f64,
    pub yaw_rate_rad_s: f64,
}

impl Chassis {
    /// The body's velocity for wheel speeds `[left, right]` (m/s).
    pub fn velocity(&self, wheels_mps: [f64; 2]) -> BodyVelocity {
        let [vl, vr] = wheels_mps;
        let forward_mps = 0.5 * (vl + vr);
        let yaw_rate_rad_s = (vr - vl) / self.base_m;
        // Turning left (ω > 0 going forward) the centripetal acceleration points left; the tyres
        // give a little and the body slides the other way.
        let sideways_mps = -self.lateral_slip_s * forward_mps * yaw_rate_rad_s;
        BodyVelocity { forward_mps, sideways_mps, yaw_rate_rad_s }
    }
}

/// The pose after moving at `v` for `dt` seconds (midpoint rule on the heading).
pub fn integrate(pose: &Pose2, v: &BodyVelocity, dt: f64) -> Pose2 {
    let mid = pose.heading_rad + 0.5 * v.yaw_rate_rad_s * dt;
    let (s, c) = mid.sin_cos();
    Pose2::new(
        pose.x_m + (v.forward_mps * c - v.sideways_mps * s) * dt,
        pose.y_m + (v.forward_mps * s + v.sideways_mps * c) * dt,
        crate::model::angle::wrap_angle(pose.heading_rad + v.yaw_rate_rad_s * dt),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::motion::{arc_step, ArcInput};
    use std::f64::consts::PI;

    #[test]
    fn the_true_base_sets_the_turn_rate() {
        // Wheels 0.2 and 0.4 m/s on a base of 0.5 m: 0.3 m/s forward, 0.4 rad/s.
        let c = Chassis { base_m: 0.5, lateral_slip_s: 0.0 };
        let v = c.velocity([0.2, 0.4]);
        assert!((v.forward_mps - 0.3).abs() < 1e-12 && (v.yaw_rate_rad_s - 0.4).abs() < 1e-12);
        assert_eq!(v.sideways_mps, 0.0);
    }

    #[test]
    fn a_turn_slips_outward_by_the_centripetal_acceleration() {
        // 0.3 m/s and 0.4 rad/s: 0.12 m/s² to the left; 0.05 s per m/s² slides 6 mm/s to the right.
        let c = Chassis { base_m: 0.5, lateral_slip_s: 0.05 };
        assert!((c.velocity([0.2, 0.4]).sideways_mps + 0.006).abs() < 1e-12);
        // A right turn slides left. Backwards with ω < 0 the centripetal acceleration v·ω points
        // left again: it slides right.
        assert!((c.velocity([0.4, 0.2]).sideways_mps - 0.006).abs() < 1e-12);
        assert!((c.velocity([-0.2, -0.4]).sideways_mps + 0.006).abs() < 1e-12);
        // Straight, there is nothing to slip from.
        assert_eq!(c.velocity([0.3, 0.3]).sideways_mps, 0.0);
    }

    #[test]
    fn without_slip_small_steps_follow_the_exact_arc() {
        // A quarter circle of radius 0.75 m (0.3 m/s, 0.4 rad/s) in 1 ms steps: the midpoint rule
        // lands within a micrometre of the arc; a full step of it is second order in dt.
        let c = Chassis { base_m: 0.5, lateral_slip_s: 0.0 };
        let v = c.velocity([0.2, 0.4]);
        let t = 0.5 * PI / 0.4;
        let steps = (t / 1e-3).round() as usize;
        let dt = t / steps as f64;
        let mut pose = Pose2::new(1.0, -2.0, 0.3);
        for _ in 0..steps {
            pose = integrate(&pose, &v, dt);
        }
        let exact = Pose2::from_vector(&arc_step(
            &Pose2::new(1.0, -2.0, 0.3).to_vector(),
            &ArcInput { distance_m: 0.3 * t, turn_rad: 0.4 * t },
        ));
        assert!(pose.distance_to(&exact) < 1e-6, "{pose:?} against {exact:?}");
        assert!((pose.heading_rad - exact.heading_rad).abs() < 1e-9);
    }

    #[test]
    fn slip_shifts_a_turn_where_the_wheels_cannot_tell() {
        // Constant sideways speed u in the body frame while turning at ω from the origin, heading 0:
        // the position after a turn of φ is ((v sin φ + u (cos φ − 1)) / ω, (v (1 − cos φ) + u sin φ) / ω).
        // A half turn (φ = π) at 0.3 m/s, 0.4 rad/s, u = −6 mm/s ends at (−2u/ω, 2v/ω) = (0.03, 1.5):
        // 30 mm from where the wheels and the gyro put it, (0, 1.5). A full turn closes.
        let v = |slip| Chassis { base_m: 0.5, lateral_slip_s: slip }.velocity([0.2, 0.4]);
        let turn = |v: BodyVelocity, phi: f64| {
            let t = phi / 0.4;
            let steps = (t / 1e-3).round() as usize;
            (0..steps).fold(Pose2::new(0.0, 0.0, 0.0), |p, _| integrate(&p, &v, t / steps as f64))
        };
        let slipped = turn(v(0.05), PI);
        assert!((slipped.x_m - 0.03).abs() < 1e-6 && (slipped.y_m - 1.5).abs() < 1e-6, "{slipped:?}");
        let clean = turn(v(0.0), PI);
        assert!(clean.x_m.abs() < 1e-6 && (clean.y_m - 1.5).abs() < 1e-6, "{clean:?}");
        assert!(turn(v(0.05), 2.0 * PI).distance_to(&Pose2::new(0.0, 0.0, 0.0)) < 1e-6);
    }
}
