//! The simulator does not flatter the estimators: the truth turns by a wheel base they do not know,
//! and each robot steers on its own estimate, carried forward from its stamp by its own odometry.

use std::sync::{Arc, Mutex};

use super::tests::{paper, straight};
use super::world::{SimWorld, Steering};
use crate::config::Config;
use crate::model::pose::Pose2;

/// amigo-1's estimate as the test posts it: (stamp in the robot's clock, world pose).
type Slot = Arc<Mutex<Option<(i64, Pose2)>>>;

/// The world's beliefs read from a slot the test writes.
fn slot_steering() -> (Slot, Steering) {
    let slot: Slot = Arc::new(Mutex::new(None));
    let read = slot.clone();
    let steering =
        Steering::Beliefs(Arc::new(move |id| if id == "amigo-1" { *crate::sync::lock(&read) } else { None }));
    (slot, steering)
}

/// The paper scenario driven straight, its robots steering on what the test posts for amigo-1.
fn straight_world_steering_on_a_slot() -> (Config, Slot, SimWorld) {
    let mut c = paper();
    straight(&mut c);
    let (slot, steering) = slot_steering();
    let mut w = SimWorld::new(&c).unwrap();
    w.steer_on(steering);
    (c, slot, w)
}

/// amigo-1's formation point in the world frame when the leader is `s` into the course.
fn formation_point(c: &Config, w: &SimWorld, s: f64) -> Pose2 {
    let f = c.robots[1].formation;
    w.frame().world_from_surveyed(&w.course().offset_pose(s, f.ahead_m, f.left_m))
}

/// `p`'s offset from `target` in `target`'s frame: (ahead, left).
fn offset(p: &Pose2, target: &Pose2) -> (f64, f64) {
    let e = target.inverse().compose(p);
    (e.x_m, e.y_m)
}

#[test]
fn the_true_turn_is_the_true_base_s_not_the_configured_one() {
    // A member with exact wheels and gyro (no noise, no bias) and a true base 5 % wider than its
    // configured β·D_RL: the gyro's turn is the wheels' configured turn / 1.05, to rounding.
    let mut c = paper();
    let r = &mut c.robots[1];
    r.sim.wheel_scale_error = [0.0; 2];
    r.sim.base_error = 0.05;
    r.sim.gyro_initial_bias_rad_s = 0.0;
    r.sim.gyro_bias_walk = 0.0;
    r.gyro.sigma_rad_s = 0.0;
    r.odometer.wheel_speed_sigma_mps = 0.0;
    let base = r.beta * r.wheel_base_m;
    let mut w = SimWorld::new(&c).unwrap();
    w.advance_to(60_000_000_000);
    // Stopped for the last second, so that both sensors' samples cover the whole motion.
    w.set_paused(true);
    w.advance_to(61_000_000_000);
    let odo = w.take_odometer(1);
    let gyro = w.take_gyro(1);
    let period = |stamps: &[i64]| (stamps[1] - stamps[0]) as f64 * 1e-9;
    let wheels_turn: f64 = odo.iter().map(|o| (o.right_mps - o.left_mps) / base).sum::<f64>()
        * period(&odo.iter().map(|o| o.stamp_ns).collect::<Vec<_>>());
    let gyro_turn: f64 = gyro.iter().map(|g| g.yaw_rate_rad_s).sum::<f64>()
        * period(&gyro.iter().map(|g| g.stamp_ns).collect::<Vec<_>>());
    assert!(wheels_turn.abs() > 3.0, "the course turns: {wheels_turn} rad");
    let ratio = gyro_turn / wheels_turn;
    assert!((ratio - 1.0 / 1.05).abs() < 2e-3, "gyro / wheels turn {ratio}, expected {}", 1.0 / 1.05);
}

#[test]
fn a_robot_drives_where_its_estimate_says_not_where_it_is() {
    // amigo-1 believes itself 0.1 m to the left of where it is: steering its belief onto its
    // formation point puts its body 0.1 m to the right of the point.
    let (c, slot, mut w) = straight_world_steering_on_a_slot();
    let speed = c.course.speed_mps;
    for k in 1..=200 {
        let t_ns = k * 100_000_000;
        w.advance_to(t_ns);
        let truth = w.truth(1).unwrap();
        let belief = truth.compose(&Pose2::new(0.0, 0.1, 0.0));
        *crate::sync::lock(&slot) = Some((w.robot_clock_ns(1, t_ns), belief));
    }
    let (ahead, left) = offset(&w.truth(1).unwrap(), &formation_point(&c, &w, 20.0 * speed));
    assert!(
        (left + 0.1).abs() < 0.005 && ahead.abs() < 0.01,
        "{ahead:.4} ahead, {left:.4} left of its point"
    );
}

#[test]
fn a_stale_estimate_is_carried_forward_by_the_robot_s_own_odometry() {
    // An exact estimate once every 2 s (the stamp in amigo-1's own clock, 120 ms off the leader's):
    // carried forward by its odometry (2 % scale errors) it keeps the robot within 2 cm of its
    // point; steered on as it stands it would be 0.6 m behind by the time the next one came.
    let (c, slot, mut w) = straight_world_steering_on_a_slot();
    let speed = c.course.speed_mps;
    let mut worst = 0.0f64;
    for k in 1..=300 {
        let t_ns = k * 100_000_000;
        w.advance_to(t_ns);
        if k % 20 == 0 {
            *crate::sync::lock(&slot) = Some((w.robot_clock_ns(1, t_ns), w.truth(1).unwrap()));
        }
        if k > 50 {
            let point = formation_point(&c, &w, t_ns as f64 * 1e-9 * speed);
            worst = worst.max(w.truth(1).unwrap().distance_to(&point));
        }
    }
    // Measured: see the assertion's message.
    assert!(worst < 0.02, "{worst:.4} m off its formation point at worst");
}

#[test]
fn before_its_first_estimate_a_robot_drives_on_its_plan() {
    // No estimate ever, and exact odometry and gyro: amigo-1 steers its planned start, carried by
    // its odometry, onto its point. It believes it started at its plan; it really started off it
    // by C = true start ⊕ plan⁻¹ (20 mm and 2° σ), so its body follows its point moved by C, and
    // is not drawn onto the point as with the truth to steer on.
    let mut c = paper();
    straight(&mut c);
    let r = &mut c.robots[1];
    r.sim.wheel_scale_error = [0.0; 2];
    (r.sim.gyro_initial_bias_rad_s, r.sim.gyro_bias_walk) = (0.0, 0.0);
    let (_slot, steering) = slot_steering();
    let mut w = SimWorld::new(&c).unwrap();
    let f = c.robots[1].formation;
    let planned = w.frame().world_from_surveyed(&w.course().offset_pose(0.0, f.ahead_m, f.left_m));
    let correction = w.truth(1).unwrap().compose(&planned.inverse());
    let mut ideal = SimWorld::new(&c).unwrap();
    w.steer_on(steering);
    let t_s = 10.0;
    w.advance_to(10_000_000_000);
    ideal.advance_to(10_000_000_000);
    let point = formation_point(&c, &w, t_s * c.course.speed_mps);
    let expected = correction.compose(&point);
    let (on_plan, on_truth) =
        (w.truth(1).unwrap().distance_to(&expected), ideal.truth(1).unwrap().distance_to(&point));
    let off = point.distance_to(&expected);
    assert!(off > 0.01, "C moves the point by {off:.4} m (a start too close to its plan to tell)");
    assert!(
        on_plan < 0.003,
        "{on_plan:.4} m from the point moved by its start's error ({off:.4} m off the point)"
    );
    assert!(on_truth < 0.003, "steered on the truth it is on the point: {on_truth:.4} m");
}
