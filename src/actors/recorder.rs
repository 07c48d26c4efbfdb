//! A mission's recording (`--record FILE.mcap`): what goes on which topic. Every driver sample on
//! `/<robot>/<device>` as the device's sink delivers it (taps wrapped around the sinks, so a
//! sample is recorded exactly when its consumer gets it), the leader's detections on
//! `/<leader>/detections`, and everything the telemetry hub streams: estimates with covariance
//! (`/<robot>/estimate`, and for Foxglove `/<robot>/pose` and `/tf`), status, health (with alerts
//! on `/log`), mission states and every observation fused or rejected with its reason; the
//! mission's own track samples (truth where simulated) on `/<robot>/track`. Messages are logged
//! at the mission's clock (`log_time`, ns) and published at their own stamp (`publish_time`, the
//! robot's clock). The file format is [`crate::drivers::recorded::mcap`]'s.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::Serialize;
use tokio::sync::{broadcast, oneshot};

use super::sensor::Sink;
use super::supervisor::MissionState;
use super::telemetry::{HealthKind, Published, TelemetryEvent};
use super::Timebase;
use crate::config::{Config, RobotConfig};
use crate::drivers::provider::DriverKind;
use crate::drivers::recorded::mcap::{schemas, FoxgloveTime, RecordError, RecordOptions, Recorder};
use crate::drivers::{CameraFrame, GyroSample, LaserSample, OdometerSample, PanSample, SonarSample};
use crate::model::pose::Pose2;

/// The frame of the landmarks, in which every estimate is expressed.
pub const WORLD_FRAME: &str = "world";

/// Starts recording mission `mission_id` of `config`, run at `time_scale` (a factor of real time,
/// or `max`): the scenario attached, the devices' mounts as transforms at time zero.
pub fn open(
    options: &RecordOptions,
    config: &Config,
    mission_id: u64,
    time_scale: crate::config::overrides::TimeScale,
) -> Result<Recorder, RecordError> {
    let toml =
        crate::config::generate::to_toml(config).unwrap_or_else(|e| format!("# not serializable: {e}\n"));
    let metadata = BTreeMap::from([
        ("fleetloc_version".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
        ("mission_id".to_owned(), mission_id.to_string()),
        ("scenario".to_owned(), config.scenario.name.clone()),
        ("seed".to_owned(), config.scenario.seed.to_string()),
        ("time_scale".to_owned(), time_scale.to_string()),
        ("frames".to_owned(), options.frames.describe()),
        ("log_time".to_owned(), "the mission's clock, ns from its start".to_owned()),
    ]);
    let recorder = Recorder::create(options, &toml, metadata)?;
    for robot in &config.robots {
        let mounts = [
            ("laser", robot.laser.as_ref().map(|l| l.mount.pose())),
            ("camera", robot.camera.as_ref().map(|c| c.mount.pose())),
        ];
        for (device, mount) in mounts {
            if let Some(mount) = mount {
                let child = format!("{}/{device}", robot.id);
                recorder.json(
                    "/tf",
                    schemas::FRAME_TRANSFORM,
                    0,
                    0,
                    &transform(&robot.id, &child, 0, &mount),
                );
            }
        }
    }
    Ok(recorder)
}

/// Where one device's samples are recorded.
#[derive(Debug, Clone)]
pub struct DeviceTopic {
    pub topic: String,
    pub frame_id: String,
    /// A laser's first and last beam angles (rad), for Foxglove's `LaserScan`.
    pub beams_rad: Option<(f64, f64)>,
}

impl DeviceTopic {
    pub fn of(robot: &RobotConfig, kind: DriverKind) -> Self {
        let beams_rad = match (kind, &robot.laser) {
            (DriverKind::Laser, Some(l)) => {
                let spec = l.spec();
                Some((spec.beam_angle_rad(0), spec.beam_angle_rad(spec.beams.saturating_sub(1))))
            }
            _ => None,
        };
        DeviceTopic {
            topic: crate::drivers::recorded::device_topic(&robot.id, kind),
            frame_id: format!("{}/{}", robot.id, kind),
            beams_rad,
        }
    }
}

/// A driver sample as it is recorded.
pub trait Recordable: Send + 'static {
    fn record(&self, to: &Recorder, at: &DeviceTopic, log_ns: i64);
}

macro_rules! recorded_as_json {
    ($($t:ty => $schema:expr),* $(,)?) => {$(
        impl Recordable for $t {
            fn record(&self, to: &Recorder, at: &DeviceTopic, log_ns: i64) {
                to.json(&at.topic, $schema, log_ns, self.stamp_ns, self);
            }
        }
    )*};
}

recorded_as_json!(
    OdometerSample => schemas::ODOMETER,
    GyroSample => schemas::GYRO,
    SonarSample => schemas::SONAR,
    PanSample => schemas::PAN,
);

impl Recordable for LaserSample {
    fn record(&self, to: &Recorder, at: &DeviceTopic, log_ns: i64) {
        let (start_angle, end_angle) = at.beams_rad.unwrap_or((0.0, 0.0));
        // Foxglove's ranges are numbers: a beam without a return is 0 (below any valid range),
        // and read back as none.
        let ranges: Vec<f64> = self.scan.ranges_m.iter().map(|r| r.unwrap_or(0.0)).collect();
        let scan = LaserScan {
            timestamp: FoxgloveTime::from_ns(self.stamp_ns),
            frame_id: &at.frame_id,
            pose: FoxglovePose::of(&Pose2::new(0.0, 0.0, 0.0)),
            start_angle,
            end_angle,
            ranges,
            intensities: Vec::new(),
            stamp_ns: self.stamp_ns,
        };
        to.json(&at.topic, schemas::LASER_SCAN, log_ns, self.stamp_ns, &scan);
    }
}

impl Recordable for CameraFrame {
    fn record(&self, to: &Recorder, at: &DeviceTopic, log_ns: i64) {
        to.frame(&at.topic, &at.frame_id, log_ns, self);
    }
}

/// `sink`, with every sample recorded on `at` first (at the mission's clock when delivered).
pub fn recorded<T: Recordable>(
    sink: Sink<T>,
    recorder: Option<&Recorder>,
    at: DeviceTopic,
    timebase: &Timebase,
) -> Sink<T> {
    let Some(recorder) = recorder.cloned() else { return sink };
    let timebase = timebase.clone();
    Arc::new(move |samples: Vec<T>| {
        let now = timebase.now_ns();
        for s in &samples {
            s.record(&recorder, &at, now);
        }
        sink(samples)
    })
}

/// The task that records the hub's stream.
pub struct TelemetryRecording {
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

impl TelemetryRecording {
    /// Records every event `events` brings until [`Self::finish`].
    pub fn start(events: broadcast::Receiver<Published>, recorder: Recorder, timebase: Timebase) -> Self {
        let (stop, stopped) = oneshot::channel();
        let task = tokio::spawn(record_events(events, recorder, timebase, stopped));
        TelemetryRecording { stop, task }
    }

    /// Records what is still in the channel, then ends (bounded: 2 s).
    pub async fn finish(self) {
        let _ = self.stop.send(());
        if tokio::time::timeout(std::time::Duration::from_secs(2), self.task).await.is_err() {
            tracing::warn!("the telemetry recorder did not end within 2 s");
        }
    }
}

async fn record_events(
    mut events: broadcast::Receiver<Published>,
    recorder: Recorder,
    timebase: Timebase,
    mut stopped: oneshot::Receiver<()>,
) {
    use broadcast::error::{RecvError, TryRecvError};
    loop {
        tokio::select! {
            biased;
            event = events.recv() => match event {
                Ok(p) => record_event(&recorder, timebase.now_ns(), &p.event),
                Err(RecvError::Lagged(n)) => lagged(&recorder, n),
                Err(RecvError::Closed) => return,
            },
            _ = &mut stopped => loop {
                match events.try_recv() {
                    Ok(p) => record_event(&recorder, timebase.now_ns(), &p.event),
                    Err(TryRecvError::Lagged(n)) => lagged(&recorder, n),
                    Err(_) => return,
                }
            },
        }
    }
}

fn lagged(recorder: &Recorder, n: u64) {
    tracing::warn!(
        "the recording fell {n} telemetry event(s) behind: they are not in {}",
        recorder.path().display()
    );
    recorder.count_lost(n);
}

/// Writes one telemetry event on its topics.
pub fn record_event(r: &Recorder, log_ns: i64, event: &TelemetryEvent) {
    match event {
        TelemetryEvent::Pose(p) => {
            r.json(&format!("/{}/estimate", p.robot), schemas::ESTIMATE, log_ns, p.stamp_ns, p);
            let pose = Pose2::new(p.x_m, p.y_m, p.heading_rad);
            let in_frame = PoseInFrame {
                timestamp: FoxgloveTime::from_ns(p.stamp_ns),
                frame_id: WORLD_FRAME,
                pose: FoxglovePose::of(&pose),
            };
            r.json(&format!("/{}/pose", p.robot), schemas::POSE_IN_FRAME, log_ns, p.stamp_ns, &in_frame);
            r.json(
                "/tf",
                schemas::FRAME_TRANSFORM,
                log_ns,
                p.stamp_ns,
                &transform(WORLD_FRAME, &p.robot, p.stamp_ns, &pose),
            );
        }
        TelemetryEvent::Status(s) => {
            r.json(&format!("/{}/status", s.robot), schemas::STATUS, log_ns, log_ns, s)
        }
        TelemetryEvent::Health(h) => {
            r.json("/health", schemas::HEALTH, log_ns, log_ns, h);
            let level = match h.kind {
                HealthKind::Sample => return,
                HealthKind::Warning | HealthKind::Restarted => 3,
                HealthKind::Failed | HealthKind::Stale | HealthKind::Escalated => 4,
            };
            let kind = h.kind.as_str();
            let message =
                if h.message.is_empty() { kind.to_owned() } else { format!("{kind}: {}", h.message) };
            r.json(
                "/log",
                schemas::LOG,
                log_ns,
                log_ns,
                &log(log_ns, level, &h.source.to_string(), &message),
            );
        }
        TelemetryEvent::Mission(m) => {
            r.json("/mission", schemas::MISSION, log_ns, log_ns, m);
            let state = m.state.as_str();
            let level = if m.state == MissionState::Failed { 4 } else { 2 };
            let message = format!(
                "mission {} {state}{}",
                m.mission_id,
                if m.message.is_empty() { String::new() } else { format!(": {}", m.message) }
            );
            r.json("/log", schemas::LOG, log_ns, log_ns, &log(log_ns, level, "mission", &message));
        }
        TelemetryEvent::Observation(o) => {
            r.json("/observations", schemas::OBSERVATION, log_ns, o.stamp_ns, o)
        }
    }
}

#[derive(Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

impl Quaternion {
    fn of(pose: &Pose2) -> Self {
        let [x, y, z, w] = pose.orientation_quaternion();
        Quaternion { x, y, z, w }
    }
}

#[derive(Serialize)]
struct FoxglovePose {
    position: Vector3,
    orientation: Quaternion,
}

impl FoxglovePose {
    fn of(p: &Pose2) -> Self {
        FoxglovePose { position: Vector3 { x: p.x_m, y: p.y_m, z: 0.0 }, orientation: Quaternion::of(p) }
    }
}

#[derive(Serialize)]
struct PoseInFrame<'a> {
    timestamp: FoxgloveTime,
    frame_id: &'a str,
    pose: FoxglovePose,
}

#[derive(Serialize)]
struct FrameTransform<'a> {
    timestamp: FoxgloveTime,
    parent_frame_id: &'a str,
    child_frame_id: &'a str,
    translation: Vector3,
    rotation: Quaternion,
}

fn transform<'a>(parent: &'a str, child: &'a str, stamp_ns: i64, pose: &Pose2) -> FrameTransform<'a> {
    FrameTransform {
        timestamp: FoxgloveTime::from_ns(stamp_ns),
        parent_frame_id: parent,
        child_frame_id: child,
        translation: Vector3 { x: pose.x_m, y: pose.y_m, z: 0.0 },
        rotation: Quaternion::of(pose),
    }
}

#[derive(Serialize)]
struct LaserScan<'a> {
    timestamp: FoxgloveTime,
    frame_id: &'a str,
    pose: FoxglovePose,
    start_angle: f64,
    end_angle: f64,
    ranges: Vec<f64>,
    intensities: Vec<f64>,
    /// The scan's exact stamp in its robot's clock (`timestamp` is unsigned).
    stamp_ns: i64,
}

#[derive(Serialize)]
struct Log<'a> {
    timestamp: FoxgloveTime,
    level: u8,
    message: &'a str,
    name: &'a str,
    file: &'a str,
    line: u32,
}

fn log<'a>(log_ns: i64, level: u8, name: &'a str, message: &'a str) -> Log<'a> {
    Log { timestamp: FoxgloveTime::from_ns(log_ns), level, message, name, file: "", line: 0 }
}
