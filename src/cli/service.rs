//! What makes `fleetloc run` behave as a service: logs for a terminal or for a collector, a
//! graceful stop on SIGTERM as on Ctrl-C, and the server with its mission store
//! ([`serve`]).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::outcome::{finish_report, mission_outcome};
use super::{RunArgs, Unsuccessful};
use crate::actors::mission::MissionRequest;
use crate::actors::supervisor::{MissionState, Supervisor, SupervisorMsg};
use crate::config::Config;
use crate::store::Store;

/// How log lines are written (to standard error).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// For people: one line per event, coloured on a terminal only.
    Text,
    /// For log collectors: one JSON object per line (timestamp, level, target, fields).
    Json,
}

/// Sets up the log for the whole process (`RUST_LOG` filters it; `info` without it).
pub fn init_logging(format: LogFormat) {
    // zenoh's own info lines (its id, its locators) and its warnings of a peer not there yet (a
    // member started before its leader) are noise here: fleetloc reports peers coming and going.
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=error".into());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match format {
        // Colour codes only for a terminal: a log redirected to a file or a journal stays plain.
        LogFormat::Text => builder.with_ansi(std::io::stderr().is_terminal()).init(),
        LogFormat::Json => builder.json().with_ansi(false).init(),
    }
}

/// The signals that stop `fleetloc run` gracefully.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopSignal {
    /// SIGINT: Ctrl-C.
    Interrupt,
    /// SIGTERM: what `kill`, systemd and container runtimes send.
    Terminate,
}

impl StopSignal {
    pub fn name(self) -> &'static str {
        match self {
            StopSignal::Interrupt => "SIGINT",
            StopSignal::Terminate => "SIGTERM",
        }
    }

    /// The exit status of a job this signal cut short: 128 + its number, as a shell reports a
    /// process the signal ended (130, 143).
    pub fn exit_code(self) -> u8 {
        match self {
            StopSignal::Interrupt => 128 + 2,
            StopSignal::Terminate => 128 + 15,
        }
    }
}

/// SIGINT and SIGTERM, caught from the moment this is made (so a signal sent right after the
/// server printed its address is not missed); make it inside the runtime.
pub struct StopSignals {
    #[cfg(unix)]
    interrupt: tokio::signal::unix::Signal,
    #[cfg(unix)]
    terminate: tokio::signal::unix::Signal,
}

impl StopSignals {
    pub fn new() -> std::io::Result<Self> {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            Ok(Self {
                interrupt: signal(SignalKind::interrupt())?,
                terminate: signal(SignalKind::terminate())?,
            })
        }
        #[cfg(not(unix))]
        Ok(Self {})
    }

    /// The next stop signal.
    pub async fn recv(&mut self) -> StopSignal {
        #[cfg(unix)]
        {
            tokio::select! {
                _ = self.interrupt.recv() => StopSignal::Interrupt,
                _ = self.terminate.recv() => StopSignal::Terminate,
            }
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
            StopSignal::Interrupt
        }
    }
}

/// The mission store's file: `--db`, else `api.db` of the scenario, else [`Store::default_path`],
/// whose directory is made when missing (as the XDG spec asks, private to the user: a fresh
/// machine has no `~/.local/share`). A named file's directory must exist: a typo is not created.
pub fn db_path(flag: Option<&PathBuf>, config: Option<&PathBuf>) -> anyhow::Result<PathBuf> {
    if let Some(p) = flag.or(config) {
        return Ok(p.clone());
    }
    let path = Store::default_path()?;
    if let Some(dir) = path.parent() {
        let mut builder = std::fs::DirBuilder::new();
        builder.recursive(true);
        #[cfg(unix)]
        std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
        builder.create(dir).with_context(|| {
            format!("creating {} for the mission store (or name another file with --db)", dir.display())
        })?;
    }
    Ok(path)
}

/// Opens the mission store (off the async threads: it checks the whole file).
async fn open_store(path: &Path) -> anyhow::Result<Store> {
    let owned = path.to_owned();
    let store = tokio::task::spawn_blocking(move || Store::open(&owned))
        .await
        .context("opening the mission store")??;
    Ok(store)
}

/// `fleetloc run` without `--headless`: the API and dashboard over a supervisor whose missions
/// are kept in the store, with the scenario's mission started at once (unless `--idle`); serves
/// until SIGINT (Ctrl-C) or SIGTERM (or, with `--exit-when-done`, until the first mission has
/// ended).
pub async fn serve(args: &RunArgs, request: MissionRequest) -> anyhow::Result<()> {
    use crate::api::auth::{resolve_read_token, resolve_token, TokenOrigin, READ_TOKEN_ENV, TOKEN_ENV};
    let mut signals = StopSignals::new().context("catching SIGINT and SIGTERM")?;
    let cfg = &request.config;
    let bind = args.bind.clone().unwrap_or_else(|| cfg.api.bind.clone());
    let (token, origin) = resolve_token(cfg.api.token.as_deref()).map_err(|e| anyhow::anyhow!(e))?;
    let read_token = resolve_read_token(cfg.api.read_token.as_deref()).map_err(|e| anyhow::anyhow!(e))?;
    anyhow::ensure!(
        read_token.as_deref() != Some(token.as_str()),
        "the read-only token ({READ_TOKEN_ENV} or api.read_token) must differ from the operator's"
    );
    // Whoever runs this decides what hardware a mission from the API may touch.
    let devices = crate::api::devices::DevicePolicy::new(&cfg.api, Some(cfg))?;
    let mut scenarios = Config::shipped()?;
    scenarios.insert(cfg.scenario.name.clone(), cfg.clone());
    let store = open_store(&db_path(args.db.as_ref(), cfg.api.db.as_ref())?).await?;
    let listener = tokio::net::TcpListener::bind(&bind).await.with_context(|| {
        format!("listening on {bind} (is another fleetloc running? choose an address with --bind)")
    })?;
    let addr = listener.local_addr()?;
    // Reads are open only on loopback: beyond this machine every request needs the token.
    let open_reads = cfg.api.open_reads && addr.ip().is_loopback();
    if !addr.ip().is_loopback() {
        println!("note: {addr} is reachable beyond this machine, so every request needs the token");
    }
    println!(
        "missions kept in {} ({} earlier; the next is mission {})",
        store.path().display(),
        store.earlier(),
        store.first_id()
    );
    if store.interrupted() > 0 {
        println!(
            "  {} of them were running when fleetloc last stopped: listed as interrupted",
            store.interrupted()
        );
    }
    // Beside the store: `missions.db` and `recordings/mission-<id>.mcap`.
    let recordings = store.path().parent().unwrap_or(std::path::Path::new(".")).join("recordings");
    let retention = crate::store::Retention {
        keep_missions: cfg.api.keep_missions,
        keep_recordings: cfg.api.keep_recordings,
        recordings_dir: recordings.clone(),
    };
    // The supervisor forgets what the store deletes.
    let journal =
        crate::actors::supervisor::Journal { keep_finished: retention.keep_missions, ..store.journal() };
    store.retain(retention);
    println!(
        "  keeping the newest {} finished missions and {} of their recordings (api.keep_missions, api.keep_recordings)",
        cfg.api.keep_missions, cfg.api.keep_recordings
    );
    let sup = Supervisor::start_with(journal).await?;
    let viewers = read_token.is_some();
    let options = crate::api::ApiOptions {
        token: token.clone(),
        read_token,
        open_reads,
        scenarios,
        devices,
        store: Some(store.clone()),
        recordings: Some(recordings),
    };
    let state = crate::api::ApiState::start(sup.clone(), options).await?;
    println!("dashboard and API on http://{addr}/  (Ctrl-C or SIGTERM to stop)");
    match origin {
        TokenOrigin::Generated => {
            println!("API token (generated for this run; set {TOKEN_ENV} to choose one): {token}")
        }
        TokenOrigin::Environment => println!("API token: from {TOKEN_ENV}"),
        TokenOrigin::Config => println!("API token: from the config (api.token)"),
    }
    if viewers {
        println!("read-only token: from {READ_TOKEN_ENV} or api.read_token (reads and the stream only)");
    }
    let first = if args.idle {
        None
    } else {
        let id = ractor::call!(sup, SupervisorMsg::StartMission, Box::new(request.clone()))
            .map_err(|e| anyhow::anyhow!("supervisor: {e}"))??;
        println!(
            "mission {id} started: {:?} at {}× real time",
            request.config.scenario.name, request.time_scale
        );
        Some(id)
    };
    let watcher = sup.clone();
    let exit_when_done = args.exit_when_done;
    let (stopped_tx, stopped_rx) = tokio::sync::oneshot::channel();
    let shutdown = async move {
        let done = async {
            match first {
                Some(id) => {
                    let _ = ractor::call!(watcher, SupervisorMsg::AwaitMission, id);
                }
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            signal = signals.recv() => {
                println!("stopping ({})", signal.name());
                let _ = stopped_tx.send(signal);
            }
            _ = done, if exit_when_done => {}
        }
    };
    crate::api::serve(listener, crate::api::router(state), shutdown).await?;
    let stopped_by = stopped_rx.await.ok();
    let missions = ractor::call!(sup, SupervisorMsg::Missions).unwrap_or_default();
    for m in missions.iter().filter(|m| !m.state.is_finished()) {
        let _ = ractor::call!(sup, SupervisorMsg::StopMission, m.id);
    }
    // A stopping mission writes its report before it is finished; the first one's is printed. It
    // is answered once its actor has stopped (a zenoh session closes in up to 2 s of that).
    let first_record = match first {
        Some(id) => ractor::call_t!(sup, SupervisorMsg::AwaitMission, 10_000, id).ok().flatten(),
        None => None,
    };
    let written = match first_record.as_ref().and_then(|m| m.report.as_ref()) {
        Some(report) => finish_report(report, args.report.as_ref()),
        None => Ok(()),
    };
    let _ = sup.stop_and_wait(None, Some(std::time::Duration::from_secs(10))).await;
    // Whatever the supervisor told the store is on disk before the process ends.
    store.close().await;
    written?;
    // With --exit-when-done the run is a job whose result counts, as with --headless; a signal
    // that cut its mission short fails it (a server stopped by a signal has done its job).
    match (first_record, stopped_by) {
        (Some(m), Some(signal)) if args.exit_when_done && m.stop_requested => Err(Unsuccessful {
            code: signal.exit_code(),
            message: format!("stopped by {} before the mission ended", signal.name()),
        }
        .into()),
        (Some(m), _) if args.exit_when_done => {
            let failure = (m.state == MissionState::Failed).then(|| m.error.clone().unwrap_or_default());
            mission_outcome(m.report.as_ref(), failure)
        }
        _ => Ok(()),
    }
}
