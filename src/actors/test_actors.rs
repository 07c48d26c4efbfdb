//! Scripted and recording actors for the actors' own tests: a leader whose belief at any time is
//! a given function of it, a proxy that keeps what it is told, and waiting on a condition.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};

use ractor::{Actor, ActorProcessingErr, ActorRef};

use super::member::ProxyMsg;
use super::robot::RobotMsg;
use super::ActorResult;
use crate::model::belief::Belief;

/// A leader answering `BeliefAt(t)` with `at(t)` and `Current` with `at(now_ns)` stamped `now_ns`.
pub struct ScriptedLeader;

#[derive(Clone, Copy)]
pub struct LeaderScript {
    pub now_ns: i64,
    pub at: fn(i64) -> Belief,
}

impl Actor for ScriptedLeader {
    type Msg = RobotMsg;
    type State = LeaderScript;
    type Arguments = LeaderScript;
    async fn pre_start(
        &self,
        _: ActorRef<RobotMsg>,
        s: LeaderScript,
    ) -> Result<LeaderScript, ActorProcessingErr> {
        Ok(s)
    }
    async fn handle(&self, _: ActorRef<RobotMsg>, msg: RobotMsg, s: &mut LeaderScript) -> ActorResult {
        match msg {
            RobotMsg::Current(reply) => {
                let _ = reply.send(Some((s.now_ns, (s.at)(s.now_ns))));
            }
            RobotMsg::BeliefAt(t, reply) => {
                let _ = reply.send(Ok((s.at)(t)));
            }
            _ => {}
        }
        Ok(())
    }
}

/// What a [`Recorder`] was told, in order.
pub type Log = Arc<Mutex<Vec<ProxyMsg>>>;

/// A proxy that keeps what it is told.
pub struct Recorder;

impl Actor for Recorder {
    type Msg = ProxyMsg;
    type State = Log;
    type Arguments = Log;
    async fn pre_start(&self, _: ActorRef<ProxyMsg>, log: Log) -> Result<Log, ActorProcessingErr> {
        Ok(log)
    }
    async fn handle(&self, _: ActorRef<ProxyMsg>, msg: ProxyMsg, log: &mut Log) -> ActorResult {
        log.lock().map_err(|_| "poisoned")?.push(msg);
        Ok(())
    }
}

/// Polls `f` (on tokio's clock, paused or not) until it gives a value, failing with `what` after 20 s.
pub async fn eventually<T>(what: &str, f: impl Fn() -> Option<T>) -> T {
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(20);
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(tokio::time::Instant::now() < deadline, "not within 20 s: {what}");
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
}
