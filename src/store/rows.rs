//! Missions and tracks to rows and back (run on the store's thread only).

use std::sync::Arc;

use rusqlite::{params, Connection, OptionalExtension, Row};

use super::{MissionTracks, RobotTrack, TrackPoint};
use crate::actors::supervisor::{MissionRecord, MissionState, RobotInfo, Tracks};
use crate::config::{ApiConfig, Config};
use crate::report::Report;

/// A value SQLite cannot hold as text.
fn json_error(e: serde_json::Error) -> rusqlite::Error {
    rusqlite::Error::ToSqlConversionFailure(Box::new(e))
}

/// Inserts a mission or updates its state, times, error and report (a report, once there, is
/// kept: later updates without one do not erase it).
pub fn save_record(conn: &Connection, m: &MissionRecord) -> rusqlite::Result<()> {
    let robots = serde_json::to_string(&m.robots).map_err(json_error)?;
    let scenario_json = match &m.config {
        Some(config) => {
            // The `api` table can hold the tokens: the store never keeps it.
            let mut config = (**config).clone();
            config.api = ApiConfig::default();
            serde_json::to_string(&config).map_err(json_error)?
        }
        None => "null".to_owned(),
    };
    let report = m.report.as_ref().map(serde_json::to_string).transpose().map_err(json_error)?;
    conn.execute(
        "INSERT INTO missions (id, scenario, seed, duration_s, time_scale, state, robots, started_unix_ms,
             finished_unix_ms, elapsed_s, stop_requested, error, scenario_json, report, recording)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)
         ON CONFLICT (id) DO UPDATE SET state = excluded.state, finished_unix_ms = excluded.finished_unix_ms,
             elapsed_s = excluded.elapsed_s, stop_requested = excluded.stop_requested, error = excluded.error,
             report = COALESCE(excluded.report, missions.report)",
        params![
            m.id as i64,
            m.scenario,
            // (u64 seeds beyond i64 are kept bit for bit)
            m.seed as i64,
            m.duration_s,
            m.time_scale,
            m.state.as_str(),
            robots,
            m.started_unix_ms as i64,
            m.finished_unix_ms.map(|t| t as i64),
            m.elapsed_s,
            m.stop_requested,
            m.error,
            scenario_json,
            report,
            m.recording,
        ],
    )?;
    Ok(())
}

/// Replaces a mission's tracks, in one transaction; returns the rows written.
pub fn save_tracks(conn: &mut Connection, mission: u64, tracks: &Tracks) -> rusqlite::Result<usize> {
    let tx = conn.transaction()?;
    tx.execute("DELETE FROM tracks WHERE mission = ?1", [mission as i64])?;
    let mut rows = 0;
    {
        let mut insert = tx.prepare(
            "INSERT OR REPLACE INTO tracks VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
        )?;
        for (robot, samples) in tracks {
            for s in samples {
                // (the point as served; the stamp kept exact, in ns)
                let p = TrackPoint::of(s);
                let (truth, br) = (p.truth.unwrap_or([f64::NAN; 3]), p.br);
                insert.execute(params![
                    mission as i64,
                    robot,
                    s.t_ns,
                    p.path_m,
                    truth[0],
                    truth[1],
                    truth[2],
                    p.ar[0],
                    p.ar[1],
                    p.ar[2],
                    p.ar_sigma[0],
                    p.ar_sigma[1],
                    p.ar_sigma[2],
                    br.map(|b| b[0]),
                    br.map(|b| b[1]),
                    br.map(|b| b[2]),
                ])?;
                rows += 1;
            }
        }
    }
    tx.commit()?;
    Ok(rows)
}

const COLUMNS: &str = "id, scenario, seed, duration_s, time_scale, state, robots, started_unix_ms, \
                       finished_unix_ms, elapsed_s, stop_requested, error, recording";

fn conversion(column: usize, e: serde_json::Error) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(column, rusqlite::types::Type::Text, Box::new(e))
}

fn record_of(row: &Row) -> rusqlite::Result<MissionRecord> {
    let state: String = row.get(5)?;
    let state: MissionState =
        serde_json::from_value(serde_json::Value::String(state)).map_err(|e| conversion(5, e))?;
    let robots: String = row.get(6)?;
    let robots: Vec<RobotInfo> = serde_json::from_str(&robots).map_err(|e| conversion(6, e))?;
    Ok(MissionRecord {
        id: row.get::<_, i64>(0)? as u64,
        scenario: row.get(1)?,
        seed: row.get::<_, i64>(2)? as u64,
        duration_s: row.get(3)?,
        time_scale: row.get(4)?,
        state,
        robots,
        started_unix_ms: row.get::<_, i64>(7)? as u64,
        finished_unix_ms: row.get::<_, Option<i64>>(8)?.map(|t| t as u64),
        elapsed_s: row.get(9)?,
        stop_requested: row.get(10)?,
        error: row.get(11)?,
        recording: row.get(12)?,
        report: None,
        config: None,
        map: None,
        actor: None,
        latency: None,
    })
}

/// Every mission, oldest first, without reports.
pub fn list(conn: &Connection) -> rusqlite::Result<Vec<MissionRecord>> {
    let mut stmt = conn.prepare(&format!("SELECT {COLUMNS} FROM missions ORDER BY id"))?;
    let rows = stmt.query_map([], record_of)?;
    rows.collect()
}

/// One mission with its report and its scenario (`config` is `None` for a scenario this
/// version's schema no longer reads: the mission is still served, without its map).
pub fn mission(conn: &Connection, id: u64) -> rusqlite::Result<Option<MissionRecord>> {
    let found = conn
        .query_row(
            &format!("SELECT {COLUMNS}, scenario_json, report FROM missions WHERE id = ?1"),
            [id as i64],
            |row| {
                let mut record = record_of(row)?;
                let scenario: String = row.get(13)?;
                record.config = serde_json::from_str::<Config>(&scenario).ok().map(Arc::new);
                let report: Option<String> = row.get(14)?;
                record.report = report
                    .map(|r| serde_json::from_str::<Report>(&r))
                    .transpose()
                    .map_err(|e| conversion(14, e))?;
                Ok(record)
            },
        )
        .optional()?;
    Ok(found)
}

/// A mission's tracks by robot, `None` if there is no such mission.
pub fn tracks(conn: &Connection, id: u64) -> rusqlite::Result<Option<MissionTracks>> {
    let exists: Option<i64> =
        conn.query_row("SELECT id FROM missions WHERE id = ?1", [id as i64], |r| r.get(0)).optional()?;
    if exists.is_none() {
        return Ok(None);
    }
    let mut stmt = conn.prepare(
        "SELECT robot, t_ns, path_m, truth_x, truth_y, truth_heading, ar_x, ar_y, ar_heading,
                ar_sigma_x, ar_sigma_y, ar_sigma_heading, br_x, br_y, br_heading
         FROM tracks WHERE mission = ?1 ORDER BY robot, t_ns",
    )?;
    let mut robots: Vec<RobotTrack> = Vec::new();
    let mut rows = stmt.query([id as i64])?;
    while let Some(row) = rows.next()? {
        // NULL is a value that was not a number (SQLite keeps no NaN).
        let num =
            |i: usize| -> rusqlite::Result<f64> { Ok(row.get::<_, Option<f64>>(i)?.unwrap_or(f64::NAN)) };
        let triple = |i: usize| -> rusqlite::Result<[f64; 3]> { Ok([num(i)?, num(i + 1)?, num(i + 2)?]) };
        let present = |i: usize| -> rusqlite::Result<bool> { Ok(row.get::<_, Option<f64>>(i)?.is_some()) };
        let robot: String = row.get(0)?;
        let point = TrackPoint {
            t_s: row.get::<_, i64>(1)? as f64 * 1e-9,
            path_m: num(2)?,
            truth: if present(3)? { Some(triple(3)?) } else { None },
            ar: triple(6)?,
            ar_sigma: triple(9)?,
            br: if present(12)? { Some(triple(12)?) } else { None },
        };
        match robots.last_mut() {
            Some(r) if r.id == robot => r.samples.push(point),
            _ => robots.push(RobotTrack { id: robot, samples: vec![point] }),
        }
    }
    Ok(Some(MissionTracks { mission_id: id, robots }))
}

/// The states a mission ends in, as an SQL list: `('done', 'failed', 'interrupted')`.
pub fn finished_states_sql() -> String {
    let states: Vec<String> = MissionState::FINISHED.iter().map(|s| format!("'{}'", s.as_str())).collect();
    format!("({})", states.join(", "))
}

/// The finished missions, newest first, with the recordings they name (running missions are
/// never pruned).
pub fn finished(conn: &Connection) -> rusqlite::Result<Vec<(u64, Option<String>)>> {
    let mut stmt = conn.prepare(&format!(
        "SELECT id, recording FROM missions WHERE state IN {} ORDER BY id DESC",
        finished_states_sql()
    ))?;
    let rows = stmt.query_map([], |row| Ok((row.get::<_, i64>(0)? as u64, row.get(1)?)))?;
    rows.collect()
}

/// Deletes missions with their tracks, in one transaction.
pub fn delete_missions(conn: &mut Connection, ids: &[u64]) -> rusqlite::Result<()> {
    let tx = conn.transaction()?;
    for id in ids {
        tx.execute("DELETE FROM tracks WHERE mission = ?1", [*id as i64])?;
        tx.execute("DELETE FROM missions WHERE id = ?1", [*id as i64])?;
    }
    tx.commit()
}
