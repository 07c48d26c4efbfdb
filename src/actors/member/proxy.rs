//! The proxy of a member, in the leader's process: it hands the member its observations and clock
//! replies over the link, and the leader's actors what the member reports.

use super::*;

/// Stamps further than this from zero are no clock's (a century): refused before any arithmetic.
const MAX_STAMP_NS: i64 = 100 * 365 * 86_400 * 1_000_000_000;

/// Whether a member's pose report is one an estimator could have made: a symmetric positive
/// semi-definite covariance and stamps a clock could give (the wire format has already refused
/// non-finite numbers).
fn plausible<'a>(
    mut beliefs: impl Iterator<Item = &'a Belief>,
    stamp_ns: i64,
    stamp_leader_ns: Option<i64>,
) -> Result<(), String> {
    if !beliefs.all(|b| crate::model::belief::is_symmetric_psd(&b.cov)) {
        return Err("its covariance is not symmetric positive semi-definite".into());
    }
    if std::iter::once(stamp_ns).chain(stamp_leader_ns).any(|t| t.abs() > MAX_STAMP_NS) {
        return Err(format!("a stamp no clock gives ({stamp_ns} ns)"));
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
    /// The agent's start whose messages are taken, and those it replaced.
    boot: Option<u64>,
    retired: std::collections::VecDeque<u64>,
    /// Pose reports refused for a belief no estimator could have (not a covariance, say).
    refused_reports: u64,
}

impl ProxyState {
    /// Health warnings for the link's notices and for the member's coming and going.
    fn watch_link(&mut self) {
        let source = SourceId::new(&self.id, SourcePart::Proxy);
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
        for message in messages {
            tracing::warn!(source = %source, "{message}");
            health(&self.hub, &source, HealthKind::Warning, message);
        }
    }

    /// Whether a message of the agent's start `boot` is taken. A new start means a new agent,
    /// initialized afresh: fusion forgets the old one's estimate (so that it sends the new one a
    /// fix), and late messages of an agent already replaced are dropped.
    fn admit(&mut self, boot: u64) -> bool {
        match self.boot {
            Some(b) if b == boot => true,
            _ if self.retired.contains(&boot) => false,
            previous => {
                if let Some(old) = previous {
                    self.retired.push_back(old);
                    if self.retired.len() > 8 {
                        self.retired.pop_front();
                    }
                    let message = format!("{}'s agent started again: it is initialized afresh", self.id);
                    tracing::warn!(robot = %self.id, "{message}");
                    health(
                        &self.hub,
                        &SourceId::new(&self.id, SourcePart::Proxy),
                        HealthKind::Warning,
                        message,
                    );
                    if let Some(to) = &self.subscribers {
                        tell(&to.fusion, FusionMsg::MemberGone(self.id.clone()));
                    }
                    self.counters = None;
                }
                self.boot = Some(boot);
                true
            }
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
            boot: None,
            retired: Default::default(),
            refused_reports: 0,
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
                let _ = state.link.send(ToMember::Observe { stamp_leader_ns: stamp_ns, obs });
            }
            ProxyMsg::SonarRequest { id, bearing_rad } => {
                let _ = state.link.send(ToMember::SonarRequest { id, bearing_rad });
            }
            ProxyMsg::SetBlocked(b) => state.blocked = b,
            ProxyMsg::Subscribe(s) => state.subscribers = Some(s),
            ProxyMsg::PollLink => {
                state.watch_link();
                for m in state.link.poll() {
                    match m.msg {
                        ToLeader::SyncRequest { t1_ns } => {
                            let t3_ns = state.link.now_ns();
                            let _ =
                                state.link.send(ToMember::SyncReply { t1_ns, t2_ns: m.arrived_ns, t3_ns });
                        }
                        ToLeader::Unlocalized { boot } => {
                            state.admit(boot);
                        }
                        ToLeader::Pose {
                            boot,
                            stamp_ns,
                            stamp_leader_ns,
                            belief,
                            dead_reckoning,
                            counters,
                            clock_offset_ms,
                            rtt_ms,
                        } => {
                            if !state.admit(boot) {
                                continue;
                            }
                            let beliefs = std::iter::once(&belief).chain(dead_reckoning.as_ref());
                            if let Err(why) = plausible(beliefs, stamp_ns, stamp_leader_ns) {
                                state.refused_reports += 1;
                                if state.refused_reports.is_power_of_two() {
                                    let message = format!(
                                        "{}'s pose report refused: {why} ({} refused)",
                                        state.id, state.refused_reports
                                    );
                                    tracing::warn!(robot = %state.id, "{message}");
                                    let source = SourceId::new(&state.id, SourcePart::Proxy);
                                    health(&state.hub, &source, HealthKind::Warning, message);
                                }
                                continue;
                            }
                            publish(
                                &state.hub,
                                TelemetryEvent::Pose(pose_event(
                                    &state.id,
                                    stamp_ns,
                                    &belief,
                                    dead_reckoning.as_ref(),
                                )),
                            );
                            if let Some(board) = &state.board {
                                board.post(
                                    &state.id,
                                    EstimateSample { stamp_ns, ar: belief, br: dead_reckoning },
                                );
                            }
                            let now = state.timebase.now_ns();
                            let status = RobotStatus {
                                robot: state.id.clone(),
                                initialized: true,
                                last_fix_age_s: stamp_leader_ns.map(|t| (now - t) as f64 * 1e-9),
                                fused: counters.fused,
                                rejected: counters.rejected.clone(),
                                last_nis: counters.last_nis,
                                clock_offset_ms,
                                link_rtt_ms: rtt_ms,
                                blocked: state.blocked,
                            };
                            publish(&state.hub, TelemetryEvent::Status(status.clone()));
                            state.status = Some(status);
                            state.counters = Some(counters);
                            if let (Some(stamp_leader_ns), Some(to)) = (stamp_leader_ns, &state.subscribers) {
                                let e = MemberEstimate { id: state.id.clone(), stamp_leader_ns, belief };
                                tell(&to.fusion, FusionMsg::MemberEstimate(e.clone()));
                                tell(&to.resolver, ResolverMsg::MemberEstimate(e));
                            }
                        }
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
