//! A replay of a recorded dataset (MRCLAM) as a mission under the supervisor: started, listed,
//! stopped and reported like a simulated one, its robots' poses published to the mission's hub at
//! the chosen pace so the dashboard follows it.
//!
//! What the replay must not see — the dataset's ground truth — comes from the layer above as a
//! [`DatasetScoring`]: the hub attaches it to the published poses for display (as it does the
//! simulator's), and it scores the outcome into the report. The estimators never receive it.

use std::sync::{Arc, Mutex};

use ractor::{Actor, ActorProcessingErr, ActorRef};

use super::{lock, replay, ReplayDrive, ReplayOutcome, ReplayProgress, ReplayRequest};
use crate::actors::mission::{report_state, MissionMsg};
use crate::actors::supervisor::{MapView, MissionState, RobotInfo, SupervisorMsg, Tracks};
use crate::actors::telemetry::{HubMsg, TruthFn};
use crate::actors::{tell, ActorResult};
use crate::config::overrides::TimeScale;
use crate::report::{EstimateSample, Report};
use tokio_util::sync::CancellationToken;

/// What only the layer above the replay knows of a dataset: its ground truth.
pub trait DatasetScoring: Send + Sync + 'static {
    /// Each robot's true pose at a stamp, for display (the hub attaches it to pose events).
    fn truth(&self) -> TruthFn;
    /// Every robot's track (estimates against the truth) from its estimates, by robot id.
    fn tracks(&self, estimates: &[Vec<EstimateSample>]) -> Tracks;
    /// The mission report of what was replayed (`outcome.end_ns` is where it ended), which took
    /// `wall_s` seconds.
    fn report(&self, outcome: &ReplayOutcome, wall_s: f64) -> Report;
}

/// A dataset replay to run as a mission.
pub struct DatasetMission {
    /// How it is listed, e.g. `MRCLAM Dataset6 (colo)`.
    pub name: String,
    pub request: ReplayRequest,
    /// Data seconds per wall second, or `max` (as fast as the machine allows).
    pub time_scale: TimeScale,
    /// Its robots as listed to operators, in the dataset's order (`robot1`, …).
    pub robots: Vec<RobotInfo>,
    /// What the dashboard draws under the robots.
    pub map: Option<MapView>,
    pub scoring: Arc<dyn DatasetScoring>,
}

impl DatasetMission {
    /// Seconds of data it replays.
    pub fn duration_s(&self) -> f64 {
        (self.request.end_ns - self.request.start_ns) as f64 * 1e-9
    }
}

pub struct DatasetMissionArgs {
    pub id: u64,
    pub mission: DatasetMission,
    pub supervisor: ActorRef<SupervisorMsg>,
    pub hub: ActorRef<HubMsg>,
}

pub struct DatasetMissionActor;

pub struct DatasetMissionState {
    id: u64,
    start_ns: i64,
    supervisor: ActorRef<SupervisorMsg>,
    stop: CancellationToken,
    /// Why it was told to fail, if it was (it then ends as failed, with the report of what ran).
    failure: Arc<Mutex<Option<String>>>,
    progress: Arc<Mutex<ReplayProgress>>,
    scoring: Arc<dyn DatasetScoring>,
    /// Taken by `Begin`.
    pending: Option<(ReplayRequest, ReplayDrive)>,
}

/// How often the pose and status of each robot are published, and the supervisor told how far
/// the replay got (wall clock).
const PUBLISH_EVERY: std::time::Duration = std::time::Duration::from_millis(100);
const PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

impl Actor for DatasetMissionActor {
    type Msg = MissionMsg;
    type State = DatasetMissionState;
    type Arguments = DatasetMissionArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<MissionMsg>,
        args: DatasetMissionArgs,
    ) -> Result<DatasetMissionState, ActorProcessingErr> {
        let m = args.mission;
        let stop = CancellationToken::new();
        let progress = Arc::new(Mutex::new(ReplayProgress::default()));
        let drive = ReplayDrive {
            hub: Some(args.hub.clone()),
            mission: args.id,
            name_prefix: Some(format!("m{}/", args.id)),
            pace: match m.time_scale {
                TimeScale::Factor(f) => Some(f),
                TimeScale::Max => None,
            },
            publish_every: Some(PUBLISH_EVERY),
            stop: stop.clone(),
            progress: Some(progress.clone()),
        };
        tell(&args.hub, HubMsg::SetTruth(Some(m.scoring.truth())));
        // The replay starts once the supervisor has finished spawning us.
        myself.cast(MissionMsg::Begin)?;
        Ok(DatasetMissionState {
            id: args.id,
            start_ns: m.request.start_ns,
            supervisor: args.supervisor,
            stop,
            failure: Arc::new(Mutex::new(None)),
            progress,
            scoring: m.scoring,
            pending: Some((m.request, drive)),
        })
    }

    async fn handle(
        &self,
        myself: ActorRef<MissionMsg>,
        msg: MissionMsg,
        state: &mut DatasetMissionState,
    ) -> ActorResult {
        match msg {
            MissionMsg::Begin => {
                let Some((request, drive)) = state.pending.take() else { return Ok(()) };
                let (id, supervisor, scoring) = (state.id, state.supervisor.clone(), state.scoring.clone());
                report_state(&supervisor, id, MissionState::Running, None, None).await;
                myself.send_interval(PROGRESS_EVERY, || MissionMsg::HealthTick);
                let (me, failure) = (myself.clone(), state.failure.clone());
                tokio::spawn(async move {
                    let began = std::time::Instant::now();
                    // In a task of its own, so that a panic in it is a failed mission, not a hung one.
                    let replayed = tokio::spawn(replay(request, drive)).await;
                    let failed = failure.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
                    match replayed {
                        Ok(Ok(outcome)) => {
                            let tracks = scoring.tracks(&outcome.estimates);
                            tell(&supervisor, SupervisorMsg::MissionTracks { id, tracks });
                            let report = scoring.report(&outcome, began.elapsed().as_secs_f64());
                            let end =
                                if failed.is_some() { MissionState::Failed } else { MissionState::Done };
                            report_state(&supervisor, id, end, Some(report), failed).await;
                        }
                        Ok(Err(e)) => {
                            tracing::error!(mission = id, error = %e, "dataset replay failed");
                            let error = Some(format!("the replay failed: {e}"));
                            report_state(&supervisor, id, MissionState::Failed, None, error).await;
                        }
                        Err(e) => {
                            tracing::error!(mission = id, error = %e, "dataset replay panicked");
                            let error = Some(format!("the replay stopped unexpectedly: {e}"));
                            report_state(&supervisor, id, MissionState::Failed, None, error).await;
                        }
                    }
                    me.stop(None);
                });
            }
            MissionMsg::HealthTick => {
                let reached = lock(&state.progress).reached_ns;
                let elapsed_s = (reached - state.start_ns).max(0) as f64 * 1e-9;
                tell(&state.supervisor, SupervisorMsg::MissionProgress { id: state.id, elapsed_s });
            }
            MissionMsg::Stop | MissionMsg::Finish => {
                if !state.stop.is_cancelled() {
                    state.stop.cancel();
                    report_state(&state.supervisor, state.id, MissionState::Stopping, None, None).await;
                }
            }
            MissionMsg::Fail(reason) => {
                // (it supervises no drivers, so nothing asks this of it today)
                tracing::error!(mission = state.id, %reason, "dataset replay told to fail");
                *state.failure.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(reason);
                state.stop.cancel();
            }
            MissionMsg::Tracks(reply) => {
                let estimates = lock(&state.progress).estimates.clone();
                let _ = reply.send(state.scoring.tracks(&estimates));
            }
            MissionMsg::Pilot | MissionMsg::EndInit | MissionMsg::Record => {}
        }
        Ok(())
    }

    async fn post_stop(&self, _: ActorRef<MissionMsg>, state: &mut DatasetMissionState) -> ActorResult {
        // A replay whose actor is stopped from outside (the supervisor stopping) ends with it.
        state.stop.cancel();
        Ok(())
    }
}
