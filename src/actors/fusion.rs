//! The fusion actor: the paper's laser–vision fusion (§II, §III.C.2). A detection gives a target's
//! bearing at the frame's capture time; the laser scans around that time give its range along it;
//! with the leader's own estimate at that time this becomes an observation — of the leader, for a
//! landmark (eqs. 6–7), or of a member, sent through its proxy. During initialization the leader
//! fixes itself from both landmarks (law of cosines) and gives each member its position. It also
//! steers the camera (gaze).

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Matrix2, Point2};
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};

use super::blockage::ResolverMsg;
use super::detector::DetectionBatch;
use super::member::{MemberEstimate, ProxyMsg};
use super::robot::RobotMsg;
use super::{ActorResult, Timebase};
use crate::drivers::{LaserSample, PanCommand};
use crate::model::belief::Belief;
use crate::model::camera::range_from_angular_width;
use crate::model::gaze::{candidate, choose_pan, overdue_s, pan_command, sweep_pan, GazeCandidate};
use crate::model::laser::{cartesian_to_polar, detection_deviation_rad, locate_target, LaserSpec};
use crate::model::observation::{Observation, ObservedBy, RangeBearingToPoint};
use crate::model::pose::Pose2;
use crate::model::relation::{fix_from_landmarks, member_position, Sighting};
use crate::vision::detect::TargetId;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Robots still: the leader fixes itself from both landmarks, members get position fixes.
    Init,
    /// Robots moving: landmark and member observations through the EKFs.
    Run,
}

#[cfg(test)]
mod tests {
    use super::consistent_with_vision;

    #[test]
    fn laser_vision_consistency() {
        // A 0.1 m-radius column spanning 2.86° is 4 m away.
        let alpha = 2.0 * (0.1f64 / 4.0).asin();
        assert!(consistent_with_vision(4.0, 0.1, alpha));
        assert!(consistent_with_vision(4.6, 0.1, alpha));
        // The laser hit a robot 1.1 m away in front of it.
        assert!(!consistent_with_vision(1.1, 0.1, alpha));
        assert!(!consistent_with_vision(4.0, 0.1, 0.0));
    }
}

pub struct FusionArgs {
    pub leader: ActorRef<RobotMsg>,
    pub proxies: BTreeMap<String, ActorRef<ProxyMsg>>,
    pub resolver: Option<ActorRef<ResolverMsg>>,
    pub timebase: Timebase,
    pub laser: LaserSpec,
    pub laser_mount: Pose2,
    pub camera_mount: Pose2,
    pub camera_half_view_rad: f64,
    pub pan_limits: (f64, f64),
    pub pan_command: PanCommand,
    /// Landmarks in the world frame: position and column radius.
    pub landmarks: BTreeMap<String, (Point2<f64>, f64)>,
    /// LM_A and LM_B.
    pub frame_landmarks: [String; 2],
    /// Members' body radii (what the laser sees of them).
    pub members: BTreeMap<String, f64>,
    /// Where each member should be at the start (the mission plan), to look for it before it has
    /// an estimate of its own.
    pub planned_members: BTreeMap<String, Point2<f64>>,
    /// Radius of each member's coloured column (what the camera sees of it).
    pub member_columns: BTreeMap<String, f64>,
    /// The fastest a target moves (for the §IV.A worst-case deviation of a slow detection).
    pub max_target_speed_mps: f64,
    /// Largest disagreement between the headings implied by the two landmarks for a fix.
    pub max_fix_disagreement_rad: f64,
    pub range_sigma_m: f64,
    pub bearing_sigma_rad: f64,
    pub gaze_every_ns: i64,
    /// Counted by the laser's sink and the detector as they cast here.
    pub backlog: super::Backlog,
}

/// Counts of detections that did not become observations, by reason.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FusionStats {
    pub observations: u64,
    pub rejected: BTreeMap<&'static str, u64>,
    /// §IV.A: member observations whose worst-case deviation atan(v·t/D) for the detection time t
    /// exceeded the member's angular half-width. They are still fused: the range is read from the
    /// scans around the capture time, not after the detection, so the deviation is what a reading
    /// at the end of the detection would have risked.
    pub deviation_exceeds_half_width: u64,
    pub max_deviation_rad: f64,
}

pub enum FusionMsg {
    Laser(Vec<LaserSample>),
    Detections(DetectionBatch),
    MemberEstimate(MemberEstimate),
    SetPhase(Phase),
    GazeTick,
    Stats(RpcReplyPort<FusionStats>),
}

pub struct FusionActor;

pub struct FusionState {
    args: FusionArgs,
    phase: Phase,
    scans: VecDeque<LaserSample>,
    pending: VecDeque<DetectionBatch>,
    members: BTreeMap<String, MemberEstimate>,
    last_seen: BTreeMap<TargetId, i64>,
    sightings: BTreeMap<String, (i64, Sighting)>,
    leader_fixed: bool,
    sweep_step: u64,
    last_gaze_ns: i64,
    stats: FusionStats,
    timer: tokio::task::JoinHandle<()>,
}

/// How long a detection may wait for the scan after its capture time.
const SCAN_WAIT_NS: i64 = 250_000_000;
/// Scans further than this from a frame are not used for it.
const MAX_SCAN_GAP_NS: i64 = 150_000_000;
/// How long the camera holds a view before the gaze picks the next one.
const GAZE_DWELL_NS: i64 = 600_000_000;
/// Range noise added for the target's shape (the disc model of a body is approximate).
const SHAPE_SIGMA_M: f64 = 0.01;

/// The range a column's angular width implies, and how far from it a true range can be (an
/// anti-aliased, noisy edge is a fraction of a pixel off: several per cent of a far column's width).
fn vision_range(column_radius_m: f64, angular_width_rad: f64) -> Option<(f64, f64)> {
    range_from_angular_width(column_radius_m, angular_width_rad).map(|d| (d, 0.35 * d + 0.15))
}

/// Whether the laser's range agrees with the range the column's angular width implies: a laser
/// return off another object — a member standing in front of a landmark, say — does not.
fn consistent_with_vision(laser_range_m: f64, column_radius_m: f64, angular_width_rad: f64) -> bool {
    vision_range(column_radius_m, angular_width_rad).is_some_and(|(d, tol)| (laser_range_m - d).abs() <= tol)
}

/// Where to look in the scan: the estimate's prediction (tolerance: the target's size plus three
/// σ of the estimates), or else along the camera ray at the range the column's width gives.
fn prior(
    predicted: Option<(Point2<f64>, f64)>,
    camera: &Point2<f64>,
    bearing_rad: f64,
    vision: Option<(f64, f64)>,
) -> Option<(Point2<f64>, f64)> {
    predicted.or_else(|| {
        vision
            .map(|(d, tol)| (camera + nalgebra::Vector2::new(bearing_rad.cos(), bearing_rad.sin()) * d, tol))
    })
}

impl FusionState {
    fn reject(&mut self, reason: &'static str) {
        *self.stats.rejected.entry(reason).or_default() += 1;
    }

    /// The scans just before and after `stamp_ns` (or the nearest one), within reach of it.
    fn scans_around(&self, stamp_ns: i64) -> Vec<&LaserSample> {
        let i = self.scans.partition_point(|s| s.stamp_ns <= stamp_ns);
        let before = i.checked_sub(1).and_then(|j| self.scans.get(j));
        let after = self.scans.get(i);
        [before, after]
            .into_iter()
            .flatten()
            .filter(|s| (s.stamp_ns - stamp_ns).abs() <= MAX_SCAN_GAP_NS)
            .collect()
    }

    /// The target's position in the robot frame at the frame's capture time `stamp_ns`.
    ///
    /// The scans were taken a little before and after the frame, while the robot moved: each scan
    /// is read in its own robot frame, with the camera ray carried into that frame by the robot's
    /// motion between the two times (from the leader's state history), and the results are carried
    /// back to the capture time and interpolated. `motion(t)` gives the robot frame at `t` expressed
    /// in the frame at the capture time (identity when the robot stands still or is not fixed).
    async fn locate(
        &self,
        stamp_ns: i64,
        bearing: f64,
        width: f64,
        expected: Option<(Point2<f64>, f64)>,
    ) -> Option<Point2<f64>> {
        let camera = self.args.camera_mount.position();
        let at_capture = match ractor::call!(self.args.leader, RobotMsg::BeliefAt, stamp_ns) {
            Ok(Ok(b)) => Some(b.pose()),
            _ => None,
        };
        let mut located = Vec::new();
        for scan in self.scans_around(stamp_ns) {
            // capture frame → scan frame
            let scan_from_capture =
                match (at_capture, ractor::call!(self.args.leader, RobotMsg::BeliefAt, scan.stamp_ns)) {
                    (Some(c), Ok(Ok(b))) => b.pose().inverse().compose(&c),
                    _ => Pose2::identity(),
                };
            let cam = scan_from_capture.transform_point(&camera);
            let b = scan_from_capture.heading_rad + bearing;
            let exp = expected.map(|(p, t)| (scan_from_capture.transform_point(&p), t));
            if let Ok(p) =
                locate_target(&self.args.laser, &scan.scan, &self.args.laser_mount, &cam, b, width, exp)
            {
                located.push((scan.stamp_ns, scan_from_capture.inverse().transform_point(&p)));
            }
        }
        match located.as_slice() {
            [] => None,
            [(_, p)] => Some(*p),
            [(ta, pa), (tb, pb), ..] => {
                let f = (stamp_ns - ta) as f64 / (tb - ta).max(1) as f64;
                Some(pa + (pb - pa) * f.clamp(0.0, 1.0))
            }
        }
    }

    fn measurement_cov(&self) -> Matrix2<f64> {
        let r = self.args.range_sigma_m.powi(2) + SHAPE_SIGMA_M.powi(2);
        Matrix2::new(r, 0.0, 0.0, self.args.bearing_sigma_rad.powi(2))
    }

    async fn process(&mut self, batch: DetectionBatch) {
        let t = batch.stamp_ns;
        let leader: Option<Belief> = match ractor::call!(self.args.leader, RobotMsg::BeliefAt, t) {
            Ok(Ok(b)) => Some(b),
            _ => None,
        };
        let cov = self.measurement_cov();
        // Columns the camera saw behind another member's: evidence of a blocked line of sight.
        if let Some(resolver) = &self.args.resolver {
            for (hidden, by) in &batch.occluded {
                if let (TargetId::Member(hidden), TargetId::Member(by)) = (hidden, by) {
                    let _ = resolver.cast(ResolverMsg::SeenBehind {
                        hidden: hidden.clone(),
                        by: by.clone(),
                        stamp_ns: t,
                    });
                }
            }
        }
        let detection_s = batch.detection_ns as f64 * 1e-9;
        for d in batch.detections {
            if d.truncated {
                self.reject("cut_by_image_border");
                continue;
            }
            match &d.target {
                TargetId::Landmark(id) => {
                    let Some(&(point, radius)) = self.args.landmarks.get(id) else { continue };
                    let predicted = leader.map(|b| {
                        let sigma = b.position_cov().trace().sqrt()
                            + b.cov[(2, 2)].sqrt() * (point - b.pose().position()).norm();
                        (b.pose().inverse().transform_point(&point), 2.0 * radius + 3.0 * sigma)
                    });
                    let camera = self.args.camera_mount.position();
                    let vision = vision_range(radius, d.angular_width_rad);
                    let expected = prior(predicted, &camera, d.bearing_rad, vision);
                    let Some(p) = self.locate(t, d.bearing_rad, 2.0 * radius, expected).await else {
                        tracing::debug!(landmark = %id, bearing_deg = d.bearing_rad.to_degrees(), ?expected, "no laser range for a landmark");
                        self.reject("no_laser_range");
                        continue;
                    };
                    let (range_m, bearing_rad) = cartesian_to_polar(&p);
                    if !consistent_with_vision(range_m, radius, d.angular_width_rad) {
                        self.reject("laser_vision_mismatch");
                        continue;
                    }
                    self.last_seen.insert(d.target.clone(), t);
                    tracing::debug!(landmark = %id, t, range_m, bearing_deg = bearing_rad.to_degrees(), cam_deg = d.bearing_rad.to_degrees(), "landmark sighting");
                    if !self.leader_fixed {
                        self.sightings.insert(
                            id.clone(),
                            (
                                t,
                                Sighting {
                                    range_m,
                                    bearing_rad,
                                    range_var_m2: cov[(0, 0)],
                                    bearing_var_rad2: cov[(1, 1)],
                                },
                            ),
                        );
                        self.try_landmark_fix().await;
                        continue;
                    }
                    let obs = Observation::RangeBearing(RangeBearingToPoint {
                        point,
                        point_cov: Matrix2::zeros(),
                        range_m,
                        bearing_rad,
                        cov,
                    });
                    let _ = self.args.leader.cast(RobotMsg::Observe { stamp_ns: t, obs, kind: "landmark" });
                    self.stats.observations += 1;
                }
                TargetId::Member(id) => {
                    let Some(leader) = leader else {
                        self.reject("leader_not_fixed");
                        continue;
                    };
                    let (Some(&radius), Some(proxy)) = (self.args.members.get(id), self.args.proxies.get(id))
                    else {
                        continue;
                    };
                    let predicted = self.members.get(id).map(|m| {
                        let sigma = (m.belief.position_cov().trace() + leader.position_cov().trace()).sqrt();
                        (
                            leader.pose().inverse().transform_point(&m.belief.pose().position()),
                            2.0 * radius + 0.2 + 3.0 * sigma,
                        )
                    });
                    let column = self.args.member_columns.get(id).copied().unwrap_or(radius);
                    let camera = self.args.camera_mount.position();
                    let vision = vision_range(column, d.angular_width_rad);
                    let expected = prior(predicted, &camera, d.bearing_rad, vision);
                    let Some(p) = self.locate(t, d.bearing_rad, 2.0 * radius, expected).await else {
                        self.reject("no_laser_range");
                        continue;
                    };
                    let (range_m, bearing_rad) = cartesian_to_polar(&p);
                    if !consistent_with_vision(range_m, column, d.angular_width_rad) {
                        self.reject("laser_vision_mismatch");
                        continue;
                    }
                    // A range that lands on another member's body is that member's (§IV.C: the
                    // camera still sees the column above it, the laser does not see behind it).
                    let p_world = leader.pose().transform_point(&p);
                    let occluded = self.members.values().any(|m| {
                        m.id != *id
                            && self
                                .args
                                .members
                                .get(&m.id)
                                .is_some_and(|r| (m.belief.pose().position() - p_world).norm() < r + 0.1)
                    });
                    if occluded {
                        self.reject("occluded_by_member");
                        continue;
                    }
                    // Before a member has an estimate, a range that fits another member's planned
                    // place better than its own is that other member, seen in its stead.
                    if !self.members.contains_key(id) && !self.fits_plan(id, &p_world) {
                        self.reject("fits_another_member");
                        continue;
                    }
                    let deviation =
                        detection_deviation_rad(self.args.max_target_speed_mps, detection_s, range_m);
                    self.stats.max_deviation_rad = self.stats.max_deviation_rad.max(deviation);
                    if deviation > (radius / range_m).atan() {
                        self.stats.deviation_exceeds_half_width += 1;
                    }
                    self.last_seen.insert(d.target.clone(), t);
                    if let Some(resolver) = &self.args.resolver {
                        let _ =
                            resolver.cast(ResolverMsg::Ranged { member: id.clone(), range_m, stamp_ns: t });
                    }
                    // A member without an estimate yet (hidden during initialization, say) is
                    // initialized from this fix whenever it comes.
                    let sent = if self.phase == Phase::Init || !self.members.contains_key(id) {
                        let heading_hint = (self.phase == Phase::Run).then_some(leader.mean.z);
                        match member_position(&leader, range_m, bearing_rad, &cov) {
                            Ok(fix) => proxy.cast(ProxyMsg::Init { stamp_ns: t, fix, heading_hint }).is_ok(),
                            Err(_) => false,
                        }
                    } else {
                        let obs = Observation::ObservedBy(ObservedBy {
                            observer: leader,
                            range_m,
                            bearing_rad,
                            cov,
                        });
                        proxy.cast(ProxyMsg::Observe { stamp_ns: t, obs }).is_ok()
                    };
                    if sent {
                        self.stats.observations += 1;
                    }
                }
            }
        }
    }

    /// Whether `p` (world frame) is nearer member `id`'s planned place than any other member's.
    fn fits_plan(&self, id: &str, p: &Point2<f64>) -> bool {
        let Some(own) = self.args.planned_members.get(id) else { return true };
        let d_own = (own - p).norm();
        self.args.planned_members.iter().all(|(other, q)| other == id || (q - p).norm() > d_own)
    }

    /// §III.C.2b: both landmarks sighted (the robot is still) → the leader's pose.
    async fn try_landmark_fix(&mut self) {
        let [a, b] = &self.args.frame_landmarks;
        let (Some((ta, sa)), Some((tb, sb))) = (self.sightings.get(a), self.sightings.get(b)) else { return };
        let (Some((pa, _)), Some((pb, _))) = (self.args.landmarks.get(a), self.args.landmarks.get(b)) else {
            return;
        };
        let d_ab = (pb - pa).norm();
        tracing::debug!(?sa, ?sb, d_ab, "landmark fix from sightings");
        match fix_from_landmarks(d_ab, sa, sb) {
            Ok(fix) if fix.heading_disagreement_rad.abs() > self.args.max_fix_disagreement_rad => {
                tracing::warn!(
                    disagreement_deg = fix.heading_disagreement_rad.to_degrees(),
                    "landmark sightings disagree; waiting for new ones"
                );
                self.reject("inconsistent_landmark_fix");
                self.sightings.clear();
            }
            Ok(fix) => {
                let stamp_ns = (*ta).max(*tb);
                let _ = self.args.leader.cast(RobotMsg::Initialize { stamp_ns, belief: fix.belief });
                self.leader_fixed = true;
            }
            Err(e) => {
                tracing::warn!(%e, "landmark fix failed; waiting for new sightings");
                self.reject("landmark_fix_failed");
                self.sightings.clear();
            }
        }
    }

    async fn gaze(&mut self) {
        let now = self.args.timebase.now_ns();
        // Hold each view long enough to arrive and take a few still frames.
        if now - self.last_gaze_ns < GAZE_DWELL_NS {
            return;
        }
        self.last_gaze_ns = now;
        let mount = self.args.camera_mount;
        let leader = match ractor::call!(self.args.leader, RobotMsg::Current) {
            Ok(Some((_, b))) => Some(b),
            _ => None,
        };
        let half = self.args.camera_half_view_rad;
        let laser_half = 0.5 * self.args.laser.fov_rad;
        let chosen = leader.and_then(|b| {
            let robot_from_world = b.pose().inverse();
            let laser = self.args.laser_mount;
            let overdue = |id: TargetId| overdue_s(now, self.last_seen.get(&id).copied());
            let mut candidates: Vec<GazeCandidate> = self
                .args
                .landmarks
                .iter()
                .map(|(id, (p, _))| {
                    candidate(&robot_from_world, &mount, &laser, p, overdue(TargetId::Landmark(id.clone())))
                })
                .collect();
            for (id, planned) in &self.args.planned_members {
                let position = self.members.get(id).map_or(*planned, |m| m.belief.pose().position());
                let overdue_s = overdue(TargetId::Member(id.clone()));
                candidates.push(candidate(&robot_from_world, &mount, &laser, &position, overdue_s));
            }
            choose_pan(&candidates, 0.8 * half, laser_half, self.args.pan_limits)
        });
        let pan = match chosen {
            Some(p) => p,
            // No estimate of the leader, or no target in the laser's field: sweep.
            None => {
                self.sweep_step += 1;
                sweep_pan(self.sweep_step, half, laser_half)
            }
        };
        *crate::sync::lock(&self.args.pan_command) = Some(pan_command(pan, mount.heading_rad));
    }
}

impl Actor for FusionActor {
    type Msg = FusionMsg;
    type State = FusionState;
    type Arguments = FusionArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<FusionMsg>,
        args: FusionArgs,
    ) -> Result<FusionState, ActorProcessingErr> {
        let timer = myself.send_interval(args.timebase.real(args.gaze_every_ns), || FusionMsg::GazeTick);
        Ok(FusionState {
            args,
            phase: Phase::Init,
            scans: VecDeque::new(),
            pending: VecDeque::new(),
            members: BTreeMap::new(),
            last_seen: BTreeMap::new(),
            sightings: BTreeMap::new(),
            leader_fixed: false,
            sweep_step: 0,
            last_gaze_ns: i64::MIN / 2,
            stats: FusionStats::default(),
            timer,
        })
    }

    async fn post_stop(&self, _: ActorRef<FusionMsg>, state: &mut FusionState) -> ActorResult {
        state.timer.abort();
        Ok(())
    }

    async fn handle(&self, _: ActorRef<FusionMsg>, msg: FusionMsg, state: &mut FusionState) -> ActorResult {
        match msg {
            FusionMsg::Laser(scans) => {
                state.args.backlog.handled();
                for s in scans {
                    if s.scan.ranges_m.len() != state.args.laser.beams {
                        state.reject("malformed_scan");
                        continue;
                    }
                    if state.scans.back().is_some_and(|b| s.stamp_ns <= b.stamp_ns) {
                        state.reject("scan_out_of_order");
                        continue;
                    }
                    state.scans.push_back(s);
                }
                while state.scans.len() > 40 {
                    state.scans.pop_front();
                }
            }
            FusionMsg::Detections(batch) => {
                state.args.backlog.handled();
                state.pending.push_back(batch)
            }
            FusionMsg::MemberEstimate(m) => {
                state.members.insert(m.id.clone(), m);
            }
            FusionMsg::SetPhase(p) => state.phase = p,
            FusionMsg::GazeTick => state.gaze().await,
            FusionMsg::Stats(reply) => {
                let _ = reply.send(state.stats.clone());
            }
        }
        // Detections wait for the scan that follows their capture time (or give up waiting).
        let latest_scan = state.scans.back().map_or(i64::MIN, |s| s.stamp_ns);
        let now = state.args.timebase.now_ns();
        while let Some(b) = state.pending.front() {
            if latest_scan >= b.stamp_ns || now - b.stamp_ns > SCAN_WAIT_NS {
                if let Some(batch) = state.pending.pop_front() {
                    state.process(batch).await;
                }
            } else {
                break;
            }
        }
        Ok(())
    }
}
