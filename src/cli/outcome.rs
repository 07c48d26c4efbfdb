//! What a mission's outcome means for the command that ran it: the summary table, the report
//! file, and the exit status (`Unsuccessful`) of a run that worked but fell short.

use std::path::PathBuf;

use anyhow::Context;

use crate::report::Report;

/// Prints a mission's summary and writes its report where asked.
pub(super) fn finish_report(report: &Report, path: Option<&PathBuf>) -> anyhow::Result<()> {
    println!("{}", summarize(report));
    if let Some(path) = path {
        std::fs::write(path, serde_json::to_string_pretty(report)?)
            .with_context(|| format!("writing the report to {}", path.display()))?;
        println!("report written to {}", path.display());
    }
    Ok(())
}

/// A human summary of a report: one line per robot.
pub fn summarize(r: &Report) -> String {
    let mut out = format!("mission {:?}, seed {}, {} s\n", r.scenario, r.seed, r.duration_s);
    out.push_str("  robot      init mm   AR rmse mm   AR max mm   BR rmse mm   fused  rejected  blocked s\n");
    let mm = |v: Option<f64>| v.map_or("-".into(), |v| format!("{:.1}", v * 1e3));
    for x in &r.robots {
        let errors = match (&x.ar, x.localized) {
            (Some(ar), true) => format!(
                "{:>10}   {:>9}   {:>10}",
                mm(Some(ar.rmse_m)),
                mm(Some(ar.max_m)),
                mm(x.br.as_ref().map(|b| b.rmse_m))
            ),
            _ => format!("{:<35}", "   not localized"),
        };
        out.push_str(&format!(
            "  {:<10} {:>7}   {errors}   {:>5}  {:>8}  {:>9.1}\n",
            x.id,
            mm(x.init_error_m),
            x.observations.fused,
            x.observations.rejected.values().sum::<u64>(),
            x.blocked_s
        ));
    }
    for x in r.robots.iter().filter(|x| x.stopped_s >= 1.0) {
        out.push_str(&format!(
            "  {} was stopped for safety {:.1} s of the run (stale or uncertain; the group waited for it)\n",
            x.id, x.stopped_s
        ));
    }
    for (id, why) in r.not_localized() {
        out.push_str(&format!("  {id} was never localized: {why}\n"));
    }
    for x in r.robots.iter().filter(|x| x.observations.reinitialized > 0) {
        out.push_str(&format!(
            "  {} was lost (observations gated in a row) and re-initialized from the leader's fix {} time(s)\n",
            x.id, x.observations.reinitialized
        ));
    }
    if !r.health.restarts.is_empty() {
        out.push_str(&format!("  restarts: {:?}\n", r.health.restarts));
    }
    if let Some(l) = r.latency.get("capture_to_observation") {
        out.push_str(&format!(
            "  frame capture to observation sent: p50 {:.1} ms, p99 {:.1} ms ({} observations; report `latency` per stage)\n",
            l.p50_ms, l.p99_ms, l.count
        ));
    }
    if let Some(l) = r.latency.get("observed_to_member") {
        out.push_str(&format!(
            "  observed instant to observation taken by its member: p50 {:.1} ms, p99 {:.1} ms ({} observations)\n",
            l.p50_ms, l.p99_ms, l.count
        ));
    }
    if let Some(replay) = &r.replay {
        out.push_str(&summarize_replay(replay));
    }
    out
}

/// How a replay compares with its recording, a line per robot.
fn summarize_replay(c: &crate::report::replayed::ReplayCheck) -> String {
    let mut out = format!("replay of {} (frames {}): ", c.recording, c.frames);
    out.push_str(if c.reproduced() {
        "every recorded estimate reproduced bit for bit\n"
    } else {
        "estimates apart from the recorded ones\n"
    });
    out.push_str("  robot      recorded  replayed  identical   Δ max mm   Δ rms mm   Δ heading max °\n");
    for (id, r) in &c.robots {
        out.push_str(&format!(
            "  {id:<10} {:>8}  {:>8}  {:>9}   {:>8.3}   {:>8.3}   {:>15.4}\n",
            r.recorded,
            r.replayed,
            r.identical,
            r.max_position_m * 1e3,
            r.rms_position_m * 1e3,
            r.max_heading_deg
        ));
    }
    if let Some(why) = &c.truncated {
        out.push_str(&format!("  the recording ends early (read up to: {why})\n"));
    }
    if !c.skipped_messages.is_empty() {
        out.push_str(&format!(
            "  recorded messages that did not decode, left out: {:?}\n",
            c.skipped_messages
        ));
    }
    if !c.missing_devices.is_empty() {
        out.push_str(&format!(
            "  not in the recording, replayed without: {}\n",
            c.missing_devices.join(", ")
        ));
    }
    out
}

/// The exit status of a command whose work ran but did not succeed (`main` exits with `code`).
/// 1 is any other error (the command could not do its work: a bad scenario, a device, a file);
/// clap's usage errors exit with 2.
#[derive(Debug)]
pub struct Unsuccessful {
    pub code: u8,
    pub message: String,
}

/// `run --headless` (and `run --exit-when-done`): the mission failed (overloaded, a driver that
/// gave up, a robot that could not be reached). Its report is still written.
pub const EXIT_MISSION_FAILED: u8 = 3;
/// The work ran to its end, but its result falls short: `run` — some robot was never localized;
/// `eval` — a target was missed (a robot never localized in some run is a miss).
pub const EXIT_SHORT_OF_RESULT: u8 = 4;

impl std::fmt::Display for Unsuccessful {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Unsuccessful {}

/// A mission's outcome as the command's result: failed (or ended without a report), or some
/// robot never localized.
pub(super) fn mission_outcome(report: Option<&Report>, failure: Option<String>) -> anyhow::Result<()> {
    let failed =
        |why: &str| Unsuccessful { code: EXIT_MISSION_FAILED, message: format!("mission failed: {why}") };
    if let Some(error) = failure {
        return Err(failed(&error).into());
    }
    let Some(report) = report else { return Err(failed("no report").into()) };
    let missing: Vec<&str> = report.not_localized().into_iter().map(|(id, _)| id).collect();
    if !missing.is_empty() {
        return Err(Unsuccessful {
            code: EXIT_SHORT_OF_RESULT,
            message: format!("never localized: {}", missing.join(", ")),
        }
        .into());
    }
    Ok(())
}
