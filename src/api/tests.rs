//! Router tests for every endpoint (no server: requests go straight into the router), and the
//! stream on a real loopback socket. Over 600 lines: every endpoint's cases share the one harness
//! at the top, and splitting them would only copy it.

use std::collections::BTreeMap;
use std::time::Duration;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use axum::Router;
use futures_util::{SinkExt, StreamExt};
use http_body_util::BodyExt;
use ractor::ActorRef;
use serde_json::{json, Value};
use tower::ServiceExt;

use super::{router, ApiOptions, ApiState};
use crate::actors::supervisor::{Supervisor, SupervisorMsg};
use crate::actors::telemetry::{HubMsg, PoseEvent, TelemetryEvent};
use crate::config::Config;

pub(super) const TOKEN: &str = "test-token-0123456789";

pub(super) struct App {
    pub(super) router: Router,
    pub(super) state: ApiState,
    sup: ActorRef<SupervisorMsg>,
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
    }
}

async fn app(open_reads: bool) -> App {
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
    assert_eq!(names, ["blockage", "large", "paper"]);
    assert_eq!(scenarios[2]["robots"], 4);
    let page = get(&app, "/").await;
    assert_eq!(page.status, StatusCode::OK);
    assert!(page.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/html"));
    assert!(page.text.contains("app.js"));
    for asset in ["/app.js", "/style.css"] {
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mission_starts_runs_stops_and_reports() {
    let app = app(true).await;
    let r = post_json(
        &app,
        "/api/missions",
        Some(TOKEN),
        json!({"scenario": "paper", "time_scale": 2, "duration_s": 60, "seed": 3}),
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let m = r.json();
    let id = m["id"].as_u64().unwrap();
    assert_eq!(r.headers[header::LOCATION], format!("/api/missions/{id}"));
    assert_eq!(m["seed"], 3);
    assert_eq!(m["time_scale"], 2.0);
    let robots: Vec<&str> =
        m["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(robots, ["amigo-1", "amigo-2", "amigo-3", "leader"]);

    let again = post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "paper"})).await;
    assert_eq!(again.status, StatusCode::CONFLICT);
    assert!(again.json()["error"].as_str().unwrap().contains(&format!("mission {id}")));

    let running = wait_state(&app, id, |s| s == "running").await;
    assert!(running["live"]["leader"].is_object(), "{running}");
    // Robots move, are localized, and in simulation carry the truth.
    let mut fleet = Value::Null;
    for _ in 0..100 {
        fleet = get(&app, "/api/fleet").await.json();
        if fleet["robots"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["pose"].is_object() && r["status"].is_object())
        {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(fleet["mission"]["id"], id);
    let ids: Vec<&str> =
        fleet["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["amigo-1", "amigo-2", "amigo-3", "leader"]);
    for r in fleet["robots"].as_array().unwrap() {
        assert!(r["pose"]["x_m"].is_f64(), "{r}");
        assert_eq!(r["covariance"].as_array().unwrap().len(), 9);
        let err = r["error_m"].as_f64().unwrap();
        assert!(err < 0.1, "{} is {err} m off", r["id"]);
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
    assert!(health["sources"]["leader/laser"]["alive"].as_bool().unwrap(), "{health}");
    assert!(health["sources"]["leader/laser"]["rate_hz"].as_f64().unwrap() > 1.0, "{health}");
    let metrics = get(&app, "/metrics").await;
    assert!(metrics.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/plain"));
    for family in [
        "fleetloc_observations_fused_total{robot=\"amigo-1\"}",
        "fleetloc_link_rtt_seconds{robot=\"amigo-2\"}",
        "fleetloc_source_restarts_total{source=\"leader/laser\"} 0",
        "fleetloc_missions{state=\"running\"} 1",
        "fleetloc_http_responses_total{code=\"409\"} 1",
        "fleetloc_stream_latency_seconds_count",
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
    assert!(report["robots"][3]["ar"]["rmse_m"].as_f64().unwrap() < 0.05, "{report}");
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
        json!({"scenario": scenario, "time_scale": 2, "seed": 11}),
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
    for uri in ["/api/fleet", "/api/missions", "/api/health", "/metrics", "/api/scenarios", "/api/robots/x"] {
        let r = get(&app, uri).await;
        assert_eq!(r.status, StatusCode::UNAUTHORIZED, "{uri}");
        let r = send(&app, "GET", uri, Some(TOKEN), None).await;
        assert_ne!(r.status, StatusCode::UNAUTHORIZED, "{uri}");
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
        ("/api/openapi.json", vec!["get"]),
        ("/api/robots/{id}", vec!["get"]),
        ("/api/scenarios", vec!["get"]),
        ("/api/stream", vec!["get"]),
        ("/app.js", vec!["get"]),
        ("/metrics", vec!["get"]),
        ("/style.css", vec!["get"]),
    ]
    .into_iter()
    .collect();
    assert_eq!(paths, expected);
    // The scenario names this server starts are the document's enum.
    let names = &doc["components"]["schemas"]["StartMission"]["properties"]["scenario"]["oneOf"][0]["enum"];
    assert_eq!(names, &json!(["blockage", "large", "paper"]));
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

fn pose(robot: &str, stamp_ns: i64) -> TelemetryEvent {
    TelemetryEvent::Pose(PoseEvent {
        robot: robot.into(),
        stamp_ns,
        x_m: 1.0,
        y_m: 2.0,
        heading_rad: 0.5,
        cov: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-3],
        dead_reckoning: None,
        truth: None,
    })
}

pub(super) async fn serve_on_loopback(app: &App) -> std::net::SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(super::serve(listener, app.router.clone(), std::future::pending()));
    addr
}

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next()).await.expect("a frame in 5 s");
        match m.expect("stream open").expect("no socket error") {
            tokio_tungstenite::tungstenite::Message::Text(t) => return serde_json::from_str(&t).unwrap(),
            _ => continue,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stream_filters_by_robot_and_type_on_a_real_socket() {
    let app = app(true).await;
    let addr = serve_on_loopback(&app).await;
    let hub = ractor::call!(app.sup, SupervisorMsg::Hub).unwrap();
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream?robots=leader&types=pose"))
            .await
            .unwrap();
    // Wait until the client is registered before publishing.
    while app.state.metrics().ws_clients.load(std::sync::atomic::Ordering::Relaxed) == 0 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    for i in 1..=3 {
        hub.cast(HubMsg::Publish(pose("amigo-1", i))).unwrap();
        hub.cast(HubMsg::Publish(pose("leader", i))).unwrap();
        crate::actors::telemetry::health(
            &hub,
            &crate::actors::telemetry::SourceId::driver(
                "leader",
                crate::drivers::provider::DriverKind::Laser,
            ),
            crate::actors::telemetry::HealthKind::Failed,
            "x",
        );
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    let mut stamps = Vec::new();
    while stamps.len() < 3 {
        let f = next_json(&mut ws).await;
        assert_eq!(f["type"], "pose", "{f}");
        assert_eq!(f["robot"], "leader", "{f}");
        assert_eq!(f["cov"].as_array().unwrap().len(), 9);
        stamps.push(f["stamp_ns"].as_i64().unwrap());
    }
    assert_eq!(stamps, [1, 2, 3]);

    // The client changes its subscription with a message.
    ws.send(tokio_tungstenite::tungstenite::Message::Text(r#"{"robots": ["amigo-1"]}"#.into()))
        .await
        .unwrap();
    let ack = next_json(&mut ws).await;
    assert_eq!(ack["type"], "subscribed", "{ack}");
    assert_eq!(ack["robots"], json!(["amigo-1"]));
    ws.send(tokio_tungstenite::tungstenite::Message::Text(r#"{"types": ["bogus"]}"#.into())).await.unwrap();
    let err = next_json(&mut ws).await;
    assert_eq!(err["type"], "error", "{err}");
    assert_eq!(err["field"], "types");
    hub.cast(HubMsg::Publish(pose("leader", 4))).unwrap();
    hub.cast(HubMsg::Publish(pose("amigo-1", 4))).unwrap();
    let f = next_json(&mut ws).await;
    assert_eq!((f["robot"].as_str(), f["stamp_ns"].as_i64()), (Some("amigo-1"), Some(4)), "{f}");

    // A second client sees the latest state at once.
    let (mut late, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream?types=pose")).await.unwrap();
    let mut seen = BTreeMap::new();
    while seen.len() < 2 {
        let f = next_json(&mut late).await;
        seen.insert(f["robot"].as_str().unwrap().to_owned(), f["stamp_ns"].as_i64().unwrap());
    }
    assert_eq!(seen, BTreeMap::from([("amigo-1".to_owned(), 4), ("leader".to_owned(), 4)]));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_does_not_read_gets_the_latest_pose_and_never_stalls_the_hub() {
    let app = app(true).await;
    let addr = serve_on_loopback(&app).await;
    let hub = ractor::call!(app.sup, SupervisorMsg::Hub).unwrap();
    let (mut slow, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream?types=pose")).await.unwrap();
    while app.state.metrics().ws_clients.load(std::sync::atomic::Ordering::Relaxed) == 0 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // 60 000 poses (~25 MB of JSON) are more than the socket buffers hold while nobody reads.
    const N: i64 = 60_000;
    for i in 1..=N {
        hub.cast(HubMsg::Publish(pose("leader", i))).unwrap();
        if i % 5_000 == 0 {
            // The hub answers while the client is stuck: the fleet is not held up.
            let snap = tokio::time::timeout(Duration::from_secs(2), async {
                ractor::call!(hub, HubMsg::Snapshot).unwrap()
            })
            .await
            .expect("the hub answers while a client stalls");
            assert!(snap.poses["leader"].stamp_ns <= i);
        }
    }
    // Now read everything: the newest pose arrives, most of the ones in between never do.
    let mut received = 0i64;
    loop {
        let f = next_json(&mut slow).await;
        received += 1;
        if f["stamp_ns"].as_i64() == Some(N) {
            break;
        }
    }
    assert!(received < N / 2, "received {received} of {N}: nothing was superseded");
    let m = app.state.metrics();
    let superseded = m.ws_frames_superseded.load(std::sync::atomic::Ordering::Relaxed);
    let dropped = m.ws_frames_dropped.load(std::sync::atomic::Ordering::Relaxed);
    assert!(superseded + dropped > 0);
    assert_eq!(received as u64 + superseded + dropped, N as u64, "every pose is sent, superseded or dropped");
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
