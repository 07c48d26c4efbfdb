//! Twin-imaging detection on rendered 640×480 frames of the paper's camera, OpenCV on one thread.
//!
//! First a summary: the mean stage-1 time per frame (whole frame, five targets) and stage-2 time
//! per target from the detector's own stage clocks, and the bearing error (σ, max) over columns at
//! 1–10 m across the view with pixel noise, and on frames without targets. Then criterion's timing
//! of whole frames: every target searched from scratch, and every target tracked.
#![allow(clippy::unwrap_used)] // a benchmark that cannot set up should stop loudly

use criterion::Criterion;
use fleetloc::drivers::sim::render::{render, RenderScene};
use fleetloc::drivers::sim::scene::Cylinder;
use fleetloc::model::camera::{CameraIntrinsics, CameraPose};
use fleetloc::model::pose::Pose2;
use fleetloc::vision::column::ColumnSpan;
use fleetloc::vision::detect::TargetId;
use fleetloc::vision::twin::{ColorTarget, TwinDetector, TwinParams};
use nalgebra::{Point2, Vector3};
use opencv::core::Mat;

const COLOURS: [[u8; 3]; 5] = [[255, 0, 0], [0, 200, 0], [0, 0, 255], [255, 0, 255], [0, 255, 255]];

fn intrinsics() -> CameraIntrinsics {
    let config = fleetloc::config::Config::embedded_default().unwrap();
    config.leader().unwrap().camera.as_ref().unwrap().intrinsics
}

fn camera() -> CameraPose {
    CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.0), height_m: 0.8 }
}

fn column(x: f64, y: f64, rgb: [u8; 3], radius_m: f64) -> Cylinder {
    Cylinder {
        centre: Point2::new(x, y),
        radius_m,
        z_bottom_m: 0.25,
        z_top_m: 0.6,
        color_rgb: rgb,
        owner: None,
    }
}

fn targets() -> Vec<ColorTarget> {
    COLOURS
        .iter()
        .enumerate()
        .map(|(i, c)| ColorTarget {
            id: TargetId::Member(format!("t{i}")),
            color_rgb: *c,
            radius_m: 0.04,
            // The columns stand 0.25–0.6 m high, the camera at 0.8 m: the shape checks run.
            span: Some(ColumnSpan { bottom_m: -0.55, top_m: -0.2 }),
        })
        .collect()
}

/// Five columns spread over the view at 2–7 m.
fn busy_frame(seed: u64) -> Mat {
    let cylinders = [(2.0, 0.6), (3.0, -0.9), (4.5, 0.3), (6.0, -1.6), (7.0, 2.5)]
        .iter()
        .zip(COLOURS)
        .map(|(&(x, y), c)| column(x, y, c, 0.04))
        .collect();
    render(&RenderScene {
        intrinsics: intrinsics(),
        camera: camera(),
        cylinders,
        noise_sigma: 3.0,
        seed,
        effects: None,
    })
    .unwrap()
}

fn summary() {
    let k = intrinsics();
    let (mut stage1, mut stage2, mut n2) = (Vec::new(), 0.0, 0u32);
    for seed in 0..50 {
        let frame = busy_frame(seed);
        let mut det = TwinDetector::new(k, targets(), TwinParams::default());
        let found = det.detect(&frame).unwrap();
        stage1.push(found.stage1_us.unwrap());
        // The next frame, tracked: stage 2 only.
        let tracked = det.detect(&busy_frame(seed + 1000)).unwrap();
        assert!(tracked.stage1_us.is_none(), "all five tracked");
        for d in &tracked.detections {
            stage2 += d.stage2_us;
            n2 += 1;
        }
    }
    stage1.sort_by(f64::total_cmp);
    println!(
        "twin imaging, one OpenCV thread: stage 1 (whole frame, 5 targets) median {:.2} ms; stage 2 mean {:.3} ms per target",
        stage1[stage1.len() / 2] * 1e-3,
        stage2 / n2 as f64 * 1e-3
    );
    let mut errors = Vec::new();
    for (i, d) in [1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0].into_iter().enumerate() {
        for (j, deg) in [-25.0f64, -18.0, -10.0, -4.0, 0.0, 3.0, 9.0, 16.0, 24.0].into_iter().enumerate() {
            let (x, y) = (d * deg.to_radians().cos(), d * deg.to_radians().sin());
            let scene = RenderScene {
                intrinsics: k,
                camera: camera(),
                cylinders: vec![column(x, y, COLOURS[0], 0.04)],
                noise_sigma: 3.0,
                seed: (100 * i + j) as u64,
                effects: None,
            };
            let mut det = TwinDetector::new(k, targets(), TwinParams::default());
            let found = det.detect(&render(&scene).unwrap()).unwrap();
            let p = camera().camera_from_world(&Vector3::new(x, y, 0.4));
            let truth = -(p.x / p.z).atan();
            let d0 = found.detections.iter().find(|d| d.target == TargetId::Member("t0".into())).unwrap();
            errors.push((d0.bearing_rad - truth).to_degrees());
        }
    }
    let sigma = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let max = errors.iter().fold(0f64, |m, e| m.max(e.abs()));
    println!(
        "bearing error over {} columns at 1–10 m, ±25°, noise σ 3: RMS {sigma:.4}°, max {max:.4}°",
        errors.len()
    );
    let mut false_positives = 0;
    for seed in 0..50 {
        let empty = RenderScene {
            intrinsics: k,
            camera: camera(),
            cylinders: vec![],
            noise_sigma: 3.0,
            seed,
            effects: None,
        };
        let mut det = TwinDetector::new(k, targets(), TwinParams::default());
        false_positives += det.detect(&render(&empty).unwrap()).unwrap().detections.len();
    }
    println!("detections on 50 frames without targets: {false_positives}");
}

fn main() {
    opencv::core::set_num_threads(1).unwrap();
    summary();
    let mut c = Criterion::default().configure_from_args();
    let k = intrinsics();
    let frame = busy_frame(1);
    let mut group = c.benchmark_group("twin_640x480_5_targets");
    group.bench_function("searched_from_scratch", |b| {
        let mut det = TwinDetector::new(k, targets(), TwinParams::default());
        b.iter(|| {
            det.reset();
            det.detect(&frame).unwrap()
        })
    });
    group.bench_function("all_tracked", |b| {
        let mut det = TwinDetector::new(k, targets(), TwinParams::default());
        det.detect(&frame).unwrap();
        b.iter(|| det.detect(&frame).unwrap())
    });
    group.finish();
    c.final_summary();
}
