//! State history for delayed observations (§IV.B): a bounded record of the filter's steps so that an
//! observation stamped in the past is applied at its stamp and the stored inputs (and any later
//! observations) are re-propagated to now.
//!
//! The paper keeps the state series {X_1 … X_m} and fits the trajectory forward from the observed
//! position; replaying the recorded arc inputs through the same EKF is that fit done exactly.

use std::collections::VecDeque;

use super::belief::Belief;
use super::chi2::Gates;
use super::intersection::{Correlation, SplitBelief};
use super::motion::NoisyArcInput;
use super::observation::{Observation, UpdateError, UpdateReport};
use nalgebra::Matrix3;

/// Why the history refused a step or an observation.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum HistoryError {
    #[error("observation stamped {stamp_ns} ns is older than the history (oldest {oldest_ns} ns)")]
    TooOld { stamp_ns: i64, oldest_ns: i64 },
    #[error("observation stamped {stamp_ns} ns is ahead of the latest state ({latest_ns} ns)")]
    AheadOfState { stamp_ns: i64, latest_ns: i64 },
    #[error("step stamped {stamp_ns} ns does not follow the latest state ({latest_ns} ns)")]
    NotMonotonic { stamp_ns: i64, latest_ns: i64 },
    #[error(transparent)]
    Update(#[from] UpdateError),
}

impl HistoryError {
    /// A short stable name for counting rejections by reason.
    pub fn reason(&self) -> &'static str {
        match self {
            HistoryError::TooOld { .. } => "too_old",
            HistoryError::AheadOfState { .. } => "ahead_of_state",
            HistoryError::NotMonotonic { .. } => "out_of_order",
            HistoryError::Update(e) => e.reason(),
        }
    }
}

/// One step: the motion that led here from the previous entry, the observations fused at this
/// stamp (in the order they were fused), and the belief after both.
#[derive(Debug, Clone, PartialEq)]
struct Entry {
    stamp_ns: i64,
    motion: Option<(NoisyArcInput, Matrix3<f64>)>,
    observations: Vec<Observation>,
    posterior: SplitBelief,
}

/// The filter of one robot with its recent past.
#[derive(Debug, Clone, PartialEq)]
pub struct StateHistory {
    entries: VecDeque<Entry>,
    max_entries: usize,
    gates: Gates,
    correlation: Correlation,
}

impl StateHistory {
    /// Starts at `initial`, valid at `stamp_ns`, keeping at most `max_entries` (≥ 2) steps;
    /// observations are fused as `correlation` says.
    pub fn new(
        stamp_ns: i64,
        initial: SplitBelief,
        max_entries: usize,
        gates: Gates,
        correlation: Correlation,
    ) -> Self {
        let mut entries = VecDeque::with_capacity(max_entries.max(2) + 1);
        entries.push_back(Entry { stamp_ns, motion: None, observations: Vec::new(), posterior: initial });
        Self { entries, max_entries: max_entries.max(2), gates, correlation }
    }

    fn last(&self) -> &Entry {
        // The deque is created with one entry and never drained below one.
        &self.entries[self.entries.len() - 1]
    }

    /// The current belief and its stamp.
    pub fn latest(&self) -> (i64, Belief) {
        let e = self.last();
        (e.stamp_ns, e.posterior.belief)
    }

    /// The current belief with its covariance split into independent and possibly correlated parts.
    pub fn latest_split(&self) -> SplitBelief {
        self.last().posterior
    }

    /// The oldest stamp an observation may still carry.
    pub fn oldest_stamp_ns(&self) -> i64 {
        self.entries[0].stamp_ns
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        false
    }

    /// Advances the filter to `stamp_ns` by one arc step with additive process noise `q_add`.
    pub fn predict(
        &mut self,
        stamp_ns: i64,
        motion: NoisyArcInput,
        q_add: Matrix3<f64>,
    ) -> Result<Belief, HistoryError> {
        let latest_ns = self.last().stamp_ns;
        if stamp_ns <= latest_ns {
            return Err(HistoryError::NotMonotonic { stamp_ns, latest_ns });
        }
        let posterior = self.last().posterior.predict(&motion, &q_add);
        self.entries.push_back(Entry {
            stamp_ns,
            motion: Some((motion, q_add)),
            observations: Vec::new(),
            posterior,
        });
        while self.entries.len() > self.max_entries {
            self.entries.pop_front();
        }
        Ok(posterior.belief)
    }

    /// Index of the entry at or just before `stamp_ns`, and the fraction of the next step that
    /// lies before the stamp (0 when the stamp is exactly on an entry).
    fn locate(&self, stamp_ns: i64) -> Result<(usize, f64), HistoryError> {
        let latest_ns = self.last().stamp_ns;
        if stamp_ns > latest_ns {
            return Err(HistoryError::AheadOfState { stamp_ns, latest_ns });
        }
        let oldest_ns = self.oldest_stamp_ns();
        if stamp_ns < oldest_ns {
            return Err(HistoryError::TooOld { stamp_ns, oldest_ns });
        }
        let i = self.entries.partition_point(|e| e.stamp_ns <= stamp_ns) - 1;
        if self.entries[i].stamp_ns == stamp_ns {
            return Ok((i, 0.0));
        }
        let next = &self.entries[i + 1];
        let span = (next.stamp_ns - self.entries[i].stamp_ns) as f64;
        Ok((i, (stamp_ns - self.entries[i].stamp_ns) as f64 / span))
    }

    /// The motion of entry `k` split at `fraction`: (before, after).
    fn split_motion(
        &self,
        k: usize,
        fraction: f64,
    ) -> ((NoisyArcInput, Matrix3<f64>), (NoisyArcInput, Matrix3<f64>)) {
        let (m, q) = self.entries[k].motion.unwrap_or((
            NoisyArcInput { input: Default::default(), cov: nalgebra::Matrix2::zeros() },
            Matrix3::zeros(),
        ));
        let (a, b) = m.split(fraction);
        ((a, q * fraction), (b, q * (1.0 - fraction)))
    }

    /// The belief at a past stamp (e.g. the leader's pose when a frame was captured).
    pub fn belief_at(&self, stamp_ns: i64) -> Result<Belief, HistoryError> {
        let (i, fraction) = self.locate(stamp_ns)?;
        if fraction == 0.0 {
            return Ok(self.entries[i].posterior.belief);
        }
        let ((m, q), _) = self.split_motion(i + 1, fraction);
        Ok(self.entries[i].posterior.predict(&m, &q).belief)
    }

    /// Fuses `obs`, valid at `stamp_ns`, at its stamp and re-propagates to now. A rejected
    /// observation leaves the history untouched.
    pub fn apply(&mut self, stamp_ns: i64, obs: Observation) -> Result<UpdateReport, HistoryError> {
        let (i, fraction) = self.locate(stamp_ns)?;
        let target = if fraction == 0.0 {
            let (posterior, report) = obs.fuse(&self.entries[i].posterior, &self.gates, self.correlation)?;
            let e = &mut self.entries[i];
            e.observations.push(obs);
            e.posterior = posterior;
            self.replay_from(i + 1);
            return Ok(report);
        } else {
            i + 1
        };
        // The stamp falls inside step `target`: split it there.
        let (before, after) = self.split_motion(target, fraction);
        let prior = self.entries[i].posterior.predict(&before.0, &before.1);
        let (posterior, report) = obs.fuse(&prior, &self.gates, self.correlation)?;
        self.entries[target].motion = Some(after);
        self.entries
            .insert(target, Entry { stamp_ns, motion: Some(before), observations: vec![obs], posterior });
        self.replay_from(target + 1);
        while self.entries.len() > self.max_entries {
            self.entries.pop_front();
        }
        Ok(report)
    }

    /// Recomputes entries `from..` from their predecessors. Observations were gated when first
    /// fused; here they are re-linearized at the new estimate and applied ungated, and one that has
    /// become numerically unusable is dropped.
    fn replay_from(&mut self, from: usize) {
        let open = Gates::open();
        let correlation = self.correlation;
        for k in from.max(1)..self.entries.len() {
            let prev = self.entries[k - 1].posterior;
            let e = &mut self.entries[k];
            let mut belief = match &e.motion {
                Some((m, q)) => prev.predict(m, q),
                None => prev,
            };
            e.observations.retain(|o| match o.fuse(&belief, &open, correlation) {
                Ok((b, _)) => {
                    belief = b;
                    true
                }
                Err(_) => false,
            });
            e.posterior = belief;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::motion::ArcInput;
    use crate::model::observation::{ObservedBy, PositionFix, RangeToPoint};
    use crate::model::pose::Pose2;
    use nalgebra::{Matrix2, Point2, Vector3};
    use proptest::prelude::*;

    const STEP_NS: i64 = 10_000_000;

    fn motion(k: usize) -> NoisyArcInput {
        let t = k as f64 * 0.1;
        NoisyArcInput {
            input: ArcInput { distance_m: 0.005 + 0.001 * t.sin(), turn_rad: 0.01 * t.cos() },
            cov: Matrix2::new(1e-6, 0.0, 0.0, 1e-6),
        }
    }

    fn q() -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(1e-7, 1e-7, 1e-8))
    }

    fn start() -> StateHistory {
        StateHistory::new(
            0,
            SplitBelief::dependent(Belief::new(Pose2::new(1.0, 2.0, 0.3), Matrix3::identity() * 0.01)),
            100,
            Gates::new(0.9999).unwrap(),
            Correlation::SplitCi,
        )
    }

    /// A position fix at even steps; at odd ones a reading by an uncertain observer, whose
    /// reference noise split CI treats as correlated (so delayed fusion is checked for both).
    fn fix(k: usize) -> Observation {
        let position = Point2::new(1.0 + 0.01 * k as f64, 2.0 + 0.004 * k as f64);
        if k.is_multiple_of(2) {
            return Observation::Position(PositionFix::measured(position, Matrix2::identity() * 1e-4));
        }
        let observer = Belief::new(Pose2::new(-1.0, 0.5, 0.2), Matrix3::identity() * 1e-4);
        let (range_m, bearing_rad) = observer.pose().range_bearing_to(&position);
        Observation::ObservedBy(ObservedBy {
            observer,
            range_m,
            bearing_rad,
            cov: Matrix2::identity() * 1e-4,
        })
    }

    fn max_diff(a: &Belief, b: &Belief) -> f64 {
        (a.mean - b.mean).abs().max().max((a.cov - b.cov).abs().max())
    }

    proptest! {
        /// §IV.B: observations delivered late (and out of order) give the same estimate as the same
        /// data fed in order.
        #[test]
        fn delayed_equals_in_order(obs_steps in prop::collection::btree_set(1usize..60, 1..6), delays in prop::collection::vec(0usize..30, 6)) {
            let n = 60;
            let open = |h: StateHistory| StateHistory { gates: Gates::open(), ..h };
            let mut in_order = open(start());
            for k in 1..=n {
                in_order.predict(k as i64 * STEP_NS, motion(k), q()).unwrap();
                if obs_steps.contains(&k) {
                    in_order.apply(k as i64 * STEP_NS, fix(k)).unwrap();
                }
            }
            // Delayed: each observation arrives `delay` steps after its stamp (by the end at the latest).
            let mut arrivals: Vec<(usize, usize)> = obs_steps.iter().zip(&delays).map(|(s, d)| ((s + d).min(n), *s)).collect();
            arrivals.sort();
            let mut delayed = open(start());
            let mut next = 0;
            for k in 1..=n {
                delayed.predict(k as i64 * STEP_NS, motion(k), q()).unwrap();
                while next < arrivals.len() && arrivals[next].0 == k {
                    let s = arrivals[next].1;
                    delayed.apply(s as i64 * STEP_NS, fix(s)).unwrap();
                    next += 1;
                }
            }
            prop_assert!(max_diff(&in_order.latest().1, &delayed.latest().1) < 1e-9);
            let independent = |h: &StateHistory| h.latest_split().independent;
            prop_assert!((independent(&in_order) - independent(&delayed)).abs().max() < 1e-9);
        }
    }

    #[test]
    fn observation_inside_a_step_splits_it() {
        // In order: the observation's stamp is a step boundary of its own.
        let mut in_order = start();
        in_order.predict(STEP_NS, motion(1).split(0.25).0, q() * 0.25).unwrap();
        in_order.apply(STEP_NS, fix(3)).unwrap();
        in_order.predict(4 * STEP_NS, motion(1).split(0.25).1, q() * 0.75).unwrap();
        // Delayed: one whole step, then the observation at a quarter of it.
        let mut delayed = start();
        delayed.predict(4 * STEP_NS, motion(1), q()).unwrap();
        delayed.apply(STEP_NS, fix(3)).unwrap();
        assert!(max_diff(&in_order.latest().1, &delayed.latest().1) < 1e-12);
        assert_eq!(delayed.len(), 3);
    }

    #[test]
    fn compensation_beats_applying_late_at_now() {
        // A robot drives straight along +x at 0.5 m/s; at t = 1 s it is observed at its true
        // position, and the observation arrives 0.2 s later. Its odometry reads 10 % short.
        let truth_at = |t: f64| 0.5 * t;
        let mk = |_| NoisyArcInput {
            input: ArcInput { distance_m: 0.9 * 0.5 * 0.01, turn_rad: 0.0 },
            cov: Matrix2::new(1e-8, 0.0, 0.0, 1e-10),
        };
        let init =
            Belief::new(Pose2::new(0.0, 0.0, 0.0), Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, 1e-8)));
        let qq = Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, 1e-9));
        let mut compensated =
            StateHistory::new(0, SplitBelief::dependent(init), 200, Gates::open(), Correlation::SplitCi);
        let mut naive = compensated.clone();
        for k in 1..=120 {
            compensated.predict(k * STEP_NS, mk(k), qq).unwrap();
            naive.predict(k * STEP_NS, mk(k), qq).unwrap();
        }
        let obs = Observation::Position(PositionFix {
            position: Point2::new(truth_at(1.0), 0.0),
            cov: Matrix2::identity() * 1e-6,
            reference_cov: nalgebra::Matrix2::zeros(),
        });
        compensated.apply(100 * STEP_NS, obs).unwrap();
        naive.apply(120 * STEP_NS, obs).unwrap();
        let err = |h: &StateHistory| (h.latest().1.mean.x - truth_at(1.2)).abs();
        assert!(err(&compensated) < 0.012, "compensated {}", err(&compensated));
        assert!(err(&naive) > 0.08, "naive {}", err(&naive));
    }

    #[test]
    fn refuses_stale_future_and_out_of_order() {
        let mut h = StateHistory::new(
            0,
            SplitBelief::dependent(Belief::new(Pose2::identity(), Matrix3::identity())),
            5,
            Gates::open(),
            Correlation::SplitCi,
        );
        for k in 1..=10 {
            h.predict(k * STEP_NS, motion(k as usize), q()).unwrap();
        }
        assert_eq!(h.len(), 5);
        let before = h.clone();
        assert!(matches!(h.apply(STEP_NS, fix(0)), Err(HistoryError::TooOld { .. })));
        assert!(matches!(h.apply(11 * STEP_NS, fix(0)), Err(HistoryError::AheadOfState { .. })));
        assert!(matches!(h.predict(10 * STEP_NS, motion(0), q()), Err(HistoryError::NotMonotonic { .. })));
        let on_top = Observation::Range(RangeToPoint {
            point: Point2::from(h.latest().1.mean.xy()),
            point_cov: Matrix2::zeros(),
            range_m: 1.0,
            range_var_m2: 1e-4,
            estimated_var_m2: 0.0,
        });
        assert_eq!(h.apply(10 * STEP_NS, on_top).unwrap_err().reason(), "degenerate");
        assert_eq!(h, before, "rejections leave the history as it was");
        // Between stamps: the belief of an in-order history that stopped half-way through step 9.
        let mut oracle = StateHistory::new(
            0,
            SplitBelief::dependent(Belief::new(Pose2::identity(), Matrix3::identity())),
            20,
            Gates::open(),
            Correlation::SplitCi,
        );
        for k in 1..=8 {
            oracle.predict(k * STEP_NS, motion(k as usize), q()).unwrap();
        }
        let at_8 = oracle.latest().1;
        oracle.predict(8 * STEP_NS + STEP_NS / 2, motion(9).split(0.5).0, q() * 0.5).unwrap();
        assert!(max_diff(&h.belief_at(8 * STEP_NS + STEP_NS / 2).unwrap(), &oracle.latest().1) < 1e-12);
        assert!(max_diff(&h.belief_at(8 * STEP_NS).unwrap(), &at_8) < 1e-12);
        assert_ne!(at_8, oracle.latest().1, "the half step moved it");
    }
}
