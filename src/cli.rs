//! The command line: argument types and the commands they run. `main.rs` only parses and calls
//! [`run_cli`], so every command is a library function a test can call.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use crate::config::{Config, EMBEDDED_DEFAULT_NAME};

#[derive(Debug, Parser)]
#[command(name = "fleetloc", version, about = "Precise leader–follower localization for a robot fleet")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the leader process on a scenario (default: the paper's experiment, compiled in).
    Run(RunArgs),
    /// Load and validate a configuration, and print what it describes.
    CheckConfig {
        /// The TOML file; without it the embedded default is checked.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scenario file; without it the embedded `config/paper.toml`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run one mission without the API and dashboard, then exit.
    #[arg(long)]
    pub headless: bool,
    /// Mission length in seconds (overrides the scenario's).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Seed of the simulated world (overrides the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Simulation speed: a factor of real time, or `max` for as fast as possible.
    #[arg(long, default_value = "1")]
    pub time_scale: String,
    /// Write the mission report (JSON) here.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// Loads the configuration named on the command line, or the embedded default.
pub fn load_config(path: Option<&PathBuf>) -> anyhow::Result<Config> {
    match path {
        Some(p) => Config::load(p).map_err(anyhow::Error::from),
        None => Config::embedded_default().map_err(anyhow::Error::from),
    }
}

/// A short human description of a configuration.
pub fn describe(config: &Config) -> String {
    let mut out = format!(
        "scenario {:?}: {} robot(s), {} landmark(s), {} course segment(s), {} s, seed {}\n",
        config.scenario.name,
        config.robots.len(),
        config.landmarks.len(),
        config.course.segments.len(),
        config.scenario.duration_s,
        config.scenario.seed
    );
    let mut robots: Vec<_> = config.robots.iter().collect();
    robots.sort_by(|a, b| a.id.cmp(&b.id));
    for r in robots {
        let sensors: Vec<&str> = [
            ("odometer", true),
            ("gyro", true),
            ("laser", r.laser.is_some()),
            ("camera", r.camera.is_some()),
            ("ptz", r.ptz.is_some()),
            ("sonar", r.sonar.is_some()),
        ]
        .into_iter()
        .filter_map(|(n, present)| present.then_some(n))
        .collect();
        out.push_str(&format!("  {:<10} {:?} {:?}: {}\n", r.id, r.role, r.platform, sensors.join(", ")));
    }
    out
}

/// Runs one parsed command line.
pub fn run_cli(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::CheckConfig { config } => {
            let cfg = load_config(config.as_ref())?;
            let origin = config.map(|p| p.display().to_string()).unwrap_or(EMBEDDED_DEFAULT_NAME.into());
            print!("{origin}: ok\n{}", describe(&cfg));
            Ok(())
        }
        Command::Run(args) => {
            let mut cfg = load_config(args.config.as_ref()).context("loading the scenario")?;
            if let Some(d) = args.duration_s {
                anyhow::ensure!(
                    d.is_finite() && d > 0.0,
                    "--duration-s must be a positive number of seconds"
                );
                cfg.scenario.duration_s = d;
            }
            if let Some(s) = args.seed {
                cfg.scenario.seed = s;
            }
            print!("{}", describe(&cfg));
            anyhow::bail!(
                "the mission runtime (actors, simulator) is not built yet: `fleetloc run` can only \
                 validate its scenario so far; use `fleetloc check-config`"
            )
        }
    }
}
