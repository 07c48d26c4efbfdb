//! `fleetloc eval` (the paper's experiment over seeds, or generated scenarios) and `fleetloc
//! replay mrclam`: the command lines' work, on top of `crate::eval`.

use anyhow::Context;

use super::outcome::{Unsuccessful, EXIT_SHORT_OF_RESULT};
use super::{load_config, EvalArgs, Progress, ReplayMrclamArgs};
use crate::config::Config;

/// How long each generated scenario runs unless `--duration-s` says otherwise.
pub const GENERATED_DURATION_S: f64 = 120.0;

/// `fleetloc eval`: the scenario over `--runs` seeds and the blockage case as many times; writes
/// report.md, report.json and the plots.
pub fn eval(args: &EvalArgs) -> anyhow::Result<crate::eval::experiment::EvalReport> {
    use crate::eval::run::{run_eval, EvalOptions};
    let scenario = load_config(args.config.as_ref()).context("loading the scenario")?;
    let blockage = match (&args.blockage, args.no_blockage) {
        (_, true) => None,
        (Some(p), false) => Some(Config::load(p)?),
        (None, false) => Some(
            Config::shipped()?
                .remove("blockage")
                .ok_or_else(|| anyhow::anyhow!("no shipped blockage scenario"))?,
        ),
    };
    let options = EvalOptions {
        scenario,
        blockage,
        runs: args.runs,
        first_seed: args.seed,
        duration_s: args.duration_s,
        out: args.out.clone(),
    };
    let report = run_eval(&options, &Progress::new(options.simulated_s(), "eval"))?;
    println!("report, data and plots written to {}/report.md", args.out.display());
    Ok(report)
}

/// `fleetloc eval --generated N`: generated scenarios run and judged; exits 4 when any missed.
pub fn eval_generated(args: &EvalArgs, count: u32) -> anyhow::Result<()> {
    use crate::eval::generated::{run_generated, summary_of_misses, GeneratedOptions};
    let duration_s = args.duration_s.unwrap_or(GENERATED_DURATION_S);
    let options = GeneratedOptions {
        count,
        first_seed: args.seed,
        duration_s,
        generate: crate::config::generate::GenerateOptions {
            members: args.members,
            noise_scale: args.noise_scale,
        },
        out: args.out.clone(),
    };
    let report = run_generated(&options, &Progress::new(duration_s * f64::from(count), "eval"))?;
    println!("report, scenarios and their reports written to {}/", args.out.display());
    let missed: Vec<String> = report
        .runs
        .iter()
        .filter(|r| !r.met())
        .map(|r| format!("{} ({})", r.scenario_file, summary_of_misses(r)))
        .collect();
    println!("{} of {} generated scenarios met every target", report.met(), report.runs.len());
    if !missed.is_empty() {
        let message = format!("targets not met in {}", missed.join("; "));
        return Err(Unsuccessful { code: EXIT_SHORT_OF_RESULT, message }.into());
    }
    Ok(())
}

/// Replays a window of an MRCLAM dataset (`fleetloc replay mrclam`'s work, without printing).
pub fn replay_mrclam(args: &ReplayMrclamArgs) -> anyhow::Result<crate::eval::run::ReplayRun> {
    use crate::config::replay::ReplayConfig;
    let config = match &args.params {
        Some(p) => ReplayConfig::load(p),
        None => ReplayConfig::shipped(),
    }?;
    let options = crate::eval::run::MrclamOptions {
        dir: args.dir.clone(),
        protocol: args.protocol,
        start_s: args.start_s,
        window: args.window_s,
        config,
    };
    Ok(crate::eval::run::run_mrclam(&options)?)
}

/// `fleetloc replay mrclam`.
pub fn replay_command(args: &ReplayMrclamArgs) -> anyhow::Result<()> {
    let run = replay_mrclam(args)?;
    print!("{}", run.summary());
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&run.report)?)
            .with_context(|| format!("writing the report to {}", path.display()))?;
        println!("report written to {}", path.display());
    }
    if let Some(dir) = &args.out {
        run.write(dir)?;
        println!("report, data and plots written to {}/report.md", dir.display());
    }
    Ok(())
}
