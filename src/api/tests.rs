//! Router tests for every endpoint (no server: requests go straight into the router), and the
//! harness the other API tests share (`access_tests`, `stream_tests`).

use std::collections::BTreeMap;
use std::time::Duration;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use axum::Router;
use http_body_util::BodyExt;
use ractor::ActorRef;
use serde_json::{json, Value};
use tower::ServiceExt;

use super::{router, ApiOptions, ApiState};
use crate::actors::supervisor::{Supervisor, SupervisorMsg};
use crate::actors::telemetry::HubMsg;
use crate::config::Config;

pub(super) const TOKEN: &str = "test-token-0123456789";

pub(super) struct App {
    pub(super) router: Router,
    pub(super) state: ApiState,
    sup: ActorRef<SupervisorMsg>,
}

impl App {
    pub(super) async fn hub(&self) -> ActorRef<HubMsg> {
        ractor::call!(self.sup, SupervisorMsg::Hub).unwrap()
    }
}

impl Drop for App {
    fn drop(&mut self) {
        self.sup.stop(None);
    }
}

/// The API over the shipped scenarios, with the operator's token only and no device allowed.
pub(super) fn options(open_reads: bool) -> ApiOptions {
    ApiOptions {
        token: TOKEN.into(),
        read_token: None,
        open_reads,
        scenarios: Config::shipped().unwrap(),
        devices: Default::default(),
        store: None,
        recordings: None,
    }
}

pub(super) async fn app(open_reads: bool) -> App {
    app_with(options(open_reads)).await
}

pub(super) async fn app_with(options: ApiOptions) -> App {
    let sup = Supervisor::start().await.unwrap();
    let state = ApiState::start(sup.clone(), options).await.unwrap();
    App { router: router(state.clone()), state, sup }
}

pub(super) struct Reply {
    pub(super) status: StatusCode,
    pub(super) headers: axum::http::HeaderMap,
    pub(super) text: String,
}

impl Reply {
    pub(super) fn json(&self) -> Value {
        serde_json::from_str(&self.text)
            .unwrap_or_else(|e| panic!("{}: not JSON ({e}): {}", self.status, self.text))
    }
}

pub(super) async fn send(
    app: &App,
    method: &str,
    uri: &str,
    token: Option<&str>,
    body: Option<(&str, String)>,
) -> Reply {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let req = match body {
        Some((ct, b)) => req.header(header::CONTENT_TYPE, ct).body(Body::from(b)),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let resp = app.router.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let bytes = resp.into_body().collect().await.unwrap().to_bytes();
    Reply { status, headers, text: String::from_utf8_lossy(&bytes).into_owned() }
}

pub(super) async fn get(app: &App, uri: &str) -> Reply {
    send(app, "GET", uri, None, None).await
}

pub(super) async fn post_json(app: &App, uri: &str, token: Option<&str>, body: Value) -> Reply {
    send(app, "POST", uri, token, Some(("application/json", body.to_string()))).await
}

async fn mission_count(app: &App) -> usize {
    get(app, "/api/missions").await.json().as_array().map_or(0, Vec::len)
}

pub(super) async fn wait_state(app: &App, id: u64, done: impl Fn(&str) -> bool) -> Value {
    for _ in 0..300 {
        let m = get(app, &format!("/api/missions/{id}")).await.json();
        if done(m["state"].as_str().unwrap_or("")) {
            return m;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("mission {id} did not reach the state in 30 s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reads_before_any_mission() {
    let app = app(true).await;
    let fleet = get(&app, "/api/fleet").await;
    assert_eq!(fleet.status, StatusCode::OK);
    assert_eq!(fleet.json(), json!({"mission": null, "robots": []}));
    let robot = get(&app, "/api/robots/leader").await;
    assert_eq!(robot.status, StatusCode::NOT_FOUND);
    assert!(robot.json()["error"].as_str().unwrap().contains("no mission has run yet"));
    assert_eq!(get(&app, "/api/missions").await.json(), json!([]));
    let health = get(&app, "/api/health").await.json();
    assert_eq!(health["mission"], Value::Null);
    assert_eq!(health["api"]["stream_clients"], 0);
    let scenarios = get(&app, "/api/scenarios").await.json();
    let names: Vec<&str> =
        scenarios.as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["blockage", "degraded-camera", "large", "paper"]);
    assert_eq!(scenarios[3]["robots"], 4);
    let page = get(&app, "/").await;
    assert_eq!(page.status, StatusCode::OK);
    assert!(page.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/html"));
    assert!(page.text.contains("app.js"));
    for asset in ["/app.js", "/history.js", "/style.css"] {
        let r = get(&app, asset).await;
        assert_eq!(r.status, StatusCode::OK, "{asset}");
        assert!(!r.text.is_empty(), "{asset} is empty");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_routes_and_methods_get_json_errors() {
    let app = app(true).await;
    let r = get(&app, "/api/nope").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert!(r.json()["error"].as_str().unwrap().contains("/api/nope"));
    let r = send(&app, "DELETE", "/api/fleet", Some(TOKEN), None).await;
    assert_eq!(r.status, StatusCode::METHOD_NOT_ALLOWED);
    assert!(r.json()["error"].as_str().unwrap().contains("DELETE"));
    for bad in ["/api/missions/abc", "/api/missions/999", "/api/missions/-1"] {
        let r = get(&app, bad).await;
        assert_eq!(r.status, StatusCode::NOT_FOUND, "{bad}");
        assert!(r.json()["error"].is_string());
    }
    let r = post_json(&app, "/api/missions/999/stop", Some(TOKEN), json!({})).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    let r = get(&app, "/api/stream").await;
    assert_eq!(r.status, StatusCode::UPGRADE_REQUIRED, "{}", r.text);
    // An upgrade without its key is a bad request, not a plain GET.
    let req = Request::get("/api/stream")
        .header(header::CONNECTION, "Upgrade")
        .header(header::UPGRADE, "websocket")
        .header(header::SEC_WEBSOCKET_VERSION, "13")
        .body(Body::empty())
        .unwrap();
    let r = app.router.clone().oneshot(req).await.unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);
    let r = get(&app, "/api/stream?rate_hz=-3").await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.json()["field"], "rate_hz");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutations_need_the_token_and_leave_nothing_behind_without_it() {
    let app = app(true).await;
    let body = json!({"scenario": "paper", "time_scale": 10});
    for token in [None, Some("wrong-token-0123456789"), Some("")] {
        let r = post_json(&app, "/api/missions", token, body.clone()).await;
        assert_eq!(r.status, StatusCode::UNAUTHORIZED, "{token:?}");
        assert_eq!(r.headers[header::WWW_AUTHENTICATE], "Bearer");
        assert!(r.json()["error"].is_string());
    }
    // The token is checked before the body: a bad body without a token is still a 401.
    let r = send(&app, "POST", "/api/missions", None, Some(("text/plain", "x".into()))).await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    let r = post_json(&app, "/api/missions/1/stop", None, json!({})).await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    assert_eq!(mission_count(&app).await, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_bodies_are_refused_with_what_to_change() {
    let app = app(true).await;
    let cases: Vec<(Option<&str>, String, StatusCode, Option<&str>)> = vec![
        (
            Some("text/plain"),
            json!({"scenario": "paper"}).to_string(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            None,
        ),
        (None, json!({"scenario": "paper"}).to_string(), StatusCode::UNSUPPORTED_MEDIA_TYPE, None),
        (Some("application/json"), "{\"scenario\": ".into(), StatusCode::BAD_REQUEST, None),
        (
            Some("application/json"),
            "{\"scenario\": \"paper\"} trailing".into(),
            StatusCode::BAD_REQUEST,
            None,
        ),
        (Some("application/json"), "{}".into(), StatusCode::UNPROCESSABLE_ENTITY, Some("body")),
        (
            Some("application/json"),
            json!({"scenario": "paper", "colour": "red"}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("colour"),
        ),
        (
            Some("application/json"),
            json!({"scenario": "mars"}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("scenario"),
        ),
        (
            Some("application/json"),
            json!({"scenario": 7}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("scenario"),
        ),
        (
            Some("application/json"),
            json!({"scenario": "paper", "time_scale": 0}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("time_scale"),
        ),
        (
            Some("application/json"),
            json!({"scenario": "paper", "time_scale": 1e9}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("time_scale"),
        ),
        (
            Some("application/json"),
            json!({"scenario": "paper", "duration_s": -1}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("duration_s"),
        ),
        (
            Some("application/json"),
            json!({"scenario": "paper", "seed": -1}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("seed"),
        ),
        (
            Some("application/json"),
            json!({"scenario": "paper", "duration_s": "long"}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("duration_s"),
        ),
        (
            Some("application/json"),
            format!("{{\"scenario\": \"{}\"}}", "x".repeat(super::MAX_BODY_BYTES)),
            StatusCode::PAYLOAD_TOO_LARGE,
            None,
        ),
    ];
    for (ct, body, status, field) in cases {
        let r = match ct {
            Some(ct) => send(&app, "POST", "/api/missions", Some(TOKEN), Some((ct, body.clone()))).await,
            None => {
                let req = Request::post("/api/missions")
                    .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
                    .body(Body::from(body.clone()))
                    .unwrap();
                let resp = app.router.clone().oneshot(req).await.unwrap();
                let status = resp.status();
                let bytes = resp.into_body().collect().await.unwrap().to_bytes();
                Reply { status, headers: Default::default(), text: String::from_utf8_lossy(&bytes).into() }
            }
        };
        let short: String = body.chars().take(60).collect();
        assert_eq!(r.status, status, "{short}: {}", r.text);
        let j = r.json();
        assert!(j["error"].as_str().is_some_and(|e| !e.is_empty()), "{short}: {j}");
        if let Some(f) = field {
            assert!(j["field"].as_str().is_some_and(|got| got.starts_with(f)), "{short}: field {f}, got {j}");
        }
    }
    // An inline scenario that parses but does not validate: every problem, with its path.
    let mut scenario = serde_json::to_value(Config::embedded_default().unwrap()).unwrap();
    scenario["robots"][0]["body_radius_m"] = json!(-0.1);
    scenario["filter"]["nope"] = json!(1);
    let r = post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": scenario.clone()})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.json()["field"], "scenario.filter.nope", "{}", r.text);
    scenario["filter"].as_object_mut().unwrap().remove("nope");
    let r = post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": scenario})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    let j = r.json();
    assert_eq!(j["field"], "scenario.robots[0].body_radius_m", "{j}");
    assert!(!j["problems"].as_array().unwrap().is_empty());
    assert_eq!(mission_count(&app).await, 0, "no refused request may start a mission");
}

/// Polls `/api/missions/{id}` until `done` accepts it (60 s, of tokio's time on a paused clock).
pub(super) async fn wait_mission(app: &App, id: u64, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    loop {
        let m = get(app, &format!("/api/missions/{id}")).await.json();
        if done(&m) {
            return m;
        }
        assert!(tokio::time::Instant::now() < deadline, "mission {id}: no {what} in 60 s; last {m}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// On tokio's paused clock, where `time_scale` 1 runs the mission as fast as the machine allows
/// and the same seed gives the same run: the figures below are deterministic.
#[tokio::test(start_paused = true)]
async fn a_mission_starts_runs_stops_and_reports() {
    let app = app(true).await;
    let r = post_json(
        &app,
        "/api/missions",
        Some(TOKEN),
        json!({"scenario": "paper", "time_scale": 1, "duration_s": 60, "seed": 3}),
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let m = r.json();
    let id = m["id"].as_u64().unwrap();
    assert_eq!(r.headers[header::LOCATION], format!("/api/missions/{id}"));
    assert_eq!(m["seed"], 3);
    assert_eq!(m["time_scale"], 1.0);
    assert_eq!(m["duration_s"], 60.0);
    let robots: Vec<&str> =
        m["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(robots, ["amigo-1", "amigo-2", "amigo-3", "leader"]);

    let again = post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "paper"})).await;
    assert_eq!(again.status, StatusCode::CONFLICT);
    assert!(again.json()["error"].as_str().unwrap().contains(&format!("mission {id}")));

    // 20 s into the mission every robot is localized (the paper's initialization takes a few).
    let running =
        wait_mission(&app, id, "20 s of running", |m| m["elapsed_s"].as_f64().is_some_and(|t| t >= 20.0))
            .await;
    assert_eq!(running["state"], "running", "{running}");
    assert!(running["live"]["leader"].is_object(), "{running}");
    let fleet = get(&app, "/api/fleet").await.json();
    assert_eq!(fleet["mission"]["id"], id);
    let ids: Vec<&str> =
        fleet["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["amigo-1", "amigo-2", "amigo-3", "leader"]);
    for r in fleet["robots"].as_array().unwrap() {
        assert!(r["pose"]["x_m"].is_f64(), "{r}");
        assert!(r["status"]["initialized"].as_bool().unwrap(), "{r}");
        assert_eq!(r["covariance"].as_array().unwrap().len(), 9);
        // Measured (deterministic): leader 4.9 mm; members 2.6, 9.4, 12.5 mm. Bounds at twice that.
        let err = r["error_m"].as_f64().unwrap();
        let bound = if r["role"] == "leader" { 0.010 } else { 0.025 };
        assert!(err < bound, "{} is {:.1} mm off (bound {:.0} mm)", r["id"], err * 1e3, bound * 1e3);
        // Localized, and honest about it: the error lies inside the 3σ ellipse. (A member's 2σ
        // can exceed the 5 cm of "good": split CI does not let the leader's error, which every
        // reading of it carries, average away.)
        assert!(["good", "degraded"].contains(&r["quality"].as_str().unwrap()), "{r}");
        assert!(err < 3.0 * r["ellipse_1sigma"]["semi_major_m"].as_f64().unwrap(), "{r}");
        assert!(r["health"].as_object().is_some_and(|h| !h.is_empty()), "{r}");
    }
    assert_eq!(fleet["robots"][3]["role"], "leader");
    assert_eq!(fleet["robots"][3]["platform"], "pioneer-3at");
    let leader = get(&app, "/api/robots/leader").await;
    assert_eq!(leader.status, StatusCode::OK);
    assert_eq!(leader.json()["id"], "leader");
    let unknown = get(&app, "/api/robots/amigo-9").await;
    assert_eq!(unknown.status, StatusCode::NOT_FOUND);
    assert!(unknown.json()["error"].as_str().unwrap().contains("amigo-1, amigo-2, amigo-3, leader"));
    let health = get(&app, "/api/health").await.json();
    // The paper's laser scans at 10 Hz; on the paused clock it measures 10.0 exactly.
    let laser = &health["sources"]["leader/laser"];
    assert_eq!(laser["alive"], true, "{health}");
    assert_eq!((laser["restarts"].as_u64(), laser["failures"].as_u64()), (Some(0), Some(0)), "{laser}");
    let rate = laser["rate_hz"].as_f64().unwrap();
    assert!((rate - 10.0).abs() < 0.5, "the laser at {rate} Hz");
    // The running mission's stages so far, the member's among them.
    let taken = &health["latency"]["observation_to_member"];
    assert!(taken["count"].as_u64() > Some(0) && taken["p50_ms"].as_f64() > Some(0.0), "{health}");
    let metrics = get(&app, "/metrics").await;
    assert!(metrics.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/plain"));
    for family in [
        "fleetloc_observations_fused_total{robot=\"amigo-1\"}",
        "fleetloc_link_rtt_seconds{robot=\"amigo-2\"}",
        // No restarts: the clock is paused, so no driver can have missed a deadline to load.
        "fleetloc_source_restarts_total{source=\"leader/laser\"} 0\n",
        "fleetloc_missions{state=\"running\"} 1\n",
        "fleetloc_http_responses_total{code=\"409\"} 1\n",
        "fleetloc_pipeline_latency_seconds_bucket{stage=\"capture_to_detection\",le=\"0.1\"}",
        "fleetloc_pipeline_latency_seconds_count{stage=\"observation_to_member\"}",
    ] {
        assert!(metrics.text.contains(family), "no {family} in\n{}", metrics.text);
    }

    let stop = post_json(&app, &format!("/api/missions/{id}/stop"), Some(TOKEN), json!({})).await;
    assert_eq!(stop.status, StatusCode::ACCEPTED, "{}", stop.text);
    assert_eq!(stop.json()["stop_requested"], true);
    let done = wait_state(&app, id, |s| s == "done" || s == "failed").await;
    assert_eq!(done["state"], "done", "{done}");
    assert!(done["finished_unix_ms"].as_u64().unwrap() >= done["started_unix_ms"].as_u64().unwrap());
    assert_eq!(done["live"], Value::Null);
    let report = &done["report"];
    assert_eq!(report["robots"].as_array().unwrap().len(), 4, "{report}");
    // Stopped about 20 s in, initialization included: the report covers the run phase it had,
    // not the 60 s planned.
    let ran = report["duration_s"].as_f64().unwrap();
    let elapsed = done["elapsed_s"].as_f64().unwrap();
    assert!(ran > 5.0 && ran < elapsed && elapsed < 30.0, "ran {ran} s of the run phase in {elapsed} s");
    // Measured (deterministic, stopped at 20 s): AR RMSE leader 3.0 mm, members 6.5–9.4 mm, over
    // 31–48 scored points; dead reckoning (BR) 23–163 mm. Bounds at about twice.
    for r in report["robots"].as_array().unwrap() {
        let (ar, br) = (r["ar"]["rmse_m"].as_f64().unwrap(), r["br"]["rmse_m"].as_f64().unwrap());
        let bound = if r["id"] == "leader" { 0.006 } else { 0.019 };
        assert!(ar < bound, "{}: AR RMSE {:.1} mm (bound {:.0} mm)", r["id"], ar * 1e3, bound * 1e3);
        assert!(ar * 2.0 < br, "{}: AR {ar} m is not well inside BR {br} m", r["id"]);
        assert!(r["ar"]["samples"].as_u64().unwrap() > 15, "{r}");
    }
    let listed = get(&app, "/api/missions").await.json();
    assert_eq!(listed[0]["report"], Value::Null, "the list leaves the reports out");
    // Stopping again is harmless.
    let again = post_json(&app, &format!("/api/missions/{id}/stop"), Some(TOKEN), json!({})).await;
    assert_eq!(again.status, StatusCode::OK);
    assert_eq!(again.json()["state"], "done");

    // An inline scenario (the paper's, another seed) starts too.
    let mut scenario = serde_json::to_value(Config::embedded_default().unwrap()).unwrap();
    scenario["scenario"]["name"] = json!("inline-paper");
    let r = post_json(
        &app,
        "/api/missions",
        Some(TOKEN),
        json!({"scenario": scenario, "time_scale": 1, "seed": 11}),
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    assert_eq!(r.json()["scenario"], "inline-paper");
    let id2 = r.json()["id"].as_u64().unwrap();
    assert!(id2 > id);
    post_json(&app, &format!("/api/missions/{id2}/stop"), Some(TOKEN), json!({})).await;
    wait_state(&app, id2, |s| s == "done" || s == "failed").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closed_reads_need_the_token_too() {
    let app = app(false).await;
    for (uri, with_token) in [
        ("/api/fleet", StatusCode::OK),
        ("/api/missions", StatusCode::OK),
        ("/api/health", StatusCode::OK),
        ("/metrics", StatusCode::OK),
        ("/api/scenarios", StatusCode::OK),
        // Past the token, to the handler's own answer: no mission has run.
        ("/api/robots/x", StatusCode::NOT_FOUND),
    ] {
        let r = get(&app, uri).await;
        assert_eq!(r.status, StatusCode::UNAUTHORIZED, "{uri}");
        assert_eq!(r.headers[header::WWW_AUTHENTICATE], "Bearer", "{uri}");
        let r = send(&app, "GET", uri, Some("wrong-token-0123456789"), None).await;
        assert_eq!(r.status, StatusCode::UNAUTHORIZED, "{uri}");
        let r = send(&app, "GET", uri, Some(TOKEN), None).await;
        assert_eq!(r.status, with_token, "{uri}: {}", r.text);
    }
    // The dashboard page itself loads; it asks for the token before it reads anything.
    assert_eq!(get(&app, "/").await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_parses_and_names_every_route() {
    let app = app(true).await;
    let r = get(&app, "/api/openapi.json").await;
    assert_eq!(r.status, StatusCode::OK);
    let doc = r.json();
    assert_eq!(doc["openapi"], "3.0.3");
    let paths: BTreeMap<&str, Vec<&str>> = doc["paths"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(p, ops)| (p.as_str(), ops.as_object().unwrap().keys().map(String::as_str).collect()))
        .collect();
    let expected: BTreeMap<&str, Vec<&str>> = [
        ("/", vec!["get"]),
        ("/api/fleet", vec!["get"]),
        ("/api/health", vec!["get"]),
        ("/api/missions", vec!["get", "post"]),
        ("/api/missions/{id}", vec!["get"]),
        ("/api/missions/{id}/stop", vec!["post"]),
        ("/api/missions/{id}/tracks", vec!["get"]),
        ("/api/missions/{id}/recording", vec!["get"]),
        ("/api/missions/{id}/replay", vec!["post"]),
        ("/api/replays/mrclam", vec!["post"]),
        ("/api/openapi.json", vec!["get"]),
        ("/api/robots/{id}", vec!["get"]),
        ("/api/scenarios", vec!["get"]),
        ("/api/stream", vec!["get"]),
        ("/app.js", vec!["get"]),
        ("/history.js", vec!["get"]),
        ("/favicon.svg", vec!["get"]),
        ("/metrics", vec!["get"]),
        ("/style.css", vec!["get"]),
    ]
    .into_iter()
    .collect();
    assert_eq!(paths, expected);
    // The scenario names this server starts are the document's enum.
    let names = &doc["components"]["schemas"]["StartMission"]["properties"]["scenario"]["oneOf"][0]["enum"];
    assert_eq!(names, &json!(["blockage", "degraded-camera", "large", "paper"]));
    // Its limits are the server's constants.
    let start = &doc["components"]["schemas"]["StartMission"]["properties"];
    assert_eq!(start["time_scale"]["maximum"], json!(crate::config::overrides::MAX_SERVED_TIME_SCALE));
    assert_eq!(start["duration_s"]["maximum"], json!(crate::config::overrides::MAX_DURATION_S));
    let rate = doc["paths"]["/api/stream"]["get"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "rate_hz");
    assert_eq!(rate.unwrap()["schema"]["maximum"], json!(super::stream::MAX_RATE_HZ));
    // Every documented operation exists in the router (none answers "no such endpoint").
    for (path, ops) in &expected {
        for op in ops {
            let uri = path.replace("{id}", "1");
            let r =
                send(&app, &op.to_uppercase(), &uri, Some(TOKEN), Some(("application/json", "{}".into())))
                    .await;
            assert!(
                !(r.status == StatusCode::NOT_FOUND && r.text.contains("no such endpoint"))
                    && r.status != StatusCode::METHOD_NOT_ALLOWED,
                "{op} {uri}: {}",
                r.status
            );
        }
    }
    // Every $ref points at a defined schema or response.
    fn refs<'a>(v: &'a Value, out: &mut Vec<&'a str>) {
        match v {
            Value::Object(m) => {
                out.extend(m.get("$ref").and_then(Value::as_str));
                m.values().for_each(|x| refs(x, out));
            }
            Value::Array(a) => a.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }
    let mut found = Vec::new();
    refs(&doc, &mut found);
    assert!(found.len() > 20, "{found:?}");
    for reference in found {
        let (kind, name) = reference.strip_prefix("#/components/").unwrap().split_once('/').unwrap();
        assert!(doc["components"][kind][name].is_object(), "dangling $ref {reference}");
    }
}

pub(super) async fn serve_on_loopback(app: &App) -> std::net::SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(super::serve(listener, app.router.clone(), std::future::pending()));
    addr
}

#[tokio::test(start_paused = true)]
async fn responses_cut_off_by_the_timeout_or_a_panic_are_counted_too() {
    let sup = Supervisor::start().await.unwrap();
    let state = ApiState::start(sup.clone(), options(true)).await.unwrap();
    async fn sleeps() -> &'static str {
        tokio::time::sleep(super::REQUEST_TIMEOUT * 2).await;
        "late"
    }
    async fn panics() -> &'static str {
        panic!("a handler bug (injected)")
    }
    let routes = super::routes()
        .route("/test/sleep", axum::routing::get(sleeps))
        .route("/test/panic", axum::routing::get(panics));
    let app = App { router: super::layered(routes, state.clone()), state, sup };
    assert_eq!(get(&app, "/test/sleep").await.status, StatusCode::REQUEST_TIMEOUT);
    assert_eq!(get(&app, "/test/panic").await.status, StatusCode::INTERNAL_SERVER_ERROR);
    let metrics = get(&app, "/metrics").await.text;
    for line in
        ["fleetloc_http_responses_total{code=\"408\"} 1", "fleetloc_http_responses_total{code=\"500\"} 1"]
    {
        assert!(metrics.contains(line), "no {line} in\n{metrics}");
    }
}
