//! Who may do what through the API: the devices an inline scenario may open, and the two roles.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::http::StatusCode;
use serde_json::{json, Value};

use super::devices::DevicePolicy;
use super::tests::{app_with, get, options, post_json, send, serve_on_loopback, TOKEN};
use crate::config::{ApiConfig, Config};

const READ_TOKEN: &str = "viewer-token-0123456789";

/// A loopback listener that counts the connections made to it.
async fn counting_listener() -> (u16, Arc<AtomicUsize>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let count = Arc::new(AtomicUsize::new(0));
    let seen = count.clone();
    tokio::spawn(async move {
        let mut open = Vec::new();
        while let Ok((socket, _)) = listener.accept().await {
            seen.fetch_add(1, Ordering::SeqCst);
            open.push(socket);
        }
    });
    (port, count)
}

/// `config/arcos-example.toml` as a request's inline scenario, with the leader on ARCOS too, at
/// `leader` and the member at `member`; `camera`, if given, is the leader's camera address.
fn inline(leader: &str, member: &str, camera: Option<&str>) -> Value {
    let mut c = Config::from_toml_str(include_str!("../../config/arcos-example.toml"), "example").unwrap();
    let mut arcos = c.robots.iter().find_map(|r| r.arcos.clone()).unwrap();
    arcos.address = member.to_owned();
    let on_arcos: Vec<usize> = (0..c.robots.len()).filter(|&i| c.robots[i].arcos.is_some()).collect();
    for i in on_arcos {
        c.robots[i].arcos = Some(arcos.clone());
    }
    let mut scenario = serde_json::to_value(&c).unwrap();
    scenario["robots"][0]["arcos"] = json!({"address": leader, "platform": "p3at", "latency_ms": 20.0});
    if let Some(camera) = camera {
        scenario["robots"][0]["devices"] = json!({"camera": {"driver": "video", "address": camera}});
    }
    json!({"scenario": scenario})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_inline_scenario_may_open_only_the_devices_the_server_allows() {
    let (allowed_port, allowed_seen) = counting_listener().await;
    let (other_port, other_seen) = counting_listener().await;
    let allowed = format!("tcp://127.0.0.1:{allowed_port}");
    let media = std::env::temp_dir().join(format!("fleetloc-api-media-{}", std::process::id()));
    std::fs::create_dir_all(&media).unwrap();
    let api =
        ApiConfig { devices: vec![allowed.clone()], media_dirs: vec![media.clone()], ..ApiConfig::default() };
    let app =
        app_with(super::ApiOptions { devices: DevicePolicy::new(&api, None).unwrap(), ..options(true) })
            .await;

    let dotdot = format!("{}/../../etc/passwd", media.display());
    let refused = [
        (inline(&allowed, &format!("tcp://127.0.0.1:{other_port}"), None), "robots[1].arcos.address", "tcp"),
        (inline(&allowed, "serial:///dev/ttyUSB7?baud=9600", None), "robots[1].arcos.address", "serial"),
        (
            inline(&allowed, &allowed, Some("rtsp://camera.local/stream")),
            "robots[0].devices.camera.address",
            "url",
        ),
        (inline(&allowed, &allowed, Some("/dev/video3")), "robots[0].devices.camera.address", "camera"),
        (inline(&allowed, &allowed, Some(&dotdot)), "robots[0].devices.camera.address", "file"),
    ];
    for (body, field, kind) in &refused {
        let r = post_json(&app, "/api/missions", Some(TOKEN), body.clone()).await;
        assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", r.text);
        assert_eq!(r.json()["field"], format!("scenario.{field}"), "{}", r.text);
        let says = r.json()["error"].as_str().unwrap().to_owned();
        // A file is refused for where it leads; every other device for not being allowed.
        let why = if *kind == "file" { "`..`" } else { "[api] devices" };
        assert!(says.contains(why), "{kind}: {says}");
    }
    // Nothing was started, and nothing opened: the check runs before a mission would start, so
    // there is nothing to wait for here (and the refused listener is asked again at the end, after
    // two missions have run).
    assert_eq!(get(&app, "/api/missions").await.json(), json!([]));
    assert_eq!((other_seen.load(Ordering::SeqCst), allowed_seen.load(Ordering::SeqCst)), (0, 0));
    let metrics = get(&app, "/metrics").await.text;
    for kind in ["tcp", "serial", "url", "camera", "file"] {
        assert!(
            metrics.contains(&format!("fleetloc_api_devices_refused_total{{kind=\"{kind}\"}} 1\n")),
            "{metrics}"
        );
    }
    // A shipped scenario by name is the server's own choice.
    let r =
        post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "paper", "time_scale": 4})).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let id = r.json()["id"].as_u64().unwrap();
    post_json(&app, &format!("/api/missions/{id}/stop"), Some(TOKEN), json!({})).await;
    super::tests::wait_state(&app, id, |s| s == "done" || s == "failed").await;
    // The allowed device is opened: both robots connect to it.
    let r = post_json(&app, "/api/missions", Some(TOKEN), inline(&allowed, &allowed, None)).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let opened = async {
        while allowed_seen.load(Ordering::SeqCst) < 2 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    };
    tokio::time::timeout(Duration::from_secs(10), opened).await.expect("the allowed device opened");
    assert_eq!(other_seen.load(Ordering::SeqCst), 0);
    let id = r.json()["id"].as_u64().unwrap();
    post_json(&app, &format!("/api/missions/{id}/stop"), Some(TOKEN), json!({})).await;
    super::tests::wait_state(&app, id, |s| s == "done" || s == "failed").await;
    std::fs::remove_dir_all(&media).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_read_only_token_reads_and_streams_but_may_not_start_or_stop() {
    let app = app_with(super::ApiOptions { read_token: Some(READ_TOKEN.into()), ..options(false) }).await;
    for uri in ["/api/fleet", "/api/missions", "/api/health", "/metrics", "/api/scenarios"] {
        assert_eq!(send(&app, "GET", uri, Some(READ_TOKEN), None).await.status, StatusCode::OK, "{uri}");
        assert_eq!(send(&app, "GET", uri, Some(TOKEN), None).await.status, StatusCode::OK, "{uri}");
        assert_eq!(get(&app, uri).await.status, StatusCode::UNAUTHORIZED, "{uri}");
    }
    let start = json!({"scenario": "paper"});
    let r = post_json(&app, "/api/missions", Some(READ_TOKEN), start).await;
    assert_eq!(r.status, StatusCode::FORBIDDEN, "{}", r.text);
    assert!(r.json()["error"].as_str().unwrap().contains("operator's token"), "{}", r.text);
    assert_eq!(
        post_json(&app, "/api/missions/1/stop", Some(READ_TOKEN), json!({})).await.status,
        StatusCode::FORBIDDEN
    );
    let wrong = "x".repeat(READ_TOKEN.len());
    assert_eq!(
        post_json(&app, "/api/missions", Some(&wrong), json!({})).await.status,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(send(&app, "GET", "/api/missions", Some(TOKEN), None).await.json(), json!([]));
    // The operator's token gets past the role check (to the body's own error).
    let r = post_json(&app, "/api/missions", Some(TOKEN), json!({"scenario": "nope"})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", r.text);
    // The stream, on a real socket: either token in the query (a browser cannot set headers on a
    // WebSocket), with the other parameters too; a wrong token, or none, refused.
    let addr = serve_on_loopback(&app).await;
    for token in [READ_TOKEN, TOKEN] {
        let url = format!("ws://{addr}/api/stream?types=pose&token={token}");
        let (_ws, reply) = tokio_tungstenite::connect_async(url).await.expect("the token streams");
        assert_eq!(reply.status(), StatusCode::SWITCHING_PROTOCOLS, "{token}");
    }
    let wrong = format!("{READ_TOKEN}x");
    for query in [String::new(), format!("?token={wrong}"), format!("?types=pose&token={}", &READ_TOKEN[1..])]
    {
        match tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream{query}")).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{query}")
            }
            other => panic!("a stream with {query:?}: {other:?}"),
        }
    }
}
