//! Benchmarks of the estimation model's hot path: EKF predict and update (plain and split CI), the
//! proprioceptive KF step, and a delayed observation replayed through 50 stored steps.
#![allow(clippy::unwrap_used)] // a benchmark that cannot set up should stop loudly

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use fleetloc::model::belief::Belief;
use fleetloc::model::chi2::Gates;
use fleetloc::model::history::StateHistory;
use fleetloc::model::intersection::{Correlation, SplitBelief};
use fleetloc::model::motion::{predict, ArcInput, NoisyArcInput};
use fleetloc::model::observation::{Observation, ObservedBy, RangeBearingToPoint};
use fleetloc::model::pose::Pose2;
use fleetloc::model::proprio::{ProprioFilter, ProprioMeasurement};
use fleetloc::model::relation::{fix_from_landmarks, Sighting};
use nalgebra::{Matrix2, Matrix3, Point2, Vector3};

fn belief() -> Belief {
    Belief::new(Pose2::new(1.0, 2.0, 0.3), Matrix3::from_diagonal(&Vector3::new(1e-3, 1e-3, 1e-4)))
}

fn step() -> NoisyArcInput {
    NoisyArcInput {
        input: ArcInput { distance_m: 0.004, turn_rad: 0.002 },
        cov: Matrix2::new(1e-8, 0.0, 0.0, 1e-8),
    }
}

fn bench_model(c: &mut Criterion) {
    let q = Matrix3::from_diagonal(&Vector3::new(1e-8, 1e-8, 1e-8));
    c.bench_function("ekf_predict_arc", |b| {
        let (bel, u) = (belief(), step());
        b.iter(|| predict(black_box(&bel), black_box(&u), black_box(&q)))
    });
    let gates = Gates::new(0.997).unwrap();
    let landmark = Observation::RangeBearing(RangeBearingToPoint {
        point: Point2::new(5.0, 0.0),
        point_cov: Matrix2::zeros(),
        range_m: 4.5,
        bearing_rad: -0.75,
        cov: Matrix2::new(1e-4, 0.0, 0.0, 1e-6),
    });
    c.bench_function("ekf_update_range_bearing", |b| {
        let bel = belief();
        b.iter(|| black_box(&landmark).update(black_box(&bel), &gates))
    });
    let observed = Observation::ObservedBy(ObservedBy {
        observer: Belief::new(Pose2::new(0.0, 0.0, 0.2), Matrix3::identity() * 1e-4),
        range_m: 2.23,
        bearing_rad: 0.9,
        cov: Matrix2::new(1e-4, 0.0, 0.0, 1e-6),
    });
    c.bench_function("ekf_update_observed_by_leader", |b| {
        let bel = belief();
        b.iter(|| black_box(&observed).update(black_box(&bel), &Gates::open()))
    });
    // The same reading by split covariance intersection (the default): ω found by golden section.
    c.bench_function("split_ci_update_observed_by_leader", |b| {
        let bel = belief();
        let prior = SplitBelief { belief: bel, independent: bel.cov * 0.5 };
        b.iter(|| black_box(&observed).fuse(black_box(&prior), &Gates::open(), Correlation::SplitCi))
    });
    c.bench_function("proprio_kf_step", |b| {
        let config = fleetloc::config::Config::embedded_default().unwrap();
        let params = config.members()[0].proprio_params(&config.filter);
        let mut f = ProprioFilter::new(params, 0.1);
        let z = ProprioMeasurement { wheel_speeds_mps: Some((0.3, 0.32)), yaw_rate_rad_s: Some(0.08) };
        b.iter(|| f.step(black_box(0.02), black_box(&z)))
    });
    c.bench_function("landmark_fix_two_landmarks", |b| {
        let p = Pose2::new(3.0, 2.0, 0.4);
        let sight = |l: Point2<f64>| {
            let (range_m, bearing_rad) = p.range_bearing_to(&l);
            Sighting { range_m, bearing_rad, range_var_m2: 1e-4, bearing_var_rad2: 1e-6 }
        };
        let (a, bb) = (sight(Point2::origin()), sight(Point2::new(8.0, 0.0)));
        b.iter(|| fix_from_landmarks(black_box(8.0), black_box(&a), black_box(&bb)))
    });
    // A member's history of 60 steps; an observation 50 steps old is fused at its stamp and the 50
    // later steps are re-propagated. Each iteration clones the history so that every run replays.
    let mut history =
        StateHistory::new(0, SplitBelief::dependent(belief()), 100, Gates::open(), Correlation::SplitCi);
    for k in 1..=60 {
        history.predict(k * 20_000_000, step(), q).unwrap();
    }
    let fix = Observation::Position(fleetloc::model::observation::PositionFix {
        position: Point2::new(1.05, 2.02),
        cov: Matrix2::identity() * 1e-4,
        reference_cov: nalgebra::Matrix2::zeros(),
    });
    c.bench_function("history_clone_only", |b| b.iter(|| black_box(&history).clone()));
    c.bench_function("history_delayed_update_50_step_replay", |b| {
        b.iter(|| {
            let mut h = history.clone();
            h.apply(10 * 20_000_000, black_box(fix)).unwrap();
            h
        })
    });
}

criterion_group!(benches, bench_model);
criterion_main!(benches);
