//! The proxy of a member, in the leader's process: it hands the member its observations and clock
//! replies over the link, and the leader's actors what the member reports.

use std::collections::BTreeMap;

use super::*;
use crate::report::latency::Stage;

/// Stamps further than this from zero are no clock's (a century): refused before any arithmetic.
const MAX_STAMP_NS: i64 = 100 * 365 * 86_400 * 1_000_000_000;

/// An agent silent this long has nothing late in flight: any other start is then the member's
/// agent started again, even one stamped earlier (its computer's clock was stepped back).
const AGENT_SILENT_NS: i64 = 2_000_000_000;

/// Whether a member's pose report is one an estimator could have made: symmetric positive
/// semi-definite covariances and stamps a clock could give (the wire format has already refused
/// non-finite numbers).
fn plausible(r: &PoseReport) -> Result<(), String> {
    let beliefs = std::iter::once(&r.belief).chain(r.dead_reckoning.as_ref());
    if !beliefs.into_iter().all(|b| crate::model::belief::is_symmetric_psd(&b.cov)) {
        return Err("its covariance is not symmetric positive semi-definite".into());
    }
    let taken = r.taken.iter().flat_map(|t| [t.observed_leader_ns, t.sent_leader_ns, t.taken_leader_ns]);
    let mut stamps = std::iter::once(r.stamp_ns).chain(r.stamp_leader_ns).chain(taken);
    if let Some(t) = stamps.find(|t| t.abs() > MAX_STAMP_NS) {
        return Err(format!("a stamp no clock gives ({t} ns)"));
    }
    Ok(())
}

/// What the proxy learns about its member, for the fusion actor and the blockage resolver.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberEstimate {
    pub id: String,
    pub stamp_leader_ns: i64,
    pub belief: Belief,
}

/// Who hears from the proxy: the fusion actor and the blockage resolver (spawned after the
/// proxies, since both send to them).
#[derive(Debug, Clone)]
pub struct ProxySubscribers {
    pub fusion: ActorRef<FusionMsg>,
    pub resolver: ActorRef<ResolverMsg>,
}

pub enum ProxyMsg {
    Init {
        stamp_ns: i64,
        fix: PositionFix,
        heading_hint: Option<f64>,
    },
    Observe {
        stamp_ns: i64,
        obs: Observation,
    },
    SonarRequest {
        id: u64,
        bearing_rad: f64,
    },
    /// From the blockage resolver: the member is hidden from the leader (or visible again).
    SetBlocked(bool),
    /// Where the member's estimates and sonar replies go from now on (before it, nowhere).
    Subscribe(ProxySubscribers),
    PollLink,
    Status(ractor::RpcReplyPort<Option<RobotStatus>>),
    /// The agent's counters as it last reported them.
    Counters(ractor::RpcReplyPort<Option<Counters>>),
}

pub struct ProxyArgs {
    pub id: String,
    pub link: ProxyLink,
    pub hub: ActorRef<HubMsg>,
    pub timebase: Timebase,
    pub poll_every_ns: i64,
    /// For a member on its own computer: where its reported estimates are posted for scoring
    /// and steering (an agent in this process posts its own).
    pub board: Option<EstimateBoard>,
    /// For a member on its own computer: the origin of this process's simulated world (Unix ns).
    pub world_unix_ns: Option<i64>,
    /// Where it times the member's part of its observations' way (leader clock): sent → taken by
    /// the member's estimator, observed → taken, taken → its estimate published.
    pub latency: super::super::LatencyBoard,
}

pub struct MemberProxy;

pub struct ProxyState {
    id: String,
    link: ProxyLink,
    hub: ActorRef<HubMsg>,
    subscribers: Option<ProxySubscribers>,
    timer: tokio::task::JoinHandle<()>,
    status: Option<RobotStatus>,
    blocked: bool,
    timebase: Timebase,
    board: Option<EstimateBoard>,
    /// The member's presence as last reported, and its departures counted so far.
    peer: Peer,
    departures: u64,
    /// Its agent's counters, from its latest report.
    counters: Option<Counters>,
    /// The start of the agent whose messages are taken, and when it was last heard (leader time).
    agent: Option<AgentStart>,
    agent_heard_ns: i64,
    /// The origin of this process's simulated world, which a remote member's samples must come
    /// from (`None`: the member's agent is in this process).
    world_unix_ns: Option<i64>,
    /// Messages refused, by reason: from an agent replaced or on another world, pose reports no
    /// estimator could have made.
    refused: BTreeMap<&'static str, u64>,
    /// Whether its estimate is uncorrected, and when (leader clock) its last correction was, as
    /// its latest report said: while it is not heard from, the correction only grows older.
    uncorrected: bool,
    last_fix_leader_ns: Option<i64>,
    latency: super::super::LatencyBoard,
}

impl ProxyState {
    /// A health warning from this proxy (and the log line).
    fn warn(&self, message: String) {
        let source = SourceId::new(&self.id, SourcePart::Proxy);
        tracing::warn!(source = %source, "{message}");
        health(&self.hub, &source, HealthKind::Warning, message);
    }

    /// Counts a refused message; a warning for the first of each reason and at every doubling.
    fn refuse(&mut self, reason: &'static str, why: impl FnOnce() -> String) {
        let n = self.refused.entry(reason).or_default();
        *n += 1;
        if n.is_power_of_two() {
            let message = format!("{}: {} ({n} refused)", self.id, why());
            self.warn(message);
        }
    }

    /// Health warnings for the link's notices and for the member's coming and going.
    fn watch_link(&mut self) {
        let mut messages = self.link.notices();
        let (peer, departures) = (self.link.peer(), self.link.departures());
        // Counted, not compared: an agent restarted between two polls is gone and back at once.
        if departures > self.departures {
            self.departures = departures;
            messages.push(format!(
                "{}'s agent is gone (its liveliness token vanished): it dead-reckons on its own until it is back",
                self.id
            ));
            self.peer = Peer::Gone;
        }
        if peer == Peer::Alive && self.peer == Peer::Gone {
            messages.push(format!("{}'s agent is back", self.id));
        }
        if peer != Peer::Unknown {
            self.peer = peer;
        }
        messages.into_iter().for_each(|m| self.warn(m));
    }

    /// Whether a message of `agent` is taken: not if its samples come from another world than
    /// this process's (an agent of the leader's previous run), nor if it started before the
    /// agent already heard while that one still talks (late, of an agent replaced). Another
    /// start — later, or any after the agent heard has been silent 2 s — is the agent restarted,
    /// initialized afresh: fusion and the resolver forget what the old one estimated, so that
    /// fusion sends the new one a fix instead of corrections it cannot take.
    fn admit(&mut self, agent: AgentStart) -> bool {
        if let (Some(theirs), Some(ours)) = (agent.world_unix_ns, self.world_unix_ns) {
            if theirs != ours {
                self.refuse("other_world", || "a message from an agent on another simulated world".into());
                return false;
            }
        }
        let now_ns = self.timebase.now_ns();
        let silent = now_ns.saturating_sub(self.agent_heard_ns) > AGENT_SILENT_NS;
        match self.agent {
            Some(a) if agent.started_unix_ns < a.started_unix_ns && !silent => {
                self.refuse("replaced_agent", || "a late message of an agent since restarted".into());
                false
            }
            Some(a) if agent.started_unix_ns == a.started_unix_ns => {
                self.agent_heard_ns = now_ns;
                true
            }
            previous => {
                if previous.is_some() {
                    self.warn(format!("{}'s agent started again: it is initialized afresh", self.id));
                    if let Some(to) = &self.subscribers {
                        tell(&to.fusion, FusionMsg::MemberRestarted(self.id.clone()));
                        tell(&to.resolver, ResolverMsg::MemberRestarted(self.id.clone()));
                    }
                    self.counters = None;
                }
                self.agent = Some(agent);
                self.agent_heard_ns = now_ns;
                true
            }
        }
    }

    /// The member uncorrected (no observation fused for [`UNCORRECTED_AFTER_NS`]) or corrected
    /// again: a health event when that changes.
    fn note_corrections(&mut self, fix_age_ns: Option<i64>) {
        let uncorrected = fix_age_ns.is_some_and(is_uncorrected);
        if uncorrected == self.uncorrected {
            return;
        }
        self.uncorrected = uncorrected;
        let source = SourceId::new(&self.id, SourcePart::Proxy);
        let age_s = fix_age_ns.unwrap_or_default() as f64 * 1e-9;
        if uncorrected {
            self.warn(format!("{} is uncorrected: no observation of it fused for {age_s:.1} s", self.id));
        } else {
            let message = format!("{} is corrected again", self.id);
            tracing::info!(source = %source, "{message}");
            health(&self.hub, &source, HealthKind::Sample, message);
        }
    }

    /// A member not heard from (a partition, its process gone) goes uncorrected all the same:
    /// its status says so when its last correction is old enough.
    fn age_corrections(&mut self) {
        let Some(fix_ns) = self.last_fix_leader_ns else { return };
        let age_ns = self.timebase.now_ns() - fix_ns;
        if self.uncorrected || !is_uncorrected(age_ns) {
            return;
        }
        self.note_corrections(Some(age_ns));
        if let Some(status) = &mut self.status {
            status.uncorrected = true;
            status.last_fix_age_s = Some(age_ns as f64 * 1e-9);
            publish(&self.hub, TelemetryEvent::Status(status.clone()));
        }
    }

    /// A pose report: to the dashboard, the board (a remote member's), the status, and to fusion
    /// and the resolver as the member's estimate.
    fn on_pose(&mut self, r: PoseReport) {
        if !self.admit(r.agent) {
            return;
        }
        if let Err(why) = plausible(&r) {
            self.refuse("implausible_pose", || format!("pose report refused: {why}"));
            return;
        }
        let pose = pose_event(&self.id, r.stamp_ns, &r.belief, r.dead_reckoning.as_ref());
        publish(&self.hub, TelemetryEvent::Pose(pose));
        let published_ns = self.timebase.now_ns();
        for t in r.taken.iter().take(super::MAX_TAKEN_PER_REPORT) {
            self.latency.record(Stage::ObservationToMember, t.taken_leader_ns - t.sent_leader_ns);
            self.latency.record(Stage::ObservedToMember, t.taken_leader_ns - t.observed_leader_ns);
            self.latency.record(Stage::MemberToPublished, published_ns - t.taken_leader_ns);
        }
        if let Some(board) = &self.board {
            let sample = EstimateSample {
                stamp_ns: r.stamp_ns,
                stamp_leader_ns: r.stamp_leader_ns,
                ar: r.belief,
                br: r.dead_reckoning,
            };
            board.post(&self.id, sample);
        }
        // How old its last correction is now: as old as at its report's stamp, and the report's
        // age since (when the member's clock is known; before, a lower bound). A fix may be
        // stamped a little ahead of the odometry: no negative ages.
        let now_ns = self.timebase.now_ns();
        let report_age_ns = r.stamp_leader_ns.map_or(0, |t| now_ns - t).max(0);
        let fix_age_ns = r.counters.last_fix_ns.map(|f| r.stamp_ns.saturating_sub(f).max(0) + report_age_ns);
        self.last_fix_leader_ns = fix_age_ns.map(|a| now_ns - a);
        self.note_corrections(fix_age_ns);
        let status = RobotStatus {
            robot: self.id.clone(),
            initialized: true,
            last_fix_age_s: fix_age_ns.map(|a| a as f64 * 1e-9),
            uncorrected: self.uncorrected,
            fused: r.counters.fused,
            rejected: r.counters.rejected.clone(),
            last_nis: r.counters.last_nis,
            clock_offset_ms: r.clock_offset_ms,
            link_rtt_ms: r.rtt_ms,
            blocked: self.blocked,
        };
        publish(&self.hub, TelemetryEvent::Status(status.clone()));
        self.status = Some(status);
        self.counters = Some(r.counters);
        if let (Some(stamp_leader_ns), Some(to)) = (r.stamp_leader_ns, &self.subscribers) {
            let e = MemberEstimate { id: self.id.clone(), stamp_leader_ns, belief: r.belief };
            tell(&to.fusion, FusionMsg::MemberEstimate(e.clone()));
            tell(&to.resolver, ResolverMsg::MemberEstimate(e));
        }
    }
}

impl Actor for MemberProxy {
    type Msg = ProxyMsg;
    type State = ProxyState;
    type Arguments = ProxyArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<ProxyMsg>,
        args: ProxyArgs,
    ) -> Result<ProxyState, ActorProcessingErr> {
        let timer = myself.send_interval(args.timebase.real(args.poll_every_ns), || ProxyMsg::PollLink);
        Ok(ProxyState {
            id: args.id,
            link: args.link,
            hub: args.hub,
            subscribers: None,
            timer,
            status: None,
            blocked: false,
            timebase: args.timebase,
            board: args.board,
            peer: Peer::Unknown,
            departures: 0,
            counters: None,
            agent: None,
            agent_heard_ns: i64::MIN,
            world_unix_ns: args.world_unix_ns,
            refused: BTreeMap::new(),
            uncorrected: false,
            last_fix_leader_ns: None,
            latency: args.latency,
        })
    }

    async fn post_stop(&self, _: ActorRef<ProxyMsg>, state: &mut ProxyState) -> ActorResult {
        state.timer.abort();
        Ok(())
    }

    async fn handle(&self, _: ActorRef<ProxyMsg>, msg: ProxyMsg, state: &mut ProxyState) -> ActorResult {
        match msg {
            ProxyMsg::Init { stamp_ns, fix, heading_hint } => {
                let _ = state.link.send(ToMember::Init { stamp_leader_ns: stamp_ns, fix, heading_hint });
            }
            ProxyMsg::Observe { stamp_ns, obs } => {
                let sent_leader_ns = state.timebase.now_ns();
                let _ = state.link.send(ToMember::Observe { stamp_leader_ns: stamp_ns, sent_leader_ns, obs });
            }
            ProxyMsg::SonarRequest { id, bearing_rad } => {
                let _ = state.link.send(ToMember::SonarRequest { id, bearing_rad });
            }
            ProxyMsg::SetBlocked(b) => state.blocked = b,
            ProxyMsg::Subscribe(s) => state.subscribers = Some(s),
            ProxyMsg::PollLink => {
                state.watch_link();
                state.age_corrections();
                for m in state.link.poll() {
                    match m.msg {
                        ToLeader::SyncRequest { agent, t1_ns } => {
                            if state.admit(agent) {
                                let t3_ns = state.link.now_ns();
                                let reply = ToMember::SyncReply { t1_ns, t2_ns: m.arrived_ns, t3_ns };
                                let _ = state.link.send(reply);
                            }
                        }
                        ToLeader::Pose(report) => state.on_pose(report),
                        ToLeader::SonarReply { id, range_m, stamp_leader_ns } => {
                            if let Some(to) = &state.subscribers {
                                let from = state.id.clone();
                                let reply =
                                    ResolverMsg::SonarReply { from, id, range_m, stamp_ns: stamp_leader_ns };
                                tell(&to.resolver, reply);
                            }
                        }
                    }
                }
            }
            ProxyMsg::Status(reply) => {
                let _ = reply.send(state.status.clone());
            }
            ProxyMsg::Counters(reply) => {
                let _ = reply.send(state.counters.clone());
            }
        }
        Ok(())
    }
}
