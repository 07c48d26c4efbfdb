//! Configuration: one TOML schema for a fleet and a scenario (robots, sensors and their noise,
//! landmarks, course, link, clocks, filter, API), loaded strictly and validated before use.
//!
//! Units are in the key names; degrees and milliseconds appear only here, at the edge, and are
//! converted to radians and seconds by the accessors that build model types.
//!
//! (One file of ~700 lines on purpose: it is the schema, every table's type next to the others,
//! so that it reads as the reference of the file format; validation is in `validate.rs`.)

pub mod devices;
mod feasible;
pub mod generate;
pub mod imaging;
pub mod network;
pub mod overrides;
pub mod replay;
mod validate;

pub(crate) use validate::valid_id;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point2};
use serde::{Deserialize, Serialize};

use crate::model::camera::{CameraIntrinsics, PanUnit};
use crate::model::course::{Course, Segment};
use crate::model::laser::LaserSpec;
use crate::model::pose::Pose2;
use crate::model::proprio::ProprioParams;
use crate::model::sonar::SonarArraySpec;

pub use validate::Problem;

/// The paper's experiment (`config/paper.toml`), compiled in: what `fleetloc run` uses by default.
pub const EMBEDDED_DEFAULT: &str = include_str!("../../config/paper.toml");
/// The name the embedded default is reported under.
pub const EMBEDDED_DEFAULT_NAME: &str = "<embedded config/paper.toml>";

/// Every shipped scenario, compiled in so that the API can start them by name: (file stem, TOML).
pub const SHIPPED: [(&str, &str); 4] = [
    ("paper", EMBEDDED_DEFAULT),
    ("blockage", include_str!("../../config/blockage.toml")),
    ("large", include_str!("../../config/large.toml")),
    ("degraded-camera", include_str!("../../config/degraded-camera.toml")),
];

/// A whole scenario: who is in the fleet, what they carry, where they drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub scenario: ScenarioConfig,
    #[serde(default)]
    pub api: ApiConfig,
    pub world: WorldConfig,
    pub landmarks: Vec<LandmarkConfig>,
    pub course: CourseConfig,
    pub filter: FilterConfig,
    pub link: LinkConfig,
    pub clock_sync: ClockSyncConfig,
    #[serde(default)]
    pub supervision: SupervisionConfig,
    #[serde(default)]
    pub mission: MissionConfig,
    #[serde(default)]
    pub safety: SafetyConfig,
    /// The group's zenoh network, for members on their own computers (`link = "zenoh"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<network::ZenohConfig>,
    pub robots: Vec<RobotConfig>,
}

/// When fleetloc stops a robot it drives (one on ARCOS) instead of steering it on a guess: its
/// data is stale, or its pose is uncertain. It stays stopped (VEL 0, RVEL 0, repeated) until it is
/// localized again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// No SIP from the robot for this long: its data is stale.
    pub stale_after_ms: f64,
    /// Its estimate not updated for this long, or (a member on its own computer) this old by the
    /// leader's clock: stale too. At least 300 ms: a member's estimate arrives as old as a report
    /// period (100 ms) and its link's latency.
    pub estimate_stale_after_ms: f64,
    /// Its estimated position's worst-direction σ above this: uncertain.
    pub max_position_sigma_m: f64,
    /// A robot stopped this long without being localized again fails the mission: the group
    /// waits for a stopped robot, and one the leader cannot see (beside or behind it) would hold
    /// it for good.
    #[serde(default = "default_max_stopped_s")]
    pub max_stopped_s: f64,
}

fn default_max_stopped_s() -> f64 {
    60.0
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_after_ms: 400.0,
            estimate_stale_after_ms: 1000.0,
            max_position_sigma_m: 0.15,
            max_stopped_s: default_max_stopped_s(),
        }
    }
}

/// How failed drivers are restarted (the supervisor's policy).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisionConfig {
    /// Delay before the first restart; doubled for each further restart within the window.
    pub initial_backoff_ms: f64,
    pub max_backoff_ms: f64,
    /// Restarts allowed per driver within `window_s` before escalating.
    pub max_restarts: u32,
    pub window_s: f64,
    /// What happens when a driver spends its budget.
    pub on_exhausted: Escalation,
    /// A driver silent for this many of its sample periods (at least `min_stale_ms`) has failed.
    pub stale_periods: f64,
    pub min_stale_ms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Escalation {
    /// The mission fails and stops.
    FailMission,
    /// The driver stays down; the mission goes on without it.
    ContinueDegraded,
}

impl Default for SupervisionConfig {
    fn default() -> Self {
        Self {
            initial_backoff_ms: 100.0,
            max_backoff_ms: 5000.0,
            max_restarts: 20,
            window_s: 60.0,
            on_exhausted: Escalation::FailMission,
            stale_periods: 10.0,
            min_stale_ms: 500.0,
        }
    }
}

/// The phases of a mission (§II): initialization with the robots still, then the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionConfig {
    /// Length of the initialization phase (robots still: clock sync, landmark fix, member fixes).
    pub init_s: f64,
    /// σ of the heading prior a member starts from (its planned heading): a member's heading is
    /// not observable while it stands still.
    pub member_heading_prior_deg: f64,
    /// A member hidden this long is relayed through its neighbour's sonar (§IV.C, case 2).
    pub relay_after_s: f64,
    /// Period of the estimate samples kept for the report.
    pub record_period_ms: f64,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self { init_s: 4.0, member_heading_prior_deg: 10.0, relay_after_s: 0.5, record_period_ms: 20.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub duration_s: f64,
    pub seed: u64,
    /// Fixed step of the simulated physics.
    pub physics_step_s: f64,
}

/// Shortest API token accepted (the operator's and the read-only one).
pub const MIN_TOKEN_LEN: usize = 16;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApiConfig {
    /// Address the HTTP API and dashboard listen on.
    pub bind: String,
    /// Bearer token for mutating requests; when absent it comes from `FLEETLOC_TOKEN` or is generated.
    #[serde(default)]
    pub token: Option<String>,
    /// Whether read-only endpoints need no token.
    #[serde(default = "yes")]
    pub open_reads: bool,
    /// Bearer token for reading only (dashboard viewers, the stream); when absent it comes from
    /// `FLEETLOC_READ_TOKEN`, else there is none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub read_token: Option<String>,
    /// Devices that a mission started through the API may name, beyond the simulator's (always
    /// allowed) and the `--config` scenario's own: ARCOS and laser addresses (`tcp://host:port`),
    /// serial ports (`serial:///dev/ttyUSB0`, any baud), cameras (`/dev/video0`), stream URLs.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub devices: Vec<String>,
    /// Directories under which such a mission may name video files and image sequences.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub media_dirs: Vec<PathBuf>,
    /// The mission store (SQLite file) of `fleetloc run`, relative to the working directory;
    /// `--db` overrides it. Without either, `$XDG_DATA_HOME/fleetloc/missions.db`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub db: Option<PathBuf>,
    /// Finished missions the store keeps (the newest; older ones go with their tracks, and their
    /// recordings when those are the store's own).
    #[serde(default = "default_keep_missions", skip_serializing_if = "is_default_keep_missions")]
    pub keep_missions: usize,
    /// Recordings of finished missions the store keeps (the newest), of those in its own
    /// `recordings/` directory: at ≈ 27 MB per minute of mission they fill a disk first. A file
    /// named with `--record` is the user's, never deleted.
    #[serde(default = "default_keep_recordings", skip_serializing_if = "is_default_keep_recordings")]
    pub keep_recordings: usize,
}

fn yes() -> bool {
    true
}

fn default_keep_missions() -> usize {
    1000
}

fn default_keep_recordings() -> usize {
    20
}

fn is_default_keep_missions(n: &usize) -> bool {
    *n == default_keep_missions()
}

fn is_default_keep_recordings(n: &usize) -> bool {
    *n == default_keep_recordings()
}

impl Default for ApiConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8080".into(),
            token: None,
            open_reads: true,
            read_token: None,
            devices: Vec::new(),
            media_dirs: Vec::new(),
            db: None,
            keep_missions: default_keep_missions(),
            keep_recordings: default_keep_recordings(),
        }
    }
}

/// The arena (walls the laser sees) and which two landmarks define the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    pub min_x_m: f64,
    pub min_y_m: f64,
    pub max_x_m: f64,
    pub max_y_m: f64,
    /// Landmark ids of LM_A (origin) and LM_B (on the +x axis), §III.C.2b condition 1.
    #[serde(default = "default_frame")]
    pub frame_landmarks: [String; 2],
}

fn default_frame() -> [String; 2] {
    ["A".into(), "B".into()]
}

/// A fixed landmark: a column of known radius, height and colour, at surveyed coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkConfig {
    pub id: String,
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
    pub height_m: f64,
    /// Colour of the column for the camera, `[r, g, b]`.
    pub color_rgb: [u8; 3],
}

impl LandmarkConfig {
    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.x_m, self.y_m)
    }
}

/// The designated course line of the experiment (§V.A): straight lines, circular arcs and curves,
/// driven by the leader; members keep their formation offsets along it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CourseConfig {
    pub start: PoseConfig,
    pub speed_mps: f64,
    /// Start over from the first segment after the last one (the course is closed).
    #[serde(default)]
    pub repeat: bool,
    pub segments: Vec<SegmentConfig>,
}

impl CourseConfig {
    /// The course as model geometry (radians, arc-length parameterized).
    pub fn course(&self) -> Course {
        let segments = self
            .segments
            .iter()
            .map(|s| match *s {
                SegmentConfig::Line { length_m } => Segment::Line { length_m },
                SegmentConfig::Arc { radius_m, sweep_deg } => {
                    Segment::Arc { radius_m, sweep_rad: sweep_deg.to_radians() }
                }
                SegmentConfig::Curve { length_m, start_curvature_per_m, end_curvature_per_m } => {
                    Segment::Curve {
                        length_m,
                        start_curvature: start_curvature_per_m,
                        end_curvature: end_curvature_per_m,
                    }
                }
            })
            .collect();
        Course::new(self.start.pose(), segments, self.repeat)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SegmentConfig {
    /// A straight line.
    Line { length_m: f64 },
    /// A circular arc; positive sweep turns left (counter-clockwise).
    Arc { radius_m: f64, sweep_deg: f64 },
    /// A smooth curve whose curvature goes linearly from `start` to `end` (a clothoid piece).
    Curve { length_m: f64, start_curvature_per_m: f64, end_curvature_per_m: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
}

impl PoseConfig {
    pub fn pose(&self) -> Pose2 {
        Pose2::new(self.x_m, self.y_m, self.heading_deg.to_radians())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterConfig {
    /// Probability mass inside the χ² gate (e.g. 0.997); innovations outside are rejected.
    pub gate_probability: f64,
    /// Steps kept in the state history for delayed observations (§IV.B).
    pub history_depth: usize,
    /// Additive EKF process noise per second of motion, `[x, y, θ]` (m², m², rad² per s).
    pub ekf_process_noise_per_s: [[f64; 3]; 3],
    /// Random walk of the wheel speeds in the proprioceptive KF (m/s per √s).
    pub wheel_speed_walk: f64,
    /// Random walk of the yaw rate beyond the wheels' prediction (rad/s per √s).
    pub yaw_rate_walk: f64,
    /// How long an error of the fused wheel speeds and yaw rate persists (s): a step's motion
    /// noise is their variance × this time × the step's length, a density, the same at any sample
    /// rate (0.1 s: an error held for one sample at 10 Hz).
    #[serde(default = "default_odometry_error_correlation_s")]
    pub odometry_error_correlation_s: f64,
    /// Observations whose stamp is older than this are rejected as stale.
    pub max_observation_age_s: f64,
    /// How a reading taken from another robot's uncertain estimate (a member seen by the leader)
    /// is fused: `"split_ci"` (default: consistent whatever the two estimates' correlation) or
    /// `"independent"` (the paper's plain EKF, which counts the leader's error again at each reading).
    #[serde(default)]
    pub correlation: crate::model::intersection::Correlation,
}

fn default_odometry_error_correlation_s() -> f64 {
    0.1
}

impl FilterConfig {
    pub fn ekf_process_noise(&self) -> Matrix3<f64> {
        let q = &self.ekf_process_noise_per_s;
        Matrix3::from_fn(|r, c| q[r][c])
    }
}

/// The ad-hoc network between leader and members (802.11b in the paper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    pub latency_mean_ms: f64,
    pub latency_jitter_ms: f64,
    /// Probability that a message is lost.
    pub loss: f64,
    /// Probability that a message overtakes the one before it.
    pub reorder: f64,
}

/// NTP-style synchronization of member clocks to the leader's (§IV.B).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockSyncConfig {
    /// Exchanges at initialization.
    pub initial_burst: usize,
    /// Period of the exchanges during the run.
    pub interval_s: f64,
    /// Exchanges kept by the filter.
    pub window: usize,
    /// Fraction of the window, lowest delay first, that the estimate uses.
    pub keep_fraction: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Leader,
    Member,
}

impl Role {
    /// Its name as serialized (a scenario file's, a report's).
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Leader => "leader",
            Role::Member => "member",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Platform {
    #[serde(rename = "pioneer-3at")]
    Pioneer3At,
    #[serde(rename = "amigobot")]
    AmigoBot,
    #[serde(rename = "generic")]
    Generic,
}

impl Platform {
    /// The name a scenario file uses.
    pub fn as_str(self) -> &'static str {
        match self {
            Platform::Pioneer3At => "pioneer-3at",
            Platform::AmigoBot => "amigobot",
            Platform::Generic => "generic",
        }
    }

    /// What a robot of this platform can measure (`None` for a generic robot, which may be any):
    /// ranges that the real robots, with what they carry, fall in. An AmigoBot is 33 × 28 cm and a
    /// differential drive 279 mm wide (β ≈ 1); a Pioneer 3-AT is 51 × 50 cm (more with a laser and
    /// a PTZ camera on top) and skid-steers on a 0.4 m track, which makes its effective base 1.3–2.5
    /// times that.
    pub fn geometry(self) -> Option<PlatformGeometry> {
        match self {
            Platform::AmigoBot => {
                Some(PlatformGeometry { body_radius_m: (0.13, 0.25), effective_base_m: (0.18, 0.35) })
            }
            Platform::Pioneer3At => {
                Some(PlatformGeometry { body_radius_m: (0.25, 0.55), effective_base_m: (0.40, 1.2) })
            }
            Platform::Generic => None,
        }
    }
}

/// The body and drive a platform can have, each an inclusive range in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformGeometry {
    /// Radius of the circle around the body (the simulator's disc, the laser's and camera's view of it).
    pub body_radius_m: (f64, f64),
    /// β·D_RL of §III.B: the wheel base the odometry's turning rate implies.
    pub effective_base_m: (f64, f64),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub id: String,
    pub role: Role,
    pub platform: Platform,
    /// Radius of the body (for line-of-sight and the laser's view of it).
    pub body_radius_m: f64,
    /// Height of the body (the camera sees it; a member's coloured column stands on top).
    pub body_height_m: f64,
    /// D_RL of §III.B.
    pub wheel_base_m: f64,
    /// β of §III.B.
    pub beta: f64,
    pub max_speed_mps: f64,
    /// Where the robot starts in the simulator (truth; estimators never read it). When absent: the
    /// course start for the leader, the formation offset from it for a member.
    #[serde(default)]
    pub start: Option<PoseConfig>,
    /// Offset from the leader along the course: metres ahead (negative: behind) and to the left.
    #[serde(default)]
    pub formation: FormationConfig,
    pub odometer: OdometerConfig,
    pub gyro: GyroConfig,
    #[serde(default)]
    pub laser: Option<LaserConfig>,
    #[serde(default)]
    pub camera: Option<CameraConfig>,
    #[serde(default)]
    pub ptz: Option<PtzConfig>,
    #[serde(default)]
    pub sonar: Option<SonarConfig>,
    /// The coloured column on top of a member that the leader's camera looks for (§IV.A).
    #[serde(default)]
    pub target: Option<TargetConfig>,
    /// Errors the simulator gives this robot's sensors: truth, never told to the estimators.
    #[serde(default)]
    pub sim: SimErrorsConfig,
    /// The robot is a real one (or the vendor's simulator) over ARCOS: its odometer and sonar come
    /// from it, the mission's course following drives it, and the simulated world takes its pose
    /// from it (its own odometry) instead of simulating it.
    #[serde(default)]
    pub arcos: Option<ArcosRobotConfig>,
    /// Where each of its devices comes from (absent: the robot's ARCOS base for its odometer and
    /// sonar if it has one, and no gyro then; the simulator for everything else).
    #[serde(default)]
    pub devices: DevicesConfig,
    /// Where a member's agent runs: here over the simulated link, or on its own computer over
    /// zenoh.
    #[serde(default, skip_serializing_if = "network::MemberLink::is_sim")]
    pub link: network::MemberLink,
}

/// The implementations a device can come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceDriver {
    /// fleetloc's simulated world.
    Sim,
    /// The robot's ARCOS base (`[robots.arcos]`): odometer and sonar, and a simulator's in-band
    /// laser.
    Arcos,
    /// A Hokuyo laser over SCIP 2.0 (`address`: tcp://host:port or serial:///dev/ttyACM0?baud=115200).
    Scip,
    /// A Sony VISCA pan-tilt (`address`: serial:///dev/ttyUSB0?baud=9600 or udp://host:52381).
    Visca,
    /// A camera through OpenCV (`address`: a device index, /dev/video0, a file, frames/%04d.png, rtsp://…).
    Video,
    /// The robot does without this device.
    None,
}

impl DeviceDriver {
    pub fn as_str(self) -> &'static str {
        match self {
            DeviceDriver::Sim => "sim",
            DeviceDriver::Arcos => "arcos",
            DeviceDriver::Scip => "scip",
            DeviceDriver::Visca => "visca",
            DeviceDriver::Video => "video",
            DeviceDriver::None => "none",
        }
    }
}

/// One device's source: `laser = "sim"`, or `laser = { driver = "scip", address = "…" }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceConfig {
    pub driver: DeviceDriver,
    /// Where the device is (see [`DeviceDriver`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub address: Option<String>,
    /// The device's model where the driver needs it (VISCA: evi-d30, evi-d70, evi-d100).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// A laser's scans stamped from the sensor's clock (`sensor`, synchronized) or their arrival.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp: Option<ScanStamping>,
    /// Time from the measurement to its arrival, subtracted from arrival stamps (ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<f64>,
}

/// How a laser's scans are stamped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScanStamping {
    Sensor,
    Arrival,
}

/// A device entry as a scenario writes it: a driver's name alone, or the whole table (each with
/// serde's own error for what is wrong in it).
fn device_entry<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<DeviceConfig>, D::Error> {
    struct Entry;
    impl<'de> serde::de::Visitor<'de> for Entry {
        type Value = DeviceConfig;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a driver name (sim, arcos, scip, visca, video, none) or a table with `driver`")
        }
        fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<DeviceConfig, E> {
            let driver = DeviceDriver::deserialize(serde::de::value::StrDeserializer::<E>::new(v))?;
            Ok(DeviceConfig::of(driver))
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<DeviceConfig, A::Error> {
            DeviceConfig::deserialize(serde::de::value::MapAccessDeserializer::new(map))
        }
    }
    d.deserialize_any(Entry).map(Some)
}

impl DeviceConfig {
    pub fn of(driver: DeviceDriver) -> Self {
        DeviceConfig { driver, address: None, model: None, stamp: None, latency_ms: None }
    }
}

/// The VISCA models the driver knows (their ranges and speeds are in `drivers::visca`).
pub const VISCA_MODELS: [&str; 3] = ["evi-d30", "evi-d70", "evi-d100"];

/// Where each device of a robot comes from; absent entries take the defaults of
/// [`RobotConfig::device`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DevicesConfig {
    #[serde(default, deserialize_with = "device_entry", skip_serializing_if = "Option::is_none")]
    pub odometer: Option<DeviceConfig>,
    #[serde(default, deserialize_with = "device_entry", skip_serializing_if = "Option::is_none")]
    pub gyro: Option<DeviceConfig>,
    #[serde(default, deserialize_with = "device_entry", skip_serializing_if = "Option::is_none")]
    pub laser: Option<DeviceConfig>,
    #[serde(default, deserialize_with = "device_entry", skip_serializing_if = "Option::is_none")]
    pub camera: Option<DeviceConfig>,
    #[serde(default, deserialize_with = "device_entry", skip_serializing_if = "Option::is_none")]
    pub ptz: Option<DeviceConfig>,
    #[serde(default, deserialize_with = "device_entry", skip_serializing_if = "Option::is_none")]
    pub sonar: Option<DeviceConfig>,
}

impl DevicesConfig {
    /// The entry for device `name` (`odometer`, `gyro`, `laser`, `camera`, `ptz`, `sonar`).
    pub fn get(&self, name: &str) -> Option<&DeviceConfig> {
        match name {
            "odometer" => self.odometer.as_ref(),
            "gyro" => self.gyro.as_ref(),
            "laser" => self.laser.as_ref(),
            "camera" => self.camera.as_ref(),
            "ptz" => self.ptz.as_ref(),
            "sonar" => self.sonar.as_ref(),
            _ => None,
        }
    }
}

/// How to reach an ARCOS robot, and overrides of its platform's conversion factors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArcosRobotConfig {
    /// `tcp://host:port` (MobileSim / AMRISim listen on 8101, 8102, …; wireless serial bridges).
    pub address: String,
    pub platform: ArcosPlatform,
    /// Subtracted from a SIP's receipt time to stamp its samples.
    #[serde(default = "default_arcos_latency_ms")]
    pub latency_ms: f64,
    #[serde(default)]
    pub dist_conv_mm: Option<f64>,
    #[serde(default)]
    pub vel_conv: Option<f64>,
    #[serde(default)]
    pub angle_conv_rad: Option<f64>,
    /// The robot is a simulator's (MobileSim, AMRISim): ask for its true pose (SIMSTAT) before
    /// every SIP and take it as the world's truth — for scoring and for what simulated sensors
    /// see, never as an estimator's input.
    #[serde(default)]
    pub simstat: bool,
    /// Where SIMSTAT's poses are: `anchored` (the simulator's map is its own: the robot's first
    /// SIMSTAT is taken to be its start) or `scenario` (the map is the scenario's, as with robots
    /// that share one simulated world: the poses are the scenario's coordinates).
    #[serde(default)]
    pub simstat_frame: SimstatFrame,
}

/// The frame of a simulator's SIMSTAT poses (see [`ArcosRobotConfig::simstat_frame`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimstatFrame {
    #[default]
    Anchored,
    Scenario,
}

fn default_arcos_latency_ms() -> f64 {
    20.0
}

/// A serial address: the device path and the baud rate (9600 when not given).
pub fn parse_serial_address(address: &str) -> Option<(String, u32)> {
    let rest = address.strip_prefix("serial://")?;
    let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
    if path.is_empty() {
        return None;
    }
    let mut baud = 9600;
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        match pair.split_once('=') {
            Some(("baud", v)) => baud = v.parse().ok().filter(|b| *b > 0)?,
            _ => return None,
        }
    }
    Some((path.to_owned(), baud))
}

/// An ARCOS platform whose parameters the driver knows: `amigo`, `amigo-sh`, `p3at` or `p3at-sh`
/// (the `-sh` controllers count in mm). A name it does not know is kept as given, so that
/// validation reports it together with every other problem of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ArcosPlatform {
    Amigo,
    AmigoSh,
    P3at,
    P3atSh,
    Unknown(String),
}

impl ArcosPlatform {
    pub const KNOWN: [ArcosPlatform; 4] =
        [ArcosPlatform::Amigo, ArcosPlatform::AmigoSh, ArcosPlatform::P3at, ArcosPlatform::P3atSh];

    pub fn as_str(&self) -> &str {
        match self {
            ArcosPlatform::Amigo => "amigo",
            ArcosPlatform::AmigoSh => "amigo-sh",
            ArcosPlatform::P3at => "p3at",
            ArcosPlatform::P3atSh => "p3at-sh",
            ArcosPlatform::Unknown(name) => name,
        }
    }

    /// The platform called `name` (`Unknown` when it is none of the known ones).
    pub fn named(name: &str) -> Self {
        Self::KNOWN
            .into_iter()
            .find(|p| p.as_str() == name)
            .unwrap_or_else(|| ArcosPlatform::Unknown(name.to_owned()))
    }
}

impl std::fmt::Display for ArcosPlatform {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for ArcosPlatform {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for ArcosPlatform {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d).map(|name| ArcosPlatform::named(&name))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationConfig {
    pub ahead_m: f64,
    pub left_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometerConfig {
    pub rate_hz: f64,
    pub wheel_speed_sigma_mps: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroConfig {
    pub rate_hz: f64,
    pub sigma_rad_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserConfig {
    pub rate_hz: f64,
    pub fov_deg: f64,
    pub step_deg: f64,
    pub beams: usize,
    pub min_range_m: f64,
    pub max_range_m: f64,
    pub range_sigma_m: f64,
    pub mount: PoseConfig,
}

impl LaserConfig {
    pub fn spec(&self) -> LaserSpec {
        LaserSpec {
            fov_rad: self.fov_deg.to_radians(),
            step_rad: self.step_deg.to_radians(),
            beams: self.beams,
            min_range_m: self.min_range_m,
            max_range_m: self.max_range_m,
            range_sigma_m: self.range_sigma_m,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub rate_hz: f64,
    pub intrinsics: CameraIntrinsics,
    /// Position of the optical centre on the robot; its heading is the pan zero.
    pub mount: PoseConfig,
    pub height_m: f64,
    /// σ of the bearing error the detector cannot see in its frames — the calibration's (lens model,
    /// mount) — added to the σ each detection measures of itself (its rows' agreement).
    pub bearing_sigma_deg: f64,
    /// Rolling-shutter readout, first row to last, ms (0: a global shutter). The detector stamps each
    /// column with the time its rows were exposed.
    #[serde(default)]
    pub readout_ms: f64,
    /// Time the detector takes for a frame (stage 1 + stage 2, §IV.A).
    pub detection_delay_ms: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PtzConfig {
    /// How often the unit reports its pan angle.
    pub rate_hz: f64,
    pub min_pan_deg: f64,
    pub max_pan_deg: f64,
    pub max_pan_rate_deg_s: f64,
    /// σ of the pan angle η_k the unit reports.
    pub pan_sigma_deg: f64,
}

impl PtzConfig {
    pub fn pan_unit(&self) -> PanUnit {
        PanUnit { min_pan_rad: self.min_pan_deg.to_radians(), max_pan_rad: self.max_pan_deg.to_radians() }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SonarConfig {
    pub rate_hz: f64,
    pub cone_half_angle_deg: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    pub range_sigma_fraction: f64,
    /// Sonar poses on the robot; when absent, the paper's ring of 8 head and 2 tail sonars.
    #[serde(default)]
    pub sonars: Option<Vec<PoseConfig>>,
}

impl SonarConfig {
    pub fn spec(&self, body_radius_m: f64) -> SonarArraySpec {
        let sonars = match &self.sonars {
            Some(list) => list.iter().map(PoseConfig::pose).collect(),
            None => SonarArraySpec::paper_ring(body_radius_m).sonars,
        };
        SonarArraySpec {
            sonars,
            cone_half_angle_rad: self.cone_half_angle_deg.to_radians(),
            min_range_m: self.min_range_m,
            max_range_m: self.max_range_m,
            range_sigma_fraction: self.range_sigma_fraction,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    pub color_rgb: [u8; 3],
    pub column_radius_m: f64,
    pub column_height_m: f64,
}

/// The simulator's hidden errors for one robot (what makes dead reckoning drift, the paper's "BR").
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimErrorsConfig {
    /// Scale error of the left and right wheel odometry (0.01 = reads 1 % long).
    #[serde(default)]
    pub wheel_scale_error: [f64; 2],
    /// Error of the robot's true effective wheel base against its configured β·D_RL (0.02: the
    /// body turns as if its base were 2 % wider, 2 % less than its estimator computes from the
    /// wheels): the simulator's truth does not move with the estimator's own numbers.
    #[serde(default)]
    pub base_error: f64,
    /// Sideways slip in turns: outward speed (m/s) per m/s² of centripetal acceleration, which no
    /// wheel and no gyro measures.
    #[serde(default)]
    pub lateral_slip_s: f64,
    #[serde(default)]
    pub gyro_initial_bias_rad_s: f64,
    /// Random walk of the gyro bias (rad/s per √s).
    #[serde(default)]
    pub gyro_bias_walk: f64,
    /// Offset of this robot's clock from the leader's, and its drift.
    #[serde(default)]
    pub clock_offset_ms: f64,
    #[serde(default)]
    pub clock_drift_ppm: f64,
    /// How far the robot really starts from its planned start pose (σ of a Gaussian offset), so
    /// that a planned pose given to an estimator as a prior is not the truth.
    #[serde(default)]
    pub start_position_sigma_m: f64,
    #[serde(default)]
    pub start_heading_sigma_deg: f64,
    /// σ of the Gaussian pixel noise of this robot's camera (8-bit intensity levels).
    #[serde(default)]
    pub image_noise_sigma: f64,
    /// A real camera's defects for this robot's simulated camera (blur, exposure, white balance,
    /// vignetting, compression; rolling shutter from `camera.readout_ms`). Absent: the ideal camera.
    #[serde(default)]
    pub imaging: Option<imaging::Imaging>,
}

impl SimErrorsConfig {
    /// How far the robot really starts from its planned start (in the start's frame), from
    /// three standard-normal draws: its start errors' σ times each.
    pub fn start_offset(&self, mut standard_normal: impl FnMut() -> f64) -> crate::model::pose::Pose2 {
        let sigma_m = self.start_position_sigma_m;
        let (x, y) = (sigma_m * standard_normal(), sigma_m * standard_normal());
        crate::model::pose::Pose2::new(x, y, self.start_heading_sigma_deg.to_radians() * standard_normal())
    }
}

impl RobotConfig {
    /// Its place relative to the leader (m ahead, m to the left): its formation's for a member,
    /// none for the leader.
    pub fn formation_offset(&self) -> (f64, f64) {
        match self.role {
            Role::Leader => (0.0, 0.0),
            Role::Member => (self.formation.ahead_m, self.formation.left_m),
        }
    }

    /// Where device `name` of this robot comes from: its `[robots.devices]` entry, or by default
    /// the ARCOS base for the odometer and sonar of a robot on ARCOS (which then has no gyro: the
    /// AmigoBot has none), and the simulator for everything else.
    pub fn device(&self, name: &str) -> DeviceConfig {
        if let Some(d) = self.devices.get(name) {
            return d.clone();
        }
        match (self.arcos.is_some(), name) {
            (true, "odometer" | "sonar") => DeviceConfig::of(DeviceDriver::Arcos),
            (true, "gyro") => DeviceConfig::of(DeviceDriver::None),
            _ => DeviceConfig::of(DeviceDriver::Sim),
        }
    }

    /// Parameters of this robot's whole estimator (KF + EKF + history).
    pub fn estimator_params(&self, filter: &FilterConfig) -> crate::model::estimator::EstimatorParams {
        crate::model::estimator::EstimatorParams {
            proprio: self.proprio_params(filter),
            process_noise_per_s: filter.ekf_process_noise(),
            history_depth: filter.history_depth,
            // Validation keeps the probability inside (0.5, 1): the quantile exists.
            gates: crate::model::chi2::Gates::new(filter.gate_probability)
                .unwrap_or_else(|_| crate::model::chi2::Gates::open()),
            correlation: filter.correlation,
            max_observation_age_ns: crate::model::time::secs_to_ns(filter.max_observation_age_s),
            max_wheel_speed_mps: 3.0 * self.max_speed_mps.max(0.1),
            gyro_wait_ns: 150_000_000,
            // Five periods missed, and never under half a second: a driver restart, not jitter.
            max_odometer_gap_ns: crate::model::time::secs_to_ns((5.0 / self.odometer.rate_hz).max(0.5)),
            // ARCOS's watchdog stops a base 2 s after its last command.
            max_coast_ns: 2_000_000_000,
            velocity_noise: Default::default(),
        }
    }

    /// Parameters of this robot's proprioceptive Kalman filter (§III.B).
    pub fn proprio_params(&self, filter: &FilterConfig) -> ProprioParams {
        ProprioParams {
            wheel_base_m: self.wheel_base_m,
            beta: self.beta,
            wheel_speed_walk: filter.wheel_speed_walk,
            yaw_rate_walk: filter.yaw_rate_walk,
            wheel_speed_sigma_mps: self.odometer.wheel_speed_sigma_mps,
            gyro_sigma_rad_s: self.gyro.sigma_rad_s,
            error_correlation_s: filter.odometry_error_correlation_s,
        }
    }
}

/// Why a configuration could not be used. Every message names the source and what to change.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // (the I/O error is part of the message, not a source: `{:#}` would print it twice)
    #[error("{}: cannot read: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: {} problem(s):\n{}", problems.len(), problems.iter().map(|p| format!("  - {p}")).collect::<Vec<_>>().join("\n"))]
    Invalid { origin: String, problems: Vec<Problem> },
}

impl Config {
    /// The compiled-in paper scenario.
    pub fn embedded_default() -> Result<Self, ConfigError> {
        Self::from_toml_str(EMBEDDED_DEFAULT, EMBEDDED_DEFAULT_NAME)
    }

    /// The shipped scenarios by file stem (`paper`, `blockage`, `large`), each parsed and validated.
    pub fn shipped() -> Result<BTreeMap<String, Config>, ConfigError> {
        SHIPPED
            .iter()
            .map(|(name, text)| {
                Ok((
                    (*name).to_owned(),
                    Self::from_toml_str(text, &format!("<embedded config/{name}.toml>"))?,
                ))
            })
            .collect()
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|error| ConfigError::Io { path: path.to_owned(), error })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates; `origin` names the source in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let problems = config.problems();
        if problems.is_empty() {
            Ok(config)
        } else {
            Err(ConfigError::Invalid { origin: origin.to_owned(), problems })
        }
    }

    /// Every semantic problem of this configuration (empty when it is usable).
    pub fn problems(&self) -> Vec<Problem> {
        validate::check(self)
    }

    /// The leader (validation guarantees exactly one).
    pub fn leader(&self) -> Option<&RobotConfig> {
        self.robots.iter().find(|r| r.role == Role::Leader)
    }

    /// Where robot `r` is planned to start, in the scenario's coordinates: its `start`, or its
    /// place in the formation at the course's start (the leader's is the start itself).
    pub fn planned_start(&self, r: &RobotConfig) -> crate::model::pose::Pose2 {
        let (ahead_m, left_m) = r.formation_offset();
        r.start.map(|p| p.pose()).unwrap_or_else(|| self.course.course().offset_pose(0.0, ahead_m, left_m))
    }

    /// What in the scenario runs only in real time, if anything: robots on ARCOS, and a group on
    /// zenoh (its members on their own computers, and whoever follows its telemetry, keep real
    /// clocks and leases).
    pub fn real_time_only(&self) -> Option<&'static str> {
        if self.robots.iter().any(|r| r.arcos.is_some()) {
            Some("robots on ARCOS")
        } else if self.robots.iter().any(|r| !r.link.is_sim()) {
            Some("members on their own computers (link = \"zenoh\")")
        } else if self.zenoh.is_some() {
            Some("groups on zenoh (a [zenoh] section)")
        } else {
            None
        }
    }

    /// Members sorted by id.
    pub fn members(&self) -> Vec<&RobotConfig> {
        let mut m: Vec<_> = self.robots.iter().filter(|r| r.role == Role::Member).collect();
        m.sort_by(|a, b| a.id.cmp(&b.id));
        m
    }

    pub fn landmark(&self, id: &str) -> Option<&LandmarkConfig> {
        self.landmarks.iter().find(|l| l.id == id)
    }

    /// The landmark frame of `world.frame_landmarks` (the world frame everything is planned in).
    pub fn frame(&self) -> Result<crate::model::pose::LandmarkFrame, FrameError> {
        let [a, b] = &self.world.frame_landmarks;
        let (Some(la), Some(lb)) = (self.landmark(a), self.landmark(b)) else {
            return Err(FrameError::Undefined);
        };
        crate::model::pose::LandmarkFrame::from_landmarks(la.position(), lb.position())
            .map_err(FrameError::Invalid)
    }
}

/// Why a scenario has no landmark frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("frame landmarks are not defined")]
    Undefined,
    #[error("{0}")]
    Invalid(crate::model::pose::LandmarkFrameError),
}

/// The paper scenario's camera (640×480, 60° view, barrel distortion): the fixture of image tests.
#[cfg(test)]
pub(crate) fn paper_camera() -> CameraIntrinsics {
    let config = Config::embedded_default().expect("the embedded default loads");
    config.leader().and_then(|l| l.camera.as_ref()).map(|c| c.intrinsics).expect("the leader has a camera")
}

#[cfg(test)]
mod tests;
