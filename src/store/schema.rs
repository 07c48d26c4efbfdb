//! The store's file: opening it (and refusing, with what to do, a file that is not ours, damaged,
//! of a newer version or in use), its schema versions (`PRAGMA user_version`) and the migrations
//! between them.

use std::path::Path;

use rusqlite::{Connection, ErrorCode};

use super::StoreError;

/// `PRAGMA application_id` of a fleetloc store ("FLOC"): tells our file from another program's.
pub const APPLICATION_ID: i32 = 0x464C_4F43;

/// Each step takes the schema from version `i` to `i + 1`; the schema's version is their count.
/// Append, never edit: a released step has built files that are out there.
pub const MIGRATIONS: &[&str] = &[
    // 1: missions, with their scenario (its `api` table left out: it can hold tokens) and report.
    "CREATE TABLE missions (
        id INTEGER PRIMARY KEY,
        scenario TEXT NOT NULL,
        seed INTEGER NOT NULL,
        duration_s REAL NOT NULL,
        time_scale REAL NOT NULL,
        state TEXT NOT NULL,
        robots TEXT NOT NULL,
        started_unix_ms INTEGER NOT NULL,
        finished_unix_ms INTEGER,
        elapsed_s REAL NOT NULL,
        stop_requested INTEGER NOT NULL,
        error TEXT,
        scenario_json TEXT NOT NULL,
        report TEXT
    ) STRICT;",
    // 2: every robot's track (the FLEETLOC_TRACKS_CSV columns), a row per recorded sample.
    "CREATE TABLE tracks (
        mission INTEGER NOT NULL REFERENCES missions(id),
        robot TEXT NOT NULL,
        t_ns INTEGER NOT NULL,
        path_m REAL,
        truth_x REAL, truth_y REAL, truth_heading REAL,
        ar_x REAL, ar_y REAL, ar_heading REAL,
        ar_sigma_x REAL, ar_sigma_y REAL, ar_sigma_heading REAL,
        br_x REAL, br_y REAL, br_heading REAL,
        PRIMARY KEY (mission, robot, t_ns)
    ) STRICT, WITHOUT ROWID;",
    // 3: the MCAP file a mission was recorded to, known from its start (a mission its process
    // died in keeps it: the file is readable up to its last second).
    "ALTER TABLE missions ADD COLUMN recording TEXT;",
];

/// The schema version this build writes.
pub const VERSION: i64 = MIGRATIONS.len() as i64;

/// How long opening waits for another connection's lock before calling the file in use.
const BUSY_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(500);

/// What [`open`] found.
pub struct Opened {
    pub conn: Connection,
    /// Missions left unfinished by an earlier process, now `interrupted`.
    pub interrupted: u64,
    /// The highest mission id in the file (0 for none).
    pub last_id: u64,
    /// Missions in the file.
    pub missions: u64,
}

/// Opens (creating it if missing) and migrates the store at `path`, marks the missions an
/// earlier process left running as interrupted, and keeps the file locked for this process.
pub fn open(path: &Path) -> Result<Opened, StoreError> {
    let conn = Connection::open(path).map_err(|e| classify(path, e))?;
    conn.busy_timeout(BUSY_TIMEOUT).map_err(|e| classify(path, e))?;
    // One process at a time: the lock taken by the first write below is kept until we close,
    // so that a second fleetloc on the same file fails at its start, not at its first write.
    let _: String =
        conn.query_row("PRAGMA locking_mode = EXCLUSIVE", [], |r| r.get(0)).map_err(|e| classify(path, e))?;
    // The first read of the file: a file that is not SQLite fails here.
    let (app_id, version): (i32, i64) = conn
        .query_row(
            "SELECT application_id, user_version FROM pragma_application_id, pragma_user_version",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .map_err(|e| classify(path, e))?;
    let tables: i64 = conn
        .query_row("SELECT count(*) FROM sqlite_schema", [], |r| r.get(0))
        .map_err(|e| classify(path, e))?;
    if app_id != APPLICATION_ID && (app_id != 0 || version != 0 || tables != 0) {
        return Err(StoreError::NotOurs {
            path: path.to_owned(),
            detail: format!(
                "an SQLite database of another program (application id {app_id:#x}, {tables} schema entries)"
            ),
        });
    }
    if version > VERSION {
        return Err(StoreError::Newer { path: path.to_owned(), found: version, known: VERSION });
    }
    let check: String =
        conn.query_row("PRAGMA quick_check", [], |r| r.get(0)).map_err(|e| classify(path, e))?;
    if check != "ok" {
        return Err(StoreError::Corrupt { path: path.to_owned(), detail: check });
    }
    let _: String =
        conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0)).map_err(|e| classify(path, e))?;
    conn.execute_batch("PRAGMA synchronous = NORMAL; PRAGMA foreign_keys = ON;")
        .map_err(|e| classify(path, e))?;
    migrate(&conn, version, VERSION).map_err(|e| classify(path, e))?;
    let interrupted = conn
        .execute(
            &format!(
                "UPDATE missions SET state = 'interrupted',
                    error = COALESCE(error, 'fleetloc stopped while the mission was ' || state)
                 WHERE state NOT IN {}",
                super::rows::finished_states_sql()
            ),
            [],
        )
        .map_err(|e| classify(path, e))? as u64;
    let (last_id, missions): (i64, i64) = conn
        .query_row("SELECT COALESCE(MAX(id), 0), count(*) FROM missions", [], |r| Ok((r.get(0)?, r.get(1)?)))
        .map_err(|e| classify(path, e))?;
    Ok(Opened { conn, interrupted, last_id: last_id.max(0) as u64, missions: missions.max(0) as u64 })
}

/// Applies the migrations from version `from` to `to` in one transaction (all or none).
pub fn migrate(conn: &Connection, from: i64, to: i64) -> rusqlite::Result<()> {
    conn.execute_batch("BEGIN IMMEDIATE")?;
    let steps = (from.max(0) as usize)..(to.max(0) as usize).min(MIGRATIONS.len());
    let result = steps.clone().try_for_each(|i| conn.execute_batch(MIGRATIONS[i])).and_then(|()| {
        conn.execute_batch(&format!("PRAGMA application_id = {APPLICATION_ID}; PRAGMA user_version = {to};"))
    });
    match result {
        Ok(()) => conn.execute_batch("COMMIT"),
        Err(e) => {
            let _ = conn.execute_batch("ROLLBACK");
            Err(e)
        }
    }
}

/// An SQLite error at opening, as what it means for the operator.
pub fn classify(path: &Path, e: rusqlite::Error) -> StoreError {
    let path = path.to_owned();
    match e.sqlite_error_code() {
        Some(ErrorCode::NotADatabase) => StoreError::NotOurs {
            path,
            detail: "not an SQLite database (SQLite: file is not a database)".into(),
        },
        Some(ErrorCode::DatabaseCorrupt) => StoreError::Corrupt { path, detail: e.to_string() },
        Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked) => StoreError::Locked { path },
        Some(ErrorCode::CannotOpen | ErrorCode::ReadOnly | ErrorCode::PermissionDenied) => {
            StoreError::Open { path, detail: e.to_string() }
        }
        _ => StoreError::Sqlite { path, detail: e.to_string() },
    }
}
