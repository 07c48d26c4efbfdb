//! Simulator throughput on the paper scenario: 10 s of simulated time per iteration, without
//! rendering (physics, odometry, gyro, laser, sonar, PTZ) and with the leader's 10 Hz camera
//! rendered. Real-time factor = 10 s / the reported time.
#![allow(clippy::unwrap_used)] // a benchmark that cannot set up should stop loudly

use criterion::{criterion_group, criterion_main, Criterion};
use fleetloc::config::Config;
use fleetloc::drivers::sim::render::render;
use fleetloc::drivers::sim::world::SimWorld;
use opencv::prelude::*;

const SIM_NS: i64 = 10_000_000_000;

fn run(config: &Config, with_render: bool) -> usize {
    let mut w = SimWorld::new(config).unwrap();
    let mut samples = 0;
    // Drain at 20 Hz as the sensor actors would.
    for k in 1..=(SIM_NS / 50_000_000) {
        w.advance_to(k * 50_000_000);
        for i in 0..w.robots().len() {
            samples += w.take_odometer(i).len() + w.take_gyro(i).len() + w.take_laser(i).len();
            samples += w.take_sonar(i).len() + w.take_pan(i).len();
            for f in w.take_frames(i) {
                if with_render {
                    samples += render(&f.scene).unwrap().cols() as usize / 640;
                }
            }
        }
    }
    samples
}

fn bench_sim(c: &mut Criterion) {
    // The targets are per core: keep OpenCV to one thread.
    opencv::core::set_num_threads(1).unwrap();
    let config = Config::embedded_default().unwrap();
    let mut group = c.benchmark_group("sim_paper_10s");
    group.sample_size(10);
    group.bench_function("no_render", |b| b.iter(|| run(&config, false)));
    group.bench_function("camera_10hz_rendered", |b| b.iter(|| run(&config, true)));
    group.finish();
    let frame = {
        let mut w = SimWorld::new(&config).unwrap();
        w.advance_to(5_000_000_000);
        w.take_frames(0).pop().unwrap()
    };
    c.bench_function("render_640x480_frame", |b| b.iter(|| render(&frame.scene).unwrap()));
}

criterion_group!(benches, bench_sim);
criterion_main!(benches);
