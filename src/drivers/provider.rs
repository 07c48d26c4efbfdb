//! Driver providers: where each device of each robot gets its driver from. The fleet graph asks a
//! provider for every device a robot has and runs what it gets under the supervisor; which
//! provider serves which device is decided in one place, [`Providers::for_scenario`] (tests and
//! tools put their own in with [`Providers::set`]).

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::arcos::client::{ArcosConfig, ArcosRobot};
use super::arcos::sip::{PlatformParams, SIP_RATE_HZ};
use super::clock::{Clock, OffsetClock};
use super::sim::drivers::SimHandle;
use super::{CameraFrame, DriverError, GyroSample, LaserSample, OdometerSample, Ptz, SonarSample, Source};
use crate::config::{Config, RobotConfig};
use crate::model::time::secs_to_ns;

/// Builds a fresh driver each time its sensor actor is (re)started.
pub type DriverFactory<T> = Arc<dyn Fn() -> Result<Box<dyn Source<T>>, DriverError> + Send + Sync>;

/// Builds a fresh pan unit driver (it takes commands as well as giving samples).
pub type PtzFactory = Arc<dyn Fn() -> Result<Box<dyn Ptz>, DriverError> + Send + Sync>;

/// The kinds of device a robot has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriverKind {
    Odometer,
    Gyro,
    Laser,
    Camera,
    Ptz,
    Sonar,
}

impl DriverKind {
    pub const ALL: [DriverKind; 6] = [
        DriverKind::Odometer,
        DriverKind::Gyro,
        DriverKind::Laser,
        DriverKind::Camera,
        DriverKind::Ptz,
        DriverKind::Sonar,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            DriverKind::Odometer => "odometer",
            DriverKind::Gyro => "gyro",
            DriverKind::Laser => "laser",
            DriverKind::Camera => "camera",
            DriverKind::Ptz => "ptz",
            DriverKind::Sonar => "sonar",
        }
    }

    /// Whether polling may block for long (the camera renders or decodes frames): such drivers
    /// are polled on the blocking pool.
    pub fn blocks(self) -> bool {
        self == DriverKind::Camera
    }

    /// The devices `robot` has in its configuration (those with a configured rate).
    pub fn of(robot: &RobotConfig) -> Vec<DriverKind> {
        DriverKind::ALL.into_iter().filter(|k| k.configured_rate_hz(robot).is_some()).collect()
    }

    /// The configured sample rate of this device of `robot` (`None` if it has no such device).
    pub fn configured_rate_hz(self, robot: &RobotConfig) -> Option<f64> {
        match self {
            DriverKind::Odometer => Some(robot.odometer.rate_hz),
            DriverKind::Gyro => Some(robot.gyro.rate_hz),
            DriverKind::Laser => robot.laser.as_ref().map(|l| l.rate_hz),
            DriverKind::Camera => robot.camera.as_ref().map(|c| c.rate_hz),
            DriverKind::Ptz => robot.ptz.as_ref().map(|p| p.rate_hz),
            DriverKind::Sonar => robot.sonar.as_ref().map(|s| s.rate_hz),
        }
    }
}

impl std::fmt::Display for DriverKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for DriverKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        DriverKind::ALL.into_iter().find(|k| k.as_str() == s).ok_or_else(|| {
            let names: Vec<&str> = DriverKind::ALL.iter().map(|k| k.as_str()).collect();
            format!("no driver kind {s:?} (the kinds are {})", names.join(", "))
        })
    }
}

/// A device's driver factory, typed by what the device produces.
#[derive(Clone)]
pub enum AnyFactory {
    Odometer(DriverFactory<OdometerSample>),
    Gyro(DriverFactory<GyroSample>),
    Laser(DriverFactory<LaserSample>),
    Camera(DriverFactory<CameraFrame>),
    Ptz(PtzFactory),
    Sonar(DriverFactory<SonarSample>),
}

impl AnyFactory {
    pub fn kind(&self) -> DriverKind {
        match self {
            AnyFactory::Odometer(_) => DriverKind::Odometer,
            AnyFactory::Gyro(_) => DriverKind::Gyro,
            AnyFactory::Laser(_) => DriverKind::Laser,
            AnyFactory::Camera(_) => DriverKind::Camera,
            AnyFactory::Ptz(_) => DriverKind::Ptz,
            AnyFactory::Sonar(_) => DriverKind::Sonar,
        }
    }
}

/// What a provider gives for one device: its driver, and its sample rate where the device sets
/// it (an ARCOS robot reports at its SIP rate whatever the scenario says).
#[derive(Clone)]
pub struct Provided {
    pub factory: AnyFactory,
    pub rate_hz: Option<f64>,
}

/// A source of drivers for the devices of robots.
pub trait DriverProvider: Send + Sync {
    /// The driver for device `kind` of `robot`, or `None` when this provider has none for it (the
    /// robot then runs without that device).
    fn provide(&self, robot: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError>;
}

/// Every device from the simulated world.
#[derive(Debug, Clone)]
pub struct SimProvider(pub SimHandle);

impl DriverProvider for SimProvider {
    fn provide(&self, robot: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        fn of<T, D: Source<T> + 'static>(
            sim: &SimHandle,
            id: &str,
            make: fn(&SimHandle, &str) -> Result<D, DriverError>,
        ) -> DriverFactory<T> {
            let (s, id) = (sim.clone(), id.to_owned());
            Arc::new(move || Ok(Box::new(make(&s, &id)?) as Box<dyn Source<T>>))
        }
        let (s, id) = (&self.0, robot.id.as_str());
        let factory = match kind {
            DriverKind::Odometer => AnyFactory::Odometer(of(s, id, SimHandle::odometer)),
            DriverKind::Gyro => AnyFactory::Gyro(of(s, id, SimHandle::gyro)),
            DriverKind::Laser => AnyFactory::Laser(of(s, id, SimHandle::laser)),
            DriverKind::Camera => AnyFactory::Camera(of(s, id, SimHandle::camera)),
            DriverKind::Ptz => {
                let (s, id) = (s.clone(), id.to_owned());
                AnyFactory::Ptz(Arc::new(move || Ok(Box::new(s.ptz(&id)?) as Box<dyn Ptz>)))
            }
            DriverKind::Sonar => AnyFactory::Sonar(of(s, id, SimHandle::sonar)),
        };
        Ok(Some(Provided { factory, rate_hz: None }))
    }
}

/// A robot's base over ARCOS: its odometer and sonar ring, and a simulator's in-band laser when it
/// is configured (it has no gyro: the AmigoBot has none).
#[derive(Clone)]
pub struct ArcosProvider(pub Arc<ArcosRobot>);

impl DriverProvider for ArcosProvider {
    fn provide(&self, _: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        let r = self.0.clone();
        let factory = match kind {
            DriverKind::Odometer => {
                AnyFactory::Odometer(Arc::new(move || Ok(Box::new(r.odometer()) as Box<dyn Source<_>>)))
            }
            DriverKind::Sonar => {
                AnyFactory::Sonar(Arc::new(move || Ok(Box::new(r.sonar()) as Box<dyn Source<_>>)))
            }
            DriverKind::Laser if r.config().laser.is_some() => AnyFactory::Laser(Arc::new(move || {
                let laser =
                    r.laser().ok_or_else(|| DriverError::Fault("the robot has no in-band laser".into()))?;
                Ok(Box::new(laser) as Box<dyn Source<_>>)
            })),
            _ => return Ok(None),
        };
        Ok(Some(Provided { factory, rate_hz: Some(SIP_RATE_HZ) }))
    }
}

/// A camera through OpenCV, opened afresh at every (re)start.
#[derive(Debug, Clone)]
pub struct VideoProvider {
    pub source: super::video::VideoSource,
    pub clock: Arc<dyn Clock>,
    pub latency_ns: i64,
}

impl DriverProvider for VideoProvider {
    fn provide(&self, robot: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        if kind != DriverKind::Camera {
            return Ok(None);
        }
        let (source, clock, latency_ns) = (self.source.clone(), self.clock.clone(), self.latency_ns);
        let rate_hz = robot.camera.as_ref().map_or(10.0, |c| c.rate_hz);
        let factory: DriverFactory<CameraFrame> = Arc::new(move || {
            let camera = super::video::VideoCamera::open(source.clone(), clock.clone(), latency_ns, rate_hz)?;
            Ok(Box::new(camera) as Box<dyn Source<CameraFrame>>)
        });
        Ok(Some(Provided { factory: AnyFactory::Camera(factory), rate_hz: None }))
    }
}

/// A Hokuyo laser over SCIP 2.0; each (re)start opens a new connection (and syncs its clock).
#[derive(Debug, Clone)]
pub struct ScipProvider {
    pub config: super::scip::ScipConfig,
    pub clock: Arc<dyn Clock>,
}

impl DriverProvider for ScipProvider {
    fn provide(&self, _: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        if kind != DriverKind::Laser {
            return Ok(None);
        }
        let (config, clock) = (self.config.clone(), self.clock.clone());
        let factory: DriverFactory<LaserSample> = Arc::new(move || {
            let laser = super::scip::ScipLaser::connect(config.clone(), clock.clone())?;
            Ok(Box::new(laser) as Box<dyn Source<LaserSample>>)
        });
        Ok(Some(Provided { factory: AnyFactory::Laser(factory), rate_hz: None }))
    }
}

/// A Sony VISCA pan-tilt; each (re)start opens the line again (AddressSet, IF_Clear or RESET).
#[derive(Debug, Clone)]
pub struct ViscaProvider {
    pub config: super::visca::ViscaConfig,
    pub clock: Arc<dyn Clock>,
}

impl DriverProvider for ViscaProvider {
    fn provide(&self, _: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        if kind != DriverKind::Ptz {
            return Ok(None);
        }
        let (config, clock) = (self.config.clone(), self.clock.clone());
        let factory: PtzFactory = Arc::new(move || {
            let ptz = super::visca::ViscaPtz::spawn(config.clone(), clock.clone())?;
            Ok(Box::new(ptz) as Box<dyn Ptz>)
        });
        Ok(Some(Provided { factory: AnyFactory::Ptz(factory), rate_hz: None }))
    }
}

/// Why a scenario's devices could not be provided.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProviderError {
    #[error("robot {robot}: unknown ARCOS platform {platform:?}")]
    UnknownPlatform { robot: String, platform: crate::config::ArcosPlatform },
    #[error("robot {robot}: its {device} {why}")]
    Device { robot: String, device: DriverKind, why: String },
}

/// Which provider serves each device of each robot.
#[derive(Clone, Default)]
pub struct Providers {
    by_device: BTreeMap<(String, DriverKind), Arc<dyn DriverProvider>>,
    /// The robots on ARCOS, for the mission's pilot.
    pub arcos: BTreeMap<String, Arc<ArcosRobot>>,
}

impl Providers {
    /// The scenario's choice, device by device ([`RobotConfig::device`]): the simulated world, the
    /// robot's ARCOS base, or a device of its own; a device that is `none` is left off.
    pub fn for_scenario(config: &Config, sim: &SimHandle) -> Result<Self, ProviderError> {
        use crate::config::DeviceDriver as D;
        let mut p = Providers::default();
        let simulated: Arc<dyn DriverProvider> = Arc::new(SimProvider(sim.clone()));
        for r in &config.robots {
            // The robot's own clock, which its real devices stamp in.
            let clock: Arc<dyn Clock> = Arc::new(OffsetClock::new(
                sim.clock().clone(),
                secs_to_ns(r.sim.clock_offset_ms * 1e-3),
                r.sim.clock_drift_ppm,
            ));
            let base: Option<Arc<dyn DriverProvider>> = match &r.arcos {
                None => None,
                Some(arcos) => {
                    let params =
                        PlatformParams::from_config(arcos).ok_or_else(|| ProviderError::UnknownPlatform {
                            robot: r.id.clone(),
                            platform: arcos.platform.clone(),
                        })?;
                    let mut c = ArcosConfig::new(arcos.address.clone(), params);
                    c.latency_ns = secs_to_ns(arcos.latency_ms * 1e-3);
                    c.effective_base_m = r.beta * r.wheel_base_m;
                    c.sim_stat = arcos.simstat;
                    if let (D::Arcos, Some(l)) = (r.device("laser").driver, &r.laser) {
                        c.laser = Some(super::arcos::sim_link::InBandLaser {
                            fov_deg: l.fov_deg,
                            step_deg: l.step_deg,
                            max_range_m: l.max_range_m,
                        });
                    }
                    let robot = ArcosRobot::new(c, clock.clone());
                    p.arcos.insert(r.id.clone(), robot.clone());
                    Some(Arc::new(ArcosProvider(robot)))
                }
            };
            for kind in DriverKind::of(r) {
                let device = r.device(kind.as_str());
                let failed = |why: String| ProviderError::Device { robot: r.id.clone(), device: kind, why };
                let latency_ns = secs_to_ns(device.latency_ms.unwrap_or(0.0) * 1e-3);
                let provider: Arc<dyn DriverProvider> = match device.driver {
                    D::None => continue,
                    D::Sim => simulated.clone(),
                    D::Arcos => base
                        .clone()
                        .ok_or_else(|| failed("comes from an ARCOS base the robot does not have".into()))?,
                    D::Video => {
                        let address = device.address.as_deref().unwrap_or_default();
                        let source = address.parse().map_err(|e: String| failed(e))?;
                        Arc::new(VideoProvider { source, clock: clock.clone(), latency_ns })
                    }
                    D::Scip => {
                        let spec = r
                            .laser
                            .as_ref()
                            .map(|l| l.spec())
                            .ok_or_else(|| failed("has no [robots.laser] section".into()))?;
                        let mut c =
                            super::scip::ScipConfig::new(device.address.clone().unwrap_or_default(), spec);
                        c.stamp = match device.stamp.unwrap_or(crate::config::ScanStamping::Sensor) {
                            crate::config::ScanStamping::Sensor => super::scip::ScanStamp::Sensor,
                            crate::config::ScanStamping::Arrival => super::scip::ScanStamp::Arrival,
                        };
                        if device.latency_ms.is_some() {
                            c.latency_ns = latency_ns;
                        }
                        Arc::new(ScipProvider { config: c, clock: clock.clone() })
                    }
                    D::Visca => {
                        let ptz =
                            r.ptz.as_ref().ok_or_else(|| failed("has no [robots.ptz] section".into()))?;
                        let name = device.model.as_deref().unwrap_or("evi-d70");
                        let model = super::visca::ViscaModel::named(name).ok_or_else(|| {
                            failed(format!("model {name:?} is not a VISCA model the driver knows"))
                        })?;
                        let mut c = super::visca::ViscaConfig::from_ptz(
                            device.address.clone().unwrap_or_default(),
                            model,
                            ptz,
                        );
                        c.latency_ns = latency_ns;
                        Arc::new(ViscaProvider { config: c, clock: clock.clone() })
                    }
                };
                p.set(&r.id, kind, provider);
            }
        }
        Ok(p)
    }

    /// Has `provider` serve device `kind` of `robot`.
    pub fn set(&mut self, robot: &str, kind: DriverKind, provider: Arc<dyn DriverProvider>) {
        self.by_device.insert((robot.to_owned(), kind), provider);
    }

    /// The driver of device `kind` of `robot`, if any provider serves it.
    pub fn provide(&self, robot: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        match self.by_device.get(&(robot.id.clone(), kind)) {
            None => Ok(None),
            Some(p) => p.provide(robot, kind),
        }
    }
}
