//! Helpers shared by the tests: the crate's own sources, a fresh scratch directory, and waiting on
//! a condition.
#![allow(clippy::unwrap_used, dead_code)] // test helpers outside #[test] fns; not every test uses each

use std::fs;
use std::path::{Path, PathBuf};

pub mod netns;
pub mod outage;
pub mod relay;

/// Every `.rs` file below `dir`.
pub fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The longest a test awaits a condition: generous, so that a loaded machine (two other builds
/// on two cores) is slow, not failing.
pub const PATIENCE: std::time::Duration = std::time::Duration::from_secs(20);

/// Waits until `cond` holds, failing the test with what was awaited after [`PATIENCE`].
pub async fn until(what: &str, cond: impl FnMut() -> bool) {
    assert!(wait_until(PATIENCE, cond).await, "not within {PATIENCE:?}: {what}");
}

/// Waits (on tokio's clock) until `cond` holds, up to `limit`.
pub async fn wait_until(limit: std::time::Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = tokio::time::Instant::now() + limit;
    while tokio::time::Instant::now() < deadline {
        if cond() {
            return true;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    cond()
}

/// A fresh, empty directory for one test process: `fleetloc-NAME-PID` under the system's temp dir.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fleetloc-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// The paper's first member's agent on `link` (polling it every 2 ms, syncing its clock quickly,
/// reporting every `report_every_ns`), its estimates posted to `board` when given.
pub async fn member_agent(
    link: fleetloc::actors::member::AgentLink,
    timebase: &fleetloc::actors::Timebase,
    board: Option<fleetloc::actors::EstimateBoard>,
    report_every_ns: i64,
) -> ractor::ActorRef<fleetloc::actors::member::AgentMsg> {
    use fleetloc::actors::member::{AgentArgs, MemberAgent};
    let config = fleetloc::config::Config::embedded_default().unwrap();
    let member = &config.members()[0];
    let args = AgentArgs {
        id: "m".into(),
        params: member.estimator_params(&config.filter),
        link,
        sync: fleetloc::config::ClockSyncConfig {
            initial_burst: 10,
            interval_s: 0.5,
            window: 64,
            keep_fraction: 1.0,
        },
        sonar: None,
        heading_prior: (0.0, 0.01),
        timebase: timebase.clone(),
        board,
        poll_every_ns: 2_000_000,
        report_every_ns,
        backlog: Default::default(),
        world_unix_ns: None,
    };
    ractor::Actor::spawn(None, MemberAgent, args).await.unwrap().0
}
