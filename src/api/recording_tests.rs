//! What a mission leaves, through the API: its tracks while it runs, its recording
//! (`"record": true` on a start) served by `GET /api/missions/{id}/recording` once it has ended
//! and replayed as a new mission by `POST /api/missions/{id}/replay`, and what is refused.
#![allow(clippy::unwrap_used)]

use axum::http::{header, StatusCode};
use serde_json::json;

use super::tests::{app_with, get, options, post_json, wait_state, TOKEN};
use super::ApiOptions;

#[tokio::test(start_paused = true)]
async fn a_recorded_mission_s_file_is_served_once_it_has_ended() {
    let dir = std::env::temp_dir().join(format!("fleetloc-api-recordings-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let app = app_with(ApiOptions { recordings: Some(dir.clone()), ..options(true) }).await;
    let start = json!({"scenario": "paper", "duration_s": 3, "record": true});
    let r = post_json(&app, "/api/missions", Some(TOKEN), start).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let id = r.json()["id"].as_u64().unwrap();
    let file = dir.join(format!("mission-{id}.mcap"));
    assert_eq!(r.json()["recording"], file.display().to_string());
    let early = get(&app, &format!("/api/missions/{id}/recording")).await;
    assert_eq!(early.status, StatusCode::CONFLICT, "{}", early.text);
    let replay_path = format!("/api/missions/{id}/replay");
    let early = post_json(&app, &replay_path, Some(TOKEN), json!({})).await;
    assert_eq!(early.status, StatusCode::CONFLICT, "{}", early.text);

    let done = wait_state(&app, id, |s| s == "done").await;
    let summary = &done["report"]["recording"];
    assert_eq!(summary["lost"], 0, "{summary}");
    let served = get(&app, &format!("/api/missions/{id}/recording")).await;
    assert_eq!(served.status, StatusCode::OK, "{}", served.text);
    assert_eq!(served.headers[header::CONTENT_TYPE], "application/octet-stream");
    let length = std::fs::metadata(&file).unwrap().len();
    assert_eq!(served.headers[header::CONTENT_LENGTH], length.to_string().as_str());
    assert_eq!(summary["bytes"], length);
    // MCAP's magic (its first byte, 0x89, is not UTF-8: the reply's text shows it replaced).
    assert!(served.text.starts_with("\u{fffd}MCAP0\r\n"), "{:?}", &served.text[..12.min(served.text.len())]);
    assert!(served.headers[header::CONTENT_DISPOSITION]
        .to_str()
        .unwrap()
        .contains(&format!("mission-{id}.mcap")));

    // Replayed as a new mission, which compares its estimates with the recorded ones (JPEG frames:
    // near, not bit for bit).
    let replay = post_json(&app, &replay_path, Some(TOKEN), json!({})).await;
    assert_eq!(replay.status, StatusCode::CREATED, "{}", replay.text);
    let replay_id = replay.json()["id"].as_u64().unwrap();
    assert_eq!(replay.json()["scenario"], format!("paper (replay of mission {id})"));
    let replayed = wait_state(&app, replay_id, |s| s == "done").await;
    let check = &replayed["report"]["replay"];
    assert_eq!(check["recording"], file.display().to_string());
    for (robot, r) in check["robots"].as_object().unwrap() {
        assert!(r["compared"].as_u64().unwrap() > 10, "{robot}: {r}");
        assert!(r["max_position_m"].as_f64().unwrap() < 0.01, "{robot}: {r}");
    }
    assert_eq!(check["robots"].as_object().unwrap().len(), 4, "{check}");
    let bad = post_json(&app, &replay_path, Some(TOKEN), json!({"time_scale": 0})).await;
    assert_eq!(bad.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", bad.text);
    assert_eq!(bad.json()["field"], "time_scale");
    let unknown = post_json(&app, "/api/missions/999/replay", Some(TOKEN), json!({})).await;
    assert_eq!(unknown.status, StatusCode::NOT_FOUND, "{}", unknown.text);
    let anonymous = post_json(&app, &replay_path, None, json!({})).await;
    assert_eq!(anonymous.status, StatusCode::UNAUTHORIZED, "{}", anonymous.text);

    // A mission not recorded has none; a file that is gone is said to be.
    let plain =
        post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "paper", "duration_s": 2})).await;
    assert_eq!(plain.status, StatusCode::CREATED, "{}", plain.text);
    let plain_id = plain.json()["id"].as_u64().unwrap();
    wait_state(&app, plain_id, |s| s == "done").await;
    let none = get(&app, &format!("/api/missions/{plain_id}/recording")).await;
    assert_eq!(none.status, StatusCode::CONFLICT);
    assert!(none.json()["error"].as_str().unwrap().contains("was not recorded"), "{}", none.text);
    let none = post_json(&app, &format!("/api/missions/{plain_id}/replay"), Some(TOKEN), json!({})).await;
    assert_eq!(none.status, StatusCode::CONFLICT, "{}", none.text);
    std::fs::remove_file(&file).unwrap();
    let gone = get(&app, &format!("/api/missions/{id}/recording")).await;
    assert_eq!(gone.status, StatusCode::NOT_FOUND);
    assert!(gone.json()["error"].as_str().unwrap().contains("is gone"), "{}", gone.text);
    let gone = post_json(&app, &replay_path, Some(TOKEN), json!({})).await;
    assert_eq!(gone.status, StatusCode::NOT_FOUND, "{}", gone.text);
}

#[tokio::test]
async fn a_server_without_a_place_for_recordings_refuses_to_record() {
    let app = app_with(options(true)).await;
    let r = post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "paper", "record": true})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", r.text);
    assert_eq!(r.json()["field"], "record", "{}", r.text);
    let bad =
        post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "paper", "record": "yes"})).await;
    assert_eq!(bad.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", bad.text);
}

#[tokio::test(start_paused = true)]
async fn a_running_mission_s_tracks_so_far_are_served_for_the_dashboard_s_history() {
    let app = app_with(options(true)).await;
    let start = json!({"scenario": "paper", "duration_s": 20});
    let r = post_json(&app, "/api/missions", Some(TOKEN), start).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let id = r.json()["id"].as_u64().unwrap();
    wait_state(&app, id, |s| s == "running").await;
    tokio::time::sleep(std::time::Duration::from_secs(3)).await;
    let first = get(&app, &format!("/api/missions/{id}/tracks")).await;
    assert_eq!(first.status, StatusCode::OK, "{}", first.text);
    tokio::time::sleep(std::time::Duration::from_secs(2)).await;
    let later = get(&app, &format!("/api/missions/{id}/tracks")).await.json();
    let samples =
        |v: &serde_json::Value, robot: usize| v["robots"][robot]["samples"].as_array().unwrap().len();
    let first = first.json();
    assert_eq!(first["mission_id"], id);
    let ids: Vec<&str> =
        first["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["amigo-1", "amigo-2", "amigo-3", "leader"]);
    for robot in 0..4 {
        assert!(samples(&first, robot) > 10, "{}", first["robots"][robot]);
        assert!(samples(&later, robot) > samples(&first, robot), "the history grows as the mission runs");
    }
    // Oldest first, the truth with them (simulation).
    let leader = first["robots"][3]["samples"].as_array().unwrap();
    assert!(leader[0]["t_s"].as_f64() < leader[1]["t_s"].as_f64());
    assert!(leader[0]["truth"].is_array(), "{}", leader[0]);
    let stop = post_json(&app, &format!("/api/missions/{id}/stop"), Some(TOKEN), json!({})).await;
    assert_eq!(stop.status, StatusCode::ACCEPTED, "{}", stop.text);
    wait_state(&app, id, |s| s == "done").await;
}
