//! How a replay of a recording (`fleetloc replay mcap`) compares with the mission recorded: each
//! replayed track sample against the recorded one at the same instant — bit for bit where the
//! replay reproduced it, else by how far apart the two estimates are.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::TrackSample;
use crate::model::angle::wrap_angle;
use crate::model::stamped::fraction;

/// The replay of one recording, against it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ReplayCheck {
    /// The recording replayed.
    pub recording: String,
    /// How its camera frames were stored (`png` reproduces the detections exactly; `jpeg` does not).
    pub frames: String,
    /// Why the recording ended before its file did (a mission killed mid-run), if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truncated: Option<String>,
    /// Devices configured but not in the recording (the replay ran without them).
    pub missing_devices: Vec<String>,
    /// Recorded messages that did not decode, by topic (left out of the replay).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub skipped_messages: BTreeMap<String, u64>,
    /// Every robot's replayed samples against the recording.
    pub robots: BTreeMap<String, TrackComparison>,
}

impl ReplayCheck {
    /// Whether every replayed sample equals the recorded one bit for bit, and every recorded
    /// one was replayed.
    pub fn reproduced(&self) -> bool {
        !self.robots.is_empty()
            && self.robots.values().all(|r| r.identical == r.replayed && r.replayed == r.recorded)
    }
}

/// One robot's replayed track against its recorded one.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackComparison {
    pub recorded: u64,
    pub replayed: u64,
    /// Replayed samples at an instant the recording has a sample at, with the same AR and BR
    /// beliefs (mean and covariance) bit for bit.
    pub identical: u64,
    /// Replayed samples compared (those inside the recorded track's span).
    pub compared: u64,
    /// The AR estimates' position apart: largest and RMS (m), and the largest heading apart (°).
    pub max_position_m: f64,
    pub rms_position_m: f64,
    pub max_heading_deg: f64,
}

/// Compares each robot's `replayed` samples with its `recorded` ones (both in time order): the
/// recorded AR estimate at a replayed sample's instant is the recorded sample at that instant,
/// or interpolated between the two around it.
pub fn compare(
    recorded: &BTreeMap<String, Vec<TrackSample>>,
    replayed: &BTreeMap<String, Vec<TrackSample>>,
) -> BTreeMap<String, TrackComparison> {
    let none = Vec::new();
    let ids: std::collections::BTreeSet<&String> = recorded.keys().chain(replayed.keys()).collect();
    ids.into_iter()
        .map(|id| {
            let rec = recorded.get(id).unwrap_or(&none);
            let rep = replayed.get(id).unwrap_or(&none);
            (id.clone(), compare_track(rec, rep))
        })
        .collect()
}

fn compare_track(recorded: &[TrackSample], replayed: &[TrackSample]) -> TrackComparison {
    let mut c = TrackComparison {
        recorded: recorded.len() as u64,
        replayed: replayed.len() as u64,
        ..Default::default()
    };
    let mut sum_sq = 0.0;
    for s in replayed {
        let i = recorded.partition_point(|r| r.t_ns <= s.t_ns);
        let Some(a) = i.checked_sub(1).and_then(|j| recorded.get(j)) else { continue };
        let there = if a.t_ns == s.t_ns {
            if a.ar == s.ar && a.br == s.br {
                c.identical += 1;
            }
            a.ar.pose()
        } else {
            let Some(b) = recorded.get(i) else { continue };
            a.ar.pose().lerp(&b.ar.pose(), fraction(s.t_ns, a.t_ns, b.t_ns))
        };
        let here = s.ar.pose();
        let d = here.distance_to(&there);
        c.compared += 1;
        sum_sq += d * d;
        c.max_position_m = c.max_position_m.max(d);
        c.max_heading_deg =
            c.max_heading_deg.max(wrap_angle(here.heading_rad - there.heading_rad).abs().to_degrees());
    }
    if c.compared > 0 {
        c.rms_position_m = (sum_sq / c.compared as f64).sqrt();
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::belief::Belief;
    use crate::model::pose::Pose2;
    use nalgebra::Matrix3;

    fn sample(t_ns: i64, x: f64, heading: f64) -> TrackSample {
        let pose = Pose2::new(x, 0.0, heading);
        TrackSample {
            t_ns,
            path_m: 0.0,
            truth: pose,
            ar: Belief::new(pose, Matrix3::identity() * 1e-4),
            br: None,
        }
    }

    #[test]
    fn the_same_track_is_reproduced() {
        let track = vec![sample(0, 0.0, 0.0), sample(100, 1.0, 0.1)];
        let both = BTreeMap::from([("a".to_owned(), track)]);
        let robots = compare(&both, &both);
        let a = &robots["a"];
        assert_eq!((a.recorded, a.replayed, a.identical, a.compared), (2, 2, 2, 2));
        assert_eq!(a.max_position_m, 0.0);
        let check = ReplayCheck { robots, ..Default::default() };
        assert!(check.reproduced());
    }

    #[test]
    fn a_sample_between_recorded_ones_is_compared_with_their_interpolation() {
        // Recorded: x 0 → 1 m over 100 ns, heading 170° → −170° (across the wrap).
        let recorded = vec![sample(0, 0.0, 170f64.to_radians()), sample(100, 1.0, (-170f64).to_radians())];
        // Replayed at 25 ns: recorded AR there is x 0.25, heading 175°; the replay says 0.35, 180°.
        let replayed = vec![sample(25, 0.35, 180f64.to_radians())];
        let robots = compare(
            &BTreeMap::from([("a".to_owned(), recorded)]),
            &BTreeMap::from([("a".to_owned(), replayed)]),
        );
        let a = &robots["a"];
        assert_eq!((a.identical, a.compared), (0, 1));
        assert!((a.max_position_m - 0.1).abs() < 1e-12, "{}", a.max_position_m);
        assert!((a.rms_position_m - 0.1).abs() < 1e-12);
        assert!((a.max_heading_deg - 5.0).abs() < 1e-9, "{}", a.max_heading_deg);
        assert!(!ReplayCheck { robots, ..Default::default() }.reproduced());
    }

    #[test]
    fn a_covariance_apart_is_not_identical_and_a_missing_robot_is_not_reproduced() {
        let recorded = vec![sample(0, 0.0, 0.0)];
        let mut replayed = recorded.clone();
        replayed[0].ar.cov[(0, 0)] += 1e-12;
        let robots = compare(
            &BTreeMap::from([("a".to_owned(), recorded.clone()), ("b".to_owned(), recorded)]),
            &BTreeMap::from([("a".to_owned(), replayed)]),
        );
        assert_eq!(robots["a"].identical, 0);
        assert_eq!(robots["a"].max_position_m, 0.0);
        assert_eq!((robots["b"].recorded, robots["b"].replayed), (1, 0));
        assert!(!ReplayCheck { robots, ..Default::default() }.reproduced());
    }

    #[test]
    fn samples_outside_the_recorded_span_are_not_compared() {
        let recorded = vec![sample(100, 0.0, 0.0), sample(200, 0.0, 0.0)];
        let replayed = vec![sample(50, 5.0, 0.0), sample(250, 5.0, 0.0)];
        let robots = compare(
            &BTreeMap::from([("a".to_owned(), recorded)]),
            &BTreeMap::from([("a".to_owned(), replayed)]),
        );
        assert_eq!(robots["a"].compared, 0);
    }
}
