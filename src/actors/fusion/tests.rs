//! The fusion actor between a scripted leader and a recording proxy: a detection's range read
//! from the laser scans around its capture time (§II), not from the scan nearest it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};

use nalgebra::Matrix3;
use ractor::Actor;

use super::*;
use crate::actors::test_actors::{eventually, LeaderScript, Log, Recorder, ScriptedLeader};
use crate::drivers::clock::ManualClock;
use crate::model::laser::disc_scan;

/// A leader standing at the origin, facing +x, at every time.
fn at_origin(_: i64) -> Belief {
    Belief::new(Pose2::identity(), Matrix3::identity() * 1e-6)
}

const BEARING_RAD: f64 = 0.5;
const BODY_M: f64 = 0.18;
const COLUMN_M: f64 = 0.04;

/// A scan of member m1's body (0.18 m) with its centre `d` metres away at 0.5 rad, a wall behind.
fn scan(stamp_ns: i64, d: f64) -> LaserSample {
    LaserSample { stamp_ns, scan: disc_scan(&LaserSpec::leuze_rod4(), d, BEARING_RAD, BODY_M, 10.0) }
}

/// A frame captured at `stamp_ns` that saw m1's column at 0.5 rad, as wide as it is at `d`.
fn detection(stamp_ns: i64, d: f64) -> DetectionBatch {
    DetectionBatch {
        stamp_ns,
        detections: vec![Detection {
            target: TargetId::Member("m1".into()),
            bearing_rad: BEARING_RAD,
            angular_width_rad: 2.0 * (COLUMN_M / d).asin(),
            bearing_sigma_rad: 1e-5,
            row_time_ns: 0,
            truncated: false,
            confidence: 1.0,
        }],
        occluded: Vec::new(),
        detection_ns: 40_000_000,
        detected_ns: stamp_ns + 40_000_000,
    }
}

/// The fusion with the leader standing at the origin and m1's proxy recording what it is sent.
async fn fusion_at_origin() -> (ActorRef<FusionMsg>, Log) {
    let (leader, _) =
        Actor::spawn(None, ScriptedLeader, LeaderScript { now_ns: 0, at: at_origin }).await.unwrap();
    let log: Log = Arc::new(Mutex::new(Vec::new()));
    let (proxy, _) = Actor::spawn(None, Recorder, log.clone()).await.unwrap();
    let (fusion, _) = Actor::spawn(None, FusionActor, fusion_args(leader, proxy, None)).await.unwrap();
    (fusion, log)
}

#[tokio::test(start_paused = true)]
async fn a_detection_between_two_scans_is_ranged_by_interpolating_them() {
    let (fusion, log) = fusion_at_origin().await;
    // m1 drives away from the leader: its centre 2.0 m off in the scan at 1.0 s, 2.4 m in the
    // scan at 1.1 s, 3.0 m in the scan at 1.5 s.
    tell(&fusion, FusionMsg::Laser(vec![scan(1_000_000_000, 2.0), scan(1_100_000_000, 2.4)]));
    // By hand: captured at 1.025 s (a quarter of the way from the first scan to the second) it
    // was 2.0 + 0.25·0.4 = 2.1 m away; at 1.075 s, 2.3 m. At 1.2 s only the scan at 1.1 s is
    // within 150 ms (1.0 s and 1.5 s are farther): 2.4 m, that scan's, not a blend.
    tell(&fusion, FusionMsg::Detections(detection(1_025_000_000, 2.1)));
    tell(&fusion, FusionMsg::Detections(detection(1_075_000_000, 2.3)));
    tell(&fusion, FusionMsg::Detections(detection(1_200_000_000, 2.4)));
    tell(&fusion, FusionMsg::Laser(vec![scan(1_500_000_000, 3.0)]));
    let stats = ractor::call!(fusion, FusionMsg::Stats).unwrap();
    assert_eq!(stats.rejected, BTreeMap::new(), "{stats:?}");
    let expected = [(1_025_000_000, 2.1), (1_075_000_000, 2.3), (1_200_000_000, 2.4)];
    let fixes = || -> Vec<(i64, f64, f64)> {
        log.lock()
            .unwrap()
            .iter()
            .filter_map(|m| match m {
                // (during initialization a member's sighting is a position fix for it)
                ProxyMsg::Init { stamp_ns, fix, .. } => Some((*stamp_ns, fix.position.x, fix.position.y)),
                _ => None,
            })
            .collect()
    };
    let fixes = eventually("three fixes of m1 at the proxy", || {
        let f = fixes();
        (f.len() >= expected.len()).then_some(f)
    })
    .await;
    assert_eq!(fixes.len(), expected.len(), "{fixes:?}");
    for ((t, x, y), (t_expected, d)) in fixes.iter().zip(expected) {
        assert_eq!(*t, t_expected);
        let (x_expected, y_expected) = (d * BEARING_RAD.cos(), d * BEARING_RAD.sin());
        assert!(
            (x - x_expected).abs() < 1e-6 && (y - y_expected).abs() < 1e-6,
            "at {t} ns: ({x:.4}, {y:.4}), expected {d} m at 0.5 rad = ({x_expected:.4}, {y_expected:.4})"
        );
    }
}

#[tokio::test(start_paused = true)]
async fn a_member_with_something_nearer_at_its_column_s_edge_is_not_fused() {
    let (fusion, log) = fusion_at_origin().await;
    // m1's body 2 m away; a thin pole 1 m away just past its column's left edge, which nothing
    // the fusion knows of explains (m1 is the only member).
    let spec = LaserSpec::leuze_rod4();
    let mut sample = scan(1_000_000_000, 2.0);
    let edge = BEARING_RAD + (COLUMN_M / 2.0).asin();
    for k in 1..=2 {
        let i = spec.beam_index(edge + k as f64 * spec.step_rad).unwrap();
        sample.scan.ranges_m[i] = Some(1.0);
    }
    tell(&fusion, FusionMsg::Laser(vec![sample]));
    tell(&fusion, FusionMsg::Detections(detection(1_000_000_000, 2.0)));
    let stats = ractor::call!(fusion, FusionMsg::Stats).unwrap();
    assert_eq!(stats.rejected, BTreeMap::from([("nearer_at_an_edge", 1)]), "{stats:?}");
    assert!(log.lock().unwrap().iter().all(|m| !matches!(m, ProxyMsg::Init { .. })), "not fused");
}

/// The fusion's arguments for one member m1 behind `proxy`, with the formation plan given.
fn fusion_args(
    leader: ActorRef<RobotMsg>,
    proxy: ActorRef<ProxyMsg>,
    formation: Option<Formation>,
) -> FusionArgs {
    FusionArgs {
        leader,
        proxies: BTreeMap::from([("m1".to_owned(), proxy)]),
        resolver: None,
        timebase: Timebase { clock: Arc::new(ManualClock::new(0)), factor: 1.0 },
        laser: LaserSpec::leuze_rod4(),
        laser_mount: Pose2::identity(),
        camera_mount: Pose2::identity(),
        camera_half_view_rad: 0.5,
        pan_limits: (-3.0, 3.0),
        pan_command: Arc::new(Mutex::new(None)),
        landmarks: BTreeMap::new(),
        frame_landmarks: ["A".into(), "B".into()],
        members: BTreeMap::from([("m1".to_owned(), BODY_M)]),
        planned_members: BTreeMap::new(),
        formation,
        member_columns: BTreeMap::from([("m1".to_owned(), COLUMN_M)]),
        member_tops_above_camera_m: BTreeMap::from([("m1".to_owned(), -0.55)]),
        band_bottoms_m: BTreeMap::new(),
        max_target_speed_mps: 0.6,
        max_fix_disagreement_rad: 0.1,
        range_sigma_m: 0.01,
        bearing_sigma_rad: 0.001,
        gaze_every_ns: 100_000_000,
        backlog: Default::default(),
        latency: Default::default(),
    }
}

#[tokio::test(start_paused = true)]
async fn a_member_first_seen_mid_run_is_given_its_own_place_s_heading_on_the_course() {
    // The course: a left circle of radius 2.5 m from the leader at the origin, heading +x. m1's
    // place is 2.5 m further along it: a turn of 1 rad on, so it heads 1 rad, and from the
    // leader it lies along the chord, at half the turn (0.5 rad) and 2·2.5·sin 0.5 = 2.397 m.
    // Found there mid-run without an estimate, it is initialized with its place's heading (1 rad),
    // not the leader's (0).
    use crate::model::course::{Course, Segment};
    use crate::model::formation::Formation;
    use crate::model::pose::LandmarkFrame;
    let (leader, _) =
        Actor::spawn(None, ScriptedLeader, LeaderScript { now_ns: 0, at: at_origin }).await.unwrap();
    let log: Log = Arc::new(Mutex::new(Vec::new()));
    let (proxy, _) = Actor::spawn(None, Recorder, log.clone()).await.unwrap();
    let course = Course::new(
        Pose2::identity(),
        vec![Segment::Arc { radius_m: 2.5, sweep_rad: 2.0 * std::f64::consts::PI }],
        true,
    );
    let frame =
        LandmarkFrame::from_landmarks(nalgebra::Point2::new(0.0, 0.0), nalgebra::Point2::new(1.0, 0.0))
            .unwrap();
    let formation = Formation::new(course, frame, BTreeMap::from([("m1".to_owned(), (2.5, 0.0))]));
    let (fusion, _) =
        Actor::spawn(None, FusionActor, fusion_args(leader, proxy, Some(formation))).await.unwrap();
    tell(&fusion, FusionMsg::SetPhase(Phase::Run));
    let d = 5.0 * 0.5f64.sin();
    tell(&fusion, FusionMsg::Laser(vec![scan(1_000_000_000, d), scan(1_100_000_000, d)]));
    tell(&fusion, FusionMsg::Detections(detection(1_050_000_000, d)));
    let hint = eventually("m1 initialized", || {
        log.lock().unwrap().iter().find_map(|m| match m {
            ProxyMsg::Init { heading_hint, .. } => Some(*heading_hint),
            _ => None,
        })
    })
    .await;
    let hint = hint.expect("a heading hint mid-run");
    assert!((hint - 1.0).abs() < 1e-3, "heading hint {hint:.4} rad, its place's is 1 rad");
}
