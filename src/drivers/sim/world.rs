//! The simulated world: differential-drive robots following the course in formation, their true
//! poses, and every sensor's samples with the errors that make dead reckoning drift (per-wheel
//! scale error, wheel-speed noise, gyro noise and a wandering bias), laser and sonar ray casts, PTZ
//! motion, camera frame requests, and each robot's own clock.
//!
//! The truth moves by the robots' own physics (`physics`: a true wheel base the estimators do not
//! know, slip in turns), and in a mission every robot follows the course on its *own estimate*
//! ([`Steering::Beliefs`]), as a real robot does: an estimate that is off puts the robot off its
//! course, and the leader then sees it where it really went.
//!
//! Deterministic from the scenario's seed: the physics runs in fixed steps, each sensor draws from
//! its own random stream, and samples are generated at fixed times whatever order drivers poll in.
//! Ground truth is exposed for evaluation and the dashboard, never to the estimators.
//!
//! (One file of ~800 lines on purpose: the world is stepped as a whole — physics, every sensor's
//! sampling times and random streams, clocks — and splitting it would spread one state machine
//! over files that all reach into the same struct. Its tests are in `tests.rs` beside it.)

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::Point2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

use super::imaging::{Exposure, Imaging};
use super::physics::{self, Chassis};
use super::render::{CameraEffects, FrameRequest, RenderScene};
use super::scene::{self, cast_ray, Arena, Cylinder, LASER_HEIGHT_M};
use crate::config::{Config, Role};
use crate::drivers::clock::local_time;
use crate::drivers::{GyroSample, LaserSample, OdometerSample, PanSample, SonarReading, SonarSample};
use crate::model::camera::{CameraIntrinsics, CameraPose, PanUnit};
use crate::model::course::Course;
use crate::model::laser::LaserSpec;
use crate::model::motion::{arc_step, ArcInput};
use crate::model::pose::{LandmarkFrame, Pose2};
use crate::model::sonar::SonarArraySpec;

/// Height of the sonar ring above the floor.
const SONAR_HEIGHT_M: f64 = 0.15;
/// Colour of robot bodies as the camera sees them.
const BODY_RGB: [u8; 3] = [70, 70, 70];
/// Trajectory-tracking gains (Kanayama et al.): along-track, cross-track, heading.
const K_X: f64 = 1.5;
const K_Y: f64 = 8.0;
const K_THETA: f64 = 3.0;
/// Wheel acceleration limit (m/s²).
const MAX_WHEEL_ACCEL: f64 = 1.0;
/// How far back a robot remembers its own odometry, to carry an estimate forward from its stamp.
const ONBOARD_MEMORY_NS: i64 = 30_000_000_000;

/// A robot's latest estimate of itself: its stamp (the robot's own clock, ns) and its pose in the
/// world frame, or `None` while it has none.
pub type Beliefs = Arc<dyn Fn(&str) -> Option<(i64, Pose2)> + Send + Sync>;

/// What the simulated robots steer on.
#[derive(Clone, Default)]
pub enum Steering {
    /// Their true poses: an ideal localizer, for tests of the world alone.
    #[default]
    Truth,
    /// Their own estimates (a mission's): each carried forward from its stamp by the robot's own
    /// odometry, and before a robot has one its planned start carried forward the same way.
    Beliefs(Beliefs),
}

impl std::fmt::Debug for Steering {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Truth => "Truth",
            Self::Beliefs(_) => "Beliefs",
        })
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("scenario has no leader")]
    NoLeader,
    #[error("landmark frame: {0}")]
    Frame(String),
}

/// A fixed-rate schedule of samples.
#[derive(Debug, Clone)]
struct Schedule {
    period_ns: i64,
    next_ns: i64,
}

impl Schedule {
    /// A schedule at `rate_hz`, rounded to whole physics steps so that samples fall on step times,
    /// starting at a random phase: real sensors are not synchronized with each other.
    fn new(rate_hz: f64, step_ns: i64, phase: &mut ChaCha8Rng) -> Self {
        let steps = ((1e9 / rate_hz) / step_ns as f64).round().max(1.0) as i64;
        let period_ns = steps * step_ns;
        let offset = rand::Rng::gen_range(phase, 0..steps) * step_ns;
        Self { period_ns, next_ns: period_ns + offset }
    }

    fn due(&mut self, t_ns: i64) -> bool {
        if t_ns >= self.next_ns {
            self.next_ns += self.period_ns;
            true
        } else {
            false
        }
    }
}

fn stream(seed: u64, robot: usize, sensor: u64) -> ChaCha8Rng {
    // Distinct, reproducible streams per (robot, sensor).
    ChaCha8Rng::seed_from_u64(
        seed ^ ((robot as u64 + 1) << 32) ^ (sensor.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
    )
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

#[derive(Debug)]
struct OdometerSim {
    schedule: Schedule,
    rng: ChaCha8Rng,
    sigma_mps: f64,
    scale_error: [f64; 2],
    distance_m: [f64; 2],
    since_ns: i64,
    queue: Vec<OdometerSample>,
}

#[derive(Debug)]
struct GyroSim {
    schedule: Schedule,
    rng: ChaCha8Rng,
    sigma_rad_s: f64,
    bias_rad_s: f64,
    bias_walk: f64,
    turn_rad: f64,
    since_ns: i64,
    queue: Vec<GyroSample>,
}

#[derive(Debug)]
struct LaserSim {
    schedule: Schedule,
    rng: ChaCha8Rng,
    spec: LaserSpec,
    mount: Pose2,
    queue: Vec<LaserSample>,
}

#[derive(Debug)]
struct SonarSim {
    schedule: Schedule,
    rng: ChaCha8Rng,
    spec: SonarArraySpec,
    queue: Vec<SonarSample>,
}

#[derive(Debug)]
struct PtzSim {
    schedule: Schedule,
    rng: ChaCha8Rng,
    sigma_rad: f64,
    unit: PanUnit,
    max_rate_rad_s: f64,
    pan_rad: f64,
    commanded_rad: f64,
    queue: Vec<PanSample>,
}

#[derive(Debug)]
struct CameraSim {
    schedule: Schedule,
    intrinsics: CameraIntrinsics,
    mount: Pose2,
    height_m: f64,
    noise_sigma: f64,
    /// The camera's defects and its rolling-shutter readout (seconds); `None`: the ideal camera.
    imaging: Option<Imaging>,
    readout_s: f64,
    /// The last frame's stamp and camera heading (world), for the image motion.
    last_view: Option<(i64, f64)>,
    frames: u64,
    seed: u64,
    queue: Vec<FrameRequest>,
}

/// One simulated robot: its true state, its controller's targets and its sensors.
#[derive(Debug)]
pub struct SimRobot {
    pub id: String,
    pub role: Role,
    body_radius_m: f64,
    body_height_m: f64,
    target: Option<([u8; 3], f64, f64)>,
    /// β·D_RL as configured: what the robot's own software turns wheel speeds into turn rates with.
    effective_base_m: f64,
    /// How its body really moves.
    chassis: Chassis,
    max_speed_mps: f64,
    ahead_m: f64,
    left_m: f64,
    truth: Pose2,
    /// Where it was planned to start (surveyed frame): what it knows of its start.
    planned: Pose2,
    /// Its own dead reckoning from its odometer and gyro as they read (from the identity at t = 0),
    /// and the recent history of it: what carries an estimate from its stamp to now.
    onboard: Pose2,
    onboard_log: VecDeque<(i64, Pose2)>,
    /// Not simulated: a real (ARCOS) robot whose pose is set from outside; the world only computes
    /// the velocity its course following commands.
    external: bool,
    /// Velocity (m/s, rad/s) the course following asks of an external robot.
    commanded: (f64, f64),
    /// Velocity (m/s, rad/s) an external robot last reported: it moves on with it between reports.
    reported: (f64, f64),
    wheels_mps: [f64; 2],
    clock_offset_ns: i64,
    clock_drift_ppm: f64,
    path_length_m: f64,
    truth_log: Vec<(i64, Pose2)>,
    odometer: OdometerSim,
    gyro: GyroSim,
    laser: Option<LaserSim>,
    sonar: Option<SonarSim>,
    ptz: Option<PtzSim>,
    camera: Option<CameraSim>,
}

impl SimRobot {
    /// Where the robot believes it is now (surveyed frame): its latest estimate carried forward
    /// from its stamp by its own odometry since, or before it has one its planned start carried
    /// forward by all of it.
    fn own_pose(&self, beliefs: &Beliefs, frame: &LandmarkFrame) -> Pose2 {
        let Some((stamp_ns, estimate)) = beliefs(&self.id) else {
            return self.planned.compose(&self.onboard);
        };
        let then = self.clock_to_sim_ns(stamp_ns);
        let i = self.onboard_log.partition_point(|(t, _)| *t <= then).max(1);
        let at_estimate = self.onboard_log.get(i - 1).map_or(self.onboard, |(_, p)| *p);
        frame.surveyed_from_world(&estimate).compose(&at_estimate.inverse().compose(&self.onboard))
    }

    /// Sim time of a stamp in this robot's clock (the inverse of its offset and drift).
    pub fn clock_to_sim_ns(&self, stamp_ns: i64) -> i64 {
        ((stamp_ns - self.clock_offset_ns) as f64 / (1.0 + self.clock_drift_ppm * 1e-6)).round() as i64
    }
}

/// The whole simulated world.
#[derive(Debug)]
pub struct SimWorld {
    t_ns: i64,
    step_ns: i64,
    course: Course,
    speed_mps: f64,
    progress_m: f64,
    frame: LandmarkFrame,
    arena: Arena,
    landmarks: Vec<Cylinder>,
    robots: Vec<SimRobot>,
    /// Until this time the robots stand still (the paper's initialization phase).
    hold_until_ns: i64,
    /// The formation holds (the course does not advance, every robot stands) while a robot the
    /// mission drives, or a member on its own computer, is stopped for safety: the group waits for
    /// it, and the leader keeps it in view.
    paused: bool,
    steering: Steering,
}

impl SimWorld {
    /// Builds the world of a (validated) scenario at t = 0, robots at rest at their start poses.
    pub fn new(config: &Config) -> Result<Self, SimError> {
        let seed = config.scenario.seed;
        let step_ns = crate::model::time::secs_to_ns(config.scenario.physics_step_s).max(1);
        let course = config.course.course();
        let frame = config.frame().map_err(|e| SimError::Frame(e.to_string()))?;
        config.leader().ok_or(SimError::NoLeader)?;
        let landmarks = config
            .landmarks
            .iter()
            .map(|l| Cylinder {
                centre: l.position(),
                radius_m: l.radius_m,
                z_bottom_m: 0.0,
                z_top_m: l.height_m,
                color_rgb: l.color_rgb,
                owner: None,
            })
            .collect();
        let robots = config
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut phase = stream(seed, i, 99);
                let (ahead_m, left_m) = r.formation_offset();
                let planned = config.planned_start(r);
                let mut placement = stream(seed, i, 98);
                let truth = planned.compose(&r.sim.start_offset(|| gauss(&mut placement)));
                SimRobot {
                    id: r.id.clone(),
                    role: r.role,
                    body_radius_m: r.body_radius_m,
                    body_height_m: r.body_height_m,
                    target: r.target.as_ref().map(|t| (t.color_rgb, t.column_radius_m, t.column_height_m)),
                    external: r.arcos.is_some(),
                    commanded: (0.0, 0.0),
                    reported: (0.0, 0.0),
                    effective_base_m: r.beta * r.wheel_base_m,
                    chassis: Chassis {
                        base_m: r.beta * r.wheel_base_m * (1.0 + r.sim.base_error),
                        lateral_slip_s: r.sim.lateral_slip_s,
                    },
                    max_speed_mps: r.max_speed_mps,
                    ahead_m,
                    left_m,
                    truth,
                    planned,
                    onboard: Pose2::new(0.0, 0.0, 0.0),
                    onboard_log: VecDeque::from([(0, Pose2::new(0.0, 0.0, 0.0))]),
                    wheels_mps: [0.0; 2],
                    clock_offset_ns: (r.sim.clock_offset_ms * 1e6).round() as i64,
                    clock_drift_ppm: r.sim.clock_drift_ppm,
                    path_length_m: 0.0,
                    truth_log: vec![(0, truth)],
                    odometer: OdometerSim {
                        schedule: Schedule::new(r.odometer.rate_hz, step_ns, &mut phase),
                        rng: stream(seed, i, 1),
                        sigma_mps: r.odometer.wheel_speed_sigma_mps,
                        scale_error: r.sim.wheel_scale_error,
                        distance_m: [0.0; 2],
                        since_ns: 0,
                        queue: Vec::new(),
                    },
                    gyro: GyroSim {
                        schedule: Schedule::new(r.gyro.rate_hz, step_ns, &mut phase),
                        rng: stream(seed, i, 2),
                        sigma_rad_s: r.gyro.sigma_rad_s,
                        bias_rad_s: r.sim.gyro_initial_bias_rad_s,
                        bias_walk: r.sim.gyro_bias_walk,
                        turn_rad: 0.0,
                        since_ns: 0,
                        queue: Vec::new(),
                    },
                    laser: r.laser.as_ref().map(|l| LaserSim {
                        schedule: Schedule::new(l.rate_hz, step_ns, &mut phase),
                        rng: stream(seed, i, 3),
                        spec: l.spec(),
                        mount: l.mount.pose(),
                        queue: Vec::new(),
                    }),
                    sonar: r.sonar.as_ref().map(|s| SonarSim {
                        schedule: Schedule::new(s.rate_hz, step_ns, &mut phase),
                        rng: stream(seed, i, 4),
                        spec: s.spec(r.body_radius_m),
                        queue: Vec::new(),
                    }),
                    ptz: r.ptz.as_ref().map(|p| PtzSim {
                        schedule: Schedule::new(p.rate_hz, step_ns, &mut phase),
                        rng: stream(seed, i, 5),
                        sigma_rad: p.pan_sigma_deg.to_radians(),
                        unit: p.pan_unit(),
                        max_rate_rad_s: p.max_pan_rate_deg_s.to_radians(),
                        pan_rad: 0.0,
                        commanded_rad: 0.0,
                        queue: Vec::new(),
                    }),
                    camera: r.camera.as_ref().map(|c| CameraSim {
                        schedule: Schedule::new(c.rate_hz, step_ns, &mut phase),
                        intrinsics: c.intrinsics,
                        mount: c.mount.pose(),
                        height_m: c.height_m,
                        noise_sigma: r.sim.image_noise_sigma,
                        imaging: r.sim.imaging.clone(),
                        readout_s: c.readout_ms * 1e-3,
                        last_view: None,
                        frames: 0,
                        seed: seed ^ ((i as u64 + 1) << 40),
                        queue: Vec::new(),
                    }),
                }
            })
            .collect();
        Ok(Self {
            t_ns: 0,
            step_ns,
            course,
            speed_mps: config.course.speed_mps,
            progress_m: 0.0,
            frame,
            arena: Arena {
                min: Point2::new(config.world.min_x_m, config.world.min_y_m),
                max: Point2::new(config.world.max_x_m, config.world.max_y_m),
            },
            landmarks,
            robots,
            hold_until_ns: 0,
            paused: false,
            steering: Steering::Truth,
        })
    }

    /// What the simulated robots steer on from now on.
    pub fn steer_on(&mut self, steering: Steering) {
        self.steering = steering;
    }

    /// Keeps every robot still until `t_ns` (sim time); the course starts then.
    pub fn hold_until(&mut self, t_ns: i64) {
        self.hold_until_ns = t_ns;
    }

    /// Holds the formation (`true`) or lets it go on.
    pub fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    /// Whether the formation is held for a robot stopped for safety.
    pub fn paused(&self) -> bool {
        self.paused
    }

    pub fn now_ns(&self) -> i64 {
        self.t_ns
    }

    pub fn step_ns(&self) -> i64 {
        self.step_ns
    }

    pub fn robots(&self) -> &[SimRobot] {
        &self.robots
    }

    pub fn robot_index(&self, id: &str) -> Option<usize> {
        self.robots.iter().position(|r| r.id == id)
    }

    /// Runs the physics up to `t_ns` (sim time, the leader's clock) in whole steps.
    pub fn advance_to(&mut self, t_ns: i64) {
        while self.t_ns + self.step_ns <= t_ns {
            self.step();
        }
    }

    fn step(&mut self) {
        let dt = self.step_ns as f64 * 1e-9;
        let holding = self.t_ns < self.hold_until_ns || self.paused;
        let s0 = self.progress_m;
        if !holding {
            self.progress_m += self.speed_mps * dt;
        }
        self.t_ns += self.step_ns;
        for r in &mut self.robots {
            if r.external {
                r.commanded = if holding {
                    (0.0, 0.0)
                } else {
                    // What a robot is told to do stays within what it can: its wheels' top speed.
                    let (v, w) = control(r, &r.truth, &self.course, s0, self.progress_m, dt);
                    let [vl, vr] = wheels_within(r, v, w);
                    (0.5 * (vl + vr), (vr - vl) / r.effective_base_m)
                };
                let (v, w) = r.reported;
                let input = ArcInput { distance_m: v * dt, turn_rad: w * dt };
                r.truth = Pose2::from_vector(&arc_step(&r.truth.to_vector(), &input));
                r.path_length_m += input.distance_m.abs();
            } else if !holding {
                let pose = match &self.steering {
                    Steering::Truth => r.truth,
                    Steering::Beliefs(beliefs) => r.own_pose(beliefs, &self.frame),
                };
                drive(r, &pose, &self.course, s0, self.progress_m, dt, self.t_ns);
            }
            turn_pan(r, dt);
            r.truth_log.push((self.t_ns, r.truth));
        }
        self.sample_sensors();
    }

    fn cylinders(&self) -> Vec<Cylinder> {
        let mut out = self.landmarks.clone();
        for (i, r) in self.robots.iter().enumerate() {
            out.push(Cylinder {
                centre: r.truth.position(),
                radius_m: r.body_radius_m,
                z_bottom_m: 0.0,
                z_top_m: r.body_height_m,
                color_rgb: BODY_RGB,
                owner: Some(i),
            });
            if let Some((color_rgb, radius_m, height_m)) = r.target {
                out.push(Cylinder {
                    centre: r.truth.position(),
                    radius_m,
                    z_bottom_m: r.body_height_m,
                    z_top_m: r.body_height_m + height_m,
                    color_rgb,
                    owner: Some(i),
                });
            }
        }
        out
    }

    fn sample_sensors(&mut self) {
        let t = self.t_ns;
        let needs_scene = self.robots.iter().any(|r| {
            r.laser.as_ref().is_some_and(|l| t >= l.schedule.next_ns)
                || r.sonar.as_ref().is_some_and(|s| t >= s.schedule.next_ns)
                || r.camera.as_ref().is_some_and(|c| t >= c.schedule.next_ns)
        });
        let cylinders = if needs_scene { self.cylinders() } else { Vec::new() };
        let arena = self.arena;
        for (i, r) in self.robots.iter_mut().enumerate() {
            let stamp = local_time(t, r.clock_offset_ns, r.clock_drift_ppm);
            let odo = &mut r.odometer;
            if odo.schedule.due(t) {
                let span = (t - odo.since_ns) as f64 * 1e-9;
                let speed = |k: usize, rng: &mut ChaCha8Rng| {
                    odo.distance_m[k] / span * (1.0 + odo.scale_error[k]) + odo.sigma_mps * gauss(rng)
                };
                let left_mps = speed(0, &mut odo.rng);
                let right_mps = speed(1, &mut odo.rng);
                odo.queue.push(OdometerSample { stamp_ns: stamp, left_mps, right_mps });
                odo.distance_m = [0.0; 2];
                odo.since_ns = t;
            }
            let gyro = &mut r.gyro;
            if gyro.schedule.due(t) {
                let span = (t - gyro.since_ns) as f64 * 1e-9;
                let rate = gyro.turn_rad / span + gyro.bias_rad_s + gyro.sigma_rad_s * gauss(&mut gyro.rng);
                gyro.queue.push(GyroSample { stamp_ns: stamp, yaw_rate_rad_s: rate });
                gyro.bias_rad_s += gyro.bias_walk * span.sqrt() * gauss(&mut gyro.rng);
                gyro.turn_rad = 0.0;
                gyro.since_ns = t;
            }
            if let Some(ptz) = &mut r.ptz {
                if ptz.schedule.due(t) {
                    let pan_rad = ptz.pan_rad + ptz.sigma_rad * gauss(&mut ptz.rng);
                    ptz.queue.push(PanSample { stamp_ns: stamp, pan_rad });
                }
            }
            if let Some(laser) = &mut r.laser {
                if laser.schedule.due(t) {
                    let origin = r.truth.compose(&laser.mount);
                    let noise = Normal::new(0.0, laser.spec.range_sigma_m.max(0.0)).ok();
                    let rng = &mut laser.rng;
                    let scan = scene::scan(
                        &laser.spec,
                        &origin,
                        LASER_HEIGHT_M,
                        &cylinders,
                        &arena,
                        Some(i),
                        || noise.map_or(0.0, |n| n.sample(rng)),
                    );
                    laser.queue.push(LaserSample { stamp_ns: stamp, scan });
                }
            }
            if let Some(sonar) = &mut r.sonar {
                if sonar.schedule.due(t) {
                    let spec = &sonar.spec;
                    let readings = spec
                        .sonars
                        .iter()
                        .map(|mount| {
                            let origin = r.truth.compose(mount);
                            // The cone: the nearest echo over five rays across it.
                            let h = spec.cone_half_angle_rad;
                            let nearest = [-h, -0.5 * h, 0.0, 0.5 * h, h]
                                .iter()
                                .filter_map(|off| {
                                    cast_ray(
                                        &origin.position(),
                                        origin.heading_rad + off,
                                        SONAR_HEIGHT_M,
                                        &cylinders,
                                        &arena,
                                        Some(i),
                                        spec.max_range_m,
                                    )
                                })
                                .reduce(f64::min)?;
                            let d = nearest + spec.range_sigma_m(nearest) * gauss(&mut sonar.rng);
                            spec.is_valid_range(d).then_some(d)
                        })
                        .map(SonarReading::fired)
                        .collect();
                    sonar.queue.push(SonarSample { stamp_ns: stamp, readings });
                }
            }
            if let Some(cam) = &mut r.camera {
                if cam.schedule.due(t) {
                    let pan = r.ptz.as_ref().map_or(0.0, |p| p.pan_rad);
                    let world_from_camera = r.truth.compose(&cam.mount).compose(&Pose2::new(0.0, 0.0, pan));
                    cam.frames += 1;
                    // The camera's turn rate since the last frame moves the image sideways: the
                    // scene slides right (+u) as the camera turns left.
                    let heading = world_from_camera.heading_rad;
                    let turn_rad_s = cam.last_view.map_or(0.0, |(t0, h0)| {
                        crate::model::angle::wrap_angle(heading - h0) / ((stamp - t0).max(1) as f64 * 1e-9)
                    });
                    cam.last_view = Some((stamp, heading));
                    let effects = (cam.imaging.is_some() || cam.readout_s > 0.0).then(|| CameraEffects {
                        imaging: cam.imaging.clone().unwrap_or_default(),
                        exposure: Exposure { turn_rad_s, readout_s: cam.readout_s, index: cam.frames },
                    });
                    cam.queue.push(FrameRequest {
                        stamp_ns: stamp,
                        scene: RenderScene {
                            intrinsics: cam.intrinsics,
                            camera: CameraPose { world_from_camera, height_m: cam.height_m },
                            cylinders: cylinders.iter().filter(|c| c.owner != Some(i)).copied().collect(),
                            noise_sigma: cam.noise_sigma,
                            seed: cam.seed.wrapping_add(cam.frames),
                            effects,
                        },
                    });
                }
            }
        }
    }

    /// Sets an external robot's pose (world frame) and velocity (m/s, rad/s), as its own odometry
    /// reports them; until the next report it moves on at that velocity.
    pub fn set_external_state(&mut self, robot: usize, pose_in_world: &Pose2, velocity: (f64, f64)) {
        let surveyed = self.frame.surveyed_from_world(pose_in_world);
        if let Some(r) = self.robots.get_mut(robot).filter(|r| r.external) {
            r.truth = surveyed;
            r.reported = velocity;
        }
    }

    /// The velocity (m/s, rad/s) the course following asks of an external robot now.
    pub fn commanded_velocity(&self, robot: usize) -> Option<(f64, f64)> {
        self.robots.get(robot).filter(|r| r.external).map(|r| r.commanded)
    }

    /// Truth in the world (landmark) frame, now.
    pub fn truth(&self, robot: usize) -> Option<Pose2> {
        self.robots.get(robot).map(|r| self.frame.world_from_surveyed(&r.truth))
    }

    /// Truth in the world frame at sim time `t_ns`, interpolated between physics steps.
    pub fn truth_at(&self, robot: usize, t_ns: i64) -> Option<Pose2> {
        let log = &self.robots.get(robot)?.truth_log;
        let i = log.partition_point(|(t, _)| *t <= t_ns);
        if i == 0 || (i == log.len() && t_ns > log[log.len() - 1].0) {
            return None;
        }
        let (t0, p0) = log[i - 1];
        let p = match log.get(i) {
            Some(&(t1, p1)) if t1 > t0 => {
                let f = (t_ns - t0) as f64 / (t1 - t0) as f64;
                let dh = crate::model::angle::wrap_angle(p1.heading_rad - p0.heading_rad);
                Pose2::new(
                    p0.x_m + f * (p1.x_m - p0.x_m),
                    p0.y_m + f * (p1.y_m - p0.y_m),
                    p0.heading_rad + f * dh,
                )
            }
            _ => p0,
        };
        Some(self.frame.world_from_surveyed(&p))
    }

    /// Distance the robot has really driven.
    pub fn path_length_m(&self, robot: usize) -> f64 {
        self.robots.get(robot).map_or(0.0, |r| r.path_length_m)
    }

    /// The robot's own clock at sim time `t_ns`.
    pub fn robot_clock_ns(&self, robot: usize, t_ns: i64) -> i64 {
        self.robots.get(robot).map_or(t_ns, |r| local_time(t_ns, r.clock_offset_ns, r.clock_drift_ppm))
    }

    /// The world frame of the scenario.
    pub fn frame(&self) -> &LandmarkFrame {
        &self.frame
    }

    pub fn course(&self) -> &Course {
        &self.course
    }

    pub fn take_odometer(&mut self, robot: usize) -> Vec<OdometerSample> {
        self.robots.get_mut(robot).map(|r| std::mem::take(&mut r.odometer.queue)).unwrap_or_default()
    }

    pub fn take_gyro(&mut self, robot: usize) -> Vec<GyroSample> {
        self.robots.get_mut(robot).map(|r| std::mem::take(&mut r.gyro.queue)).unwrap_or_default()
    }

    pub fn take_laser(&mut self, robot: usize) -> Vec<LaserSample> {
        self.robots
            .get_mut(robot)
            .and_then(|r| r.laser.as_mut())
            .map(|l| std::mem::take(&mut l.queue))
            .unwrap_or_default()
    }

    pub fn take_sonar(&mut self, robot: usize) -> Vec<SonarSample> {
        self.robots
            .get_mut(robot)
            .and_then(|r| r.sonar.as_mut())
            .map(|s| std::mem::take(&mut s.queue))
            .unwrap_or_default()
    }

    pub fn take_pan(&mut self, robot: usize) -> Vec<PanSample> {
        self.robots
            .get_mut(robot)
            .and_then(|r| r.ptz.as_mut())
            .map(|p| std::mem::take(&mut p.queue))
            .unwrap_or_default()
    }

    /// Frames to render (rendering is left to the caller, off any lock).
    pub fn take_frames(&mut self, robot: usize) -> Vec<FrameRequest> {
        self.robots
            .get_mut(robot)
            .and_then(|r| r.camera.as_mut())
            .map(|c| std::mem::take(&mut c.queue))
            .unwrap_or_default()
    }

    /// Commands the robot's pan unit (clamped to its limits; it turns at its maximum rate).
    pub fn command_pan(&mut self, robot: usize, pan_rad: f64) {
        if let Some(p) = self.robots.get_mut(robot).and_then(|r| r.ptz.as_mut()) {
            if pan_rad.is_finite() {
                p.commanded_rad = p.unit.clamp(pan_rad);
            }
        }
    }

    /// The camera's current mounting (pose in the robot frame including the pan), for tests.
    pub fn camera_pose(&self, robot: usize) -> Option<CameraPose> {
        let r = self.robots.get(robot)?;
        let cam = r.camera.as_ref()?;
        let pan = r.ptz.as_ref().map_or(0.0, |p| p.pan_rad);
        Some(CameraPose {
            world_from_camera: r.truth.compose(&cam.mount).compose(&Pose2::new(0.0, 0.0, pan)),
            height_m: cam.height_m,
        })
    }
}

/// The course following of one robot: the velocity (m/s, rad/s) that tracks its formation point,
/// moving from arc length `s0` to `s1` during `dt`.
fn control(r: &SimRobot, pose: &Pose2, course: &Course, s0: f64, s1: f64, dt: f64) -> (f64, f64) {
    let target = course.offset_pose(s0, r.ahead_m, r.left_m);
    let next = course.offset_pose(s1, r.ahead_m, r.left_m);
    let v_ref = (next.x_m - target.x_m).hypot(next.y_m - target.y_m) / dt;
    let w_ref = crate::model::angle::wrap_angle(next.heading_rad - target.heading_rad) / dt;
    // Tracking error in the robot frame.
    let e = pose.inverse().compose(&target);
    let v = v_ref * e.heading_rad.cos() + K_X * e.x_m;
    let w = w_ref + v_ref * (K_Y * e.y_m + K_THETA * e.heading_rad.sin());
    (v, w)
}

/// The wheel speeds for `(v, w)`, scaled down together (the arc kept) to the robot's top speed.
fn wheels_within(r: &SimRobot, v: f64, w: f64) -> [f64; 2] {
    let half = 0.5 * r.effective_base_m;
    let mut wheels = [v - w * half, v + w * half];
    let peak = wheels[0].abs().max(wheels[1].abs());
    if peak > r.max_speed_mps {
        wheels.iter_mut().for_each(|x| *x *= r.max_speed_mps / peak);
    }
    wheels
}

/// One physics step of one robot (ending at `t_ns`): track its formation point on the course
/// from where it believes it is (`pose`), then move as its body does.
fn drive(r: &mut SimRobot, pose: &Pose2, course: &Course, s0: f64, s1: f64, dt: f64, t_ns: i64) {
    let (v, w) = control(r, pose, course, s0, s1, dt);
    let wheels = wheels_within(r, v, w);
    for (k, w) in wheels.iter().enumerate() {
        let dv = (w - r.wheels_mps[k]).clamp(-MAX_WHEEL_ACCEL * dt, MAX_WHEEL_ACCEL * dt);
        r.wheels_mps[k] += dv;
    }
    let [vl, vr] = r.wheels_mps;
    let body = r.chassis.velocity(r.wheels_mps);
    r.truth = physics::integrate(&r.truth, &body, dt);
    r.path_length_m += body.forward_mps.hypot(body.sideways_mps) * dt;
    r.odometer.distance_m[0] += vl * dt;
    r.odometer.distance_m[1] += vr * dt;
    r.gyro.turn_rad += body.yaw_rate_rad_s * dt;
    // Its own dead reckoning: the distance from the wheels as its odometer reads them, the turn
    // from its gyro (with the gyro's bias), as its own filter mostly takes them.
    let [sl, sr] = r.odometer.scale_error;
    let distance_m = 0.5 * (vl * (1.0 + sl) + vr * (1.0 + sr)) * dt;
    let input = ArcInput { distance_m, turn_rad: (body.yaw_rate_rad_s + r.gyro.bias_rad_s) * dt };
    r.onboard = Pose2::from_vector(&arc_step(&r.onboard.to_vector(), &input));
    r.onboard_log.push_back((t_ns, r.onboard));
    while r.onboard_log.front().is_some_and(|(t, _)| *t < t_ns - ONBOARD_MEMORY_NS) {
        r.onboard_log.pop_front();
    }
}

/// The pan unit turns toward its command at its maximum rate (also while the robot stands still).
fn turn_pan(r: &mut SimRobot, dt: f64) {
    if let Some(p) = &mut r.ptz {
        let max_step = p.max_rate_rad_s * dt;
        p.pan_rad += (p.commanded_rad - p.pan_rad).clamp(-max_step, max_step);
    }
}
