//! A short window of UTIAS MRCLAM Dataset 6 replayed through the robot actors, with asserted
//! error bounds for both protocols. The dataset is read from `FLEETLOC_MRCLAM_DIR`, or from
//! `../shared/data/mrclam/Dataset6` next to the clone (as on the project's machines); without it
//! the test fails and says where to put it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use fleetloc::cli::{replay_mrclam, ReplayMrclamArgs};
use fleetloc::config::replay::Protocol;
use fleetloc::eval::replay::ReplayReport;

fn dataset6() -> PathBuf {
    fleetloc::drivers::recorded::mrclam::locate_dataset6(std::path::Path::new(env!("CARGO_MANIFEST_DIR")))
        .unwrap_or_else(|tried| {
            panic!("MRCLAM Dataset 6 not found in {tried:?}: set FLEETLOC_MRCLAM_DIR to its directory")
        })
}

fn replay(protocol: Protocol, window_s: f64) -> ReplayReport {
    let window_s = fleetloc::eval::run::WindowLength::Seconds(window_s);
    let args = ReplayMrclamArgs {
        dir: dataset6(),
        protocol,
        window_s,
        start_s: 0.0,
        params: None,
        report: None,
        out: None,
    };
    replay_mrclam(&args).unwrap().report
}

#[test]
fn colo_protocol_on_two_minutes_of_dataset_6() {
    let r = replay(Protocol::Colo, 120.0);
    assert!((r.window_s - 120.0).abs() < 1e-9);
    assert!(r.overall.bins >= 110, "{} one-second bins scored", r.overall.bins);
    // Measured 0.115 m (the published best over the full 600 s is 0.147 m, heading from truth).
    assert!(
        r.overall.mean_position_error_m < 0.14,
        "mean position error {:.3} m",
        r.overall.mean_position_error_m
    );
    // Per robot, as measured (the replay is deterministic): position RMSE m, heading RMSE °,
    // observations fused, NEES. Bounds at twice (half for the counts); NEES within 10 %: the
    // mean of ≈ 2400 NEES values (20 Hz) of a consistent 3-dof filter would be 3.0 ± 0.1 if they
    // were independent. With split CI and the parameters chosen outside the scored window every
    // robot is at 1.1–3.5 over 600 s; here at 1.1–3.5 too (the plain update gave 3.2–7.7) — #17.
    let measured = [
        ("robot1", 0.0537, 4.10, 343, 1.8704),
        ("robot2", 0.2209, 10.09, 319, 3.5395),
        ("robot3", 0.0650, 2.52, 518, 1.1241),
        ("robot4", 0.2559, 4.68, 61, 1.8290),
        ("robot5", 0.1298, 9.83, 217, 1.6002),
    ];
    assert_eq!(r.robots.len(), measured.len());
    for (x, (id, rmse_m, heading_deg, fused, nees)) in r.robots.iter().zip(measured) {
        let s = &x.score;
        assert_eq!(x.id, id);
        assert!(s.estimate.position_rmse_m < 2.0 * rmse_m, "{id}: RMSE {:.4} m", s.estimate.position_rmse_m);
        assert!(
            s.estimate.heading_rmse_deg < 2.0 * heading_deg,
            "{id}: heading {:.2}°",
            s.estimate.heading_rmse_deg
        );
        assert!(x.fused > fused / 2, "{id}: {} fused", x.fused);
        assert!((s.nees_mean - nees).abs() < 0.1 * nees, "{id}: NEES {:.4}, measured {nees}", s.nees_mean);
    }
    for x in &r.robots {
        let s = &x.score;
        // Robot 2 measures 0.221 m here (0.126 with the plain update and the parameters fitted
        // on the scored window; 0.140 over the 600 s).
        let bound = if x.uses_landmarks { 0.25 } else { 0.35 };
        assert!(s.estimate.position_rmse_m < bound, "{}: RMSE {:.3} m", x.id, s.estimate.position_rmse_m);
        assert!(
            s.estimate.position_rmse_m < s.dead_reckoning.position_rmse_m,
            "{}: {:.3} m, no better than dead reckoning's {:.3} m",
            x.id,
            s.estimate.position_rmse_m,
            s.dead_reckoning.position_rmse_m
        );
        assert!(
            s.estimate.heading_rmse_deg < 12.0,
            "{}: heading RMSE {:.1}°",
            x.id,
            s.estimate.heading_rmse_deg
        );
        assert!(x.fused > 50, "{}: {} observations fused", x.id, x.fused);
        // Nothing lost: every reading sent was fused or failed the χ² gate, and every reading of
        // a robot found both beliefs at its stamp.
        assert!(x.rejected.keys().all(|k| k == "gated"), "{}: {:?}", x.id, x.rejected);
        assert_eq!(x.readings.no_reference, 0, "{}", x.id);
    }
    // Robots 4 and 5 use no landmark readings: theirs are counted as unused.
    for x in &r.robots[3..] {
        assert!(
            !x.uses_landmarks && x.readings.of_landmarks == 0 && x.readings.unused_by_protocol > 0,
            "{x:?}"
        );
    }
    let unknown: u64 = r.robots.iter().map(|x| x.readings.unknown_barcode).sum();
    let total: u64 = r.robots.iter().map(|x| x.readings.total).sum();
    assert!(total > 500 && unknown < total / 10, "{unknown} unknown barcodes of {total} readings");
}

#[test]
fn leader_protocol_corrects_only_the_members_the_leader_sees() {
    let r = replay(Protocol::Leader, 120.0);
    let by = |id: &str| r.robots.iter().find(|x| x.id == id).unwrap();
    let leader = by("robot1");
    assert!(leader.uses_landmarks && leader.score.estimate.position_rmse_m < 0.10, "{leader:?}");
    // Robot 1 sees robot 3 fourteen times in these two minutes: a third of dead reckoning's error.
    let r3 = by("robot3");
    assert!(r3.corrections > 10);
    assert!(
        r3.score.rmse_ratio_to_dead_reckoning < 0.4,
        "robot3: {:.2} of DR",
        r3.score.rmse_ratio_to_dead_reckoning
    );
    // It never sees robots 4 and 5 in this window: nothing corrects them, so their estimate is
    // their dead reckoning exactly (nothing else, ground truth included, reaches an estimator).
    for id in ["robot4", "robot5"] {
        let x = by(id);
        assert_eq!(x.corrections, 0, "{id}");
        // (and the perfect-fix bound, with no fix to apply, is dead reckoning itself)
        assert!((x.perfect_fix_ratio_to_dead_reckoning.unwrap() - 1.0).abs() < 0.01, "{x:?}");
        assert_eq!(x.score.estimate.position_rmse_m, x.score.dead_reckoning.position_rmse_m, "{id}");
        assert!((x.longest_without_correction_s - 120.0).abs() < 1e-6);
    }
    // Members do not read: their readings are all unused.
    for x in &r.robots[1..] {
        assert_eq!(x.readings.of_landmarks + x.readings.of_robots, 0, "{}", x.id);
    }
}
