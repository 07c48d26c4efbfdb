//! Why a robot was never localized, told from what the leader's camera pipeline made of each
//! target: for the report's `not_localized_because` and the warning when the run starts without it.

use std::collections::BTreeMap;

use super::TargetTally;
use crate::model::fusion::FusionReject;

/// What the leader's camera pipeline made of every configured landmark and member's column
/// (detected or not: a target never detected has a tally of zeros), and the landmark fixes that
/// failed. A robot's "why not localized" is read from here, in the report and at the start of the
/// run alike.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraTallies {
    pub landmarks: BTreeMap<String, TargetTally>,
    pub members: BTreeMap<String, TargetTally>,
    /// Fixes from landmark sightings that failed, by reason.
    pub fix_failures: BTreeMap<String, u64>,
}

/// The rejections of a landmark fix (as a whole, not of one detection).
const LANDMARK_FIX_FAILURES: [FusionReject; 2] =
    [FusionReject::InconsistentLandmarkFix, FusionReject::LandmarkFixFailed];

impl CameraTallies {
    /// The tallies, with the fix failures picked out of the fusion's rejections (by reason).
    pub fn new<'a>(
        landmarks: BTreeMap<String, TargetTally>,
        members: BTreeMap<String, TargetTally>,
        rejected: impl IntoIterator<Item = (&'a str, u64)>,
    ) -> Self {
        let fix_failures = rejected
            .into_iter()
            .filter(|(k, _)| LANDMARK_FIX_FAILURES.iter().any(|f| f.as_str() == *k))
            .map(|(k, v)| (k.to_owned(), v))
            .collect();
        CameraTallies { landmarks, members, fix_failures }
    }
}

/// Why a robot has no estimate: for the leader, what the camera made of each landmark; for a
/// member, of its column.
pub fn why_not_localized(camera: Option<&CameraTallies>, id: &str, leader: bool) -> String {
    match (camera, leader) {
        (Some(c), true) => why_leader_not_localized(&c.landmarks, &c.fix_failures),
        (None, true) => why_leader_not_localized(&BTreeMap::new(), &BTreeMap::new()),
        (c, false) => {
            why_member_not_localized(c.map(|c| c.members.get(id).cloned().unwrap_or_default()).as_ref())
        }
    }
}

/// "×3 no laser range, ×1 occluded by member": a tally's rejections, most frequent first.
fn reasons(rejected: &BTreeMap<String, u64>) -> String {
    let mut v: Vec<(&String, &u64)> = rejected.iter().collect();
    v.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    v.iter().map(|(k, n)| format!("{} ×{n}", k.replace('_', " "))).collect::<Vec<_>>().join(", ")
}

/// Why the leader never had a landmark fix, from what its camera made of each landmark and the
/// fixes tried from their sightings that failed (`fix_failures`, by reason).
pub(super) fn why_leader_not_localized(
    landmarks: &BTreeMap<String, TargetTally>,
    fix_failures: &BTreeMap<String, u64>,
) -> String {
    if landmarks.is_empty() {
        return "no landmark fix: the leader's camera pipeline reported no landmark".into();
    }
    if landmarks.values().all(|t| t.used > 0) && !fix_failures.is_empty() {
        return format!(
            "no landmark fix: every landmark sighted, every fix failed ({})",
            reasons(fix_failures)
        );
    }
    let each: Vec<String> = landmarks
        .iter()
        .map(|(id, t)| match (t.detected, t.used) {
            (0, _) => format!("landmark {id} never detected (out of view, hidden, or its colour not found)"),
            (n, 0) => format!("landmark {id} detected {n} times, never ranged ({})", reasons(&t.rejected)),
            (_, u) if t.rejected.is_empty() => format!("landmark {id} sighted {u} times"),
            (_, u) => format!("landmark {id} sighted {u} times (also rejected: {})", reasons(&t.rejected)),
        })
        .collect();
    format!("no landmark fix: {}", each.join("; "))
}

/// Why a member never had an estimate, from what the leader's camera made of its column.
pub(super) fn why_member_not_localized(sightings: Option<&TargetTally>) -> String {
    match sightings {
        None => "not observed: no camera pipeline observes it".into(),
        Some(t) if t.detected == 0 => {
            "never detected by the leader's camera (out of view, hidden, or its colour not found)".into()
        }
        Some(t) if t.used == 0 => {
            format!("detected {} times, no detection usable ({})", t.detected, reasons(&t.rejected))
        }
        Some(t) => format!("fixed {} times by the leader, but its agent reported no pose (link?)", t.used),
    }
}
