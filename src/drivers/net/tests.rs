use std::time::Duration;

use super::*;
use crate::drivers::clock::ManualClock;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Msg {
    id: u64,
    x: f64,
    v: Vec<f64>,
    note: Option<String>,
}

fn msg() -> Msg {
    Msg { id: 7, x: -1.25e-3, v: vec![0.1, 2.0, 1e300], note: None }
}

#[test]
fn messages_round_trip_and_bad_ones_are_refused_by_reason() {
    let bytes = encode(&msg()).unwrap();
    assert_eq!(&bytes[..4], b"FLW\x02");
    assert_eq!(decode::<Msg>(&bytes), Ok(msg()));

    assert_eq!(decode::<Msg>(b"{\"id\":7}"), Err(WireError::Foreign));
    assert_eq!(decode::<Msg>(b""), Err(WireError::Foreign));
    let mut other = bytes.clone();
    other[3] = 1;
    let e = decode::<Msg>(&other).unwrap_err();
    assert_eq!(e, WireError::Version(1));
    assert!(e.to_string().contains("version 1") && e.to_string().contains("speaks 2"), "{e}");
    assert!(matches!(decode::<Msg>(&bytes[..bytes.len() - 3]), Err(WireError::Malformed(_))));
    // Another message type under the right header: malformed, not misread.
    assert!(matches!(decode::<Vec<String>>(&bytes), Err(WireError::Malformed(_))));

    let nan = Msg { v: vec![0.0, f64::NAN], ..msg() };
    match decode::<Msg>(&encode(&nan).unwrap()) {
        Err(WireError::Malformed(why)) => assert!(why.contains(".v[1]"), "{why}"),
        other => panic!("a NaN got through: {other:?}"),
    }
    let inf = Msg { x: f64::INFINITY, ..msg() };
    assert!(matches!(decode::<Msg>(&encode(&inf).unwrap()), Err(WireError::Malformed(_))));
}

#[test]
fn keys_refuse_what_would_break_the_key_space() {
    let keys = Keys::new("paper-1").unwrap();
    assert_eq!(keys.of("amigo_2", "to_member").unwrap(), "fleetloc/paper-1/amigo_2/to_member");
    assert!(matches!(Keys::new("a/b"), Err(NetError::Key { what: "group", .. })));
    assert!(matches!(Keys::new(""), Err(NetError::Key { .. })));
    assert!(matches!(keys.of("**", "x"), Err(NetError::Key { what: "robot id", .. })));
}

/// A free loopback port (taken and let go: good enough for a test).
pub(crate) fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).unwrap_or(17447)
}

pub(crate) async fn pair(group: &str) -> (Net, Net) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let leader =
        Net::open(&NetConfig { group: group.into(), listen: vec![endpoint.clone()], connect: vec![] })
            .await
            .unwrap();
    let member =
        Net::open(&NetConfig { group: group.into(), listen: vec![], connect: vec![endpoint] }).await.unwrap();
    (leader, member)
}

async fn eventually(what: &str, mut ok: impl FnMut() -> bool) {
    for _ in 0..100 {
        if ok() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    panic!("{what}: not within 3 s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_link_over_zenoh_carries_both_ways_stamps_arrivals_and_knows_its_peer() {
    let (ln, mn) = pair("t1").await;
    let (lc, mc) = (Arc::new(ManualClock::new(1_000)), Arc::new(ManualClock::new(5_000)));
    let mut leader: ZenohEndpoint<Msg, u32> =
        ZenohEndpoint::open(&ln, "m1", Side::Leader, lc.clone()).await.unwrap();
    let mut member: ZenohEndpoint<u32, Msg> =
        ZenohEndpoint::open(&mn, "m1", Side::Member, mc.clone()).await.unwrap();
    eventually("each end sees the other", || leader.peer() == Peer::Alive && member.peer() == Peer::Alive)
        .await;

    let mut got = Vec::new();
    eventually("leader → member", || {
        leader.send(msg()).unwrap();
        got.extend(member.poll());
        !got.is_empty()
    })
    .await;
    assert!(got.iter().all(|r| r.msg == msg() && r.arrived_ns == 5_000), "stamped in the member's clock");
    member.send(42).unwrap();
    let mut back = Vec::new();
    eventually("member → leader", || {
        back.extend(leader.poll());
        !back.is_empty()
    })
    .await;
    assert_eq!(back, vec![Received { arrived_ns: 1_000, msg: 42 }]);

    // Something else publishing on the member's key: counted, reported once, never delivered.
    let key = ln.keys.of("m1", "to_member").unwrap();
    for _ in 0..3 {
        ln.session.put(&key, b"hello".to_vec()).await.unwrap();
    }
    eventually("foreign messages counted", || member.refused().get("foreign") == Some(&3)).await;
    let notices = member.notices();
    assert_eq!(notices.len(), 2, "first and second (a power of two): {notices:?}");
    assert!(notices[0].contains("m1's leader") && notices[0].contains("FLW"), "{notices:?}");
    assert!(member.poll().iter().all(|r| r.msg == msg()), "only the leader's messages are delivered");

    drop(member);
    eventually("the leader knows its member is gone", || leader.peer() == Peer::Gone).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_closed_process_is_gone_for_its_peer_within_a_second_and_simulated_samples_follow_their_world() {
    let (ln, mn) = pair("t2").await;
    let clock = WorldClock::default();
    let watch = WorldWatch::open(&mn, "m2").await.unwrap();
    let mut source: SampleSource<u32> = SampleSource::open(&mn, "m2", "odometer", clock.clone()).unwrap();
    let publisher = SamplePublisher::open(&ln, "m2", "odometer", 1_700_000_000_000_000_000).await.unwrap();
    eventually("the member learns the world's origin", || {
        publisher.publish(vec![1u32]);
        watch.latest().is_some()
    })
    .await;
    assert_eq!(watch.latest(), Some(1_700_000_000_000_000_000));
    assert!(source.poll().unwrap().is_empty(), "no samples before the member follows that world");
    clock.set_epoch(1_700_000_000_000_000_000);
    assert!(clock.now_ns() > 0);
    let mut got = Vec::new();
    eventually("samples of the followed world", || {
        publisher.publish(vec![1u32, 2]);
        got.extend(source.poll().unwrap());
        got.windows(2).any(|w| w == [1, 2])
    })
    .await;
    assert!(got.iter().all(|&x| x == 1 || x == 2), "{got:?}");

    let leader: ZenohEndpoint<u32, u32> =
        ZenohEndpoint::open(&ln, "m2", Side::Leader, Arc::new(ManualClock::new(0))).await.unwrap();
    {
        let _member: ZenohEndpoint<u32, u32> =
            ZenohEndpoint::open(&mn, "m2", Side::Member, Arc::new(ManualClock::new(0))).await.unwrap();
        eventually("alive", || leader.peer() == Peer::Alive).await;
    }
    mn.session.close().await.unwrap();
    let t0 = std::time::Instant::now();
    eventually("gone", || leader.peer() == Peer::Gone).await;
    assert!(t0.elapsed() < Duration::from_secs(2));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_goes_out_as_json_under_its_robot_and_type_and_a_follower_refuses_what_is_not() {
    let (ln, mn) = pair("t3").await;
    let feed = TelemetryFeed::open(&mn).await.unwrap();
    let publisher = TelemetryPublisher::new(&ln);
    let expected = [
        "fleetloc/t3/telemetry/amigo-1/pose",
        "fleetloc/t3/telemetry/mission",
        // A source name that is no key chunk is no robot's.
        "fleetloc/t3/telemetry/health",
    ];
    let mut heard = BTreeMap::new();
    for _ in 0..100 {
        publisher.publish(Some("amigo-1"), "pose", r#"{"type":"pose","robot":"amigo-1"}"#.into()).await;
        publisher.publish(None, "mission", r#"{"type":"mission"}"#.into()).await;
        publisher.publish(Some("a/*"), "health", r#"{"type":"health"}"#.into()).await;
        heard.extend(feed.take());
        if expected.iter().all(|k| heard.contains_key(*k)) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    assert_eq!(heard.len(), 3, "{heard:?}");
    assert!(expected.iter().all(|k| heard.contains_key(*k)), "{heard:?}");
    assert_eq!(heard["fleetloc/t3/telemetry/amigo-1/pose"]["robot"], "amigo-1");

    ln.session.put("fleetloc/t3/telemetry/mission", b"\xff\x00".to_vec()).await.unwrap();
    eventually("a payload that is not JSON is refused", || {
        let notices = feed.notices();
        assert!(
            notices.iter().all(|n| n.contains("malformed") && n.contains("telemetry/mission")),
            "{notices:?}"
        );
        !notices.is_empty()
    })
    .await;
}
