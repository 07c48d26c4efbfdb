//! Stream latency: from a pose update published in the fleet (the telemetry hub) to its arrival
//! at WebSocket clients on loopback, with 5 robots at 20 Hz and 1, 10 and 100 clients. Clients,
//! server and publisher share this process (and its two cores): the figures include the clients'
//! own JSON parsing.
//!
//! `cargo bench --bench stream` prints p50 / p99 / max per client count.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleetloc::actors::supervisor::{Supervisor, SupervisorMsg};
use fleetloc::actors::telemetry::{HubMsg, PoseEvent, TelemetryEvent};
use fleetloc::api::{router, serve, ApiOptions, ApiState};
use futures_util::StreamExt;

const ROBOTS: usize = 5;
const RATE_HZ: f64 = 20.0;
const SECONDS: f64 = 5.0;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

async fn run(clients: usize, addr: std::net::SocketAddr, hub: &ractor::ActorRef<HubMsg>, epoch: Instant) {
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::new(Mutex::new(Vec::new()));
    // Robots named per run, so that a client's first frames (the latest state of every robot it
    // subscribes to) are never the previous run's poses.
    let names: Vec<String> = (0..ROBOTS).map(|r| format!("c{clients}-robot-{r}")).collect();
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let url = format!("ws://{addr}/api/stream?types=pose&robots={}", names.join(","));
        let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
        let lat = latencies.clone();
        tasks.push(tokio::spawn(async move {
            while let Some(Ok(msg)) = ws.next().await {
                if let tokio_tungstenite::tungstenite::Message::Text(t) = msg {
                    let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                    let sent_ns = v["stamp_ns"].as_i64().unwrap();
                    let now_ns = epoch.elapsed().as_nanos() as i64;
                    if sent_ns > 0 {
                        lat.lock().unwrap().push((now_ns - sent_ns) as f64 * 1e-6);
                    }
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let mut tick = tokio::time::interval(period);
    let rounds = (SECONDS * RATE_HZ) as usize;
    for _ in 0..rounds {
        tick.tick().await;
        for name in &names {
            let stamp_ns = epoch.elapsed().as_nanos() as i64;
            let pose = PoseEvent {
                robot: name.clone(),
                stamp_ns,
                x_m: 1.0,
                y_m: 2.0,
                heading_rad: 0.1,
                cov: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-3],
                dead_reckoning: Some([1.0, 2.0, 0.1]),
                truth: None,
            };
            hub.cast(HubMsg::Publish(TelemetryEvent::Pose(pose))).unwrap();
        }
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    for t in tasks {
        t.abort();
    }
    let mut l = std::mem::take(&mut *latencies.lock().unwrap());
    l.sort_by(|a, b| a.total_cmp(b));
    let expected = clients * rounds * ROBOTS;
    println!(
        "stream latency, {ROBOTS} robots at {RATE_HZ} Hz, {clients:>3} client(s): p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} of {} poses received)",
        percentile(&l, 0.5),
        percentile(&l, 0.99),
        l.last().copied().unwrap_or(f64::NAN),
        l.len(),
        expected
    );
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    runtime.block_on(async {
        let sup = Supervisor::start().await.unwrap();
        let options = ApiOptions {
            token: "bench-token-0123456789".into(),
            read_token: None,
            open_reads: true,
            scenarios: Default::default(),
            devices: Default::default(),
            store: None,
            recordings: None,
        };
        let state = ApiState::start(sup.clone(), options).await.unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(serve(listener, router(state), std::future::pending()));
        let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
        let epoch = Instant::now();
        for clients in [1, 10, 100] {
            run(clients, addr, &hub, epoch).await;
        }
        sup.stop(None);
    });
}
