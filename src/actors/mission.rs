//! One mission: its phases and its report. It has the fleet built ([`super::graph`]) over the
//! simulated world (and any robots on ARCOS), runs the initialization phase (robots still: clock
//! sync, the leader's landmark fix, member fixes) and the run phase, records estimates against
//! ground truth, and at the end stops everything it started and reports.

use std::collections::BTreeMap;
use std::sync::Arc;

use ractor::{Actor, ActorProcessingErr, ActorRef};

use super::blockage::ResolverMsg;
use super::detector::DetectorMsg;
use super::fusion::{FusionMsg, Phase};
use super::graph::{build, FaultInjection, FleetGraph, FleetSpec, GraphContext};
use super::member::ProxyMsg;
use super::pilot::{Pilot, PILOT_PERIOD_NS};
use super::recorder::TelemetryRecording;
use super::robot::RobotMsg;
use super::supervisor::{MissionState, SupervisorMsg};
use super::telemetry::{health, HealthKind, HubMsg, MissionEvent, SourceId, SourcePart, TelemetryEvent};
use super::truth::GroundTruth;
use super::{tell, ActorResult, Timebase};
use crate::config::overrides::TimeScale;
use crate::config::{Config, Role};
use crate::drivers::clock::{Clock, ScaledClock};
use crate::drivers::net::{Net, NetConfig};
use crate::drivers::provider::{DriverKind, Providers};
use crate::drivers::recorded::mcap::{schemas, RecordError, RecordOptions, Recorder};
use crate::drivers::recorded::playback::{Recording, TrackMessage};
use crate::drivers::sim::drivers::SimHandle;
use crate::drivers::sim::world::{SimWorld, Steering};
use crate::model::time::secs_to_ns;
use crate::report::{
    CameraTallies, ClockOffsetEstimate, DetectionReport, MissionOutcome, RecordingSummary, Report,
    TrackSample,
};
use crate::vision::detect::TargetId;

/// A counted mailbox this deep fails the mission as overloaded (at real time they hold a few).
pub const MAX_BACKLOG: i64 = 5_000;

/// What to run.
#[derive(Debug, Clone)]
pub struct MissionRequest {
    /// The scenario, overrides (seed, duration) already applied.
    pub config: Config,
    /// A factor of real time, or `max` (the caller's runtime then runs on tokio's paused clock).
    pub time_scale: TimeScale,
    pub faults: Vec<FaultInjection>,
    /// Record the mission to this MCAP file (`--record`).
    pub record: Option<RecordOptions>,
    /// Replay this recording instead of simulating: its driver samples feed the fleet, its track
    /// gives the truth (`config` is then the recording's scenario).
    pub replay: Option<Arc<Recording>>,
}

impl MissionRequest {
    /// `config` at `time_scale`, without fault drills or a recording.
    pub fn new(config: Config, time_scale: impl Into<TimeScale>) -> Self {
        MissionRequest {
            config,
            time_scale: time_scale.into(),
            faults: Vec::new(),
            record: None,
            replay: None,
        }
    }

    /// Sim seconds per tokio second.
    pub fn time_factor(&self) -> f64 {
        self.time_scale.factor()
    }

    /// A replay of `recording` at `time_scale`: its scenario, with the members it ran on
    /// zenoh run in process (the recording has their samples; a replay needs no network).
    pub fn replay(recording: Arc<Recording>, time_scale: impl Into<TimeScale>) -> Self {
        let mut config = recording.config.clone();
        config.zenoh = None;
        for r in &mut config.robots {
            r.link = crate::config::network::MemberLink::Sim;
        }
        // (named so in the mission list and the report)
        config.scenario.name = match recording.metadata.get("mission_id") {
            Some(id) => format!("{} (replay of mission {id})", config.scenario.name),
            None => format!("{} (replay)", config.scenario.name),
        };
        MissionRequest { replay: Some(recording), ..MissionRequest::new(config, time_scale) }
    }
}

pub struct MissionArgs {
    pub id: u64,
    pub request: MissionRequest,
    pub supervisor: ActorRef<SupervisorMsg>,
    pub hub: ActorRef<HubMsg>,
    /// Where its observations' stages are timed (the supervisor's record reads it).
    pub latency: super::LatencyBoard,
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
    /// Every robot's track so far (the dashboard's history of a running mission).
    Tracks(ractor::RpcReplyPort<super::supervisor::Tracks>),
}

pub struct MissionActor;

/// Tells the supervisor of mission `id`'s new state; the final one is a call, answered once
/// recorded, so that it is in before the mission actor's termination is seen.
pub(super) async fn report_state(
    supervisor: &ActorRef<SupervisorMsg>,
    id: u64,
    state: MissionState,
    report: Option<Report>,
    error: Option<String>,
) {
    if state.is_finished() {
        let _ = supervisor
            .call(
                |ack| SupervisorMsg::MissionUpdate { id, state, report, error, ack: Some(ack) },
                Some(std::time::Duration::from_secs(10)),
            )
            .await;
    } else {
        tell(supervisor, SupervisorMsg::MissionUpdate { id, state, report, error, ack: None });
    }
}

pub struct MissionRuntime {
    id: u64,
    config: Config,
    faults: Vec<FaultInjection>,
    supervisor: ActorRef<SupervisorMsg>,
    hub: ActorRef<HubMsg>,
    timebase: Timebase,
    replay: Option<Arc<Recording>>,
    truth: Option<GroundTruth>,
    graph: Option<FleetGraph>,
    pilot: Option<Pilot>,
    tracks: BTreeMap<String, Vec<TrackSample>>,
    init_end_ns: i64,
    finished: bool,
    timers: Vec<tokio::task::JoinHandle<()>>,
    /// The group's zenoh session while the mission runs (members on their own computers), and
    /// the task that publishes the telemetry there (it ends after the mission's last state).
    net: Option<Net>,
    telemetry: Option<tokio::task::JoinHandle<()>>,
    /// What to record to, until `begin` opens it; then the open recording and its telemetry task.
    record: Option<RecordOptions>,
    time_scale: TimeScale,
    latency: super::LatencyBoard,
    recording: Option<(Recorder, TelemetryRecording)>,
}

impl MissionRuntime {
    async fn update(&self, state: MissionState, report: Option<Report>, error: Option<String>) {
        report_state(&self.supervisor, self.id, state, report, error).await;
    }

    async fn begin(&mut self, myself: &ActorRef<MissionMsg>) -> Result<(), ActorProcessingErr> {
        let cfg = self.config.clone();
        self.init_end_ns = secs_to_ns(cfg.mission.init_s);
        let (providers, truth) = match &self.replay {
            Some(recording) => {
                (replayed_devices(recording, &cfg, &self.timebase), GroundTruth::Recorded(recording.clone()))
            }
            None => {
                if let (Some(who), true) = (cfg.real_time_only(), (self.timebase.factor - 1.0).abs() > 1e-9) {
                    return Err(format!("{who} run in real time: use a time scale of 1").into());
                }
                let mut world = SimWorld::new(&cfg)?;
                world.hold_until(self.init_end_ns);
                let sim = SimHandle::new(world, self.timebase.clock.clone());
                (Providers::for_scenario(&cfg, &sim)?, GroundTruth::World(sim))
            }
        };
        tell(&self.hub, HubMsg::SetTruth(Some(truth.truth_fn())));
        self.truth = Some(truth.clone());
        if let Some(options) = self.record.take() {
            let recorder = super::recorder::open(&options, &cfg, self.id, self.time_scale)?;
            let events = ractor::call!(self.hub, HubMsg::Subscribe)?;
            let telemetry = TelemetryRecording::start(events, recorder.clone(), self.timebase.clone());
            tracing::info!(path = %options.path.display(), frames = %options.frames.describe(), "recording the mission");
            self.recording = Some((recorder, telemetry));
        }
        // A group on zenoh: the leader listens on the group's endpoint for its members on their
        // own computers, and publishes its telemetry there for whoever follows the group.
        if let Some(z) = &cfg.zenoh {
            let net = Net::open(&NetConfig {
                group: z.group.clone(),
                listen: vec![z.leader.clone()],
                connect: vec![],
            })
            .await?;
            let events = ractor::call!(self.hub, HubMsg::Subscribe)?;
            let publisher = crate::drivers::net::TelemetryPublisher::new(&net);
            let forward = super::telemetry::forward_to_zenoh(events, publisher, self.id);
            self.telemetry = Some(tokio::spawn(forward));
            self.net = Some(net);
        }
        let context = GraphContext {
            name_prefix: Some(format!("m{}/", self.id)),
            mission: self.id,
            timebase: self.timebase.clone(),
            hub: self.hub.clone(),
            supervisor: Some(self.supervisor.clone()),
            parent: Some(myself.get_cell()),
            supervision: cfg.supervision.clone(),
            faults: self.faults.clone(),
            net: self.net.clone(),
            world_unix_ns: None,
            recorder: self.recording.as_ref().map(|(r, _)| r.clone()),
            latency: self.latency.clone(),
        };
        let graph = build(&FleetSpec::from_config(&cfg)?, &providers, &context).await;
        // Whatever was spawned before a failure is stopped with the mission (the linked actors).
        let graph = graph?;
        let board = graph.board.clone();
        self.graph = Some(graph);
        let tb = &self.timebase;
        self.timers.push(myself.send_interval(tb.real(1_000_000_000), || MissionMsg::HealthTick));
        if let Some(sim) = truth.world() {
            // Each simulated robot follows its course on its own estimate, as a real one does.
            sim.lock().steer_on(Steering::Beliefs(Arc::new(move |robot| {
                board.get(robot).map(|e| (e.stamp_ns, e.ar.pose()))
            })));
            let pilot = Pilot::new(&cfg, &providers.arcos, sim)?;
            super::pilot::await_connections(&providers.arcos).await?;
            if !pilot.is_empty() {
                self.timers.push(myself.send_interval(tb.real(PILOT_PERIOD_NS), || MissionMsg::Pilot));
            }
            self.pilot = Some(pilot);
        }
        let record_every = tb.real(secs_to_ns(cfg.mission.record_period_ms * 1e-3));
        self.timers.push(myself.send_interval(record_every, || MissionMsg::Record));
        // (The robots on ARCOS may have taken some of the initialization to connect.)
        myself.send_after(tb.real((self.init_end_ns - tb.now_ns()).max(0)), || MissionMsg::EndInit);
        self.update(MissionState::Initializing, None, None).await;
        Ok(())
    }

    /// Robots without a pose yet (the leader: no landmark fix; a member: no pose report).
    async fn uninitialized(&self) -> Vec<String> {
        let Some(g) = &self.graph else { return Vec::new() };
        let mut missing = Vec::new();
        for (id, r) in &g.robots {
            if !matches!(ractor::call!(r, RobotMsg::Current), Ok(Some(_))) {
                missing.push(id.clone());
            }
        }
        for (id, p) in &g.proxies {
            if !matches!(ractor::call!(p, ProxyMsg::Status), Ok(Some(_))) {
                missing.push(id.clone());
            }
        }
        missing
    }

    /// Samples every robot's estimate against the truth at the estimate's own time.
    fn record(&mut self) {
        let (Some(truth), Some(graph)) = (&self.truth, &self.graph) else { return };
        for (robot, stamp_ns, sample) in truth.track_samples(&graph.board.snapshot()) {
            let track = self.tracks.entry(robot.clone()).or_default();
            if track.last().is_some_and(|s| s.t_ns >= sample.t_ns) {
                continue;
            }
            if let Some((recorder, _)) = &self.recording {
                let topic = format!("/{robot}/track");
                let message = TrackMessage { stamp_ns, sample };
                recorder.json(&topic, schemas::TRACK, self.timebase.now_ns(), stamp_ns, &message);
                track.push(message.sample);
            } else {
                track.push(sample);
            }
        }
    }

    async fn finish(&mut self, mut failure: Option<String>) {
        if self.finished {
            return;
        }
        self.finished = true;
        self.timers.iter().for_each(|t| t.abort());
        self.update(MissionState::Stopping, None, None).await;
        let mut report = self.report().await;
        // (before the final update, which the supervisor's journal then writes after them)
        let tracks = std::mem::take(&mut self.tracks);
        tell(&self.supervisor, SupervisorMsg::MissionTracks { id: self.id, tracks });
        let _ = ractor::call!(self.supervisor, SupervisorMsg::StopDrivers, self.id);
        if let Some(graph) = self.graph.take() {
            graph.stop("mission finished").await;
        }
        match self.close_recording(failure.as_deref()).await {
            None => {}
            Some(Ok(summary)) => {
                if let Some(r) = report.as_mut() {
                    r.recording = Some(Box::new(summary));
                }
            }
            // The mission was asked for with its recording: without it, it did not do its job.
            Some(Err(e)) => failure = Some(failure.map_or(e.to_string(), |f| format!("{f}; {e}"))),
        }
        // (a replay's truth holds its whole recording)
        tell(&self.hub, HubMsg::SetTruth(None));
        self.truth = None;
        let state = if failure.is_some() { MissionState::Failed } else { MissionState::Done };
        self.update(state, report, failure).await;
    }

    /// Ends the recording, if there is one: the telemetry the hub still holds, the mission's last
    /// state (failed if `failure`, else done), the file's summary and footer.
    async fn close_recording(
        &mut self,
        failure: Option<&str>,
    ) -> Option<Result<RecordingSummary, RecordError>> {
        let (recorder, telemetry) = self.recording.take()?;
        let state = if failure.is_some() { MissionState::Failed } else { MissionState::Done };
        // Answered only once the hub has broadcast everything published before.
        let _ = ractor::call!(self.hub, HubMsg::Snapshot);
        telemetry.finish().await;
        let now = self.timebase.now_ns();
        let last =
            MissionEvent { mission_id: self.id, state, message: failure.unwrap_or_default().to_owned() };
        super::recorder::record_event(&recorder, now, &TelemetryEvent::Mission(last));
        // The writer drains its queue and writes the footer: not on the actor's thread.
        let path = recorder.path().display().to_string();
        let summary = tokio::task::spawn_blocking(move || recorder.finish())
            .await
            .unwrap_or(Err(RecordError::Panicked { path }));
        match &summary {
            Ok(s) => {
                tracing::info!(path = %s.path, bytes = s.bytes, messages = s.total_messages(), lost = s.lost, "recording written")
            }
            Err(e) => tracing::error!("{e}"),
        }
        Some(summary)
    }

    /// The run starts once the leader and every member have a pose; the robots wait (up to three
    /// initialization periods) for the ones still missing.
    async fn end_init(&mut self, myself: &ActorRef<MissionMsg>) {
        // (asked in a replay too: the calls are part of the interleaving a replay reproduces)
        let missing = self.uninitialized().await;
        // A replay starts its run when the recorded one did: the recorded robots moved then.
        let recorded_start = self.replay.as_ref().and_then(|r| r.run_start_ns);
        if let Some(start_ns) = recorded_start.filter(|t| *t > self.timebase.now_ns()) {
            self.init_end_ns = start_ns;
            myself.send_after(self.timebase.real(start_ns - self.timebase.now_ns()), || MissionMsg::EndInit);
            return;
        }
        let init_ns = secs_to_ns(self.config.mission.init_s);
        let waited_ns = self.init_end_ns - init_ns;
        if !missing.is_empty() && waited_ns < 2 * init_ns && recorded_start.is_none() {
            tracing::info!(?missing, "initialization not complete; robots wait another second");
            self.init_end_ns += 1_000_000_000;
            if let Some(truth) = &self.truth {
                truth.hold_until(self.init_end_ns);
            }
            myself.send_after(self.timebase.real(1_000_000_000), || MissionMsg::EndInit);
            return;
        }
        for (robot, why) in self.why_uninitialized(&missing).await {
            tracing::warn!(%robot, %why, "initialization incomplete: the run starts without this robot localized");
            let is_leader = self.config.robots.iter().any(|r| r.id == robot && r.role == Role::Leader);
            let part = if is_leader { SourcePart::Robot } else { SourcePart::Proxy };
            let message = format!("not localized at the start of the run: {why}");
            health(&self.hub, &SourceId::new(&robot, part), HealthKind::Warning, message);
        }
        if let Some(f) = self.graph.as_ref().and_then(|g| g.fusion.as_ref()) {
            tell(f, FusionMsg::SetPhase(Phase::Run));
        }
        let mut finish_ns = self.init_end_ns + secs_to_ns(self.config.scenario.duration_s);
        if let Some(recording) = &self.replay {
            // (a recording cut short, or of a mission stopped early, ends the replay with it)
            finish_ns = finish_ns.min(recording.end_ns.max(self.timebase.now_ns()));
        }
        let delay = self.timebase.real(finish_ns - self.timebase.now_ns());
        myself.send_after(delay, || MissionMsg::Finish);
        self.update(MissionState::Running, None, None).await;
    }

    fn health_tick(&self, myself: &ActorRef<MissionMsg>) {
        let elapsed_s = self.timebase.now_ns() as f64 * 1e-9;
        tell(&self.supervisor, SupervisorMsg::MissionProgress { id: self.id, elapsed_s });
        let Some(g) = &self.graph else { return };
        g.publish_health(&self.hub);
        // Samples piling up faster than they are handled: the estimates fall behind and memory
        // grows without bound. Better to fail, saying so, than to report a mission nobody ran.
        if let Some((source, n)) = g.overloaded(MAX_BACKLOG) {
            tell(
                myself,
                MissionMsg::Fail(format!(
                    "overloaded: {source} has {n} messages waiting; this machine cannot keep up with {}× real time (lower the time scale)",
                    self.timebase.factor
                )),
            );
        }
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
        let clock: Arc<dyn Clock> = Arc::new(ScaledClock::new(args.request.time_factor()));
        // Everything else happens in `Begin`, after the supervisor has finished spawning us (it
        // cannot answer our driver requests while it waits for this function).
        myself.cast(MissionMsg::Begin)?;
        Ok(MissionRuntime {
            id: args.id,
            config: args.request.config,
            faults: args.request.faults,
            supervisor: args.supervisor,
            hub: args.hub,
            timebase: Timebase { clock, factor: args.request.time_scale.factor() },
            replay: args.request.replay,
            truth: None,
            graph: None,
            pilot: None,
            tracks: BTreeMap::new(),
            init_end_ns: 0,
            finished: false,
            timers: Vec::new(),
            net: None,
            telemetry: None,
            record: args.request.record,
            time_scale: args.request.time_scale,
            latency: args.latency,
            recording: None,
        })
    }

    async fn post_stop(&self, _: ActorRef<MissionMsg>, state: &mut MissionRuntime) -> ActorResult {
        state.timers.iter().for_each(|t| t.abort());
        // A mission that failed before it finished still leaves a complete file.
        if state.recording.is_some() {
            let _ = state.close_recording(Some("the mission actor stopped")).await;
        }
        if let Some(graph) = state.graph.take() {
            graph.stop_now("mission stopped");
        }
        // Followers get the mission's last state (the forwarder ends on it) before the session
        // closes; members see the leader go (its liveliness tokens) and the port is free for the
        // next.
        if let Some(mut forward) = state.telemetry.take() {
            let flushed = tokio::time::timeout(std::time::Duration::from_secs(1), &mut forward).await;
            if flushed.is_err() {
                forward.abort();
            }
        }
        if let Some(net) = state.net.take() {
            // At most 2 s (zenoh's own limit is 10): those awaiting the mission wait on it.
            match tokio::time::timeout(std::time::Duration::from_secs(2), net.session.close()).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::warn!(error = %e, "closing the zenoh session"),
                Err(_) => tracing::warn!("the zenoh session did not close within 2 s; left to close"),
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
            MissionMsg::EndInit => state.end_init(&myself).await,
            MissionMsg::Record => state.record(),
            MissionMsg::Pilot => {
                let sim = state.truth.as_ref().and_then(GroundTruth::world);
                if let (Some(pilot), Some(sim), Some(graph)) = (&mut state.pilot, sim, &state.graph) {
                    pilot.step(sim, &state.hub, &state.timebase, &graph.board);
                }
                let (now_ns, run_ns) = (state.timebase.now_ns(), state.init_end_ns);
                let stuck = state.pilot.as_ref().and_then(|p| p.stopped_too_long(now_ns, run_ns));
                if let Some(why) = stuck {
                    tracing::warn!(%why, "mission failed");
                    state.finish(Some(why)).await;
                    myself.stop(None);
                }
            }
            MissionMsg::HealthTick => state.health_tick(&myself),
            MissionMsg::Tracks(reply) => {
                let _ = reply.send(state.tracks.clone());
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

/// The recorded devices of `recording`, each served at the time it was recorded.
fn replayed_devices(recording: &Arc<Recording>, config: &Config, timebase: &Timebase) -> Providers {
    let provider: Arc<dyn crate::drivers::provider::DriverProvider> =
        Arc::new(recording.provider(timebase.clock.clone()));
    let mut providers = Providers::default();
    for r in &config.robots {
        for kind in DriverKind::of(r) {
            if recording.samples(&r.id, kind) > 0 {
                providers.set(&r.id, kind, provider.clone());
            }
        }
    }
    for (robot, kind) in recording.missing_devices() {
        tracing::warn!(%robot, device = %kind, "not in the recording: the replay runs without it");
    }
    providers
}

mod report;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::recorded::mcap::FrameFormat;

    #[test]
    fn a_group_recorded_on_zenoh_replays_in_one_process() {
        let dir = std::env::temp_dir().join(format!("fleetloc-playback-{}-zenoh", std::process::id()));
        let options = RecordOptions { path: dir.join("r.mcap"), frames: FrameFormat::Png };
        let mut config = Config::embedded_default().unwrap();
        config.zenoh = Some(crate::config::network::ZenohConfig {
            group: "g".into(),
            leader: "tcp/127.0.0.1:7447".into(),
        });
        for r in config.robots.iter_mut().filter(|r| r.id != "leader") {
            r.link = crate::config::network::MemberLink::Zenoh;
        }
        let toml = crate::config::generate::to_toml(&config).unwrap();
        Recorder::create(&options, &toml, BTreeMap::new()).unwrap().finish().unwrap();
        let recording = Arc::new(Recording::open(&options.path).unwrap());
        assert!(recording.config.zenoh.is_some(), "the recording says how it ran");
        let request = MissionRequest::replay(recording, 1.0);
        assert!(request.config.zenoh.is_none());
        let spec = super::super::graph::FleetSpec::from_config(&request.config).unwrap();
        assert_eq!(spec.members.len(), 3);
        assert!(spec.members.iter().all(|m| m.halves == super::super::graph::MemberHalves::Both));
        assert!(request.config.scenario.name.ends_with("(replay)"), "{}", request.config.scenario.name);
    }
}
