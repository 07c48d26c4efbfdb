use super::*;
use nalgebra::Matrix3;

fn sample(t: i64, path_m: f64, err_m: f64) -> TrackSample {
    let truth = Pose2::new(path_m, 0.0, 0.0);
    TrackSample {
        t_ns: t,
        path_m,
        truth,
        ar: Belief::new(Pose2::new(path_m + err_m, 0.0, 0.0), Matrix3::identity() * 1e-2),
        br: Some(Belief::new(Pose2::new(path_m + 10.0 * err_m, 0.0, 0.0), Matrix3::identity())),
    }
}

#[test]
fn samples_every_150_mm_of_path() {
    // 1 cm of path per sample: every 15th sample is a 150 mm mark.
    let track: Vec<TrackSample> = (0..=300).map(|k| sample(k, k as f64 * 0.01, 0.0)).collect();
    let points = sample_by_path(&track, 0.15, 0);
    assert_eq!(points.len(), 21);
    assert!((points[1].path_m - 0.15).abs() < 1e-9 && (points[20].path_m - 3.0).abs() < 1e-9);
    // Standing still adds no samples; a jump over several marks adds one.
    let still: Vec<TrackSample> = (0..100).map(|k| sample(k, 1.0, 0.0)).collect();
    assert_eq!(sample_by_path(&still, 0.15, 0).len(), 1);
}

#[test]
fn metrics_by_hand() {
    // Errors 3 cm (51 even marks) and 4 cm (50 odd ones): RMSE = √((51·9 + 50·16)/101) cm.
    let track: Vec<TrackSample> =
        (0..=100).map(|k| sample(k, k as f64 * 0.15, if k % 2 == 0 { 0.03 } else { 0.04 })).collect();
    let Scored { ar, br, trend_m_per_m: trend } = score(&track, 0.15, 0).unwrap();
    let br = br.unwrap();
    assert_eq!(ar.samples, 101);
    let ms: f64 = (51.0 * 9e-4 + 50.0 * 16e-4) / 101.0;
    assert!((ar.rmse_m - ms.sqrt()).abs() < 1e-9, "{}", ar.rmse_m);
    assert!((ar.max_m - 0.04).abs() < 1e-12 && (ar.final_m - 0.03).abs() < 1e-12);
    assert!((br.rmse_m - 10.0 * ms.sqrt()).abs() < 1e-9);
    assert!(trend.abs() < 1e-3);
    // NEES: e²/σ² with σ² = 0.01.
    assert!((ar.nees_mean - ms / 0.01).abs() < 1e-9);
    // Errors of 3–4 cm against σ = 10 cm: every point inside the 2σ ellipse.
    assert_eq!(ar.within_2sigma, 1.0);
    assert_eq!(ar.nees_band, crate::model::chi2::mean_band_95(3, 101));
    let growing: Vec<TrackSample> = (0..=100).map(|k| sample(k, k as f64 * 0.15, 0.001 * k as f64)).collect();
    let trend = score(&growing, 0.15, 0).unwrap().trend_m_per_m;
    assert!((trend - 0.001 / 0.15).abs() < 1e-9);
    // Nothing after the start: no score at all, rather than errors of zero.
    assert_eq!(score(&track, 0.15, 1_000), None);
    assert_eq!(score(&[], 0.15, 0), None);
}

fn outcome(tracks: BTreeMap<String, Vec<TrackSample>>) -> MissionOutcome {
    MissionOutcome {
        robots: vec![("leader".into(), "leader".into()), ("m1".into(), "member".into())],
        tracks,
        ..Default::default()
    }
}

#[test]
fn a_robot_never_localized_reports_no_errors_and_why() {
    let track: Vec<TrackSample> = (0..=20).map(|k| sample(k, k as f64 * 0.15, 0.02)).collect();
    let mut o = outcome(BTreeMap::from([("leader".to_owned(), track)]));
    let landmarks = BTreeMap::from([
        ("A".to_owned(), TargetTally { detected: 5, used: 5, bearing_only: 0, rejected: BTreeMap::new() }),
        ("B".to_owned(), TargetTally::default()),
    ]);
    let members = BTreeMap::from([(
        "m1".to_owned(),
        TargetTally {
            detected: 7,
            used: 0,
            bearing_only: 0,
            rejected: BTreeMap::from([("no_laser_range".into(), 2), ("occluded_by_member".into(), 5)]),
        },
    )]);
    o.camera =
        Some(CameraTallies::new(landmarks, members, [("no_laser_range", 9), ("landmark_fix_failed", 1)]));
    assert_eq!(o.camera.as_ref().unwrap().fix_failures, BTreeMap::from([("landmark_fix_failed".into(), 1)]));
    let r = o.report();
    let (leader, m1) = (&r.robots[0], &r.robots[1]);
    assert!(leader.localized && leader.not_localized_because.is_none());
    assert!((leader.ar.as_ref().unwrap().rmse_m - 0.02).abs() < 1e-9);
    assert!(!m1.localized);
    assert_eq!((m1.ar.as_ref(), m1.br.as_ref(), m1.ar_error_trend_m_per_m), (None, None, None));
    assert_eq!(
        m1.not_localized_because.as_deref(),
        Some("detected 7 times, no detection usable (occluded by member ×5, no laser range ×2)")
    );
    assert_eq!(r.not_localized(), vec![("m1", m1.not_localized_because.as_deref().unwrap())]);
    // In JSON: null, not 0.
    let json = serde_json::to_value(m1).unwrap();
    assert!(json["ar"].is_null() && json["br"].is_null() && json["localized"] == false);

    // The leader without a fix: each landmark says what became of it.
    let r = outcome(BTreeMap::new()).report();
    assert_eq!(
        r.robots[0].not_localized_because.as_deref(),
        Some("no landmark fix: the leader's camera pipeline reported no landmark")
    );
    let landmarks = BTreeMap::from([
        ("A".to_owned(), TargetTally { detected: 9, used: 9, bearing_only: 0, rejected: BTreeMap::new() }),
        ("B".to_owned(), TargetTally::default()),
    ]);
    assert_eq!(
        localized::why_leader_not_localized(&landmarks, &BTreeMap::new()),
        "no landmark fix: landmark A sighted 9 times; landmark B never detected (out of view, hidden, or its colour not found)"
    );
    let both = BTreeMap::from([
        ("A".to_owned(), TargetTally { detected: 9, used: 9, bearing_only: 0, rejected: BTreeMap::new() }),
        ("B".to_owned(), TargetTally { detected: 4, used: 4, bearing_only: 0, rejected: BTreeMap::new() }),
    ]);
    assert_eq!(
        localized::why_leader_not_localized(
            &both,
            &BTreeMap::from([("inconsistent_landmark_fix".into(), 4)])
        ),
        "no landmark fix: every landmark sighted, every fix failed (inconsistent landmark fix ×4)"
    );
    assert_eq!(
        localized::why_member_not_localized(Some(&TargetTally {
            detected: 3,
            used: 3,
            bearing_only: 0,
            rejected: BTreeMap::new()
        })),
        "fixed 3 times by the leader, but its agent reported no pose (link?)"
    );
    // A member missing from the camera's tallies was never detected; without a camera
    // pipeline at all nothing observes it.
    let camera = CameraTallies::default();
    assert_eq!(
        why_not_localized(Some(&camera), "m2", false),
        "never detected by the leader's camera (out of view, hidden, or its colour not found)"
    );
    assert_eq!(why_not_localized(None, "m2", false), "not observed: no camera pipeline observes it");
}
