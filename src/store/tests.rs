//! The store on real files: round trips, restarts, the migration from the previous schema, and
//! the files it refuses (not ours, damaged, newer, in use) with what to do.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Matrix3, Vector3};

use super::schema::{self, APPLICATION_ID, MIGRATIONS, VERSION};
use super::{Store, StoreError};
use crate::actors::supervisor::{MissionJournal, MissionRecord, MissionState, RobotInfo};
use crate::config::{Config, Platform, Role};
use crate::model::belief::Belief;
use crate::model::pose::Pose2;
use crate::report::TrackSample;

/// A fresh directory for one test.
fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fleetloc-store-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn record(id: u64, state: MissionState) -> MissionRecord {
    let mut config = Config::embedded_default().unwrap();
    config.api.token = Some("secret-token-never-stored".into());
    MissionRecord {
        id,
        scenario: "paper".into(),
        seed: u64::MAX - 1,
        duration_s: 60.0,
        time_scale: 1.0,
        state,
        robots: vec![RobotInfo { id: "leader".into(), role: Role::Leader, platform: Platform::Pioneer3At }],
        started_unix_ms: 1_700_000_000_000,
        finished_unix_ms: state.is_finished().then_some(1_700_000_060_000),
        elapsed_s: 12.5,
        stop_requested: false,
        error: None,
        recording: Some("/var/lib/fleetloc/recordings/mission-1.mcap".into()),
        report: None,
        config: Some(Arc::new(config)),
        map: None,
        actor: None,
        latency: None,
    }
}

fn sample(t_s: f64, with_br: bool) -> TrackSample {
    let cov = Matrix3::from_diagonal(&Vector3::new(0.0004, 0.0009, f64::NAN));
    TrackSample {
        t_ns: (t_s * 1e9) as i64,
        path_m: t_s * 0.1,
        truth: Pose2::new(1.0 + t_s, 2.0, 0.5),
        ar: Belief { mean: Vector3::new(1.01 + t_s, 2.0, 0.5), cov },
        br: with_br.then(|| Belief { mean: Vector3::new(1.2 + t_s, 2.1, 0.4), cov }),
    }
}

fn open(path: &Path) -> Store {
    Store::open(path).unwrap_or_else(|e| panic!("{e}"))
}

#[tokio::test]
async fn missions_reports_and_tracks_survive_a_restart_and_ids_go_on() {
    let path = dir("restart").join("missions.db");
    let store = open(&path);
    assert_eq!((store.first_id(), store.earlier()), (1, 0));
    store.record(&record(1, MissionState::Pending));
    store.record(&record(1, MissionState::Running));
    let tracks = BTreeMap::from([
        ("leader".to_owned(), vec![sample(1.0, true), sample(1.1, true)]),
        ("amigo-1".to_owned(), vec![sample(1.05, false)]),
    ]);
    MissionJournal::tracks(&store, 1, tracks.clone());
    let report = crate::report::MissionOutcome {
        robots: vec![("leader".into(), "leader".into())],
        tracks: BTreeMap::from([(
            "leader".to_owned(),
            (0..40).map(|k| sample(k as f64 * 0.5, true)).collect(),
        )]),
        ..Default::default()
    }
    .report();
    assert!(!report.robots[0].points.is_empty());
    store.record(&MissionRecord { report: Some(report.clone()), ..record(1, MissionState::Done) });
    // A later update without the report keeps it.
    store.record(&record(1, MissionState::Done));
    store.close().await;

    let store = open(&path);
    assert_eq!((store.first_id(), store.earlier(), store.interrupted()), (2, 1, 0));
    let listed = store.missions().await.unwrap();
    assert_eq!(listed.len(), 1);
    let m = &listed[0];
    assert_eq!((m.id, m.state, m.seed, m.elapsed_s), (1, MissionState::Done, u64::MAX - 1, 12.5));
    assert_eq!(m.robots, record(1, MissionState::Done).robots);
    assert!(m.report.is_none(), "the list leaves reports out");
    let one = store.mission(1).await.unwrap().unwrap();
    assert_eq!(one.report.as_ref(), Some(&report));
    let config = one.config.expect("the scenario is kept");
    assert_eq!(config.api.token, None, "the api table (tokens) is never stored");
    assert_eq!(config.robots.len(), 4);
    assert!(store.mission(2).await.unwrap().is_none());

    let t = store.tracks(1).await.unwrap().unwrap();
    let ids: Vec<&str> = t.robots.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, ["amigo-1", "leader"]);
    let leader = &t.robots[1].samples;
    assert_eq!(leader.len(), 2);
    let p = leader[0];
    assert!((p.t_s - 1.0).abs() < 1e-9 && (p.path_m - 0.1).abs() < 1e-12, "{p:?}");
    assert_eq!(p.truth, Some([2.0, 2.0, 0.5]));
    assert_eq!(p.ar[..2], [2.01, 2.0]);
    assert!((p.ar_sigma[0] - 0.02).abs() < 1e-12 && (p.ar_sigma[1] - 0.03).abs() < 1e-12);
    assert!(p.ar_sigma[2].is_nan(), "NaN is kept as null, served as null");
    assert_eq!(p.br.map(|b| b[0]), Some(2.2));
    assert_eq!(t.robots[0].samples[0].br, None);
    let json = serde_json::to_value(&t).unwrap();
    assert!(json["robots"][1]["samples"][0]["ar_sigma"][2].is_null(), "{json}");
    // A running mission's tracks, served from the mission itself, read as the stored ones do.
    let live = serde_json::to_value(super::MissionTracks::from_samples(1, &tracks)).unwrap();
    assert_eq!(live, json);
    assert!(store.tracks(7).await.unwrap().is_none());
    store.close().await;
}

#[tokio::test]
async fn a_mission_left_running_is_interrupted_never_running() {
    let path = dir("interrupted").join("missions.db");
    let store = open(&path);
    store.record(&record(1, MissionState::Done));
    store.record(&record(2, MissionState::Running));
    // No close: the process died (the thread ends with the last handle; the rows are written).
    store.missions().await.unwrap();
    drop(store);
    let store = open(&path);
    assert_eq!((store.first_id(), store.earlier(), store.interrupted()), (3, 2, 1));
    let listed = store.missions().await.unwrap();
    assert_eq!(listed[0].state, MissionState::Done);
    assert_eq!(listed[1].state, MissionState::Interrupted);
    assert_eq!(listed[1].error.as_deref(), Some("fleetloc stopped while the mission was running"));
    // Finished is finished: its tracks are served, empty.
    assert!(store.tracks(2).await.unwrap().unwrap().robots.is_empty());
    store.close().await;
    assert_eq!(open(&path).interrupted(), 0, "marked once");
}

#[tokio::test]
async fn a_store_of_the_previous_version_is_migrated_with_its_missions() {
    let path = dir("migrate").join("missions.db");
    {
        // Version 1, as the first release wrote it.
        let conn = rusqlite::Connection::open(&path).unwrap();
        schema::migrate(&conn, 0, 1).unwrap();
        conn.execute(
            "INSERT INTO missions VALUES (4, 'paper', 7, 60.0, 1.0, 'done', '[]', 1, 2, 60.0, 0, NULL, 'null', NULL)",
            [],
        )
        .unwrap();
        let v: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap();
        assert_eq!(v, 1);
    }
    let store = open(&path);
    assert_eq!((store.first_id(), store.earlier()), (5, 1));
    let m = store.mission(4).await.unwrap().unwrap();
    assert_eq!((m.state, m.seed), (MissionState::Done, 7));
    assert!(m.config.is_none(), "a scenario that does not read is left out, the mission is not");
    assert_eq!(m.recording, None, "missions from before recordings were not recorded");
    assert!(store.tracks(4).await.unwrap().unwrap().robots.is_empty(), "the tracks table is there");
    store.close().await;
    let conn = rusqlite::Connection::open(&path).unwrap();
    let (v, app): (i64, i32) = conn
        .query_row(
            "SELECT user_version, application_id FROM pragma_user_version, pragma_application_id",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert_eq!((v, app), (VERSION, APPLICATION_ID));
    assert_eq!(VERSION as usize, MIGRATIONS.len());
}

fn refused(path: &Path) -> StoreError {
    match Store::open(path) {
        Ok(_) => panic!("{} was opened", path.display()),
        Err(e) => {
            let message = e.to_string();
            assert!(message.contains(&path.display().to_string()), "names the file: {message}");
            assert!(message.contains("--db"), "says what to do: {message}");
            e
        }
    }
}

#[tokio::test]
async fn files_it_cannot_use_are_refused_at_open_naming_them() {
    let d = dir("refused");
    let garbage = d.join("garbage.db");
    std::fs::write(
        &garbage,
        b"this is not a database, it is a text file that someone named .db\n".repeat(100),
    )
    .unwrap();
    assert!(matches!(refused(&garbage), StoreError::NotOurs { .. }));

    let other = d.join("other.db");
    let conn = rusqlite::Connection::open(&other).unwrap();
    conn.execute_batch("CREATE TABLE notes (text TEXT)").unwrap();
    drop(conn);
    assert!(matches!(refused(&other), StoreError::NotOurs { .. }));

    let newer = d.join("newer.db");
    let conn = rusqlite::Connection::open(&newer).unwrap();
    schema::migrate(&conn, 0, VERSION).unwrap();
    conn.execute_batch(&format!("PRAGMA user_version = {}", VERSION + 1)).unwrap();
    drop(conn);
    let e = refused(&newer);
    assert_eq!(e, StoreError::Newer { path: newer.clone(), found: VERSION + 1, known: VERSION });

    // A store damaged inside: its pages overwritten past the header.
    let damaged = d.join("damaged.db");
    let store = open(&damaged);
    for id in 1..=200 {
        store.record(&record(id, MissionState::Done));
    }
    store.close().await;
    let mut bytes = std::fs::read(&damaged).unwrap();
    assert!(bytes.len() > 16_384, "{} bytes", bytes.len());
    for b in &mut bytes[4096..12_288] {
        *b = 0x5a;
    }
    std::fs::write(&damaged, bytes).unwrap();
    assert!(matches!(refused(&damaged), StoreError::Corrupt { .. } | StoreError::NotOurs { .. }));

    // In use: by another store (another fleetloc), and by another program's transaction.
    let busy = d.join("busy.db");
    let first = open(&busy);
    assert_eq!(refused(&busy), StoreError::Locked { path: busy.clone() });
    first.close().await;
    let conn = rusqlite::Connection::open(&busy).unwrap();
    conn.execute_batch("BEGIN EXCLUSIVE").unwrap();
    assert_eq!(refused(&busy), StoreError::Locked { path: busy.clone() });
    conn.execute_batch("ROLLBACK").unwrap();
    drop(conn);
    open(&busy).close().await;

    let missing_dir = d.join("no-such-dir").join("missions.db");
    assert!(matches!(refused(&missing_dir), StoreError::Open { .. }));
}

#[test]
fn the_default_lives_in_the_xdg_data_directory() {
    let p = Store::default_path().unwrap();
    assert!(p.ends_with("fleetloc/missions.db"), "{}", p.display());
}

/// The newest finished missions are kept with their tracks, the older ones go; of the store's own
/// recordings (`recordings/mission-<id>.mcap`) the newest are kept and the older ones deleted. A
/// running mission is never pruned; a file the user named (elsewhere, or in `recordings/` under
/// another name) is never deleted nor counted.
#[tokio::test]
async fn retention_keeps_the_newest_missions_and_deletes_only_its_own_older_recordings() {
    use super::Retention;
    let d = dir("retention");
    let recordings = d.join("recordings");
    std::fs::create_dir_all(&recordings).unwrap();
    let (users, users_inside) = (d.join("my-run.mcap"), recordings.join("custom.mcap"));
    for f in [&users, &users_inside] {
        std::fs::write(f, b"the user's").unwrap();
    }
    let store = open(&d.join("missions.db"));
    let file = |id: u64| recordings.join(format!("mission-{id}.mcap"));
    let recorded = |id: u64, state: MissionState, path: Option<&Path>| {
        let mut r = record(id, state);
        r.recording = path.map(|p| p.display().to_string());
        r
    };
    for id in 1..=6 {
        let path = match id {
            2 => Some(users.clone()),
            4 => None,
            5 => Some(users_inside.clone()),
            _ => {
                std::fs::write(file(id), b"mcap").unwrap();
                Some(file(id))
            }
        };
        let state = if id == 6 { MissionState::Running } else { MissionState::Done };
        store.record(&recorded(id, state, path.as_deref()));
        MissionJournal::tracks(&store, id, BTreeMap::from([("leader".to_owned(), vec![sample(1.0, false)])]));
    }
    store.retain(Retention { keep_missions: 3, keep_recordings: 1, recordings_dir: recordings.clone() });
    let ids = async || store.missions().await.unwrap().iter().map(|m| m.id).collect::<Vec<u64>>();
    assert_eq!(ids().await, [3, 4, 5, 6], "the newest three finished, and the running one");
    assert!(store.tracks(1).await.unwrap().is_none(), "mission 1 went with its tracks");
    assert_eq!(store.tracks(3).await.unwrap().unwrap().robots.len(), 1);
    assert!(file(3).exists(), "the newest of its own recordings is kept (5's is the user's)");
    assert!(!file(1).exists(), "an older one of its own goes");
    assert!(users.exists() && users_inside.exists(), "a file the user named is never deleted");
    assert!(file(6).exists(), "nor a running mission's");
    // A mission ending prunes again: 7 ends, so 3 goes, and its recording with it.
    std::fs::write(file(7), b"mcap").unwrap();
    store.record(&recorded(7, MissionState::Done, Some(&file(7))));
    assert_eq!(ids().await, [4, 5, 6, 7]);
    assert!(file(7).exists() && !file(3).exists());
    store.close().await;
}
