//! The description a fleet graph is built from: which robots run an estimator here, which are
//! members behind a link, the leader's observer pipeline and every device — planned from the
//! scenario (or, for recorded data, from the recording), never from the truth.

use std::collections::BTreeMap;

use nalgebra::Point2;

use crate::config::{ClockSyncConfig, Config, DeviceDriver, RobotConfig};
use crate::drivers::link::LinkParams;
use crate::drivers::provider::DriverKind;
use crate::model::camera::CameraIntrinsics;
use crate::model::estimator::EstimatorParams;
use crate::model::formation::Formation;
use crate::model::laser::LaserSpec;
use crate::model::pose::Pose2;
use crate::model::sonar::SonarArraySpec;
use crate::model::time::secs_to_ns;
use crate::vision::column::ColumnSpan;
use crate::vision::detect::TargetId;
use crate::vision::twin::ColorTarget;

use super::GraphError;

/// A fault to inject into a driver (the failure drill): it panics at every multiple of the period.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultInjection {
    pub robot: String,
    pub kind: DriverKind,
    pub panic_every_s: f64,
}

impl FaultInjection {
    /// The driver's name, e.g. `leader/laser`.
    pub fn driver(&self) -> String {
        format!("{}/{}", self.robot, self.kind)
    }
}

/// A robot whose estimator runs in this process (the leader's KF + EKF; a recorded robot).
#[derive(Debug, Clone)]
pub struct EstimatorSpec {
    pub id: String,
    pub params: EstimatorParams,
}

/// Which halves of a member run in this process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemberHalves {
    /// Its proxy and its agent, over the simulated link.
    Both,
    /// Its proxy, in the leader's process; its agent is on its own computer, over zenoh.
    Proxy,
    /// Its agent, in the member's own process (`fleetloc member`), over zenoh.
    Agent,
}

/// A member: its proxy here, its agent (in simulation, also here) over a link.
#[derive(Debug, Clone)]
pub struct MemberSpec {
    pub id: String,
    pub halves: MemberHalves,
    pub params: EstimatorParams,
    pub sonar: Option<SonarArraySpec>,
    /// Planned heading (from the plan, not the truth) and its σ.
    pub heading_prior: (f64, f64),
    /// The simulated member computer's clock against the leader's.
    pub clock_offset_ns: i64,
    pub clock_drift_ppm: f64,
}

/// The leader's exteroceptive pipeline: camera → detector → fusion (with the laser), and the
/// blockage resolver.
#[derive(Debug, Clone)]
pub struct ObserverSpec {
    pub leader: String,
    pub laser: LaserSpec,
    pub laser_mount: Pose2,
    pub laser_sigma_m: f64,
    pub camera_mount: Pose2,
    pub intrinsics: CameraIntrinsics,
    /// σ of a bearing beyond what each detection measures of itself: the calibration's and the
    /// pan reading's (added to each detection's own σ).
    pub bearing_sigma_rad: f64,
    /// The camera's rolling-shutter readout, first row to last, seconds.
    pub readout_s: f64,
    pub gaze_every_ns: i64,
    pub pan_limits: (f64, f64),
    pub landmarks: BTreeMap<String, (Point2<f64>, f64)>,
    pub frame_landmarks: [String; 2],
    pub targets: Vec<ColorTarget>,
    /// Body radius, column radius and planned start position (world frame) of each member.
    pub member_radii: BTreeMap<String, f64>,
    pub member_columns: BTreeMap<String, f64>,
    /// How high each member's body reaches above the camera (negative: below its line).
    pub member_tops_above_camera_m: BTreeMap<String, f64>,
    pub planned_members: BTreeMap<String, Point2<f64>>,
    /// Each member's place on the course relative to the leader: where to expect it once the
    /// group moves.
    pub formation: Formation,
    pub max_target_speed_mps: f64,
    pub relay_after_ns: i64,
    pub sonar_sigma_fraction: f64,
}

/// One device of one robot, as the providers are asked for it.
#[derive(Debug, Clone)]
pub struct DeviceSpec {
    pub robot: RobotConfig,
    pub kind: DriverKind,
    /// The configured rate (a provider may override it with the device's own).
    pub rate_hz: f64,
}

/// What to spawn.
#[derive(Debug, Clone, Default)]
pub struct FleetSpec {
    pub estimators: Vec<EstimatorSpec>,
    pub members: Vec<MemberSpec>,
    pub observer: Option<ObserverSpec>,
    pub devices: Vec<DeviceSpec>,
    pub link: Option<LinkParams>,
    pub clock_sync: Option<ClockSyncConfig>,
    /// Seeds the simulated links' random streams.
    pub seed: u64,
}

impl FleetSpec {
    /// A scenario's fleet: the leader's estimator and observer, a member per other robot, a device
    /// per configured sensor. Everything is planned from the configuration (start poses from the
    /// plan, never from the truth).
    pub fn from_config(cfg: &Config) -> Result<Self, GraphError> {
        let leader = cfg.leader().ok_or(GraphError::NoLeader)?;
        let laser = leader.laser.clone().ok_or(GraphError::LeaderLacks("laser"))?;
        let camera = leader.camera.clone().ok_or(GraphError::LeaderLacks("camera"))?;
        let ptz = leader.ptz.clone().ok_or(GraphError::LeaderLacks("PTZ"))?;
        let frame = cfg.frame()?;
        let course = cfg.course.course();
        let planned = |m: &RobotConfig| frame.world_from_surveyed(&cfg.planned_start(m));
        let members = cfg.members();
        let landmarks = cfg
            .landmarks
            .iter()
            .map(|l| {
                let p = frame.world_from_surveyed(&Pose2::new(l.x_m, l.y_m, 0.0)).position();
                (l.id.clone(), (p, l.radius_m))
            })
            .collect();
        let targets = cfg
            .landmarks
            .iter()
            .map(|l| ColorTarget {
                id: TargetId::Landmark(l.id.clone()),
                color_rgb: l.color_rgb,
                radius_m: l.radius_m,
                span: Some(ColumnSpan { bottom_m: -camera.height_m, top_m: l.height_m - camera.height_m }),
            })
            .chain(members.iter().filter_map(|m| {
                m.target.as_ref().map(|t| ColorTarget {
                    id: TargetId::Member(m.id.clone()),
                    color_rgb: t.color_rgb,
                    radius_m: t.column_radius_m,
                    span: Some(ColumnSpan {
                        bottom_m: m.body_height_m - camera.height_m,
                        top_m: m.body_height_m + t.column_height_m - camera.height_m,
                    }),
                })
            }))
            .collect();
        let observer = ObserverSpec {
            leader: leader.id.clone(),
            laser: laser.spec(),
            laser_mount: laser.mount.pose(),
            laser_sigma_m: laser.range_sigma_m,
            camera_mount: camera.mount.pose(),
            intrinsics: camera.intrinsics,
            bearing_sigma_rad: (camera.bearing_sigma_deg.powi(2) + ptz.pan_sigma_deg.powi(2))
                .sqrt()
                .to_radians(),
            readout_s: camera.readout_ms * 1e-3,
            gaze_every_ns: secs_to_ns(1.0 / camera.rate_hz),
            pan_limits: (ptz.min_pan_deg.to_radians(), ptz.max_pan_deg.to_radians()),
            landmarks,
            frame_landmarks: cfg.world.frame_landmarks.clone(),
            targets,
            member_radii: members.iter().map(|m| (m.id.clone(), m.body_radius_m)).collect(),
            member_columns: members
                .iter()
                .filter_map(|m| m.target.as_ref().map(|t| (m.id.clone(), t.column_radius_m)))
                .collect(),
            member_tops_above_camera_m: members
                .iter()
                .map(|m| (m.id.clone(), m.body_height_m - camera.height_m))
                .collect(),
            planned_members: members.iter().map(|m| (m.id.clone(), planned(m).position())).collect(),
            formation: Formation::new(
                course.clone(),
                frame,
                members.iter().map(|m| (m.id.clone(), (m.formation.ahead_m, m.formation.left_m))).collect(),
            ),
            max_target_speed_mps: members.iter().map(|m| m.max_speed_mps).fold(0.0, f64::max),
            relay_after_ns: secs_to_ns(cfg.mission.relay_after_s),
            sonar_sigma_fraction: members
                .iter()
                .filter_map(|m| m.sonar.as_ref())
                .map(|s| s.range_sigma_fraction)
                .fold(0.01, f64::max),
        };
        let mut devices = Vec::new();
        for r in std::iter::once(leader).chain(members.iter().copied()) {
            // A member on its own computer runs its devices there; here only what the world here
            // simulates for it.
            let here =
                |kind: DriverKind| r.link.is_sim() || r.device(kind.as_str()).driver == DeviceDriver::Sim;
            devices.extend(device_specs(r).into_iter().filter(|d| here(d.kind)));
        }
        let halves = |m: &RobotConfig| if m.link.is_sim() { MemberHalves::Both } else { MemberHalves::Proxy };
        Ok(FleetSpec {
            estimators: vec![EstimatorSpec {
                id: leader.id.clone(),
                params: leader.estimator_params(&cfg.filter),
            }],
            members: members.iter().map(|m| member_spec(cfg, m, halves(m))).collect::<Result<_, _>>()?,
            observer: Some(observer),
            devices,
            link: Some(LinkParams::from_config(&cfg.link)),
            clock_sync: Some(cfg.clock_sync.clone()),
            seed: cfg.scenario.seed,
        })
    }

    /// The process of member `id` on its own computer (`fleetloc member`): its agent, over zenoh,
    /// and its devices.
    pub fn member_process(cfg: &Config, id: &str) -> Result<Self, GraphError> {
        let m = cfg
            .members()
            .into_iter()
            .find(|m| m.id == id)
            .ok_or_else(|| GraphError::NoMember(id.to_owned()))?;
        Ok(FleetSpec {
            members: vec![member_spec(cfg, m, MemberHalves::Agent)?],
            devices: device_specs(m),
            link: Some(LinkParams::from_config(&cfg.link)),
            clock_sync: Some(cfg.clock_sync.clone()),
            seed: cfg.scenario.seed,
            ..FleetSpec::default()
        })
    }

    /// Recorded robots: an in-process estimator each, fed by the caller (their data is replayed in
    /// stamp order across robots, so it is pushed, not polled).
    pub fn recorded(robots: Vec<EstimatorSpec>) -> Self {
        FleetSpec { estimators: robots, ..FleetSpec::default() }
    }
}

/// A device per configured sensor of `r`.
fn device_specs(r: &RobotConfig) -> Vec<DeviceSpec> {
    DriverKind::ALL
        .into_iter()
        .filter_map(|kind| Some(DeviceSpec { robot: r.clone(), kind, rate_hz: kind.configured_rate_hz(r)? }))
        .collect()
}

/// Member `m`'s agent as planned (its heading prior from the plan, never the truth).
fn member_spec(cfg: &Config, m: &RobotConfig, halves: MemberHalves) -> Result<MemberSpec, GraphError> {
    let planned = cfg.frame()?.world_from_surveyed(&cfg.planned_start(m));
    Ok(MemberSpec {
        id: m.id.clone(),
        halves,
        params: m.estimator_params(&cfg.filter),
        sonar: m.sonar.as_ref().map(|s| sonar_array(m, s)),
        heading_prior: (planned.heading_rad, cfg.mission.member_heading_prior_deg.to_radians()),
        clock_offset_ns: secs_to_ns(m.sim.clock_offset_ms * 1e-3),
        clock_drift_ppm: m.sim.clock_drift_ppm,
    })
}

/// A member's sonar array. The readings of a ring on an ARCOS base come indexed by its platform's
/// sonars, so unless the scenario lists the mounts itself they are the platform's (an AmigoBot's
/// eight, a Pioneer's sixteen), not the paper's ring of ten.
fn sonar_array(m: &RobotConfig, s: &crate::config::SonarConfig) -> SonarArraySpec {
    let mut spec = s.spec(m.body_radius_m);
    let on_base = m.device("sonar").driver == crate::config::DeviceDriver::Arcos;
    let platform = m.arcos.as_ref().and_then(crate::drivers::arcos::sip::PlatformParams::from_config);
    if let (true, None, Some(p)) = (on_base, &s.sonars, platform) {
        spec.sonars =
            p.sonars.iter().map(|&(x, y, deg)| Pose2::new(x * 1e-3, y * 1e-3, deg.to_radians())).collect();
    }
    spec
}
