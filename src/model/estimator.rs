//! One robot's whole estimator, composed from the pieces of this module: the proprioceptive KF
//! (§III.B) turns odometer and gyro samples into arc inputs, the EKF over the arc model (§III.C)
//! runs on a state history so that delayed observations are fused at their stamps (§IV.B), and a
//! parallel dead-reckoning belief keeps the paper's "BR" (proprioceptive only) for comparison.
//!
//! Every sample is validated here and rejected with a counted reason; nothing invalid reaches a
//! filter. Pure: time comes in as stamps, never from a clock.
//!
//! (Over 600 lines with its unit tests, which take the last third: the estimator is tested whole.)

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Matrix2, Matrix3};

use super::belief::Belief;
use super::chi2::Gates;
use super::history::{HistoryError, StateHistory};
use super::intersection::{Correlation, SplitBelief};
use super::motion::{predict, velocity_input, ArcInput, NoisyArcInput, VelocityNoise};
use super::observation::{Observation, UpdateReport};
use super::proprio::{ProprioError, ProprioFilter, ProprioMeasurement, ProprioParams};

/// Fixed parameters of a robot's estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorParams {
    pub proprio: ProprioParams,
    /// Additive EKF process noise per second of motion.
    pub process_noise_per_s: Matrix3<f64>,
    pub history_depth: usize,
    pub gates: Gates,
    /// How readings taken from another robot's uncertain estimate are fused.
    pub correlation: Correlation,
    /// Observations older than this (relative to the newest state) are rejected as stale.
    pub max_observation_age_ns: i64,
    /// Wheel speeds beyond this are physically impossible for the platform: rejected.
    pub max_wheel_speed_mps: f64,
    /// How long an odometer sample waits for the gyro samples of its interval.
    pub gyro_wait_ns: i64,
    /// Odometer samples further apart than this leave the motion between them unmeasured (a
    /// driver that reconnected after an outage): see [`gap_noise`].
    pub max_odometer_gap_ns: i64,
    /// How long the base can go on at its last speeds without commands before it stops itself
    /// (an ARCOS robot's watchdog: 2 s), which bounds what it did in a gap.
    pub max_coast_ns: i64,
    /// For robots whose odometry is a velocity `(v, ω)` instead of wheel speeds.
    pub velocity_noise: VelocityNoise,
}

/// Why a sample or an observation was not used. `reason()` is the counter key.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("value is NaN or infinite")]
    NotFinite,
    #[error("value {0} is outside the physical range")]
    OutOfRange(f64),
    #[error("stamp {stamp_ns} ns is older than the previous sample ({previous_ns} ns)")]
    OutOfOrder { stamp_ns: i64, previous_ns: i64 },
    #[error("stamp {0} ns repeats the previous sample")]
    Duplicate(i64),
    #[error("observation is {age_ns} ns old, more than the {max_ns} ns allowed")]
    Stale { age_ns: i64, max_ns: i64 },
    #[error("the estimator has no initial pose yet")]
    NotInitialized,
    #[error(transparent)]
    History(#[from] HistoryError),
    #[error(transparent)]
    Proprio(#[from] ProprioError),
}

impl Rejection {
    pub fn reason(&self) -> &'static str {
        match self {
            Rejection::NotFinite => "not_finite",
            Rejection::OutOfRange(_) => "out_of_range",
            Rejection::OutOfOrder { .. } => "out_of_order",
            Rejection::Duplicate(_) => "duplicate",
            Rejection::Stale { .. } => "stale",
            Rejection::NotInitialized => "not_initialized",
            Rejection::History(h) => h.reason(),
            Rejection::Proprio(ProprioError::NotFinite) => "not_finite",
            Rejection::Proprio(_) => "bad_step",
        }
    }
}

/// What an unmeasured gap in the odometry may have hidden, as noise on the state: the base went on
/// at its last fused speeds `[v_L, v_R, ω]` for anything between none and `coast_s` of the gap
/// (then it stopped: its watchdog, or fleetloc's safety stop). The mean stays where the robot was
/// last measured; the covariance grows by the reach of that motion, (v·t)² in position (in any
/// direction: its heading may have changed too) and (ω·t)² in heading.
pub fn gap_noise(last_speeds: &nalgebra::Vector3<f64>, coast_s: f64) -> Matrix3<f64> {
    let reach_m = 0.5 * (last_speeds.x + last_speeds.y).abs() * coast_s;
    let turn_rad = last_speeds.z.abs() * coast_s;
    Matrix3::from_diagonal(&nalgebra::Vector3::new(reach_m * reach_m, reach_m * reach_m, turn_rad * turn_rad))
}

/// Counts of what was fused and what was rejected, by reason (a member on its own computer
/// reports them to the leader whole).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    pub fused: u64,
    /// Observations rejected by the χ² gate since the last one fused: many in a row means the
    /// estimate has lost the robot.
    pub gated_in_a_row: u64,
    pub rejected: BTreeMap<String, u64>,
    pub last_fix_ns: Option<i64>,
    pub last_nis: Option<f64>,
    /// Σ NIS and Σ degrees of freedom of the observations fused: Σ NIS / Σ dof is 1 for a
    /// consistent filter (a little less, since the gate cuts the tail).
    pub nis_sum: f64,
    pub nis_dof: u64,
    /// Odometer intervals longer than `max_odometer_gap_ns`, predicted without wheel speeds.
    pub odometer_gaps: u64,
    /// Initializations after the first: the estimate was taken for lost and started again.
    pub reinitializations: u64,
}

impl Counters {
    fn reject(&mut self, r: &Rejection) {
        *self.rejected.entry(r.reason().to_owned()).or_default() += 1;
    }

    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().sum()
    }

    /// Mean NIS per degree of freedom of what was fused (1 if consistent), and its 95 % band.
    pub fn nis_per_dof(&self) -> Option<(f64, (f64, f64))> {
        let band = super::chi2::mean_band_95(1, self.nis_dof as usize)?;
        Some((self.nis_sum / self.nis_dof as f64, band))
    }
}

/// The estimator of one robot.
#[derive(Debug, Clone)]
pub struct RobotEstimator {
    params: EstimatorParams,
    proprio: ProprioFilter,
    history: Option<StateHistory>,
    dead_reckoning: Option<Belief>,
    last_odometer_ns: Option<i64>,
    /// The velocity command in force since its stamp (velocity odometry).
    velocity: Option<(i64, f64, f64)>,
    last_gyro_ns: Option<i64>,
    pending_odometer: VecDeque<(i64, f64, f64)>,
    gyro: VecDeque<(i64, f64)>,
    /// Observations stamped after the newest odometry: applied once the state reaches them.
    waiting: VecDeque<(i64, Observation)>,
    /// Gyro bias estimated while the robot stands still (zero-velocity calibration): sum, count.
    still_gyro: (f64, u64),
    gyro_bias_rad_s: f64,
    counters: Counters,
}

/// Wheel speeds below this count as standing still (for the gyro-bias calibration).
const STILL_MPS: f64 = 0.02;

/// How far past the newest state an observation may be held, or a belief extrapolated.
const AHEAD_LIMIT_NS: i64 = 500_000_000;

impl RobotEstimator {
    pub fn new(params: EstimatorParams) -> Self {
        let proprio = ProprioFilter::new(params.proprio, 0.05);
        Self {
            params,
            proprio,
            history: None,
            dead_reckoning: None,
            last_odometer_ns: None,
            velocity: None,
            last_gyro_ns: None,
            pending_odometer: VecDeque::new(),
            gyro: VecDeque::new(),
            waiting: VecDeque::new(),
            still_gyro: (0.0, 0),
            gyro_bias_rad_s: 0.0,
            counters: Counters::default(),
        }
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    pub fn is_initialized(&self) -> bool {
        self.history.is_some()
    }

    /// Sets (or resets) the pose, valid at `stamp_ns`; the dead-reckoning track starts here too.
    /// A fix older than the odometry already integrated is taken as valid at the newest odometry
    /// stamp (initialization happens with the robot standing still).
    pub fn initialize(&mut self, stamp_ns: i64, belief: Belief) {
        self.initialize_split(stamp_ns, SplitBelief::dependent(belief));
    }

    /// [`Self::initialize`] with the part of the covariance that is independent of every other
    /// robot's estimate said (e.g. the sighting's own noise and a heading prior from the plan).
    pub fn initialize_split(&mut self, stamp_ns: i64, split: SplitBelief) {
        let belief = split.belief;
        if self.history.is_some() {
            self.counters.reinitializations += 1;
        }
        let stamp_ns = stamp_ns.max(self.last_odometer_ns.unwrap_or(i64::MIN));
        self.history = Some(StateHistory::new(
            stamp_ns,
            split,
            self.params.history_depth,
            self.params.gates,
            self.params.correlation,
        ));
        // Dead reckoning (BR) starts at the first fix and never sees another: a re-initialization
        // (a lost member started again from the leader's fix) moves the corrected estimate only.
        self.dead_reckoning.get_or_insert(belief);
        self.counters.last_fix_ns = Some(stamp_ns);
        self.counters.gated_in_a_row = 0;
    }

    /// The current corrected estimate (AR) and its stamp.
    pub fn belief(&self) -> Option<(i64, Belief)> {
        self.history.as_ref().map(StateHistory::latest)
    }

    /// The proprioceptive-only estimate (BR).
    pub fn dead_reckoning(&self) -> Option<Belief> {
        self.dead_reckoning
    }

    /// The corrected estimate at a stamp: from the history for the past, and for a stamp a little
    /// past the newest odometry (a frame captured just after it) extrapolated with the fused speeds.
    pub fn belief_at(&self, stamp_ns: i64) -> Result<Belief, Rejection> {
        let h = self.history.as_ref().ok_or(Rejection::NotInitialized)?;
        let (latest_ns, latest) = h.latest();
        if stamp_ns > latest_ns && stamp_ns - latest_ns <= AHEAD_LIMIT_NS {
            let dt_s = (stamp_ns - latest_ns) as f64 * 1e-9;
            let u = match self.velocity {
                // A velocity base: the command in force, with its uncertainty.
                Some((_, v, w)) => velocity_input(v, w, dt_s, &self.params.velocity_noise),
                None => {
                    let v = self.proprio.state();
                    crate::model::motion::NoisyArcInput {
                        input: crate::model::motion::ArcInput {
                            distance_m: 0.5 * (v.x + v.y) * dt_s,
                            turn_rad: v.z * dt_s,
                        },
                        cov: nalgebra::Matrix2::zeros(),
                    }
                }
            };
            return Ok(predict(&latest, &u, &(self.params.process_noise_per_s * dt_s)));
        }
        Ok(h.belief_at(stamp_ns)?)
    }

    /// The gyro bias estimated while standing still.
    pub fn gyro_bias_rad_s(&self) -> f64 {
        self.gyro_bias_rad_s
    }

    /// The fused wheel speeds and yaw rate `[v_L, v_R, ω]`.
    pub fn proprio_state(&self) -> nalgebra::Vector3<f64> {
        self.proprio.state()
    }

    /// Records a rejection that happened outside (e.g. at a driver boundary) in the same counters.
    pub fn count_rejection(&mut self, r: &Rejection) {
        self.counters.reject(r);
    }

    fn check_stamp(previous: Option<i64>, stamp_ns: i64) -> Result<(), Rejection> {
        match previous {
            Some(p) if stamp_ns == p => Err(Rejection::Duplicate(stamp_ns)),
            Some(p) if stamp_ns < p => Err(Rejection::OutOfOrder { stamp_ns, previous_ns: p }),
            _ => Ok(()),
        }
    }

    /// A gyro sample; it is used by the odometer step whose interval contains it.
    pub fn on_gyro(&mut self, stamp_ns: i64, yaw_rate_rad_s: f64) -> Result<(), Rejection> {
        let r = self.accept_gyro(stamp_ns, yaw_rate_rad_s);
        if let Err(e) = &r {
            self.counters.reject(e);
        }
        self.drain_odometer();
        r
    }

    fn accept_gyro(&mut self, stamp_ns: i64, rate: f64) -> Result<(), Rejection> {
        if !rate.is_finite() {
            return Err(Rejection::NotFinite);
        }
        if rate.abs() > 20.0 {
            return Err(Rejection::OutOfRange(rate));
        }
        Self::check_stamp(self.last_gyro_ns, stamp_ns)?;
        self.last_gyro_ns = Some(stamp_ns);
        self.gyro.push_back((stamp_ns, rate));
        Ok(())
    }

    /// An odometer sample (wheel speeds averaged over the interval ending at `stamp_ns`).
    pub fn on_odometer(&mut self, stamp_ns: i64, left_mps: f64, right_mps: f64) -> Result<(), Rejection> {
        let r = self.accept_odometer(stamp_ns, left_mps, right_mps);
        if let Err(e) = &r {
            self.counters.reject(e);
        }
        self.drain_odometer();
        r
    }

    fn accept_odometer(&mut self, stamp_ns: i64, left: f64, right: f64) -> Result<(), Rejection> {
        if !(left.is_finite() && right.is_finite()) {
            return Err(Rejection::NotFinite);
        }
        let max = self.params.max_wheel_speed_mps;
        if left.abs() > max || right.abs() > max {
            return Err(Rejection::OutOfRange(left.abs().max(right.abs())));
        }
        let newest = self.pending_odometer.back().map(|o| o.0).or(self.last_odometer_ns);
        Self::check_stamp(newest, stamp_ns)?;
        self.pending_odometer.push_back((stamp_ns, left, right));
        Ok(())
    }

    /// Steps the filters for every odometer sample whose gyro data is in (or has waited long enough).
    fn drain_odometer(&mut self) {
        while let Some(&(stamp, left, right)) = self.pending_odometer.front() {
            let newest = self.pending_odometer.back().map_or(stamp, |o| o.0);
            let gyro_ready = self.last_gyro_ns.is_some_and(|g| g >= stamp);
            if !gyro_ready && newest - stamp < self.params.gyro_wait_ns {
                break;
            }
            self.pending_odometer.pop_front();
            let Some(previous) = self.last_odometer_ns.replace(stamp) else {
                // The first sample only starts the clock of the odometer intervals.
                self.gyro.retain(|(t, _)| *t > stamp);
                continue;
            };
            let in_interval: Vec<f64> =
                self.gyro.iter().filter(|(t, _)| *t > previous && *t <= stamp).map(|(_, w)| *w).collect();
            self.gyro.retain(|(t, _)| *t > stamp);
            // Standing still, the gyro reads its bias: calibrate it (a zero-velocity update), and
            // subtract the estimate from every reading.
            if left.abs() < STILL_MPS && right.abs() < STILL_MPS && !in_interval.is_empty() {
                self.still_gyro.0 += in_interval.iter().sum::<f64>();
                self.still_gyro.1 += in_interval.len() as u64;
                self.gyro_bias_rad_s = self.still_gyro.0 / self.still_gyro.1 as f64;
            }
            let bias = self.gyro_bias_rad_s;
            let yaw = (!in_interval.is_empty())
                .then(|| in_interval.iter().sum::<f64>() / in_interval.len() as f64 - bias);
            let dt_s = (stamp - previous) as f64 * 1e-9;
            let measured = stamp - previous <= self.params.max_odometer_gap_ns;
            let before_gap = self.proprio.state();
            let z = ProprioMeasurement {
                wheel_speeds_mps: measured.then_some((left, right)),
                yaw_rate_rad_s: yaw,
            };
            match self.proprio.step(dt_s, &z) {
                Ok(mut u) => {
                    let mut q = self.params.process_noise_per_s * dt_s;
                    if !measured {
                        self.counters.odometer_gaps += 1;
                        let coast_s = dt_s.min(self.params.max_coast_ns as f64 * 1e-9);
                        u = NoisyArcInput {
                            input: ArcInput { distance_m: 0.0, turn_rad: 0.0 },
                            cov: Matrix2::zeros(),
                        };
                        q += gap_noise(&before_gap, coast_s);
                    }
                    if let Some(h) = &mut self.history {
                        if let Err(e) = h.predict(stamp, u, q) {
                            self.counters.reject(&e.into());
                        }
                    }
                    if let Some(br) = &mut self.dead_reckoning {
                        *br = predict(br, &u, &q);
                    }
                }
                Err(e) => self.counters.reject(&e.into()),
            }
            self.release_waiting();
        }
    }

    /// A velocity sample `(v, ω)` valid from `stamp_ns` until the next one: the step from the
    /// previous sample to this one is driven with the previous sample's velocity. The first
    /// sample only starts the clock.
    pub fn on_velocity(&mut self, stamp_ns: i64, v_mps: f64, w_rad_s: f64) -> Result<(), Rejection> {
        let r = self.accept_velocity(stamp_ns, v_mps, w_rad_s);
        if let Err(e) = &r {
            self.counters.reject(e);
        }
        r
    }

    fn accept_velocity(&mut self, stamp_ns: i64, v: f64, w: f64) -> Result<(), Rejection> {
        if !(v.is_finite() && w.is_finite()) {
            return Err(Rejection::NotFinite);
        }
        if v.abs() > self.params.max_wheel_speed_mps {
            return Err(Rejection::OutOfRange(v));
        }
        if w.abs() > 20.0 {
            return Err(Rejection::OutOfRange(w));
        }
        Self::check_stamp(self.velocity.map(|p| p.0), stamp_ns)?;
        // The previous command drove the robot up to this stamp; the new one holds from here.
        self.drive_to(stamp_ns)?;
        self.velocity = Some((stamp_ns, v, w));
        self.last_odometer_ns = Some(stamp_ns);
        self.release_waiting();
        Ok(())
    }

    /// A velocity base: time has passed to `stamp_ns` without a new sample, and the command in
    /// force still holds — drive the state there (observations stamped up to it can then be fused
    /// at once). Nothing happens for a stamp the state has reached, or before the first command.
    pub fn advance_to(&mut self, stamp_ns: i64) -> Result<(), Rejection> {
        let r = self.drive_to(stamp_ns);
        if let Err(e) = &r {
            self.counters.reject(e);
        }
        self.release_waiting();
        r
    }

    /// Steps the EKF and the BR track from the newest state to `to` with the command in force.
    fn drive_to(&mut self, to: i64) -> Result<(), Rejection> {
        let (Some((_, v, w)), Some(h)) = (self.velocity, self.history.as_mut()) else { return Ok(()) };
        let (latest, _) = h.latest();
        if to <= latest {
            return Ok(());
        }
        let dt_s = (to - latest) as f64 * 1e-9;
        let u = velocity_input(v, w, dt_s, &self.params.velocity_noise);
        let q = self.params.process_noise_per_s * dt_s;
        h.predict(to, u, q)?;
        if let Some(br) = &mut self.dead_reckoning {
            *br = predict(br, &u, &q);
        }
        self.last_odometer_ns = Some(self.last_odometer_ns.map_or(to, |t| t.max(to)));
        Ok(())
    }

    /// Applies held observations the state has now reached.
    fn release_waiting(&mut self) {
        let Some((latest, _)) = self.belief() else { return };
        while self.waiting.front().is_some_and(|(t, _)| *t <= latest) {
            if let Some((t, obs)) = self.waiting.pop_front() {
                let _ = self.apply(t, obs);
            }
        }
    }

    /// Fuses an observation valid at `stamp_ns` (this robot's clock), through the history.
    pub fn apply(&mut self, stamp_ns: i64, obs: Observation) -> Result<UpdateReport, Rejection> {
        let r = self.try_apply(stamp_ns, obs);
        match &r {
            Ok(report) => {
                self.counters.fused += 1;
                self.counters.gated_in_a_row = 0;
                self.counters.last_nis = Some(report.nis);
                self.counters.nis_sum += report.nis;
                self.counters.nis_dof += report.dof as u64;
                self.counters.last_fix_ns = Some(stamp_ns.max(self.counters.last_fix_ns.unwrap_or(i64::MIN)));
            }
            Err(e) => {
                if e.reason() == "gated" {
                    self.counters.gated_in_a_row += 1;
                }
                self.counters.reject(e)
            }
        }
        r
    }

    /// Fuses `obs` now, or holds it when it is stamped a little after the newest state (returns
    /// `Ok(None)` then; it is fused — or counted as rejected — when the odometry gets there).
    pub fn apply_or_hold(
        &mut self,
        stamp_ns: i64,
        obs: Observation,
    ) -> Result<Option<UpdateReport>, Rejection> {
        if let Some((latest, _)) = self.belief() {
            if stamp_ns > latest && stamp_ns - latest <= AHEAD_LIMIT_NS {
                let i = self.waiting.partition_point(|(t, _)| *t <= stamp_ns);
                self.waiting.insert(i, (stamp_ns, obs));
                return Ok(None);
            }
        }
        self.apply(stamp_ns, obs).map(Some)
    }

    fn try_apply(&mut self, stamp_ns: i64, obs: Observation) -> Result<UpdateReport, Rejection> {
        let h = self.history.as_mut().ok_or(Rejection::NotInitialized)?;
        let (latest, _) = h.latest();
        let age_ns = latest - stamp_ns;
        if age_ns > self.params.max_observation_age_ns {
            return Err(Rejection::Stale { age_ns, max_ns: self.params.max_observation_age_ns });
        }
        Ok(h.apply(stamp_ns, obs)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::observation::PositionFix;
    use crate::model::pose::Pose2;
    use approx::assert_abs_diff_eq;
    use nalgebra::{Matrix2, Point2, Vector3};

    #[test]
    fn nis_per_degree_of_freedom_with_its_band() {
        assert_eq!(Counters::default().nis_per_dof(), None);
        // Two 2-dof fixes with NIS 1.5 and 2.5: Σ NIS / Σ dof = 4 / 4.
        let c = Counters { nis_sum: 4.0, nis_dof: 4, ..Counters::default() };
        let (mean, (lo, hi)) = c.nis_per_dof().unwrap();
        assert_eq!(mean, 1.0);
        assert!(lo < 0.3 && hi > 2.5 && lo < hi, "[{lo}, {hi}]");
    }

    fn params() -> EstimatorParams {
        EstimatorParams {
            proprio: ProprioParams {
                wheel_base_m: 0.25,
                beta: 1.0,
                wheel_speed_walk: 0.5,
                yaw_rate_walk: 0.5,
                wheel_speed_sigma_mps: 0.01,
                gyro_sigma_rad_s: 0.01,
                error_correlation_s: 0.1,
            },
            process_noise_per_s: Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, 1e-6)),
            history_depth: 200,
            gates: Gates::new(0.997).unwrap(),
            correlation: Correlation::SplitCi,
            max_observation_age_ns: 2_000_000_000,
            max_wheel_speed_mps: 2.0,
            gyro_wait_ns: 100_000_000,
            max_odometer_gap_ns: 500_000_000,
            max_coast_ns: 2_000_000_000,
            velocity_noise: VelocityNoise::default(),
        }
    }

    fn started() -> RobotEstimator {
        let mut e = RobotEstimator::new(params());
        e.initialize(0, Belief::new(Pose2::identity(), Matrix3::identity() * 1e-4));
        e
    }

    #[test]
    fn straight_drive_integrates_odometry() {
        let mut e = started();
        for k in 0..=100 {
            let t = k * 20_000_000;
            e.on_gyro(t, 0.0).unwrap();
            e.on_odometer(t, 0.5, 0.5).unwrap();
        }
        let (stamp, b) = e.belief().unwrap();
        assert_eq!(stamp, 2_000_000_000);
        assert!((b.mean.x - 1.0).abs() < 0.02, "x = {}", b.mean.x);
        assert!(b.mean.y.abs() < 1e-6);
        let br = e.dead_reckoning().unwrap();
        assert!((br.mean - b.mean).norm() < 1e-12, "no observations: AR = BR");
    }

    #[test]
    fn a_re_initialization_moves_the_estimate_and_leaves_dead_reckoning_alone() {
        let mut e = started();
        for k in 0..=50 {
            let t = k * 20_000_000;
            e.on_gyro(t, 0.0).unwrap();
            e.on_odometer(t, 0.5, 0.5).unwrap();
        }
        let br = e.dead_reckoning().unwrap();
        let e0_br_x = br.mean.x;
        assert!((br.mean.x - 0.5).abs() < 0.02, "{:?}", br.mean);
        // A recovery: the estimate starts again from a fix 0.3 m to the left.
        e.initialize(1_000_000_000, Belief::new(Pose2::new(0.5, 0.3, 0.0), Matrix3::identity() * 1e-4));
        assert_eq!(e.dead_reckoning(), Some(br), "BR never sees an observation");
        assert_eq!(e.counters().reinitializations, 1);
        assert!((e.belief().unwrap().1.mean.y - 0.3).abs() < 1e-12);
        for k in 51..=100 {
            let t = k * 20_000_000;
            e.on_gyro(t, 0.0).unwrap();
            e.on_odometer(t, 0.5, 0.5).unwrap();
        }
        // Both drove on another 0.5 m from where each was.
        let (ar, br) = (e.belief().unwrap().1, e.dead_reckoning().unwrap());
        assert!((ar.mean.y - 0.3).abs() < 1e-6 && br.mean.y.abs() < 1e-6, "{:?} {:?}", ar.mean, br.mean);
        let before = e0_br_x;
        assert!(((ar.mean.x - 0.5) - (br.mean.x - before)).abs() < 1e-9, "{:?} {:?}", ar.mean, br.mean);
    }

    #[test]
    fn a_gap_in_the_odometry_is_predicted_unmeasured_and_its_uncertainty_grows() {
        // Without a gyro (an ARCOS base): 1 s at 0.4 m/s in 50 ms steps, then the driver is away
        // for 3 s and comes back with the robot standing still.
        let run = |gap_ns: i64| {
            let mut e = RobotEstimator::new(EstimatorParams {
                max_odometer_gap_ns: gap_ns,
                gyro_wait_ns: 0,
                ..params()
            });
            e.initialize(0, Belief::new(Pose2::identity(), Matrix3::identity() * 1e-4));
            for k in 0..=20 {
                e.on_odometer(k * 50_000_000, 0.4, 0.4).unwrap();
            }
            let before = e.belief().unwrap().1.cov[(0, 0)];
            e.on_odometer(4_000_000_000, 0.0, 0.0).unwrap();
            let (stamp, b) = e.belief().unwrap();
            assert_eq!(stamp, 4_000_000_000);
            (before, b, e.counters().odometer_gaps)
        };
        let (before, gap, gaps) = run(500_000_000);
        assert_eq!(gaps, 1);
        // Unmeasured, the robot stays where it was last measured (x 0.4 m) in the mean, and may
        // have gone on at 0.4 m/s for up to the 2 s it coasts: 0.8 m of reach, 0.64 m² in x and
        // in y (plus the little it had and the process noise over 3 s).
        assert!((gap.mean.x - 0.4).abs() < 0.01 && gap.mean.y.abs() < 1e-6, "{:?}", gap.mean);
        assert!((gap.cov[(0, 0)] - before - 0.64).abs() < 0.01, "{} after {}", gap.cov[(0, 0)], before);
        assert!((gap.cov[(1, 1)] - 0.64).abs() < 0.01, "{}", gap.cov[(1, 1)]);
        // Trusting the sample after the gap for all of it (the old rule) leaves it just as sure
        // of its position as before the gap.
        let (_, trusted, gaps) = run(i64::MAX);
        assert_eq!(gaps, 0);
        assert!((trusted.mean.x - 0.4).abs() < 0.01 && trusted.cov[(0, 0)] < 0.01, "{:?}", trusted);
    }

    #[test]
    fn velocity_odometry_holds_each_command_until_the_next() {
        let mut e = RobotEstimator::new(EstimatorParams {
            velocity_noise: VelocityNoise { v_sigma_per_mps: 0.1, w_sigma_rad_s: 0.05, ..Default::default() },
            ..params()
        });
        e.initialize(0, Belief::new(Pose2::identity(), Matrix3::identity() * 1e-4));
        // 1 s at 0.5 m/s straight, then a command to turn in place at π/2 rad/s for 1 s.
        e.on_velocity(0, 0.5, 0.0).unwrap();
        e.on_velocity(1_000_000_000, 0.0, std::f64::consts::FRAC_PI_2).unwrap();
        let (_, b) = e.belief().unwrap();
        assert!((b.mean - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-12, "{:?}", b.mean);
        e.on_velocity(2_000_000_000, 0.0, 0.0).unwrap();
        let (stamp, b) = e.belief().unwrap();
        assert_eq!(stamp, 2_000_000_000);
        assert!((b.mean - Vector3::new(0.5, 0.0, std::f64::consts::FRAC_PI_2)).norm() < 1e-12);
        // Driving grew the along-track variance by (0.1·0.5)²·1 s (plus the small process noise).
        assert!((b.cov[(0, 0)] - (1e-4 + 0.0025 + 2e-6)).abs() < 1e-9, "{}", b.cov[(0, 0)]);
        assert_eq!(e.on_velocity(2_000_000_000, 0.0, 0.0), Err(Rejection::Duplicate(2_000_000_000)));
        // Time passes under a command without a new sample: the state follows the command, and
        // the next sample's step starts where the advance left off.
        e.on_velocity(2_500_000_000, 0.4, 0.0).unwrap();
        e.advance_to(3_000_000_000).unwrap();
        assert_eq!(e.belief().unwrap().0, 3_000_000_000);
        e.on_velocity(3_500_000_000, 0.0, 0.0).unwrap();
        let (_, b) = e.belief().unwrap();
        assert!(
            (b.mean - Vector3::new(0.5, 0.4, std::f64::consts::FRAC_PI_2)).norm() < 1e-12,
            "{:?}",
            b.mean
        );
        e.advance_to(3_000_000_000).unwrap();
        assert_eq!(e.belief().unwrap().0, 3_500_000_000, "an advance into the past does nothing");
        assert_eq!(e.on_velocity(4_000_000_000, f64::NAN, 0.0), Err(Rejection::NotFinite));
        assert_eq!(e.counters().rejected_total(), 2);
    }

    #[test]
    fn gyro_bias_is_calibrated_while_standing_still() {
        let mut e = started();
        for k in 0..=100 {
            let t = k * 20_000_000;
            e.on_gyro(t, 0.003 + if k % 2 == 0 { 0.001 } else { -0.001 }).unwrap();
            e.on_odometer(t, 0.0, 0.0).unwrap();
        }
        assert!((e.gyro_bias_rad_s() - 0.003).abs() < 1e-4, "bias {}", e.gyro_bias_rad_s());
        // Still: the heading no longer drifts with the bias.
        let (_, b) = e.belief().unwrap();
        assert!(b.mean.z.abs() < 1e-3, "heading {}", b.mean.z);
    }

    #[test]
    fn odometer_waits_for_its_gyro_samples() {
        let mut e = started();
        e.on_odometer(0, 0.0, 0.0).unwrap();
        e.on_gyro(0, 0.0).unwrap();
        // Odometer at 100 ms arrives before the gyro samples of its interval.
        e.on_odometer(100_000_000, 0.3, 0.3).unwrap();
        assert_eq!(e.belief().unwrap().0, 0, "held until the gyro catches up");
        for k in 1..=10 {
            e.on_gyro(k * 10_000_000, 0.5).unwrap();
        }
        assert_eq!(e.belief().unwrap().0, 100_000_000);
        assert!(e.proprio_state().z > 0.2, "the gyro's turn rate was fused");
    }

    #[test]
    fn bad_samples_are_counted_and_not_fused() {
        let mut e = started();
        e.on_gyro(0, 0.0).unwrap();
        e.on_odometer(0, 0.0, 0.0).unwrap();
        e.on_gyro(10, 0.0).unwrap();
        e.on_odometer(10, 0.1, 0.1).unwrap();
        let before = e.belief();
        assert_eq!(e.on_odometer(20, f64::NAN, 0.1).unwrap_err().reason(), "not_finite");
        assert_eq!(e.on_odometer(20, 9.0, 0.1).unwrap_err().reason(), "out_of_range");
        assert_eq!(e.on_odometer(10, 0.1, 0.1).unwrap_err().reason(), "duplicate");
        assert_eq!(e.on_odometer(5, 0.1, 0.1).unwrap_err().reason(), "out_of_order");
        assert_eq!(e.on_gyro(20, f64::INFINITY).unwrap_err().reason(), "not_finite");
        assert_eq!(e.on_gyro(5, 0.0).unwrap_err().reason(), "out_of_order");
        assert_eq!(e.belief(), before);
        let far = Observation::Position(PositionFix {
            position: Point2::new(50.0, 0.0),
            cov: Matrix2::identity() * 1e-4,
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        assert_eq!(e.apply(10, far).unwrap_err().reason(), "gated");
        assert_eq!(e.apply(10, far).unwrap_err().reason(), "gated");
        assert_eq!(e.counters().gated_in_a_row, 2, "counted in a row");
        let c = e.counters();
        assert_eq!(c.rejected_total(), 8);
        assert_eq!(c.rejected["not_finite"], 2);
        assert_eq!(c.fused, 0);
    }

    #[test]
    fn observations_just_ahead_of_the_odometry_wait_for_it() {
        let mut e = started();
        for k in 0..=10 {
            e.on_gyro(k * 20_000_000, 0.0).unwrap();
            e.on_odometer(k * 20_000_000, 0.5, 0.5).unwrap();
        }
        let fix = Observation::Position(PositionFix {
            position: Point2::new(0.11, 0.0),
            cov: Matrix2::identity() * 1e-4,
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        assert_eq!(e.apply_or_hold(210_000_000, fix), Ok(None), "held: 10 ms past the newest odometry");
        assert_eq!(e.counters().fused, 0);
        // Extrapolated belief for the frame time, from the fused speeds.
        let ahead = e.belief_at(210_000_000).unwrap();
        assert!((ahead.mean.x - e.belief().unwrap().1.mean.x - 0.005).abs() < 1e-3);
        e.on_gyro(220_000_000, 0.0).unwrap();
        e.on_odometer(220_000_000, 0.5, 0.5).unwrap();
        assert_eq!(e.counters().fused, 1, "fused once the state passed it");
        assert!(matches!(e.apply_or_hold(5_000_000_000, fix), Err(Rejection::History(_))), "too far ahead");
    }

    #[test]
    fn observations_need_an_initial_pose_and_must_be_fresh() {
        let mut e = RobotEstimator::new(params());
        let fix = Observation::Position(PositionFix {
            position: Point2::new(0.0, 0.0),
            cov: Matrix2::identity() * 1e-4,
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        assert_eq!(e.apply(0, fix).unwrap_err(), Rejection::NotInitialized);
        let mut e = started();
        for k in 0..=200 {
            e.on_gyro(k * 20_000_000, 0.0).unwrap();
            e.on_odometer(k * 20_000_000, 0.0, 0.0).unwrap();
        }
        assert_eq!(e.apply(1_000_000_000, fix).unwrap_err().reason(), "stale");
        // The robot stood at the origin all along: the fix there has no innovation.
        let cov_before = e.belief().unwrap().1.cov;
        let report = e.apply(3_500_000_000, fix).unwrap();
        assert_eq!(report.dof, 2);
        assert_abs_diff_eq!(report.nis, 0.0, epsilon = 1e-12);
        let (stamp, after) = e.belief().unwrap();
        assert_eq!(stamp, 4_000_000_000);
        assert_abs_diff_eq!(after.mean, Vector3::zeros(), epsilon = 1e-12);
        assert!(after.cov[(0, 0)] < cov_before[(0, 0)] && after.cov[(1, 1)] < cov_before[(1, 1)]);
        assert_eq!(e.counters().fused, 1);
        assert_eq!(e.counters().last_fix_ns, Some(3_500_000_000));
    }
}
