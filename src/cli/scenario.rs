//! `fleetloc scenario …`: making scenario files (`generate`: a valid random one from a seed, by
//! [`crate::config::generate`]).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

#[derive(Debug, Subcommand)]
pub enum ScenarioCommand {
    /// A valid random scenario (landmarks 2.5–6 m apart, a closed course around or beside them,
    /// 1–8 members in formation, palette colours, sensor noise ×1–×2 of the paper's, a worse link,
    /// member clocks off by up to ±2 s), the same for the same seed; TOML on stdout or to `--out`.
    Generate(GenerateArgs),
}

#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// The seed: the same seed and options give the same scenario.
    #[arg(long)]
    pub seed: u64,
    /// Number of members, 1–8 (random without it).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u8).range(1..=8))]
    pub members: Option<u8>,
    /// Factor on every sensor noise of the paper's, 1–2 (random without it).
    #[arg(long, value_name = "X", value_parser = parse_noise_scale)]
    pub noise_scale: Option<f64>,
    /// Write the scenario here instead of printing it.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

fn parse_noise_scale(text: &str) -> Result<f64, String> {
    let x: f64 = text.parse().map_err(|_| format!("{text:?} is not a number"))?;
    if (1.0..=2.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{x} is not between 1 and 2 (a factor on the paper's sensor noise)"))
    }
}

/// `fleetloc scenario generate`: the scenario's TOML, printed or written to `--out`.
pub fn generate(args: &GenerateArgs) -> anyhow::Result<()> {
    use crate::config::generate::{generate, to_toml, GenerateOptions};
    let opts = GenerateOptions { members: args.members.map(usize::from), noise_scale: args.noise_scale };
    let config = generate(args.seed, &opts)?;
    let text = to_toml(&config).context("writing the scenario as TOML")?;
    match &args.out {
        Some(path) => {
            std::fs::write(path, &text).with_context(|| format!("writing {}", path.display()))?;
            eprintln!("{}: {}", path.display(), config.scenario.description);
        }
        None => print!("{text}"),
    }
    Ok(())
}
