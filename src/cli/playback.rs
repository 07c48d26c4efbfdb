//! `fleetloc replay mcap`: a recorded mission's driver samples through the fleet graph again,
//! under the supervisor like any mission, its estimates compared with the recorded ones.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;

use super::{describe, run_headless, runtime_for};
use crate::actors::mission::MissionRequest;
use crate::config::overrides::{Overrides, TimeScale};
use crate::drivers::recorded::playback::Recording;

#[derive(Debug, Args)]
pub struct ReplayMcapArgs {
    /// The recording (`fleetloc run --record FILE.mcap`, or a mission's from the API).
    pub file: PathBuf,
    /// Replay speed: a factor of real time, or `max` for as fast as possible (the same replay
    /// each time; a recording made at `max` with `png` frames is reproduced bit for bit).
    #[arg(long, default_value = "max")]
    pub time_scale: String,
    /// Write the replay's report (JSON, with its comparison to the recording) here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Write the report as `report.json` into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn replay_mcap(args: &ReplayMcapArgs) -> anyhow::Result<()> {
    let scale: TimeScale =
        args.time_scale.parse().map_err(|e: String| anyhow::anyhow!("--time-scale {e}"))?;
    let overrides = Overrides { time_scale: Some(scale), ..Default::default() };
    overrides.check(false).map_err(|e| anyhow::anyhow!("--{}", e.to_string().replace('_', "-")))?;
    let recording = Recording::open(&args.file)?;
    println!(
        "replaying {} (mission {}, frames {}, {:.1} s recorded)",
        args.file.display(),
        recording.metadata.get("mission_id").map_or("?", String::as_str),
        recording.frames(),
        recording.end_ns as f64 * 1e-9
    );
    if let Some(why) = &recording.truncated {
        println!("  the file ends early (cut short?): replaying what it holds; reading stopped at: {why}");
    }
    print!("{}", describe(&recording.config));
    let report = match &args.out {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            Some(dir.join("report.json"))
        }
        None => args.report.clone(),
    };
    let runtime = runtime_for(scale)?;
    let request = MissionRequest::replay(Arc::new(recording), scale);
    let outcome = run_headless(&runtime, request, report.as_ref());
    // (a run that ended without a report has none to copy: its own error says why)
    if let (Some(path), Some(out)) = (&args.report, &args.out) {
        let written = out.join("report.json");
        if written.is_file() {
            std::fs::copy(&written, path)
                .with_context(|| format!("writing the report to {}", path.display()))?;
        }
    }
    outcome
}
