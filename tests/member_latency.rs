//! The member's part of an observation's way, timed end to end through the real agent and proxy
//! over a simulated link of known latency: sent → taken by the member's estimator, capture → taken,
//! and taken → the corrected estimate published by the leader. On tokio's paused clock, so the
//! figures are the modelled waits alone and can be worked out by hand; the member's clock is a
//! quarter of a second ahead of the leader's, so a stage timed across the two clocks without the
//! member's clock estimate would be off by that much.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;
use std::time::Duration;

use fleetloc::actors::member::{AgentMsg, MemberProxy, ProxyArgs, ProxyMsg, ToLeader, ToMember};
use fleetloc::actors::supervisor::{Supervisor, SupervisorMsg};
use fleetloc::actors::Timebase;
use fleetloc::drivers::clock::ScaledClock;
use fleetloc::drivers::link::{sim_link, LinkParams};
use fleetloc::drivers::{GyroSample, OdometerSample};
use fleetloc::model::belief::Belief;
use fleetloc::model::observation::{Observation, ObservedBy, PositionFix};
use fleetloc::model::pose::Pose2;
use fleetloc::report::latency::Stage;
use nalgebra::{Matrix2, Matrix3, Point2};
use ractor::Actor;

const LINK_NS: i64 = 30_000_000;
/// How often the proxy and the agent (`common::member_agent`) poll the link.
const POLL_NS: i64 = 2_000_000;
const REPORT_NS: i64 = 100_000_000;
/// How long before it reaches the proxy each observation's frame was captured.
const CAPTURED_AGO_NS: i64 = 40_000_000;
/// The member's clock, ahead of the leader's.
const MEMBER_AHEAD_NS: i64 = 250_000_000;

#[tokio::test(start_paused = true)]
async fn the_member_stages_are_the_link_the_polling_and_the_wait_for_a_report() {
    let tb = Timebase { clock: Arc::new(ScaledClock::new(1.0)), factor: 1.0 };
    let sup = Supervisor::start().await.unwrap();
    let hub = ractor::call!(sup, SupervisorMsg::Hub).unwrap();
    let link = LinkParams { latency_mean_ns: LINK_NS, jitter_ns: 0, loss: 0.0, reorder: 0.0 };
    let (leader_end, member_end) = sim_link::<ToMember, ToLeader>(link, tb.clock.clone(), 5);
    let member_end = member_end.with_local_clock(MEMBER_AHEAD_NS, 0.0);
    let agent = common::member_agent(Box::new(member_end), &tb, None, REPORT_NS).await;
    let latency = fleetloc::actors::LatencyBoard::default();
    let proxy_args = ProxyArgs {
        id: "m".into(),
        link: Box::new(leader_end),
        hub,
        timebase: tb.clone(),
        poll_every_ns: POLL_NS,
        board: None,
        world_unix_ns: None,
        latency: latency.clone(),
    };
    let (proxy, _) = Actor::spawn(None, MemberProxy, proxy_args).await.unwrap();
    // The member stands at the origin; the leader sees it 1 m ahead of itself.
    let observation = Observation::ObservedBy(ObservedBy {
        observer: Belief::new(Pose2::new(-1.0, 0.0, 0.0), Matrix3::identity() * 1e-6),
        range_m: 1.0,
        bearing_rad: 0.0,
        cov: Matrix2::new(1e-4, 0.0, 0.0, 1e-6),
    });
    let mut sent = 0;
    for k in 1..=150 {
        tokio::time::sleep(Duration::from_millis(20)).await;
        let t = tb.now_ns();
        // The member's sensors are stamped in its own clock.
        let local = t + MEMBER_AHEAD_NS;
        agent.cast(AgentMsg::Gyro(vec![GyroSample { stamp_ns: local, yaw_rate_rad_s: 0.0 }])).unwrap();
        agent
            .cast(AgentMsg::Odometer(vec![OdometerSample { stamp_ns: local, left_mps: 0.0, right_mps: 0.0 }]))
            .unwrap();
        if k == 25 {
            let fix = PositionFix::measured(Point2::origin(), Matrix2::identity() * 1e-4);
            proxy.cast(ProxyMsg::Init { stamp_ns: t, fix, heading_hint: None }).unwrap();
        }
        // From 1 s on, an observation every 100 ms until 2.8 s (the last ones reported by 3 s).
        if (50..=140).contains(&k) && k % 5 == 0 {
            let stamp_ns = t - CAPTURED_AGO_NS;
            proxy.cast(ProxyMsg::Observe { stamp_ns, obs: observation }).unwrap();
            sent += 1;
        }
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let latency = latency.snapshot();
    let summary = |stage: Stage| latency.get(stage).map(|h| h.summary()).unwrap();
    let ms = |ns: i64| ns as f64 * 1e-6;
    // Sent → taken: the link's 30 ms and at most one poll of the agent (the clocks agree, so the
    // member's clock estimate adds nothing); within the histogram's 3 % either way.
    let to_member = summary(Stage::ObservationToMember);
    assert_eq!(to_member.count, sent, "every observation taken and reported: {to_member:?}");
    assert!(to_member.p50_ms >= ms(LINK_NS) * 0.97, "{to_member:?}");
    assert!(to_member.max_ms <= ms(LINK_NS + POLL_NS) * 1.03 + 0.5, "{to_member:?}");
    // Capture → taken: the 40 ms before it was handed over on top.
    let capture = summary(Stage::ObservedToMember);
    assert!(
        (capture.p50_ms - to_member.p50_ms - ms(CAPTURED_AGO_NS)).abs() < 3.0,
        "{capture:?} {to_member:?}"
    );
    // Taken → published: the wait for the next report (up to 100 ms), the link back, a poll.
    let published = summary(Stage::MemberToPublished);
    assert_eq!(published.count, sent);
    assert!(published.max_ms <= ms(REPORT_NS + LINK_NS + POLL_NS) * 1.03 + 0.5, "{published:?}");
    assert!(published.p50_ms >= ms(LINK_NS) * 0.97, "{published:?}");
    // The leader's stages are not the proxy's to time.
    assert!(latency.get(Stage::CaptureToDetection).is_none());
    proxy.stop(None);
    agent.stop(None);
    sup.stop(None);
}
