//! The command line: argument types and the commands they run. `main.rs` only parses and calls
//! [`run_cli`], so every command is a library function a test can call.

pub mod detect;
pub mod emulate;
mod eval;
pub mod member;
mod outcome;
mod playback;
pub mod scenario;
pub mod service;

pub use eval::{eval, eval_generated, replay_command, replay_mrclam, GENERATED_DURATION_S};
use outcome::{finish_report, mission_outcome};
pub use outcome::{summarize, Unsuccessful, EXIT_MISSION_FAILED, EXIT_SHORT_OF_RESULT};
pub use service::{init_logging, serve, LogFormat, StopSignal, StopSignals};

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use crate::actors::graph::FaultInjection;
use crate::actors::mission::MissionRequest;
use crate::actors::supervisor::{run_mission_until, RunError};
use crate::config::overrides::{Overrides, TimeScale};
use crate::config::{Config, EMBEDDED_DEFAULT_NAME};
use crate::drivers::provider::DriverKind;
use crate::drivers::recorded::mcap::{FrameFormat, RecordOptions};

#[derive(Debug, Parser)]
#[command(name = "fleetloc", version, about = "Precise leader–follower localization for a robot fleet")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// How log lines (on standard error) are written: text, coloured on a terminal only, or one
    /// JSON object per line for a log collector.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the leader process on a scenario (default: the paper's experiment, compiled in).
    Run(RunArgs),
    /// Run one member's agent and devices in a process of its own, talking to the leader over
    /// zenoh (a member with `link = "zenoh"` in the scenario).
    Member(member::MemberArgs),
    /// Calibrate a camera from chessboard images: intrinsics and radial distortion.
    Calibrate(CalibrateArgs),
    /// Run the camera detector over recorded frames (or generated degraded ones): per frame the
    /// targets found, annotated frames and a CSV, and scores against a truth sidecar.
    Detect(detect::DetectArgs),
    /// Serve emulated ARCOS robots (for trying `config/arcos-example.toml` or
    /// `config/arcos-fleet-example.toml` without robots or MobileSim): each answers the handshake,
    /// obeys VEL/RVEL/VEL2, sends SIPs, and serves a simulator's laser and SIMSTAT on request.
    EmulateArcos {
        /// Where to listen (the first robot's port; the others on the ports after it).
        #[arg(long, default_value = "127.0.0.1:8101")]
        bind: String,
        /// amigo, amigo-sh, p3at or p3at-sh.
        #[arg(long, default_value = "amigo")]
        platform: String,
        /// How many robots, side by side in one world (each one's laser and sonars see the others).
        #[arg(long)]
        robots: Option<usize>,
        /// Emulate the scenario's robots on ARCOS instead: each at its address, with its platform,
        /// body and start, among the scenario's landmarks (`--robots`, if given, must be their number).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Serve an emulated Hokuyo laser scanner over SCIP 2.0 (for trying the SCIP driver without
    /// a sensor): answers PP/VV/II, streams MD/MS/ME scans of posts in a room.
    EmulateScip {
        /// Where to listen (the sensors' own port is 10940).
        #[arg(long, default_value = "127.0.0.1:10940")]
        bind: String,
        /// utm-30lx, urg-04lx or ust-10lx.
        #[arg(long, default_value = "utm-30lx")]
        model: String,
    },
    /// Serve an emulated Sony VISCA pan-tilt camera, over IP (UDP) or on a new pseudo-terminal
    /// (whose path it prints): answers AddressSet, IF_Clear, CAM_VersionInq, AbsolutePosition,
    /// Pan-tiltPosInq, Cancel…, and pans at the commanded speed.
    EmulateVisca {
        /// Where to listen for VISCA over IP.
        #[arg(long, default_value = "udp://127.0.0.1:52381", conflicts_with = "serial_pty")]
        bind: String,
        /// Serve the serial protocol on a new pseudo-terminal instead.
        #[arg(long)]
        serial_pty: bool,
        /// evi-d30, evi-d70 or evi-d100.
        #[arg(long, default_value = "evi-d70")]
        model: String,
    },
    /// Repeat a scenario over seeds (and the blockage case) and write a report with plots.
    Eval(EvalArgs),
    /// Replay recorded multi-robot data through the actors and score it against its ground truth.
    #[command(subcommand)]
    Replay(ReplaySource),
    /// Make scenarios: `scenario generate` writes a valid random one from a seed.
    #[command(subcommand)]
    Scenario(scenario::ScenarioCommand),
    /// Load and validate a configuration, and print what it describes.
    CheckConfig {
        /// The TOML file; without it the embedded default is checked.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Scenario file; without it the embedded `config/paper.toml`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Number of runs, seeds `--seed`, `--seed`+1, …
    #[arg(long, default_value = "5")]
    pub runs: u32,
    /// The first seed.
    #[arg(long, default_value = "1")]
    pub seed: u64,
    /// Mission length in seconds (overrides the scenarios').
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// The blockage scenario (Fig. 12–13) run as many times; without it the shipped `config/blockage.toml`.
    #[arg(long)]
    pub blockage: Option<PathBuf>,
    /// Skip the blockage scenario.
    #[arg(long)]
    pub no_blockage: bool,
    /// Where report.md, report.json and the plots go.
    #[arg(long)]
    pub out: PathBuf,
    /// Instead of the scenario: N generated scenarios (`scenario generate` with seeds `--seed` …),
    /// each run once and held to the targets for groups fleetloc was not tuned for; each scenario
    /// file is kept next to the report.
    #[arg(long, value_name = "N", conflicts_with_all = ["config", "blockage", "no_blockage", "runs"])]
    pub generated: Option<u32>,
    /// With `--generated`: members per scenario (1–8; random without it).
    #[arg(long, requires = "generated")]
    pub members: Option<usize>,
    /// With `--generated`: sensor noise as a multiple of the paper's (1–2; random without it).
    #[arg(long, requires = "generated")]
    pub noise_scale: Option<f64>,
}

#[derive(Debug, Subcommand)]
pub enum ReplaySource {
    /// A UTIAS MRCLAM dataset directory (e.g. `../shared/data/mrclam/Dataset6`).
    Mrclam(ReplayMrclamArgs),
    /// A mission's MCAP recording (`fleetloc run --record`): its driver samples through the same
    /// fleet graph, its estimates compared with the recorded ones.
    Mcap(playback::ReplayMcapArgs),
}

#[derive(Debug, Args)]
pub struct ReplayMrclamArgs {
    /// The dataset directory (Barcodes.dat, Landmark_Groundtruth.dat, RobotN_*.dat).
    pub dir: PathBuf,
    /// colo: every robot reads, robots 4 and 5 never use landmarks (the published protocol);
    /// leader: robot 1 alone uses landmarks and corrects the others by reading them.
    #[arg(long, value_name = "colo|leader")]
    pub protocol: crate::config::replay::Protocol,
    /// Length of the window, seconds, from 5 s after the latest first ground-truth time (600: the
    /// published window), or `all` for the whole recording.
    #[arg(long, default_value = "600", value_name = "SECONDS|all")]
    pub window_s: crate::eval::run::WindowLength,
    /// Start the window this many seconds after the published window's start (e.g. 600: the data
    /// after the published window, to choose parameters on data that is not scored).
    #[arg(long, default_value = "0")]
    pub start_s: f64,
    /// Estimator parameters (TOML, as `config/replay/mrclam.toml`); without it the shipped ones.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Write the report (JSON) here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Write report.md, report.json and SVG plots into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Directory of chessboard images (.png, .jpg, .bmp, .tif), all from the same camera.
    #[arg(long)]
    pub images: PathBuf,
    /// Inner corners of the board as COLSxROWS, e.g. 9x6.
    #[arg(long)]
    pub board: String,
    /// Side of one square, millimetres.
    #[arg(long)]
    pub square_mm: f64,
    /// Write the camera section (TOML) here as well as printing it.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A progress bar on standard error (a line per step when that is not a terminal).
pub struct Progress {
    total: f64,
    label: String,
    began: std::time::Instant,
    tty: bool,
}

impl Progress {
    pub fn new(total: f64, label: impl Into<String>) -> Self {
        use std::io::IsTerminal;
        Self {
            total,
            label: label.into(),
            began: std::time::Instant::now(),
            tty: std::io::stderr().is_terminal(),
        }
    }

    /// Shows `done` of the total, with `what` is being done now.
    pub fn show(&self, done: f64, what: &str) {
        let f = (done / self.total).clamp(0.0, 1.0);
        let elapsed = self.began.elapsed().as_secs_f64();
        let eta = if f > 0.0 { format!("{:.0} s left", elapsed * (1.0 - f) / f) } else { "…".into() };
        if self.tty {
            let filled = (f * 30.0).round() as usize;
            eprint!(
                "\r{} [{}{}] {:>3.0}%  {what}  {elapsed:.0} s, {eta}   ",
                self.label,
                "#".repeat(filled),
                "-".repeat(30 - filled),
                f * 100.0
            );
        }
    }

    /// A step finished: a line of its own.
    pub fn step(&self, line: &str) {
        if self.tty {
            eprint!("\r{:100}\r", "");
        }
        eprintln!("{} {line}", self.label);
    }
}

impl crate::eval::run::Progress for Progress {
    fn show(&self, done_s: f64, what: &str) {
        Progress::show(self, done_s, what)
    }

    fn step(&self, line: &str) {
        Progress::step(self, line)
    }
}

/// `fleetloc calibrate`: prints (and optionally writes) the camera section for a scenario file.
pub fn calibrate(args: &CalibrateArgs) -> anyhow::Result<()> {
    use crate::vision::calibrate::{calibrate_dir, camera_toml, BoardSpec};
    let mut board: BoardSpec = args.board.parse().map_err(|e: String| anyhow::anyhow!(e))?;
    anyhow::ensure!(
        args.square_mm.is_finite() && args.square_mm > 0.0,
        "--square-mm must be the positive side of a square in millimetres, got {}",
        args.square_mm
    );
    board.square_m = args.square_mm * 1e-3;
    let cal = calibrate_dir(&args.images, &board)?;
    for (name, why) in &cal.skipped {
        println!("skipped {name}: {why}");
    }
    let toml = camera_toml(&cal);
    print!("{toml}");
    if let Some(path) = &args.out {
        std::fs::write(path, &toml).with_context(|| format!("writing {}", path.display()))?;
        println!("written to {}", path.display());
    }
    Ok(())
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
    /// Simulation speed: a factor of real time (0.01–10 000), or `max` for as fast as possible.
    #[arg(long, default_value = "1")]
    pub time_scale: String,
    /// Write the mission report (JSON) here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Record the mission to this MCAP file (every driver sample, detection, observation,
    /// estimate, health and mission event; Foxglove opens it).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// How a recording stores camera frames: `jpeg` (quality 90), `jpeg:QUALITY`, `png`
    /// (lossless, several times larger) or `none`.
    #[arg(long, value_name = "FORMAT", default_value = "jpeg", requires = "record")]
    pub record_frames: String,
    /// Failure drill: make a driver panic periodically, e.g. `leader/laser:10` (every 10 s).
    #[arg(long, value_name = "DRIVER:SECONDS")]
    pub inject_panic: Vec<String>,
    /// Address for the API and dashboard (overrides `api.bind`); port 0 picks a free port.
    #[arg(long, value_name = "ADDR:PORT")]
    pub bind: Option<String>,
    /// Serve without starting a mission (start one from the dashboard or the API).
    #[arg(long)]
    pub idle: bool,
    /// Stop serving once the first mission has ended.
    #[arg(long)]
    pub exit_when_done: bool,
    /// The mission store (SQLite), kept across restarts; overrides `api.db`. Without either:
    /// `$XDG_DATA_HOME/fleetloc/missions.db` (`~/.local/share/fleetloc/missions.db`).
    #[arg(long, value_name = "FILE", conflicts_with = "headless")]
    pub db: Option<PathBuf>,
}

fn parse_fault(s: &str, config: &Config) -> anyhow::Result<FaultInjection> {
    let usage = "--inject-panic takes ROBOT/KIND:SECONDS (e.g. leader/laser:10)";
    let (driver, secs) = s.rsplit_once(':').ok_or_else(|| anyhow::anyhow!("{usage}, not {s:?}"))?;
    let panic_every_s: f64 = secs
        .parse()
        .map_err(|_| anyhow::anyhow!("--inject-panic {s:?}: {secs:?} is not a number of seconds"))?;
    anyhow::ensure!(
        panic_every_s.is_finite() && panic_every_s > 0.0,
        "--inject-panic {s:?}: the period must be positive"
    );
    let no_driver = || {
        anyhow::anyhow!("--inject-panic: no driver {driver:?} (drivers are ROBOT/KIND, e.g. leader/laser)")
    };
    let (robot, kind) = driver.split_once('/').ok_or_else(no_driver)?;
    let kind: DriverKind = kind.parse().map_err(|_| no_driver())?;
    anyhow::ensure!(config.robots.iter().any(|r| r.id == robot), no_driver());
    Ok(FaultInjection { robot: robot.to_owned(), kind, panic_every_s })
}

/// Threads for blocking polls (rendering, decoding, detecting: CPU work, not waiting). Tokio's
/// default of 512 let an overloaded run keep hundreds of renders in flight at once, each holding
/// its frames.
const BLOCKING_THREADS: usize = 16;

/// `fleetloc run`: one mission on the simulator, waited for; prints a summary, writes the report.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let scale: TimeScale =
        args.time_scale.parse().map_err(|e: String| anyhow::anyhow!("--time-scale {e}"))?;
    let overrides = Overrides { duration_s: args.duration_s, seed: args.seed, time_scale: Some(scale) };
    overrides.check(!args.headless).map_err(|e| anyhow::anyhow!("--{}", e.to_string().replace('_', "-")))?;
    let cfg = overrides.apply(load_config(args.config.as_ref()).context("loading the scenario")?);
    let faults =
        args.inject_panic.iter().map(|s| parse_fault(s, &cfg)).collect::<anyhow::Result<Vec<_>>>()?;
    if let (Some(who), false) = (cfg.real_time_only(), scale == TimeScale::Factor(1.0)) {
        anyhow::bail!("{who} run in real time: use --time-scale 1");
    }
    print!("{}", describe(&cfg));
    let runtime = runtime_for(scale)?;
    let frames: FrameFormat =
        args.record_frames.parse().map_err(|e: String| anyhow::anyhow!("--record-frames {e}"))?;
    let record = args.record.clone().map(|path| RecordOptions { path, frames });
    let request = MissionRequest { faults, record, ..MissionRequest::new(cfg, scale) };
    if !args.headless {
        return runtime.block_on(serve(&args, request));
    }
    run_headless(&runtime, request, args.report.as_ref())
}

/// The runtime a mission at `scale` runs on: at `max`, a single thread on a paused clock that
/// jumps to the next timer whenever every task waits (as fast as the machine allows, and the same
/// run each time); else the clock of the machine (scaled by the mission's [`TimeScale::factor`]).
fn runtime_for(scale: TimeScale) -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(match scale {
        TimeScale::Max => {
            tokio::runtime::Builder::new_current_thread().enable_all().start_paused(true).build()?
        }
        TimeScale::Factor(_) => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .max_blocking_threads(BLOCKING_THREADS)
            .build()?,
    })
}

/// Runs one mission without the API, until it ends or a signal stops it; prints its summary and
/// writes its report.
fn run_headless(
    runtime: &tokio::runtime::Runtime,
    request: MissionRequest,
    report_path: Option<&PathBuf>,
) -> anyhow::Result<()> {
    let (result, stopped_by) = runtime.block_on(async {
        // SIGINT and SIGTERM stop the mission as the API's stop does: it reports what it ran.
        let mut signals = StopSignals::new().context("catching SIGINT and SIGTERM")?;
        println!("mission running (Ctrl-C or SIGTERM stops it and reports what it ran)");
        let stopped_by = std::sync::OnceLock::new();
        let stop = async {
            let signal = signals.recv().await;
            println!("stopping ({})", signal.name());
            let _ = stopped_by.set(signal);
        };
        let result = run_mission_until(request, stop).await;
        anyhow::Ok((result, stopped_by.get().copied()))
    })?;
    let (report, failure) = match result {
        Ok(report) => (Some(report), None),
        // What it measured before it failed is kept, and the run still fails.
        Err(RunError::Failed { error, report }) => (report.map(|r| *r), Some(error)),
        Err(e) => return Err(e.into()),
    };
    if let Some(report) = &report {
        finish_report(report, report_path)?;
    }
    match stopped_by {
        // A job cut short has not done its work, whatever the part it ran measured.
        Some(signal) if failure.is_none() => Err(Unsuccessful {
            code: signal.exit_code(),
            message: format!("stopped by {} before the mission ended", signal.name()),
        }
        .into()),
        _ => mission_outcome(report.as_ref(), failure),
    }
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
        // What the robot uses: a device configured and not `none` (an ARCOS robot has no gyro
        // unless its devices give it one).
        let sensors: Vec<&str> = [
            ("odometer", true),
            ("gyro", true),
            ("laser", r.laser.is_some()),
            ("camera", r.camera.is_some()),
            ("ptz", r.ptz.is_some()),
            ("sonar", r.sonar.is_some()),
        ]
        .into_iter()
        .filter(|(n, present)| *present && r.device(n).driver != crate::config::DeviceDriver::None)
        .map(|(n, _)| n)
        .collect();
        let on = r
            .arcos
            .as_ref()
            .map_or(String::new(), |a| format!(" — on ARCOS at {} ({})", a.address, a.platform));
        out.push_str(&format!("  {:<10} {:?} {:?}: {}{on}\n", r.id, r.role, r.platform, sensors.join(", ")));
    }
    out
}

/// Runs one parsed command line.
pub fn run_cli(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay(ReplaySource::Mrclam(args)) => replay_command(&args),
        Command::Replay(ReplaySource::Mcap(args)) => playback::replay_mcap(&args),
        Command::Eval(args) => {
            if let Some(count) = args.generated {
                return eval_generated(&args, count);
            }
            let report = eval(&args)?;
            let failed: Vec<&str> = report
                .paper
                .checks
                .iter()
                .chain(report.blockage.iter().flat_map(|b| b.checks.iter()))
                .filter(|c| !c.met)
                .map(|c| c.what.as_str())
                .collect();
            // A missed target fails the command (the report is written either way), so that a
            // script or CI job running the evaluation notices.
            if !failed.is_empty() {
                let message = format!("targets not met: {}", failed.join("; "));
                return Err(Unsuccessful { code: EXIT_SHORT_OF_RESULT, message }.into());
            }
            println!("every target met");
            Ok(())
        }
        Command::CheckConfig { config } => {
            let cfg = load_config(config.as_ref())?;
            let origin = config.map(|p| p.display().to_string()).unwrap_or(EMBEDDED_DEFAULT_NAME.into());
            print!("{origin}: ok\n{}", describe(&cfg));
            Ok(())
        }
        Command::Scenario(scenario::ScenarioCommand::Generate(args)) => scenario::generate(&args),
        Command::Run(args) => run(args),
        Command::Member(args) => member::member(&args),
        Command::Calibrate(args) => calibrate(&args),
        Command::Detect(args) => detect::detect(&args),
        Command::EmulateArcos { bind, platform, robots, config } => {
            emulate::emulate_arcos(&bind, &platform, robots, config.as_deref())
        }
        Command::EmulateScip { bind, model } => emulate::emulate_scip(&bind, &model),
        Command::EmulateVisca { bind, serial_pty, model } => {
            emulate::emulate_visca(&bind, serial_pty, &model)
        }
    }
}
