//! The simulator against what it claims: determinism, sensor noise as configured, ray casts and
//! rendering that agree with the model's geometry, dead reckoning that drifts with distance.

use std::sync::Arc;

use nalgebra::{Matrix3, Vector3};
use opencv::prelude::*;

use super::drivers::SimHandle;
use super::scene::cast_ray;
use super::world::SimWorld;
use crate::config::{Config, SegmentConfig};
use crate::drivers::clock::ManualClock;
use crate::drivers::Source;
use crate::model::belief::Belief;
use crate::model::motion::predict;
use crate::model::proprio::{ProprioFilter, ProprioMeasurement};

pub(super) fn paper() -> Config {
    Config::embedded_default().unwrap()
}

/// The paper scenario reduced to a straight drive along +x (steady speeds, zero true yaw rate).
pub(super) fn straight(config: &mut Config) {
    config.course.segments = vec![SegmentConfig::Line { length_m: 100.0 }];
    config.course.repeat = false;
    config.world.max_x_m = 200.0;
}

fn mean_sigma(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

#[test]
fn same_seed_same_world_different_seed_different_world() {
    let run = |seed: u64| {
        let mut c = paper();
        c.scenario.seed = seed;
        let mut w = SimWorld::new(&c).unwrap();
        w.advance_to(3_000_000_000);
        let odo = w.take_odometer(1);
        let gyro = w.take_gyro(0);
        let laser = w.take_laser(0);
        let sonar = w.take_sonar(2);
        let frames = w.take_frames(0);
        (odo, gyro, laser, sonar, frames.len(), w.truth(3).unwrap())
    };
    let a = run(7);
    let b = run(7);
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert_eq!(a.2, b.2);
    assert_eq!(a.3, b.3);
    assert_eq!(a.5, b.5);
    assert!((29..=30).contains(&a.4), "10 Hz camera over 3 s: {} frames", a.4);
    let c = run(8);
    assert_ne!(a.0, c.0);
    assert_ne!(a.1, c.1);
    assert_ne!(a.2, c.2);
}

#[test]
fn polling_order_does_not_change_samples() {
    let c = paper();
    let clock = Arc::new(ManualClock::new(0));
    let one = SimHandle::new(SimWorld::new(&c).unwrap(), clock.clone());
    let two = SimHandle::new(SimWorld::new(&c).unwrap(), clock.clone());
    let (mut odo1, mut gyro1) = (one.odometer("amigo-2").unwrap(), one.gyro("amigo-2").unwrap());
    let (mut odo2, mut gyro2) = (two.odometer("amigo-2").unwrap(), two.gyro("amigo-2").unwrap());
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for k in 0..200 {
        clock.advance(13_000_000);
        if k % 3 == 0 {
            a.extend(odo1.poll().unwrap());
        }
        b.extend(odo2.poll().unwrap());
        let _ = gyro2.poll().unwrap();
    }
    a.extend(odo1.poll().unwrap());
    let _ = gyro1.poll().unwrap();
    assert_eq!(a, b);
}

#[test]
fn odometer_and_gyro_noise_match_the_configuration() {
    let mut c = paper();
    straight(&mut c);
    c.robots[1].sim.wheel_scale_error = [0.02, -0.01];
    c.robots[1].sim.gyro_initial_bias_rad_s = 0.004;
    c.robots[1].sim.gyro_bias_walk = 0.0;
    let mut w = SimWorld::new(&c).unwrap();
    w.advance_to(5_000_000_000); // settle at cruising speed
    w.take_odometer(1);
    w.take_gyro(1);
    w.advance_to(125_000_000_000);
    let odo = w.take_odometer(1);
    let speed = c.course.speed_mps;
    let left: Vec<f64> = odo.iter().map(|s| s.left_mps - speed).collect();
    let right: Vec<f64> = odo.iter().map(|s| s.right_mps - speed).collect();
    let sigma = c.robots[1].odometer.wheel_speed_sigma_mps;
    let (ml, sl) = mean_sigma(&left);
    let (mr, sr) = mean_sigma(&right);
    // 1200 samples: the mean is within 4σ/√n of the scale error, σ within 10 %.
    let tol = 4.0 * sigma / (odo.len() as f64).sqrt();
    assert!((ml - 0.02 * speed).abs() < tol, "left mean {ml}");
    assert!((mr + 0.01 * speed).abs() < tol, "right mean {mr}");
    assert!((sl / sigma - 1.0).abs() < 0.1 && (sr / sigma - 1.0).abs() < 0.1, "σ {sl} {sr} vs {sigma}");
    let gyro: Vec<f64> = w.take_gyro(1).iter().map(|s| s.yaw_rate_rad_s).collect();
    let (mg, sg) = mean_sigma(&gyro);
    let gsigma = c.robots[1].gyro.sigma_rad_s;
    assert!((mg - 0.004).abs() < 4.0 * gsigma / (gyro.len() as f64).sqrt(), "gyro mean {mg}");
    assert!((sg / gsigma - 1.0).abs() < 0.1, "gyro σ {sg}");
}

#[test]
fn laser_and_sonar_noise_match_the_configuration() {
    let c = paper();
    let mut w = SimWorld::new(&c).unwrap();
    // Recompute each beam without noise from the logged truth of every robot at the scan time.
    w.advance_to(20_000_000_000);
    let scans = w.take_laser(0);
    let sonar = w.take_sonar(1);
    let spec = c.robots[0].laser.as_ref().unwrap().spec();
    let mount = c.robots[0].laser.as_ref().unwrap().mount.pose();
    let arena = super::scene::Arena {
        min: nalgebra::Point2::new(c.world.min_x_m, c.world.min_y_m),
        max: nalgebra::Point2::new(c.world.max_x_m, c.world.max_y_m),
    };
    let scene_at = |t: i64| {
        let mut cyl: Vec<super::scene::Cylinder> = c
            .landmarks
            .iter()
            .map(|l| super::scene::Cylinder {
                centre: l.position(),
                radius_m: l.radius_m,
                z_bottom_m: 0.0,
                z_top_m: l.height_m,
                color_rgb: l.color_rgb,
                owner: None,
            })
            .collect();
        for (i, r) in c.robots.iter().enumerate() {
            cyl.push(super::scene::Cylinder {
                centre: w.truth_at(i, t).unwrap().position(),
                radius_m: r.body_radius_m,
                z_bottom_m: 0.0,
                z_top_m: r.body_height_m,
                color_rgb: [0; 3],
                owner: Some(i),
            });
        }
        cyl
    };
    let mut errors = Vec::new();
    for s in &scans {
        let origin = w.truth_at(0, s.stamp_ns).unwrap().compose(&mount);
        let cyl = scene_at(s.stamp_ns);
        for (k, r) in s.scan.ranges_m.iter().enumerate() {
            let truth = cast_ray(
                &origin.position(),
                origin.heading_rad + spec.beam_angle_rad(k),
                0.2,
                &cyl,
                &arena,
                Some(0),
                50.0,
            );
            if let (Some(r), Some(t)) = (r, truth) {
                errors.push(r - t);
            }
        }
    }
    let (m, s) = mean_sigma(&errors);
    assert!(errors.len() > 100_000);
    assert!(m.abs() < 1e-4 && (s / spec.range_sigma_m - 1.0).abs() < 0.05, "laser error mean {m} σ {s}");
    // Sonar: the nearest echo in each cone (five rays across it), with σ = 1 % of the range.
    let sspec = c.robots[1].sonar.as_ref().unwrap().spec(c.robots[1].body_radius_m);
    let mut rel = Vec::new();
    for s in &sonar {
        let pose = w.truth_at(1, w.robots()[1].clock_to_sim_ns(s.stamp_ns)).unwrap();
        let cyl = scene_at(w.robots()[1].clock_to_sim_ns(s.stamp_ns));
        for (k, r) in s.readings.iter().map(|r| r.range_m()).enumerate() {
            let o = pose.compose(&sspec.sonars[k]);
            let h = sspec.cone_half_angle_rad;
            let truth = [-h, -0.5 * h, 0.0, 0.5 * h, h]
                .iter()
                .filter_map(|off| {
                    cast_ray(&o.position(), o.heading_rad + off, 0.15, &cyl, &arena, Some(1), 7.0)
                })
                .reduce(f64::min);
            if let (Some(r), Some(t)) = (r, truth) {
                rel.push((r - t) / t);
            }
        }
    }
    let (m, s) = mean_sigma(&rel);
    assert!(rel.len() > 1000, "{} sonar readings", rel.len());
    assert!(m.abs() < 1e-3 && (s / 0.01 - 1.0).abs() < 0.1, "sonar relative error mean {m} σ {s}");
}

#[test]
fn the_laser_sees_a_member_ahead_at_its_range() {
    let mut c = paper();
    straight(&mut c);
    // Only amigo-2, 2.4 m straight ahead of the leader.
    c.robots.retain(|r| r.id == "leader" || r.id == "amigo-2");
    let mut w = SimWorld::new(&c).unwrap();
    w.advance_to(250_000_000);
    let scan = w.take_laser(0).pop().unwrap();
    let spec = c.robots[0].laser.as_ref().unwrap().spec();
    let ahead = scan.scan.ranges_m[spec.beam_index(0.0).unwrap()].unwrap();
    let (leader, member) = (w.truth_at(0, scan.stamp_ns).unwrap(), w.truth_at(1, scan.stamp_ns).unwrap());
    let expected = leader.distance_to(&member) - c.robots[0].laser.as_ref().unwrap().mount.x_m - 0.18; // minus the mount offset and the body radius
    eprintln!("laser ahead {ahead:.4} m vs {expected:.4} m: {:.1} mm", (ahead - expected) * 1e3);
    // Measured 8.1 mm (one return, with its range noise).
    assert!((ahead - expected).abs() < 0.02, "laser {ahead} vs {expected}");
}

#[test]
fn member_samples_carry_the_member_clock() {
    let c = paper();
    let mut w = SimWorld::new(&c).unwrap();
    w.advance_to(1_000_000_000);
    let odo = w.take_odometer(1); // amigo-1: +120 ms, 30 ppm
    let last = odo.last().unwrap();
    let sim_t = w.robots()[1].clock_to_sim_ns(last.stamp_ns);
    assert_eq!(sim_t % w.step_ns(), 0, "sampled on a physics step");
    assert_eq!(last.stamp_ns - sim_t, 120_000_000 + (sim_t as f64 * 30e-6).round() as i64);
    assert_eq!(w.robot_clock_ns(1, sim_t), last.stamp_ns);
    let leader = w.take_odometer(0);
    assert_eq!(w.robot_clock_ns(0, 12_345), 12_345, "the leader's clock is the sim clock");
    // 50 Hz on 5 ms steps: every 20 ms from 20 ms + a phase of whole steps (15 ms for this seed), so
    // 35, 55, …, 995 ms: 49 samples up to 1 s, in the sim's own clock.
    let stamps: Vec<i64> = leader.iter().map(|s| s.stamp_ns).collect();
    assert!(stamps.windows(2).all(|w| w[1] - w[0] == 20_000_000), "{stamps:?}");
    assert_eq!((stamps.len(), stamps[0], stamps[stamps.len() - 1]), (49, 35_000_000, 995_000_000));
}

#[test]
fn a_camera_polled_late_hands_over_its_newest_frame_and_says_how_many_it_skipped() {
    let c = paper();
    let clock = Arc::new(ManualClock::new(0));
    let sim = SimHandle::new(SimWorld::new(&c).unwrap(), clock.clone());
    let mut camera = sim.camera("leader").unwrap();
    let period_ns = (1e9 / c.robots[0].camera.as_ref().unwrap().rate_hz).round() as i64;
    // Ten periods late: one frame, the newest, and nine (or ten) skipped.
    clock.set(10 * period_ns + period_ns / 2);
    let frames = camera.poll().unwrap();
    assert_eq!(frames.len(), 1);
    assert!(frames[0].stamp_ns > 9 * period_ns && frames[0].stamp_ns <= 10 * period_ns + period_ns / 2);
    let first = camera.notices();
    assert_eq!(first.len(), 1, "{first:?}");
    let skipped: u64 = first[0].split(' ').next().unwrap().parse().unwrap();
    assert!((9..=10).contains(&skipped), "{first:?}");
    assert_eq!(camera.notices(), Vec::<String>::new(), "told once");
    // Polled in time: nothing skipped, nothing said.
    clock.set(11 * period_ns + period_ns / 2);
    assert_eq!(camera.poll().unwrap().len(), 1);
    assert_eq!(camera.notices(), Vec::<String>::new());
    // Late again by as many: the count has doubled, so it is told again.
    clock.set(22 * period_ns + period_ns / 2);
    assert_eq!(camera.poll().unwrap().len(), 1);
    assert_eq!(camera.notices().len(), 1);
}

#[test]
fn the_camera_sees_a_member_where_the_model_projects_it() {
    let mut c = paper();
    straight(&mut c);
    c.robots.retain(|r| r.id == "leader" || r.id == "amigo-2");
    c.robots[0].sim.image_noise_sigma = 0.0;
    let clock = Arc::new(ManualClock::new(0));
    let sim = SimHandle::new(SimWorld::new(&c).unwrap(), clock.clone());
    let mut camera = sim.camera("leader").unwrap();
    clock.set(250_000_000);
    let frame = camera.poll().unwrap().pop().unwrap();
    // The robots are still accelerating: take the camera pose and the member at the frame's time.
    let (pose, member) = {
        let w = sim.lock();
        let cam_mount = c.robots[0].camera.as_ref().unwrap().mount.pose();
        let leader = w.truth_at(0, frame.stamp_ns).unwrap();
        let pose = crate::model::camera::CameraPose {
            world_from_camera: leader.compose(&cam_mount),
            height_m: w.camera_pose(0).unwrap().height_m,
        };
        (pose, w.truth_at(1, frame.stamp_ns).unwrap())
    };
    let k = c.robots[0].camera.as_ref().unwrap().intrinsics;
    // The red column of amigo-2 … is green: find the column of green pixels at its mid height.
    let mid = pose.camera_from_world(&Vector3::new(member.x_m, member.y_m, 0.25 + 0.175));
    let px = k.project(&mid).unwrap();
    let row = px.y.round() as i32;
    let greens: Vec<i32> = (0..frame.image.cols())
        .filter(|&u| {
            let p = frame.image.at_2d::<opencv::core::Vec3b>(row, u).unwrap();
            p[1] > 150 && p[0] < 80 && p[2] < 80
        })
        .collect();
    assert!(!greens.is_empty(), "the member's column is in the frame");
    let centre = 0.5 * (*greens.first().unwrap() as f64 + *greens.last().unwrap() as f64);
    // Measured 0.02 px off (319.5 against 319.48); the centre of whole pixel columns moves in
    // half-pixel steps, so half a pixel is what a correct renderer can be off by.
    assert!((centre - px.x).abs() <= 0.5, "rendered at {centre}, projected at {}", px.x);
}

#[test]
fn dead_reckoning_error_grows_with_distance() {
    let c = paper();
    let mut w = SimWorld::new(&c).unwrap();
    let r = &c.robots[1];
    let mut kf = ProprioFilter::new(r.proprio_params(&c.filter), 0.05);
    let mut belief = Belief::new(w.truth(1).unwrap(), Matrix3::zeros());
    let mut last_ns = 0;
    let mut errors = Vec::new();
    let q = Matrix3::from_diagonal(&Vector3::new(1e-8, 1e-8, 1e-8));
    for checkpoint_s in (1..=12).map(|k| k * 10) {
        w.advance_to(checkpoint_s * 1_000_000_000);
        let gyro = w.take_gyro(1);
        for o in w.take_odometer(1) {
            // Fuse each odometer sample with the gyro samples of its interval (averaged).
            let rates: Vec<f64> = gyro
                .iter()
                .filter(|g| g.stamp_ns > o.stamp_ns - 100_000_000 && g.stamp_ns <= o.stamp_ns)
                .map(|g| g.yaw_rate_rad_s)
                .collect();
            let yaw = (!rates.is_empty()).then(|| rates.iter().sum::<f64>() / rates.len() as f64);
            let dt = (o.stamp_ns - last_ns.max(o.stamp_ns - 100_000_000)) as f64 * 1e-9;
            last_ns = o.stamp_ns;
            let u = kf
                .step(
                    dt.max(1e-3),
                    &ProprioMeasurement {
                        wheel_speeds_mps: Some((o.left_mps, o.right_mps)),
                        yaw_rate_rad_s: yaw,
                    },
                )
                .unwrap();
            belief = predict(&belief, &u, &q);
        }
        let truth = w.truth(1).unwrap();
        errors.push((w.path_length_m(1), belief.pose().distance_to(&truth)));
    }
    // The paper's BR curves: error accumulates with the distance travelled (on a closed course part
    // of it cancels around a lap, so compare thirds of the run, not single points).
    let third = |k: usize| errors[4 * k..4 * k + 4].iter().map(|e| e.1).sum::<f64>() / 4.0;
    assert!(third(2) > third(1) && third(1) > third(0), "{errors:?}");
    assert!(third(2) > 3.0 * third(0), "{errors:?}");
    let (dist, err) = errors[11];
    assert!(err > 0.3, "after {dist:.0} m dead reckoning is off by {err:.2} m");
}

#[test]
fn blockage_scenario_hides_the_far_member_on_the_straights() {
    use crate::model::blockage::{first_occluder, Disc};
    let c =
        Config::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/blockage.toml")).unwrap();
    let mut w = SimWorld::new(&c).unwrap();
    let (mut hidden, mut visible) = (0, 0);
    for k in 1..=1200 {
        w.advance_to(k * 100_000_000);
        let (r1, r2, r3) = (w.truth(0).unwrap(), w.truth(1).unwrap(), w.truth(2).unwrap());
        let discs = [Disc { centre: r2.position(), radius_m: c.robots[1].body_radius_m }];
        if first_occluder(&r1.position(), &r3.position(), &discs).is_some() {
            hidden += 1;
        } else {
            visible += 1;
        }
    }
    // Hidden for long stretches, visible on the curves.
    assert!(hidden > 300 && visible > 300, "hidden {hidden} / visible {visible} of 1200 instants");
    let end = w.course().end();
    assert!((end.x_m - 0.0).abs() < 1e-6 && (end.y_m + 2.0).abs() < 1e-6, "course closes: ends at {end:?}");
}

#[test]
fn large_scenario_runs() {
    let c =
        Config::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/large.toml")).unwrap();
    assert_eq!(c.members().len(), 12);
    let mut w = SimWorld::new(&c).unwrap();
    w.advance_to(10_000_000_000);
    // Every member keeps its formation point within a few millimetres.
    for (i, r) in c.robots.iter().enumerate().skip(1) {
        let s = 10.0 * c.course.speed_mps;
        let target = w.frame().world_from_surveyed(&c.course.course().offset_pose(
            s,
            r.formation.ahead_m,
            r.formation.left_m,
        ));
        let err = w.truth(i).unwrap().distance_to(&target);
        eprintln!("{} is {:.1} mm off its formation point", r.id, err * 1e3);
        // Measured 0.0–6.8 mm (amigo-06 the worst).
        assert!(err < 0.015, "{} is {err:.3} m off its formation point", r.id);
    }
}

#[test]
fn robots_hold_still_until_released_and_start_off_their_plan() {
    let c = paper();
    let mut w = SimWorld::new(&c).unwrap();
    w.hold_until(2_000_000_000);
    let start = w.truth(1).unwrap();
    let f = c.robots[1].formation;
    let planned = c.course.course().offset_pose(0.0, f.ahead_m, f.left_m);
    assert!(start.distance_to(&planned) > 1e-4, "the true start is not the plan");
    // 5σ of the configured 20 mm placement error (its spread is checked over seeds below).
    assert!(start.distance_to(&planned) < 0.1);
    w.advance_to(2_000_000_000);
    assert_eq!(w.truth(1).unwrap(), start, "still during the hold");
    assert!(w.take_odometer(1).iter().all(|o| o.left_mps.abs() < 0.05), "only noise while still");
    w.advance_to(4_000_000_000);
    assert!(w.truth(1).unwrap().distance_to(&start) > 0.3, "moving after it");
}

#[test]
fn true_starts_scatter_around_the_plan_with_the_configured_spread() {
    // Over 400 seeds, each robot's start offset from its plan (in the planned frame) has zero
    // mean and the configured σ: 20 mm in x and y, 2° in heading. The σ estimate from 400
    // samples has a relative standard error of 1/√800 ≈ 3.5 %: 12 % is over 3 of them. Measured
    // σ 20.4 / 19.7 mm and 1.97°, means under 1.3 mm and 0.07°.
    let mut c = paper();
    let (mut dx, mut dy, mut dh) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 1..=400 {
        c.scenario.seed = seed;
        let w = SimWorld::new(&c).unwrap();
        let f = c.robots[1].formation;
        let planned = c.course.course().offset_pose(0.0, f.ahead_m, f.left_m);
        let offset = planned.inverse().compose(&w.truth(1).unwrap());
        dx.push(offset.x_m);
        dy.push(offset.y_m);
        dh.push(crate::model::angle::wrap_angle(offset.heading_rad));
    }
    let stats = |v: &[f64]| {
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
    };
    let sigma = c.robots[1].sim.start_position_sigma_m;
    let sigma_h = c.robots[1].sim.start_heading_sigma_deg.to_radians();
    for (name, v, s) in [("x", &dx, sigma), ("y", &dy, sigma), ("heading", &dh, sigma_h)] {
        let (m, sd) = stats(v);
        assert!(m.abs() < 4.0 * s / 20.0, "{name}: mean {m}");
        assert!((sd / s - 1.0).abs() < 0.12, "{name}: σ {sd} vs {s}");
    }
}

#[test]
fn commanded_pan_moves_the_camera() {
    use crate::drivers::{CommandedPtz, PanCommand};
    let c = paper();
    let clock = Arc::new(ManualClock::new(0));
    let sim = SimHandle::new(SimWorld::new(&c).unwrap(), clock.clone());
    sim.lock().hold_until(10_000_000_000);
    let cmd: PanCommand = Arc::new(std::sync::Mutex::new(Some(1.0)));
    let mut ptz = CommandedPtz { inner: Box::new(sim.ptz("leader").unwrap()), command: cmd.clone() };
    let _ = ptz.poll().unwrap();
    clock.set(2_000_000_000);
    let pans = ptz.poll().unwrap();
    let last = pans.last().unwrap().pan_rad;
    // Measured 1.0000324 (the reading's noise): settled, not still on its way (was < 0.01).
    assert!((last - 1.0).abs() < 1e-4, "pan {last} after 2 s toward 1 rad");
}

/// The leader's estimator on simulated odometry and gyro, with landmark range/bearing observations
/// made from the truth (σ as configured) every 200 ms and delivered 50 ms late: the error must stay
/// at the observation noise level. This checks the estimator alone, without detection.
#[test]
fn leader_estimator_with_ideal_landmark_observations_stays_precise() {
    use crate::model::estimator::RobotEstimator;
    use crate::model::observation::{Observation, RangeBearingToPoint};
    use nalgebra::{Matrix2, Point2};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let c = paper();
    let mut w = SimWorld::new(&c).unwrap();
    w.hold_until(4_000_000_000); // the initialization phase: standing still
    let leader = &c.robots[0];
    let mut e = RobotEstimator::new(leader.estimator_params(&c.filter));
    e.initialize(
        0,
        Belief::new(w.truth(0).unwrap(), Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4))),
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (nr, nb) = (Normal::new(0.0, 0.014).unwrap(), Normal::new(0.0, 0.054f64.to_radians()).unwrap());
    let landmarks = [Point2::new(0.0, 0.0), Point2::new(4.0, 0.0)];
    let mut pending: Vec<(i64, Observation)> = Vec::new();
    let mut worst: f64 = 0.0;
    for k in 1..=600 {
        let t = k * 100_000_000;
        w.advance_to(t);
        for g in w.take_gyro(0) {
            e.on_gyro(g.stamp_ns, g.yaw_rate_rad_s).unwrap();
        }
        for o in w.take_odometer(0) {
            e.on_odometer(o.stamp_ns, o.left_mps, o.right_mps).unwrap();
        }
        for (stamp, obs) in pending.drain(..) {
            let _ = e.apply_or_hold(stamp, obs);
        }
        if k % 2 == 0 {
            let truth = w.truth(0).unwrap();
            for l in landmarks {
                let (r, b) = truth.range_bearing_to(&l);
                if b.abs() < 95f64.to_radians() {
                    pending.push((
                        t,
                        Observation::RangeBearing(RangeBearingToPoint {
                            point: l,
                            point_cov: Matrix2::zeros(),
                            range_m: r + nr.sample(&mut rng),
                            bearing_rad: b + nb.sample(&mut rng),
                            cov: Matrix2::new(0.014f64.powi(2), 0.0, 0.0, 0.054f64.to_radians().powi(2)),
                        }),
                    ));
                }
            }
        }
        if k > 50 {
            let (stamp, b) = e.belief().unwrap();
            let tr = w.truth_at(0, stamp).unwrap();
            let err = b.pose().distance_to(&tr);
            worst = worst.max(err);
            if k % 25 == 0 {
                println!(
                    "t={:.1} err={:.1}mm dth={:.2}deg sth={:.2}deg v={:?} counters={:?}",
                    t as f64 * 1e-9,
                    err * 1e3,
                    crate::model::angle::wrap_angle(b.mean.z - tr.heading_rad).to_degrees(),
                    b.cov[(2, 2)].sqrt().to_degrees(),
                    e.proprio_state(),
                    e.counters().rejected
                );
            }
        }
    }
    let c2 = e.counters();
    eprintln!("worst error {:.1} mm", worst * 1e3);
    // Measured 14.0 mm.
    assert!(worst < 0.03, "worst error {worst:.3} m; counters {c2:?}");
}

#[test]
fn ptz_and_camera_noise_match_the_configuration() {
    use opencv::core::{self as cv, Mat};
    let c = paper();
    let mut w = SimWorld::new(&c).unwrap();
    w.hold_until(100_000_000_000);
    w.advance_to(20_000_000_000);
    // The pan at rest reads 0 with the configured σ.
    let pans: Vec<f64> = w.take_pan(0).iter().map(|p| p.pan_rad).collect();
    let (m, s) = mean_sigma(&pans);
    let sigma = c.robots[0].ptz.as_ref().unwrap().pan_sigma_deg.to_radians();
    assert!(pans.len() > 900);
    assert!(
        m.abs() < 4.0 * sigma / (pans.len() as f64).sqrt() && (s / sigma - 1.0).abs() < 0.1,
        "pan mean {m} σ {s}"
    );
    // Pixel noise: a frame against the same frame rendered without noise.
    let frame = w.take_frames(0).pop().unwrap();
    let noisy = super::render::render(&frame.scene).unwrap();
    let clean =
        super::render::render(&super::render::RenderScene { noise_sigma: 0.0, ..frame.scene.clone() })
            .unwrap();
    let (mut a, mut b) = (Mat::default(), Mat::default());
    noisy.convert_to(&mut a, cv::CV_32F, 1.0, 0.0).unwrap();
    clean.convert_to(&mut b, cv::CV_32F, 1.0, 0.0).unwrap();
    let mut d = Mat::default();
    cv::subtract(&a, &b, &mut d, &cv::no_array(), -1).unwrap();
    let (mut mean, mut std) = (cv::Scalar::default(), cv::Scalar::default());
    cv::mean_std_dev(&d, &mut mean, &mut std, &cv::no_array()).unwrap();
    let want = c.robots[0].sim.image_noise_sigma;
    for ch in 0..3 {
        assert!(mean[ch].abs() < 0.05, "channel {ch} mean {}", mean[ch]);
        // Rounding to 8 bits adds 1/12 of a level² of variance.
        let expected = (want * want + 1.0 / 12.0).sqrt();
        assert!((std[ch] / expected - 1.0).abs() < 0.05, "channel {ch} σ {} vs {expected}", std[ch]);
    }
}
