//! The 600 s MRCLAM Dataset 6 replay (colo and leader protocols) on one core: wall time of the
//! replay itself and of loading the dataset. Target: ≤ 6 s for the 600 s window (≥ 100× real time).
//! `cargo bench --bench replay`; the dataset is found as the tests find it (`FLEETLOC_MRCLAM_DIR`).

use std::time::Instant;

use fleetloc::cli::{replay_mrclam, ReplayMrclamArgs};
use fleetloc::config::replay::Protocol;

fn main() -> anyhow::Result<()> {
    let dir = fleetloc::drivers::recorded::mrclam::locate_dataset6(std::path::Path::new(env!(
        "CARGO_MANIFEST_DIR"
    )))
    .map_err(|tried| anyhow::anyhow!("MRCLAM Dataset 6 not found in {tried:?}; set FLEETLOC_MRCLAM_DIR"))?;
    for protocol in [Protocol::Colo, Protocol::Leader] {
        let mut replay_s = Vec::new();
        let mut load_s = Vec::new();
        let mut total_s = Vec::new();
        let mut mean_error = 0.0;
        for _ in 0..5 {
            let args = ReplayMrclamArgs {
                dir: dir.clone(),
                protocol,
                window_s: fleetloc::eval::run::WindowLength::Seconds(600.0),
                start_s: 0.0,
                params: None,
                report: None,
                out: None,
            };
            let began = Instant::now();
            let run = replay_mrclam(&args)?;
            total_s.push(began.elapsed().as_secs_f64());
            replay_s.push(run.report.wall_s);
            load_s.push(run.report.load_s);
            mean_error = run.report.overall.mean_position_error_m;
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        println!(
            "replay/{:<6} 600 s window: replay {:.3} s median ({:.0}× real time), loading {:.3} s, all {:.3} s; mean position error {:.3} m",
            protocol.name(),
            median(&mut replay_s),
            600.0 / median(&mut replay_s),
            median(&mut load_s),
            median(&mut total_s),
            mean_error
        );
    }
    Ok(())
}
