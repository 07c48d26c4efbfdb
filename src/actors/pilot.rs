//! The pilot of robots on ARCOS in a simulated mission: each robot's odometry pose goes into the
//! simulated world (anchored where it started there), and the velocity its course following wants
//! goes out to the robot as VEL / RVEL. Its conditions (stall, e-stop, low battery) are reported as
//! health events when they start or end.

use std::collections::BTreeMap;
use std::sync::Arc;

use ractor::ActorRef;

use super::telemetry::{health, HealthKind, HubMsg, SourceId, SourcePart};
use super::Timebase;
use crate::config::Config;
use crate::drivers::arcos::client::ArcosRobot;
use crate::drivers::sim::drivers::SimHandle;
use crate::model::motion::{arc_step, ArcInput};
use crate::model::pose::Pose2;

/// How often the pilot couples robots on ARCOS with the world (50 ms; the robots send SIPs every 100).
pub const PILOT_PERIOD_NS: i64 = 50_000_000;

/// Below this a robot's battery is reported low (the AmigoBot's and Pioneer's 12 V lead-acid).
const LOW_BATTERY_V: f64 = 11.0;

/// A robot on ARCOS: the world's index of it, its connection, the world pose it started at, and
/// its first odometry reading (mm, mm, rad) that the world pose is anchored to.
struct ExternalRobot {
    id: String,
    index: usize,
    robot: Arc<ArcosRobot>,
    start_in_world: Pose2,
    first_odometry: Option<Pose2>,
    /// β·D_RL: wheel speeds → turn rate.
    effective_base_m: f64,
    /// SIPs already mirrored into the world.
    sips_seen: u64,
    /// The robot's conditions last reported: stalled, e-stop, battery low.
    conditions: (bool, bool, bool),
}

/// Why the pilot could not take a robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robot {0} on ARCOS is not in the simulated world")]
pub struct NotInWorld(pub String);

pub struct Pilot {
    robots: Vec<ExternalRobot>,
}

impl Pilot {
    /// Takes the robots on ARCOS (by id) of `config`, at their start poses in `sim`.
    pub fn new(
        config: &Config,
        arcos: &BTreeMap<String, Arc<ArcosRobot>>,
        sim: &SimHandle,
    ) -> Result<Self, NotInWorld> {
        let world = sim.lock();
        let mut robots = Vec::new();
        for m in config.members() {
            let Some(robot) = arcos.get(&m.id) else { continue };
            let index =
                world.robots().iter().position(|r| r.id == m.id).ok_or_else(|| NotInWorld(m.id.clone()))?;
            let start_in_world = world.truth(index).ok_or_else(|| NotInWorld(m.id.clone()))?;
            robots.push(ExternalRobot {
                id: m.id.clone(),
                index,
                robot: robot.clone(),
                start_in_world,
                first_odometry: None,
                effective_base_m: m.beta * m.wheel_base_m,
                sips_seen: 0,
                conditions: (false, false, false),
            });
        }
        Ok(Pilot { robots })
    }

    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// One coupling step for every robot.
    pub fn step(&mut self, sim: &SimHandle, hub: &ActorRef<HubMsg>, timebase: &Timebase) {
        let mut world = sim.lock();
        for e in &mut self.robots {
            let link = e.robot.link();
            let state = crate::sync::lock(&link.shared).state.clone();
            // A stall, an e-stop or a low battery is an operator's business: a health event when it
            // starts or ends.
            let conditions =
                (state.stalled, state.estop, state.battery_v > 0.0 && state.battery_v < LOW_BATTERY_V);
            if state.sips > 0 && conditions != e.conditions {
                e.conditions = conditions;
                let mut what = Vec::new();
                if conditions.0 {
                    what.push("stalled".to_owned());
                }
                if conditions.1 {
                    what.push("emergency stop".to_owned());
                }
                if conditions.2 {
                    what.push(format!("battery low ({:.1} V)", state.battery_v));
                }
                let message = if what.is_empty() { "ok".to_owned() } else { what.join(", ") };
                let kind = if what.is_empty() { HealthKind::Sample } else { HealthKind::Warning };
                health(hub, &SourceId::new(&e.id, SourcePart::Arcos), kind, message);
            }
            if state.sips > e.sips_seen {
                e.sips_seen = state.sips;
                let odometry = Pose2::new(state.x_mm * 1e-3, state.y_mm * 1e-3, state.heading_rad);
                let first = *e.first_odometry.get_or_insert(odometry);
                let at_report = e.start_in_world.compose(&first.inverse().compose(&odometry));
                let v = 0.5 * (state.left_mps + state.right_mps);
                let w = (state.right_mps - state.left_mps) / e.effective_base_m;
                // Carried forward over the time since the SIP arrived, at its velocity.
                let age_s = state.received_at.map_or(0.0, |t| t.elapsed().as_secs_f64()) * timebase.factor;
                let input = ArcInput { distance_m: v * age_s, turn_rad: w * age_s };
                let now = Pose2::from_vector(&arc_step(&at_report.to_vector(), &input));
                world.set_external_state(e.index, &now, (v, w));
            }
            if let Some((v, w)) = world.commanded_velocity(e.index) {
                link.drive((v * 1e3).round() as i32, w.to_degrees().round() as i32);
            }
        }
    }
}
