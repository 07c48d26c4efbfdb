//! A member robot: its onboard agent (proprioceptive KF, EKF with state history, NTP-style clock
//! sync against the leader) and, in the leader's process, the proxy that stands for it. They talk
//! only through a [`LinkEndpoint`]; the agent does not know whether the link is simulated.
//!
//! Time (§IV.B): the leader is the NTP server. The agent timestamps its requests (t1) and the
//! replies' arrival (t4) in its own clock; the proxy stamps arrival (t2) and reply (t3) in the
//! leader's. Observations carry the leader-clock capture time of the frame they came from; the agent
//! converts it with its clock estimate and fuses the observation at that stamp through its history.

use ractor::{Actor, ActorProcessingErr, ActorRef};
use serde::{Deserialize, Serialize};

mod proxy;

pub use proxy::{MemberEstimate, MemberProxy, ProxyArgs, ProxyMsg, ProxyState, ProxySubscribers};

use super::blockage::ResolverMsg;
use super::fusion::FusionMsg;
use super::telemetry::{
    health, pose_event, publish, HealthKind, HubMsg, RobotStatus, SourceId, SourcePart, TelemetryEvent,
};
use super::{tell, ActorResult, EstimateBoard, Timebase};
use crate::config::ClockSyncConfig;
use crate::drivers::link::{LinkEndpoint, Peer};
use crate::drivers::{GyroSample, OdometerSample, SonarSample};
use crate::model::belief::Belief;
use crate::model::clock::{ClockFilter, SyncExchange};
use crate::model::estimator::{Counters, EstimatorParams, RobotEstimator};
use crate::model::observation::{Observation, PositionFix};
use crate::model::sonar::SonarArraySpec;
use crate::report::EstimateSample;

/// Leader → member.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ToMember {
    SyncReply {
        t1_ns: i64,
        t2_ns: i64,
        t3_ns: i64,
    },
    /// The member's position from the leader's observation, for its initialization; during the run
    /// with a heading hint (the leader's course: the group drives in formation).
    Init {
        stamp_leader_ns: i64,
        fix: PositionFix,
        heading_hint: Option<f64>,
    },
    /// `sent_leader_ns`: when the proxy sent it, for timing its way to the member's estimator.
    Observe {
        stamp_leader_ns: i64,
        sent_leader_ns: i64,
        obs: Observation,
    },
    /// Range of the nearest echo toward `bearing_rad` (member frame), for the blockage relay.
    SonarRequest {
        id: u64,
        bearing_rad: f64,
    },
}

/// Member → leader.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// Pose reports are the common message; boxing them would only add an allocation per report.
#[allow(clippy::large_enum_variant)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ToLeader {
    /// Sent from the agent's first moment, initialized or not: also how the proxy learns of a
    /// new start of the agent.
    SyncRequest {
        agent: AgentStart,
        t1_ns: i64,
    },
    Pose(PoseReport),
    SonarReply {
        id: u64,
        range_m: Option<f64>,
        stamp_leader_ns: Option<i64>,
    },
}

/// Which start of a member's agent a message comes from, and on which simulated world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentStart {
    /// When the agent started (Unix ns, its computer's clock): a later start is a restarted
    /// agent, initialized afresh; messages of an earlier one are late, of an agent replaced.
    pub started_unix_ns: i64,
    /// The origin (Unix ns) of the simulated world its sensor samples come from, when they come
    /// from another process's world (`None`: its own devices, or the world of its process).
    pub world_unix_ns: Option<i64>,
}

/// A member's estimate as its agent reports it (10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseReport {
    pub agent: AgentStart,
    pub stamp_ns: i64,
    /// The same instant in the leader's clock, by the member's clock estimate.
    pub stamp_leader_ns: Option<i64>,
    pub belief: Belief,
    pub dead_reckoning: Option<Belief>,
    /// What the agent fused and rejected (with observations it could not place in time for want
    /// of a clock estimate as `no_clock_sync`).
    pub counters: Counters,
    pub clock_offset_ms: Option<f64>,
    pub rtt_ms: Option<f64>,
    /// The observations its estimator took since the previous report (at most
    /// [`MAX_TAKEN_PER_REPORT`], the latest), for the leader's latency stages.
    pub taken: Vec<TakenObservation>,
}

/// When an observation the member's estimator took was of (its stamp: the frame's capture, or a
/// relayed range's sonar reading), sent and taken, all in the leader's clock (the last by the
/// member's clock estimate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TakenObservation {
    pub observed_leader_ns: i64,
    pub sent_leader_ns: i64,
    pub taken_leader_ns: i64,
}

/// Taken observations a report carries at most: the leader observes a member a few times between
/// two reports; more would only be a backlog being worked off, whose latest say enough.
pub const MAX_TAKEN_PER_REPORT: usize = 32;

pub type AgentLink = Box<dyn LinkEndpoint<ToLeader, ToMember>>;
pub type ProxyLink = Box<dyn LinkEndpoint<ToMember, ToLeader>>;

// ------------------------------------------------------------------------------------------------
// The agent (onboard).

pub enum AgentMsg {
    Odometer(Vec<OdometerSample>),
    Gyro(Vec<GyroSample>),
    Sonar(Vec<SonarSample>),
    PollLink,
    SyncTick,
    ReportTick,
    Counters(ractor::RpcReplyPort<Counters>),
}

pub struct AgentArgs {
    pub id: String,
    pub params: EstimatorParams,
    pub link: AgentLink,
    pub sync: ClockSyncConfig,
    pub sonar: Option<SonarArraySpec>,
    /// Planned heading (from the mission plan, not the truth) and its σ: the heading prior.
    pub heading_prior: (f64, f64),
    pub timebase: Timebase,
    /// In simulation, where evaluation reads this agent's estimate.
    pub board: Option<EstimateBoard>,
    pub poll_every_ns: i64,
    pub report_every_ns: i64,
    /// Counted by the drivers' sinks as they cast samples here.
    pub backlog: super::Backlog,
    /// The origin of the simulated world its samples come from, when that is another process's.
    pub world_unix_ns: Option<i64>,
}

pub struct MemberAgent;

pub struct AgentState {
    id: String,
    estimator: RobotEstimator,
    link: AgentLink,
    clock: ClockFilter,
    sync: ClockSyncConfig,
    sync_sent: usize,
    sonar_spec: Option<SonarArraySpec>,
    /// Each sonar's latest reading: a ring fires a few sonars at a time.
    sonar_readings: crate::model::sonar::LatestSonar,
    heading_prior: (f64, f64),
    board: Option<EstimateBoard>,
    timebase: Timebase,
    timers: Vec<tokio::task::JoinHandle<()>>,
    no_clock: u64,
    backlog: super::Backlog,
    /// The leader's presence as last logged.
    leader: Peer,
    start: AgentStart,
    /// While the estimate is uncorrected: the stamp of its last correction.
    uncorrected_since_fix_ns: Option<i64>,
    /// Observations taken since the last report.
    taken: Vec<TakenObservation>,
}

/// Observations gated in a row after which the agent takes its estimate for lost.
const LOST_AFTER_GATED: u64 = 15;

/// How long a member's estimate goes without an observation fused (or a fix) before it is
/// *uncorrected*, dead-reckoning on its own: the leader observes each member several times a
/// second, so this is many rounds missed (a partition, the leader gone, a long blockage).
pub const UNCORRECTED_AFTER_NS: i64 = 2_000_000_000;

/// Whether an estimate whose last correction is `fix_age_ns` old is uncorrected.
pub fn is_uncorrected(fix_age_ns: i64) -> bool {
    fix_age_ns > UNCORRECTED_AFTER_NS
}

impl AgentState {
    /// The link's notices and the leader's coming and going, to the log (an agent on its own
    /// computer has no dashboard of its own).
    fn watch_link(&mut self) {
        for message in self.link.notices() {
            tracing::warn!(robot = %self.id, "{message}");
        }
        let peer = self.link.peer();
        if peer != self.leader {
            match peer {
                Peer::Gone => {
                    tracing::warn!(robot = %self.id, "the leader is gone: dead-reckoning until it is back")
                }
                Peer::Alive => tracing::info!(robot = %self.id, "the leader is there"),
                Peer::Unknown => {}
            }
            self.leader = peer;
        }
    }

    /// The member flags itself uncorrected, in its log, when its last correction is
    /// [`UNCORRECTED_AFTER_NS`] old at `now_ns` (its clock; its reports say how old), and says
    /// when it is corrected again.
    fn watch_corrections(&mut self, now_ns: i64) {
        let Some(fix_ns) = self.estimator.counters().last_fix_ns else { return };
        match self.uncorrected_since_fix_ns {
            None if is_uncorrected(now_ns - fix_ns) => {
                let why = if self.leader == Peer::Gone { "the leader is gone" } else { "not observed" };
                tracing::warn!(
                    robot = %self.id,
                    "uncorrected: no observation fused for {:.1} s ({why}); dead-reckoning",
                    (now_ns - fix_ns) as f64 * 1e-9
                );
                self.uncorrected_since_fix_ns = Some(fix_ns);
            }
            Some(since_ns) if fix_ns > since_ns && !is_uncorrected(now_ns - fix_ns) => {
                tracing::info!(
                    robot = %self.id,
                    "corrected again after {:.1} s uncorrected",
                    (fix_ns - since_ns) as f64 * 1e-9
                );
                self.uncorrected_since_fix_ns = None;
            }
            _ => {}
        }
    }

    /// The estimator's counters, with the observations that had no clock estimate to place them.
    fn counters(&self) -> Counters {
        let mut c = self.estimator.counters().clone();
        if self.no_clock > 0 {
            c.rejected.insert("no_clock_sync".into(), self.no_clock);
        }
        c
    }

    fn leader_to_local(&self, stamp_leader_ns: i64) -> Option<i64> {
        self.clock.estimate().map(|e| e.server_to_client_ns(stamp_leader_ns))
    }

    fn local_to_leader(&self, stamp_ns: i64) -> Option<i64> {
        self.clock.estimate().map(|e| e.client_to_server_ns(stamp_ns))
    }

    fn handle_link(&mut self, msg: crate::drivers::link::Received<ToMember>) {
        match msg.msg {
            ToMember::SyncReply { t1_ns, t2_ns, t3_ns } => {
                let ex = SyncExchange { t1_ns, t2_ns, t3_ns, t4_ns: msg.arrived_ns };
                if let Err(e) = self.clock.add(ex) {
                    tracing::debug!(robot = %self.id, %e, "sync exchange refused");
                }
            }
            ToMember::Init { stamp_leader_ns, fix, heading_hint } => {
                let Some(t) = self.leader_to_local(stamp_leader_ns) else {
                    self.no_clock += 1;
                    return;
                };
                if self.estimator.is_initialized() {
                    let _ = self.estimator.apply_or_hold(t, Observation::Position(fix));
                } else {
                    // Mid-run the mission plan's heading is stale: take the hint, loosely.
                    let (heading, sigma) = match heading_hint {
                        Some(h) => (h, self.heading_prior.1.max(30f64.to_radians())),
                        None => self.heading_prior,
                    };
                    self.estimator
                        .initialize_split(t, crate::model::relation::placed_at(&fix, heading, sigma));
                }
            }
            ToMember::Observe { stamp_leader_ns, sent_leader_ns, obs } => {
                let Some(t) = self.leader_to_local(stamp_leader_ns) else {
                    self.no_clock += 1;
                    return;
                };
                let lost = self.estimator.counters().gated_in_a_row >= LOST_AFTER_GATED;
                let taken = if let (true, Observation::ObservedBy(o)) = (lost, &obs) {
                    self.recover(t, o)
                } else {
                    self.estimator.apply_or_hold(t, obs).is_ok()
                };
                if let (true, Some(taken_leader_ns)) = (taken, self.local_to_leader(self.link.now_ns())) {
                    self.note_taken(TakenObservation {
                        observed_leader_ns: stamp_leader_ns,
                        sent_leader_ns,
                        taken_leader_ns,
                    });
                }
            }
            ToMember::SonarRequest { id, bearing_rad } => {
                let (stamp_ns, range_m) = self.sonar_range(bearing_rad).unzip();
                let range_m = range_m.flatten();
                let stamp_leader_ns = stamp_ns.and_then(|t| self.local_to_leader(t));
                let _ = self.link.send(ToLeader::SonarReply { id, range_m, stamp_leader_ns });
            }
        }
    }

    fn note_taken(&mut self, t: TakenObservation) {
        if self.taken.len() == MAX_TAKEN_PER_REPORT {
            self.taken.remove(0);
        }
        self.taken.push(t);
    }

    /// The estimate has lost the robot (every observation gated): start again from where the
    /// leader sees it, keeping the heading but no longer trusting it. `false` when the
    /// observation gives no position.
    fn recover(&mut self, stamp_ns: i64, o: &crate::model::observation::ObservedBy) -> bool {
        let Ok(fix) = crate::model::relation::member_position(&o.observer, o.range_m, o.bearing_rad, &o.cov)
        else {
            return false;
        };
        let heading = self.estimator.belief().map_or(self.heading_prior.0, |(_, b)| b.mean.z);
        let sigma = self.heading_prior.1.max(30f64.to_radians());
        tracing::warn!(robot = %self.id, "estimate lost (observations gated); re-initialized from the leader's fix");
        self.estimator.initialize_split(stamp_ns, crate::model::relation::placed_at(&fix, heading, sigma));
        true
    }

    /// The latest reading of the sonar facing `bearing_rad`: when it was taken, and the distance
    /// from this robot's centre to its echo (`None`: it fired and heard none).
    fn sonar_range(&self, bearing_rad: f64) -> Option<(i64, Option<f64>)> {
        let spec = self.sonar_spec.as_ref()?;
        let i = spec.sonar_facing(bearing_rad).ok()?;
        let (stamp_ns, range_m) = self.sonar_readings.latest(i)?;
        let centre_range =
            range_m.and_then(|r| spec.echo_point(i, r, bearing_rad).ok()).map(|p| p.coords.norm());
        Some((stamp_ns, centre_range))
    }
}

impl Actor for MemberAgent {
    type Msg = AgentMsg;
    type State = AgentState;
    type Arguments = AgentArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<AgentMsg>,
        args: AgentArgs,
    ) -> Result<AgentState, ActorProcessingErr> {
        let tb = &args.timebase;
        let timers = vec![
            myself.send_interval(tb.real(args.poll_every_ns), || AgentMsg::PollLink),
            myself.send_interval(tb.real(args.report_every_ns), || AgentMsg::ReportTick),
        ];
        myself.send_after(tb.real(1_000_000), || AgentMsg::SyncTick);
        Ok(AgentState {
            id: args.id,
            estimator: RobotEstimator::new(args.params),
            link: args.link,
            clock: ClockFilter::new(args.sync.window, args.sync.keep_fraction, 10_000_000_000),
            sync: args.sync,
            sync_sent: 0,
            sonar_spec: args.sonar,
            sonar_readings: Default::default(),
            heading_prior: args.heading_prior,
            board: args.board,
            timebase: args.timebase,
            timers,
            no_clock: 0,
            backlog: args.backlog,
            leader: Peer::Unknown,
            start: AgentStart {
                started_unix_ns: crate::drivers::net::unix_now_ns(),
                world_unix_ns: args.world_unix_ns,
            },
            uncorrected_since_fix_ns: None,
            taken: Vec::new(),
        })
    }

    async fn post_stop(&self, _: ActorRef<AgentMsg>, state: &mut AgentState) -> ActorResult {
        state.timers.iter().for_each(|t| t.abort());
        Ok(())
    }

    async fn handle(&self, myself: ActorRef<AgentMsg>, msg: AgentMsg, state: &mut AgentState) -> ActorResult {
        match msg {
            AgentMsg::Odometer(samples) => {
                state.backlog.handled();
                for s in samples {
                    let _ = state.estimator.on_odometer(s.stamp_ns, s.left_mps, s.right_mps);
                }
                if let (Some(board), Some((stamp_ns, ar))) = (&state.board, state.estimator.belief()) {
                    let stamp_leader_ns = state.local_to_leader(stamp_ns);
                    let br = state.estimator.dead_reckoning();
                    board.post(&state.id, EstimateSample { stamp_ns, stamp_leader_ns, ar, br });
                }
            }
            AgentMsg::Gyro(samples) => {
                state.backlog.handled();
                for s in samples {
                    let _ = state.estimator.on_gyro(s.stamp_ns, s.yaw_rate_rad_s);
                }
            }
            AgentMsg::Sonar(samples) => {
                state.backlog.handled();
                for s in samples {
                    state.sonar_readings.note(s.stamp_ns, &s.readings);
                }
            }
            AgentMsg::PollLink => {
                state.watch_link();
                for m in state.link.poll() {
                    state.handle_link(m);
                }
            }
            AgentMsg::SyncTick => {
                let t1_ns = state.link.now_ns();
                // A closed link is the leader gone: nothing to sync with; keep dead-reckoning.
                let _ = state.link.send(ToLeader::SyncRequest { agent: state.start, t1_ns });
                state.sync_sent += 1;
                let next_ns = if state.sync_sent < state.sync.initial_burst {
                    50_000_000
                } else {
                    crate::model::time::secs_to_ns(state.sync.interval_s)
                };
                myself.send_after(state.timebase.real(next_ns), || AgentMsg::SyncTick);
            }
            AgentMsg::ReportTick => {
                // By its clock, not its estimate's stamp: with its odometry cut off too, the
                // estimate stands still while time goes on uncorrected.
                state.watch_corrections(state.link.now_ns());
                let est = state.clock.estimate();
                if let Some((stamp_ns, belief)) = state.estimator.belief() {
                    let _ = state.link.send(ToLeader::Pose(PoseReport {
                        agent: state.start,
                        stamp_ns,
                        stamp_leader_ns: state.local_to_leader(stamp_ns),
                        belief,
                        dead_reckoning: state.estimator.dead_reckoning(),
                        counters: state.counters(),
                        clock_offset_ms: est.map(|e| e.offset_at(stamp_ns) * 1e-6),
                        rtt_ms: est.map(|e| e.min_delay_ns as f64 * 1e-6),
                        taken: std::mem::take(&mut state.taken),
                    }));
                }
            }
            AgentMsg::Counters(reply) => {
                let _ = reply.send(state.counters());
            }
        }
        Ok(())
    }
}
