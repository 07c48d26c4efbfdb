//! `fleetloc member`: one member's agent (proprioceptive KF, EKF with its history, clock sync) and
//! its devices in a process of its own — on the member's computer, or beside the leader for a
//! group run as several processes — talking to the leader over zenoh.
//!
//! With simulated devices the leader's world publishes this member's samples; the process keeps
//! its clock on the world's (the origin each batch carries, with the member's configured clock
//! offset and drift), waits for the world before it starts, and starts over when the world does
//! (a new mission on the leader, or a restarted leader).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Args;

use super::service::StopSignals;
use crate::actors::graph::{build, FleetGraph, FleetSpec, GraphContext};
use crate::actors::supervisor::{Supervisor, SupervisorMsg};
use crate::actors::Timebase;
use crate::config::{Config, DeviceDriver};
use crate::drivers::clock::{Clock, OffsetClock};
use crate::drivers::net::{Net, NetConfig, NetSimProvider, WorldClock, WorldWatch};
use crate::drivers::provider::{DriverKind, Providers};
use crate::model::time::secs_to_ns;

#[derive(Debug, Args)]
pub struct MemberArgs {
    /// The group's scenario (the same file as the leader's).
    #[arg(long)]
    pub config: PathBuf,
    /// This member's robot id in it (a member with `link = "zenoh"`).
    #[arg(long)]
    pub id: String,
    /// Zenoh endpoint to connect to (repeatable; default: the scenario's `[zenoh] leader`). The
    /// leader listens; members connect.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Take the simulator's samples for this member from this endpoint, on a session of their
    /// own, instead of over the group's link: a simulated robot's sensors are wired to its
    /// computer, so a test that degrades or cuts the link (through a relay) should not cut them.
    #[arg(long, value_name = "ENDPOINT")]
    pub sim_connect: Option<String>,
}

/// The member's checked scenario entry and how it joins the group.
fn plan(args: &MemberArgs) -> anyhow::Result<(Config, NetConfig)> {
    let cfg = Config::load(&args.config)?;
    let Some(m) = cfg.members().into_iter().find(|m| m.id == args.id) else {
        let ids: Vec<&str> = cfg.members().iter().map(|m| m.id.as_str()).collect();
        anyhow::bail!(
            "no member {:?} in {}: its members are {}",
            args.id,
            args.config.display(),
            ids.join(", ")
        );
    };
    if m.link.is_sim() {
        anyhow::bail!(
            "member {} has link = \"sim\": its agent runs inside the leader's process; set link = \"zenoh\" \
             (and a [zenoh] section) to run it here",
            m.id
        );
    }
    let Some(z) = &cfg.zenoh else { anyhow::bail!("the scenario has no [zenoh] section") };
    for e in args.connect.iter().chain(&args.sim_connect) {
        if !crate::config::network::valid_endpoint(e) {
            anyhow::bail!("endpoint {e:?}: must be tcp/host:port such as tcp/192.168.1.10:7447");
        }
    }
    let connect = if args.connect.is_empty() { vec![z.leader.clone()] } else { args.connect.clone() };
    let net = NetConfig { group: z.group.clone(), listen: vec![], connect };
    Ok((cfg, net))
}

pub fn member(args: &MemberArgs) -> anyhow::Result<()> {
    let (cfg, net_config) = plan(args)?;
    // zenoh needs a multi-threaded runtime (it blocks in place on sends).
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let mut signals = StopSignals::new().context("catching SIGINT and SIGTERM")?;
        let net = Net::open(&net_config).await?;
        let sim_net = match &args.sim_connect {
            Some(e) => {
                let c =
                    NetConfig { group: net_config.group.clone(), listen: vec![], connect: vec![e.clone()] };
                Net::open(&c).await?
            }
            None => net.clone(),
        };
        let watch = WorldWatch::open(&sim_net, &args.id).await?;
        let supervisor = Supervisor::start().await.context("starting the supervisor")?;
        let hub = ractor::call!(supervisor, SupervisorMsg::Hub).context("the supervisor's telemetry hub")?;
        println!(
            "member {} of group {}: connecting to {} (Ctrl-C or SIGTERM stops it)",
            args.id,
            net_config.group,
            net_config.connect.join(", ")
        );
        // Each world followed is one "mission" of the supervisor's, whose drivers end with it.
        let mut generation = 0;
        let result = loop {
            // Wait for the leader's world, then run on its clock until it changes.
            let epoch = tokio::select! {
                e = world_origin(&watch) => e,
                s = signals.recv() => break Ok(s),
            };
            generation += 1;
            let graph =
                start(&cfg, &args.id, (&net, &sim_net), (epoch, generation), &supervisor, &hub).await?;
            tracing::info!(robot = %args.id, "following the leader's world");
            let ended = tokio::select! {
                _ = world_changes(&watch, epoch) => None,
                s = signals.recv() => Some(s),
            };
            graph.stop("member stopping").await;
            let _ = ractor::call!(supervisor, SupervisorMsg::StopDrivers, generation);
            match ended {
                Some(s) => break Ok(s),
                None => {
                    tracing::warn!(robot = %args.id, "the leader's world restarted: this member starts over")
                }
            }
        };
        supervisor.stop(None);
        let _ = net.session.close().await;
        let _ = sim_net.session.close().await;
        result.map(|s: super::service::StopSignal| println!("stopped ({})", s.name()))
    })
}

async fn world_origin(watch: &WorldWatch) -> i64 {
    loop {
        if let Some(e) = watch.latest() {
            return e;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn world_changes(watch: &WorldWatch, epoch: i64) {
    while watch.latest() == Some(epoch) {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The member's agent (on the group's session) and devices (simulated ones on `sim_net`) on the
/// world that began at `epoch_unix_ns`.
async fn start(
    cfg: &Config,
    id: &str,
    (net, sim_net): (&Net, &Net),
    (epoch_unix_ns, generation): (i64, u64),
    supervisor: &ractor::ActorRef<SupervisorMsg>,
    hub: &ractor::ActorRef<crate::actors::telemetry::HubMsg>,
) -> anyhow::Result<FleetGraph> {
    let m = cfg.robots.iter().find(|r| r.id == id).context("the member vanished from its scenario")?;
    let world = WorldClock::default();
    world.set_epoch(epoch_unix_ns);
    // The member's own clock, as the world stamps this member's samples.
    let clock: Arc<dyn Clock> = Arc::new(OffsetClock::new(
        Arc::new(world.clone()),
        secs_to_ns(m.sim.clock_offset_ms * 1e-3),
        m.sim.clock_drift_ppm,
    ));
    let mut providers = Providers::default();
    let simulated = Arc::new(NetSimProvider { net: sim_net.clone(), clock: world });
    for kind in DriverKind::of(m) {
        if m.device(kind.as_str()).driver == DeviceDriver::Sim {
            providers.set(id, kind, simulated.clone());
        }
    }
    let context = GraphContext {
        name_prefix: Some(String::new()),
        mission: generation,
        timebase: Timebase { clock, factor: 1.0 },
        hub: hub.clone(),
        supervisor: Some(supervisor.clone()),
        parent: None,
        supervision: cfg.supervision.clone(),
        faults: Vec::new(),
        net: Some(net.clone()),
        world_unix_ns: Some(epoch_unix_ns),
        recorder: None,
        latency: Default::default(),
    };
    Ok(build(&FleetSpec::member_process(cfg, id)?, &providers, &context).await?)
}
