//! The stream on a real loopback socket: the filters, the snapshot a new client gets, `rate_hz`,
//! and a client that stops reading.
//!
//! Every test first publishes a pose and waits until the fan-out has broadcast it, then connects
//! and reads that pose from the client's snapshot before it publishes anything else. Reading it
//! proves the client has subscribed (it subscribes before it asks the hub for the snapshot) and
//! that nothing published afterwards can be in the snapshot too, so every later event arrives at
//! most once and none is lost to a client that was not yet listening.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::Ordering;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use ractor::ActorRef;
use serde_json::{json, Value};

use super::tests::{app, serve_on_loopback, App};
use crate::actors::supervisor::MissionState;
use crate::actors::telemetry::{
    HealthEvent, HealthKind, HubMsg, MissionEvent, ObservationEvent, PoseEvent, RobotStatus, SourceId,
    TelemetryEvent,
};
use crate::drivers::provider::DriverKind;
use crate::model::observation::ObservationKind;

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;
type WsMessage = tokio_tungstenite::tungstenite::Message;

/// How long a test waits for a frame (on the paused clock this is tokio's time). Only the rate test
/// runs there: tokio advances a paused clock whenever every task waits, also while a frame is on
/// its way through a socket, so a test that reads a socket under a timeout there can see the
/// timeout fire first (the filter tests did, deterministically, after a client's own message);
/// they rely on the order of events instead, on the real clock.
const FRAME_DEADLINE: Duration = Duration::from_secs(20);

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

fn status(robot: &str, fused: u64) -> TelemetryEvent {
    TelemetryEvent::Status(RobotStatus { robot: robot.into(), fused, ..RobotStatus::default() })
}

fn health(robot: &str, message: &str) -> TelemetryEvent {
    TelemetryEvent::Health(HealthEvent {
        source: SourceId::driver(robot, DriverKind::Laser),
        kind: HealthKind::Failed,
        message: message.into(),
        rate_hz: None,
        last_sample_age_s: None,
        backlog: None,
    })
}

fn observation(robot: &str, stamp_ns: i64) -> TelemetryEvent {
    TelemetryEvent::Observation(ObservationEvent {
        robot: robot.into(),
        stamp_ns,
        kind: ObservationKind::Landmark,
        fused: true,
        reason: None,
    })
}

fn mission(id: u64) -> TelemetryEvent {
    TelemetryEvent::Mission(MissionEvent {
        mission_id: id,
        state: MissionState::Running,
        message: String::new(),
    })
}

async fn hub(app: &App) -> ActorRef<HubMsg> {
    app.hub().await
}

/// Publishes `events` and returns once the fan-out has broadcast the last of them: the hub's
/// snapshot then holds them, and no client connecting later gets them from the stream as well.
async fn publish_settled(app: &App, hub: &ActorRef<HubMsg>, events: Vec<TelemetryEvent>) {
    let mut frames = app.state.frames().subscribe();
    let last = serde_json::to_string(events.last().unwrap()).unwrap();
    for e in events {
        hub.cast(HubMsg::Publish(e)).unwrap();
    }
    tokio::time::timeout(FRAME_DEADLINE, async {
        while frames.recv().await.unwrap().json.as_str() != last {}
    })
    .await
    .expect("the fan-out broadcasts what the hub was given");
}

/// A served app whose hub already holds `seed` (broadcast, so in every snapshot), and a client
/// subscribed with `query`, its snapshot still to read.
async fn served_with(
    seed: Vec<TelemetryEvent>,
    query: &str,
) -> (App, std::net::SocketAddr, ActorRef<HubMsg>, Ws) {
    let app = app(true).await;
    let addr = serve_on_loopback(&app).await;
    let hub = hub(&app).await;
    publish_settled(&app, &hub, seed).await;
    let ws = connect(addr, query).await;
    (app, addr, hub, ws)
}

async fn connect(addr: std::net::SocketAddr, query: &str) -> Ws {
    tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream?{query}")).await.unwrap().0
}

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(FRAME_DEADLINE, ws.next())
            .await
            .unwrap_or_else(|_| panic!("no frame in {FRAME_DEADLINE:?}"));
        match m.expect("stream open").expect("no socket error") {
            WsMessage::Text(t) => return serde_json::from_str(&t).unwrap(),
            _ => continue,
        }
    }
}

/// The next frame, which must be the pose of `robot` stamped `stamp_ns`.
async fn expect_pose(ws: &mut Ws, robot: &str, stamp_ns: i64) -> Value {
    let f = next_json(ws).await;
    assert_eq!(
        (f["type"].as_str(), f["robot"].as_str(), f["stamp_ns"].as_i64()),
        (Some("pose"), Some(robot), Some(stamp_ns)),
        "{f}"
    );
    f
}

/// `(type, whom, which)` of a frame built by this file's helpers.
fn key(f: &Value) -> (String, String, i64) {
    let kind = f["type"].as_str().unwrap().to_owned();
    let (whom, which) = match kind.as_str() {
        "pose" | "observation" => (f["robot"].as_str().unwrap().to_owned(), f["stamp_ns"].as_i64().unwrap()),
        "status" => (f["robot"].as_str().unwrap().to_owned(), f["fused"].as_i64().unwrap()),
        "health" => {
            (f["source"].as_str().unwrap().to_owned(), f["message"].as_str().unwrap().parse().unwrap())
        }
        "mission" => (String::new(), f["mission_id"].as_i64().unwrap()),
        other => panic!("unexpected frame type {other}: {f}"),
    };
    (kind, whom, which)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stream_filters_by_robot_and_type_on_a_real_socket() {
    let (_app, addr, hub, mut ws) =
        served_with(vec![pose("amigo-1", 0), pose("leader", 0)], "robots=leader&types=pose").await;
    // The snapshot sends amigo-1 before leader (sorted by id): leader first means amigo-1 was left out.
    let f = expect_pose(&mut ws, "leader", 0).await;
    assert_eq!(f["cov"].as_array().unwrap().len(), 9);
    for i in 1..=3 {
        // What the filter refuses goes first: had any of it passed, it would arrive before leader's.
        hub.cast(HubMsg::Publish(pose("amigo-1", i))).unwrap();
        hub.cast(HubMsg::Publish(health("leader", "1"))).unwrap();
        hub.cast(HubMsg::Publish(pose("leader", i))).unwrap();
        expect_pose(&mut ws, "leader", i).await;
    }

    // The client changes its subscription with a message.
    ws.send(WsMessage::Text(r#"{"robots": ["amigo-1"]}"#.into())).await.unwrap();
    let ack = next_json(&mut ws).await;
    assert_eq!(ack, json!({"type": "subscribed", "robots": ["amigo-1"], "types": ["pose"], "rate_hz": null}));
    ws.send(WsMessage::Text(r#"{"types": ["bogus"]}"#.into())).await.unwrap();
    let err = next_json(&mut ws).await;
    assert_eq!(err["type"], "error", "{err}");
    assert_eq!(err["field"], "types");
    hub.cast(HubMsg::Publish(pose("leader", 4))).unwrap();
    hub.cast(HubMsg::Publish(pose("amigo-1", 4))).unwrap();
    expect_pose(&mut ws, "amigo-1", 4).await;

    // A second client gets the latest pose of every robot at once, sorted by id: both stamp 4
    // (the fan-out has broadcast both, since the first client got the later one).
    let mut late = connect(addr, "types=pose").await;
    expect_pose(&mut late, "amigo-1", 4).await;
    expect_pose(&mut late, "leader", 4).await;
    // And nothing more of them: the next frame is the next pose published.
    hub.cast(HubMsg::Publish(pose("leader", 5))).unwrap();
    expect_pose(&mut late, "leader", 5).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_event_a_subscription_names_arrives_and_no_other() {
    let (_app, _addr, hub, mut ws) =
        served_with(vec![pose("leader", 0)], "robots=leader,amigo-1&types=pose,health,mission").await;
    expect_pose(&mut ws, "leader", 0).await;
    for i in 1..=3 {
        // Of each kind one event per robot, so that none supersedes another; the mission event
        // (about no robot, so it passes the robot filter) goes last: any frame that should not
        // pass would arrive before it.
        let mut expected = BTreeSet::new();
        for robot in ["leader", "amigo-1", "amigo-2"] {
            for e in [
                pose(robot, i),
                status(robot, i as u64),
                health(robot, &i.to_string()),
                observation(robot, i),
            ] {
                hub.cast(HubMsg::Publish(e)).unwrap();
            }
            if robot != "amigo-2" {
                expected.insert(("pose".to_owned(), robot.to_owned(), i));
                expected.insert(("health".to_owned(), format!("{robot}/laser"), i));
            }
        }
        hub.cast(HubMsg::Publish(mission(i as u64))).unwrap();
        expected.insert(("mission".to_owned(), String::new(), i));
        let mut got = Vec::new();
        while got.last().is_none_or(|k: &(String, String, i64)| k.0 != "mission") {
            got.push(key(&next_json(&mut ws).await));
        }
        assert_eq!(got.len(), expected.len(), "round {i}: {got:?}");
        assert_eq!(got.into_iter().collect::<BTreeSet<_>>(), expected, "round {i}");
    }
}

#[tokio::test(start_paused = true)]
async fn rate_hz_caps_the_batches_a_client_gets_not_what_the_fleet_publishes() {
    let (_app, _addr, hub, mut ws) =
        served_with(vec![pose("amigo-1", 0), pose("leader", 0)], "types=pose&rate_hz=5").await;
    expect_pose(&mut ws, "amigo-1", 0).await;
    expect_pose(&mut ws, "leader", 0).await;
    // 10 s of poses at 50 Hz for each robot (500 each), read as they come.
    const LAST: i64 = 500;
    let reader = tokio::spawn(async move {
        let mut arrivals: BTreeMap<String, Vec<(tokio::time::Instant, i64)>> = BTreeMap::new();
        while arrivals.values().filter(|a| a.last().is_some_and(|&(_, s)| s == LAST)).count() < 2 {
            let f = next_json(&mut ws).await;
            let entry = arrivals.entry(f["robot"].as_str().unwrap().to_owned()).or_default();
            entry.push((tokio::time::Instant::now(), f["stamp_ns"].as_i64().unwrap()));
        }
        arrivals
    });
    let start = tokio::time::Instant::now();
    for i in 1..=LAST {
        tokio::time::sleep_until(start + Duration::from_millis(20) * i as u32).await;
        hub.cast(HubMsg::Publish(pose("leader", i))).unwrap();
        hub.cast(HubMsg::Publish(pose("amigo-1", i))).unwrap();
    }
    let arrivals = reader.await.unwrap();
    for (robot, a) in &arrivals {
        // 10 s at 5 batches per second: 50, give or take the batch that straddles each end (and
        // the first may follow the snapshot's at once, the throttle counting from it).
        let n = a.len();
        eprintln!("{robot}: {n} poses, stamps {:?}…", a.iter().take(5).map(|x| x.1).collect::<Vec<_>>());
        assert!((49..=51).contains(&n), "{robot}: {n} poses in 10 s at rate_hz=5 (published: 500)");
        // The newest wins: stamps only rise, and the last is the last published.
        assert!(a.windows(2).all(|w| w[0].1 < w[1].1), "{robot}: {a:?}");
        // No two batches closer than 1/5 s.
        let closest = a.windows(2).map(|w| w[1].0 - w[0].0).min().unwrap();
        assert!(closest >= Duration::from_millis(200), "{robot}: two batches {closest:?} apart");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_does_not_read_gets_the_latest_pose_and_never_stalls_the_hub() {
    let (app, _addr, hub, mut slow) = served_with(vec![pose("leader", 0)], "types=pose").await;
    expect_pose(&mut slow, "leader", 0).await;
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
            assert_eq!(snap.poses["leader"].stamp_ns, i, "the hub has taken every pose cast so far");
        }
    }
    // Now read everything: the newest pose arrives, most of the ones in between never do.
    let mut received = 0i64;
    let mut last = 0;
    loop {
        let f = next_json(&mut slow).await;
        let stamp = f["stamp_ns"].as_i64().unwrap();
        assert!(stamp > last, "pose {stamp} after {last}");
        last = stamp;
        received += 1;
        if stamp == N {
            break;
        }
    }
    assert!(received < N / 2, "received {received} of {N}: nothing was superseded");
    let m = app.state.metrics();
    let superseded = m.ws_frames_superseded.load(Ordering::Relaxed);
    let dropped = m.ws_frames_dropped.load(Ordering::Relaxed);
    eprintln!("received {received}, superseded {superseded}, dropped {dropped}");
    // The pose of the snapshot was the client's before the first of these was published.
    assert_eq!(received as u64 + superseded + dropped, N as u64, "every pose is sent, superseded or dropped");
}
