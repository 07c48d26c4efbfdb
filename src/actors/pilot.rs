//! The pilot of robots on ARCOS in a mission: each robot's odometry pose goes into the simulated
//! world (anchored where it started there, and re-anchored where it was when a new connection
//! starts its own counters), and the velocity its course following wants goes out to the robot as
//! VEL / RVEL — unless the robot must stop. Its conditions (stall, e-stop, low battery) and its
//! safety stops are reported as health events when they start or end.
//!
//! The safety rule (the robots are heavy and move): a robot whose data is stale (no SIP for
//! `safety.stale_after_ms`, or no connection), whose estimate is stale, or whose estimated position
//! is more uncertain than `safety.max_position_sigma_m` is commanded to stop, again at every step,
//! until it is localized again. While its data is stale the world holds it where it was last
//! reported instead of carrying it on at its last speed, and while any robot is stopped the whole
//! formation holds (the course does not advance): the group waits for it, and the leader, which
//! keeps it in view, can localize it again.
//!
//! A member on its own computer (`link = "zenoh"`) is not driven from here — the world steers it
//! on the estimates it reports — but it is held to the same rule: while its estimate is stale
//! (its process died, the network is cut) or uncertain, the group waits for it.
//!
//! The pilot never opens a connection: only the robot's drivers do, paced by their supervisor.

use std::collections::BTreeMap;
use std::sync::Arc;

use ractor::ActorRef;

use super::telemetry::{health, HealthKind, HubMsg, SourceId, SourcePart};
use super::{EstimateBoard, Timebase};
use crate::config::{Config, SafetyConfig, SimstatFrame};
use crate::drivers::arcos::client::ArcosRobot;
use crate::drivers::arcos::sim_link::WholeDegreeHeading;
use crate::drivers::sim::drivers::SimHandle;
use crate::model::motion::{arc_step, ArcInput};
use crate::model::pose::Pose2;
use crate::model::time::secs_to_ns;

/// How often the pilot couples robots on ARCOS with the world (50 ms; the robots send SIPs every 100).
pub const PILOT_PERIOD_NS: i64 = 50_000_000;

/// Below this a robot's battery is reported low (the AmigoBot's and Pioneer's 12 V lead-acid).
const LOW_BATTERY_V: f64 = 11.0;

/// Why a robot is stopped for safety. Two reasons of the same kind with other figures
/// (a σ, a data age) are the same reason: a health event says when the kind changes.
#[derive(Debug, Clone, PartialEq)]
enum StopReason {
    /// No SIP for this long, or (`None`) no connection.
    NoData {
        age_ms: Option<i64>,
    },
    NotLocalized,
    /// Its estimate is from before its data came back.
    CatchingUp,
    EstimateStale {
        age_ms: i64,
    },
    Uncertain {
        sigma_m: f64,
        max_m: f64,
    },
}

impl StopReason {
    fn same_kind(&self, other: &StopReason) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::NoData { age_ms: Some(a) } => write!(f, "no data from the robot for {a} ms"),
            StopReason::NoData { age_ms: None } => f.write_str("no data from the robot: no connection"),
            StopReason::NotLocalized => f.write_str("not localized yet"),
            StopReason::CatchingUp => f.write_str("its estimate has not caught up with the outage yet"),
            StopReason::EstimateStale { age_ms } => write!(f, "its estimate is {age_ms} ms old"),
            StopReason::Uncertain { sigma_m, max_m } => {
                write!(f, "position uncertain (σ {:.0} mm > {:.0} mm)", sigma_m * 1e3, max_m * 1e3)
            }
        }
    }
}

/// The longest the world carries a robot on at its reported velocity past its last SIP.
const MAX_CARRY_NS: i64 = 250_000_000;

/// Where a connection's odometry frame sits in the world.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    connection: u64,
    world_from_odometry: Pose2,
    /// SIPs of this connection already mirrored.
    sips_seen: u64,
}

/// A robot on ARCOS: the world's index of it, its connection and how its odometry maps to the
/// world.
struct ExternalRobot {
    id: String,
    index: usize,
    robot: Arc<ArcosRobot>,
    anchor: Option<Anchor>,
    /// Where the world last put it (its start until the first SIP).
    last_in_world: Pose2,
    /// A simulator's robot: where its simulator's frame sits in the world (the identity when its
    /// map is the scenario's, else anchored at its first SIMSTAT, which is absolute: it does not
    /// restart with a connection).
    world_from_simulator: Option<Pose2>,
    /// SIMSTAT's whole-degree heading refined by the odometry's.
    simstat_heading: WholeDegreeHeading,
    /// β·D_RL: wheel speeds → turn rate.
    effective_base_m: f64,
    /// The robot's conditions last reported: stalled, e-stop, battery low.
    conditions: (bool, bool, bool),
    guard: Guard,
}

/// A robot the group waits for while it is stopped for safety: a robot on ARCOS, or a member on
/// its own computer (which the world steers on its reported estimate).
struct Guard {
    id: String,
    /// Why it is stopped (`None`: it drives), as last reported.
    stopped: Option<StopReason>,
    /// Its safety stops: when each began and ended (mission time; the last one open while it is
    /// stopped).
    stops: Vec<(i64, Option<i64>)>,
    /// The stamp of its estimate last seen, and when (pilot time, ns).
    estimate_seen: Option<(i64, i64)>,
    /// When its data came back after being stale (robot clock): an estimate from before then
    /// has not seen the outage yet and does not count.
    resumed_ns: i64,
}

impl Guard {
    fn new(id: &str) -> Self {
        Guard {
            id: id.to_owned(),
            stopped: None,
            stops: Vec::new(),
            estimate_seen: None,
            resumed_ns: i64::MIN,
        }
    }

    /// Takes `why` as the robot's state at `now_ns`: a health event when the kind of reason
    /// changes (not when only its figures do: a σ, a data age), and the stop's start or end.
    fn set(&mut self, why: Option<StopReason>, now_ns: i64, hub: &ActorRef<HubMsg>) {
        if why == self.stopped {
            return;
        }
        let same_kind = match (&why, &self.stopped) {
            (Some(a), Some(b)) => a.same_kind(b),
            (a, b) => a.is_none() && b.is_none(),
        };
        if !same_kind {
            let (kind, message) = match &why {
                Some(w) => (HealthKind::Warning, format!("stopped: {w}")),
                None => (HealthKind::Sample, "driving: localized".to_owned()),
            };
            tracing::info!(robot = %self.id, %message, "safety");
            health(hub, &SourceId::new(&self.id, SourcePart::Pilot), kind, message);
        }
        match (&self.stopped, &why, self.stops.last_mut()) {
            (None, Some(_), _) => self.stops.push((now_ns, None)),
            (Some(_), None, Some((_, end))) => *end = Some(now_ns),
            _ => {}
        }
        self.stopped = why;
    }
}

/// Waits until every robot on ARCOS has answered its handshake as the platform it is configured
/// as (its drivers open the connections, and their supervisor retries). A robot that does not
/// within its connection's handshake budget — or says it is another platform — is an error that
/// names it and says what failed: a mission does not run without its robots.
pub async fn await_connections(arcos: &BTreeMap<String, Arc<ArcosRobot>>) -> Result<(), String> {
    use crate::drivers::arcos::client::ArcosError;
    for (id, robot) in arcos {
        let c = robot.config();
        let budget = c.handshake_timeout * (4 + 3 * c.handshake_retries.max(1));
        let deadline = tokio::time::Instant::now() + budget;
        loop {
            let link = robot.current();
            let failed = link.as_ref().and_then(|l| l.failed());
            if let Some(e @ ArcosError::WrongPlatform { .. }) = &failed {
                return Err(format!("robot {id}: {e}"));
            }
            if failed.is_none()
                && link.as_ref().is_some_and(|l| crate::sync::lock(&l.shared).identity.is_some())
            {
                break;
            }
            if tokio::time::Instant::now() >= deadline {
                let why = failed.map_or_else(|| "no answer".to_owned(), |e| e.to_string());
                return Err(format!(
                    "robot {id} on ARCOS at {} did not connect within {:.1} s ({why}): check that it (or its simulator) is on and the address",
                    c.address,
                    budget.as_secs_f64()
                ));
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    }
    Ok(())
}

/// Why the pilot could not take a robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robot {0} on ARCOS is not in the simulated world")]
pub struct NotInWorld(pub String);

pub struct Pilot {
    robots: Vec<ExternalRobot>,
    /// Members on their own computers: not driven from here (the world steers them on the
    /// estimates they report), but held to the same rule — the group waits while one's estimate
    /// is stale (its process died, the network is cut) or uncertain.
    remote: Vec<Guard>,
    safety: SafetyConfig,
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
        for r in &config.robots {
            let Some(robot) = arcos.get(&r.id) else { continue };
            let index =
                world.robots().iter().position(|w| w.id == r.id).ok_or_else(|| NotInWorld(r.id.clone()))?;
            let start_in_world = world.truth(index).ok_or_else(|| NotInWorld(r.id.clone()))?;
            robots.push(ExternalRobot {
                id: r.id.clone(),
                index,
                robot: robot.clone(),
                anchor: None,
                last_in_world: start_in_world,
                // The world's coordinates are the scenario's.
                world_from_simulator: r
                    .arcos
                    .as_ref()
                    .filter(|a| a.simstat_frame == SimstatFrame::Scenario)
                    .map(|_| Pose2::new(0.0, 0.0, 0.0)),
                simstat_heading: WholeDegreeHeading::default(),
                effective_base_m: r.beta * r.wheel_base_m,
                conditions: (false, false, false),
                guard: Guard::new(&r.id),
            });
        }
        let remote =
            config.members().into_iter().filter(|m| !m.link.is_sim()).map(|m| Guard::new(&m.id)).collect();
        Ok(Pilot { robots, remote, safety: config.safety.clone() })
    }

    pub fn is_empty(&self) -> bool {
        self.robots.is_empty() && self.remote.is_empty()
    }

    /// Every robot the group waits for when it is stopped.
    fn guards(&self) -> impl Iterator<Item = &Guard> {
        self.robots.iter().map(|e| &e.guard).chain(&self.remote)
    }

    /// The robots stopped for safety, with why.
    pub fn stopped(&self) -> BTreeMap<String, String> {
        self.guards().filter_map(|g| Some((g.id.clone(), g.stopped.as_ref()?.to_string()))).collect()
    }

    /// Why the mission cannot go on, if a robot has been stopped longer than
    /// `safety.max_stopped_s` of the run (mission time `now_ns`; the run began at `run_ns`, and
    /// standing still before it is the initialization's): the group would wait for it for good.
    pub fn stopped_too_long(&self, now_ns: i64, run_ns: i64) -> Option<String> {
        let limit_ns = secs_to_ns(self.safety.max_stopped_s);
        self.guards().find_map(|e| {
            let why = e.stopped.as_ref()?;
            let &(began, None) = e.stops.last()? else { return None };
            let began = began.max(run_ns);
            (now_ns - began > limit_ns).then(|| {
                format!(
                    "robot {} has been stopped for {:.0} s ({why}) and it has not been localized again: the group cannot go on without it (safety.max_stopped_s)",
                    e.id,
                    (now_ns - began) as f64 * 1e-9
                )
            })
        })
    }

    /// How long each robot was stopped for safety between `from_ns` and `to_ns` (mission time, s).
    pub fn stopped_seconds(&self, from_ns: i64, to_ns: i64) -> BTreeMap<String, f64> {
        let overlap = |&(begin, end): &(i64, Option<i64>)| {
            (end.unwrap_or(to_ns).min(to_ns) - begin.max(from_ns)).max(0) as f64 * 1e-9
        };
        self.guards().map(|g| (g.id.clone(), g.stops.iter().map(overlap).sum())).collect()
    }

    /// One coupling step for every robot.
    pub fn step(
        &mut self,
        sim: &SimHandle,
        hub: &ActorRef<HubMsg>,
        timebase: &Timebase,
        board: &EstimateBoard,
    ) {
        let now_ns = timebase.now_ns();
        let stale_ns = secs_to_ns(self.safety.stale_after_ms * 1e-3);
        let mut world = sim.lock();
        for e in &mut self.robots {
            let link = e.robot.current().filter(|l| l.failed().is_none());
            let (state, sim_truth) = match link.as_ref() {
                Some(l) => {
                    let shared = crate::sync::lock(&l.shared);
                    (Some(shared.state.clone()), shared.sim_truth)
                }
                None => (None, None),
            };
            if let Some(state) = state.as_ref().filter(|s| s.sips > 0) {
                report_conditions(e, state, hub);
            }
            // The age of the newest SIP, in mission time.
            let age_ns = state
                .as_ref()
                .and_then(|s| s.received_at)
                .map(|t| (t.elapsed().as_secs_f64() * timebase.factor * 1e9) as i64);
            let fresh = age_ns.is_some_and(|a| a <= stale_ns);
            if fresh && matches!(e.guard.stopped, Some(StopReason::NoData { .. })) {
                e.guard.resumed_ns = e.robot.now_ns();
            }
            match state.as_ref().filter(|s| s.sips > 0) {
                Some(s) if fresh => mirror(e, s, sim_truth.as_ref(), age_ns.unwrap_or(0), &mut world),
                // Stale or gone: held where it was last seen, not carried on at its last speed.
                _ => world.set_external_state(e.index, &e.last_in_world, (0.0, 0.0)),
            }

            let why = if !fresh {
                Some(StopReason::NoData { age_ms: age_ns.map(|a| a / 1_000_000) })
            } else {
                unlocalized(&mut e.guard, board.get(&e.id).as_ref(), now_ns, &self.safety)
            };
            e.guard.set(why, now_ns, hub);
            let Some(link) = link else { continue };
            match (&e.guard.stopped, world.commanded_velocity(e.index)) {
                (None, Some((v, w))) => link.drive((v * 1e3).round() as i32, w.to_degrees().round() as i32),
                _ => link.drive(0, 0),
            }
        }
        for g in &mut self.remote {
            let why = unlocalized(g, board.get(&g.id).as_ref(), now_ns, &self.safety);
            g.set(why, now_ns, hub);
        }
        // The group waits for a robot that is stopped (and the leader keeps it in view).
        world.set_paused(self.guards().any(|g| g.stopped.is_some()));
    }
}

/// Why the robot's estimate does not localize it well enough to drive (`None`: it does).
fn unlocalized(
    e: &mut Guard,
    estimate: Option<&crate::report::EstimateSample>,
    now_ns: i64,
    safety: &SafetyConfig,
) -> Option<StopReason> {
    let Some(estimate) = estimate else { return Some(StopReason::NotLocalized) };
    if estimate.stamp_ns < e.resumed_ns {
        return Some(StopReason::CatchingUp);
    }
    match e.estimate_seen {
        Some((stamp, _)) if stamp == estimate.stamp_ns => {}
        _ => e.estimate_seen = Some((estimate.stamp_ns, now_ns)),
    }
    // Stale when it has not changed for the limit, or — where its instant in the pilot's clock
    // is known (a member on its own computer) — when it is that old: an estimate that changed
    // may still be from before an outage its robot has not caught up with.
    let unchanged_ns = e.estimate_seen.map_or(0, |(_, seen)| now_ns - seen);
    let age_ns = estimate.stamp_leader_ns.map_or(unchanged_ns, |t| unchanged_ns.max(now_ns - t));
    if age_ns > secs_to_ns(safety.estimate_stale_after_ms * 1e-3) {
        return Some(StopReason::EstimateStale { age_ms: age_ns / 1_000_000 });
    }
    let sigma_m = estimate.ar.position_sigma_m();
    let max_m = safety.max_position_sigma_m;
    (!(sigma_m <= max_m)).then_some(StopReason::Uncertain { sigma_m, max_m })
}

/// Puts the robot where its odometry says, in the world: each connection's odometry frame is
/// anchored where the robot was when that connection's first SIP came (the start for the first).
/// A simulator's robot goes where its SIMSTAT says instead (its truth: what the simulated sensors
/// then see and what the robot is scored against — its estimator never reads it).
fn mirror(
    e: &mut ExternalRobot,
    s: &crate::drivers::arcos::client::RobotState,
    sim_truth: Option<&crate::drivers::arcos::sim_link::SimTruth>,
    age_ns: i64,
    world: &mut crate::drivers::sim::world::SimWorld,
) {
    let odometry = Pose2::new(s.x_mm * 1e-3, s.y_mm * 1e-3, s.heading_rad);
    let anchor = match e.anchor {
        Some(a) if a.connection == s.connection => e.anchor.insert(a),
        _ => e.anchor.insert(Anchor {
            connection: s.connection,
            world_from_odometry: e.last_in_world.compose(&odometry.inverse()),
            sips_seen: 0,
        }),
    };
    if s.sips <= anchor.sips_seen {
        // No new SIP: the world carries the robot on at its last velocity, but not for long — past
        // that it stays where the carrying left it (and is not pulled back when it goes stale).
        if age_ns > MAX_CARRY_NS {
            if let Some(here) = world.truth(e.index) {
                world.set_external_state(e.index, &here, (0.0, 0.0));
                e.last_in_world = here;
            }
        }
        return;
    }
    anchor.sips_seen = s.sips;
    let at_report = match sim_truth {
        Some(t) => {
            let heading = e.simstat_heading.heading(s.connection, t.theta_rad, s.heading_rad);
            let truth = Pose2::new(t.x_m, t.y_m, heading);
            let last = e.last_in_world;
            e.world_from_simulator.get_or_insert_with(|| last.compose(&truth.inverse())).compose(&truth)
        }
        None => anchor.world_from_odometry.compose(&odometry),
    };
    let v = 0.5 * (s.left_mps + s.right_mps);
    let w = (s.right_mps - s.left_mps) / e.effective_base_m;
    // Carried forward over the (short) time since the SIP arrived, at its velocity.
    let age_s = age_ns.clamp(0, MAX_CARRY_NS) as f64 * 1e-9;
    let input = ArcInput { distance_m: v * age_s, turn_rad: w * age_s };
    let now = Pose2::from_vector(&arc_step(&at_report.to_vector(), &input));
    world.set_external_state(e.index, &now, (v, w));
    e.last_in_world = now;
}

/// A stall, an e-stop or a low battery is an operator's business: a health event when it starts
/// or ends.
fn report_conditions(
    e: &mut ExternalRobot,
    state: &crate::drivers::arcos::client::RobotState,
    hub: &ActorRef<HubMsg>,
) {
    let conditions = (state.stalled, state.estop, state.battery_v > 0.0 && state.battery_v < LOW_BATTERY_V);
    if conditions == e.conditions {
        return;
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actors::telemetry::TelemetryHub;
    use crate::config::network::MemberLink;
    use crate::drivers::clock::ScaledClock;
    use crate::drivers::sim::world::SimWorld;
    use crate::model::belief::Belief;
    use crate::report::EstimateSample;
    use nalgebra::Matrix3;
    use ractor::Actor;

    /// A member on its own computer is held to the safety rule on the estimates it reports: the
    /// group waits while it has none, while the one it reported stops changing (its process
    /// died, the network is cut), and while it is too uncertain; it drives again on a fresh one.
    #[tokio::test(start_paused = true)]
    async fn the_group_waits_for_a_remote_member_without_a_fresh_certain_estimate() {
        let mut cfg = Config::embedded_default().unwrap();
        let id = cfg.members()[0].id.clone();
        cfg.robots.iter_mut().find(|r| r.id == id).unwrap().link = MemberLink::Zenoh;
        let timebase = Timebase { clock: Arc::new(ScaledClock::new(1.0)), factor: 1.0 };
        let sim = SimHandle::new(SimWorld::new(&cfg).unwrap(), timebase.clock.clone());
        let (hub, _) = Actor::spawn(None, TelemetryHub, ()).await.unwrap();
        let board = EstimateBoard::default();
        let mut pilot = Pilot::new(&cfg, &BTreeMap::new(), &sim).unwrap();
        assert!(!pilot.is_empty(), "the remote member is the pilot's to guard");
        let step = |pilot: &mut Pilot| {
            pilot.step(&sim, &hub, &timebase, &board);
            (pilot.stopped().get(&id).cloned(), sim.lock().paused())
        };
        let post_at = |stamp_ns: i64, stamp_leader_ns: Option<i64>, sigma_m: f64| {
            let cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(sigma_m.powi(2), sigma_m.powi(2), 1e-4));
            let ar = Belief::new(Pose2::new(0.0, 0.0, 0.0), cov);
            board.post(&id, EstimateSample { stamp_ns, stamp_leader_ns, ar, br: None });
        };
        let post = |stamp_ns: i64, sigma_m: f64| post_at(stamp_ns, None, sigma_m);

        assert_eq!(step(&mut pilot), (Some("not localized yet".into()), true));
        post(1, 0.01);
        assert_eq!(step(&mut pilot), (None, false), "localized: it drives");
        // The same report for longer than safety.estimate_stale_after_ms.
        let stale_ms = cfg.safety.estimate_stale_after_ms as u64;
        tokio::time::sleep(std::time::Duration::from_millis(stale_ms + 100)).await;
        let (why, paused) = step(&mut pilot);
        assert!(why.as_deref().is_some_and(|w| w.starts_with("its estimate is")) && paused, "{why:?}");
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        assert!(step(&mut pilot).1, "still waiting for it");
        post(2, 0.01);
        assert_eq!(step(&mut pilot), (None, false), "a fresh report: it drives again");
        post(3, 2.0 * cfg.safety.max_position_sigma_m);
        let (why, paused) = step(&mut pilot);
        assert!(why.as_deref().is_some_and(|w| w.starts_with("position uncertain")) && paused, "{why:?}");
        let stopped_s = pilot.stopped_seconds(0, timebase.now_ns());
        // Stopped 0.5 s for the stale estimate; the stop for uncertainty has just begun.
        assert!((stopped_s[&id] - 0.5).abs() < 0.01, "{stopped_s:?}");
        // A report that changed, but whose instant in the leader's clock (by the member's clock
        // estimate) is older than the limit: made before an outage its robot has not caught up
        // with yet (its odometry cut off with its link). Then one of now.
        let now_ns = timebase.now_ns();
        let old_ns = now_ns - (stale_ms as i64 + 500) * 1_000_000;
        post_at(4, Some(old_ns), 0.01);
        let (why, paused) = step(&mut pilot);
        assert!(why.as_deref().is_some_and(|w| w.starts_with("its estimate is 1")) && paused, "{why:?}");
        post_at(5, Some(now_ns), 0.01);
        assert_eq!(step(&mut pilot), (None, false), "a report of now: it drives");
        hub.stop(None);
    }

    #[test]
    fn a_stop_reason_is_the_same_reason_whatever_its_figures() {
        let uncertain = |sigma_m| StopReason::Uncertain { sigma_m, max_m: 0.15 };
        assert!(uncertain(0.151).same_kind(&uncertain(0.221)));
        let no_data = StopReason::NoData { age_ms: Some(700) };
        assert!(no_data.same_kind(&StopReason::NoData { age_ms: None }));
        assert!(!StopReason::CatchingUp.same_kind(&StopReason::EstimateStale { age_ms: 5 }));
        assert!(!no_data.same_kind(&uncertain(0.2)));
        // What operators read (and the mission's failure names).
        assert_eq!(uncertain(0.151).to_string(), "position uncertain (σ 151 mm > 150 mm)");
        assert_eq!(no_data.to_string(), "no data from the robot for 700 ms");
        assert_eq!(StopReason::NoData { age_ms: None }.to_string(), "no data from the robot: no connection");
        assert_eq!(StopReason::EstimateStale { age_ms: 812 }.to_string(), "its estimate is 812 ms old");
    }
}
