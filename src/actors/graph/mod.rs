//! The fleet graph: one builder that spawns a fleet's actors from a description ([`FleetSpec`])
//! with its drivers injected ([`Providers`]), the same for a live mission, a test with mock drivers
//! and a replay of recorded data.
//!
//! ```text
//! estimators  RobotActor per in-process robot (the leader; every robot of a replay)
//! members     MemberProxy ──link── MemberAgent per member robot
//! observer    BlockageResolver, FusionActor, DetectorActor: the leader's camera + laser pipeline
//! devices     a SensorActor per device, under the supervisor, with the driver its provider gives
//! ```
//!
//! Wiring, spelled out once: a proxy hands its member's estimates to the fusion actor and the
//! resolver, and its sonar replies to the resolver, once they exist ([`ProxyMsg::Subscribe`]: the
//! proxies are spawned first because both of them send to the proxies); the fusion actor leaves
//! the gaze's wanted pan in a [`PanCommand`] that the PTZ driver applies at its next poll.

mod devices;
use devices::wire_device;
mod spec;

pub use spec::{
    DeviceSpec, EstimatorSpec, FaultInjection, FleetSpec, MemberHalves, MemberSpec, ObserverSpec,
};

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use ractor::{Actor, ActorCell, ActorRef};

use super::blockage::{BlockageResolver, ResolverArgs, ResolverMsg};
use super::detector::{DetectorActor, DetectorArgs, DetectorMsg};
use super::fusion::{FusionActor, FusionArgs, FusionMsg};
use super::member::{AgentArgs, AgentMsg, MemberAgent, MemberProxy, ProxyArgs, ProxyMsg, ProxySubscribers};
use super::robot::{RobotActor, RobotArgs, RobotMsg};
use super::sensor::{supervised, SensorSpec, Sink};
use super::supervisor::{DriverSpec, SpawnError, SupervisorMsg};
use super::telemetry::{publish, HealthEvent, HealthKind, HubMsg, SourceId, SourcePart, TelemetryEvent};
use super::{tell, Backlog, EstimateBoard, Timebase};
use crate::config::SupervisionConfig;
use crate::drivers::link::sim_link;
use crate::drivers::mock::PanicEvery;
use crate::drivers::net::{Net, SamplePublisher, Side, ZenohEndpoint};
use crate::drivers::provider::{AnyFactory, DriverFactory, DriverKind, Providers};
use crate::drivers::recorded::mcap::schemas;
use crate::drivers::{CommandedPtz, DriverError, PanCommand, Source, VelocitySample};
use crate::model::estimator::Counters;
use crate::model::time::secs_to_ns;
use crate::vision::twin::TwinParams;

/// Why a fleet could not be built.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    #[error("scenario has no leader")]
    NoLeader,
    #[error("landmark frame: {0}")]
    Frame(#[from] crate::config::FrameError),
    #[error("the leader has no {0}")]
    LeaderLacks(&'static str),
    #[error("spawning {what}: {error}")]
    Spawn { what: String, error: ractor::SpawnErr },
    #[error("driver {name}: {error}")]
    Driver { name: String, error: SpawnError },
    #[error("driver {0}: no supervisor to run it")]
    Unsupervised(String),
    #[error("driver {name}: {error}")]
    Provider { name: String, error: DriverError },
    #[error("no member {0:?} in the scenario")]
    NoMember(String),
    #[error("member {0} is on zenoh, but this process has no zenoh session")]
    NoNetwork(String),
    #[error("member {robot}'s link: {error}")]
    Net { robot: String, error: crate::drivers::net::NetError },
}

/// Where the graph runs: names, clock, telemetry, the supervisor that runs its drivers.
#[derive(Clone)]
pub struct GraphContext {
    /// Prefix of the actors' names (e.g. `m3/`); unnamed actors when `None`.
    pub name_prefix: Option<String>,
    pub mission: u64,
    pub timebase: Timebase,
    pub hub: ActorRef<HubMsg>,
    /// Runs the devices' sensor actors (required when the spec has devices).
    pub supervisor: Option<ActorRef<SupervisorMsg>>,
    /// The actors are linked to this cell (the mission), if any.
    pub parent: Option<ActorCell>,
    pub supervision: SupervisionConfig,
    pub faults: Vec<FaultInjection>,
    /// The group's zenoh session, where members run on their own computers.
    pub net: Option<Net>,
    /// In a member's own process: the origin (Unix ns) of the leader's simulated world it follows.
    pub world_unix_ns: Option<i64>,
    /// Where the mission is recorded (`--record`): every driver sample and detection is tapped.
    pub recorder: Option<crate::drivers::recorded::mcap::Recorder>,
    /// Where the fusion actor and the proxies time the members' observations.
    pub latency: super::LatencyBoard,
}

/// The spawned fleet.
pub struct FleetGraph {
    /// In-process estimators by robot id.
    pub robots: BTreeMap<String, ActorRef<RobotMsg>>,
    pub proxies: BTreeMap<String, ActorRef<ProxyMsg>>,
    pub agents: BTreeMap<String, ActorRef<AgentMsg>>,
    pub fusion: Option<ActorRef<FusionMsg>>,
    pub detector: Option<ActorRef<DetectorMsg>>,
    pub resolver: Option<ActorRef<ResolverMsg>>,
    pub board: EstimateBoard,
    backlogs: BTreeMap<SourceId, Backlog>,
    /// Where the simulated devices of members on their own computers publish.
    remote_samples: BTreeMap<(String, DriverKind), SamplePublisher>,
    /// What health reports on for each actor: its name, cell and mailbox backlog where counted.
    pub watched: Vec<(SourceId, ActorCell, Option<Backlog>)>,
}

impl FleetGraph {
    /// A sink that feeds velocity odometry to an in-process robot (for pushed, recorded data).
    pub fn velocity_sink(&self, robot: &str) -> Option<Sink<VelocitySample>> {
        let actor = self.robots.get(robot)?;
        Some(sink_to(actor, self.backlogs.get(&SourceId::new(robot, SourcePart::Robot))?, RobotMsg::Velocity))
    }

    /// Every estimator's counters (in-process robots and agents), by robot id.
    pub async fn counters(&self) -> BTreeMap<String, Counters> {
        let mut out = BTreeMap::new();
        for (id, r) in &self.robots {
            if let Ok(c) = ractor::call!(r, RobotMsg::Counters) {
                out.insert(id.clone(), c);
            }
        }
        for (id, a) in &self.agents {
            if let Ok(c) = ractor::call!(a, AgentMsg::Counters) {
                out.insert(id.clone(), c);
            }
        }
        // Members on their own computers: as their agents last reported.
        for (id, p) in self.proxies.iter().filter(|(id, _)| !self.agents.contains_key(*id)) {
            if let Ok(Some(c)) = ractor::call!(p, ProxyMsg::Counters) {
                out.insert(id.clone(), c);
            }
        }
        out
    }

    /// Every actor's status and mailbox backlog as health events.
    pub fn publish_health(&self, hub: &ActorRef<HubMsg>) {
        for (name, cell, backlog) in &self.watched {
            publish(
                hub,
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

    /// The deepest counted mailbox, if it holds more than `limit` messages.
    pub fn overloaded(&self, limit: i64) -> Option<(&SourceId, i64)> {
        self.watched
            .iter()
            .filter_map(|(source, _, backlog)| Some((source, backlog.as_ref()?.get())))
            .filter(|(_, n)| *n > limit)
            .max_by_key(|(_, n)| *n)
    }

    /// Stops every actor of the graph and waits for each (its drivers are the supervisor's).
    pub async fn stop(self, reason: &str) {
        for (_, cell, _) in self.watched {
            let _ = cell.stop_and_wait(Some(reason.into()), Some(std::time::Duration::from_secs(5))).await;
        }
    }

    /// Stops every actor of the graph without waiting.
    pub fn stop_now(&self, reason: &str) {
        for (_, cell, _) in &self.watched {
            cell.stop(Some(reason.into()));
        }
    }
}

/// A sink that casts a driver's samples to `actor`, counting them in its backlog.
fn sink_to<T: Send + 'static, M: ractor::Message>(
    actor: &ActorRef<M>,
    backlog: &Backlog,
    wrap: fn(Vec<T>) -> M,
) -> Sink<T> {
    let (a, b) = (actor.clone(), backlog.clone());
    Arc::new(move |v| {
        b.sent();
        tell(&a, wrap(v));
    })
}

impl GraphContext {
    fn name(&self, what: &str) -> Option<String> {
        self.name_prefix.as_ref().map(|p| format!("{p}{what}"))
    }

    async fn spawn<A: Actor>(
        &self,
        what: &str,
        actor: A,
        args: A::Arguments,
    ) -> Result<ActorRef<A::Msg>, GraphError> {
        let spawned = match &self.parent {
            Some(parent) => Actor::spawn_linked(self.name(what), actor, args, parent.clone()).await,
            None => Actor::spawn(self.name(what), actor, args).await,
        };
        spawned.map(|(a, _)| a).map_err(|error| GraphError::Spawn { what: what.to_owned(), error })
    }

    /// Asks the supervisor to run a driver of robot `robot`, feeding `sink`.
    async fn spawn_driver<T: Send + 'static>(
        &self,
        robot: &str,
        kind: DriverKind,
        rate_hz: f64,
        make: DriverFactory<T>,
        sink: Sink<T>,
    ) -> Result<(), GraphError> {
        let name = SourceId::driver(robot, kind);
        let supervisor =
            self.supervisor.as_ref().ok_or_else(|| GraphError::Unsupervised(name.to_string()))?;
        let period_ns = secs_to_ns(1.0 / rate_hz);
        let sv = &self.supervision;
        let stale_after_ns =
            secs_to_ns((sv.stale_periods * period_ns as f64 * 1e-9).max(sv.min_stale_ms * 1e-3));
        // The failure drill: the driver panics at every multiple of its period.
        let fault = self.faults.iter().find(|f| f.robot == robot && f.kind == kind);
        let make =
            match fault.map(|f| secs_to_ns(f.panic_every_s)) {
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
            actor_name: self.name(&name.to_string()),
            poll_every_ns: (period_ns / 2).max(1_000_000),
            stale_after_ns,
            timebase: self.timebase.clone(),
            sink,
            blocking: kind.blocks(),
            hub: self.hub.clone(),
        };
        let spec = DriverSpec {
            mission: self.mission,
            name: name.clone(),
            spawn: supervised(sensor, make),
            policy: self.supervision.clone(),
            timebase: self.timebase.clone(),
        };
        let spawned = ractor::call!(supervisor, SupervisorMsg::SpawnDriver, spec)
            .map_err(|e| SpawnError::Unreachable(e.to_string()));
        spawned.and_then(|r| r).map_err(|error| GraphError::Driver { name: name.to_string(), error })
    }
}

/// Spawns `spec`'s actors in `ctx`, their devices' drivers from `providers`.
pub async fn build(
    spec: &FleetSpec,
    providers: &Providers,
    ctx: &GraphContext,
) -> Result<FleetGraph, GraphError> {
    let tb = ctx.timebase.clone();
    let board = EstimateBoard::default();
    let mut backlogs: BTreeMap<SourceId, Backlog> = BTreeMap::new();

    let mut robots = BTreeMap::new();
    for e in &spec.estimators {
        let source = SourceId::new(&e.id, SourcePart::Robot);
        let backlog = backlogs.entry(source.clone()).or_default().clone();
        let robot = ctx
            .spawn(
                &source.to_string(),
                RobotActor,
                RobotArgs {
                    id: e.id.clone(),
                    params: e.params.clone(),
                    hub: ctx.hub.clone(),
                    board: board.clone(),
                    timebase: tb.clone(),
                    publish_every_ns: 100_000_000,
                    backlog: backlog.clone(),
                },
            )
            .await?;
        robots.insert(e.id.clone(), robot);
    }

    let remote = |m: &MemberSpec| m.halves != MemberHalves::Both;
    let net_of = |m: &MemberSpec| ctx.net.as_ref().ok_or_else(|| GraphError::NoNetwork(m.id.clone()));
    let net_error = |m: &MemberSpec| {
        let robot = m.id.clone();
        move |error| GraphError::Net { robot, error }
    };

    // This process's world clock's origin in Unix time (the time scale is 1 wherever a member is
    // remote: `Config::real_time_only`): a remote member's samples carry it, and its reports
    // must come from that world.
    let epoch_unix_ns = crate::drivers::net::unix_now_ns() - tb.now_ns();

    let mut proxies = BTreeMap::new();
    let mut agent_links: BTreeMap<String, super::member::AgentLink> = BTreeMap::new();
    if let Some(link) = spec.link {
        for (i, m) in spec.members.iter().enumerate() {
            let leader_end: super::member::ProxyLink = match m.halves {
                MemberHalves::Agent => {
                    let end = ZenohEndpoint::open(net_of(m)?, &m.id, Side::Member, tb.clock.clone());
                    agent_links.insert(m.id.clone(), Box::new(end.await.map_err(net_error(m))?));
                    continue;
                }
                MemberHalves::Proxy => {
                    let end = ZenohEndpoint::open(net_of(m)?, &m.id, Side::Leader, tb.clock.clone());
                    Box::new(end.await.map_err(net_error(m))?)
                }
                MemberHalves::Both => {
                    let (leader_end, member_end) =
                        sim_link(link, tb.clock.clone(), spec.seed ^ (0xA5A5 + i as u64));
                    let member_end = member_end.with_local_clock(m.clock_offset_ns, m.clock_drift_ppm);
                    agent_links.insert(m.id.clone(), Box::new(member_end));
                    Box::new(leader_end)
                }
            };
            let proxy = ctx
                .spawn(
                    &format!("{}/proxy", m.id),
                    MemberProxy,
                    ProxyArgs {
                        id: m.id.clone(),
                        link: leader_end,
                        hub: ctx.hub.clone(),
                        timebase: tb.clone(),
                        poll_every_ns: 2_000_000,
                        // A remote member's estimate reaches this process only in its reports.
                        board: remote(m).then(|| board.clone()),
                        world_unix_ns: remote(m).then_some(epoch_unix_ns),
                        latency: ctx.latency.clone(),
                    },
                )
                .await?;
            proxies.insert(m.id.clone(), proxy);
        }
    }

    let pan_command: PanCommand = Arc::new(Mutex::new(None));
    let (mut fusion, mut resolver) = (None, None);
    if let Some(o) = &spec.observer {
        let leader = robots.get(&o.leader).cloned().ok_or(GraphError::NoLeader)?;
        let fusion_backlog =
            backlogs.entry(SourceId::new(&o.leader, SourcePart::Fusion)).or_default().clone();
        let r = ctx
            .spawn(
                "blockage",
                BlockageResolver,
                ResolverArgs {
                    leader: leader.clone(),
                    proxies: proxies.clone(),
                    members: o.member_radii.clone(),
                    timebase: tb.clone(),
                    relay_after_ns: o.relay_after_ns,
                    check_every_ns: 100_000_000,
                    sonar_sigma_fraction: o.sonar_sigma_fraction,
                    laser_sigma_m: o.laser_sigma_m,
                },
            )
            .await?;
        let f = ctx
            .spawn(
                "fusion",
                FusionActor,
                FusionArgs {
                    leader,
                    proxies: proxies.clone(),
                    resolver: Some(r.clone()),
                    timebase: tb.clone(),
                    laser: o.laser,
                    laser_mount: o.laser_mount,
                    camera_mount: o.camera_mount,
                    camera_half_view_rad: o.intrinsics.half_fov_rad(),
                    pan_limits: o.pan_limits,
                    pan_command: pan_command.clone(),
                    landmarks: o.landmarks.clone(),
                    frame_landmarks: o.frame_landmarks.clone(),
                    members: o.member_radii.clone(),
                    member_columns: o.member_columns.clone(),
                    member_tops_above_camera_m: o.member_tops_above_camera_m.clone(),
                    band_bottoms_m: o
                        .targets
                        .iter()
                        .filter_map(|t| {
                            Some((t.id.clone(), t.band_bottom_m(TwinParams::default().band_fraction)?))
                        })
                        .collect(),
                    max_target_speed_mps: o.max_target_speed_mps,
                    planned_members: o.planned_members.clone(),
                    formation: Some(o.formation.clone()),
                    max_fix_disagreement_rad: 3f64.to_radians(),
                    range_sigma_m: o.laser_sigma_m,
                    bearing_sigma_rad: o.bearing_sigma_rad,
                    gaze_every_ns: o.gaze_every_ns,
                    backlog: fusion_backlog,
                    latency: ctx.latency.clone(),
                },
            )
            .await?;
        for proxy in proxies.values() {
            tell(proxy, ProxyMsg::Subscribe(ProxySubscribers { fusion: f.clone(), resolver: r.clone() }));
        }
        (fusion, resolver) = (Some(f), Some(r));
    }

    let mut agents = BTreeMap::new();
    if let Some(sync) = &spec.clock_sync {
        for m in &spec.members {
            let backlog = backlogs.entry(SourceId::new(&m.id, SourcePart::Agent)).or_default().clone();
            let Some(link) = agent_links.remove(&m.id) else { continue };
            let agent = ctx
                .spawn(
                    &format!("{}/agent", m.id),
                    MemberAgent,
                    AgentArgs {
                        id: m.id.clone(),
                        params: m.params.clone(),
                        link,
                        sync: sync.clone(),
                        sonar: m.sonar.clone(),
                        heading_prior: m.heading_prior,
                        timebase: tb.clone(),
                        board: Some(board.clone()),
                        poll_every_ns: 2_000_000,
                        report_every_ns: 100_000_000,
                        backlog,
                        world_unix_ns: ctx.world_unix_ns,
                    },
                )
                .await?;
            agents.insert(m.id.clone(), agent);
        }
    }

    // The detector last, as before the graph existed: the spawn order fixes the paused clock's
    // interleaving, and with it the reports bit for bit.
    let mut detector = None;
    if let (Some(o), Some(f)) = (&spec.observer, &fusion) {
        let fb = backlogs.get(&SourceId::new(&o.leader, SourcePart::Fusion)).cloned().unwrap_or_default();
        let detector_backlog =
            backlogs.entry(SourceId::new(&o.leader, SourcePart::Detector)).or_default().clone();
        let to_fusion = f.clone();
        let recorder = ctx.recorder.clone();
        let (detections_topic, tb_detections) = (format!("/{}/detections", o.leader), tb.clone());
        let d = ctx
            .spawn(
                "detector",
                DetectorActor,
                DetectorArgs {
                    name: SourceId::new(&o.leader, SourcePart::Detector),
                    intrinsics: o.intrinsics,
                    mount_heading_rad: o.camera_mount.heading_rad,
                    targets: o.targets.clone(),
                    readout_s: o.readout_s,
                    sink: Arc::new(move |b| {
                        if let Some(r) = &recorder {
                            let now = tb_detections.now_ns();
                            r.json(&detections_topic, schemas::DETECTIONS, now, b.stamp_ns, &b);
                        }
                        fb.sent();
                        tell(&to_fusion, FusionMsg::Detections(b));
                    }),
                    hub: ctx.hub.clone(),
                    timebase: tb.clone(),
                    backlog: detector_backlog,
                },
            )
            .await?;
        detector = Some(d);
    }

    // The simulated samples of members on their own computers go to them over zenoh.
    let mut remote_samples = BTreeMap::new();
    for m in spec.members.iter().filter(|m| m.halves == MemberHalves::Proxy) {
        let net = net_of(m)?;
        for d in spec.devices.iter().filter(|d| d.robot.id == m.id) {
            let publisher = SamplePublisher::open(net, &m.id, d.kind.as_str(), epoch_unix_ns);
            remote_samples.insert((m.id.clone(), d.kind), publisher.await.map_err(net_error(m))?);
        }
    }

    let mut graph = FleetGraph {
        robots,
        proxies,
        agents,
        fusion,
        detector,
        resolver,
        board,
        backlogs,
        remote_samples,
        watched: Vec::new(),
    };
    for device in &spec.devices {
        wire_device(&graph, device, providers, &pan_command, ctx).await?;
    }
    graph.watch(spec);
    Ok(graph)
}

impl FleetGraph {
    /// Health watches, in the order operators read them: the in-process estimators and the
    /// leader's pipeline, then the members'.
    fn watch(&mut self, spec: &FleetSpec) {
        for (id, r) in &self.robots {
            let source = SourceId::new(id, SourcePart::Robot);
            let backlog = self.backlogs.get(&source).cloned();
            self.watched.push((source, r.get_cell(), backlog));
        }
        if let Some(o) = &spec.observer {
            let l = &o.leader;
            let source = |part| SourceId::new(l, part);
            let backlog = |part| self.backlogs.get(&source(part)).cloned();
            if let Some(f) = &self.fusion {
                self.watched.push((source(SourcePart::Fusion), f.get_cell(), backlog(SourcePart::Fusion)));
            }
            if let Some(d) = &self.detector {
                self.watched.push((
                    source(SourcePart::Detector),
                    d.get_cell(),
                    backlog(SourcePart::Detector),
                ));
            }
            if let Some(r) = &self.resolver {
                self.watched.push((source(SourcePart::Blockage), r.get_cell(), None));
            }
        }
        for (id, p) in &self.proxies {
            self.watched.push((SourceId::new(id, SourcePart::Proxy), p.get_cell(), None));
        }
        for (id, a) in &self.agents {
            let source = SourceId::new(id, SourcePart::Agent);
            let backlog = self.backlogs.get(&source).cloned();
            self.watched.push((source, a.get_cell(), backlog));
        }
    }
}
