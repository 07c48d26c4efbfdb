//! `fleetloc run --record FILE.mcap`: the recording is read with the reference Python `mcap`
//! library (PyPI, in the tests' virtual environment; `scripts/setup.sh` installs it) and checked
//! against the mission report — channels, schemas, message counts; a recording killed mid-mission
//! is read up to its last second; and recording a mission does not change what it estimates.
//! `fleetloc replay mcap` runs a recording through the fleet again: bit for bit with lossless
//! frames, within a stated tolerance with JPEG ones, and what a cut-short file holds.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::temp_dir;

/// The tests' Python with `mcap` installed.
fn python() -> PathBuf {
    let venv = std::env::var_os("FLEETLOC_VENV")
        .map_or_else(|| PathBuf::from("/var/tmp/fleetloc-venv"), PathBuf::from);
    let python = venv.join("bin/python");
    let ok = Command::new(&python).args(["-c", "import mcap"]).output().is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "no Python with the mcap library at {}: run `FLEETLOC_SETUP_TESTS=1 source scripts/setup.sh` \
         (or set FLEETLOC_VENV)",
        python.display()
    );
    python
}

fn check_mcap(args: &[&Path]) -> serde_json::Value {
    let out = Command::new(python())
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/check_mcap.py"))
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the Python reader refused the recording: {stderr}");
    serde_json::from_slice(&out.stdout).unwrap()
}

fn headless(duration_s: &str, extra: &[&str], report: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["run", "--headless", "--time-scale", "max", "--duration-s", duration_s, "--report"])
        .arg(report)
        .args(extra)
        .output()
        .unwrap()
}

/// `fleetloc replay mcap FILE --report REPORT` at `max`.
fn replay(file: &Path, report: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["replay", "mcap"])
        .arg(file)
        .arg("--report")
        .arg(report)
        .output()
        .unwrap()
}

const ROBOTS: [&str; 4] = ["leader", "amigo-1", "amigo-2", "amigo-3"];

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_recording_holds_what_the_report_says_it_wrote_and_does_not_change_the_mission() {
    let dir = temp_dir("recording");
    let (file, report) = (dir.join("paper.mcap"), dir.join("recorded.json"));
    let run = headless("12", &["--record", file.to_str().unwrap()], &report);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let found = check_mcap(&[&file, &report]);
    let report_json = json(&report);
    let recording = &report_json["recording"];
    assert_eq!(recording["lost"], 0, "{recording}");
    assert_eq!(recording["bytes"], std::fs::metadata(&file).unwrap().len());

    // Every driver of every robot, what the leader saw and what everyone estimated.
    let topics: Vec<&str> = found["topics"].as_array().unwrap().iter().map(|t| t.as_str().unwrap()).collect();
    for robot in ["leader", "amigo-1", "amigo-2", "amigo-3"] {
        for part in ["odometer", "gyro", "estimate", "pose", "status", "track"] {
            let topic = format!("/{robot}/{part}");
            assert!(topics.contains(&topic.as_str()), "no {topic} in {topics:?}");
        }
    }
    for topic in ["/leader/laser", "/leader/camera", "/leader/ptz", "/leader/detections", "/amigo-1/sonar"] {
        assert!(topics.contains(&topic), "no {topic} in {topics:?}");
    }
    for topic in ["/observations", "/health", "/mission", "/log", "/tf"] {
        assert!(topics.contains(&topic), "no {topic} in {topics:?}");
    }
    let schemas = found["schemas"].to_string();
    for schema in [
        "foxglove.PoseInFrame",
        "foxglove.LaserScan",
        "foxglove.CompressedImage",
        "foxglove.Log",
        "foxglove.FrameTransform",
    ] {
        assert!(schemas.contains(schema), "{schema} not in {schemas}");
    }
    assert_eq!(found["mission_states"], serde_json::json!(["initializing", "running", "stopping", "done"]));
    assert_eq!(found["frame_formats"], serde_json::json!(["jpeg"]));
    assert_eq!(found["attachments"], serde_json::json!(["scenario.toml"]));
    assert_eq!(found["metadata"]["fleetloc"]["seed"], "7");
    assert_eq!(found["metadata"]["fleetloc"]["time_scale"], "max", "recorded on the paused clock");
    // The stages of an observation, the leader's and the members', timed (on the paused clock:
    // the modelled waits only, the PTZ report after the capture and the link among them).
    let latency = &report_json["latency"];
    for stage in [
        "capture_to_detection",
        "detection_to_observation",
        "capture_to_observation",
        "observation_to_member",
        "member_to_published",
        "observed_to_member",
    ] {
        assert!(latency[stage]["count"].as_u64() > Some(50), "{stage}: {latency}");
    }
    let p50 = |stage: &str| latency[stage]["p50_ms"].as_f64().unwrap();
    assert!(p50("capture_to_detection") > 0.0 && p50("capture_to_detection") < 100.0, "{latency}");
    assert!(p50("capture_to_observation") >= p50("capture_to_detection"), "{latency}");
    // The members' part is the link's modelled latency (the paper's 15 ± 8 ms) and the agent's
    // polling; their reports come at 10 Hz.
    assert!((10.0..40.0).contains(&p50("observation_to_member")), "{latency}");
    assert!((10.0..150.0).contains(&p50("member_to_published")), "{latency}");
    assert!(p50("observed_to_member") > p50("capture_to_observation"), "{latency}");
    // The paper's ROD4: 529 beams a scan.
    assert_eq!(found["laser_beams"], serde_json::json!([529]));
    // The Foxglove layout shipped with the repository shows topics a recording has.
    let layout: serde_json::Value =
        serde_json::from_str(include_str!("../web/foxglove/fleetloc-layout.json")).unwrap();
    let panels = layout["configById"].as_object().unwrap();
    let mut shown: Vec<String> = Vec::new();
    for panel in panels.values() {
        shown.extend(panel["topics"].as_object().into_iter().flat_map(|t| t.keys().cloned()));
        shown.extend(panel["imageMode"]["imageTopic"].as_str().map(str::to_owned));
        shown.extend(panel["topicToRender"].as_str().map(str::to_owned));
        for path in panel["paths"].as_array().into_iter().flatten() {
            shown.extend(path["value"].as_str().and_then(|v| v.split('.').next()).map(str::to_owned));
        }
    }
    assert!(shown.len() >= 8, "{shown:?}");
    for topic in &shown {
        assert!(topics.contains(&topic.as_str()), "the layout shows {topic}, which no recording has");
    }

    // The same mission without a recording estimates the same, bit for bit (the paused clock runs
    // both alike; the recorder only reads).
    let plain = dir.join("plain.json");
    let run = headless("12", &[], &plain);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(json(&plain)["robots"], report_json["robots"], "recording changed the estimates");

    // Replayed, the JPEG frames' loss moves the detections a little: every estimate stays
    // within a millimetre of the recorded one over these 12 s (README, "Replaying a recording").
    let replayed = dir.join("replayed.json");
    let run = replay(&file, &replayed);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let check = &json(&replayed)["replay"];
    assert_eq!(check["frames"], "jpeg (quality 90)");
    for robot in ROBOTS {
        let r = &check["robots"][robot];
        let recorded = r["recorded"].as_u64().unwrap();
        assert!(recorded > 100, "{robot}: {r}");
        assert!(r["compared"].as_u64().unwrap() + 2 >= recorded, "{robot}: {r}");
        let apart_m = r["max_position_m"].as_f64().unwrap();
        assert!(apart_m > 0.0 && apart_m < 1e-3, "{robot}: {r}");
    }
}

#[test]
fn a_recording_with_lossless_frames_replays_to_the_same_estimates_bit_for_bit() {
    let dir = temp_dir("replay-png");
    let (file, recorded) = (dir.join("png.mcap"), dir.join("recorded.json"));
    let run = headless("10", &["--record", file.to_str().unwrap(), "--record-frames", "png"], &recorded);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let replayed = dir.join("replayed.json");
    let run = replay(&file, &replayed);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("every recorded estimate reproduced bit for bit"), "{stdout}");
    let (live, again) = (json(&recorded), json(&replayed));
    for robot in ROBOTS {
        let r = &again["replay"]["robots"][robot];
        assert!(r["recorded"].as_u64().unwrap() > 50, "{robot}: {r}");
        assert_eq!(r["identical"], r["recorded"], "{robot}: {r}");
        assert_eq!(r["replayed"], r["recorded"], "{robot}: {r}");
    }
    // Everything the mission measured, measured again (the detector's timings aside: wall time).
    assert_eq!(again["robots"], live["robots"]);
    assert_eq!(again["fusion_rejected"], live["fusion_rejected"]);
    assert_eq!(again["landmarks"], live["landmarks"]);
    assert_eq!(again["detection"]["detections"], live["detection"]["detections"]);
    assert!(again["recording"].is_null() && !live["recording"].is_null());
}

#[test]
fn a_recording_killed_mid_mission_reads_up_to_its_last_second() {
    let dir = temp_dir("recording-killed");
    let file = dir.join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args([
            "run",
            "--headless",
            "--time-scale",
            "1",
            "--duration-s",
            "60",
            "--record-frames",
            "none",
            "--record",
        ])
        .arg(&file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The file is made as the mission begins, its clock just started: from then on, into the run
    // phase (the initialization takes ~4 s of the mission's clock).
    let spawned = Instant::now();
    while !file.exists() {
        assert!(spawned.elapsed() < Duration::from_secs(30), "no recording within 30 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs(7));
    child.kill().unwrap(); // SIGKILL: no summary, no footer
    let alive_s = started.elapsed().as_secs_f64();
    child.wait().unwrap();
    let found = check_mcap(&[Path::new("--truncated"), &file]);
    assert_eq!(found["complete"], false, "a killed recording has no footer: {found}");
    let last_s = found["last_log_ns"].as_f64().unwrap() * 1e-9;
    // The writer flushes every second: what a reader gets ends at most a second (and the little the
    // mission took to create the file) before the kill.
    assert!(
        last_s > alive_s - 1.8,
        "the readable part ends at {last_s:.2} s of a mission killed at {alive_s:.2} s"
    );
    assert!(found["messages"].as_u64().unwrap() > 1000, "{found}");

    // Replayed, it runs what it holds, and says it was cut short and that it has no camera (the
    // leader then has no landmark fix: never localized, exit 4, the report written).
    let report = dir.join("replayed.json");
    let run = replay(&file, &report);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("ends early"), "{stdout}");
    assert_eq!(run.status.code(), Some(4), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    let check = &json(&report)["replay"];
    assert!(check["truncated"].is_string(), "{check}");
    assert_eq!(check["missing_devices"], serde_json::json!(["leader/camera"]));
    assert!(json(&report)["duration_s"].as_f64().unwrap() < 6.0, "the replay ends with the recording");
}

#[test]
fn what_is_not_a_recording_is_refused_saying_why() {
    let dir = temp_dir("replay-refused");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, "no mcap here").unwrap();
    let run = replay(&junk, &dir.join("r.json"));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("junk.mcap") && stderr.contains("not an MCAP file"), "{stderr}");
    let run = replay(&dir.join("absent.mcap"), &dir.join("r.json"));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("absent.mcap") && stderr.contains("No such file"), "{stderr}");
}

#[test]
fn a_recording_that_cannot_be_created_fails_the_mission_before_it_starts() {
    let dir = temp_dir("recording-refused");
    let blocker = dir.join("a-file");
    std::fs::write(&blocker, "").unwrap();
    let report = dir.join("r.json");
    let run = headless("3", &["--record", blocker.join("under-a-file.mcap").to_str().unwrap()], &report);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(stderr.contains("recording to") && stderr.contains("under-a-file.mcap"), "{stderr}");
    let bad =
        headless("3", &["--record", dir.join("x.mcap").to_str().unwrap(), "--record-frames", "gif"], &report);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("--record-frames") && stderr.contains("png (lossless)"), "{stderr}");
}
