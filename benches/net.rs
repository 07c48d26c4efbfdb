//! The leader–member link over zenoh on loopback (TCP, one session per process as deployed, here
//! all in this process and its two cores):
//! - an observation from the leader's proxy to a member's agent, fused: from the send to the
//!   end of the EKF update through the agent's history, the agent polling its link every 2 ms as
//!   `MemberAgent` does — p50 / p99 / max;
//! - for offered loads from 1 000 to 200 000 observations a second from one leader to 12 members,
//!   each on its own session, how many are sent and how many arrive (a put under congestion is
//!   dropped, not queued without bound).
//!
//! `cargo bench --bench net` prints both.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleetloc::actors::member::{ToLeader, ToMember};
use fleetloc::config::Config;
use fleetloc::drivers::clock::Clock;
use fleetloc::drivers::link::LinkEndpoint;
use fleetloc::drivers::net::{Net, NetConfig, Side, ZenohEndpoint};
use fleetloc::model::belief::Belief;
use fleetloc::model::estimator::RobotEstimator;
use fleetloc::model::observation::{Observation, ObservedBy, PositionFix};
use fleetloc::model::pose::Pose2;
use fleetloc::model::relation::placed_at;
use nalgebra::{Matrix2, Matrix3, Point2};

/// Nanoseconds since the bench started: the one clock both ends read (one process).
#[derive(Debug)]
struct Since(Instant);

impl Clock for Since {
    fn now_ns(&self) -> i64 {
        self.0.elapsed().as_nanos() as i64
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// A reading of the member 2 m ahead of the leader, as fusion sends it.
fn observation() -> Observation {
    let leader = Belief::new(Pose2::new(0.0, 0.0, 0.0), Matrix3::from_diagonal_element(1e-4));
    Observation::ObservedBy(ObservedBy {
        observer: leader,
        range_m: 2.0,
        bearing_rad: 0.0,
        cov: Matrix2::new(1e-4, 0.0, 0.0, 1e-6),
    })
}

async fn open(group: &str, listen: Vec<String>, connect: Vec<String>) -> Net {
    Net::open(&NetConfig { group: group.into(), listen, connect }).await.unwrap()
}

async fn latency(endpoint: &str, clock: Arc<Since>) {
    let (ln, mn) = (
        open("bench", vec![endpoint.into()], vec![]).await,
        open("bench", vec![], vec![endpoint.into()]).await,
    );
    let mut proxy: ZenohEndpoint<ToMember, ToLeader> =
        ZenohEndpoint::open(&ln, "m", Side::Leader, clock.clone()).await.unwrap();
    let mut agent: ZenohEndpoint<ToLeader, ToMember> =
        ZenohEndpoint::open(&mn, "m", Side::Member, clock.clone()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;

    let cfg = Config::embedded_default().unwrap();
    let m = cfg.robots.iter().find(|r| r.id == "amigo-1").unwrap();
    let mut estimator = RobotEstimator::new(m.estimator_params(&cfg.filter));
    let fix = PositionFix::measured(Point2::new(2.0, 0.0), Matrix2::from_diagonal_element(1e-4));
    estimator.initialize_split(clock.now_ns(), placed_at(&fix, 0.0, 0.1));

    let (count, period) = (2_000, Duration::from_millis(5));
    let mut latencies = Vec::with_capacity(count);
    let mut poll = tokio::time::interval(Duration::from_millis(2));
    let mut sent = 0;
    let mut next_send = Instant::now();
    while latencies.len() < count && sent < count + 200 {
        poll.tick().await;
        if Instant::now() >= next_send {
            // Stamped with the capture time: now (the agent replays its history from there).
            let now_ns = clock.now_ns();
            let observe =
                ToMember::Observe { stamp_leader_ns: now_ns, sent_leader_ns: now_ns, obs: observation() };
            proxy.send(observe).unwrap();
            sent += 1;
            next_send += period;
        }
        let _ = estimator.on_odometer(clock.now_ns(), 0.0, 0.0);
        for r in agent.poll() {
            if let ToMember::Observe { stamp_leader_ns, obs, .. } = r.msg {
                let _ = estimator.apply_or_hold(stamp_leader_ns, obs);
                latencies.push((clock.now_ns() - stamp_leader_ns) as f64 * 1e-6);
            }
        }
    }
    latencies.sort_by(f64::total_cmp);
    println!(
        "observation leader → member, fused ({} of {sent} sent, agent polling every 2 ms): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        latencies.len(),
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        latencies.last().copied().unwrap_or(f64::NAN),
    );
    let _ = (ln.session.close().await, mn.session.close().await);
}

async fn throughput(endpoint: &str, clock: Arc<Since>) {
    const MEMBERS: usize = 12;
    const SECONDS: f64 = 2.0;
    let ln = open("bench-many", vec![endpoint.into()], vec![]).await;
    let mut proxies = Vec::new();
    let mut members = Vec::new();
    let received = Arc::new(AtomicU64::new(0));
    for i in 0..MEMBERS {
        let id = format!("m{i}");
        let mn = open("bench-many", vec![], vec![endpoint.into()]).await;
        let agent: ZenohEndpoint<ToLeader, ToMember> =
            ZenohEndpoint::open(&mn, &id, Side::Member, clock.clone()).await.unwrap();
        proxies.push(
            ZenohEndpoint::<ToMember, ToLeader>::open(&ln, &id, Side::Leader, clock.clone()).await.unwrap(),
        );
        members.push((mn, agent));
    }
    tokio::time::sleep(Duration::from_millis(800)).await;
    // Each member's agent drains its link every 2 ms, on its own task.
    let mut tasks = Vec::new();
    // (The members' sessions stay open in `sessions`: a dropped session is closed.)
    let mut sessions = Vec::new();
    for (session, mut agent) in members.drain(..) {
        sessions.push(session);
        let received = received.clone();
        tasks.push(tokio::spawn(async move {
            let mut poll = tokio::time::interval(Duration::from_millis(2));
            loop {
                poll.tick().await;
                received.fetch_add(agent.poll().len() as u64, Ordering::Relaxed);
            }
        }));
    }
    // Offered loads, all members together; the leader's own in the paper's group is ≈ 20 a
    // second per member (observations and clock-sync replies at 10 Hz each).
    for rate in [1_000u64, 10_000, 50_000, 200_000] {
        let before = received.load(Ordering::Relaxed);
        let per_ms = rate / 1000;
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        let start = Instant::now();
        let mut sent = 0u64;
        while start.elapsed().as_secs_f64() < SECONDS {
            tick.tick().await;
            for _ in 0..per_ms {
                let p = &mut proxies[(sent % MEMBERS as u64) as usize];
                let now_ns = clock.now_ns();
                p.send(ToMember::Observe {
                    stamp_leader_ns: now_ns,
                    sent_leader_ns: now_ns,
                    obs: observation(),
                })
                .unwrap();
                sent += 1;
            }
        }
        let elapsed = start.elapsed().as_secs_f64();
        tokio::time::sleep(Duration::from_millis(500)).await;
        let got = received.load(Ordering::Relaxed) - before;
        println!(
            "one leader to {MEMBERS} members, {rate} observations/s offered: {:.0}/s sent, {:.0}/s arrived ({:.1} % of those sent)",
            sent as f64 / elapsed,
            got as f64 / elapsed,
            100.0 * got as f64 / sent as f64
        );
    }
    tasks.iter().for_each(|t| t.abort());
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let port = |p: u16| format!("tcp/127.0.0.1:{p}");
    let free = || std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    runtime.block_on(async {
        let clock = Arc::new(Since(Instant::now()));
        latency(&port(free()), clock.clone()).await;
        throughput(&port(free()), clock).await;
    });
}
