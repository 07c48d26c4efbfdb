//! Actor-level tests with mock drivers: supervision (restart with backoff, staleness, budget),
//! bad data counted and never fused, clock sync over a jittery link, a mission's clean
//! start → stop → start, and the fleet graph running the drivers its providers inject. All on tokio's paused clock: time-dependent, but no fixed sleeps decide.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fleetloc::actors::graph::{build, FleetSpec, GraphContext};
use fleetloc::actors::robot::{RobotActor, RobotArgs, RobotMsg};
use fleetloc::actors::sensor::{supervised, SensorSpec};
use fleetloc::actors::supervisor::{DriverSpec, SpawnFn, Supervisor, SupervisorMsg};
use fleetloc::actors::telemetry::SourceId;
use fleetloc::actors::telemetry::{FleetSnapshot, HubMsg};
use fleetloc::actors::Timebase;
use fleetloc::config::RobotConfig;
use fleetloc::config::{Config, Escalation, SupervisionConfig};
use fleetloc::drivers::clock::ScaledClock;
use fleetloc::drivers::mock::{Corruptions, Fault, MockSource};
use fleetloc::drivers::provider::{
    AnyFactory, DriverFactory, DriverKind, DriverProvider, Provided, Providers,
};
use fleetloc::drivers::sim::drivers::SimHandle;
use fleetloc::drivers::sim::world::SimWorld;
use fleetloc::drivers::DriverError;
use fleetloc::drivers::{OdometerSample, Source};
use fleetloc::model::belief::Belief;
use fleetloc::model::pose::Pose2;
use nalgebra::Matrix3;
use ractor::Actor;

fn timebase() -> Timebase {
    Timebase { clock: Arc::new(ScaledClock::new(1.0)), factor: 1.0 }
}

/// 1000 odometer samples 20 ms apart, stamped from `start_ns`.
fn script(start_ns: i64) -> Vec<OdometerSample> {
    (0..1000)
        .map(|k| OdometerSample { stamp_ns: start_ns + k * 20_000_000, left_mps: 0.1, right_mps: 0.1 })
        .collect()
}

/// Waits (in virtual time) until `cond` holds, up to `limit`.
async fn wait_for(limit: Duration, mut cond: impl AsyncFnMut() -> bool) -> bool {
    let deadline = tokio::time::Instant::now() + limit;
    while tokio::time::Instant::now() < deadline {
        if cond().await {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    false
}

async fn snapshot(sup: &ractor::ActorRef<SupervisorMsg>) -> FleetSnapshot {
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    ractor::call!(hub, HubMsg::Snapshot).unwrap()
}

/// Registers a mock odometer driver with the supervisor; every (re)start builds a fresh mock with
/// `fault`, and all samples are counted.
async fn supervise_mock(
    sup: &ractor::ActorRef<SupervisorMsg>,
    name: &str,
    fault: Fault,
    policy: SupervisionConfig,
    delivered: Arc<AtomicUsize>,
    spawned_at: Option<Arc<Mutex<Vec<tokio::time::Instant>>>>,
) {
    let tb = timebase();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let clock = tb.clone();
    let make: DriverFactory<OdometerSample> = Arc::new(move || {
        Ok(Box::new(MockSource::new(script(clock.now_ns())).with_fault(fault)) as Box<dyn Source<_>>)
    });
    let (robot, kind) = name.split_once('/').unwrap();
    let name = SourceId::driver(robot, kind.parse().unwrap());
    let sensor = SensorSpec {
        name: name.clone(),
        actor_name: None,
        poll_every_ns: 20_000_000,
        stale_after_ns: 500_000_000,
        timebase: tb.clone(),
        sink: Arc::new(move |v: Vec<OdometerSample>| {
            delivered.fetch_add(v.len(), Ordering::SeqCst);
        }),
        blocking: false,
        hub,
    };
    let mut spawn = supervised(sensor, make);
    if let Some(at) = spawned_at {
        spawn = noting_spawns(spawn, at);
    }
    let spec = DriverSpec { mission: 0, name, spawn, policy, timebase: tb };
    ractor::call!(sup, SupervisorMsg::SpawnDriver, spec).unwrap().unwrap();
}

/// A spawn function that notes the (virtual) time of every call before spawning.
fn noting_spawns(inner: SpawnFn, at: Arc<Mutex<Vec<tokio::time::Instant>>>) -> SpawnFn {
    Arc::new(move |cell| {
        at.lock().unwrap().push(tokio::time::Instant::now());
        inner(cell)
    })
}

fn policy(max_restarts: u32) -> SupervisionConfig {
    SupervisionConfig {
        initial_backoff_ms: 100.0,
        max_backoff_ms: 1000.0,
        max_restarts,
        window_s: 60.0,
        on_exhausted: Escalation::ContinueDegraded,
        stale_periods: 10.0,
        min_stale_ms: 500.0,
    }
}

#[tokio::test(start_paused = true)]
async fn a_panicking_driver_is_restarted_within_its_backoff_and_keeps_delivering() {
    let sup = Supervisor::start().await.unwrap();
    let delivered = Arc::new(AtomicUsize::new(0));
    supervise_mock(&sup, "r/odometer", Fault::PanicAfter { after: 10 }, policy(10), delivered.clone(), None)
        .await;
    // Each incarnation delivers 10 samples in 200 ms, panics, and is back 100–400 ms later.
    let restarted = wait_for(Duration::from_secs(3), async || {
        snapshot(&sup).await.health.get("r/odometer").is_some_and(|h| h.restarts >= 3)
    })
    .await;
    assert!(restarted, "{:?}", snapshot(&sup).await.health);
    assert!(
        delivered.load(Ordering::SeqCst) >= 30,
        "samples keep coming: {}",
        delivered.load(Ordering::SeqCst)
    );
    sup.stop(None);
}

#[tokio::test(start_paused = true)]
async fn a_stalled_driver_is_detected_and_restarted() {
    let sup = Supervisor::start().await.unwrap();
    let delivered = Arc::new(AtomicUsize::new(0));
    supervise_mock(&sup, "r/odometer", Fault::StallAfter { after: 5 }, policy(10), delivered.clone(), None)
        .await;
    let restarted = wait_for(Duration::from_secs(3), async || {
        snapshot(&sup).await.health.get("r/odometer").is_some_and(|h| h.restarts >= 1)
    })
    .await;
    assert!(restarted, "{:?}", snapshot(&sup).await.health);
    let h = snapshot(&sup).await.health["r/odometer"].clone();
    assert!(h.failures >= 1);
    let again = wait_for(Duration::from_secs(2), async || delivered.load(Ordering::SeqCst) >= 10).await;
    assert!(again, "the restarted driver delivers again");
    sup.stop(None);
}

#[tokio::test(start_paused = true)]
async fn a_driver_past_its_budget_escalates() {
    let sup = Supervisor::start().await.unwrap();
    let delivered = Arc::new(AtomicUsize::new(0));
    supervise_mock(&sup, "r/odometer", Fault::ErrorAfter { after: 0 }, policy(3), delivered.clone(), None)
        .await;
    let escalated = wait_for(Duration::from_secs(10), async || {
        snapshot(&sup).await.health.get("r/odometer").is_some_and(|h| h.last_message.contains("budget spent"))
    })
    .await;
    let h = snapshot(&sup).await.health["r/odometer"].clone();
    assert!(escalated, "{h:?}");
    assert_eq!(h.restarts, 3, "restarted exactly the budget: {h:?}");
    assert!(!h.alive);
    // And it stays down.
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert_eq!(snapshot(&sup).await.health["r/odometer"].restarts, 3);
    sup.stop(None);
}

#[tokio::test(start_paused = true)]
async fn the_backoff_doubles_with_each_restart_up_to_its_cap() {
    let sup = Supervisor::start().await.unwrap();
    let delivered = Arc::new(AtomicUsize::new(0));
    let spawned_at = Arc::new(Mutex::new(Vec::new()));
    // A driver that fails at its first poll, so every incarnation lives the same short time d and
    // the gap between two spawns is d + that restart's backoff: 100, 200, 400, 800, then 1000 ms.
    let p = SupervisionConfig { max_restarts: 7, ..policy(0) };
    let fault = Fault::ErrorAfter { after: 0 };
    supervise_mock(&sup, "r/odometer", fault, p, delivered, Some(spawned_at.clone())).await;
    let escalated = wait_for(Duration::from_secs(30), async || {
        snapshot(&sup).await.health.get("r/odometer").is_some_and(|h| h.last_message.contains("budget spent"))
    })
    .await;
    assert!(escalated, "{:?}", snapshot(&sup).await.health);
    let at = spawned_at.lock().unwrap().clone();
    let gaps_ms: Vec<f64> = at.windows(2).map(|w| (w[1] - w[0]).as_secs_f64() * 1e3).collect();
    eprintln!("gaps between spawns (ms): {gaps_ms:?}");
    assert_eq!(gaps_ms.len(), 7, "the first spawn and 7 restarts: {gaps_ms:?}");
    // Measured: 120, 220, 420, 820, 1020, 1020, 1020 ms (it lives its 20 ms poll period).
    let lived_ms = 20.0;
    for (k, (gap, backoff)) in
        gaps_ms.iter().zip([100.0, 200.0, 400.0, 800.0, 1000.0, 1000.0, 1000.0]).enumerate()
    {
        assert!(
            (gap - lived_ms - backoff).abs() < 1.0,
            "restart {}: {gap} ms after the last spawn, expected {} + {backoff}",
            k + 1,
            lived_ms
        );
    }
    // Degraded: the driver stays down and nothing else happens.
    let h = snapshot(&sup).await.health["r/odometer"].clone();
    assert_eq!(h.restarts, 7, "{h:?}");
    assert!(h.last_message.contains("ContinueDegraded"), "{h:?}");
    tokio::time::sleep(Duration::from_secs(10)).await;
    assert_eq!(spawned_at.lock().unwrap().len(), 8, "no spawn after the budget");
    sup.stop(None);
}

#[tokio::test(start_paused = true)]
async fn bad_samples_are_counted_by_reason_and_not_fused() {
    let config = Config::embedded_default().unwrap();
    let leader = config.leader().unwrap();
    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let (robot, _) = Actor::spawn(
        None,
        RobotActor,
        RobotArgs {
            id: "leader".into(),
            params: leader.estimator_params(&config.filter),
            hub,
            board: Default::default(),
            timebase: timebase(),
            publish_every_ns: 100_000_000,
            backlog: Default::default(),
        },
    )
    .await
    .unwrap();
    robot
        .cast(RobotMsg::Initialize {
            stamp_ns: 0,
            belief: Belief::new(Pose2::identity(), Matrix3::identity() * 1e-4),
        })
        .unwrap();
    // A mock with every kind of corruption, fed straight to the robot actor.
    let corruptions = Corruptions {
        nan: [3].into(),
        infinite: [5].into(),
        out_of_order: [7].into(),
        duplicated: [9].into(),
        ..Default::default()
    };
    let mut odo = MockSource::new(script(0)).with_corruptions(corruptions).per_poll(20);
    let samples = odo.poll().unwrap();
    let gyro: Vec<_> = (0..20)
        .map(|k| fleetloc::drivers::GyroSample { stamp_ns: k * 20_000_000, yaw_rate_rad_s: 0.0 })
        .collect();
    robot.cast(RobotMsg::Gyro(gyro)).unwrap();
    robot.cast(RobotMsg::Odometer(samples)).unwrap();
    let c = ractor::call!(robot, RobotMsg::Counters).unwrap();
    assert_eq!(c.rejected.get("not_finite"), Some(&2), "{c:?}");
    assert_eq!(c.rejected.get("out_of_order"), Some(&1), "{c:?}");
    assert_eq!(c.rejected.get("duplicate"), Some(&1), "{c:?}");
    let (stamp, b) = ractor::call!(robot, RobotMsg::Current).unwrap().unwrap();
    // Nothing bad reached the filter: it holds what one fed only the good samples (all but the
    // NaN 3, the infinite 5 and the out-of-order 7, and 9 once) holds, to the bit.
    let mut clean = fleetloc::model::estimator::RobotEstimator::new(leader.estimator_params(&config.filter));
    clean.initialize(0, Belief::new(Pose2::identity(), Matrix3::identity() * 1e-4));
    for k in 0..20 {
        clean.on_gyro(k * 20_000_000, 0.0).unwrap();
    }
    for s in
        script(0).into_iter().take(20).enumerate().filter(|(i, _)| ![3, 5, 7].contains(i)).map(|(_, s)| s)
    {
        clean.on_odometer(s.stamp_ns, s.left_mps, s.right_mps).unwrap();
    }
    assert_eq!(Some((stamp, b)), clean.belief(), "nothing bad reached the filter");
    assert!(b.mean.x > 0.03, "and it drove: {b:?}");
    robot.stop(None);
    sup.stop(None);
}

/// §IV.B through the member agent: an observation that arrives 200 ms late is fused at its capture
/// stamp through the state history, and ends closer to the truth than the same observation taken
/// as valid on arrival (what a system without delay compensation does).
#[tokio::test(start_paused = true)]
async fn a_delayed_observation_is_fused_at_its_stamp_and_beats_the_uncompensated_one() {
    use fleetloc::actors::member::{AgentMsg, ToLeader, ToMember};
    use fleetloc::drivers::link::{sim_link, LinkEndpoint, LinkParams};
    use fleetloc::drivers::GyroSample;
    use fleetloc::model::observation::{Observation, ObservedBy, PositionFix};
    use nalgebra::{Matrix2, Point2};

    let tb = timebase();
    let link = LinkParams { latency_mean_ns: 200_000_000, jitter_ns: 0, loss: 0.0, reorder: 0.0 };
    // Two agents: one told the capture time, one told the arrival time.
    let mut leaders = Vec::new();
    let mut agents = Vec::new();
    let mut boards = Vec::new();
    for seed in [1, 2] {
        let (leader_end, member_end) = sim_link::<ToMember, ToLeader>(link, tb.clock.clone(), seed);
        let board: fleetloc::actors::EstimateBoard = Default::default();
        let agent = common::member_agent(Box::new(member_end), &tb, Some(board.clone()), 100_000_000).await;
        leaders.push(leader_end);
        agents.push(agent);
        boards.push(board);
    }
    let truth_x = |t_ns: i64| 0.5 * ((t_ns - 1_000_000_000).max(0) as f64 * 1e-9);
    let observation = |t_ns: i64| {
        Observation::ObservedBy(ObservedBy {
            observer: Belief::new(Pose2::new(-1.0, 0.0, 0.0), Matrix3::zeros()),
            range_m: truth_x(t_ns) + 1.0,
            bearing_rad: 0.0,
            cov: Matrix2::new(4e-4, 0.0, 0.0, 1e-8),
        })
    };
    for k in 1..=150 {
        tokio::time::sleep(Duration::from_millis(20)).await;
        let t = tb.now_ns();
        // The member drives along +x at 0.5 m/s from t = 1 s; its odometer reads 3 % short.
        let v = if t > 1_000_000_000 { 0.485 } else { 0.0 };
        for agent in &agents {
            agent.cast(AgentMsg::Gyro(vec![GyroSample { stamp_ns: t, yaw_rate_rad_s: 0.0 }])).unwrap();
            agent
                .cast(AgentMsg::Odometer(vec![OdometerSample { stamp_ns: t, left_mps: v, right_mps: v }]))
                .unwrap();
        }
        for (i, leader) in leaders.iter_mut().enumerate() {
            for m in leader.poll() {
                if let ToLeader::SyncRequest { t1_ns, .. } = m.msg {
                    let t3_ns = leader.now_ns();
                    leader.send(ToMember::SyncReply { t1_ns, t2_ns: m.arrived_ns, t3_ns }).unwrap();
                }
            }
            if k == 30 {
                let fix = PositionFix::measured(Point2::origin(), Matrix2::identity() * 1e-6);
                leader.send(ToMember::Init { stamp_leader_ns: t, fix, heading_hint: None }).unwrap();
            }
            if k == 100 {
                // Captured now, arrives 200 ms later; agent 1 is told the arrival time instead.
                let stamp_leader_ns = if i == 0 { t } else { t + 200_000_000 };
                leader
                    .send(ToMember::Observe { stamp_leader_ns, sent_leader_ns: t, obs: observation(t) })
                    .unwrap();
            }
        }
    }
    let errors: Vec<f64> = boards
        .iter()
        .map(|b| {
            let e = b.get("m").unwrap();
            (e.ar.mean.x - truth_x(e.stamp_ns)).abs()
        })
        .collect();
    let mut fused = Vec::new();
    for a in &agents {
        let c = ractor::call!(a, AgentMsg::Counters).unwrap();
        fused.push((c.fused, c.rejected.clone()));
    }
    assert!(fused[0].0 == 1 && fused[0].1.is_empty(), "the compensated agent fused it: {fused:?}");
    assert!(errors[0] < 0.03, "compensated error {:.3} m", errors[0]);
    // Taken as valid on arrival, the fix is 10 cm (200 ms of driving) off the state it is compared
    // with: either the gate refuses it, or it pulls the estimate back and the error ends larger.
    let refused = fused[1].0 == 0 && fused[1].1.get("gated") == Some(&1);
    assert!(refused || errors[1] > errors[0] + 0.03, "uncompensated {:?}, errors {errors:?}", fused[1]);
}

/// A provider of the leader's odometer: scripted samples, counting the drivers it makes.
struct ScriptedOdometer(Arc<AtomicUsize>);

impl DriverProvider for ScriptedOdometer {
    fn provide(&self, _: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        if kind != DriverKind::Odometer {
            return Ok(None);
        }
        let made = self.0.clone();
        let make: DriverFactory<OdometerSample> = Arc::new(move || {
            made.fetch_add(1, Ordering::SeqCst);
            Ok(Box::new(MockSource::new(script(0))) as Box<dyn Source<_>>)
        });
        Ok(Some(Provided { factory: AnyFactory::Odometer(make), rate_hz: Some(50.0) }))
    }
}

#[tokio::test(start_paused = true)]
async fn the_fleet_graph_runs_each_device_on_the_driver_its_provider_gives() {
    let cfg = Config::embedded_default().unwrap();
    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let tb = timebase();
    let sim = SimHandle::new(SimWorld::new(&cfg).unwrap(), tb.clock.clone());
    let mut providers = Providers::for_scenario(&cfg, &sim).unwrap();
    let made = Arc::new(AtomicUsize::new(0));
    let scripted: Arc<dyn DriverProvider> = Arc::new(ScriptedOdometer(made.clone()));
    // The leader's odometer from the script; its gyro from a provider that has none.
    providers.set("leader", DriverKind::Odometer, scripted.clone());
    providers.set("leader", DriverKind::Gyro, scripted);
    let mut spec = FleetSpec::from_config(&cfg).unwrap();
    spec.devices
        .retain(|d| d.robot.id == "leader" && matches!(d.kind, DriverKind::Odometer | DriverKind::Gyro));
    let context = GraphContext {
        name_prefix: None,
        mission: 7,
        timebase: tb,
        hub,
        supervisor: Some(sup.clone()),
        parent: None,
        supervision: cfg.supervision.clone(),
        faults: Vec::new(),
        net: None,
        world_unix_ns: None,
        recorder: None,
        latency: Default::default(),
    };
    let graph = build(&spec, &providers, &context).await.unwrap();
    let members: Vec<String> = cfg.members().iter().map(|m| m.id.clone()).collect();
    assert_eq!(graph.robots.keys().cloned().collect::<Vec<_>>(), ["leader"]);
    assert_eq!(graph.proxies.keys().cloned().collect::<Vec<_>>(), members);
    assert_eq!(graph.agents.keys().cloned().collect::<Vec<_>>(), members);
    assert!(graph.fusion.is_some() && graph.detector.is_some() && graph.resolver.is_some());
    let delivering = wait_for(Duration::from_secs(3), async || {
        snapshot(&sup).await.health.get("leader/odometer").and_then(|h| h.rate_hz).is_some_and(|r| r > 40.0)
    })
    .await;
    let health = snapshot(&sup).await.health;
    assert!(delivering, "the scripted odometer delivers at 50 Hz: {health:?}");
    assert_eq!(made.load(Ordering::SeqCst), 1, "one driver made, by the injected provider");
    assert!(!health.contains_key("leader/gyro"), "a device its provider has no driver for is left off");
    assert!(!health.keys().any(|k| k.ends_with("/laser") || k.ends_with("/camera")), "{health:?}");
    graph.stop("test over").await;
    sup.stop(None);
}

/// A member on its own computer, seen by its proxy in the leader's process: reports of an agent on
/// another simulated world (a member still on the leader's previous run) and late reports of an
/// agent since restarted are refused and counted; a later start is taken as the agent restarted,
/// and so is an earlier-stamped one once the agent heard has been silent (its computer's clock
/// was stepped back) — so no clock step can lock a member out.
#[tokio::test(start_paused = true)]
async fn a_proxy_takes_its_members_latest_agent_and_refuses_other_worlds_and_late_reports() {
    use fleetloc::actors::member::{AgentStart, MemberProxy, PoseReport, ProxyArgs, ToLeader, ToMember};
    use fleetloc::drivers::link::{sim_link, LinkEndpoint, LinkParams};

    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let tb = timebase();
    let params = LinkParams { latency_mean_ns: 1_000_000, jitter_ns: 0, loss: 0.0, reorder: 0.0 };
    let (leader_end, mut member_end) = sim_link::<ToMember, ToLeader>(params, tb.clock.clone(), 3);
    let board: fleetloc::actors::EstimateBoard = Default::default();
    const WORLD: i64 = 1_700_000_000_000_000_000;
    let (proxy, _) = Actor::spawn(
        None,
        MemberProxy,
        ProxyArgs {
            id: "amigo".into(),
            link: Box::new(leader_end),
            hub,
            timebase: tb.clone(),
            poll_every_ns: 2_000_000,
            board: Some(board.clone()),
            world_unix_ns: Some(WORLD),
            latency: Default::default(),
        },
    )
    .await
    .unwrap();
    // Sends a report of the agent started at `started` on `world`, stamped `stamp_ns`, and
    // returns the stamp of the estimate the board then holds.
    let mut report = async |started: i64, world: i64, stamp_ns: i64| {
        let agent = AgentStart { started_unix_ns: started, world_unix_ns: Some(world) };
        let belief = Belief::new(Pose2::new(1.0, 2.0, 0.0), Matrix3::identity() * 1e-4);
        let r = PoseReport {
            agent,
            stamp_ns,
            stamp_leader_ns: None,
            belief,
            dead_reckoning: None,
            counters: Default::default(),
            clock_offset_ms: None,
            rtt_ms: None,
            taken: Vec::new(),
        };
        member_end.send(ToLeader::Pose(r)).unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        board.get("amigo").map(|e| e.stamp_ns)
    };
    assert_eq!(report(10, WORLD, 1).await, Some(1), "the first agent's report is posted");
    assert_eq!(report(10, WORLD - 1, 2).await, Some(1), "another world's is refused");
    assert_eq!(report(20, WORLD, 3).await, Some(3), "a later start is the agent restarted");
    assert_eq!(report(10, WORLD, 4).await, Some(3), "the replaced agent's late report is refused");
    assert_eq!(report(20, WORLD, 5).await, Some(5));
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert_eq!(report(15, WORLD, 6).await, Some(6), "after 3 s of silence, any other start is taken");

    let health = snapshot(&sup).await.health;
    let proxy_health = &health["amigo/proxy"];
    // Warnings: the first refusal of each reason, and each restart.
    assert_eq!(proxy_health.warnings, 4, "{proxy_health:?}");
    proxy.stop(None);
    sup.stop(None);
}

/// A member flags itself uncorrected when its reports say its last correction is over 2 s older
/// than its estimate: the proxy's status says so and how old the correction is (not how old the
/// report is), with one warning when it happens and a health sample when it is corrected again.
#[tokio::test(start_paused = true)]
async fn a_proxy_says_when_its_member_goes_uncorrected_and_when_it_is_corrected_again() {
    use fleetloc::actors::member::{
        AgentStart, MemberProxy, PoseReport, ProxyArgs, ProxyMsg, ToLeader, ToMember,
    };
    use fleetloc::drivers::link::{sim_link, LinkEndpoint, LinkParams};
    use fleetloc::model::estimator::Counters;

    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let tb = timebase();
    let params = LinkParams { latency_mean_ns: 1_000_000, jitter_ns: 0, loss: 0.0, reorder: 0.0 };
    let (leader_end, mut member_end) = sim_link::<ToMember, ToLeader>(params, tb.clock.clone(), 3);
    let args = ProxyArgs {
        id: "amigo".into(),
        link: Box::new(leader_end),
        hub,
        timebase: tb.clone(),
        poll_every_ns: 2_000_000,
        board: None,
        world_unix_ns: None,
        latency: Default::default(),
    };
    let (proxy, _) = Actor::spawn(None, MemberProxy, args).await.unwrap();
    // Reports an estimate stamped `stamp_s` whose last correction was at `fix_s` (member clock),
    // made `made_ago_s` before now by the leader's clock when the member's clock is known;
    // returns the proxy's status then: (fix age, uncorrected).
    let mut report = async |stamp_s: f64, fix_s: f64, made_ago_s: Option<f64>| {
        let counters = Counters { last_fix_ns: Some((fix_s * 1e9) as i64), ..Default::default() };
        let r = PoseReport {
            agent: AgentStart { started_unix_ns: 10, world_unix_ns: None },
            stamp_ns: (stamp_s * 1e9) as i64,
            stamp_leader_ns: made_ago_s.map(|a| tb.now_ns() - (a * 1e9) as i64),
            belief: Belief::new(Pose2::new(1.0, 2.0, 0.0), Matrix3::identity() * 1e-4),
            dead_reckoning: None,
            counters,
            clock_offset_ms: None,
            rtt_ms: None,
            taken: Vec::new(),
        };
        member_end.send(ToLeader::Pose(r)).unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        let s = ractor::call!(proxy, ProxyMsg::Status).unwrap().unwrap();
        (s.last_fix_age_s.unwrap(), s.uncorrected)
    };
    let warnings = async || snapshot(&sup).await.health["amigo/proxy"].clone();

    let (age, uncorrected) = report(10.0, 9.5, None).await;
    assert!((age - 0.5).abs() < 1e-9 && !uncorrected, "{age} {uncorrected}");
    assert!(!report(11.4, 9.5, None).await.1, "1.9 s: not over 2 s");
    let (age, uncorrected) = report(12.0, 9.5, None).await;
    assert!((age - 2.5).abs() < 1e-9 && uncorrected, "{age} {uncorrected}");
    let h = warnings().await;
    assert_eq!(h.warnings, 1, "{h:?}");
    assert!(h.last_message.contains("amigo is uncorrected: no observation of it fused for 2.5 s"), "{h:?}");
    assert!(report(14.0, 9.5, None).await.1, "4.5 s: still uncorrected");
    assert_eq!(warnings().await.warnings, 1, "said once");
    let (age, uncorrected) = report(14.1, 14.0, None).await;
    assert!((age - 0.1).abs() < 1e-6 && !uncorrected, "corrected again: {age} {uncorrected}");
    let h = warnings().await;
    assert_eq!((h.warnings, h.last_message.as_str()), (1, "amigo is corrected again"), "{h:?}");
    // With the member's clock known, the report's own age counts: made 1 s ago, of an estimate
    // corrected 0.2 s before it.
    let (age, uncorrected) = report(14.2, 14.0, Some(1.0)).await;
    assert!((age - 1.2).abs() < 0.01 && !uncorrected, "{age} {uncorrected}");
    // Then not heard from for 3 s (a partition): it goes uncorrected all the same, said once.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let s = ractor::call!(proxy, ProxyMsg::Status).unwrap().unwrap();
    assert!(s.uncorrected && s.last_fix_age_s.is_some_and(|a| a > 2.0), "{s:?}");
    let h = warnings().await;
    assert_eq!(h.warnings, 2, "{h:?}");
    proxy.stop(None);
    sup.stop(None);
}
