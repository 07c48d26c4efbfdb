//! The mission store: missions, their reports and their tracks kept in an SQLite file
//! (`fleetloc run --db`), so that they survive a restart. One thread owns the connection and does
//! every read and write in the order asked: the supervisor's journal hands it records without
//! waiting, the API awaits its answers, and nothing runs on the async threads.

mod rows;
pub mod schema;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc};

use serde::Serialize;

use crate::actors::supervisor::{Journal, MissionJournal, MissionRecord, Tracks};

/// Why the store cannot be opened or read. Each says which file and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StoreError {
    #[error("{path} is not a fleetloc mission store ({detail}): move it away, or name another file with --db (or api.db)", path = .path.display())]
    NotOurs { path: PathBuf, detail: String },
    #[error("the mission store {path} is damaged ({detail}): restore it from a backup or move it away (a new one is made in its place), or name another file with --db", path = .path.display())]
    Corrupt { path: PathBuf, detail: String },
    #[error("the mission store {path} was written by a newer fleetloc (schema version {found}; this one reads up to {known}): run that version, or name another file with --db", path = .path.display())]
    Newer { path: PathBuf, found: i64, known: i64 },
    #[error("the mission store {path} is in use by another process (another fleetloc serving it?): stop that one, or name another file with --db", path = .path.display())]
    Locked { path: PathBuf },
    #[error("cannot open the mission store {path}: {detail} (does its directory exist, and may this user write there? or name another file with --db)", path = .path.display())]
    Open { path: PathBuf, detail: String },
    #[error("no mission store named (--db or api.db), and neither XDG_DATA_HOME nor HOME is set to find the default: name one with --db FILE")]
    NoDefault,
    #[error("the mission store {path}: {detail}", path = .path.display())]
    Sqlite { path: PathBuf, detail: String },
    #[error("the mission store {path} is closed", path = .path.display())]
    Closed { path: PathBuf },
}

/// One robot's stored track, oldest first.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotTrack {
    pub id: String,
    pub samples: Vec<TrackPoint>,
}

/// One recorded sample: the truth (simulation only) and the estimates at the robot's estimate
/// time. Poses are `[x_m, y_m, heading_rad]` in the world frame; a value that was not a number
/// is null.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackPoint {
    /// Simulated seconds since the mission began (initialization included).
    pub t_s: f64,
    /// Distance the robot had travelled.
    pub path_m: f64,
    pub truth: Option<[f64; 3]>,
    /// The corrected estimate and its standard deviations (square roots of the covariance's
    /// diagonal).
    pub ar: [f64; 3],
    pub ar_sigma: [f64; 3],
    /// Dead reckoning, where kept.
    pub br: Option<[f64; 3]>,
}

/// `GET /api/missions/{id}/tracks`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MissionTracks {
    pub mission_id: u64,
    /// Sorted by robot id.
    pub robots: Vec<RobotTrack>,
}

impl MissionTracks {
    /// A running mission's tracks so far, as the store would give them once saved (σ the square
    /// roots of the covariance's diagonal; a value that is not a number is null when serialized).
    pub fn from_samples(mission_id: u64, tracks: &Tracks) -> Self {
        let robots = tracks
            .iter()
            .filter(|(_, samples)| !samples.is_empty())
            .map(|(id, samples)| RobotTrack {
                id: id.clone(),
                samples: samples.iter().map(TrackPoint::of).collect(),
            })
            .collect();
        MissionTracks { mission_id, robots }
    }
}

impl TrackPoint {
    /// A mission's track sample as the store keeps it (σ the square roots of the covariance's
    /// diagonal).
    pub fn of(s: &crate::report::TrackSample) -> Self {
        let (ar, cov) = (&s.ar.mean, &s.ar.cov);
        TrackPoint {
            t_s: s.t_ns as f64 * 1e-9,
            path_m: s.path_m,
            truth: Some([s.truth.x_m, s.truth.y_m, s.truth.heading_rad]),
            ar: [ar.x, ar.y, ar.z],
            ar_sigma: [cov[(0, 0)].sqrt(), cov[(1, 1)].sqrt(), cov[(2, 2)].sqrt()],
            br: s.br.map(|b| [b.mean.x, b.mean.y, b.mean.z]),
        }
    }
}

type Reply<T> = tokio::sync::oneshot::Sender<Result<T, StoreError>>;

/// How much of its past the store keeps (`api.keep_missions`, `api.keep_recordings`), applied when
/// a mission ends and when it is set.
#[derive(Debug, Clone, PartialEq)]
pub struct Retention {
    pub keep_missions: usize,
    pub keep_recordings: usize,
    /// The store's own recordings: only files in here are deleted (one named with `--record` is
    /// the user's).
    pub recordings_dir: PathBuf,
}

enum Command {
    Retain(Retention),
    Record(Box<MissionRecord>),
    Tracks(u64, Tracks),
    List(Reply<Vec<MissionRecord>>),
    Mission(u64, Reply<Option<MissionRecord>>),
    ReadTracks(u64, Reply<Option<MissionTracks>>),
    Close(tokio::sync::oneshot::Sender<()>),
}

/// A handle on the open store (cheap to clone; the file stays locked until [`Store::close`]).
#[derive(Clone)]
pub struct Store(Arc<Inner>);

struct Inner {
    path: PathBuf,
    commands: mpsc::Sender<Command>,
    first_id: u64,
    earlier: u64,
    interrupted: u64,
}

impl Store {
    /// `$XDG_DATA_HOME/fleetloc/missions.db`, else `$HOME/.local/share/fleetloc/missions.db`.
    pub fn default_path() -> Result<PathBuf, StoreError> {
        let non_empty = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
        let data = non_empty("XDG_DATA_HOME")
            .filter(|p| p.is_absolute())
            .or_else(|| non_empty("HOME").map(|h| h.join(".local/share")))
            .ok_or(StoreError::NoDefault)?;
        Ok(data.join("fleetloc").join("missions.db"))
    }

    /// Opens the store at `path` (a new one if the file does not exist) and starts its thread.
    /// Blocking: it checks the whole file.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let opened = schema::open(path)?;
        let (tx, rx) = mpsc::channel();
        let worker_path = path.to_owned();
        std::thread::Builder::new()
            .name("fleetloc-store".into())
            .spawn(move || worker(opened.conn, &worker_path, rx))
            .map_err(|e| StoreError::Sqlite {
                path: path.to_owned(),
                detail: format!("starting its thread: {e}"),
            })?;
        if opened.interrupted > 0 {
            tracing::info!(path = %path.display(), missions = opened.interrupted, "missions left running by an earlier process: marked interrupted");
        }
        Ok(Store(Arc::new(Inner {
            path: path.to_owned(),
            commands: tx,
            first_id: opened.last_id + 1,
            earlier: opened.missions,
            interrupted: opened.interrupted,
        })))
    }

    pub fn path(&self) -> &Path {
        &self.0.path
    }

    /// The id the next mission gets: ids go on from the stored ones.
    pub fn first_id(&self) -> u64 {
        self.0.first_id
    }

    /// Missions stored by earlier processes.
    pub fn earlier(&self) -> u64 {
        self.0.earlier
    }

    /// Of those, the ones an earlier process left unfinished (now `interrupted`).
    pub fn interrupted(&self) -> u64 {
        self.0.interrupted
    }

    /// The supervisor's journal: it hands each change to the store's thread (keeping every
    /// finished mission; a server sets `keep_finished` to its retention's).
    pub fn journal(&self) -> Journal {
        Journal { journal: Arc::new(self.clone()), first_id: self.first_id(), keep_finished: usize::MAX }
    }

    fn send(&self, command: Command) -> bool {
        self.0.commands.send(command).is_ok()
    }

    async fn ask<T>(&self, command: impl FnOnce(Reply<T>) -> Command) -> Result<T, StoreError> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let closed = || StoreError::Closed { path: self.0.path.clone() };
        if !self.send(command(tx)) {
            return Err(closed());
        }
        rx.await.map_err(|_| closed())?
    }

    /// Keeps at most what `retention` says from now on, pruning at once.
    pub fn retain(&self, retention: Retention) {
        if !self.send(Command::Retain(retention)) {
            tracing::warn!(path = %self.0.path.display(), "mission store closed: its retention was not set");
        }
    }

    /// Every stored mission, oldest first, without its report.
    pub async fn missions(&self) -> Result<Vec<MissionRecord>, StoreError> {
        self.ask(Command::List).await
    }

    /// One stored mission with its report and scenario.
    pub async fn mission(&self, id: u64) -> Result<Option<MissionRecord>, StoreError> {
        self.ask(|r| Command::Mission(id, r)).await
    }

    /// A stored mission's tracks (`None` if there is no such mission).
    pub async fn tracks(&self, id: u64) -> Result<Option<MissionTracks>, StoreError> {
        self.ask(|r| Command::ReadTracks(id, r)).await
    }

    /// Waits for every write asked so far, then closes the file (later writes are dropped,
    /// with a warning).
    pub async fn close(&self) {
        let (tx, rx) = tokio::sync::oneshot::channel();
        if self.send(Command::Close(tx)) {
            let _ = rx.await;
        }
    }
}

impl MissionJournal for Store {
    fn record(&self, record: &MissionRecord) {
        if !self.send(Command::Record(Box::new(record.clone()))) {
            tracing::warn!(path = %self.0.path.display(), mission = record.id, "mission store closed: a state change was not saved");
        }
    }

    fn tracks(&self, mission: u64, tracks: Tracks) {
        if !self.send(Command::Tracks(mission, tracks)) {
            tracing::warn!(path = %self.0.path.display(), mission, "mission store closed: the tracks were not saved");
        }
    }
}

/// The store's thread: every command in the order sent, until `Close` (or every handle is gone).
fn worker(mut conn: rusqlite::Connection, path: &Path, commands: mpsc::Receiver<Command>) {
    let failed = |e: rusqlite::Error| StoreError::Sqlite { path: path.to_owned(), detail: e.to_string() };
    let mut retention: Option<Retention> = None;
    for command in commands {
        match command {
            Command::Retain(r) => {
                prune(&mut conn, path, &r);
                retention = Some(r);
            }
            Command::Record(record) => {
                if let Err(e) = rows::save_record(&conn, &record) {
                    // Data lost: the mission's state or report is not in the file.
                    tracing::error!(path = %path.display(), mission = record.id, %e, "could not save the mission");
                }
                if let (true, Some(r)) = (record.state.is_finished(), &retention) {
                    prune(&mut conn, path, r);
                }
            }
            Command::Tracks(id, tracks) => {
                let began = std::time::Instant::now();
                match rows::save_tracks(&mut conn, id, &tracks) {
                    Ok(rows) => tracing::debug!(
                        mission = id,
                        rows,
                        write_ms = began.elapsed().as_secs_f64() * 1e3,
                        "tracks saved"
                    ),
                    Err(e) => {
                        tracing::error!(path = %path.display(), mission = id, %e, "could not save the tracks")
                    }
                }
            }
            Command::List(reply) => {
                let _ = reply.send(rows::list(&conn).map_err(failed));
            }
            Command::Mission(id, reply) => {
                let _ = reply.send(rows::mission(&conn, id).map_err(failed));
            }
            Command::ReadTracks(id, reply) => {
                let _ = reply.send(rows::tracks(&conn, id).map_err(failed));
            }
            Command::Close(done) => {
                if let Err((_, e)) = conn.close() {
                    tracing::warn!(path = %path.display(), %e, "closing the mission store");
                }
                let _ = done.send(());
                return;
            }
        }
    }
}

/// The name of a mission's recording in the store's `recordings/` directory (`{id}`: its id).
pub const RECORDING_NAME: &str = "mission-{id}.mcap";

/// Mission `id`'s recording `file` if it is the store's own — `recordings/mission-<id>.mcap`, as
/// the API names them — and still there; a file named with `--record` is the user's.
fn own_recording(own_dir: &Path, id: u64, file: Option<&str>) -> Option<PathBuf> {
    let resolved = Path::new(file?).canonicalize().ok()?;
    let name = RECORDING_NAME.replace("{id}", &id.to_string());
    (resolved.parent() == Some(own_dir) && resolved.file_name() == Some(std::ffi::OsStr::new(&name)))
        .then_some(resolved)
}

/// Applies `r`: of the finished missions, newest first, those beyond `keep_missions` go with
/// their tracks; of the store's own recordings, those beyond `keep_recordings` (and a deleted
/// mission's) are deleted. Files go first: a mission whose file could not be deleted keeps its
/// row, and both are tried again at the next prune.
fn prune(conn: &mut rusqlite::Connection, path: &Path, r: &Retention) {
    let failed =
        |e: rusqlite::Error| tracing::error!(path = %path.display(), %e, "could not prune the mission store");
    let finished = match rows::finished(conn) {
        Ok(f) => f,
        Err(e) => return failed(e),
    };
    let own_dir = r.recordings_dir.canonicalize().ok();
    let (mut doomed, mut recorded) = (Vec::new(), 0);
    for (i, (id, file)) in finished.iter().enumerate() {
        let beyond = i >= r.keep_missions;
        if let Some(own) = own_dir.as_deref().and_then(|d| own_recording(d, *id, file.as_deref())) {
            recorded += 1;
            if beyond || recorded > r.keep_recordings {
                match std::fs::remove_file(&own) {
                    Ok(()) => {
                        tracing::info!(file = %own.display(), keep = r.keep_recordings, "older recording deleted (api.keep_recordings)")
                    }
                    Err(e) => {
                        tracing::warn!(file = %own.display(), %e, "could not delete an older recording: tried again at the next prune");
                        continue;
                    }
                }
            }
        }
        if beyond {
            doomed.push(*id);
        }
    }
    if doomed.is_empty() {
        return;
    }
    match rows::delete_missions(conn, &doomed) {
        Ok(()) => {
            tracing::info!(path = %path.display(), missions = ?doomed, keep = r.keep_missions, "older missions deleted (api.keep_missions)")
        }
        Err(e) => failed(e),
    }
}
