//! A scenario's robots on ARCOS as one emulated world, the way a multi-robot simulator serves them
//! (MobileSim: one robot per port, 8101, 8102, …): each robot at its address with its platform,
//! its body, its true wheel base and encoder errors, a start off its planned one by the
//! scenario's start errors, and the scenario's landmarks as the columns every laser and sonar
//! sees. The simulator's coordinates are the scenario's (its map is the scenario), so a robot's
//! SIMSTAT is its pose there.
//!
//! What it takes from the scenario is the world, as a simulator's map and robot models would
//! give it: nothing of it reaches an estimator except through the robots' own packets.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::emulator::EmulatorOptions;
use super::sip::PlatformParams;
use crate::config::Config;

/// The wheels' acceleration limit (mm/s²), of the order of what ARCOS robots are set to.
const ARCOS_ACCEL_MM_S2: f64 = 300.0;

/// Why a scenario's robots cannot be emulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FleetError {
    #[error("the scenario has no robot on ARCOS (`arcos = {{ address = \"tcp://127.0.0.1:8101\", … }}`) to emulate")]
    NoArcosRobots,
    #[error("robot {id}: the emulator listens on TCP, not at {address}: give it a tcp://host:port address")]
    NotTcp { id: String, address: String },
    #[error("robot {id}: the emulator does not know ARCOS platform {platform}: use amigo, amigo-sh, p3at or p3at-sh")]
    UnknownPlatform { id: String, platform: String },
    #[error("--robots {asked}, but the scenario has {found} robot(s) on ARCOS ({ids})")]
    Count { asked: usize, found: usize, ids: String },
}

/// The emulated robots of `config` (its robots with an `arcos` entry, in the scenario's order):
/// for each, the address to listen on (`host:port`) and its options. `robots`, if given, must be
/// their number.
pub fn fleet_of(
    config: &Config,
    robots: Option<usize>,
) -> Result<Vec<(String, EmulatorOptions)>, FleetError> {
    let on_arcos: Vec<_> =
        config.robots.iter().enumerate().filter_map(|(i, r)| Some((i, r, r.arcos.as_ref()?))).collect();
    if on_arcos.is_empty() {
        return Err(FleetError::NoArcosRobots);
    }
    if let Some(asked) = robots.filter(|n| *n != on_arcos.len()) {
        let ids = on_arcos.iter().map(|(_, r, _)| r.id.as_str()).collect::<Vec<_>>().join(", ");
        return Err(FleetError::Count { asked, found: on_arcos.len(), ids });
    }
    let columns: Vec<(f64, f64, f64)> =
        config.landmarks.iter().map(|l| (l.x_m * 1e3, l.y_m * 1e3, l.radius_m * 1e3)).collect();
    let mut fleet = Vec::new();
    for (index, r, a) in on_arcos {
        let bind = a
            .address
            .strip_prefix("tcp://")
            .ok_or_else(|| FleetError::NotTcp { id: r.id.clone(), address: a.address.clone() })?;
        let platform = PlatformParams::from_config(a).ok_or_else(|| FleetError::UnknownPlatform {
            id: r.id.clone(),
            platform: a.platform.to_string(),
        })?;
        // The start errors are the scenario's, drawn from a stream of the emulator's own.
        let mut rng = ChaCha8Rng::seed_from_u64(config.scenario.seed ^ 0xA5C0_0000 ^ index as u64);
        let off = r.sim.start_offset(|| StandardNormal.sample(&mut rng));
        let start = config.planned_start(r).compose(&off);
        let laser = r.laser.as_ref();
        fleet.push((
            bind.to_owned(),
            EmulatorOptions {
                platform,
                name: r.id.clone(),
                subclass: a.platform.to_string(),
                start: (start.x_m * 1e3, start.y_m * 1e3, start.heading_rad),
                // The body turns on its true base; the firmware's odometry (and the estimator)
                // take it to be β·D_RL: turns are counted `base_error` wrong.
                wheel_base_mm: r.beta * r.wheel_base_m * (1.0 + r.sim.base_error) * 1e3,
                odometry_base_mm: Some(r.beta * r.wheel_base_m * 1e3),
                odometry_scale_error: r.sim.wheel_scale_error,
                max_accel_mm_s2: Some(ARCOS_ACCEL_MM_S2),
                // Nothing in the cone: ARCOS's "no echo" (5 m).
                sonar_range_mm: super::sip::NO_ECHO,
                columns: columns.clone(),
                laser_sigma_mm: laser.map_or(0.0, |l| l.range_sigma_m * 1e3),
                laser_max_range_mm: laser.map_or(32_000.0, |l| l.max_range_m * 1e3),
                seed: config.scenario.seed.wrapping_add(index as u64),
                body_radius_mm: r.body_radius_m * 1e3,
                ..EmulatorOptions::amigo()
            },
        ));
    }
    Ok(fleet)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> Config {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/arcos-fleet-example.toml");
        Config::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn a_scenarios_robots_on_arcos_become_its_emulated_world() {
        let config = example();
        let fleet = fleet_of(&config, Some(4)).unwrap();
        let binds: Vec<&str> = fleet.iter().map(|(b, _)| b.as_str()).collect();
        assert_eq!(binds, ["127.0.0.1:8101", "127.0.0.1:8102", "127.0.0.1:8103", "127.0.0.1:8104"]);
        let (_, leader) = &fleet[0];
        assert_eq!(
            (leader.name.as_str(), leader.subclass.as_str(), leader.platform.sonars.len()),
            ("leader", "p3at", 16)
        );
        // Its true base is β·D_RL off by the scenario's base error: 1.5 × 0.4 m × 1.03.
        assert!((leader.wheel_base_mm - 618.0).abs() < 1e-9, "{}", leader.wheel_base_mm);
        assert_eq!(leader.odometry_scale_error, [0.006, 0.003]);
        assert!(
            leader.odometry_base_mm.is_some_and(|b| (b - 600.0).abs() < 1e-9),
            "{:?}",
            leader.odometry_base_mm
        );
        assert_eq!((leader.body_radius_mm, leader.laser_sigma_mm), (400.0, 10.0));
        // The landmarks as columns, in mm: A at the origin, B 4 m along x, 0.1 m radius.
        assert_eq!(leader.columns, vec![(0.0, 0.0, 100.0), (4000.0, 0.0, 100.0)]);
        // Each robot starts near its planned start (σ 2 cm, 2°), not on it.
        for (r, (_, o)) in config.robots.iter().zip(&fleet) {
            let planned = config.planned_start(r);
            let off = (o.start.0 * 1e-3 - planned.x_m).hypot(o.start.1 * 1e-3 - planned.y_m);
            assert!(off > 0.0 && off < 0.1, "{}: {off} m", r.id);
        }
    }

    #[test]
    fn what_cannot_be_emulated_is_refused_with_what_to_change() {
        let config = example();
        let e = fleet_of(&config, Some(3)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--robots 3, but the scenario has 4 robot(s) on ARCOS (leader, amigo-1, amigo-2, amigo-3)"
        );
        let mut serial = config.clone();
        if let Some(a) = serial.robots[1].arcos.as_mut() {
            a.address = "serial:///dev/ttyS0".into();
        }
        assert!(matches!(fleet_of(&serial, None), Err(FleetError::NotTcp { id, .. }) if id == "amigo-1"));
        let mut none = config;
        none.robots.iter_mut().for_each(|r| r.arcos = None);
        assert!(matches!(fleet_of(&none, None), Err(FleetError::NoArcosRobots)));
    }
}
