//! Checks that a well-formed configuration can work: colours the detector can tell apart under
//! the configured image noise, bodies and wheel bases that fit their platform, and a leader that
//! can sight both frame landmarks from its start pose. (Field-by-field checks are in `validate.rs`.)

use crate::model::angle::wrap_angle;
use crate::vision::detect::{detectable, hue_distance, hue_of, hue_separation_needed};
use crate::vision::twin::max_detection_range_m;

use super::validate::Problem;
use super::{ArcosPlatform, Config, RobotConfig, Role};

pub(super) fn check(config: &Config) -> Vec<Problem> {
    let mut problems = Vec::new();
    check_colours(&mut problems, config);
    for (i, r) in config.robots.iter().enumerate() {
        check_geometry(&mut problems, &format!("robots[{i}]"), r);
    }
    check_leader_view(&mut problems, config);
    problems
}

fn report(problems: &mut Vec<Problem>, field: impl Into<String>, message: impl Into<String>) {
    problems.push(Problem { field: field.into(), message: message.into() });
}

/// Every colour the leader's camera looks for (landmarks' and members' targets) must be
/// detectable, and each pair far enough apart in hue (the rule is `vision::detect`'s), under the
/// leader's image noise.
fn check_colours(problems: &mut Vec<Problem>, config: &Config) {
    let sigma = config.leader().map_or(0.0, |l| l.sim.image_noise_sigma);
    if !(sigma.is_finite() && sigma >= 0.0) {
        return; // reported with its field
    }
    let mut colours: Vec<(String, String, [u8; 3])> = Vec::new();
    for (i, lm) in config.landmarks.iter().enumerate() {
        colours.push((
            format!("landmarks[{i}].color_rgb"),
            format!("landmark {}'s colour", lm.id),
            lm.color_rgb,
        ));
    }
    for (i, r) in config.robots.iter().enumerate() {
        if let (Role::Member, Some(t)) = (r.role, &r.target) {
            colours.push((
                format!("robots[{i}].target.color_rgb"),
                format!("{}'s target", r.id),
                t.color_rgb,
            ));
        }
    }
    for (field, who, rgb) in &colours {
        if let Err(why) = detectable(*rgb, sigma) {
            report(
                problems,
                field,
                format!("the detector cannot find {who} {rgb:?} with image noise σ {sigma}: {why}"),
            );
        }
    }
    for (j, (field, who_b, b)) in colours.iter().enumerate() {
        for (_, who_a, a) in &colours[..j] {
            let (ha, hb) = (hue_of(*a), hue_of(*b));
            let apart = hue_distance(ha, hb);
            let needed = hue_separation_needed(*a, *b, sigma);
            if apart < needed {
                report(
                    problems,
                    field,
                    format!(
                        "{who_a} {a:?} (hue {ha:.1}) and {who_b} {b:?} (hue {hb:.1}) are {apart:.1} hue units apart; the detector needs ≥ {needed:.1} with image noise σ {sigma}: choose colours further apart (fleetloc::vision::detect::PALETTE lists ten that work)"
                    ),
                );
            }
        }
    }
}

/// A robot's body radius must be one its platform can have, and so must its effective wheel base
/// (β·D_RL) unless the robot is on a known ARCOS base, whose check (`validate.rs`) covers it.
fn check_geometry(problems: &mut Vec<Problem>, p: &str, r: &RobotConfig) {
    let Some(g) = r.platform.geometry() else { return };
    let name = r.platform.as_str();
    let (lo, hi) = g.body_radius_m;
    if r.body_radius_m.is_finite() && !(lo..=hi).contains(&r.body_radius_m) {
        report(
            problems,
            format!("{p}.body_radius_m"),
            format!(
                "{} m is not the body radius of platform {name}, which (with what it carries) is {lo}–{hi} m: check platform and body_radius_m (or use platform = \"generic\")",
                r.body_radius_m
            ),
        );
    }
    if r.arcos.as_ref().is_some_and(|a| !matches!(a.platform, ArcosPlatform::Unknown(_))) {
        return;
    }
    let (lo, hi) = g.effective_base_m;
    let base = r.beta * r.wheel_base_m;
    if base.is_finite() && !(lo..=hi).contains(&base) {
        report(
            problems,
            format!("{p}.wheel_base_m"),
            format!(
                "β·D_RL = {base:.3} m (beta {} × wheel_base_m {}) cannot be platform {name}'s, whose effective wheel base is {lo}–{hi} m: check platform, wheel_base_m and beta (or use platform = \"generic\")",
                r.beta, r.wheel_base_m
            ),
        );
    }
}

/// The leader fixes itself by ranging and sighting both frame landmarks (§III.C.2b): from its
/// start pose each must be within the camera's reach (pan range plus half the field of view each
/// side), within the laser's field of view and range, and near enough for the detector to measure
/// its column.
fn check_leader_view(problems: &mut Vec<Problem>, config: &Config) {
    let Some((i, leader)) = config.robots.iter().enumerate().find(|(_, r)| r.role == Role::Leader) else {
        return;
    };
    let (Some(cam), Some(ptz), Some(laser)) = (&leader.camera, &leader.ptz, &leader.laser) else {
        return; // reported by validate.rs
    };
    let (field, start) = match &leader.start {
        Some(s) => (format!("robots[{i}].start"), *s),
        None => ("course.start".to_owned(), config.course.start),
    };
    let robot = start.pose();
    let camera = robot.compose(&cam.mount.pose());
    let laser_pose = robot.compose(&laser.mount.pose());
    let k = &cam.intrinsics;
    // The view's edges at the principal row (through the lens's distortion where it is invertible).
    let edge =
        |u: f64, fallback: f64| k.bearing_of_pixel(&nalgebra::Point2::new(u, k.cy_px)).unwrap_or(fallback);
    let left = edge(0.0, (k.cx_px / k.fx_px).atan());
    let right = edge(k.width_px as f64, -((k.width_px as f64 - k.cx_px) / k.fx_px).atan());
    let (reach_lo, reach_hi) = (ptz.min_pan_deg.to_radians() + right, ptz.max_pan_deg.to_radians() + left);
    let all_round = reach_hi - reach_lo >= std::f64::consts::TAU;
    let values =
        [start.x_m, start.y_m, start.heading_deg, reach_lo, reach_hi, laser.fov_deg, laser.max_range_m];
    if !values.iter().all(|v| v.is_finite()) {
        return; // reported with its field
    }
    for id in &config.world.frame_landmarks {
        let Some(lm) = config.landmark(id) else { continue };
        let (range, bearing) = camera.range_bearing_to(&lm.position());
        let mut why = Vec::new();
        // The bearing, as a pan angle of the unit, is inside the reach (either way round).
        let reachable = all_round
            || [bearing, bearing - std::f64::consts::TAU, bearing + std::f64::consts::TAU]
                .iter()
                .any(|b| (reach_lo..=reach_hi).contains(b));
        if !reachable {
            why.push(format!(
                "it is {:.0}° from the camera's pan zero, beyond its reach of {:.0}°…{:.0}° (PTZ pan range plus half the view)",
                bearing.to_degrees(),
                reach_lo.to_degrees(),
                reach_hi.to_degrees()
            ));
        }
        let seen_to = max_detection_range_m(lm.radius_m, k.fx_px);
        if lm.radius_m > 0.0 && k.fx_px > 0.0 && range > seen_to {
            why.push(format!(
                "it is {range:.1} m from the camera, beyond the {seen_to:.1} m at which its {} m column is still wide enough to measure",
                lm.radius_m
            ));
        }
        let (laser_range, laser_bearing) = laser_pose.range_bearing_to(&lm.position());
        if wrap_angle(laser_bearing).abs() > 0.5 * laser.fov_deg.to_radians() {
            why.push(format!(
                "it is {:.0}° off the laser's axis, outside its {}° view (no range)",
                laser_bearing.to_degrees(),
                laser.fov_deg
            ));
        }
        if laser_range > laser.max_range_m || laser_range < laser.min_range_m {
            why.push(format!(
                "it is {laser_range:.1} m from the laser, outside its {}–{} m range",
                laser.min_range_m, laser.max_range_m
            ));
        }
        if !why.is_empty() {
            report(
                problems,
                &field,
                format!(
                    "the leader cannot sight landmark {id} from its start pose ({}, {}, {}°), and needs both frame landmarks for its fix: {}; move the start pose or the landmark, or widen the camera's pan range or the laser's view",
                    start.x_m,
                    start.y_m,
                    start.heading_deg,
                    why.join("; ")
                ),
            );
        }
    }
}
