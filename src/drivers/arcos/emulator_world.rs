//! The emulator's simulated devices, as MobileSim serves them in-band: a laser that raycasts the
//! emulator's world (its columns and the other robots' bodies) from the robot's true pose, SIMSTAT
//! with that true pose, the commands that turn them on (230–233, 237), and a fault that corrupts
//! laser packets; and the sonars' ranges, cast into the same world.

use std::ops::Range;

use rand::Rng;
use rand_distr::{Distribution, Normal};

use super::emulator::{EmuState, EmulatorOptions};
use super::simulator::{laser_packets, sim_cmd, SimStat, READINGS_PER_PACKET};
use crate::model::pose::Pose2;

/// What the simulator's devices are doing, per robot.
#[derive(Debug, Clone)]
pub struct SimDevices {
    /// SIM_LRF_ENABLE: 0 off, 1 standard packets (0x60), 2 extended (0x61).
    pub laser_mode: u8,
    pub fov_start_deg: i32,
    pub fov_end_deg: i32,
    pub res_centideg: i32,
    /// SIM_STAT: 2 sends one before every SIP, 0 none.
    pub sim_stat: u8,
    pub laser_packets_sent: u64,
    pub simstats_sent: u64,
    /// Laser packets still to corrupt (a fault), and the reading indices of those corrupted.
    pub corrupt_laser_next: u32,
    pub corrupted_laser: Vec<Range<usize>>,
}

impl Default for SimDevices {
    /// MobileSim's default laser: 180° in 1° steps, off until enabled.
    fn default() -> Self {
        Self {
            laser_mode: 0,
            fov_start_deg: -90,
            fov_end_deg: 90,
            res_centideg: 100,
            sim_stat: 0,
            laser_packets_sent: 0,
            simstats_sent: 0,
            corrupt_laser_next: 0,
            corrupted_laser: Vec::new(),
        }
    }
}

/// Obeys a simulator command; the reply to send, if any (SIM_STAT 1 or without argument: one
/// SIMSTAT now).
pub fn command(s: &mut EmuState, o: &EmulatorOptions, id: u8, arg: Option<i32>) -> Option<Vec<u8>> {
    let d = &mut s.sim;
    match (id, arg) {
        (sim_cmd::SIM_LRF_ENABLE, Some(v)) => d.laser_mode = v.clamp(0, 2) as u8,
        (sim_cmd::SIM_LRF_SET_FOV_START, Some(v)) => d.fov_start_deg = v,
        (sim_cmd::SIM_LRF_SET_FOV_END, Some(v)) => d.fov_end_deg = v,
        (sim_cmd::SIM_LRF_SET_RES, Some(v)) if v > 0 => d.res_centideg = v,
        (sim_cmd::SIM_STAT, None | Some(1)) => return Some(simstat(s, o, o.sip_period.as_millis() as u16)),
        (sim_cmd::SIM_STAT, Some(v)) => d.sim_stat = if v == 2 { 2 } else { 0 },
        _ => {}
    }
    None
}

/// What goes before the cycle's SIP: a SIMSTAT if asked for every cycle.
pub fn before_sip(s: &mut EmuState, o: &EmulatorOptions, last_interval_ms: u16) -> Vec<u8> {
    if s.sim.sim_stat == 2 {
        simstat(s, o, last_interval_ms)
    } else {
        Vec::new()
    }
}

/// What goes after the cycle's SIP: the laser's scan, in packets of at most 32 readings.
pub fn after_sip(
    s: &mut EmuState,
    o: &EmulatorOptions,
    rng: &mut impl Rng,
    others: &[(f64, f64, f64)],
) -> Vec<u8> {
    let mode = s.sim.laser_mode;
    if mode == 0 {
        return Vec::new();
    }
    let ranges = scan(s, o, rng, others);
    let (x, y, th) = s.odometry;
    let i16_of = |v: f64| v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
    let pose = (mode == 1).then(|| (i16_of(x), i16_of(y), i16_of(th.to_degrees())));
    let mut out = Vec::new();
    for (k, mut packet) in laser_packets(&ranges, pose).into_iter().enumerate() {
        let d = &mut s.sim;
        d.laser_packets_sent += 1;
        if d.corrupt_laser_next > 0 {
            d.corrupt_laser_next -= 1;
            let first = k * READINGS_PER_PACKET;
            d.corrupted_laser.push(first..(first + READINGS_PER_PACKET).min(ranges.len()));
            if let Some(last) = packet.last_mut() {
                *last ^= 0x5A;
            }
        }
        out.extend_from_slice(&packet);
    }
    out
}

fn simstat(s: &mut EmuState, o: &EmulatorOptions, last_interval_ms: u16) -> Vec<u8> {
    s.sim.simstats_sent += 1;
    let period_ms = o.sip_period.as_millis().min(u16::MAX as u128) as u16;
    SimStat {
        flags: 0,
        sim_interval_ms: period_ms,
        real_interval_ms: period_ms,
        last_interval_ms,
        x_mm: s.x_mm.round() as i32,
        y_mm: s.y_mm.round() as i32,
        z_mm: 0,
        th_deg: s.th_rad.to_degrees().round() as i32,
        latitude: 0,
        longitude: 0,
        altitude_cm: 0,
        gps_quality: -1,
        odometry_error: None,
    }
    .encode()
}

/// One scan from the robot's true pose (the laser at the robot's centre): reading `j` at
/// `fov_start + j·res`, the nearest surface (a column or another robot's body, `others`) plus
/// noise, or the laser's range when the beam hits nothing.
pub fn scan(s: &EmuState, o: &EmulatorOptions, rng: &mut impl Rng, others: &[(f64, f64, f64)]) -> Vec<u16> {
    let d = &s.sim;
    let span = (d.fov_end_deg - d.fov_start_deg).max(0) * 100;
    let n = (span / d.res_centideg.max(1)) as usize + 1;
    let noise = Normal::new(0.0, o.laser_sigma_mm.max(0.0)).ok();
    (0..n.min(u16::MAX as usize))
        .map(|j| {
            let bearing = (d.fov_start_deg as f64 + j as f64 * d.res_centideg as f64 / 100.0).to_radians();
            let a = s.th_rad + bearing;
            match nearest_hit(s.x_mm, s.y_mm, a, o, others) {
                Some(t) => {
                    let e = noise.map_or(0.0, |n| n.sample(rng));
                    (t + e).round().clamp(1.0, o.laser_max_range_mm) as u16
                }
                None => o.laser_max_range_mm.round().clamp(0.0, u16::MAX as f64) as u16,
            }
        })
        .collect()
}

/// Half the opening of a sonar's cone (the Polaroid transducers of ARCOS robots: about 15°).
const SONAR_HALF_CONE_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;

/// What sonar `index` of the platform hears (mm): the nearest surface over five rays across its
/// cone, from its mount on the robot's true pose, or `sonar_range_mm` (the room) when nothing is
/// nearer. Noise-free: the emulator's sonars are for geometry, not for the sonar's error model.
pub fn sonar_range_mm(s: &EmuState, o: &EmulatorOptions, index: usize, others: &[(f64, f64, f64)]) -> f64 {
    let room = o.sonar_range_mm as f64;
    let Some(&(mx, my, mdeg)) = o.platform.sonars.get(index) else { return room };
    let robot = Pose2::new(s.x_mm * 1e-3, s.y_mm * 1e-3, s.th_rad);
    let sonar = robot.compose(&Pose2::new(mx * 1e-3, my * 1e-3, mdeg.to_radians()));
    let (x, y) = (sonar.x_m * 1e3, sonar.y_m * 1e3);
    [-1.0, -0.5, 0.0, 0.5, 1.0]
        .iter()
        .filter_map(|k| nearest_hit(x, y, sonar.heading_rad + k * SONAR_HALF_CONE_RAD, o, others))
        .fold(room, f64::min)
}

/// The nearest surface along the ray from (x, y) at angle `a`: the columns' and the other
/// robots' bodies.
fn nearest_hit(x: f64, y: f64, a: f64, o: &EmulatorOptions, others: &[(f64, f64, f64)]) -> Option<f64> {
    o.columns.iter().chain(others).filter_map(|&(cx, cy, r)| ray_circle(x, y, a, cx, cy, r)).reduce(f64::min)
}

/// Distance along the ray from (x, y) at angle `a` to the circle's surface, if it hits.
fn ray_circle(x: f64, y: f64, a: f64, cx: f64, cy: f64, r: f64) -> Option<f64> {
    let (mx, my) = (cx - x, cy - y);
    let b = mx * a.cos() + my * a.sin();
    let disc = b * b - (mx * mx + my * my - r * r);
    if disc < 0.0 {
        return None;
    }
    let root = disc.sqrt();
    [b - root, b + root].into_iter().find(|t| *t > 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_hits_a_column_at_its_near_surface() {
        assert_eq!(ray_circle(0.0, 0.0, 0.0, 1000.0, 0.0, 100.0), Some(900.0));
        assert_eq!(ray_circle(0.0, 0.0, std::f64::consts::PI, 1000.0, 0.0, 100.0), None);
        assert_eq!(ray_circle(0.0, 0.0, 0.3, 1000.0, 0.0, 100.0), None);
        // From inside: the far surface.
        assert_eq!(ray_circle(0.0, 0.0, 0.0, 0.0, 0.0, 100.0), Some(100.0));
    }
}
