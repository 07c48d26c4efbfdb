//! The blockage resolver (§IV.C): watches the lines of sight from the leader to each member
//! against the other members' estimated bodies. A hidden member dead-reckons and is flagged
//! (case 1); hidden for longer than `relay_after_s`, it gets a relayed range (case 2): the middle
//! member measures D_23 with its sonar, the leader has D_12 from its laser, θ_123 comes from the
//! estimated positions, and D_13 by the law of cosines goes to the hidden member as a range
//! observation from the leader's position.

use std::collections::BTreeMap;

use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};

use super::member::{MemberEstimate, ProxyMsg};
use super::robot::RobotMsg;
use super::{tell, ActorResult, Timebase};
use crate::model::belief::Belief;
use crate::model::blockage::{first_occluder, relayed_range, Disc, RelayMeasurements};
use crate::model::observation::Observation;

pub struct ResolverArgs {
    pub leader: ActorRef<RobotMsg>,
    pub proxies: BTreeMap<String, ActorRef<ProxyMsg>>,
    /// Body radius of each member.
    pub members: BTreeMap<String, f64>,
    pub timebase: Timebase,
    pub relay_after_ns: i64,
    pub check_every_ns: i64,
    /// σ of the sonar range as a fraction of the range, and of the laser range.
    pub sonar_sigma_fraction: f64,
    pub laser_sigma_m: f64,
}

pub enum ResolverMsg {
    MemberEstimate(MemberEstimate),
    /// The member's agent started again: its old estimate is forgotten.
    MemberRestarted(String),
    /// The leader's laser range to a member (from the fusion actor).
    Ranged {
        member: String,
        range_m: f64,
        stamp_ns: i64,
    },
    SonarReply {
        from: String,
        id: u64,
        range_m: Option<f64>,
        stamp_ns: Option<i64>,
    },
    /// The camera saw `hidden`'s column behind `by`'s (from the detector's overlap test).
    SeenBehind {
        hidden: String,
        by: String,
        stamp_ns: i64,
    },
    Check,
    /// Seconds each member has spent hidden so far, and relayed ranges sent.
    BlockedSeconds(RpcReplyPort<(BTreeMap<String, f64>, u64)>),
}

struct Hidden {
    since_ns: i64,
    behind: String,
}

struct PendingRelay {
    hidden: String,
    middle: String,
    asked_ns: i64,
}

/// How long the camera's "behind another member" stands as evidence of a blocked line of sight.
const SEEN_BEHIND_FOR_NS: i64 = 1_000_000_000;

pub struct BlockageResolver;

pub struct ResolverState {
    args: ResolverArgs,
    estimates: BTreeMap<String, MemberEstimate>,
    ranges: BTreeMap<String, (f64, i64)>,
    hidden: BTreeMap<String, Hidden>,
    /// The latest camera evidence of each member being behind another: (in front, stamp).
    seen_behind: BTreeMap<String, (String, i64)>,
    blocked_ns: BTreeMap<String, i64>,
    pending: BTreeMap<u64, PendingRelay>,
    next_request: u64,
    relayed: u64,
    last_check_ns: i64,
    timer: tokio::task::JoinHandle<()>,
}

impl ResolverState {
    async fn check(&mut self) {
        let now = self.args.timebase.now_ns();
        let dt = now - self.last_check_ns;
        self.last_check_ns = now;
        let Ok(Some((_, leader))) = ractor::call!(self.args.leader, RobotMsg::Current) else { return };
        let eye = leader.pose().position();
        let ids: Vec<String> = self.estimates.keys().cloned().collect();
        let discs: Vec<(String, Disc)> = ids
            .iter()
            .filter_map(|id| {
                let r = *self.args.members.get(id)?;
                Some((id.clone(), Disc { centre: self.estimates[id].belief.pose().position(), radius_m: r }))
            })
            .collect();
        for id in &ids {
            let target = self.estimates[id].belief.pose().position();
            let others: Vec<Disc> = discs.iter().filter(|(o, _)| o != id).map(|(_, d)| *d).collect();
            let names: Vec<&String> = discs.iter().filter(|(o, _)| o != id).map(|(o, _)| o).collect();
            // The estimates' geometry decides; where it sees a clear line but the camera saw the
            // column behind another member's within the last second, the camera is believed.
            let occluder = first_occluder(&eye, &target, &others).map(|k| names[k].clone()).or_else(|| {
                self.seen_behind
                    .get(id)
                    .filter(|(by, t)| now - t < SEEN_BEHIND_FOR_NS && self.estimates.contains_key(by))
                    .map(|(by, _)| by.clone())
            });
            match occluder {
                Some(behind) => {
                    *self.blocked_ns.entry(id.clone()).or_default() += dt;
                    if !self.hidden.contains_key(id) {
                        if let Some(p) = self.args.proxies.get(id) {
                            tell(p, ProxyMsg::SetBlocked(true));
                        }
                    }
                    let h = self
                        .hidden
                        .entry(id.clone())
                        .or_insert(Hidden { since_ns: now, behind: behind.clone() });
                    h.behind = behind;
                    if now - h.since_ns >= self.args.relay_after_ns {
                        self.ask_sonar(id.clone(), now);
                    }
                }
                None => {
                    if self.hidden.remove(id).is_some() {
                        if let Some(p) = self.args.proxies.get(id) {
                            tell(p, ProxyMsg::SetBlocked(false));
                        }
                    }
                }
            }
        }
        self.pending.retain(|_, p| now - p.asked_ns < 1_000_000_000);
    }

    fn ask_sonar(&mut self, hidden: String, now: i64) {
        if self.pending.values().any(|p| p.hidden == hidden) {
            return;
        }
        let Some(h) = self.hidden.get(&hidden) else { return };
        let middle = h.behind.clone();
        let (Some(mid), Some(hid), Some(proxy)) =
            (self.estimates.get(&middle), self.estimates.get(&hidden), self.args.proxies.get(&middle))
        else {
            return;
        };
        // The bearing from the middle member to the hidden one, in the middle member's frame.
        let q = mid.belief.pose().inverse().transform_point(&hid.belief.pose().position());
        let id = self.next_request;
        self.next_request += 1;
        if proxy.cast(ProxyMsg::SonarRequest { id, bearing_rad: q.y.atan2(q.x) }).is_ok() {
            self.pending.insert(id, PendingRelay { hidden, middle, asked_ns: now });
        }
    }

    /// The leader's belief at `stamp_ns` (its state history), where the echo was measured: the
    /// relayed range is from where the leader was then, not from where it is when the reply comes.
    async fn leader_at(&self, stamp_ns: i64) -> Option<Belief> {
        match ractor::call!(self.args.leader, RobotMsg::BeliefAt, stamp_ns) {
            Ok(Ok(b)) => Some(b),
            _ => None,
        }
    }

    async fn relay(&mut self, id: u64, range_m: Option<f64>, stamp_ns: Option<i64>) {
        let Some(p) = self.pending.remove(&id) else { return };
        let (Some(sonar_m), Some(stamp_ns)) = (range_m, stamp_ns) else { return };
        let Some(leader) = self.leader_at(stamp_ns).await else { return };
        let (Some(&r_hidden), Some(mid), Some(hid)) =
            (self.args.members.get(&p.hidden), self.estimates.get(&p.middle), self.estimates.get(&p.hidden))
        else {
            return;
        };
        let laser_d12 = match self.ranges.get(&p.middle) {
            Some(&(r, t)) if (stamp_ns - t).abs() < 500_000_000 => Some((r, self.args.laser_sigma_m.powi(2))),
            _ => None,
        };
        let measurements = RelayMeasurements {
            leader,
            middle: mid.belief,
            hidden: hid.belief,
            laser_d12,
            sonar_echo: (sonar_m, (self.args.sonar_sigma_fraction * sonar_m).powi(2)),
            hidden_radius_m: r_hidden,
        };
        let Ok(range) = relayed_range(&measurements) else { return };
        let obs = Observation::Range(range);
        // No `observation` event here: only the member's estimator knows whether the range was
        // fused, and it says so in its status counts (the resolver only counts what it sent).
        if let Some(proxy) = self.args.proxies.get(&p.hidden) {
            if proxy.cast(ProxyMsg::Observe { stamp_ns, obs }).is_ok() {
                self.relayed += 1;
            }
        }
    }
}

impl Actor for BlockageResolver {
    type Msg = ResolverMsg;
    type State = ResolverState;
    type Arguments = ResolverArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<ResolverMsg>,
        args: ResolverArgs,
    ) -> Result<ResolverState, ActorProcessingErr> {
        let timer = myself.send_interval(args.timebase.real(args.check_every_ns), || ResolverMsg::Check);
        let last_check_ns = args.timebase.now_ns();
        Ok(ResolverState {
            args,
            estimates: BTreeMap::new(),
            ranges: BTreeMap::new(),
            hidden: BTreeMap::new(),
            seen_behind: BTreeMap::new(),
            blocked_ns: BTreeMap::new(),
            pending: BTreeMap::new(),
            next_request: 1,
            relayed: 0,
            last_check_ns,
            timer,
        })
    }

    async fn post_stop(&self, _: ActorRef<ResolverMsg>, state: &mut ResolverState) -> ActorResult {
        state.timer.abort();
        Ok(())
    }

    async fn handle(
        &self,
        _: ActorRef<ResolverMsg>,
        msg: ResolverMsg,
        state: &mut ResolverState,
    ) -> ActorResult {
        match msg {
            ResolverMsg::MemberEstimate(m) => {
                state.estimates.insert(m.id.clone(), m);
            }
            ResolverMsg::MemberRestarted(id) => {
                state.estimates.remove(&id);
            }
            ResolverMsg::Ranged { member, range_m, stamp_ns } => {
                state.ranges.insert(member, (range_m, stamp_ns));
            }
            ResolverMsg::SeenBehind { hidden, by, stamp_ns } => {
                state.seen_behind.insert(hidden, (by, stamp_ns));
            }
            ResolverMsg::SonarReply { id, range_m, stamp_ns, .. } => state.relay(id, range_m, stamp_ns).await,
            ResolverMsg::Check => state.check().await,
            ResolverMsg::BlockedSeconds(reply) => {
                let secs = state.blocked_ns.iter().map(|(k, v)| (k.clone(), *v as f64 * 1e-9)).collect();
                let _ = reply.send((secs, state.relayed));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    //! The resolver on its own, between a scripted leader and recording proxies.
    use std::sync::{Arc, Mutex};

    use nalgebra::{Matrix3, Point2};
    use ractor::Actor;

    use super::*;
    use crate::actors::test_actors::{eventually, LeaderScript, Recorder, ScriptedLeader};
    use crate::drivers::clock::ScaledClock;
    use crate::model::pose::Pose2;

    /// A leader that drove from x = 0 (at 1 s) to x = 1 m (at 2 s, now): its history and its
    /// present differ, as they do whenever a sonar reply arrives while it moves.
    fn moving_leader(stamp_ns: i64) -> Belief {
        belief((stamp_ns as f64 * 1e-9 - 1.0).clamp(0.0, 1.0), 0.0)
    }

    fn belief(x: f64, y: f64) -> Belief {
        Belief::new(Pose2::new(x, y, 0.0), Matrix3::identity() * 1e-6)
    }

    #[tokio::test(start_paused = true)]
    async fn a_relayed_range_is_from_where_the_leader_was_at_the_echo() {
        let script = LeaderScript { now_ns: 2_000_000_000, at: moving_leader };
        let (leader, _) = Actor::spawn(None, ScriptedLeader, script).await.unwrap();
        let (middle_log, hidden_log) = (Arc::new(Mutex::new(Vec::new())), Arc::new(Mutex::new(Vec::new())));
        let (middle, _) = Actor::spawn(None, Recorder, middle_log.clone()).await.unwrap();
        let (hidden, _) = Actor::spawn(None, Recorder, hidden_log.clone()).await.unwrap();
        let timebase = Timebase { clock: Arc::new(ScaledClock::new(1.0)), factor: 1.0 };
        let args = ResolverArgs {
            leader,
            proxies: BTreeMap::from([("m2".to_owned(), middle), ("m3".to_owned(), hidden)]),
            members: BTreeMap::from([("m2".to_owned(), 0.18), ("m3".to_owned(), 0.18)]),
            timebase,
            relay_after_ns: 0,
            check_every_ns: 100_000_000,
            sonar_sigma_fraction: 0.01,
            laser_sigma_m: 0.01,
        };
        let (resolver, _) = Actor::spawn(None, BlockageResolver, args).await.unwrap();
        // m2 at x = 3 hides m3 at x = 5 from the leader on the x axis.
        for (id, x) in [("m2", 3.0), ("m3", 5.0)] {
            let e = MemberEstimate { id: id.into(), stamp_leader_ns: 1_000_000_000, belief: belief(x, 0.0) };
            tell(&resolver, ResolverMsg::MemberEstimate(e));
        }
        let request = || {
            middle_log.lock().unwrap().iter().rev().find_map(|m| match m {
                ProxyMsg::SonarRequest { id, bearing_rad } => Some((*id, *bearing_rad)),
                _ => None,
            })
        };
        let (id, bearing_rad) = eventually("the middle member asked for a sonar range", request).await;
        assert!(bearing_rad.abs() < 1e-9, "straight ahead of m2: {bearing_rad}");
        let blocked = || hidden_log.lock().unwrap().iter().any(|m| matches!(m, ProxyMsg::SetBlocked(true)));
        eventually("m3 told it is blocked", || blocked().then_some(())).await;
        // The laser ranged m2 at 1 s, from x = 0: 3 m; the echo off m3 at 1 s: 2 m − 0.18.
        tell(&resolver, ResolverMsg::Ranged { member: "m2".into(), range_m: 3.0, stamp_ns: 1_000_000_000 });
        let reply = ResolverMsg::SonarReply {
            from: "m2".into(),
            id,
            range_m: Some(1.82),
            stamp_ns: Some(1_000_000_000),
        };
        tell(&resolver, reply);
        let relayed = || {
            hidden_log.lock().unwrap().iter().find_map(|m| match m {
                ProxyMsg::Observe { stamp_ns, obs: Observation::Range(r) } => Some((*stamp_ns, *r)),
                _ => None,
            })
        };
        let (stamp_ns, range) = eventually("a relayed range for m3", relayed).await;
        // From where the leader was when the echo was measured (x = 0), not where it is (x = 1).
        assert_eq!(stamp_ns, 1_000_000_000);
        assert!((range.point - Point2::new(0.0, 0.0)).norm() < 1e-9, "{:?}", range.point);
        assert!((range.range_m - 5.0).abs() < 1e-9, "D_13 = 3 + 2: {}", range.range_m);
        let (_, relayed) = ractor::call!(resolver, ResolverMsg::BlockedSeconds).unwrap();
        assert_eq!(relayed, 1);
    }
}
