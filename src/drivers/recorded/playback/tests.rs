//! The playback on real files: batches at their times across restarts, the recorded truth, files
//! cut short, damaged or not fleetloc's.

use super::*;
use crate::drivers::clock::ManualClock;
use crate::drivers::recorded::mcap::{schemas, FrameFormat, RecordOptions, Recorder};
use crate::model::belief::Belief;
use crate::model::pose::Pose2;
use nalgebra::Matrix3;

fn recorder(name: &str) -> (Recorder, PathBuf) {
    let dir = std::env::temp_dir().join(format!("fleetloc-playback-{}-{name}", std::process::id()));
    let options = RecordOptions { path: dir.join("r.mcap"), frames: FrameFormat::Png };
    let config = Config::embedded_default().unwrap();
    let toml = crate::config::generate::to_toml(&config).unwrap();
    (Recorder::create(&options, &toml, BTreeMap::new()).unwrap(), options.path)
}

fn odometer(stamp_ns: i64) -> OdometerSample {
    OdometerSample { stamp_ns, left_mps: 0.1 + 0.2, right_mps: stamp_ns as f64 * 1e-9 }
}

fn track(stamp_ns: i64, t_ns: i64, x_m: f64) -> TrackMessage {
    let pose = Pose2::new(x_m, 0.0, 3.1);
    let ar = Belief::new(pose, Matrix3::identity());
    TrackMessage { stamp_ns, sample: TrackSample { t_ns, path_m: x_m, truth: pose, ar, br: None } }
}

#[test]
fn recorded_samples_come_back_in_their_batches_at_their_times_across_restarts() {
    let (rec, path) = recorder("batches");
    // Two samples delivered at 100 ms, one at 200 ms, one at 300 ms.
    for (log_ns, stamp_ns) in [(100, 90), (100, 95), (200, 190), (300, 290)] {
        rec.json("/leader/odometer", schemas::ODOMETER, log_ns * 1_000_000, stamp_ns, &odometer(stamp_ns));
    }
    rec.finish().unwrap();
    let recording = Arc::new(Recording::open(&path).unwrap());
    assert_eq!(recording.samples("leader", DriverKind::Odometer), 4);
    assert!(recording.truncated.is_none());
    assert_eq!(recording.end_ns, 300_000_000);
    let clock = Arc::new(ManualClock::new(0));
    let provider = recording.provider(clock.clone());
    let leader = recording.config.leader().unwrap().clone();
    let Some(Provided { factory: AnyFactory::Odometer(make), .. }) =
        provider.provide(&leader, DriverKind::Odometer).unwrap()
    else {
        panic!("no recorded odometer")
    };
    let mut driver = make().unwrap();
    assert!(driver.poll().unwrap().is_empty(), "nothing before its time");
    clock.set(150_000_000);
    let first = driver.poll().unwrap();
    assert_eq!(first, vec![odometer(90), odometer(95)], "floats exact, the batch whole");
    // A restarted driver goes on from where the last stopped.
    let mut restarted = make().unwrap();
    clock.set(300_000_000);
    assert_eq!(restarted.poll().unwrap(), vec![odometer(190), odometer(290)]);
    assert!(driver.poll().unwrap().is_empty());
    // A device the recording does not have is not provided.
    assert!(provider.provide(&leader, DriverKind::Gyro).unwrap().is_none());
    assert!(recording.missing_devices().contains(&("leader".to_owned(), DriverKind::Gyro)));
}

#[test]
fn the_recorded_truth_is_found_at_a_stamp_between_samples_but_not_across_a_gap() {
    let (rec, path) = recorder("truth");
    for m in [track(-50, 1_000, 0.0), track(50, 1_100, 1.0), track(50 + MAX_TRUTH_GAP_NS + 1, 2_000, 9.0)] {
        rec.json("/amigo-1/track", schemas::TRACK, m.sample.t_ns, m.stamp_ns, &m);
    }
    rec.finish().unwrap();
    let recording = Recording::open(&path).unwrap();
    let exact = recording.truth_at("amigo-1", -50).unwrap();
    assert_eq!(exact, track(-50, 1_000, 0.0).sample, "a stamp before zero is found (not clamped)");
    let between = recording.truth_at("amigo-1", 0).unwrap();
    assert_eq!((between.t_ns, between.truth.x_m, between.path_m), (1_050, 0.5, 0.5));
    assert!((between.truth.heading_rad - 3.1).abs() < 1e-12);
    assert!(recording.truth_at("amigo-1", 1_000).is_none(), "inside a gap");
    assert!(recording.truth_at("amigo-1", -51).is_none(), "before the track");
    assert!(recording.truth_at("amigo-2", 0).is_none(), "no track");
    assert_eq!(recording.tracks()["amigo-1"].len(), 3);
}

#[test]
fn only_the_topics_a_replay_uses_are_kept() {
    for topic in ["/leader/odometer", "/amigo-1/sonar", "/leader/camera", "/amigo-2/track", "/mission"] {
        assert!(replayed_topic(topic), "{topic}");
    }
    for topic in ["/leader/estimate", "/observations", "/tf", "/log", "/leader/detections", "/odometer"] {
        assert!(!replayed_topic(topic), "{topic}");
    }
}

#[test]
fn a_file_cut_short_reads_up_to_its_last_chunk_and_says_so() {
    let (rec, path) = recorder("cut");
    for i in 0..2_000 {
        rec.json("/leader/odometer", schemas::ODOMETER, i * 10_000_000, i, &odometer(i));
    }
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cut = Recording::parse(&path, bytes[..bytes.len() - 200].to_vec()).unwrap();
    assert!(cut.truncated.is_some());
    assert_eq!(cut.config.scenario.name, "paper");
    assert!(cut.samples("leader", DriverKind::Odometer) > 0);
}

#[test]
fn what_is_not_a_fleetloc_recording_is_refused_saying_why_and_a_bad_message_is_left_out() {
    let path = Path::new("x.mcap");
    let err = Recording::parse(path, b"not an mcap file".to_vec()).unwrap_err().to_string();
    assert!(err.starts_with("reading x.mcap"), "{err}");
    // An MCAP without the scenario attached.
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut writer = ::mcap::Writer::new(&mut buf).unwrap();
    writer.finish().unwrap();
    drop(writer);
    let err = Recording::parse(path, buf.get_ref().clone()).unwrap_err().to_string();
    assert!(err.contains("not a fleetloc recording") && err.contains("scenario.toml"), "{err}");
    // A message that is not what its topic holds.
    let (rec, path) = recorder("bad-message");
    rec.json("/leader/odometer", schemas::ODOMETER, 0, 0, &serde_json::json!({"stamp_ns": "soon"}));
    rec.finish().unwrap();
    let recording = Recording::open(&path).unwrap();
    assert_eq!(recording.skipped, BTreeMap::from([("/leader/odometer".to_owned(), 1)]));
    assert_eq!(recording.samples("leader", DriverKind::Odometer), 0);
}
