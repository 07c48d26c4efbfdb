//! Recorded data through the actors: the fleet graph ([`super::graph`]) spawns one robot actor per
//! recorded robot, and this replay is their driver — it feeds the recorded odometry and camera
//! readings in stamp order across robots (pushed, not polled: a reading of one robot by another
//! needs both robots' state at its stamp), on a clock that runs as fast as the machine allows
//! (data time, set by the replay). Readings of landmarks become range–bearing observations of the
//! reader; readings of another robot become an observation of one of the two, the other being
//! the reference whose belief at the reading's stamp is asked of its actor — exactly the messages
//! the live mission sends. The caller gives each robot's start pose; ground truth never reaches
//! this module (scoring is `eval::replay`'s).
//!
//! The same replay runs on its own (`fleetloc replay mrclam`: as fast as the machine allows) or as
//! a mission under the supervisor ([`mission`]: paced, its robots' poses published to the
//! dashboard, stoppable), as [`ReplayDrive`] says.

use std::sync::{Arc, Mutex};

use nalgebra::Point2;
use ractor::{Actor, ActorRef};

use super::graph::{build, EstimatorSpec, FleetSpec, GraphContext, GraphError};
use super::robot::RobotMsg;
use super::telemetry::{HubMsg, TelemetryHub};
use super::Timebase;
use crate::config::replay::{Protocol, ReplayConfig, RobotReadingUse};
use crate::config::SupervisionConfig;
use crate::drivers::clock::ManualClock;
use crate::drivers::provider::Providers;
use crate::drivers::recorded::mrclam::{BarcodeReading, Dataset, Subject};
use crate::drivers::VelocitySample;
use crate::model::belief::Belief;
use crate::model::chi2::Gates;
use crate::model::estimator::{Counters, EstimatorParams};
use crate::model::observation::{
    robot_reading, Observation, ObservationKind, RangeBearingToPoint, ReadingTarget,
};
use crate::model::pose::Pose2;
use crate::model::proprio::ProprioParams;
use crate::report::EstimateSample;
use crate::report::ReadingCounts;

pub struct ReplayRequest {
    pub dataset: Arc<Dataset>,
    pub protocol: Protocol,
    pub start_ns: i64,
    pub end_ns: i64,
    /// Each robot's pose at `start_ns` (its uncertainty is the config's `start_sigma_*`).
    pub start_poses: Vec<Pose2>,
    pub config: ReplayConfig,
}

pub mod mission;

/// How a replay runs. The default: on its own, as fast as the machine allows, publishing nothing.
#[derive(Clone, Default)]
pub struct ReplayDrive {
    /// The hub its robots publish to (a mission's); a hub of its own when `None`.
    pub hub: Option<ActorRef<HubMsg>>,
    pub mission: u64,
    /// Prefix of its actors' names (e.g. `m3/`): unnamed when `None`.
    pub name_prefix: Option<String>,
    /// Data seconds per wall second; `None`: as fast as the machine allows.
    pub pace: Option<f64>,
    /// Every robot publishes its pose and status at most this often (wall clock); never when `None`.
    pub publish_every: Option<std::time::Duration>,
    /// Cancelled, the replay ends at its next scoring sample (a paced wait is cut short): the
    /// outcome is what it replayed until then.
    pub stop: tokio_util::sync::CancellationToken,
    /// Where a running replay's estimates and the data time it reached are kept as it goes.
    pub progress: Option<Arc<Mutex<ReplayProgress>>>,
}

/// A running replay's estimates so far, per robot, and the data time it reached.
#[derive(Debug, Clone, Default)]
pub struct ReplayProgress {
    pub reached_ns: i64,
    pub estimates: Vec<Vec<EstimateSample>>,
}

/// What a replay produced: per robot, its estimates (AR and BR) every `1/sample_hz`, the
/// estimator's counters and the fate of its readings.
#[derive(Debug, Clone)]
pub struct ReplayOutcome {
    pub estimates: Vec<Vec<EstimateSample>>,
    pub counters: Vec<Counters>,
    pub readings: Vec<ReadingCounts>,
    /// Stamps of the corrections sent to each robot (observations of landmarks or by robots).
    pub corrections: Vec<Vec<i64>>,
    /// Where it ended: the window's end, or earlier if it was stopped.
    pub end_ns: i64,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("the window [{start_ns}, {end_ns}] ns holds no data")]
    EmptyWindow { start_ns: i64, end_ns: i64 },
    #[error("{robots} robots recorded but {poses} start poses given")]
    StartPoses { robots: usize, poses: usize },
    #[error("actor: {0}")]
    Actor(String),
    #[error("{0}")]
    Graph(#[from] GraphError),
}

fn actor_err(e: impl std::fmt::Display) -> ReplayError {
    ReplayError::Actor(e.to_string())
}

enum Event {
    Odometry(usize, VelocitySample),
    Reading(usize, BarcodeReading),
    Sample,
}

/// Parameters of a recorded robot's estimator: velocity odometry (no wheel speeds, no gyro).
fn estimator_params(c: &ReplayConfig) -> EstimatorParams {
    EstimatorParams {
        // Unused by velocity odometry; a valid filter all the same.
        proprio: ProprioParams {
            wheel_base_m: 0.25,
            beta: 1.0,
            wheel_speed_walk: 0.5,
            yaw_rate_walk: 0.5,
            wheel_speed_sigma_mps: 0.01,
            gyro_sigma_rad_s: 0.01,
            error_correlation_s: 0.1,
        },
        process_noise_per_s: c.process_noise_per_s(),
        history_depth: 400,
        gates: Gates::new(c.gate_probability).unwrap_or_else(|_| Gates::open()),
        correlation: c.correlation,
        max_observation_age_ns: 2_000_000_000,
        max_wheel_speed_mps: 2.0,
        gyro_wait_ns: 0,
        // The recorded robots' odometry is a velocity: the wheel-speed gap rule does not apply.
        max_odometer_gap_ns: i64::MAX,
        max_coast_ns: 0,
        velocity_noise: c.velocity,
    }
}

/// The stamp-ordered events of the window: the command in force at the start (re-stamped to the
/// start; standing if none yet), then every odometry row and reading, and a scoring sample every `1/sample_hz`. At one
/// stamp odometry comes first, then readings, then the sample.
fn events(d: &Dataset, start_ns: i64, end_ns: i64, sample_hz: f64) -> Vec<(i64, u8, Event)> {
    let mut ev = Vec::new();
    for (r, log) in d.robots.iter().enumerate() {
        let first = log.odometry.partition_point(|o| o.stamp_ns <= start_ns);
        // Before its first command a robot stands (MRCLAM's do, for the 7–11 s from the window
        // start to their first odometry row).
        let in_force =
            first
                .checked_sub(1)
                .map_or(VelocitySample { stamp_ns: start_ns, v_mps: 0.0, w_rad_s: 0.0 }, |i| {
                    VelocitySample { stamp_ns: start_ns, ..log.odometry[i] }
                });
        ev.push((start_ns, 0, Event::Odometry(r, in_force)));
        for o in log.odometry[first..].iter().take_while(|o| o.stamp_ns <= end_ns) {
            ev.push((o.stamp_ns, 0, Event::Odometry(r, *o)));
        }
        for m in log.measurements.iter().filter(|m| m.stamp_ns >= start_ns && m.stamp_ns <= end_ns) {
            ev.push((m.stamp_ns, 1, Event::Reading(r, *m)));
        }
    }
    let period_ns = (1e9 / sample_hz).round().max(1.0) as i64;
    ev.extend(
        (0..).map(|k| start_ns + k * period_ns).take_while(|t| *t <= end_ns).map(|t| (t, 2, Event::Sample)),
    );
    ev.sort_by_key(|(t, order, _)| (*t, *order));
    ev
}

/// A replayed robot's id: `robot1` for the dataset's first.
pub fn robot_id(r: usize) -> String {
    format!("robot{}", r + 1)
}

/// Runs the replay to the end of the window (or until `drive.stop` is cancelled).
pub async fn replay(req: ReplayRequest, drive: ReplayDrive) -> Result<ReplayOutcome, ReplayError> {
    let d = &req.dataset;
    let n = d.robots.len();
    if req.start_poses.len() != n {
        return Err(ReplayError::StartPoses { robots: n, poses: req.start_poses.len() });
    }
    let ev = events(d, req.start_ns, req.end_ns, req.config.sample_hz);
    if !ev.iter().any(|e| matches!(e.2, Event::Odometry(..))) {
        return Err(ReplayError::EmptyWindow { start_ns: req.start_ns, end_ns: req.end_ns });
    }
    let clock = Arc::new(ManualClock::new(req.start_ns));
    let timebase = Timebase { clock: clock.clone(), factor: 1.0 };
    let own_hub = match &drive.hub {
        Some(_) => None,
        None => Some(Actor::spawn(None, TelemetryHub, ()).await.map_err(actor_err)?),
    };
    let hub = match (&drive.hub, &own_hub) {
        (Some(hub), _) | (None, Some((hub, _))) => hub.clone(),
        (None, None) => return Err(ReplayError::Actor("no telemetry hub".into())),
    };
    let params = estimator_params(&req.config);
    let ids: Vec<String> = (0..n).map(robot_id).collect();
    let spec = FleetSpec::recorded(
        ids.iter().map(|id| EstimatorSpec { id: id.clone(), params: params.clone() }).collect(),
    );
    let context = GraphContext {
        name_prefix: drive.name_prefix.clone(),
        mission: drive.mission,
        timebase,
        hub: hub.clone(),
        supervisor: None,
        parent: None,
        supervision: SupervisionConfig::default(),
        faults: Vec::new(),
        net: None,
        world_unix_ns: None,
        recorder: None,
        latency: Default::default(),
    };
    // The graph and a hub of its own are stopped however the replay ends (a server runs many).
    let result = match build(&spec, &Providers::default(), &context).await {
        Ok(graph) => {
            let played = play(&req, &drive, &graph, &ids, &clock, ev).await;
            graph.stop("replay finished").await;
            played
        }
        Err(e) => Err(e.into()),
    };
    if let Some((hub, handle)) = own_hub {
        hub.stop(None);
        let _ = handle.await;
    }
    result
}

/// Feeds the events to the graph's robots and samples their estimates.
async fn play(
    req: &ReplayRequest,
    drive: &ReplayDrive,
    graph: &super::graph::FleetGraph,
    ids: &[String],
    clock: &ManualClock,
    ev: Vec<(i64, u8, Event)>,
) -> Result<ReplayOutcome, ReplayError> {
    let (d, n) = (&req.dataset, ids.len());
    let mut robots: Vec<ActorRef<RobotMsg>> = Vec::with_capacity(n);
    let mut odometry = Vec::with_capacity(n);
    for (id, start) in ids.iter().zip(&req.start_poses) {
        let (Some(robot), Some(sink)) = (graph.robots.get(id), graph.velocity_sink(id)) else {
            return Err(ReplayError::Actor(format!("the graph has no robot {id}")));
        };
        robot
            .cast(RobotMsg::Initialize {
                stamp_ns: req.start_ns,
                belief: Belief::new(*start, req.config.start_cov()),
            })
            .map_err(actor_err)?;
        robots.push(robot.clone());
        odometry.push(sink);
    }

    let mut pending: Vec<Vec<VelocitySample>> = vec![Vec::new(); n];
    // Sends robot r its odometry up to `t` and has it drive there with the command in force
    // (the commands hold between rows): its state is then at `t` for a reading or a sample.
    let flush = |pending: &mut Vec<Vec<VelocitySample>>, r: usize, t: i64| -> Result<(), ReplayError> {
        if !pending[r].is_empty() {
            (odometry[r])(std::mem::take(&mut pending[r]));
        }
        robots[r].cast(RobotMsg::AdvanceTo(t)).map_err(actor_err)
    };
    let mut out = ReplayOutcome {
        estimates: vec![Vec::new(); n],
        counters: Vec::new(),
        readings: vec![ReadingCounts::default(); n],
        corrections: vec![Vec::new(); n],
        end_ns: req.end_ns,
    };
    if let Some(p) = &drive.progress {
        lock(p).estimates = vec![Vec::new(); n];
    }
    let began = tokio::time::Instant::now();
    let mut published: Option<tokio::time::Instant> = None;
    let c = &req.config;
    for (t, _, e) in ev {
        match e {
            Event::Odometry(r, o) => pending[r].push(o),
            Event::Reading(r, m) => {
                let counts = &mut out.readings[r];
                counts.total += 1;
                let Some(subject) = d.subject_of(m.barcode) else {
                    counts.unknown_barcode += 1;
                    continue;
                };
                if !(m.range_m > 0.0
                    && m.range_m <= c.max_range_m
                    && m.bearing_rad.abs() <= std::f64::consts::PI)
                {
                    counts.implausible += 1;
                    continue;
                }
                let cov = c.reading_cov(m.range_m);
                match subject {
                    Subject::Robot(j) if j == r => counts.own_barcode += 1,
                    Subject::Landmark(s) if req.protocol.uses_landmarks(r) => {
                        let Some(l) = d.landmarks.get(&s) else { continue };
                        counts.of_landmarks += 1;
                        flush(&mut pending, r, t)?;
                        let obs = Observation::RangeBearing(RangeBearingToPoint {
                            point: Point2::new(l.x_m, l.y_m),
                            point_cov: nalgebra::Matrix2::new(
                                l.sigma_x_m.powi(2),
                                0.0,
                                0.0,
                                l.sigma_y_m.powi(2),
                            ),
                            range_m: m.range_m,
                            bearing_rad: m.bearing_rad,
                            cov,
                        });
                        robots[r]
                            .cast(RobotMsg::Observe { stamp_ns: t, obs, kind: ObservationKind::Landmark })
                            .map_err(actor_err)?;
                        out.corrections[r].push(t);
                    }
                    Subject::Robot(j) if req.protocol.reads_robots(r) => {
                        flush(&mut pending, r, t)?;
                        flush(&mut pending, j, t)?;
                        let bi = ractor::call!(robots[r], RobotMsg::BeliefAt, t).map_err(actor_err)?;
                        let bj = ractor::call!(robots[j], RobotMsg::BeliefAt, t).map_err(actor_err)?;
                        let (bi, bj) = match (bi, bj) {
                            (Ok(bi), Ok(bj)) => (bi, bj),
                            (bi, bj) => {
                                tracing::debug!(
                                    reader = r + 1,
                                    read = j + 1,
                                    t,
                                    ?bi,
                                    ?bj,
                                    "no belief at the reading's stamp"
                                );
                                counts.no_reference += 1;
                                continue;
                            }
                        };
                        counts.of_robots += 1;
                        let which = match (req.protocol, c.robot_readings) {
                            (Protocol::Leader, _) | (_, RobotReadingUse::Observed) => ReadingTarget::Read,
                            (Protocol::Colo, RobotReadingUse::LessCertain) => {
                                ReadingTarget::less_certain(&bi, &bj)
                            }
                        };
                        let obs = robot_reading(&bi, &bj, m.range_m, m.bearing_rad, cov, which);
                        let (target, kind) = match which {
                            ReadingTarget::Reader => (r, ObservationKind::RobotSeen),
                            ReadingTarget::Read => (j, ObservationKind::SeenByRobot),
                        };
                        robots[target]
                            .cast(RobotMsg::Observe { stamp_ns: t, obs, kind })
                            .map_err(actor_err)?;
                        out.corrections[target].push(t);
                    }
                    Subject::Landmark(_) | Subject::Robot(_) => counts.unused_by_protocol += 1,
                }
            }
            Event::Sample => {
                if let Some(pace) = drive.pace {
                    // (a pace too slow for a Duration waits for the stop)
                    let wait =
                        std::time::Duration::try_from_secs_f64((t - req.start_ns) as f64 * 1e-9 / pace);
                    tokio::select! {
                        _ = async {
                            match wait {
                                Ok(wait) => tokio::time::sleep_until(began + wait).await,
                                Err(_) => std::future::pending().await,
                            }
                        } => {}
                        _ = drive.stop.cancelled() => {}
                    }
                }
                clock.set(t);
                for r in 0..n {
                    flush(&mut pending, r, t)?;
                }
                for (r, robot) in robots.iter().enumerate() {
                    // The call waits for the robot to have handled everything sent before it, so
                    // the board then holds its estimate at `t` (AR and BR, posted together).
                    ractor::call!(robot, RobotMsg::Current).map_err(actor_err)?;
                    let Some(entry) = graph.board.get(&ids[r]) else {
                        continue;
                    };
                    if out.estimates[r].last().is_none_or(|e| e.stamp_ns < entry.stamp_ns) {
                        if let Some(p) = &drive.progress {
                            lock(p).estimates[r].push(entry.clone());
                        }
                        out.estimates[r].push(entry);
                    }
                }
                if let Some(p) = &drive.progress {
                    lock(p).reached_ns = t;
                }
                let stopping = drive.stop.is_cancelled();
                if let Some(every) = drive.publish_every {
                    let now = tokio::time::Instant::now();
                    if stopping || published.is_none_or(|at| now - at >= every) {
                        published = Some(now);
                        for robot in &robots {
                            robot.cast(RobotMsg::PublishTick).map_err(actor_err)?;
                        }
                    }
                }
                if stopping {
                    // It ends here: everything up to this sample was replayed, nothing after it.
                    out.end_ns = t;
                    break;
                }
            }
        }
    }
    for robot in &robots {
        if drive.publish_every.is_some() {
            // (its last estimate, however the replay ended)
            robot.cast(RobotMsg::PublishTick).map_err(actor_err)?;
        }
        out.counters.push(ractor::call!(robot, RobotMsg::Counters).map_err(actor_err)?);
    }
    Ok(out)
}

/// The progress, even if a holder panicked (it holds plain data).
fn lock(p: &Mutex<ReplayProgress>) -> std::sync::MutexGuard<'_, ReplayProgress> {
    p.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::recorded::mrclam::{Landmark, Quirks, RobotLog};
    use crate::model::pose::Pose2;
    use std::collections::BTreeMap;

    const S: i64 = 1_000_000_000;

    /// Robot 2's true pose (robot 1 stands at the origin).
    fn driving(t_ns: i64) -> Pose2 {
        Pose2::new(1.0 + 0.18 * (t_ns - S) as f64 * 1e-9, 0.0, 0.0)
    }

    /// Two robots: robot 1 stands at the origin reading two landmarks (which fix its whole pose)
    /// and robot 2; robot 2 drives
    /// away from it along +x at 0.18 m/s while its odometry says 0.2 m/s (the commanded speed it
    /// does not reach), so the leader's range reading measures its along-track error.
    fn two_robots(seconds: i64) -> Dataset {
        let lm = Point2::new(3.0, 1.0);
        let lm2 = Point2::new(-2.0, 3.0);
        let still = Pose2::new(0.0, 0.0, 0.0);
        let stamps: Vec<i64> = (0..=seconds * 100).map(|k| S + k * 10_000_000).collect();
        let mut leader = RobotLog::default();
        let mut member = RobotLog::default();
        for &t in &stamps {
            leader.odometry.push(VelocitySample { stamp_ns: t, v_mps: 0.0, w_rad_s: 0.0 });
            member.odometry.push(VelocitySample { stamp_ns: t, v_mps: 0.2, w_rad_s: 0.0 });
            leader.truth.push((t, still));
            member.truth.push((t, driving(t)));
            if (t - S) % (S / 2) == 0 && t > S {
                for (barcode, point) in [(63, lm), (64, lm2)] {
                    let (range_m, bearing_rad) = still.range_bearing_to(&point);
                    leader.measurements.push(BarcodeReading { stamp_ns: t, barcode, range_m, bearing_rad });
                }
            }
            if (t - S) % S == 0 && t > S {
                let (range_m, bearing_rad) = still.range_bearing_to(&driving(t).position());
                leader.measurements.push(BarcodeReading {
                    stamp_ns: t + 5_000_000,
                    barcode: 14,
                    range_m,
                    bearing_rad,
                });
                // A misread: counted, not fused.
                leader.measurements.push(BarcodeReading {
                    stamp_ns: t + 5_000_000,
                    barcode: 77,
                    range_m,
                    bearing_rad,
                });
            }
        }
        Dataset {
            dir: "synthetic".into(),
            robots: vec![leader, member],
            landmarks: BTreeMap::from([
                (6, Landmark { subject: 6, x_m: lm.x, y_m: lm.y, sigma_x_m: 0.001, sigma_y_m: 0.001 }),
                (7, Landmark { subject: 7, x_m: lm2.x, y_m: lm2.y, sigma_x_m: 0.001, sigma_y_m: 0.001 }),
            ]),
            barcodes: BTreeMap::from([(5, 1), (14, 2), (63, 6), (64, 7)]),
            quirks: Quirks::default(),
        }
    }

    #[tokio::test]
    async fn a_member_read_by_the_leader_is_held_while_its_dead_reckoning_drifts() {
        let seconds = 40;
        let out = replay(
            ReplayRequest {
                dataset: Arc::new(two_robots(seconds)),
                protocol: Protocol::Leader,
                start_ns: S,
                end_ns: S + seconds * S,
                start_poses: vec![Pose2::identity(), driving(S)],
                // A precise camera (2 cm, 0.2°): the filter follows the readings, not the odometry.
                config: ReplayConfig {
                    range_sigma_m: 0.02,
                    range_sigma_per_m: 0.0,
                    bearing_sigma_deg: 0.2,
                    ..ReplayConfig::shipped().unwrap()
                },
            },
            ReplayDrive::default(),
        )
        .await
        .unwrap();
        assert_eq!(out.readings[0].of_robots, seconds as u64 - 1);
        assert_eq!(out.readings[0].unknown_barcode, seconds as u64 - 1);
        assert_eq!(out.readings[0].of_landmarks, 4 * seconds as u64);
        assert_eq!(
            out.corrections[1].len(),
            seconds as usize - 1,
            "every reading of robot 2 corrects robot 2"
        );
        let last = out.estimates[1].last().unwrap();
        let truth = driving(last.stamp_ns);
        // Dead reckoning is 0.02 m/s too fast: 0.8 m off after 40 s. The estimate lags that
        // unmodelled bias by b·(1 − K)/K after a reading (steady-state K ≈ 0.75 here: 7 mm) and
        // drifts up to b·1 s = 20 mm more before the next.
        let dr = last.br.unwrap().pose().distance_to(&truth);
        let ar = last.ar.pose().distance_to(&truth);
        assert!((dr - 0.02 * seconds as f64).abs() < 0.02, "dead reckoning {dr:.3} m off");
        assert!(ar < 0.05, "estimate {ar:.3} m off, dead reckoning {dr:.3} m");
        assert!(out.counters[1].fused as i64 >= seconds - 3, "{:?}", out.counters[1]);
        // The leader, standing still and reading an exact landmark, stays put.
        let leader = out.estimates[0].last().unwrap();
        assert!(leader.ar.pose().distance_to(&Pose2::identity()) < 0.01);
    }
}
