//! One mission: builds the simulated world and every actor of the fleet, runs the initialization
//! phase (robots still: clock sync, the leader's landmark fix, member fixes) and the run phase,
//! records estimates against ground truth, and at the end stops everything it started and reports.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, OnceLock};

use ractor::{Actor, ActorCell, ActorProcessingErr, ActorRef};

use super::blockage::{BlockageResolver, ResolverArgs, ResolverMsg};
use super::detector::{DetectorActor, DetectorArgs, DetectorMsg};
use super::fusion::{FusionActor, FusionArgs, FusionMsg, Phase};
use super::member::{AgentArgs, AgentMsg, MemberAgent, MemberProxy, ProxyArgs, ProxyMsg};
use super::robot::{RobotActor, RobotArgs, RobotMsg};
use super::sensor::{supervised, DriverFactory, SensorSpec, Sink};
use super::supervisor::{DriverSpec, MissionState, SupervisorMsg};
use super::telemetry::HubMsg;
use super::telemetry::{publish, HealthEvent, HealthKind, TelemetryEvent, TruthFn};
use super::{ActorResult, Backlog, EstimateBoard, Timebase};
use crate::config::{Config, Role};
use crate::drivers::arcos::client::{ArcosConfig, ArcosRobot};
use crate::drivers::arcos::sip::{PlatformParams, SIP_RATE_HZ};
use crate::drivers::clock::{Clock, ScaledClock};
use crate::drivers::link::{sim_link, LinkParams};
use crate::drivers::mock::PanicEvery;
use crate::drivers::sim::drivers::SimHandle;
use crate::drivers::sim::world::SimWorld;
use crate::drivers::{CommandedPtz, DriverError, PanCommand, Source};
use crate::eval::{
    sample_by_path, score, DetectionReport, HealthReport, ObservationCounts, Report, RobotReport,
    ScoredPoint, TrackSample,
};
use crate::vision::detect::TargetId;
use crate::vision::twin::ColorTarget;

/// A fault to inject into a driver (the failure drill).
#[derive(Debug, Clone, PartialEq)]
pub struct FaultInjection {
    /// Driver name, e.g. `leader/laser`.
    pub driver: String,
    pub panic_every_s: f64,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct MissionRequest {
    /// The scenario, overrides (seed, duration) already applied.
    pub config: Config,
    /// Sim seconds per tokio second (under a paused tokio clock, any factor runs as fast as possible).
    pub time_factor: f64,
    pub faults: Vec<FaultInjection>,
}

pub struct MissionArgs {
    pub id: u64,
    pub request: MissionRequest,
    pub supervisor: ActorRef<SupervisorMsg>,
    pub hub: ActorRef<HubMsg>,
}

pub enum MissionMsg {
    Begin,
    /// Couples the robots on ARCOS with the world: their odometry pose in, course following out.
    Pilot,
    HealthTick,
    EndInit,
    Record,
    Finish,
    Stop,
    Fail(String),
}

pub struct MissionActor;

struct Children {
    leader: ActorRef<RobotMsg>,
    proxies: BTreeMap<String, ActorRef<ProxyMsg>>,
    fusion: ActorRef<FusionMsg>,
    detector: ActorRef<DetectorMsg>,
    resolver: ActorRef<ResolverMsg>,
    agents: BTreeMap<String, ActorRef<AgentMsg>>,
    cells: Vec<ActorCell>,
    /// What health reports on for each actor: its name, cell and mailbox backlog where counted.
    watched: Vec<(String, ActorCell, Option<Backlog>)>,
}

pub struct MissionRuntime {
    id: u64,
    config: Config,
    faults: Vec<FaultInjection>,
    supervisor: ActorRef<SupervisorMsg>,
    hub: ActorRef<HubMsg>,
    timebase: Timebase,
    sim: Option<SimHandle>,
    board: EstimateBoard,
    children: Option<Children>,
    tracks: BTreeMap<String, Vec<TrackSample>>,
    init_end_ns: i64,
    finished: bool,
    timers: Vec<tokio::task::JoinHandle<()>>,
    /// Robots on ARCOS and where their odometry is anchored in the world.
    external: Vec<ExternalRobot>,
}

/// A robot on ARCOS: the world's index of it, its connection, the world pose it started at, and
/// its first odometry reading (mm, mm, rad) that the world pose is anchored to.
struct ExternalRobot {
    index: usize,
    robot: Arc<ArcosRobot>,
    start_in_world: crate::model::pose::Pose2,
    first_odometry: Option<crate::model::pose::Pose2>,
    /// β·D_RL: wheel speeds → turn rate.
    effective_base_m: f64,
    /// SIPs already mirrored into the world.
    sips_seen: u64,
    /// The robot's conditions last reported: stalled, e-stop, battery low.
    conditions: (bool, bool, bool),
}

/// Below this a robot's battery is reported low (the AmigoBot's and Pioneer's 12 V lead-acid).
const LOW_BATTERY_V: f64 = 11.0;

/// A sink that casts a driver's samples to `actor`, counting them in its backlog.
fn sink_to<T: Send + 'static, M: ractor::Message>(
    actor: &ActorRef<M>,
    backlog: &Backlog,
    wrap: fn(Vec<T>) -> M,
) -> Sink<T> {
    let (a, b) = (actor.clone(), backlog.clone());
    Arc::new(move |v| {
        b.sent();
        let _ = a.cast(wrap(v));
    })
}

/// A factory of simulated drivers of robot `id` (a fresh handle on the shared world each restart).
fn from_sim<T, D>(
    sim: &SimHandle,
    id: &str,
    make: fn(&SimHandle, &str) -> Result<D, DriverError>,
) -> DriverFactory<T>
where
    D: Source<T> + 'static,
{
    let (s, id) = (sim.clone(), id.to_owned());
    Arc::new(move || Ok(Box::new(make(&s, &id)?) as Box<dyn Source<T>>))
}

/// How often the pilot couples robots on ARCOS with the world (50 ms; the robots send SIPs every 100).
const PILOT_PERIOD_NS: i64 = 50_000_000;

fn s_to_ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

impl MissionRuntime {
    fn name(&self, what: &str) -> String {
        format!("m{}/{what}", self.id)
    }

    async fn update(&self, state: MissionState, report: Option<Report>, error: Option<String>) {
        let id = self.id;
        if state.is_finished() {
            let _ = self
                .supervisor
                .call(
                    |ack| SupervisorMsg::MissionUpdate { id, state, report, error, ack: Some(ack) },
                    Some(std::time::Duration::from_secs(10)),
                )
                .await;
        } else {
            let _ =
                self.supervisor.cast(SupervisorMsg::MissionUpdate { id, state, report, error, ack: None });
        }
    }

    /// Asks the supervisor to run a driver of robot `robot`, feeding `sink`.
    async fn spawn_driver<T: Send + 'static>(
        &self,
        robot: &str,
        kind: &str,
        rate_hz: f64,
        blocking: bool,
        make: DriverFactory<T>,
        sink: Sink<T>,
    ) -> Result<(), String> {
        let name = format!("{robot}/{kind}");
        let period_ns = s_to_ns(1.0 / rate_hz);
        let sv = &self.config.supervision;
        let stale_after_ns =
            s_to_ns((sv.stale_periods * period_ns as f64 * 1e-9).max(sv.min_stale_ms * 1e-3));
        // The failure drill: the driver panics at every multiple of its period.
        let make =
            match self.faults.iter().find(|f| f.driver == name).map(|f| s_to_ns(f.panic_every_s)) {
                None => make,
                Some(period_ns) => {
                    let clock = self.timebase.clock.clone();
                    Arc::new(move || {
                        let next_panic_ns = (clock.now_ns() / period_ns + 1) * period_ns;
                        Ok(Box::new(PanicEvery {
                            inner: make()?,
                            clock: clock.clone(),
                            period_ns,
                            next_panic_ns,
                        }) as Box<dyn Source<T>>)
                    }) as DriverFactory<T>
                }
            };
        let sensor = SensorSpec {
            name: name.clone(),
            actor_name: Some(self.name(&name)),
            poll_every_ns: (period_ns / 2).max(1_000_000),
            stale_after_ns,
            timebase: self.timebase.clone(),
            sink,
            blocking,
            hub: self.hub.clone(),
        };
        let spawn = supervised(sensor, make);
        let spec = DriverSpec {
            mission: self.id,
            name,
            spawn,
            policy: self.config.supervision.clone(),
            timebase: self.timebase.clone(),
        };
        ractor::call!(self.supervisor, SupervisorMsg::SpawnDriver, spec).map_err(|e| e.to_string())?
    }

    async fn begin(&mut self, myself: &ActorRef<MissionMsg>) -> Result<(), ActorProcessingErr> {
        let cfg = self.config.clone();
        if cfg.robots.iter().any(|r| r.arcos.is_some()) && (self.timebase.factor - 1.0).abs() > 1e-9 {
            return Err("robots on ARCOS run in real time: use a time scale of 1".into());
        }
        let mut world = SimWorld::new(&cfg)?;
        self.init_end_ns = s_to_ns(cfg.mission.init_s);
        world.hold_until(self.init_end_ns);
        let frame = *world.frame();
        let course = cfg.course.course();
        let sim = SimHandle::new(world, self.timebase.clock.clone());
        self.sim = Some(sim.clone());
        let truth_sim = sim.clone();
        let truth: TruthFn = Arc::new(move |robot, stamp_ns| {
            let world = truth_sim.lock();
            let i = world.robots().iter().position(|r| r.id == robot)?;
            let t = world.truth_at(i, world.robots()[i].clock_to_sim_ns(stamp_ns))?;
            Some([t.x_m, t.y_m, t.heading_rad])
        });
        let _ = self.hub.cast(HubMsg::SetTruth(Some(truth)));
        let me = myself.get_cell();
        let tb = self.timebase.clone();
        let leader_cfg = cfg.leader().ok_or("scenario has no leader")?.clone();
        let (leader_backlog, fusion_backlog, detector_backlog) =
            (Backlog::default(), Backlog::default(), Backlog::default());

        let (leader, _) = Actor::spawn_linked(
            Some(self.name("leader/robot")),
            RobotActor,
            RobotArgs {
                id: leader_cfg.id.clone(),
                params: leader_cfg.estimator_params(&cfg.filter),
                hub: self.hub.clone(),
                board: self.board.clone(),
                timebase: tb.clone(),
                publish_every_ns: 100_000_000,
                backlog: leader_backlog.clone(),
            },
            me.clone(),
        )
        .await?;

        // Proxies forward member estimates to the fusion actor and the resolver, spawned after them.
        let fusion_cell: Arc<OnceLock<ActorRef<FusionMsg>>> = Arc::new(OnceLock::new());
        let resolver_cell: Arc<OnceLock<ActorRef<ResolverMsg>>> = Arc::new(OnceLock::new());
        let link_params = LinkParams::from_config(&cfg.link);
        let mut proxies = BTreeMap::new();
        let mut agent_links = BTreeMap::new();
        for (i, m) in cfg.members().into_iter().enumerate() {
            let (leader_end, member_end) =
                sim_link(link_params, self.timebase.clock.clone(), cfg.scenario.seed ^ (0xA5A5 + i as u64));
            let member_end =
                member_end.with_local_clock(s_to_ns(m.sim.clock_offset_ms * 1e-3), m.sim.clock_drift_ppm);
            agent_links.insert(m.id.clone(), member_end);
            let (f, r) = (fusion_cell.clone(), resolver_cell.clone());
            let r2 = resolver_cell.clone();
            let (proxy, _) = Actor::spawn_linked(
                Some(self.name(&format!("{}/proxy", m.id))),
                MemberProxy,
                ProxyArgs {
                    id: m.id.clone(),
                    link: Box::new(leader_end),
                    hub: self.hub.clone(),
                    on_estimate: Arc::new(move |e| {
                        if let Some(f) = f.get() {
                            let _ = f.cast(FusionMsg::MemberEstimate(e.clone()));
                        }
                        if let Some(r) = r.get() {
                            let _ = r.cast(ResolverMsg::MemberEstimate(e));
                        }
                    }),
                    on_sonar: Arc::new(move |from, id, range_m, stamp_ns| {
                        if let Some(r) = r2.get() {
                            let _ = r.cast(ResolverMsg::SonarReply { from, id, range_m, stamp_ns });
                        }
                    }),
                    timebase: tb.clone(),
                    poll_every_ns: 2_000_000,
                },
                me.clone(),
            )
            .await?;
            proxies.insert(m.id.clone(), proxy);
        }
        let member_radii: BTreeMap<String, f64> =
            cfg.members().iter().map(|m| (m.id.clone(), m.body_radius_m)).collect();
        let sonar_sigma = cfg
            .members()
            .iter()
            .filter_map(|m| m.sonar.as_ref())
            .map(|s| s.range_sigma_fraction)
            .fold(0.01, f64::max);
        let laser = leader_cfg.laser.clone().ok_or("the leader has no laser")?;
        let camera = leader_cfg.camera.clone().ok_or("the leader has no camera")?;
        let ptz = leader_cfg.ptz.clone().ok_or("the leader has no PTZ")?;
        let (resolver, _) = Actor::spawn_linked(
            Some(self.name("blockage")),
            BlockageResolver,
            ResolverArgs {
                leader: leader.clone(),
                proxies: proxies.clone(),
                members: member_radii.clone(),
                hub: self.hub.clone(),
                timebase: tb.clone(),
                relay_after_ns: s_to_ns(cfg.mission.relay_after_s),
                check_every_ns: 100_000_000,
                sonar_sigma_fraction: sonar_sigma,
                laser_sigma_m: laser.range_sigma_m,
            },
            me.clone(),
        )
        .await?;
        let pan_command: PanCommand = Arc::new(Mutex::new(None));
        let landmarks = cfg
            .landmarks
            .iter()
            .map(|l| {
                let p =
                    frame.world_from_surveyed(&crate::model::pose::Pose2::new(l.x_m, l.y_m, 0.0)).position();
                (l.id.clone(), (p, l.radius_m))
            })
            .collect();
        let (fusion, _) = Actor::spawn_linked(
            Some(self.name("fusion")),
            FusionActor,
            FusionArgs {
                leader: leader.clone(),
                proxies: proxies.clone(),
                resolver: Some(resolver.clone()),
                timebase: tb.clone(),
                laser: laser.spec(),
                laser_mount: laser.mount.pose(),
                camera_mount: camera.mount.pose(),
                camera_half_view_rad: camera.intrinsics.half_fov_rad(),
                pan_limits: (ptz.min_pan_deg.to_radians(), ptz.max_pan_deg.to_radians()),
                pan_command: pan_command.clone(),
                landmarks,
                frame_landmarks: cfg.world.frame_landmarks.clone(),
                members: member_radii,
                member_columns: cfg
                    .members()
                    .iter()
                    .filter_map(|m| m.target.as_ref().map(|t| (m.id.clone(), t.column_radius_m)))
                    .collect(),
                max_target_speed_mps: cfg.members().iter().map(|m| m.max_speed_mps).fold(0.0, f64::max),
                planned_members: cfg
                    .members()
                    .iter()
                    .map(|m| {
                        let plan = m.start.map(|p| p.pose()).unwrap_or_else(|| {
                            course.offset_pose(0.0, m.formation.ahead_m, m.formation.left_m)
                        });
                        (m.id.clone(), frame.world_from_surveyed(&plan).position())
                    })
                    .collect(),
                max_fix_disagreement_rad: 3f64.to_radians(),
                range_sigma_m: laser.range_sigma_m,
                bearing_sigma_rad: (camera.bearing_sigma_deg.powi(2) + ptz.pan_sigma_deg.powi(2))
                    .sqrt()
                    .to_radians(),
                gaze_every_ns: s_to_ns(1.0 / camera.rate_hz),
                backlog: fusion_backlog.clone(),
            },
            me.clone(),
        )
        .await?;
        let _ = fusion_cell.set(fusion.clone());
        let _ = resolver_cell.set(resolver.clone());

        let mut agents = BTreeMap::new();
        let mut agent_backlogs: BTreeMap<String, Backlog> = BTreeMap::new();
        for m in cfg.members() {
            let backlog = agent_backlogs.entry(m.id.clone()).or_default().clone();
            let Some(link) = agent_links.remove(&m.id) else { continue };
            let planned = frame.world_from_surveyed(
                &m.start
                    .map(|p| p.pose())
                    .unwrap_or_else(|| course.offset_pose(0.0, m.formation.ahead_m, m.formation.left_m)),
            );
            let (agent, _) = Actor::spawn_linked(
                Some(self.name(&format!("{}/agent", m.id))),
                MemberAgent,
                AgentArgs {
                    id: m.id.clone(),
                    params: m.estimator_params(&cfg.filter),
                    link: Box::new(link),
                    sync: cfg.clock_sync.clone(),
                    sonar: m.sonar.as_ref().map(|s| s.spec(m.body_radius_m)),
                    heading_prior: (planned.heading_rad, cfg.mission.member_heading_prior_deg.to_radians()),
                    timebase: tb.clone(),
                    board: Some(self.board.clone()),
                    poll_every_ns: 2_000_000,
                    report_every_ns: 100_000_000,
                    backlog,
                },
                me.clone(),
            )
            .await?;
            agents.insert(m.id.clone(), agent);
        }

        let targets: Vec<ColorTarget> = cfg
            .landmarks
            .iter()
            .map(|l| ColorTarget {
                id: TargetId::Landmark(l.id.clone()),
                color_rgb: l.color_rgb,
                radius_m: l.radius_m,
            })
            .chain(cfg.members().iter().filter_map(|m| {
                m.target.as_ref().map(|t| ColorTarget {
                    id: TargetId::Member(m.id.clone()),
                    color_rgb: t.color_rgb,
                    radius_m: t.column_radius_m,
                })
            }))
            .collect();
        let fusion_for_detector = fusion.clone();
        let fb = fusion_backlog.clone();
        let (detector, _) = Actor::spawn_linked(
            Some(self.name("detector")),
            DetectorActor,
            DetectorArgs {
                name: format!("{}/detector", leader_cfg.id),
                intrinsics: camera.intrinsics,
                mount_heading_rad: camera.mount.heading_deg.to_radians(),
                targets,
                sink: Arc::new(move |b| {
                    fb.sent();
                    let _ = fusion_for_detector.cast(FusionMsg::Detections(b));
                }),
                hub: self.hub.clone(),
                timebase: tb.clone(),
                backlog: detector_backlog.clone(),
            },
            me.clone(),
        )
        .await?;

        // Drivers, supervised by the supervisor.
        let lid = leader_cfg.id.clone();
        self.spawn_driver(
            &lid,
            "odometer",
            leader_cfg.odometer.rate_hz,
            false,
            from_sim(&sim, &lid, SimHandle::odometer),
            sink_to(&leader, &leader_backlog, RobotMsg::Odometer),
        )
        .await?;
        self.spawn_driver(
            &lid,
            "gyro",
            leader_cfg.gyro.rate_hz,
            false,
            from_sim(&sim, &lid, SimHandle::gyro),
            sink_to(&leader, &leader_backlog, RobotMsg::Gyro),
        )
        .await?;
        self.spawn_driver(
            &lid,
            "laser",
            laser.rate_hz,
            false,
            from_sim(&sim, &lid, SimHandle::laser),
            sink_to(&fusion, &fusion_backlog, FusionMsg::Laser),
        )
        .await?;
        // The camera renders (or decodes) frames in its poll: polled on the blocking pool.
        self.spawn_driver(
            &lid,
            "camera",
            camera.rate_hz,
            true,
            from_sim(&sim, &lid, SimHandle::camera),
            sink_to(&detector, &detector_backlog, DetectorMsg::Frames),
        )
        .await?;
        let ptz_driver: DriverFactory<crate::drivers::PanSample> = {
            let (s, id, cmd) = (sim.clone(), lid.clone(), pan_command.clone());
            Arc::new(move || {
                Ok(Box::new(CommandedPtz { inner: Box::new(s.ptz(&id)?), command: cmd.clone() })
                    as Box<dyn Source<_>>)
            })
        };
        self.spawn_driver(
            &lid,
            "ptz",
            ptz.rate_hz,
            false,
            ptz_driver,
            sink_to(&detector, &detector_backlog, DetectorMsg::Pan),
        )
        .await?;
        for m in cfg.members() {
            let Some(agent) = agents.get(&m.id).cloned() else { continue };
            let backlog = agent_backlogs.get(&m.id).cloned().unwrap_or_default();
            if let Some(arcos) = &m.arcos {
                self.spawn_arcos_member(m, arcos, &sim, &agent, &backlog).await?;
                continue;
            }
            self.spawn_driver(
                &m.id,
                "odometer",
                m.odometer.rate_hz,
                false,
                from_sim(&sim, &m.id, SimHandle::odometer),
                sink_to(&agent, &backlog, AgentMsg::Odometer),
            )
            .await?;
            self.spawn_driver(
                &m.id,
                "gyro",
                m.gyro.rate_hz,
                false,
                from_sim(&sim, &m.id, SimHandle::gyro),
                sink_to(&agent, &backlog, AgentMsg::Gyro),
            )
            .await?;
            if let Some(sonar) = &m.sonar {
                self.spawn_driver(
                    &m.id,
                    "sonar",
                    sonar.rate_hz,
                    false,
                    from_sim(&sim, &m.id, SimHandle::sonar),
                    sink_to(&agent, &backlog, AgentMsg::Sonar),
                )
                .await?;
            }
        }

        let mut watched = vec![
            (format!("{lid}/robot"), leader.get_cell(), Some(leader_backlog)),
            (format!("{lid}/fusion"), fusion.get_cell(), Some(fusion_backlog)),
            (format!("{lid}/detector"), detector.get_cell(), Some(detector_backlog)),
            (format!("{lid}/blockage"), resolver.get_cell(), None),
        ];
        for (id, p) in &proxies {
            watched.push((format!("{id}/proxy"), p.get_cell(), None));
        }
        for (id, a) in &agents {
            watched.push((format!("{id}/agent"), a.get_cell(), agent_backlogs.get(id).cloned()));
        }
        let mut cells = vec![leader.get_cell(), fusion.get_cell(), resolver.get_cell(), detector.get_cell()];
        cells.extend(proxies.values().map(|p| p.get_cell()));
        cells.extend(agents.values().map(|a| a.get_cell()));
        self.children =
            Some(Children { leader, proxies, fusion, detector, resolver, agents, cells, watched });
        self.timers.push(myself.send_interval(tb.real(1_000_000_000), || MissionMsg::HealthTick));
        if !self.external.is_empty() {
            self.timers.push(myself.send_interval(tb.real(PILOT_PERIOD_NS), || MissionMsg::Pilot));
        }

        self.timers.push(
            myself
                .send_interval(tb.real(s_to_ns(cfg.mission.record_period_ms * 1e-3)), || MissionMsg::Record),
        );
        myself.send_after(tb.real(self.init_end_ns), || MissionMsg::EndInit);
        self.update(MissionState::Initializing, None, None).await;
        Ok(())
    }

    /// A member on ARCOS: its odometer and sonar from the robot (no gyro: the AmigoBot has none);
    /// the pilot drives it along its formation course and mirrors its pose into the world.
    async fn spawn_arcos_member(
        &mut self,
        m: &crate::config::RobotConfig,
        arcos: &crate::config::ArcosRobotConfig,
        sim: &SimHandle,
        agent: &ActorRef<AgentMsg>,
        backlog: &Backlog,
    ) -> Result<(), ActorProcessingErr> {
        let params = PlatformParams::from_config(arcos).ok_or("unknown ARCOS platform")?;
        let clock: Arc<dyn Clock> = Arc::new(crate::drivers::clock::OffsetClock::new(
            self.timebase.clock.clone(),
            s_to_ns(m.sim.clock_offset_ms * 1e-3),
            m.sim.clock_drift_ppm,
        ));
        let mut config = ArcosConfig::new(arcos.address.clone(), params);
        config.latency_ns = s_to_ns(arcos.latency_ms * 1e-3);
        let robot = ArcosRobot::new(config, clock);
        let (index, start_in_world) = {
            let world = sim.lock();
            let index = world.robots().iter().position(|r| r.id == m.id).ok_or("member not in the world")?;
            (index, world.truth(index).ok_or("member not in the world")?)
        };
        let r = robot.clone();
        let odometer: DriverFactory<crate::drivers::OdometerSample> =
            Arc::new(move || Ok(Box::new(r.odometer()) as Box<dyn Source<_>>));
        self.spawn_driver(
            &m.id,
            "odometer",
            SIP_RATE_HZ,
            false,
            odometer,
            sink_to(agent, backlog, AgentMsg::Odometer),
        )
        .await?;
        if m.sonar.is_some() {
            let r = robot.clone();
            let sonar: DriverFactory<crate::drivers::SonarSample> =
                Arc::new(move || Ok(Box::new(r.sonar()) as Box<dyn Source<_>>));
            self.spawn_driver(
                &m.id,
                "sonar",
                SIP_RATE_HZ,
                false,
                sonar,
                sink_to(agent, backlog, AgentMsg::Sonar),
            )
            .await?;
        }
        self.external.push(ExternalRobot {
            index,
            robot,
            start_in_world,
            first_odometry: None,
            effective_base_m: m.beta * m.wheel_base_m,
            sips_seen: 0,
            conditions: (false, false, false),
        });
        Ok(())
    }

    /// For every robot on ARCOS: its odometry pose into the world (anchored at its start), and the
    /// velocity its course following wants out to the robot as VEL / RVEL.
    fn pilot(&mut self) {
        let Some(sim) = &self.sim else { return };
        let mut world = sim.lock();
        for e in &mut self.external {
            let link = e.robot.link();
            let state = crate::sync::lock(&link.shared).state.clone();
            // A stall, an e-stop or a low battery is an operator's business: a health event when it
            // starts or ends.
            let conditions =
                (state.stalled, state.estop, state.battery_v > 0.0 && state.battery_v < LOW_BATTERY_V);
            if state.sips > 0 && conditions != e.conditions {
                e.conditions = conditions;
                let id = world.robots().get(e.index).map_or("?", |r| r.id.as_str());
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
                crate::actors::telemetry::health(&self.hub, &format!("{id}/arcos"), kind, message);
            }
            if state.sips > e.sips_seen {
                e.sips_seen = state.sips;
                let odometry =
                    crate::model::pose::Pose2::new(state.x_mm * 1e-3, state.y_mm * 1e-3, state.heading_rad);
                let first = *e.first_odometry.get_or_insert(odometry);
                let at_report = e.start_in_world.compose(&first.inverse().compose(&odometry));
                let v = 0.5 * (state.left_mps + state.right_mps);
                let w = (state.right_mps - state.left_mps) / e.effective_base_m;
                // Carried forward over the time since the SIP arrived, at its velocity.
                let age_s =
                    state.received_at.map_or(0.0, |t| t.elapsed().as_secs_f64()) * self.timebase.factor;
                let input = crate::model::motion::ArcInput { distance_m: v * age_s, turn_rad: w * age_s };
                let now = crate::model::pose::Pose2::from_vector(&crate::model::motion::arc_step(
                    &at_report.to_vector(),
                    &input,
                ));
                world.set_external_state(e.index, &now, (v, w));
            }
            if let Some((v, w)) = world.commanded_velocity(e.index) {
                link.drive((v * 1e3).round() as i32, w.to_degrees().round() as i32);
            }
        }
    }

    /// Robots without a pose yet (the leader: no landmark fix; a member: no pose report).
    async fn uninitialized(&self) -> Vec<String> {
        let Some(c) = &self.children else { return Vec::new() };
        let mut missing = Vec::new();
        if !matches!(ractor::call!(c.leader, RobotMsg::Current), Ok(Some(_))) {
            missing.extend(self.config.leader().map(|l| l.id.clone()));
        }
        for (id, p) in &c.proxies {
            if !matches!(ractor::call!(p, ProxyMsg::Status), Ok(Some(_))) {
                missing.push(id.clone());
            }
        }
        missing
    }

    /// Samples every robot's estimate against the truth at the estimate's own time.
    fn record(&mut self) {
        let Some(sim) = &self.sim else { return };
        let board = crate::sync::lock(&self.board).clone();
        let world = sim.lock();
        for (i, r) in world.robots().iter().enumerate() {
            let Some(entry) = board.get(&r.id) else { continue };
            let t_ns = r.clock_to_sim_ns(entry.stamp_ns);
            let track = self.tracks.entry(r.id.clone()).or_default();
            if track.last().is_some_and(|s| s.t_ns >= t_ns) {
                continue;
            }
            let Some(truth) = world.truth_at(i, t_ns) else { continue };
            track.push(TrackSample {
                t_ns,
                path_m: world.path_length_m(i),
                truth,
                ar: entry.ar,
                br: entry.br,
            });
        }
    }

    async fn finish(&mut self, failure: Option<String>) {
        if self.finished {
            return;
        }
        self.finished = true;
        self.timers.iter().for_each(|t| t.abort());
        self.update(MissionState::Stopping, None, None).await;
        let report = self.report().await;
        let _ = ractor::call!(self.supervisor, SupervisorMsg::StopDrivers, self.id);
        if let Some(children) = self.children.take() {
            for cell in children.cells {
                let _ = cell
                    .stop_and_wait(Some("mission finished".into()), Some(std::time::Duration::from_secs(5)))
                    .await;
            }
        }
        let state = if failure.is_some() { MissionState::Failed } else { MissionState::Done };
        self.update(state, report, failure).await;
    }

    /// Writes every track as CSV (t, path, truth, AR, BR, σ) for plots and debugging, when
    /// `FLEETLOC_TRACKS_CSV` names a file.
    fn dump_tracks(&self) {
        let Ok(path) = std::env::var("FLEETLOC_TRACKS_CSV") else { return };
        let named: Vec<(String, &[TrackSample])> =
            self.tracks.iter().map(|(id, t)| (id.clone(), t.as_slice())).collect();
        let out = crate::eval::tracks_csv(&named);
        if let Err(e) = std::fs::write(&path, out) {
            tracing::warn!(%path, %e, "could not write the tracks");
        }
    }

    async fn report(&mut self) -> Option<Report> {
        self.dump_tracks();
        let children = self.children.as_ref()?;
        let mut counters = BTreeMap::new();
        if let Ok(c) = ractor::call!(children.leader, RobotMsg::Counters) {
            counters.insert(self.config.leader()?.id.clone(), c);
        }
        for (id, a) in &children.agents {
            if let Ok(c) = ractor::call!(a, AgentMsg::Counters) {
                counters.insert(id.clone(), c);
            }
        }
        let (blocked, relayed) =
            ractor::call!(children.resolver, ResolverMsg::BlockedSeconds).unwrap_or_default();
        let fusion = ractor::call!(children.fusion, FusionMsg::Stats).unwrap_or_default();
        let detector = ractor::call!(children.detector, DetectorMsg::Stats).unwrap_or_default();
        let snapshot = ractor::call!(self.hub, HubMsg::Snapshot).unwrap_or_default();
        // Members' clock estimates against the simulated clocks (leader − member = −(offset + drift·t)).
        let mut clock_errors = BTreeMap::new();
        for (id, p) in &children.proxies {
            let (Ok(Some(status)), Some(cfg)) =
                (ractor::call!(p, ProxyMsg::Status), self.config.robots.iter().find(|r| &r.id == id))
            else {
                continue;
            };
            if let Some(est_ms) = status.clock_offset_ms {
                let t_s = self.timebase.now_ns() as f64 * 1e-9;
                let truth_ms = -(cfg.sim.clock_offset_ms + cfg.sim.clock_drift_ppm * 1e-3 * t_s);
                clock_errors.insert(id.clone(), (est_ms - truth_ms).abs());
            }
        }
        let mut robots: Vec<RobotReport> = Vec::new();
        for r in &self.config.robots {
            let track = self.tracks.get(&r.id).map(Vec::as_slice).unwrap_or(&[]);
            let (ar, br, trend) = score(track, 0.15, self.init_end_ns);
            let init_error_m =
                track.iter().find(|s| s.t_ns >= self.init_end_ns).map(|s| s.ar.pose().distance_to(&s.truth));
            let c = counters.get(&r.id);
            robots.push(RobotReport {
                id: r.id.clone(),
                role: match r.role {
                    Role::Leader => "leader".into(),
                    Role::Member => "member".into(),
                },
                init_error_m,
                path_length_m: track.last().map_or(0.0, |s| s.path_m),
                ar,
                br,
                observations: ObservationCounts {
                    fused: c.map_or(0, |c| c.fused),
                    rejected: c
                        .map(|c| c.rejected.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect())
                        .unwrap_or_default(),
                },
                blocked_s: blocked.get(&r.id).copied().unwrap_or(0.0),
                ar_error_trend_m_per_m: trend,
                clock_offset_error_ms: clock_errors.get(&r.id).copied(),
                points: sample_by_path(track, 0.15, self.init_end_ns)
                    .into_iter()
                    .map(ScoredPoint::of)
                    .collect(),
            });
        }
        robots.sort_by(|a, b| a.id.cmp(&b.id));
        let restarts = snapshot
            .health
            .iter()
            .filter(|(_, h)| h.restarts > 0)
            .map(|(k, h)| (k.clone(), h.restarts))
            .collect();
        Some(Report {
            scenario: self.config.scenario.name.clone(),
            seed: self.config.scenario.seed,
            duration_s: self.config.scenario.duration_s,
            robots,
            health: HealthReport { restarts },
            relayed_ranges: relayed,
            fusion_rejected: fusion
                .rejected
                .iter()
                .chain(&detector.rejected)
                .map(|(k, v)| ((*k).to_owned(), *v))
                .collect(),
            detection: DetectionReport {
                frames: detector.frames,
                stage1_frames: detector.stage1_frames,
                detections: detector.detections,
                tracked: detector.tracked,
                occluded: detector.occluded,
                stage1_mean_us: detector.stage1_us / detector.stage1_frames.max(1) as f64,
                stage2_mean_us: detector.stage2_us / detector.detections.max(1) as f64,
                deviation_exceeds_half_width: fusion.deviation_exceeds_half_width,
                max_deviation_deg: fusion.max_deviation_rad.to_degrees(),
            },
        })
    }
}

impl Actor for MissionActor {
    type Msg = MissionMsg;
    type State = MissionRuntime;
    type Arguments = MissionArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<MissionMsg>,
        args: MissionArgs,
    ) -> Result<MissionRuntime, ActorProcessingErr> {
        let clock: Arc<dyn Clock> = Arc::new(ScaledClock::new(args.request.time_factor));
        // Everything else happens in `Begin`, after the supervisor has finished spawning us (it
        // cannot answer our driver requests while it waits for this function).
        myself.cast(MissionMsg::Begin)?;
        Ok(MissionRuntime {
            id: args.id,
            config: args.request.config,
            faults: args.request.faults,
            supervisor: args.supervisor,
            hub: args.hub,
            timebase: Timebase { clock, factor: args.request.time_factor },
            sim: None,
            board: Arc::new(Mutex::new(BTreeMap::new())),
            children: None,
            tracks: BTreeMap::new(),
            init_end_ns: 0,
            finished: false,
            timers: Vec::new(),
            external: Vec::new(),
        })
    }

    async fn post_stop(&self, _: ActorRef<MissionMsg>, state: &mut MissionRuntime) -> ActorResult {
        state.timers.iter().for_each(|t| t.abort());
        if let Some(children) = state.children.take() {
            for cell in children.cells {
                cell.stop(Some("mission stopped".into()));
            }
        }
        Ok(())
    }

    async fn handle(
        &self,
        myself: ActorRef<MissionMsg>,
        msg: MissionMsg,
        state: &mut MissionRuntime,
    ) -> ActorResult {
        match msg {
            MissionMsg::Begin => {
                if let Err(e) = state.begin(&myself).await {
                    let message = format!("mission could not start: {e}");
                    state.finish(Some(message)).await;
                    myself.stop(None);
                }
            }
            MissionMsg::EndInit => {
                // The run starts once the leader and every member have a pose; the robots wait
                // (up to three initialization periods) for the ones still missing.
                let missing = state.uninitialized().await;
                let waited_ns = state.init_end_ns - s_to_ns(state.config.mission.init_s);
                if !missing.is_empty() && waited_ns < 2 * s_to_ns(state.config.mission.init_s) {
                    tracing::info!(?missing, "initialization not complete; robots wait another second");
                    state.init_end_ns += 1_000_000_000;
                    if let Some(sim) = &state.sim {
                        sim.lock().hold_until(state.init_end_ns);
                    }
                    myself.send_after(state.timebase.real(1_000_000_000), || MissionMsg::EndInit);
                    return Ok(());
                }
                if !missing.is_empty() {
                    tracing::warn!(?missing, "starting without these robots localized");
                }
                if let Some(c) = &state.children {
                    let _ = c.fusion.cast(FusionMsg::SetPhase(Phase::Run));
                }
                let finish_ns = state.init_end_ns + s_to_ns(state.config.scenario.duration_s);
                let delay = state.timebase.real(finish_ns - state.timebase.now_ns());
                myself.send_after(delay, || MissionMsg::Finish);
                state.update(MissionState::Running, None, None).await;
            }
            MissionMsg::Record => state.record(),
            MissionMsg::Pilot => state.pilot(),
            MissionMsg::HealthTick => {
                let elapsed_s = state.timebase.now_ns() as f64 * 1e-9;
                let _ = state.supervisor.cast(SupervisorMsg::MissionProgress { id: state.id, elapsed_s });
                if let Some(c) = &state.children {
                    for (name, cell, backlog) in &c.watched {
                        publish(
                            &state.hub,
                            TelemetryEvent::Health(HealthEvent {
                                source: name.clone(),
                                kind: HealthKind::Sample,
                                message: format!("{:?}", cell.get_status()),
                                rate_hz: None,
                                last_sample_age_s: None,
                                backlog: backlog.as_ref().map(Backlog::get),
                            }),
                        );
                    }
                }
            }
            MissionMsg::Finish | MissionMsg::Stop => {
                state.finish(None).await;
                myself.stop(None);
            }
            MissionMsg::Fail(reason) => {
                tracing::error!(mission = state.id, %reason, "mission failed");
                state.finish(Some(reason)).await;
                myself.stop(None);
            }
        }
        Ok(())
    }
}
