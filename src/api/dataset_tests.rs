//! A recorded dataset replayed as a mission through the API (`POST /api/replays/mrclam`): it runs
//! under the supervisor, streams its robots' poses with the dataset's ground truth, is scored as
//! `fleetloc replay mrclam` scores it — the same estimates, paced or not — and can be stopped; and
//! what is refused. Reads UTIAS MRCLAM Dataset 6 (see `locate_dataset6`).
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use axum::http::StatusCode;
use serde_json::json;

use super::devices::DevicePolicy;
use super::tests::{app_with, get, options, post_json, wait_state, App, TOKEN};
use super::ApiOptions;
use crate::config::replay::{Protocol, ReplayConfig};
use crate::config::ApiConfig;
use crate::eval::run::{run_mrclam, MrclamOptions, WindowLength};

fn dataset6() -> PathBuf {
    let project = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = crate::drivers::recorded::mrclam::locate_dataset6(project)
        .unwrap_or_else(|tried| panic!("MRCLAM Dataset 6 not found in {tried:?}: set FLEETLOC_MRCLAM_DIR"));
    std::fs::canonicalize(dir).unwrap()
}

/// The API with the dataset's parent directory as its one media directory.
async fn app_serving(dataset: &std::path::Path) -> App {
    let api = ApiConfig { media_dirs: vec![dataset.parent().unwrap().to_owned()], ..ApiConfig::default() };
    app_with(ApiOptions { devices: DevicePolicy::new(&api, None).unwrap(), ..options(true) }).await
}

const REPLAYS: &str = "/api/replays/mrclam";

#[tokio::test(start_paused = true)]
async fn a_dataset_replay_is_a_mission_scored_as_the_command_line_scores_it() {
    let dataset = dataset6();
    let app = app_serving(&dataset).await;
    let start = json!({"dataset": dataset, "protocol": "leader", "window_s": 40, "time_scale": 20});
    let r = post_json(&app, REPLAYS, Some(TOKEN), start).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let m = r.json();
    let id = m["id"].as_u64().unwrap();
    assert_eq!(m["scenario"], "MRCLAM Dataset6 (leader)");
    assert_eq!(m["duration_s"], 40.0);
    let robots = m["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 5);
    assert_eq!((robots[0]["id"].as_str(), robots[0]["role"].as_str()), (Some("robot1"), Some("leader")));
    assert_eq!(robots[4]["role"], "member");
    // The dataset's 15 landmarks on the map, inside its arena.
    let map = &m["map"];
    assert_eq!(map["landmarks"].as_array().unwrap().len(), 15, "{map}");
    let [x0, y0, x1, y1] = [0, 1, 2, 3].map(|i| map["arena"][i].as_f64().unwrap());
    for l in map["landmarks"].as_array().unwrap() {
        let (x, y) = (l["x_m"].as_f64().unwrap(), l["y_m"].as_f64().unwrap());
        assert!(x > x0 && x < x1 && y > y0 && y < y1, "{l} outside {:?}", [x0, y0, x1, y1]);
    }
    // Another start while it runs is refused.
    let again = json!({"dataset": dataset, "protocol": "colo"});
    assert_eq!(post_json(&app, REPLAYS, Some(TOKEN), again).await.status, StatusCode::CONFLICT);

    let done = wait_state(&app, id, |s| s == "done").await;
    let report = &done["report"];
    let scores = &report["dataset"];
    assert_eq!(scores["protocol"], "leader");
    assert!((scores["window_s"].as_f64().unwrap() - 40.0).abs() < 0.1, "{}", scores["window_s"]);
    // The leader, fixed by the landmarks, is localized to decimetres.
    let leader = &scores["robots"][0]["score"]["estimate"]["position_rmse_m"];
    assert!(leader.as_f64().unwrap() < 0.3, "leader RMSE {leader} m");
    assert!(report["robots"].as_array().unwrap().iter().all(|r| r["localized"] == true), "{report}");

    // The poses streamed with the dataset's truth beside them.
    let fleet = get(&app, "/api/fleet").await.json();
    let robot1 = fleet["robots"].as_array().unwrap().iter().find(|r| r["id"] == "robot1").unwrap();
    assert!(robot1["truth"].is_array(), "{robot1}");
    assert!(robot1["error_m"].as_f64().unwrap() < 0.5, "{robot1}");

    // The same replay on the command line's path (as fast as it goes, nothing published) made the
    // same estimates: pacing and publishing change no number.
    let options = MrclamOptions {
        dir: dataset.clone(),
        protocol: Protocol::Leader,
        start_s: 0.0,
        window: WindowLength::Seconds(40.0),
        config: ReplayConfig::shipped().unwrap(),
    };
    let direct = tokio::task::spawn_blocking(move || run_mrclam(&options).unwrap()).await.unwrap();
    let direct = serde_json::to_value(&direct.report).unwrap();
    assert_eq!(scores["overall"], direct["overall"]);
    assert_eq!(scores["robots"], direct["robots"]);
}

#[tokio::test(start_paused = true)]
async fn a_dataset_replay_stops_when_asked_with_the_report_of_what_it_replayed() {
    let dataset = dataset6();
    let app = app_serving(&dataset).await;
    // The published window by default.
    let r = post_json(&app, REPLAYS, Some(TOKEN), json!({"dataset": dataset, "protocol": "colo"})).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    assert_eq!(r.json()["duration_s"], 600.0);
    let first = r.json()["id"].as_u64().unwrap();
    let stop = post_json(&app, &format!("/api/missions/{first}/stop"), Some(TOKEN), json!({})).await;
    assert_eq!(stop.status, StatusCode::ACCEPTED, "{}", stop.text);
    wait_state(&app, first, |s| s == "done").await;

    // A window longer than the recording is cut at its end (895 s after the window start).
    let start = json!({"dataset": dataset, "protocol": "colo", "window_s": 1e10, "time_scale": 1});
    let r = post_json(&app, REPLAYS, Some(TOKEN), start).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let id = r.json()["id"].as_u64().unwrap();
    let recorded_s = r.json()["duration_s"].as_f64().unwrap();
    assert!((600.0..3000.0).contains(&recorded_s), "{recorded_s} s");
    tokio::time::sleep(std::time::Duration::from_secs(12)).await;
    let running = get(&app, &format!("/api/missions/{id}")).await.json();
    assert_eq!(running["state"], "running");
    assert!(running["elapsed_s"].as_f64().unwrap() >= 5.0, "{}", running["elapsed_s"]);
    let stop = post_json(&app, &format!("/api/missions/{id}/stop"), Some(TOKEN), json!({})).await;
    assert_eq!(stop.status, StatusCode::ACCEPTED, "{}", stop.text);
    let done = wait_state(&app, id, |s| s == "done").await;
    assert_eq!(done["stop_requested"], true);
    let scores = &done["report"]["dataset"];
    let window_s = scores["window_s"].as_f64().unwrap();
    assert!((10.0..20.0).contains(&window_s), "stopped after {window_s} s of data");
    assert!((done["report"]["duration_s"].as_f64().unwrap() - window_s).abs() < 1e-6);
    // Scored on what it replayed: a sample every 1/20 s, for each of the five robots.
    let scored: u64 = scores["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["score"]["scored_samples"].as_u64().unwrap())
        .sum();
    assert!(scored as f64 >= 5.0 * 20.0 * (window_s - 1.0), "{scored} samples scored in {window_s} s");
}

#[tokio::test(start_paused = true)]
async fn dataset_replays_that_cannot_run_are_refused_and_say_what_to_change() {
    let dataset = dataset6();
    let app = app_serving(&dataset).await;
    let refused = |body: serde_json::Value, field: &'static str, says: &'static str| {
        let app = &app;
        async move {
            let r = post_json(app, REPLAYS, Some(TOKEN), body.clone()).await;
            assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {}", r.text);
            assert_eq!(r.json()["field"], field, "{body}: {}", r.text);
            assert!(r.json()["error"].as_str().unwrap().contains(says), "{body}: {}", r.text);
        }
    };
    refused(json!({"dataset": "/etc", "protocol": "colo"}), "dataset", "outside the directories").await;
    let up = format!("{}/../Dataset6", dataset.display());
    refused(json!({"dataset": up, "protocol": "colo"}), "dataset", "`..`").await;
    let parent = dataset.parent().unwrap();
    refused(json!({"dataset": parent, "protocol": "colo"}), "dataset", "cannot be replayed").await;
    refused(json!({"dataset": dataset, "protocol": "both"}), "protocol", "colo and leader").await;
    for slow_or_fast in [0.0, 0.001, 21.0] {
        let body = json!({"dataset": dataset, "protocol": "colo", "time_scale": slow_or_fast});
        refused(body, "time_scale", "must be in [0.01, 20]").await;
    }
    refused(json!({"dataset": dataset, "protocol": "colo", "window_s": -1}), "window_s", "positive").await;
    for late in [1e6, 1e10, 1e300] {
        refused(json!({"dataset": dataset, "protocol": "colo", "start_s": late}), "start_s", "past the end")
            .await;
    }
    let r = post_json(&app, REPLAYS, Some(TOKEN), json!({"dataset": dataset})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", r.text);
    let r = post_json(&app, REPLAYS, None, json!({"dataset": dataset, "protocol": "colo"})).await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED, "{}", r.text);
    assert_eq!(get(&app, "/api/missions").await.json(), json!([]), "nothing started");

    // A server without media directories replays no dataset, and says how to allow one.
    let bare = app_with(options(true)).await;
    let r = post_json(&bare, REPLAYS, Some(TOKEN), json!({"dataset": dataset, "protocol": "colo"})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", r.text);
    assert!(r.text.contains("media_dirs"), "{}", r.text);
}
