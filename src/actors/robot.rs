//! The leader's robot actor: its proprioceptive KF + EKF (a `RobotEstimator`), fed by its odometer
//! and gyro, corrected by the landmark observations the fusion actor makes, and asked by the fusion
//! actor where the leader was when a frame was captured.

use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};

use super::telemetry::{pose_event, publish, HubMsg, ObservationEvent, RobotStatus, TelemetryEvent};
use super::{ActorResult, EstimateBoard, Timebase};
use crate::drivers::{GyroSample, OdometerSample, VelocitySample};
use crate::model::belief::Belief;
use crate::model::estimator::{EstimatorParams, Rejection, RobotEstimator};
use crate::model::observation::{Observation, ObservationKind};
use crate::report::EstimateSample;

pub enum RobotMsg {
    Odometer(Vec<OdometerSample>),
    Gyro(Vec<GyroSample>),
    /// Velocity odometry (a base that reports `(v, ω)`, e.g. recorded data).
    Velocity(Vec<VelocitySample>),
    /// A velocity base: drive the state to this stamp with the command in force.
    AdvanceTo(i64),
    /// Fuse an observation valid at `stamp_ns` (this robot's clock).
    Observe {
        stamp_ns: i64,
        obs: Observation,
        kind: ObservationKind,
    },
    Initialize {
        stamp_ns: i64,
        belief: Belief,
    },
    BeliefAt(i64, RpcReplyPort<Result<Belief, Rejection>>),
    Current(RpcReplyPort<Option<(i64, Belief)>>),
    Counters(RpcReplyPort<crate::model::estimator::Counters>),
    PublishTick,
}

pub struct RobotArgs {
    pub id: String,
    pub params: EstimatorParams,
    pub hub: ActorRef<HubMsg>,
    pub board: EstimateBoard,
    pub timebase: Timebase,
    pub publish_every_ns: i64,
    /// Counted by the drivers' sinks as they cast samples here.
    pub backlog: super::Backlog,
}

pub struct RobotActor;

pub struct RobotState {
    id: String,
    estimator: RobotEstimator,
    hub: ActorRef<HubMsg>,
    board: EstimateBoard,
    timebase: Timebase,
    backlog: super::Backlog,
    timer: tokio::task::JoinHandle<()>,
}

impl RobotState {
    fn post(&self) {
        if let Some((stamp_ns, ar)) = self.estimator.belief() {
            let br = self.estimator.dead_reckoning();
            self.board.post(&self.id, EstimateSample { stamp_ns, stamp_leader_ns: None, ar, br });
        }
    }
}

impl Actor for RobotActor {
    type Msg = RobotMsg;
    type State = RobotState;
    type Arguments = RobotArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<RobotMsg>,
        args: RobotArgs,
    ) -> Result<RobotState, ActorProcessingErr> {
        let timer = myself.send_interval(args.timebase.real(args.publish_every_ns), || RobotMsg::PublishTick);
        Ok(RobotState {
            id: args.id,
            estimator: RobotEstimator::new(args.params),
            hub: args.hub,
            board: args.board,
            timebase: args.timebase,
            backlog: args.backlog,
            timer,
        })
    }

    async fn post_stop(&self, _: ActorRef<RobotMsg>, state: &mut RobotState) -> ActorResult {
        state.timer.abort();
        Ok(())
    }

    async fn handle(&self, _: ActorRef<RobotMsg>, msg: RobotMsg, state: &mut RobotState) -> ActorResult {
        match msg {
            RobotMsg::Odometer(samples) => {
                state.backlog.handled();
                for s in samples {
                    // Rejections are counted inside the estimator.
                    let _ = state.estimator.on_odometer(s.stamp_ns, s.left_mps, s.right_mps);
                }
                state.post();
            }
            RobotMsg::Velocity(samples) => {
                state.backlog.handled();
                for s in samples {
                    let _ = state.estimator.on_velocity(s.stamp_ns, s.v_mps, s.w_rad_s);
                }
                state.post();
            }
            RobotMsg::AdvanceTo(stamp_ns) => {
                let _ = state.estimator.advance_to(stamp_ns);
                state.post();
            }
            RobotMsg::Gyro(samples) => {
                state.backlog.handled();
                for s in samples {
                    let _ = state.estimator.on_gyro(s.stamp_ns, s.yaw_rate_rad_s);
                }
                state.post();
            }
            RobotMsg::Observe { stamp_ns, obs, kind } => {
                let result = state.estimator.apply_or_hold(stamp_ns, obs);
                tracing::trace!(robot = %state.id, stamp_ns, %kind, ?result, ?obs, "observation");
                publish(
                    &state.hub,
                    TelemetryEvent::Observation(ObservationEvent {
                        robot: state.id.clone(),
                        stamp_ns,
                        kind,
                        fused: result.is_ok(),
                        reason: result.err().map(|e| e.reason().to_owned()),
                    }),
                );
                state.post();
            }
            RobotMsg::Initialize { stamp_ns, belief } => {
                state.estimator.initialize(stamp_ns, belief);
                state.post();
            }
            RobotMsg::BeliefAt(stamp, reply) => {
                let _ = reply.send(state.estimator.belief_at(stamp));
            }
            RobotMsg::Current(reply) => {
                let _ = reply.send(state.estimator.belief());
            }
            RobotMsg::Counters(reply) => {
                let _ = reply.send(state.estimator.counters().clone());
            }
            RobotMsg::PublishTick => {
                let now = state.timebase.now_ns();
                if let Some((stamp, b)) = state.estimator.belief() {
                    let br = state.estimator.dead_reckoning();
                    publish(&state.hub, TelemetryEvent::Pose(pose_event(&state.id, stamp, &b, br.as_ref())));
                }
                let c = state.estimator.counters();
                publish(
                    &state.hub,
                    TelemetryEvent::Status(RobotStatus {
                        robot: state.id.clone(),
                        initialized: state.estimator.is_initialized(),
                        last_fix_age_s: c.last_fix_ns.map(|t| (now - t) as f64 * 1e-9),
                        uncorrected: false,
                        fused: c.fused,
                        rejected: c.rejected.clone(),
                        last_nis: c.last_nis,
                        clock_offset_ms: Some(0.0),
                        link_rtt_ms: None,
                        blocked: false,
                    }),
                );
            }
        }
        Ok(())
    }
}
