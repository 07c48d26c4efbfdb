//! Semantic checks of a parsed configuration: every problem is reported with the field it is in and
//! what to change, all at once, so that a user fixes a file in one pass.
//!
//! (A little over 600 lines on purpose: one pass over the whole schema in the file's order with
//! one `Checker`; split by section, every file would carry the walk's paths and helpers again.)

use std::collections::BTreeMap;

use crate::model::belief::is_symmetric_psd;
use crate::model::pose::LandmarkFrame;

use super::{Config, RobotConfig, Role, SegmentConfig, MIN_TOKEN_LEN};

/// One thing wrong with a configuration.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Problem {
    /// Dotted path of the field, e.g. `robots[1].odometer.wheel_speed_sigma_mps`.
    pub field: String,
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

#[derive(Default)]
struct Checker {
    problems: Vec<Problem>,
}

impl Checker {
    fn report(&mut self, field: impl Into<String>, message: impl Into<String>) {
        self.problems.push(Problem { field: field.into(), message: message.into() });
    }

    fn finite(&mut self, field: &str, v: f64) -> bool {
        if v.is_finite() {
            true
        } else {
            self.report(field, format!("must be a finite number, got {v}"));
            false
        }
    }

    fn positive(&mut self, field: &str, v: f64) {
        if self.finite(field, v) && v <= 0.0 {
            self.report(field, format!("must be > 0, got {v}"));
        }
    }

    fn non_negative(&mut self, field: &str, v: f64) {
        if self.finite(field, v) && v < 0.0 {
            self.report(field, format!("must be ≥ 0 (a noise σ or variance cannot be negative), got {v}"));
        }
    }

    fn probability(&mut self, field: &str, v: f64, open_top: bool) {
        let ok = v.is_finite() && v >= 0.0 && if open_top { v < 1.0 } else { v <= 1.0 };
        if !ok {
            let range = if open_top { "[0, 1)" } else { "[0, 1]" };
            self.report(field, format!("must be a probability in {range}, got {v}"));
        }
    }

    fn within(&mut self, field: &str, v: f64, lo: f64, hi: f64) {
        if self.finite(field, v) && !(lo..=hi).contains(&v) {
            self.report(field, format!("must be between {lo} and {hi}, got {v}"));
        }
    }
}

/// A robot's or landmark's id: up to 64 letters, digits, `-` and `_`.
pub(crate) fn valid_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

pub(super) fn check(config: &Config) -> Vec<Problem> {
    let mut c = Checker::default();
    let s = &config.scenario;
    if s.name.trim().is_empty() {
        c.report("scenario.name", "must not be empty");
    }
    c.positive("scenario.duration_s", s.duration_s);
    c.within("scenario.physics_step_s", s.physics_step_s, 1e-4, 0.1);
    if config.api.bind.parse::<std::net::SocketAddr>().is_err() {
        c.report(
            "api.bind",
            format!("must be an address:port such as 127.0.0.1:8080, got {:?}", config.api.bind),
        );
    }
    check_api(&mut c, &config.api);

    let w = &config.world;
    for (f, v) in [
        ("world.min_x_m", w.min_x_m),
        ("world.min_y_m", w.min_y_m),
        ("world.max_x_m", w.max_x_m),
        ("world.max_y_m", w.max_y_m),
    ] {
        c.finite(f, v);
    }
    if !(w.max_x_m > w.min_x_m && w.max_y_m > w.min_y_m) {
        c.report("world", "max_x_m/max_y_m must be greater than min_x_m/min_y_m");
    }
    check_landmarks(&mut c, config);
    check_course(&mut c, config);

    let f = &config.filter;
    c.probability("filter.gate_probability", f.gate_probability, true);
    if f.gate_probability <= 0.5 {
        c.report(
            "filter.gate_probability",
            "a gate below 0.5 rejects most good observations; use e.g. 0.997",
        );
    }
    if !(2..=100_000).contains(&f.history_depth) {
        c.report(
            "filter.history_depth",
            format!("must be between 2 and 100000 steps, got {}", f.history_depth),
        );
    }
    if !is_symmetric_psd(&f.ekf_process_noise()) {
        c.report("filter.ekf_process_noise_per_s", "must be a symmetric positive semi-definite 3×3 matrix");
    }
    c.non_negative("filter.wheel_speed_walk", f.wheel_speed_walk);
    c.within("filter.odometry_error_correlation_s", f.odometry_error_correlation_s, 1e-3, 10.0);
    c.non_negative("filter.yaw_rate_walk", f.yaw_rate_walk);
    c.positive("filter.max_observation_age_s", f.max_observation_age_s);

    let l = &config.link;
    c.non_negative("link.latency_mean_ms", l.latency_mean_ms);
    c.non_negative("link.latency_jitter_ms", l.latency_jitter_ms);
    c.probability("link.loss", l.loss, true);
    c.probability("link.reorder", l.reorder, false);

    let k = &config.clock_sync;
    if k.initial_burst == 0 {
        c.report("clock_sync.initial_burst", "must be at least 1 exchange");
    }
    c.positive("clock_sync.interval_s", k.interval_s);
    if k.window == 0 {
        c.report("clock_sync.window", "must be at least 1 exchange");
    }
    if !(k.keep_fraction > 0.0 && k.keep_fraction <= 1.0) {
        c.report("clock_sync.keep_fraction", format!("must be in (0, 1], got {}", k.keep_fraction));
    }

    let sv = &config.supervision;
    c.positive("supervision.initial_backoff_ms", sv.initial_backoff_ms);
    c.positive("supervision.max_backoff_ms", sv.max_backoff_ms);
    c.positive("supervision.window_s", sv.window_s);
    c.within("supervision.stale_periods", sv.stale_periods, 1.0, 1000.0);
    c.positive("supervision.min_stale_ms", sv.min_stale_ms);
    let m = &config.mission;
    c.within("mission.init_s", m.init_s, 0.5, 600.0);
    c.within("mission.member_heading_prior_deg", m.member_heading_prior_deg, 0.1, 180.0);
    c.non_negative("mission.relay_after_s", m.relay_after_s);
    c.within("mission.record_period_ms", m.record_period_ms, 1.0, 1000.0);
    let s = &config.safety;
    c.within("safety.stale_after_ms", s.stale_after_ms, 150.0, 10_000.0);
    c.within("safety.estimate_stale_after_ms", s.estimate_stale_after_ms, 300.0, 60_000.0);
    c.within("safety.max_position_sigma_m", s.max_position_sigma_m, 0.001, 10.0);
    c.within("safety.max_stopped_s", s.max_stopped_s, 1.0, 3600.0);

    check_robots(&mut c, config);
    c.problems.extend(super::feasible::check(config));
    c.problems.extend(super::network::check(config));
    c.problems
}

/// Each device's source must be one that can serve that kind of device, with what it needs.
fn check_devices(c: &mut Checker, p: &str, r: &RobotConfig) {
    use super::DeviceDriver as D;
    let kinds: [(&str, bool, &[D]); 6] = [
        ("odometer", true, &[D::Sim, D::Arcos]),
        ("gyro", true, &[D::Sim, D::None]),
        ("laser", r.laser.is_some(), &[D::Sim, D::Arcos, D::Scip, D::None]),
        ("camera", r.camera.is_some(), &[D::Sim, D::Video, D::None]),
        ("ptz", r.ptz.is_some(), &[D::Sim, D::Visca, D::None]),
        ("sonar", r.sonar.is_some(), &[D::Sim, D::Arcos, D::None]),
    ];
    for (name, has_section, allowed) in kinds {
        let Some(d) = r.devices.get(name) else { continue };
        let q = format!("{p}.devices.{name}");
        let names: Vec<&str> = allowed.iter().map(|a| a.as_str()).collect();
        if !allowed.contains(&d.driver) {
            c.report(
                &q,
                format!("a {name} cannot come from {:?}: use one of {}", d.driver.as_str(), names.join(", ")),
            );
            continue;
        }
        if !has_section && d.driver != D::None {
            c.report(&q, format!("the robot has no [robots.{name}] section to say what its {name} is: add one, or drop this entry"));
        }
        if let (D::Arcos, Some(l)) = (d.driver, r.laser.as_ref().filter(|_| name == "laser")) {
            // A simulator's laser is set by its field of view (whole degrees each side) and step.
            let steps = l.fov_deg / l.step_deg;
            let whole = |v: f64| (v - v.round()).abs() < 1e-6;
            if !(whole(0.5 * l.fov_deg)
                && whole(l.step_deg * 100.0)
                && whole(steps)
                && steps.round() as usize + 1 == l.beams)
            {
                c.report(&q, format!("an in-band laser needs a field of view of whole degrees each side, a step in hundredths of a degree that divides it, and beams = fov/step + 1 (got {}° / {}° with {} beams): fix [robots.laser]", l.fov_deg, l.step_deg, l.beams));
            }
        }
        if d.driver == D::Arcos && r.arcos.is_none() {
            c.report(&q, "comes from the robot's ARCOS base, but it has none: add `arcos = { address = …, platform = … }`");
        }
        // Real perception on a simulated base would sense another world than the one it moves in.
        if matches!(d.driver, D::Scip | D::Visca | D::Video) && r.arcos.is_none() {
            c.report(&q, format!("a real {name} on a simulated robot would sense another world than the one it moves in: put the robot on ARCOS too, or use \"sim\""));
        }
        let needs_address = matches!(d.driver, D::Scip | D::Visca | D::Video);
        match (&d.address, needs_address) {
            (None, true) => {
                c.report(format!("{q}.address"), format!("a {} device needs an address", d.driver.as_str()))
            }
            (Some(_), false) => {
                c.report(format!("{q}.address"), format!("a {} device takes no address", d.driver.as_str()))
            }
            (Some(a), true) => check_device_address(c, &format!("{q}.address"), d.driver, a),
            (None, false) => {}
        }
        match (&d.model, d.driver) {
            (Some(m), D::Visca) if !super::VISCA_MODELS.contains(&m.as_str()) => c.report(
                format!("{q}.model"),
                format!("must be one of {}, got {m:?}", super::VISCA_MODELS.join(", ")),
            ),
            (Some(_), D::Visca) | (None, _) => {}
            (Some(_), _) => c.report(format!("{q}.model"), "only a visca device takes a model"),
        }
        if let Some(l) = d.latency_ms {
            c.within(&format!("{q}.latency_ms"), l, 0.0, 1000.0);
        }
        if d.stamp.is_some() && d.driver != D::Scip {
            c.report(format!("{q}.stamp"), "only a scip laser takes a stamp (sensor or arrival)");
        }
    }
}

/// Tokens long enough and distinct, allowlisted devices readable.
fn check_api(c: &mut Checker, api: &super::ApiConfig) {
    use super::devices::Device;
    if api.token.as_deref().is_some_and(|t| t.len() < MIN_TOKEN_LEN) {
        c.report(
            "api.token",
            format!("must be at least {MIN_TOKEN_LEN} characters (or leave it out to have one generated)"),
        );
    }
    if api.read_token.as_deref().is_some_and(|t| t.len() < MIN_TOKEN_LEN) {
        c.report(
            "api.read_token",
            format!("must be at least {MIN_TOKEN_LEN} characters (or leave it out: no read-only token)"),
        );
    }
    if api.read_token.is_some() && api.read_token == api.token {
        c.report(
            "api.read_token",
            "must differ from api.token (the operator's): a viewer holding it could start missions",
        );
    }
    for (i, d) in api.devices.iter().enumerate() {
        match Device::parse(d) {
            None => c.report(format!("api.devices[{i}]"), format!("must be tcp://host:port, udp://host:port, serial:///dev/…, a camera (/dev/video0 or its index) or a stream URL, got {d:?}")),
            Some(Device::File(_)) => c.report(format!("api.devices[{i}]"), format!("{d:?} is a file: files are allowed by their directory, in api.media_dirs")),
            Some(_) => {}
        }
    }
    if let Some(db) = &api.db {
        if db.as_os_str().is_empty() || db.to_str().is_some_and(|p| p.ends_with('/')) {
            c.report(
                "api.db",
                format!("must be the path of a file (the mission store), got {:?}", db.display().to_string()),
            );
        }
    }
    for (key, n) in [("api.keep_missions", api.keep_missions), ("api.keep_recordings", api.keep_recordings)] {
        if n == 0 {
            c.report(key, "must be at least 1 (the mission just ended is kept)");
        }
    }
    for (i, dir) in api.media_dirs.iter().enumerate() {
        if dir.as_os_str().is_empty() || dir.components().any(|p| p == std::path::Component::ParentDir) {
            c.report(
                format!("api.media_dirs[{i}]"),
                format!("must be a directory without `..`, got {:?}", dir.display().to_string()),
            );
        }
    }
}

/// `tcp://host:port`, `udp://host:port` or a serial address, as the driver takes them (read by
/// the one parser of addresses, [`super::devices::Device::parse`]).
fn check_device_address(c: &mut Checker, field: &str, driver: super::DeviceDriver, address: &str) {
    use super::devices::Device;
    use super::DeviceDriver as D;
    let device = Device::parse(address);
    let ok = match (driver, &device) {
        (D::Scip, Some(Device::Net { scheme: "tcp", .. } | Device::Serial(_))) => true,
        (D::Visca, Some(Device::Net { scheme: "udp", .. } | Device::Serial(_))) => true,
        (D::Scip | D::Visca, _) => false,
        (D::Video, d) => d.is_some(),
        _ => true,
    };
    if !ok {
        let forms = match driver {
            D::Scip => "tcp://host:port (e.g. tcp://192.168.0.10:10940) or serial:///dev/ttyACM0?baud=115200",
            D::Visca => "udp://host:port (e.g. udp://192.168.0.100:52381) or serial:///dev/ttyUSB0?baud=9600",
            _ => "a device index (0), a device (/dev/video0), a file, an image pattern (frames/%04d.png) or a URL",
        };
        c.report(field, format!("must be {forms}, got {address:?}"));
    }
}

/// A robot on ARCOS must be the platform its factors are for, with a wheel base it can have:
/// an AmigoBot's geometry on a Pioneer (or the other way round) is metres of error per lap.
fn check_arcos_geometry(c: &mut Checker, p: &str, r: &RobotConfig, arcos: &super::ArcosPlatform) {
    use super::{ArcosPlatform as A, Platform};
    let body = match arcos {
        A::Amigo | A::AmigoSh => Platform::AmigoBot,
        A::P3at | A::P3atSh => Platform::Pioneer3At,
        A::Unknown(_) => return,
    };
    if r.platform != body && r.platform != Platform::Generic {
        c.report(
            format!("{p}.platform"),
            format!("is {} but its arcos.platform is {arcos}: make them the same robot", r.platform.as_str()),
        );
    }
    let Some(geometry) = body.geometry() else { return };
    let base_range = geometry.effective_base_m;
    let base = r.beta * r.wheel_base_m;
    if base.is_finite() && !(base >= base_range.0 && base <= base_range.1) {
        c.report(
            format!("{p}.wheel_base_m"),
            format!(
                "β·D_RL = {base:.3} m (beta {} × wheel_base_m {}) cannot be an ARCOS {arcos}, whose effective wheel base is {}–{} m: check platform, wheel_base_m and beta",
                r.beta, r.wheel_base_m, base_range.0, base_range.1
            ),
        );
    }
}

fn check_landmarks(c: &mut Checker, config: &Config) {
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, lm) in config.landmarks.iter().enumerate() {
        let p = format!("landmarks[{i}]");
        if !valid_id(&lm.id) {
            c.report(format!("{p}.id"), format!("{:?} is not a valid id (letters, digits, - and _)", lm.id));
        }
        if let Some(first) = seen.insert(&lm.id, i) {
            c.report(
                format!("{p}.id"),
                format!("duplicate landmark id {:?} (also landmarks[{first}])", lm.id),
            );
        }
        c.finite(&format!("{p}.x_m"), lm.x_m);
        c.finite(&format!("{p}.y_m"), lm.y_m);
        c.positive(&format!("{p}.radius_m"), lm.radius_m);
        c.positive(&format!("{p}.height_m"), lm.height_m);
    }
    let [a, b] = &config.world.frame_landmarks;
    let (la, lb) = (config.landmark(a), config.landmark(b));
    for (id, found) in [(a, la.is_some()), (b, lb.is_some())] {
        if !found {
            c.report("world.frame_landmarks", format!("landmark {id:?} is not defined in [[landmarks]]; the landmark frame needs both LM_A and LM_B"));
        }
    }
    if a == b {
        c.report("world.frame_landmarks", "LM_A and LM_B must be two different landmarks");
    } else if let (Some(la), Some(lb)) = (la, lb) {
        if let Err(e) = LandmarkFrame::from_landmarks(la.position(), lb.position()) {
            c.report("world.frame_landmarks", e.to_string());
        }
    }
}

fn check_course(c: &mut Checker, config: &Config) {
    let course = &config.course;
    c.finite("course.start.x_m", course.start.x_m);
    c.finite("course.start.y_m", course.start.y_m);
    c.finite("course.start.heading_deg", course.start.heading_deg);
    c.positive("course.speed_mps", course.speed_mps);
    if course.segments.is_empty() {
        c.report("course.segments", "needs at least one segment (line, arc or curve)");
    }
    for (i, seg) in course.segments.iter().enumerate() {
        let p = format!("course.segments[{i}]");
        match seg {
            SegmentConfig::Line { length_m } => c.positive(&format!("{p}.length_m"), *length_m),
            SegmentConfig::Arc { radius_m, sweep_deg } => {
                c.positive(&format!("{p}.radius_m"), *radius_m);
                if c.finite(&format!("{p}.sweep_deg"), *sweep_deg) && *sweep_deg == 0.0 {
                    c.report(format!("{p}.sweep_deg"), "must not be 0 (use a line)");
                }
            }
            SegmentConfig::Curve { length_m, start_curvature_per_m, end_curvature_per_m } => {
                c.positive(&format!("{p}.length_m"), *length_m);
                c.within(&format!("{p}.start_curvature_per_m"), *start_curvature_per_m, -10.0, 10.0);
                c.within(&format!("{p}.end_curvature_per_m"), *end_curvature_per_m, -10.0, 10.0);
            }
        }
    }
    for (i, r) in config.robots.iter().enumerate() {
        if course.speed_mps > r.max_speed_mps {
            c.report(
                "course.speed_mps",
                format!(
                    "{} m/s is faster than robots[{i}] ({:?}) can drive (max_speed_mps = {})",
                    course.speed_mps, r.id, r.max_speed_mps
                ),
            );
        }
    }
}

fn check_robots(c: &mut Checker, config: &Config) {
    if config.robots.is_empty() {
        c.report("robots", "the fleet needs at least a leader");
    }
    let leaders = config.robots.iter().filter(|r| r.role == Role::Leader).count();
    if leaders != 1 {
        c.report("robots", format!("exactly one robot must have role = \"leader\", found {leaders}"));
    }
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, r) in config.robots.iter().enumerate() {
        let p = format!("robots[{i}]");
        if !valid_id(&r.id) {
            c.report(format!("{p}.id"), format!("{:?} is not a valid id (letters, digits, - and _)", r.id));
        }
        if let Some(first) = seen.insert(&r.id, i) {
            c.report(format!("{p}.id"), format!("duplicate robot id {:?} (also robots[{first}])", r.id));
        }
        check_robot(c, &p, r);
    }
}

fn check_robot(c: &mut Checker, p: &str, r: &RobotConfig) {
    c.positive(&format!("{p}.body_radius_m"), r.body_radius_m);
    c.positive(&format!("{p}.body_height_m"), r.body_height_m);
    c.positive(&format!("{p}.wheel_base_m"), r.wheel_base_m);
    c.within(&format!("{p}.beta"), r.beta, 0.2, 10.0);
    c.within(&format!("{p}.max_speed_mps"), r.max_speed_mps, 0.01, 5.0);
    if let Some(start) = &r.start {
        c.finite(&format!("{p}.start.x_m"), start.x_m);
        c.finite(&format!("{p}.start.y_m"), start.y_m);
        c.finite(&format!("{p}.start.heading_deg"), start.heading_deg);
    }
    c.finite(&format!("{p}.formation.ahead_m"), r.formation.ahead_m);
    c.finite(&format!("{p}.formation.left_m"), r.formation.left_m);
    c.positive(&format!("{p}.odometer.rate_hz"), r.odometer.rate_hz);
    c.non_negative(&format!("{p}.odometer.wheel_speed_sigma_mps"), r.odometer.wheel_speed_sigma_mps);
    c.positive(&format!("{p}.gyro.rate_hz"), r.gyro.rate_hz);
    c.non_negative(&format!("{p}.gyro.sigma_rad_s"), r.gyro.sigma_rad_s);
    if r.odometer.wheel_speed_sigma_mps == 0.0 && r.gyro.sigma_rad_s == 0.0 {
        c.report(format!("{p}.odometer.wheel_speed_sigma_mps"), "odometer and gyro cannot both be noiseless: the Kalman filter needs a positive noise on one of them");
    }

    if let Some(a) = &r.arcos {
        let q = format!("{p}.arcos");
        use super::devices::Device;
        let reachable =
            matches!(Device::parse(&a.address), Some(Device::Net { scheme: "tcp", .. } | Device::Serial(_)));
        if !reachable {
            c.report(
                format!("{q}.address"),
                format!(
                    "must be tcp://host:port (e.g. tcp://127.0.0.1:8101) or serial:///dev/ttyS0?baud=9600, got {:?}",
                    a.address
                ),
            );
        }
        if matches!(a.platform, super::ArcosPlatform::Unknown(_)) {
            c.report(
                format!("{q}.platform"),
                format!("must be amigo, amigo-sh, p3at or p3at-sh, got {:?}", a.platform.as_str()),
            );
        }
        c.non_negative(&format!("{q}.latency_ms"), a.latency_ms);
        if a.simstat_frame == super::SimstatFrame::Scenario && !a.simstat {
            c.report(
                format!("{q}.simstat_frame"),
                "says where SIMSTAT's poses are, but simstat is off: set simstat = true or remove simstat_frame",
            );
        }
        check_arcos_geometry(c, p, r, &a.platform);
        for (name, v) in
            [("dist_conv_mm", a.dist_conv_mm), ("vel_conv", a.vel_conv), ("angle_conv_rad", a.angle_conv_rad)]
        {
            if let Some(v) = v {
                c.positive(&format!("{q}.{name}"), v);
            }
        }
    }
    check_devices(c, p, r);
    if r.role == Role::Leader {
        for (name, present) in
            [("laser", r.laser.is_some()), ("camera", r.camera.is_some()), ("ptz", r.ptz.is_some())]
        {
            if !present {
                c.report(format!("{p}.{name}"), format!("the leader needs a [robots.{name}] section: it observes landmarks and members with laser, camera and PTZ (§III.C.2)"));
            }
        }
    } else if r.target.is_none() {
        c.report(
            format!("{p}.target"),
            "a member needs a [robots.target] (its coloured column) so that the leader's camera can find it",
        );
    }
    if let Some(l) = &r.laser {
        let q = format!("{p}.laser");
        c.positive(&format!("{q}.rate_hz"), l.rate_hz);
        c.within(&format!("{q}.fov_deg"), l.fov_deg, 1.0, 360.0);
        c.within(&format!("{q}.step_deg"), l.step_deg, 0.01, 10.0);
        if l.beams < 2 {
            c.report(format!("{q}.beams"), "a scan needs at least 2 beams");
        } else if l.fov_deg.is_finite()
            && l.step_deg > 0.0
            && ((l.beams - 1) as f64 * l.step_deg - l.fov_deg).abs() > l.step_deg
        {
            c.report(
                format!("{q}.beams"),
                format!(
                    "{} beams of {}° span {:.2}°, not the {}° view: fix beams, step_deg or fov_deg",
                    l.beams,
                    l.step_deg,
                    (l.beams - 1) as f64 * l.step_deg,
                    l.fov_deg
                ),
            );
        }
        c.non_negative(&format!("{q}.min_range_m"), l.min_range_m);
        c.positive(&format!("{q}.max_range_m"), l.max_range_m);
        if l.max_range_m <= l.min_range_m {
            c.report(format!("{q}.max_range_m"), "must be greater than min_range_m");
        }
        c.non_negative(&format!("{q}.range_sigma_m"), l.range_sigma_m);
        if l.range_sigma_m == 0.0 {
            c.report(
                format!("{q}.range_sigma_m"),
                "must be > 0: the estimator weighs each laser range by it, and a noiseless range makes \
                 every observation's noise singular (none would be fused); give the scanner's σ, e.g. 0.01",
            );
        }
    }
    if let Some(cam) = &r.camera {
        let q = format!("{p}.camera");
        c.positive(&format!("{q}.rate_hz"), cam.rate_hz);
        let k = &cam.intrinsics;
        c.positive(&format!("{q}.intrinsics.fx_px"), k.fx_px);
        c.positive(&format!("{q}.intrinsics.fy_px"), k.fy_px);
        if k.width_px == 0 || k.height_px == 0 || k.width_px > 16384 || k.height_px > 16384 {
            c.report(format!("{q}.intrinsics"), "width_px and height_px must be between 1 and 16384");
        }
        c.within(&format!("{q}.intrinsics.cx_px"), k.cx_px, 0.0, k.width_px as f64);
        c.within(&format!("{q}.intrinsics.cy_px"), k.cy_px, 0.0, k.height_px as f64);
        for (name, v) in [("k1", k.k1), ("k2", k.k2), ("k3", k.k3)] {
            c.within(&format!("{q}.intrinsics.{name}"), v, -5.0, 5.0);
        }
        c.positive(&format!("{q}.height_m"), cam.height_m);
        c.non_negative(&format!("{q}.bearing_sigma_deg"), cam.bearing_sigma_deg);
        c.non_negative(&format!("{q}.detection_delay_ms"), cam.detection_delay_ms);
        c.within(&format!("{q}.readout_ms"), cam.readout_ms, 0.0, 100.0);
    }
    if let Some(ptz) = &r.ptz {
        let q = format!("{p}.ptz");
        c.positive(&format!("{q}.rate_hz"), ptz.rate_hz);
        c.within(&format!("{q}.min_pan_deg"), ptz.min_pan_deg, -180.0, 180.0);
        c.within(&format!("{q}.max_pan_deg"), ptz.max_pan_deg, -180.0, 180.0);
        if ptz.max_pan_deg <= ptz.min_pan_deg {
            c.report(format!("{q}.max_pan_deg"), "must be greater than min_pan_deg");
        }
        c.positive(&format!("{q}.max_pan_rate_deg_s"), ptz.max_pan_rate_deg_s);
        c.non_negative(&format!("{q}.pan_sigma_deg"), ptz.pan_sigma_deg);
    }
    // A bearing's σ is the camera's and the pan's together: both 0 is a noiseless bearing.
    if let (Some(cam), Some(ptz)) = (&r.camera, &r.ptz) {
        if cam.bearing_sigma_deg == 0.0 && ptz.pan_sigma_deg == 0.0 {
            c.report(
                format!("{p}.camera.bearing_sigma_deg"),
                "and ptz.pan_sigma_deg cannot both be 0: a noiseless bearing makes every observation's \
                 noise singular (none would be fused); give the calibration's σ, e.g. 0.01",
            );
        }
    }
    if let Some(s) = &r.sonar {
        let q = format!("{p}.sonar");
        c.positive(&format!("{q}.rate_hz"), s.rate_hz);
        c.within(&format!("{q}.cone_half_angle_deg"), s.cone_half_angle_deg, 0.1, 90.0);
        c.non_negative(&format!("{q}.min_range_m"), s.min_range_m);
        if !(s.max_range_m > s.min_range_m) {
            c.report(format!("{q}.max_range_m"), "must be greater than min_range_m");
        }
        c.within(&format!("{q}.range_sigma_fraction"), s.range_sigma_fraction, 0.0, 1.0);
        if s.sonars.as_ref().is_some_and(Vec::is_empty) {
            c.report(format!("{q}.sonars"), "an empty list has no sonars: remove it to use the paper's ring");
        }
    }
    if let Some(t) = &r.target {
        c.positive(&format!("{p}.target.column_radius_m"), t.column_radius_m);
        c.positive(&format!("{p}.target.column_height_m"), t.column_height_m);
    }
    let e = &r.sim;
    c.within(&format!("{p}.sim.wheel_scale_error"), e.wheel_scale_error[0], -0.5, 0.5);
    c.within(&format!("{p}.sim.wheel_scale_error"), e.wheel_scale_error[1], -0.5, 0.5);
    c.within(&format!("{p}.sim.base_error"), e.base_error, -0.5, 0.5);
    c.within(&format!("{p}.sim.lateral_slip_s"), e.lateral_slip_s, 0.0, 1.0);
    c.finite(&format!("{p}.sim.gyro_initial_bias_rad_s"), e.gyro_initial_bias_rad_s);
    c.non_negative(&format!("{p}.sim.gyro_bias_walk"), e.gyro_bias_walk);
    c.finite(&format!("{p}.sim.clock_offset_ms"), e.clock_offset_ms);
    c.within(&format!("{p}.sim.clock_drift_ppm"), e.clock_drift_ppm, -1000.0, 1000.0);
    c.within(&format!("{p}.sim.image_noise_sigma"), e.image_noise_sigma, 0.0, 64.0);
    for (field, message) in e.imaging.iter().flat_map(|i| i.problems()) {
        c.report(format!("{p}.sim.imaging.{field}"), message);
    }
    c.within(&format!("{p}.sim.start_position_sigma_m"), e.start_position_sigma_m, 0.0, 1.0);
    c.within(&format!("{p}.sim.start_heading_sigma_deg"), e.start_heading_sigma_deg, 0.0, 45.0);
}
