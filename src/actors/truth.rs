//! Where a mission's robots really were, for scoring and the dashboard's error plots: the
//! simulated world, or — for a replay of a recording — the recording's track samples. Nothing of
//! it reaches an estimator.

use std::collections::BTreeMap;
use std::sync::Arc;

use super::telemetry::TruthFn;
use crate::drivers::recorded::playback::Recording;
use crate::drivers::sim::drivers::SimHandle;
use crate::report::{EstimateSample, TrackSample};

#[derive(Clone)]
pub enum GroundTruth {
    World(SimHandle),
    Recorded(Arc<Recording>),
}

impl GroundTruth {
    /// The truth of a robot at a stamp of its own clock, for the telemetry hub.
    pub fn truth_fn(&self) -> TruthFn {
        match self {
            GroundTruth::World(sim) => {
                let sim = sim.clone();
                Arc::new(move |robot, stamp_ns| {
                    let world = sim.lock();
                    let i = world.robots().iter().position(|r| r.id == robot)?;
                    let t = world.truth_at(i, world.robots()[i].clock_to_sim_ns(stamp_ns))?;
                    Some([t.x_m, t.y_m, t.heading_rad])
                })
            }
            GroundTruth::Recorded(recording) => {
                let recording = recording.clone();
                Arc::new(move |robot, stamp_ns| {
                    let t = recording.truth_at(robot, stamp_ns)?.truth;
                    Some([t.x_m, t.y_m, t.heading_rad])
                })
            }
        }
    }

    /// Each robot's estimate on the `board` against the truth at the estimate's own time (the
    /// mission's clock, `t_ns`); robots without an estimate or a truth then are left out.
    pub fn track_samples(&self, board: &BTreeMap<String, EstimateSample>) -> Vec<(String, i64, TrackSample)> {
        let mut samples = Vec::new();
        match self {
            GroundTruth::World(sim) => {
                let world = sim.lock();
                for (i, r) in world.robots().iter().enumerate() {
                    let Some(entry) = board.get(&r.id) else { continue };
                    let t_ns = r.clock_to_sim_ns(entry.stamp_ns);
                    let Some(truth) = world.truth_at(i, t_ns) else { continue };
                    let sample = TrackSample {
                        t_ns,
                        path_m: world.path_length_m(i),
                        truth,
                        ar: entry.ar,
                        br: entry.br,
                    };
                    samples.push((r.id.clone(), entry.stamp_ns, sample));
                }
            }
            GroundTruth::Recorded(recording) => {
                for (id, entry) in board {
                    let Some(recorded) = recording.truth_at(id, entry.stamp_ns) else { continue };
                    let sample = TrackSample { ar: entry.ar, br: entry.br, ..recorded };
                    samples.push((id.clone(), entry.stamp_ns, sample));
                }
            }
        }
        samples
    }

    /// Holds the simulated robots still until `t_ns` (the initialization phase); a recording's
    /// robots did what they did.
    pub fn hold_until(&self, t_ns: i64) {
        if let GroundTruth::World(sim) = self {
            sim.lock().hold_until(t_ns);
        }
    }

    pub fn world(&self) -> Option<&SimHandle> {
        match self {
            GroundTruth::World(sim) => Some(sim),
            GroundTruth::Recorded(_) => None,
        }
    }
}
