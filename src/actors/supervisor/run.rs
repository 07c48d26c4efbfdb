//! Running one mission under a fresh supervisor and waiting for its report: what `run
//! --headless`, `eval` and the tests use.

use std::future::Future;

use super::{StartError, Supervisor, SupervisorMsg};
use crate::actors::mission::MissionRequest;
use crate::report::Report;

/// Why [`run_mission`] has no report.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("supervisor: {0}")]
    Supervisor(String),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error("mission {0} vanished")]
    Vanished(u64),
    /// The mission failed (with what it measured until then, if it got that far): an error for
    /// whoever ran it, never a report that looks like a result.
    #[error("mission failed: {error}")]
    Failed { error: String, report: Option<Box<Report>> },
    #[error("mission ended without a report")]
    NoReport,
}

/// Runs one mission under a fresh supervisor and returns its report.
pub async fn run_mission(request: MissionRequest) -> Result<Report, RunError> {
    run_mission_with_progress(request, |_| {}).await
}

/// [`run_mission`], stopping the mission (as `POST /api/missions/{id}/stop` does: it ends with
/// the report of what it ran) when `stop` completes first.
pub async fn run_mission_until(
    request: MissionRequest,
    stop: impl Future<Output = ()>,
) -> Result<Report, RunError> {
    run_mission_inner(request, |_| {}, stop).await
}

/// [`run_mission`], telling `progress` the mission's elapsed sim time about every 200 ms (of the
/// runtime's clock) while it waits for the supervisor to say the mission has ended.
pub async fn run_mission_with_progress(
    request: MissionRequest,
    progress: impl FnMut(f64),
) -> Result<Report, RunError> {
    run_mission_inner(request, progress, std::future::pending()).await
}

async fn run_mission_inner(
    request: MissionRequest,
    mut progress: impl FnMut(f64),
    stop: impl Future<Output = ()>,
) -> Result<Report, RunError> {
    let sup = Supervisor::start().await.map_err(|e| RunError::Supervisor(e.to_string()))?;
    let result = async {
        let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request))
            .map_err(|e| RunError::Supervisor(e.to_string()))??;
        let done = sup.call(|reply| SupervisorMsg::AwaitMission(id, reply), None);
        tokio::pin!(done, stop);
        let mut stopping = false;
        let period = std::time::Duration::from_millis(200);
        let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
        let record = loop {
            tokio::select! {
                r = &mut done => match r {
                    Ok(ractor::rpc::CallResult::Success(r)) => break r,
                    Ok(_) => return Err(RunError::Supervisor("no answer".into())),
                    Err(e) => return Err(RunError::Supervisor(e.to_string())),
                },
                _ = &mut stop, if !stopping => {
                    stopping = true;
                    let _ = ractor::call!(sup, SupervisorMsg::StopMission, id);
                }
                _ = tick.tick() => {
                    if let Ok(Some(m)) = ractor::call!(sup, SupervisorMsg::Mission, id) {
                        progress(m.elapsed_s);
                    }
                }
            }
        };
        let record = record.ok_or(RunError::Vanished(id))?;
        if let Some(error) = record.error {
            return Err(RunError::Failed { error, report: record.report.map(Box::new) });
        }
        record.report.ok_or(RunError::NoReport)
    }
    .await;
    sup.stop(None);
    result
}
