//! The fusion actor: the paper's laser–vision fusion (§II, §III.C.2). A detection gives a target's
//! bearing at the frame's capture time; the laser scans around that time give its range along it;
//! with the leader's own estimate at that time this becomes an observation — of the leader, for a
//! landmark (eqs. 6–7), or of a member, sent through its proxy. During initialization the leader
//! fixes itself from both landmarks (law of cosines) and gives each member its position. It also
//! steers the camera (gaze). The geometry is `model::fusion`'s and `model::gaze`'s: this actor keeps
//! the scans, asks the leader's state history for its poses, and routes the results.
//!
//! (Over 600 lines: detections, the landmark fix and the gaze share the actor's state; its tests
//! are in `fusion/tests.rs`.)

use std::borrow::Cow;
use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Matrix2, Point2};
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};

use super::blockage::ResolverMsg;
use super::detector::{Detection, DetectionBatch};
use super::member::{MemberEstimate, ProxyMsg};
use super::robot::RobotMsg;
use super::{tell, ActorResult, Timebase};
use crate::drivers::{LaserSample, PanCommand};
use crate::model::belief::Belief;
use crate::model::blockage::Disc;
use crate::model::formation::Formation;
use crate::model::fusion::{
    detection_deviation, fits_plan, landmark_bearing, landmark_prediction, lands_on_a_body,
    member_prediction, reading_cov, FusionReject, KnownBody, Ranged, Rig, ScanAt, TargetPrior,
    MEMBER_MARGIN_M,
};
use crate::model::gaze::{
    candidate, choose_pan, overdue_s, pan_command, reacquire_pan, sweep_pan, GazeCandidate,
};
use crate::model::laser::LaserSpec;
use crate::model::observation::{Observation, ObservationKind, ObservedBy, RangeBearingToPoint};
use crate::model::pose::Pose2;
use crate::model::relation::{fix_from_landmarks, member_position, Sighting};
use crate::model::stamped::StampedBuffer;
use crate::report::latency::Stage;
use crate::report::TargetTally;
use crate::vision::detect::TargetId;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Robots still: the leader fixes itself from both landmarks, members get position fixes.
    Init,
    /// Robots moving: landmark and member observations through the EKFs.
    Run,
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
    /// Each member's planned place on the course relative to the leader, for once they move
    /// (`None`: no plan, only the start places).
    pub formation: Option<Formation>,
    /// Radius of each member's coloured column (what the camera sees of it).
    pub member_columns: BTreeMap<String, f64>,
    /// How high each member's body reaches above the camera: whether it can hide a column.
    pub member_tops_above_camera_m: BTreeMap<String, f64>,
    /// Where the detector measures each target's column: its band's bottom above the camera.
    pub band_bottoms_m: BTreeMap<TargetId, f64>,
    /// The fastest a target moves (for the §IV.A worst-case deviation of a slow detection).
    pub max_target_speed_mps: f64,
    /// Largest disagreement between the headings implied by the two landmarks for a fix.
    pub max_fix_disagreement_rad: f64,
    /// σ of one laser beam's range (a target's is the median of the beams on it).
    pub range_sigma_m: f64,
    /// σ of a bearing beyond what each detection measures of itself (calibration and pan reading).
    pub bearing_sigma_rad: f64,
    pub gaze_every_ns: i64,
    /// Counted by the laser's sink and the detector as they cast here.
    pub backlog: super::Backlog,
    /// Where it times the leader's stages of a member observation, on the mission's clock: the
    /// frame's capture to its detections, those to the observation handed to the member's proxy,
    /// and the whole way.
    pub latency: super::LatencyBoard,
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
    /// What became of each target's detections (for saying why a robot was never localized).
    pub targets: BTreeMap<TargetId, TargetTally>,
}

pub enum FusionMsg {
    Laser(Vec<LaserSample>),
    Detections(DetectionBatch),
    MemberEstimate(MemberEstimate),
    /// The member's agent started again: its old estimate is forgotten, so that the new agent is
    /// initialized from the next fix instead of sent corrections it cannot take.
    MemberRestarted(String),
    SetPhase(Phase),
    GazeTick,
    Stats(RpcReplyPort<FusionStats>),
}

pub struct FusionActor;

pub struct FusionState {
    args: FusionArgs,
    phase: Phase,
    scans: StampedBuffer<LaserSample>,
    pending: VecDeque<DetectionBatch>,
    members: BTreeMap<String, MemberEstimate>,
    last_seen: BTreeMap<TargetId, i64>,
    sightings: BTreeMap<String, (i64, Sighting)>,
    /// Before the fix: each landmark's latest detection, `(stamp, robot-frame bearing)`, usable or not.
    landmark_detections: BTreeMap<String, (i64, f64)>,
    leader_fixed: bool,
    /// The leader's progress along the course at the last look (the formation plan's).
    progress_s: Option<f64>,
    sweep_step: u64,
    last_gaze_ns: i64,
    stats: FusionStats,
    timer: tokio::task::JoinHandle<()>,
}

/// How long a detection may wait for the scan after its capture time.
const SCAN_WAIT_NS: i64 = 250_000_000;
/// Scans further than this from a frame are not used for it.
const MAX_SCAN_GAP_NS: u64 = 150_000_000;
/// Scans kept for the detections still to come (a few seconds of them).
const SCAN_HISTORY: usize = 40;
/// How long the camera holds a view before the gaze picks the next one.
const GAZE_DWELL_NS: i64 = 600_000_000;
/// In the run phase, the most a member without an estimate counts as overdue for the gaze.
const UNLOCATED_MEMBER_OVERDUE_S: f64 = 2.0;
/// Before the fix, how long a landmark's detection still says where to look for it.
const REACQUIRE_WITHIN_NS: i64 = 3_000_000_000;
/// Once the robots move (the run phase), two landmark sightings make a fix only if taken this
/// close together: from farther apart they are from two places, and the law of cosines of one
/// place would be wrong (or impossible) for them.
const MAX_MOVING_FIX_SPREAD_NS: i64 = 200_000_000;

/// A detection's target, with what its own branch needs once the laser has ranged it.
enum Sought<'a> {
    Landmark { id: &'a str, point: Point2<f64> },
    Member { id: &'a str, leader: Belief, radius_m: f64, proxy: ActorRef<ProxyMsg> },
}

impl FusionState {
    fn reject(&mut self, reason: FusionReject) {
        *self.stats.rejected.entry(reason.as_str()).or_default() += 1;
    }

    fn tally(&mut self, target: &TargetId) -> &mut TargetTally {
        self.stats.targets.entry(target.clone()).or_default()
    }

    /// A detection of `target` that did not become an observation.
    fn reject_detection(&mut self, target: &TargetId, reason: FusionReject) {
        self.reject(reason);
        *self.tally(target).rejected.entry(reason.as_str().to_owned()).or_default() += 1;
    }

    /// Where each member should be by the plan: its start place during initialization, and once
    /// the group moves, its place in the formation on the course at the leader's progress (found
    /// from the leader's belief, and tracked from one look to the next).
    fn planned_now(&mut self, leader: &Belief) -> Cow<'_, BTreeMap<String, Point2<f64>>> {
        match (self.phase, &self.args.formation) {
            (Phase::Run, Some(f)) => {
                let s = f.progress(&leader.pose().position(), self.progress_s);
                self.progress_s = Some(s);
                Cow::Owned(f.positions(s))
            }
            _ => Cow::Borrowed(&self.args.planned_members),
        }
    }

    /// The heading a member first found mid-run is given: its place's on the course, where the
    /// plan puts it at the leader's progress (the leader's own heading without a plan).
    fn planned_heading(&self, id: &str, leader: &Belief) -> f64 {
        let place = self.args.formation.as_ref().zip(self.progress_s).and_then(|(f, s)| f.place(id, s));
        place.map_or(leader.mean.z, |p| p.heading_rad)
    }

    fn rig(&self) -> Rig {
        Rig {
            laser: self.args.laser,
            laser_mount: self.args.laser_mount,
            camera_mount: self.args.camera_mount,
        }
    }

    /// The leader's belief at `stamp_ns`, from its state history.
    async fn leader_at(&self, stamp_ns: i64) -> Option<Belief> {
        match ractor::call!(self.args.leader, RobotMsg::BeliefAt, stamp_ns) {
            Ok(Ok(b)) => Some(b),
            _ => None,
        }
    }

    /// The path every detection takes, landmark or member ([`Rig::range`]), on the scans around
    /// its time.
    async fn range(&self, t: i64, d: &Detection, target: &TargetPrior) -> Result<Ranged, FusionReject> {
        let at_capture = self.leader_at(t).await.map(|b| b.pose());
        let mut scans = Vec::with_capacity(2);
        for s in self.scans.around(t, MAX_SCAN_GAP_NS).iter() {
            let leader_pose = self.leader_at(s.stamp_ns).await.map(|b| b.pose());
            scans.push(ScanAt { stamp_ns: s.stamp_ns, scan: &s.scan, leader_pose });
        }
        // The other members' bodies (robot frame at the capture) where their estimates put them —
        // during initialization, those without one yet at their start places, less surely.
        let known: Vec<KnownBody> = match at_capture {
            Some(leader) => self
                .args
                .members
                .iter()
                .filter(|(id, _)| d.target != TargetId::Member((*id).clone()))
                .filter_map(|(id, &radius_m)| {
                    let (centre, radius_m) = match (self.members.get(id), self.phase) {
                        (Some(m), _) => (m.belief.pose().position(), radius_m),
                        (None, Phase::Init) => {
                            (*self.args.planned_members.get(id)?, radius_m + MEMBER_MARGIN_M)
                        }
                        (None, _) => return None,
                    };
                    Some(KnownBody {
                        disc: Disc { centre: leader.inverse().transform_point(&centre), radius_m },
                        top_above_camera_m: *self.args.member_tops_above_camera_m.get(id)?,
                    })
                })
                .collect(),
            None => Vec::new(),
        };
        let ranged =
            self.rig().range(t, at_capture, &scans, d.bearing_rad, d.angular_width_rad, target, &known);
        match ranged {
            Err(FusionReject::NoLaserRange) => {
                tracing::debug!(target = ?d.target, bearing_deg = d.bearing_rad.to_degrees(), "no laser range")
            }
            Err(FusionReject::NearerAtAnEdge) => tracing::debug!(
                target = ?d.target,
                bearing_deg = d.bearing_rad.to_degrees(),
                known = ?known.iter().map(|k| (k.disc.centre.x, k.disc.centre.y)).collect::<Vec<_>>(),
                "something nearer at the column's edge"
            ),
            _ => {}
        }
        ranged
    }

    /// Once the leader is fixed, a landmark the laser found no range on is still fused by its
    /// bearing alone (its bearing from the robot's centre, [`landmark_bearing`]): on long courses
    /// the landmarks are often beyond the laser's reach, and without them the leader's heading
    /// drifts with its gyro's bias. `false` when it cannot be (not a landmark, no fix yet).
    fn bearing_only(&mut self, t: i64, d: &Detection, sought: &Sought<'_>, leader: Option<&Belief>) -> bool {
        let (Sought::Landmark { point, .. }, Some(leader), true) = (sought, leader, self.leader_fixed) else {
            return false;
        };
        let camera = self.args.camera_mount.position();
        let sigma = d.bearing_sigma_rad.hypot(self.args.bearing_sigma_rad);
        let obs = Observation::Bearing(landmark_bearing(leader, &camera, d.bearing_rad, point, sigma));
        tell(&self.args.leader, RobotMsg::Observe { stamp_ns: t, obs, kind: ObservationKind::Landmark });
        self.stats.observations += 1;
        self.last_seen.insert(d.target.clone(), t);
        let tally = self.tally(&d.target);
        tally.used += 1;
        tally.bearing_only += 1;
        true
    }

    /// The target of a detection and what is known of it before the laser is read; `Ok(None)` for
    /// one this mission does not know.
    fn target_of<'a>(
        &self,
        d: &'a Detection,
        leader: Option<Belief>,
    ) -> Result<Option<(Sought<'a>, TargetPrior)>, FusionReject> {
        match &d.target {
            TargetId::Landmark(id) => {
                let Some(&(point, radius)) = self.args.landmarks.get(id) else { return Ok(None) };
                let predicted = leader.map(|b| landmark_prediction(&b, &point, radius));
                let band_bottom_above_camera_m = self.args.band_bottoms_m.get(&d.target).copied();
                let prior = TargetPrior {
                    predicted,
                    column_radius_m: radius,
                    body_radius_m: radius,
                    band_bottom_above_camera_m,
                };
                Ok(Some((Sought::Landmark { id, point }, prior)))
            }
            TargetId::Member(id) => {
                let Some(leader) = leader else { return Err(FusionReject::LeaderNotFixed) };
                let (Some(&radius), Some(proxy)) = (self.args.members.get(id), self.args.proxies.get(id))
                else {
                    return Ok(None);
                };
                let predicted = self.members.get(id).map(|m| member_prediction(&leader, &m.belief, radius));
                let column = self.args.member_columns.get(id).copied().unwrap_or(radius);
                let band_bottom_above_camera_m = self.args.band_bottoms_m.get(&d.target).copied();
                let prior = TargetPrior {
                    predicted,
                    column_radius_m: column,
                    body_radius_m: radius,
                    band_bottom_above_camera_m,
                };
                Ok(Some((Sought::Member { id, leader, radius_m: radius, proxy: proxy.clone() }, prior)))
            }
        }
    }

    async fn process(&mut self, batch: DetectionBatch) {
        let frame_t = batch.stamp_ns;
        let frame_leader = self.leader_at(frame_t).await;
        // Columns the camera saw behind another member's: evidence of a blocked line of sight.
        if let Some(resolver) = &self.args.resolver {
            for (hidden, by) in &batch.occluded {
                if let (TargetId::Member(hidden), TargetId::Member(by)) = (hidden, by) {
                    tell(
                        resolver,
                        ResolverMsg::SeenBehind { hidden: hidden.clone(), by: by.clone(), stamp_ns: frame_t },
                    );
                }
            }
        }
        self.args.latency.record(Stage::CaptureToDetection, batch.detected_ns - batch.stamp_ns);
        let detection_s = batch.detection_ns as f64 * 1e-9;
        for d in &batch.detections {
            // A rolling shutter exposed this column's rows at their own time.
            let t = frame_t + d.row_time_ns;
            let leader = if d.row_time_ns == 0 { frame_leader } else { self.leader_at(t).await };
            self.tally(&d.target).detected += 1;
            if let (TargetId::Landmark(id), false) = (&d.target, self.leader_fixed) {
                self.landmark_detections.insert(id.clone(), (t, d.bearing_rad));
            }
            if d.truncated {
                self.reject_detection(&d.target, FusionReject::CutByImageBorder);
                continue;
            }
            let (sought, prior) = match self.target_of(d, leader) {
                Ok(Some(s)) => s,
                Ok(None) => continue,
                Err(reason) => {
                    self.reject_detection(&d.target, reason);
                    continue;
                }
            };
            let ranged = match self.range(t, d, &prior).await {
                Ok(r) => r,
                Err(FusionReject::NoLaserRange) if self.bearing_only(t, d, &sought, leader.as_ref()) => {
                    continue
                }
                Err(reason) => {
                    self.reject_detection(&d.target, reason);
                    continue;
                }
            };
            let Ranged { position: p, range_m, bearing_rad, beams_used } = ranged;
            let cov = reading_cov(
                self.args.range_sigma_m,
                beams_used,
                d.bearing_sigma_rad,
                self.args.bearing_sigma_rad,
            );
            match sought {
                Sought::Landmark { id, point } => {
                    self.last_seen.insert(d.target.clone(), t);
                    self.tally(&d.target).used += 1;
                    tracing::debug!(landmark = %id, t, range_m, bearing_deg = bearing_rad.to_degrees(), cam_deg = d.bearing_rad.to_degrees(), "landmark sighting");
                    if !self.leader_fixed {
                        self.sightings.insert(
                            id.to_owned(),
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
                    tell(
                        &self.args.leader,
                        RobotMsg::Observe { stamp_ns: t, obs, kind: ObservationKind::Landmark },
                    );
                    self.stats.observations += 1;
                }
                Sought::Member { id, leader, radius_m: radius, proxy } => {
                    // A range that lands on another member's body is that member's.
                    let p_world = leader.pose().transform_point(&p);
                    let others = self.members.values().filter(|m| m.id != id).filter_map(|m| {
                        let radius_m = *self.args.members.get(&m.id)?;
                        Some(Disc { centre: m.belief.pose().position(), radius_m })
                    });
                    if lands_on_a_body(&p_world, others) {
                        self.reject_detection(&d.target, FusionReject::OccludedByMember);
                        continue;
                    }
                    // Before a member has an estimate, a range that fits another member's planned
                    // place better than its own is that other member, seen in its stead. (The
                    // plan moves with the leader once the group does: a member first seen in the
                    // run phase is nowhere near its start.)
                    if !self.members.contains_key(id) && !fits_plan(&self.planned_now(&leader), id, &p_world)
                    {
                        self.reject_detection(&d.target, FusionReject::FitsAnotherMember);
                        continue;
                    }
                    let (deviation, exceeds_half_width) =
                        detection_deviation(self.args.max_target_speed_mps, detection_s, range_m, radius);
                    self.stats.max_deviation_rad = self.stats.max_deviation_rad.max(deviation);
                    if exceeds_half_width {
                        self.stats.deviation_exceeds_half_width += 1;
                    }
                    self.last_seen.insert(d.target.clone(), t);
                    if let Some(resolver) = &self.args.resolver {
                        tell(resolver, ResolverMsg::Ranged { member: id.to_owned(), range_m, stamp_ns: t });
                    }
                    // A member without an estimate yet (hidden during initialization, say) is
                    // initialized from this fix whenever it comes.
                    let sent = if self.phase == Phase::Init || !self.members.contains_key(id) {
                        let heading_hint =
                            (self.phase == Phase::Run).then(|| self.planned_heading(id, &leader));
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
                        let now = self.args.timebase.now_ns();
                        let latency = &self.args.latency;
                        latency.record(Stage::DetectionToObservation, now - batch.detected_ns);
                        latency.record(Stage::CaptureToObservation, now - batch.stamp_ns);
                        self.stats.observations += 1;
                        self.tally(&d.target).used += 1;
                    }
                }
            }
        }
    }

    /// §III.C.2b: both landmarks sighted (the robot is still) → the leader's pose.
    async fn try_landmark_fix(&mut self) {
        let [a, b] = &self.args.frame_landmarks;
        let (Some((ta, sa)), Some((tb, sb))) = (self.sightings.get(a), self.sightings.get(b)) else { return };
        if self.phase == Phase::Run && (ta - tb).abs() > MAX_MOVING_FIX_SPREAD_NS {
            // (the older sighting is replaced when its landmark is seen again)
            return;
        }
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
                self.reject(FusionReject::InconsistentLandmarkFix);
                self.sightings.clear();
            }
            Ok(fix) => {
                let stamp_ns = (*ta).max(*tb);
                tell(&self.args.leader, RobotMsg::Initialize { stamp_ns, belief: fix.belief });
                self.leader_fixed = true;
            }
            Err(e) => {
                tracing::warn!(%e, "landmark fix failed; waiting for new sightings");
                self.reject(FusionReject::LandmarkFixFailed);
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
        let planned = leader.map(|b| self.planned_now(&b).into_owned());
        let chosen = leader.zip(planned).and_then(|(b, planned)| {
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
            for (id, planned) in &planned {
                let position = self.members.get(id).map_or(*planned, |m| m.belief.pose().position());
                let mut overdue_s = overdue(TargetId::Member(id.clone()));
                // Once moving, a member still without an estimate is looked for where the
                // formation puts it, but only when nothing else is due: "never seen" would hold
                // the camera on an empty place and starve the leader's own landmark fixes.
                if self.phase == Phase::Run && !self.members.contains_key(id) {
                    overdue_s = overdue_s.min(UNLOCATED_MEMBER_OVERDUE_S);
                }
                candidates.push(candidate(&robot_from_world, &mount, &laser, &position, overdue_s));
            }
            choose_pan(&candidates, 0.8 * half, laser_half, self.args.pan_limits)
        });
        let pan = match chosen {
            Some(p) => p,
            // No estimate of the leader, or no target in the laser's field: every other look at a
            // landmark found but not yet usable (at the edge of the view, say), else sweep.
            None => {
                self.sweep_step += 1;
                let again = (self.sweep_step % 2 == 1)
                    .then(|| {
                        reacquire_pan(
                            self.landmark_detections.iter().map(|(id, seen)| (id.as_str(), *seen)),
                            |id| self.sightings.contains_key(id),
                            now,
                            REACQUIRE_WITHIN_NS,
                            self.args.pan_limits,
                        )
                    })
                    .flatten();
                again.unwrap_or_else(|| sweep_pan(self.sweep_step, half, laser_half))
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
        // Every target is tallied, detected or not: "never detected" is a reason too.
        let targets = (args.landmarks.keys().map(|id| TargetId::Landmark(id.clone())))
            .chain(args.members.keys().map(|id| TargetId::Member(id.clone())))
            .map(|t| (t, TargetTally::default()))
            .collect();
        Ok(FusionState {
            args,
            phase: Phase::Init,
            scans: StampedBuffer::new(SCAN_HISTORY),
            pending: VecDeque::new(),
            members: BTreeMap::new(),
            last_seen: BTreeMap::new(),
            sightings: BTreeMap::new(),
            landmark_detections: BTreeMap::new(),
            leader_fixed: false,
            progress_s: None,
            sweep_step: 0,
            last_gaze_ns: i64::MIN / 2,
            stats: FusionStats { targets, ..FusionStats::default() },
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
                        state.reject(FusionReject::MalformedScan);
                        continue;
                    }
                    if state.scans.push(s).is_err() {
                        state.reject(FusionReject::ScanOutOfOrder);
                    }
                }
            }
            FusionMsg::Detections(batch) => {
                state.args.backlog.handled();
                state.pending.push_back(batch)
            }
            FusionMsg::MemberEstimate(m) => {
                state.members.insert(m.id.clone(), m);
            }
            FusionMsg::MemberRestarted(id) => {
                state.members.remove(&id);
            }
            FusionMsg::SetPhase(p) => state.phase = p,
            FusionMsg::GazeTick => state.gaze().await,
            FusionMsg::Stats(reply) => {
                let _ = reply.send(state.stats.clone());
            }
        }
        // Detections wait for the scan that follows their capture time (or give up waiting).
        let latest_scan = state.scans.newest().map_or(i64::MIN, |s| s.stamp_ns);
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

#[cfg(test)]
mod tests;
