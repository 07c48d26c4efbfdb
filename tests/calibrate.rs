//! `fleetloc calibrate` end to end: chessboard images rendered with a known camera are written to a
//! directory, the binary calibrates from them and writes the camera section; a directory without
//! boards is a clear error naming its files.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::process::Command;

use common::temp_dir;

use fleetloc::config::Config;
use fleetloc::drivers::sim::chessboard::{calibration_poses, Chessboard, ChessboardRenderer};
use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
use opencv::imgcodecs;

fn write_png(path: &std::path::Path, image: &Mat) {
    assert!(imgcodecs::imwrite(path.to_str().unwrap(), image, &Vector::new()).unwrap());
}

#[test]
fn calibrating_from_rendered_boards_writes_the_camera_section() {
    let config = Config::embedded_default().unwrap();
    let truth = config.leader().unwrap().camera.as_ref().unwrap().intrinsics;
    let board = Chessboard { inner_cols: 9, inner_rows: 6, square_m: 0.025 };
    let renderer = ChessboardRenderer::new(truth).unwrap();
    let dir = temp_dir("calib");
    for (i, pose) in calibration_poses(&board).iter().enumerate() {
        write_png(
            &dir.join(format!("board{i:02}.png")),
            &renderer.render(&board, pose, 2.0, i as u64).unwrap(),
        );
    }
    // One image without a board is skipped and named, not fatal.
    write_png(
        &dir.join("zz-empty.png"),
        &Mat::new_rows_cols_with_default(480, 640, CV_8UC3, Scalar::all(90.0)).unwrap(),
    );
    let out = dir.join("camera.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args([
            "calibrate",
            "--images",
            dir.to_str().unwrap(),
            "--board",
            "9x6",
            "--square-mm",
            "25",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("skipped zz-empty.png: board not found"), "{stdout}");
    let section = std::fs::read_to_string(&out).unwrap();
    assert!(section.contains("12 of 13 image(s) used"), "{section}");
    // The written line is TOML a scenario file takes: parse it back and compare with the truth.
    #[derive(serde::Deserialize)]
    struct Section {
        intrinsics: fleetloc::model::camera::CameraIntrinsics,
    }
    let got: Section = toml::from_str(&section).unwrap();
    let k = got.intrinsics;
    for (name, got, want) in [
        ("fx", k.fx_px, truth.fx_px),
        ("fy", k.fy_px, truth.fy_px),
        ("cx", k.cx_px, truth.cx_px),
        ("cy", k.cy_px, truth.cy_px),
    ] {
        eprintln!("{name}: {got:.3} vs {want:.3}: {:.4} %", (got - want).abs() / want * 100.0);
        // Measured 0.121, 0.123, 0.122, 0.063 % (from the 12 views here; the README says 0.1 %).
        assert!((got - want).abs() < 0.0025 * want, "{name}: {section}");
    }
    // The distortion as the radial factor 1 + k1 r² + k2 r⁴ + k3 r⁶ out to the frame's corner.
    let radial = |k: &fleetloc::model::camera::CameraIntrinsics, r: f64| {
        let r2 = r * r;
        1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3))
    };
    let r_corner = (truth.cx_px / truth.fx_px).hypot(truth.cy_px / truth.fy_px);
    let worst = (0..=20)
        .map(|i| r_corner * i as f64 / 20.0)
        .map(|r| (radial(&k, r) - radial(&truth, r)).abs() / radial(&truth, r))
        .fold(0f64, f64::max);
    eprintln!("radial factor worst {:.4} %", worst * 100.0);
    // Measured 0.054 %.
    assert!(worst < 0.0012, "radial factor {:.3} % off: {section}", worst * 100.0);
    assert_eq!((k.width_px, k.height_px), (640, 480));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_directory_without_boards_is_an_error_naming_the_files() {
    let dir = temp_dir("noboard");
    for name in ["one.png", "two.png"] {
        write_png(
            &dir.join(name),
            &Mat::new_rows_cols_with_default(480, 640, CV_8UC3, Scalar::all(200.0)).unwrap(),
        );
    }
    let run = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["calibrate", "--images", dir.to_str().unwrap(), "--board", "9x6", "--square-mm", "25"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains("found in 0 image(s)") && stderr.contains("one.png") && stderr.contains("two.png"),
        "{stderr}"
    );
    let empty = temp_dir("nofiles");
    let run = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["calibrate", "--images", empty.to_str().unwrap(), "--board", "9x6", "--square-mm", "25"])
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&run.stderr).contains("no images"),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let bad = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["calibrate", "--images", empty.to_str().unwrap(), "--board", "nine", "--square-mm", "25"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&bad.stderr).contains("COLSxROWS"));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&empty);
}
