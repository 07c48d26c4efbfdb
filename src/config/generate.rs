//! The scenario generator: a valid random scenario from a seed (landmarks, a closed course, a
//! formation, colours, sensor noise, link and clocks), varied from the paper's, for tests and for
//! `fleetloc scenario generate`.
//!
//! (Over 600 lines with its property tests: the geometry the generator promises is checked next to
//! the code that builds it.)
//!
//! Every scenario starts as `config/paper.toml` and changes what the paper fixed: the landmarks'
//! spacing and colours, the course (a rounded rectangle around or beside the landmarks, with
//! S-bends, driven either way round, at any orientation), the number of members and their
//! formation, the noise of every sensor, the link and the members' clocks. A candidate is kept
//! only when its geometry works for the whole formation (see [`geometry_problems`]) and it passes
//! [`Config::problems`]; otherwise the next candidate is drawn from the same seeded stream, so
//! that a seed always gives the same scenario.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Config, ConfigError, FormationConfig, PoseConfig, RobotConfig, Role, SegmentConfig};
use crate::model::angle::wrap_angle;
use crate::model::blockage::{first_occluder, Disc};
use crate::model::pose::Pose2;
use crate::vision::detect::PALETTE;

/// Most members a generated scenario has (two palette colours go to the landmarks).
pub const MAX_MEMBERS: usize = 8;
/// Range of the factor applied to every sensor noise of the paper's.
pub const NOISE_SCALE: (f64, f64) = (1.0, 2.0);
/// Range of the distance between the two landmarks.
pub const LANDMARK_SPACING_M: (f64, f64) = (2.5, 6.0);
/// Range of the link's mean latency.
pub const LATENCY_MEAN_MS: (f64, f64) = (10.0, 60.0);
/// Highest message loss probability.
pub const MAX_LOSS: f64 = 0.05;
/// Highest reorder probability.
pub const MAX_REORDER: f64 = 0.02;
/// Largest member clock offset from the leader's (either sign).
pub const MAX_CLOCK_OFFSET_MS: f64 = 2000.0;
/// Largest member clock drift (either sign).
pub const MAX_CLOCK_DRIFT_PPM: f64 = 60.0;
/// Largest error of a robot's true effective wheel base against its configured one (either sign).
pub const MAX_BASE_ERROR: f64 = 0.03;
/// Largest slip in turns (outward m/s per m/s² of centripetal acceleration).
pub const MAX_LATERAL_SLIP_S: f64 = 0.03;
/// Distance kept between any robot's body and a landmark column, at every point of the lap.
pub const LANDMARK_CLEARANCE_M: f64 = 0.25;
/// Distance kept between any two robots' bodies, at every point of the lap.
pub const ROBOT_CLEARANCE_M: f64 = 0.15;
/// Distance kept between any robot's body and the world's walls.
pub const WALL_CLEARANCE_M: f64 = 0.4;
/// Smallest turning radius of a member's own path (its offset from the leader's course).
pub const MIN_MEMBER_RADIUS_M: f64 = 0.3;
/// Fraction of the lap each member spends where the leader's laser and camera can see it
/// (not counting bodies in between: being hidden behind another member at times is allowed).
pub const MIN_VISIBLE_FRACTION: f64 = 0.8;
/// Farthest a member may be from the leader to count as observable (its target stays a few
/// pixels wide in the camera).
pub const MAX_OBSERVATION_RANGE_M: f64 = 6.0;
/// Smallest angle between the two landmarks as the leader sees them from its start.
pub const MIN_LANDMARK_SEPARATION_DEG: f64 = 15.0;
/// Spacing of the lap samples the geometry is checked at.
const SAMPLE_STEP_M: f64 = 0.05;
/// Candidates drawn before giving up (a seed that needs more than a few dozen is unusual).
const MAX_ATTEMPTS: usize = 5000;

/// What the caller fixes; everything else is drawn from the seed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GenerateOptions {
    /// Number of members (1–8); random when absent.
    pub members: Option<usize>,
    /// Factor on every sensor noise of the paper's (1–2); random when absent.
    pub noise_scale: Option<f64>,
}

/// Why no scenario was generated.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("--members must be between 1 and {MAX_MEMBERS}, got {0}")]
    Members(usize),
    #[error("--noise-scale must be between 1 and 2 (a factor on the paper's sensor noise), got {0}")]
    NoiseScale(f64),
    #[error("the template scenario does not load: {0}")]
    Template(#[from] ConfigError),
    #[error("seed {seed}: no valid scenario in {attempts} candidates (last problem: {last})")]
    Exhausted { seed: u64, attempts: usize, last: String },
}

/// A valid random scenario for `seed`: the same seed and options always give the same one.
pub fn generate(seed: u64, opts: &GenerateOptions) -> Result<Config, GenerateError> {
    if let Some(k) = opts.members {
        if !(1..=MAX_MEMBERS).contains(&k) {
            return Err(GenerateError::Members(k));
        }
    }
    if let Some(f) = opts.noise_scale {
        if !(f >= NOISE_SCALE.0 && f <= NOISE_SCALE.1) {
            return Err(GenerateError::NoiseScale(f));
        }
    }
    let template = Config::embedded_default()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let members = opts.members.unwrap_or_else(|| rng.gen_range(1..=MAX_MEMBERS));
    let noise = opts.noise_scale.unwrap_or_else(|| round(rng.gen_range(NOISE_SCALE.0..=NOISE_SCALE.1), 2));
    let command = format!(
        "fleetloc scenario generate --seed {seed}{}{}",
        opts.members.map_or(String::new(), |k| format!(" --members {k}")),
        opts.noise_scale.map_or(String::new(), |x| format!(" --noise-scale {x}"))
    );
    let mut last = String::new();
    for _ in 0..MAX_ATTEMPTS {
        let Some(candidate) = candidate(&template, &mut rng, &command, seed, members, noise) else {
            last = "no formation or course fits".into();
            continue;
        };
        let mut problems = geometry_problems(&candidate);
        problems.extend(candidate.problems().iter().map(|p| p.to_string()));
        match problems.into_iter().next() {
            None => return Ok(with_true_bodies(candidate, seed)),
            Some(p) => last = p,
        }
    }
    Err(GenerateError::Exhausted { seed, attempts: MAX_ATTEMPTS, last })
}

/// The scenario as a TOML file a user can read and edit, headed by how it was made: laid out like
/// `config/paper.toml` (a table per section, landmark and robot; small tables inline; one course
/// segment a line).
pub fn to_toml(config: &Config) -> Result<String, toml_edit::ser::Error> {
    use toml_edit::Item;
    fn table(item: &mut Item) {
        *item = match std::mem::take(item).into_table() {
            Ok(t) => Item::Table(t),
            Err(other) => other,
        };
    }
    let mut doc = toml_edit::ser::to_document(config)?;
    let root = doc.as_table_mut();
    for (key, item) in root.iter_mut() {
        if matches!(key.get(), "landmarks" | "robots") {
            *item = match std::mem::take(item).into_array_of_tables() {
                Ok(a) => Item::ArrayOfTables(a),
                Err(other) => other,
            };
        } else {
            table(item);
        }
    }
    if let Some(segments) =
        root.get_mut("course").and_then(|c| c.get_mut("segments")).and_then(Item::as_array_mut)
    {
        for s in segments.iter_mut() {
            s.decor_mut().set_prefix("\n  ");
        }
        segments.set_trailing_comma(true);
        segments.set_trailing("\n");
    }
    if let Some(robots) = root.get_mut("robots").and_then(Item::as_array_of_tables_mut) {
        for r in robots.iter_mut() {
            if r.get("devices").and_then(Item::as_inline_table).is_some_and(|d| d.is_empty()) {
                r.remove("devices");
            }
            for sensor in ["laser", "camera", "ptz"] {
                if let Some(item) = r.get_mut(sensor) {
                    table(item);
                }
            }
        }
    }
    let body = doc.to_string();
    let header: String = [
        format!("# {}", config.scenario.name),
        format!("# {}", config.scenario.description),
        "#".into(),
        "# Coordinates are in the landmark frame of §III.C.2b: LM_A at the origin, LM_B on the +x axis."
            .into(),
        "# Units are in the key names (m, deg, ms, Hz); angles counter-clockwise.".into(),
        String::new(),
    ]
    .join("\n");
    Ok(format!("{header}\n{body}"))
}

fn round(v: f64, decimals: i32) -> f64 {
    let f = 10f64.powi(decimals);
    (v * f).round() / f
}

/// `v` to `digits` significant digits (noise values stay short in the file).
fn significant(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let decimals = digits - 1 - v.abs().log10().floor() as i32;
    round(v, decimals)
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

/// A formation of `k` members ahead of the leader (metres ahead, to the left), apart from each
/// other and from the leader; `None` when the draw did not fit.
fn formation(rng: &mut ChaCha8Rng, k: usize, member_r: f64, leader_r: f64) -> Option<Vec<FormationConfig>> {
    let min_apart = 2.0 * member_r + 0.3;
    let min_from_leader = member_r + leader_r + 0.4;
    let fits = |f: &FormationConfig, placed: &[FormationConfig]| {
        f.ahead_m.hypot(f.left_m) >= min_from_leader
            && placed.iter().all(|o| (o.ahead_m - f.ahead_m).hypot(o.left_m - f.left_m) >= min_apart)
    };
    let mut placed: Vec<FormationConfig> = Vec::with_capacity(k);
    if rng.gen_bool(0.5) {
        // Scattered ahead of the leader.
        while placed.len() < k {
            let found = (0..200).find_map(|_| {
                let f = FormationConfig {
                    ahead_m: round(uniform(rng, 0.9, 3.6), 2),
                    left_m: round(uniform(rng, -1.0, 1.0), 2),
                };
                fits(&f, &placed).then_some(f)
            })?;
            placed.push(found);
        }
    } else {
        // Rows of one to three across (members behind others are hidden at times).
        let across = rng.gen_range(1..=3usize);
        let spacing = uniform(rng, 0.7, 1.0);
        let row_gap = uniform(rng, 0.75, 1.1);
        let first = uniform(rng, 1.0, 1.4);
        for i in 0..k {
            let (row, col) = (i / across, i % across);
            let in_row = across.min(k - row * across);
            let centre = 0.5 * (in_row as f64 - 1.0);
            let f = FormationConfig {
                ahead_m: round(first + row as f64 * row_gap + uniform(rng, -0.1, 0.1), 2),
                left_m: round((col as f64 - centre) * spacing + uniform(rng, -0.1, 0.1), 2),
            };
            if !fits(&f, &placed) {
                return None;
            }
            placed.push(f);
        }
    }
    Some(placed)
}

/// The course and the landmark positions, in the course's own frame L (start at the origin,
/// heading +x), before it is placed in the landmark frame.
struct Lap {
    segments: Vec<SegmentConfig>,
    /// LM_A and LM_B in L.
    landmarks: [(f64, f64); 2],
    around: bool,
    clockwise: bool,
    s_bends: usize,
}

/// A rounded rectangle driven counter-clockwise from a point on its bottom edge, with S-bends in
/// its long edges, around the landmarks or beside them; mirrored to drive clockwise.
fn lap(
    rng: &mut ChaCha8Rng,
    spacing_m: f64,
    max_left_m: f64,
    min_radius_m: f64,
    clearance_m: f64,
) -> Option<Lap> {
    // Direction of LM_A → LM_B in L.
    let phi = uniform(rng, 0.0, std::f64::consts::TAU);
    let (ex, ey) = (0.5 * spacing_m * phi.cos().abs(), 0.5 * spacing_m * phi.sin().abs());
    let around = rng.gen_bool(0.6);
    let margin = max_left_m + clearance_m;
    let (hw, hh) = if around {
        let inner = margin + uniform(rng, 0.1, 0.7);
        (
            round(ex + inner + uniform(rng, 0.0, 0.8), 3),
            round((ey + inner + uniform(rng, 0.0, 0.8)).max(min_radius_m), 3),
        )
    } else {
        (round(uniform(rng, min_radius_m + 0.5, 3.5), 3), round(uniform(rng, min_radius_m, 2.5), 3))
    };
    let max_r = hw.min(hh).min(2.2);
    if max_r < min_radius_m {
        return None;
    }
    let mut radius = || round(uniform(rng, min_radius_m, max_r), 3);
    let r: [f64; 4] = [radius(), radius(), radius(), radius()];
    // Box [-u, 2hw - u] × [0, 2hh]; the start is u from its left side.
    let u = round(uniform(rng, r[3], 2.0 * hw - r[0]), 3);
    let line = |v: f64| round(v, 3);
    let bottom_after = line(2.0 * hw - u - r[0]);
    let right = line(2.0 * hh - r[0] - r[1]);
    let top = line(2.0 * hw - r[1] - r[2]);
    let left = line(2.0 * hh - r[2] - r[3]);
    let bottom_before = line(u - r[3]);
    if [bottom_after, right, top, left, bottom_before].iter().any(|l| *l < 0.0) {
        return None;
    }
    let mut segments = Vec::new();
    let mut s_bends = 0;
    let mut edge = |rng: &mut ChaCha8Rng, segments: &mut Vec<SegmentConfig>, length: f64, bendable: bool| {
        let sweep = rng.gen_range(15..=60) as f64;
        let rb = round(uniform(rng, min_radius_m, min_radius_m + 1.0), 3);
        let chord = 4.0 * rb * sweep.to_radians().sin();
        if bendable && length > chord + 0.2 && rng.gen_bool(0.6) {
            let before = round(uniform(rng, 0.0, length - chord), 3);
            // The rest to nanometres, so that the lap closes.
            let after = round(length - chord - before, 9);
            let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            if before > 0.0 {
                segments.push(SegmentConfig::Line { length_m: before });
            }
            for k in [1.0, -2.0, 1.0] {
                segments.push(SegmentConfig::Arc { radius_m: rb, sweep_deg: sign * k * sweep });
            }
            if after > 1e-9 {
                segments.push(SegmentConfig::Line { length_m: after });
            }
            s_bends += 1;
        } else if length > 0.0 {
            segments.push(SegmentConfig::Line { length_m: length });
        }
    };
    let corner = |radius_m: f64| SegmentConfig::Arc { radius_m, sweep_deg: 90.0 };
    edge(rng, &mut segments, bottom_after, true);
    segments.push(corner(r[0]));
    edge(rng, &mut segments, right, false);
    segments.push(corner(r[1]));
    edge(rng, &mut segments, top, true);
    segments.push(corner(r[2]));
    edge(rng, &mut segments, left, false);
    segments.push(corner(r[3]));
    edge(rng, &mut segments, bottom_before, false);

    let (cx, cy) = (hw - u, hh);
    let centre = if around {
        let (sx, sy) = ((hw - ex - margin).max(0.0), (hh - ey - margin).max(0.0));
        (cx + uniform(rng, -0.5, 0.5) * sx, cy + uniform(rng, -0.5, 0.5) * sy)
    } else {
        let gap = margin + uniform(rng, 0.1, 1.2);
        match rng.gen_range(0..4) {
            0 => (cx + uniform(rng, -hw, hw), 2.0 * hh + gap + ey),
            1 => (cx + uniform(rng, -hw, hw), -gap - ey),
            2 => (cx - hw - gap - ex, cy + uniform(rng, -hh, hh)),
            _ => (cx + hw + gap + ex, cy + uniform(rng, -hh, hh)),
        }
    };
    let (dx, dy) = (0.5 * spacing_m * phi.cos(), 0.5 * spacing_m * phi.sin());
    let mut landmarks = [(centre.0 - dx, centre.1 - dy), (centre.0 + dx, centre.1 + dy)];
    let clockwise = rng.gen_bool(0.5);
    if clockwise {
        for s in &mut segments {
            if let SegmentConfig::Arc { sweep_deg, .. } = s {
                *sweep_deg = -*sweep_deg;
            }
        }
        for l in &mut landmarks {
            l.1 = -l.1;
        }
    }
    Some(Lap { segments, landmarks, around, clockwise, s_bends })
}

fn scale_noise(v: &mut f64, factor: f64) {
    *v = significant(*v * factor, 4);
}

/// One candidate scenario (not yet checked).
fn candidate(
    template: &Config,
    rng: &mut ChaCha8Rng,
    command: &str,
    seed: u64,
    members: usize,
    noise: f64,
) -> Option<Config> {
    let leader_t = template.robots.iter().find(|r| r.role == Role::Leader)?;
    let member_t = template.robots.iter().find(|r| r.role == Role::Member)?;
    let forms = formation(rng, members, member_t.body_radius_m, leader_t.body_radius_m)?;
    let max_left = forms.iter().map(|f| f.left_m.abs()).fold(0.0, f64::max);
    let min_radius = round((max_left + 0.5).max(0.8), 3);
    let spacing = round(uniform(rng, LANDMARK_SPACING_M.0, LANDMARK_SPACING_M.1), 3);
    let lm_radius = round(uniform(rng, 0.08, 0.12), 3);
    let clearance =
        member_t.body_radius_m.max(leader_t.body_radius_m) + lm_radius + LANDMARK_CLEARANCE_M + 0.05;
    let lap = lap(rng, spacing, max_left, min_radius, clearance)?;
    // A member outside a turn drives faster than the leader: keep it under 90 % of its top speed.
    let member_top = 0.9 * member_t.max_speed_mps.min(leader_t.max_speed_mps);
    let speed_cap = member_top / (1.0 + max_left / min_radius);
    let speed = ((uniform(rng, 0.25, 0.45).min(speed_cap)) * 100.0).floor() / 100.0;
    if speed < 0.1 {
        return None;
    }

    let mut c = template.clone();
    // Place L in the landmark frame: LM_A at the origin, LM_B on +x.
    let [(ax, ay), (bx, by)] = lap.landmarks;
    let axis = (by - ay).atan2(bx - ax);
    let world_from_l = Pose2::new(0.0, 0.0, -axis).compose(&Pose2::new(-ax, -ay, 0.0));
    c.course.start = PoseConfig {
        x_m: round(world_from_l.x_m, 3),
        y_m: round(world_from_l.y_m, 3),
        heading_deg: round(wrap_angle(world_from_l.heading_rad).to_degrees(), 2),
    };
    c.course.speed_mps = speed;
    c.course.repeat = true;
    c.course.segments = lap.segments;

    let mut colours = PALETTE.to_vec();
    colours.shuffle(rng);
    for (i, lm) in c.landmarks.iter_mut().enumerate() {
        lm.x_m = if i == 0 { 0.0 } else { spacing };
        lm.y_m = 0.0;
        lm.radius_m = lm_radius;
        lm.color_rgb = colours[i];
    }

    let mut leader = leader_t.clone();
    leader.start = None;
    scale_leader_noise(&mut leader, noise);
    randomize_sim(rng, &mut leader, false);
    let mut robots = vec![leader];
    for (i, f) in forms.iter().enumerate() {
        let mut m = member_t.clone();
        m.id = format!("amigo-{}", i + 1);
        m.start = None;
        m.formation = *f;
        for v in [&mut m.odometer.wheel_speed_sigma_mps, &mut m.gyro.sigma_rad_s] {
            scale_noise(v, noise);
        }
        if let Some(s) = &mut m.sonar {
            scale_noise(&mut s.range_sigma_fraction, noise);
        }
        if let Some(t) = &mut m.target {
            t.color_rgb = colours[2 + i];
        }
        randomize_sim(rng, &mut m, true);
        robots.push(m);
    }
    c.robots = robots;

    c.link.latency_mean_ms = round(uniform(rng, LATENCY_MEAN_MS.0, LATENCY_MEAN_MS.1), 1);
    c.link.latency_jitter_ms = round(c.link.latency_mean_ms * uniform(rng, 0.2, 0.6), 1);
    c.link.loss = round(uniform(rng, 0.0, MAX_LOSS), 3);
    c.link.reorder = round(uniform(rng, 0.0, MAX_REORDER), 3);

    world_bounds(&mut c, rng)?;
    let lap_m = c.course.course().lap_length_m();
    c.scenario.name = format!("generated-{seed}");
    c.scenario.seed = seed;
    c.scenario.description = format!(
        "Generated by `{command}`: landmarks {spacing} m apart, a {}-segment course {} them ({lap_m:.2} m a lap, {}, {} S-bend(s), {speed} m/s), {members} member(s), sensor noise ×{noise} of the paper's, link {} ms ± {} ms with {} % loss",
        c.course.segments.len(),
        if lap.around { "around" } else { "beside" },
        if lap.clockwise { "clockwise" } else { "counter-clockwise" },
        lap.s_bends,
        c.link.latency_mean_ms,
        c.link.latency_jitter_ms,
        round(c.link.loss * 100.0, 1),
    );
    Some(c)
}

fn scale_leader_noise(leader: &mut RobotConfig, noise: f64) {
    scale_noise(&mut leader.odometer.wheel_speed_sigma_mps, noise);
    scale_noise(&mut leader.gyro.sigma_rad_s, noise);
    if let Some(l) = &mut leader.laser {
        scale_noise(&mut l.range_sigma_m, noise);
    }
    if let Some(cam) = &mut leader.camera {
        scale_noise(&mut cam.bearing_sigma_deg, noise);
    }
    if let Some(p) = &mut leader.ptz {
        scale_noise(&mut p.pan_sigma_deg, noise);
    }
    scale_noise(&mut leader.sim.image_noise_sigma, noise);
}

/// Each robot's true wheel base off its configured one and its slip in turns. From a stream of
/// their own, so that adding them left every other draw — and so every scenario a seed gave
/// before — as it was.
fn with_true_bodies(mut c: Config, seed: u64) -> Config {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x005E_EDB0_D1E5_u64);
    for r in &mut c.robots {
        r.sim.base_error = round(uniform(&mut rng, -MAX_BASE_ERROR, MAX_BASE_ERROR), 4);
        r.sim.lateral_slip_s = round(uniform(&mut rng, 0.0, MAX_LATERAL_SLIP_S), 4);
    }
    c
}

/// Wheel-scale errors, gyro bias and (for a member) its clock, of the paper's sizes.
fn randomize_sim(rng: &mut ChaCha8Rng, r: &mut RobotConfig, member: bool) {
    let e = &mut r.sim;
    e.wheel_scale_error = [round(uniform(rng, -0.02, 0.02), 4), round(uniform(rng, -0.02, 0.02), 4)];
    e.gyro_initial_bias_rad_s = round(uniform(rng, -0.004, 0.004), 4);
    if member {
        e.clock_offset_ms = round(uniform(rng, -MAX_CLOCK_OFFSET_MS, MAX_CLOCK_OFFSET_MS), 0);
        e.clock_drift_ppm = round(uniform(rng, -MAX_CLOCK_DRIFT_PPM, MAX_CLOCK_DRIFT_PPM), 0);
    }
}

/// Where robot `i` (in `config.robots` order) is when the leader is `s` into the course.
pub fn robot_pose(config: &Config, course: &crate::model::course::Course, i: usize, s: f64) -> Pose2 {
    let f = config.robots[i].formation;
    match config.robots[i].role {
        Role::Leader => course.pose_at(s),
        Role::Member => course.offset_pose(s, f.ahead_m, f.left_m),
    }
}

/// Samples of the leader's arc length over one lap.
fn lap_samples(lap_m: f64) -> impl Iterator<Item = f64> {
    let n = (lap_m / SAMPLE_STEP_M).ceil() as usize;
    (0..n).map(move |i| i as f64 * lap_m / n as f64)
}

/// The world: the formation's whole lap and the landmarks, with room to the walls.
fn world_bounds(c: &mut Config, rng: &mut ChaCha8Rng) -> Option<()> {
    let course = c.course.course();
    let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
    let mut include = |x: f64, y: f64, r: f64| {
        lo = (lo.0.min(x - r), lo.1.min(y - r));
        hi = (hi.0.max(x + r), hi.1.max(y + r));
    };
    for s in lap_samples(course.lap_length_m()) {
        for i in 0..c.robots.len() {
            let p = robot_pose(c, &course, i, s);
            include(p.x_m, p.y_m, c.robots[i].body_radius_m);
        }
    }
    for l in &c.landmarks {
        include(l.x_m, l.y_m, l.radius_m);
    }
    if !(lo.0.is_finite() && hi.0.is_finite()) {
        return None;
    }
    let mut room = || WALL_CLEARANCE_M + 0.1 + uniform(rng, 0.0, 1.0);
    c.world.min_x_m = ((lo.0 - room()) * 10.0).floor() / 10.0;
    c.world.min_y_m = ((lo.1 - room()) * 10.0).floor() / 10.0;
    c.world.max_x_m = ((hi.0 + room()) * 10.0).ceil() / 10.0;
    c.world.max_y_m = ((hi.1 + room()) * 10.0).ceil() / 10.0;
    Some(())
}

/// What is wrong with a scenario's geometry for a formation driving it: the lap does not close,
/// a robot leaves the world or comes near a landmark or another robot, a member's own path turns
/// too tightly or too fast, a member is out of the leader's sight too long (or at the start), or
/// the leader cannot see both landmarks from its start. Empty when it works.
pub fn geometry_problems(c: &Config) -> Vec<String> {
    let mut out = Vec::new();
    let course = c.course.course();
    let (start, end) = (c.course.start.pose(), course.end());
    let closure = (end.x_m - start.x_m).hypot(end.y_m - start.y_m);
    let turn = wrap_angle(end.heading_rad - start.heading_rad).abs();
    if !(closure <= 1e-6 && turn <= 1e-6) {
        out.push(format!(
            "the course does not close: it ends {closure:.2e} m and {turn:.2e} rad from its start"
        ));
    }
    let Some(leader) = c.robots.iter().position(|r| r.role == Role::Leader) else {
        out.push("no leader".into());
        return out;
    };
    let laser = c.robots[leader].laser.as_ref();
    let half_fov = laser.map_or(0.0, |l| 0.5 * l.fov_deg.to_radians()) - 5f64.to_radians();
    let max_range = laser.map_or(0.0, |l| l.max_range_m).min(MAX_OBSERVATION_RANGE_M);
    let w = &c.world;
    let n = c.robots.len();
    let mut visible = vec![0usize; n];
    let mut samples = 0usize;
    for s in lap_samples(course.lap_length_m()) {
        samples += 1;
        let poses: Vec<Pose2> = (0..n).map(|i| robot_pose(c, &course, i, s)).collect();
        for (i, (p, r)) in poses.iter().zip(&c.robots).enumerate() {
            let b = r.body_radius_m + WALL_CLEARANCE_M;
            if p.x_m - b < w.min_x_m
                || p.x_m + b > w.max_x_m
                || p.y_m - b < w.min_y_m
                || p.y_m + b > w.max_y_m
            {
                out.push(format!("{} leaves the world at s = {s:.2} m", r.id));
            }
            for l in &c.landmarks {
                let d = (p.x_m - l.x_m).hypot(p.y_m - l.y_m) - l.radius_m - r.body_radius_m;
                if d < LANDMARK_CLEARANCE_M {
                    out.push(format!("{} passes {d:.2} m from landmark {} at s = {s:.2} m", r.id, l.id));
                }
            }
            for (j, q) in poses.iter().enumerate().skip(i + 1) {
                let d = p.distance_to(q) - r.body_radius_m - c.robots[j].body_radius_m;
                if d < ROBOT_CLEARANCE_M {
                    out.push(format!("{} and {} come {d:.2} m apart at s = {s:.2} m", r.id, c.robots[j].id));
                }
            }
            if r.role == Role::Member {
                let (range, bearing) = poses[leader].range_bearing_to(&p.position());
                if range <= max_range && bearing.abs() <= half_fov {
                    visible[i] += 1;
                } else if s == 0.0 {
                    out.push(format!("{} starts out of the leader's sight", r.id));
                }
                // Its own path: curvature κ/(1 − κ·left), speed v·(1 − κ·left).
                let k = course.curvature_at(s + r.formation.ahead_m);
                let stretch = 1.0 - k * r.formation.left_m;
                if stretch <= 0.0 || (k != 0.0 && (stretch / k).abs() < MIN_MEMBER_RADIUS_M) {
                    out.push(format!("{} turns too tightly at s = {s:.2} m", r.id));
                }
                if c.course.speed_mps * stretch > 0.9 * r.max_speed_mps {
                    out.push(format!(
                        "{} would drive faster than 90 % of its top speed at s = {s:.2} m",
                        r.id
                    ));
                }
            }
        }
        if out.len() > 20 {
            return out;
        }
    }
    for (i, r) in c.robots.iter().enumerate() {
        if r.role == Role::Member && (visible[i] as f64) < MIN_VISIBLE_FRACTION * samples as f64 {
            out.push(format!(
                "{} is in the leader's sight only {:.0} % of the lap",
                r.id,
                100.0 * visible[i] as f64 / samples.max(1) as f64
            ));
        }
    }
    // The initialization: the leader sees both landmarks from its start, past every member, and
    // far enough apart in bearing that neither hides the other and the fix is well conditioned.
    let lead = robot_pose(c, &course, leader, 0.0);
    if let [a, b] = &c.landmarks[..] {
        let apart =
            wrap_angle(lead.range_bearing_to(&a.position()).1 - lead.range_bearing_to(&b.position()).1);
        if apart.abs() < MIN_LANDMARK_SEPARATION_DEG.to_radians() {
            out.push(format!(
                "the landmarks are {:.1}° apart as the leader sees them from its start (at least {MIN_LANDMARK_SEPARATION_DEG}°)",
                apart.abs().to_degrees()
            ));
        }
    }
    for l in &c.landmarks {
        let (range, bearing) = lead.range_bearing_to(&l.position());
        if !(range <= 10.0 && bearing.abs() <= half_fov - 5f64.to_radians()) {
            out.push(format!("the leader cannot see landmark {} from its start", l.id));
        }
        for (i, r) in c.robots.iter().enumerate().filter(|(_, r)| r.role == Role::Member) {
            // The member's body, grown by the landmark's radius and 5 cm, across the line of sight.
            let body = Disc {
                centre: robot_pose(c, &course, i, 0.0).position(),
                radius_m: r.body_radius_m + l.radius_m + 0.05,
            };
            if first_occluder(&lead.position(), &l.position(), &[body]).is_some() {
                out.push(format!("{} hides landmark {} from the leader at the start", r.id, l.id));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    /// Seeds 0..200: odd seeds fix the member count (1–8) and the noise, even ones draw them.
    fn options(seed: u64) -> GenerateOptions {
        if seed % 2 == 1 {
            GenerateOptions {
                members: Some(1 + (seed as usize / 2) % MAX_MEMBERS),
                noise_scale: Some(1.0 + (seed % 11) as f64 / 10.0),
            }
        } else {
            GenerateOptions::default()
        }
    }

    fn member_template(paper: &Config) -> &RobotConfig {
        paper.robots.iter().find(|r| r.role == Role::Member).expect("the paper has members")
    }

    /// Each noise of the generated robot against the paper's: (what, generated / paper).
    fn noise_ratios(paper: &Config, r: &RobotConfig) -> Vec<(String, f64)> {
        let t =
            if r.role == Role::Leader { paper.leader().expect("a leader") } else { member_template(paper) };
        let mut out = vec![
            ("odometer".into(), r.odometer.wheel_speed_sigma_mps / t.odometer.wheel_speed_sigma_mps),
            ("gyro".into(), r.gyro.sigma_rad_s / t.gyro.sigma_rad_s),
        ];
        let pair = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a / b).expect("the sensor exists");
        if r.role == Role::Leader {
            out.push((
                "laser".into(),
                pair(r.laser.as_ref().map(|l| l.range_sigma_m), t.laser.as_ref().map(|l| l.range_sigma_m)),
            ));
            out.push((
                "camera".into(),
                pair(
                    r.camera.as_ref().map(|c| c.bearing_sigma_deg),
                    t.camera.as_ref().map(|c| c.bearing_sigma_deg),
                ),
            ));
            out.push((
                "ptz".into(),
                pair(r.ptz.as_ref().map(|p| p.pan_sigma_deg), t.ptz.as_ref().map(|p| p.pan_sigma_deg)),
            ));
            out.push(("image".into(), r.sim.image_noise_sigma / t.sim.image_noise_sigma));
        } else {
            out.push((
                "sonar".into(),
                pair(
                    r.sonar.as_ref().map(|s| s.range_sigma_fraction),
                    t.sonar.as_ref().map(|s| s.range_sigma_fraction),
                ),
            ));
        }
        out
    }

    /// What a generated scenario must be, checked from the configuration alone (not with the
    /// generator's own [`geometry_problems`]); every broken promise, for the seed's message.
    fn broken_promises(seed: u64, opts: &GenerateOptions, c: &Config, paper: &Config) -> Vec<String> {
        let mut out: Vec<String> = c.problems().iter().map(|p| format!("invalid: {p}")).collect();
        let text = to_toml(c).expect("serializes");
        match Config::from_toml_str(&text, "generated") {
            Ok(back) if back == *c => {}
            Ok(_) => out.push("the TOML does not load back equal".into()),
            Err(e) => out.push(format!("the TOML does not load back: {e}")),
        }
        if c.scenario.name != format!("generated-{seed}") || c.scenario.seed != seed {
            out.push(format!("named {:?} with seed {}", c.scenario.name, c.scenario.seed));
        }
        let (a, b) = (&c.landmarks[0], &c.landmarks[1]);
        let spacing = (b.x_m - a.x_m).hypot(b.y_m - a.y_m);
        if !(a.x_m == 0.0 && a.y_m == 0.0 && b.y_m == 0.0 && b.x_m > 0.0) {
            out.push("LM_A is not at the origin with LM_B on +x".into());
        }
        if !(LANDMARK_SPACING_M.0..=LANDMARK_SPACING_M.1).contains(&spacing) {
            out.push(format!("landmarks {spacing} m apart"));
        }
        let course = c.course.course();
        let (start, end) = (c.course.start.pose(), course.end());
        if (end.x_m - start.x_m).abs() > 1e-6
            || (end.y_m - start.y_m).abs() > 1e-6
            || wrap_angle(end.heading_rad - start.heading_rad).abs() > 1e-6
        {
            out.push(format!("the course ends at {end:?}, not its start {start:?}"));
        }
        // From its start the leader sees both landmarks inside its laser's view, apart in bearing.
        let laser = c.leader().and_then(|l| l.laser.as_ref()).expect("the leader has a laser");
        let bearings: Vec<f64> =
            c.landmarks.iter().map(|l| start.range_bearing_to(&l.position()).1).collect();
        if bearings.iter().any(|b| b.abs() > 0.5 * laser.fov_deg.to_radians())
            || wrap_angle(bearings[0] - bearings[1]).abs() < 10f64.to_radians()
        {
            out.push(format!("landmark bearings {bearings:?} from the start"));
        }
        if !c.course.repeat {
            out.push("the course does not repeat".into());
        }
        let w = &c.world;
        let lap = course.lap_length_m();
        for k in 0..(lap / 0.1) as usize {
            let s = k as f64 * 0.1;
            for r in &c.robots {
                let p = match r.role {
                    Role::Leader => course.pose_at(s),
                    Role::Member => course.offset_pose(s, r.formation.ahead_m, r.formation.left_m),
                };
                let b = r.body_radius_m;
                if p.x_m - b < w.min_x_m
                    || p.x_m + b > w.max_x_m
                    || p.y_m - b < w.min_y_m
                    || p.y_m + b > w.max_y_m
                {
                    out.push(format!("{} outside the world at s = {s:.1}", r.id));
                }
                for l in &c.landmarks {
                    let gap = (p.x_m - l.x_m).hypot(p.y_m - l.y_m) - l.radius_m - b;
                    if gap < 0.2 {
                        out.push(format!("{} {gap:.3} m from landmark {} at s = {s:.1}", r.id, l.id));
                    }
                }
            }
        }
        let members = c.members().len();
        if !(1..=MAX_MEMBERS).contains(&members) || opts.members.is_some_and(|k| k != members) {
            out.push(format!("{members} members for {:?}", opts.members));
        }
        if c.robots.iter().filter(|r| r.role == Role::Leader).count() != 1 {
            out.push("not exactly one leader".into());
        }
        let colours: Vec<[u8; 3]> = c
            .landmarks
            .iter()
            .map(|l| l.color_rgb)
            .chain(c.robots.iter().filter_map(|r| r.target.as_ref().map(|t| t.color_rgb)))
            .collect();
        let distinct: BTreeSet<[u8; 3]> = colours.iter().copied().collect();
        if distinct.len() != colours.len()
            || colours.len() != members + 2
            || !colours.iter().all(|c| PALETTE.contains(c))
        {
            out.push(format!("colours {colours:?} are not distinct palette colours"));
        }
        let ratios: Vec<(String, f64)> = c.robots.iter().flat_map(|r| noise_ratios(paper, r)).collect();
        for (what, ratio) in &ratios {
            if !(NOISE_SCALE.0 - 1e-9..=NOISE_SCALE.1 + 1e-9).contains(ratio) {
                out.push(format!("{what} noise ×{ratio} of the paper's"));
            }
            if let Some(x) = opts.noise_scale {
                if (ratio / x - 1.0).abs() > 1e-3 {
                    out.push(format!("{what} noise ×{ratio}, asked for ×{x}"));
                }
            }
        }
        let l = &c.link;
        if !(LATENCY_MEAN_MS.0..=LATENCY_MEAN_MS.1).contains(&l.latency_mean_ms)
            || !(l.latency_jitter_ms > 0.0)
            || !(0.0..=MAX_LOSS).contains(&l.loss)
            || !(0.0..=MAX_REORDER).contains(&l.reorder)
        {
            out.push(format!("link {l:?}"));
        }
        for r in &c.robots {
            let e = &r.sim;
            let clock_ok = match r.role {
                Role::Leader => e.clock_offset_ms == 0.0 && e.clock_drift_ppm == 0.0,
                Role::Member => {
                    e.clock_offset_ms.abs() <= MAX_CLOCK_OFFSET_MS
                        && e.clock_drift_ppm.abs() <= MAX_CLOCK_DRIFT_PPM
                }
            };
            if !clock_ok
                || e.wheel_scale_error.iter().any(|w| w.abs() > 0.02)
                || e.base_error.abs() > MAX_BASE_ERROR
                || !(0.0..=MAX_LATERAL_SLIP_S).contains(&e.lateral_slip_s)
                || e.gyro_initial_bias_rad_s.abs() > 0.004
                || !(e.start_position_sigma_m > 0.0)
            {
                out.push(format!("{} sim errors {e:?}", r.id));
            }
        }
        out
    }

    #[test]
    fn two_hundred_seeds_give_scenarios_that_keep_every_promise() {
        let paper = Config::embedded_default().expect("the paper loads");
        let mut kinds = BTreeSet::new();
        let mut counts = BTreeSet::new();
        for seed in 0..200 {
            let opts = options(seed);
            let c = generate(seed, &opts).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            let broken = broken_promises(seed, &opts, &c, &paper);
            assert!(broken.is_empty(), "seed {seed}: {}", broken[..broken.len().min(8)].join("\n"));
            for word in ["around", "beside", "counter-clockwise", " clockwise"] {
                if c.scenario.description.contains(word) {
                    kinds.insert(word);
                }
            }
            counts.insert(c.members().len());
        }
        // Not one shape of scenario: both placements, both directions, every fleet size.
        assert_eq!(kinds.len(), 4, "{kinds:?}");
        assert_eq!(counts, (1..=MAX_MEMBERS).collect::<BTreeSet<_>>());
    }

    #[test]
    fn a_seed_gives_the_same_file_and_other_seeds_other_files() {
        let text =
            |seed: u64| to_toml(&generate(seed, &options(seed)).expect("generates")).expect("serializes");
        assert_eq!(text(17), text(17));
        let files: BTreeSet<String> = (0..40).map(text).collect();
        assert_eq!(files.len(), 40);
        // With the members fixed, the seed still changes everything else.
        let opts = GenerateOptions { members: Some(3), noise_scale: None };
        let a = generate(1, &opts).expect("generates");
        let b = generate(2, &opts).expect("generates");
        assert_ne!(a.course, b.course);
        assert_ne!(a.landmarks, b.landmarks);
    }

    #[test]
    fn options_out_of_range_are_refused_by_name() {
        for (members, noise) in
            [(Some(0), None), (Some(9), None), (None, Some(0.9)), (None, Some(2.5)), (None, Some(f64::NAN))]
        {
            let err = generate(1, &GenerateOptions { members, noise_scale: noise }).expect_err("refused");
            let text = err.to_string();
            let named = if members.is_some() {
                "--members must be between 1 and 8"
            } else {
                "--noise-scale must be between 1 and 2"
            };
            assert!(text.contains(named), "{text}");
        }
    }

    #[test]
    fn the_geometry_check_catches_what_it_promises() {
        let good = generate(5, &GenerateOptions { members: Some(4), noise_scale: None }).expect("generates");
        assert!(geometry_problems(&good).is_empty());
        // A course that does not close.
        let mut open = good.clone();
        let Some(SegmentConfig::Line { length_m }) =
            open.course.segments.iter_mut().find(|s| matches!(s, SegmentConfig::Line { .. }))
        else {
            panic!("a generated course has lines")
        };
        *length_m += 0.01;
        assert!(
            geometry_problems(&open).iter().any(|p| p.contains("does not close")),
            "{:?}",
            geometry_problems(&open)
        );
        // A landmark on the course.
        let mut blocked = good.clone();
        let start = blocked.course.start;
        blocked.landmarks[1].x_m = start.x_m;
        blocked.landmarks[1].y_m = start.y_m;
        assert!(geometry_problems(&blocked).iter().any(|p| p.contains("from landmark")));
        // LM_B straight behind LM_A as the leader sees them from its start.
        let mut behind = good.clone();
        let lead = good.course.start.pose();
        let (ax, ay) = (good.landmarks[0].x_m, good.landmarks[0].y_m);
        let d = (ax - lead.x_m).hypot(ay - lead.y_m);
        behind.landmarks[1].x_m = ax + 2.0 * (ax - lead.x_m) / d;
        behind.landmarks[1].y_m = ay + 2.0 * (ay - lead.y_m) / d;
        assert!(
            geometry_problems(&behind).iter().any(|p| p.contains("the landmarks are 0.0° apart")),
            "{:?}",
            geometry_problems(&behind)
        );
        // A member beside the leader, out of its laser's view, and one that runs into another.
        let mut abreast = good.clone();
        abreast.robots[1].formation = FormationConfig { ahead_m: -0.2, left_m: 1.2 };
        assert!(geometry_problems(&abreast).iter().any(|p| p.contains("starts out of the leader's sight")));
        let mut crash = good.clone();
        crash.robots[2].formation = crash.robots[1].formation;
        assert!(geometry_problems(&crash).iter().any(|p| p.contains("apart")));
        // Walls pulled in.
        let mut small = good;
        small.world.max_x_m = 0.5 * (small.world.min_x_m + small.world.max_x_m);
        assert!(geometry_problems(&small).iter().any(|p| p.contains("leaves the world")));
    }
}
