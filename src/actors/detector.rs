//! The detector actor: camera frames in, bearings out. Twin-imaging detection (the detector and
//! its tracked regions travel with the frame) runs on tokio's blocking pool, never in the handler;
//! while one frame is being processed only the newest waiting frame is kept (older ones are
//! dropped and counted). Each bearing is turned into the robot frame with the
//! pan angle η the PTZ reported for the frame's capture time, and keeps that capture time (§IV.A:
//! detection delay does not move the stamp).

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use serde::Serialize;

use super::telemetry::{health, HealthKind, HubMsg, SourceId};
use super::{tell, ActorResult, Timebase};
use crate::drivers::{CameraFrame, PanSample};
use crate::model::camera::{robot_bearing, CameraIntrinsics};
use crate::model::stamped::StampedBuffer;
use crate::vision::detect::TargetId;
use crate::vision::twin::{ColorTarget, FrameDetections, TwinDetector, TwinParams};

/// A target seen in one frame, with its bearing in the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detection {
    pub target: TargetId,
    /// Bearing from the camera's optical centre, robot frame (course N = 0, counter-clockwise).
    pub bearing_rad: f64,
    /// Angle between the column's two silhouette edges (its range follows from its radius).
    pub angular_width_rad: f64,
    /// σ of the bearing as the frame showed it (the rows' agreement): the camera's part, without the
    /// pan reading's or the calibration's.
    pub bearing_sigma_rad: f64,
    /// When its rows were exposed, from the frame's stamp (a rolling shutter's readout), ns.
    pub row_time_ns: i64,
    /// Cut by the frame's left or right border: its centre may be biased.
    pub truncated: bool,
    pub confidence: f64,
}

/// All detections of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectionBatch {
    /// Capture time of the frame (leader clock).
    pub stamp_ns: i64,
    pub detections: Vec<Detection>,
    /// Targets whose column the camera saw behind a nearer one's: (hidden, in front).
    pub occluded: Vec<(TargetId, TargetId)>,
    /// How long the detection took: from the frame's arrival to its result (sim time), or its
    /// compute time (wall clock) if longer — for the §IV.A deviation check.
    pub detection_ns: i64,
    /// When the detector gave the batch out (the mission's clock, which is the leader's).
    pub detected_ns: i64,
}

pub type DetectionSink = Arc<dyn Fn(DetectionBatch) + Send + Sync>;

/// Why a frame gave no detections.
#[derive(Debug, thiserror::Error)]
pub enum DetectionFailure {
    #[error("{0}")]
    Vision(crate::vision::detect::VisionError),
    #[error("detection panicked")]
    Panicked,
}

pub enum DetectorMsg {
    Frames(Vec<CameraFrame>),
    Pan(Vec<PanSample>),
    Done {
        stamp_ns: i64,
        started_ns: i64,
        /// The detector, back from the blocking pool (`None` if detection panicked).
        detector: Option<Box<TwinDetector>>,
        result: Result<FrameDetections, DetectionFailure>,
    },
    Stats(RpcReplyPort<DetectorStats>),
}

pub struct DetectorArgs {
    /// Health source of its frame failures (`leader/detector`).
    pub name: SourceId,
    pub intrinsics: CameraIntrinsics,
    /// Heading of the camera's mount on the robot (the pan's zero).
    pub mount_heading_rad: f64,
    pub targets: Vec<ColorTarget>,
    /// The camera's rolling-shutter readout, first row to last (0: global shutter).
    pub readout_s: f64,
    pub sink: DetectionSink,
    pub hub: ActorRef<HubMsg>,
    pub timebase: Timebase,
    /// Counted by the camera's and the PTZ's sinks as they cast here.
    pub backlog: super::Backlog,
}

impl DetectorArgs {
    /// A fresh detector for this camera (no tracks, colours as configured).
    fn detector(&self) -> Box<TwinDetector> {
        let params = TwinParams { readout_s: self.readout_s, ..TwinParams::default() };
        Box::new(TwinDetector::new(self.intrinsics, self.targets.clone(), params))
    }
}

pub struct DetectorActor;

pub struct DetectorState {
    args: DetectorArgs,
    /// `None` while it is out on the blocking pool with a frame.
    detector: Option<Box<TwinDetector>>,
    busy: bool,
    waiting: Option<CameraFrame>,
    /// Detected frames whose pan is not yet known: waiting for a PTZ report after their capture.
    unposed: VecDeque<(i64, i64, FrameDetections)>,
    pans: StampedBuffer<PanSample>,
    stats: DetectorStats,
}

/// Why a frame did not become detections. `as_str()` is the counter key of the mission report, and
/// what the enum serializes as (each variant renamed: the names all begin with `frame_`, a prefix
/// clippy's `enum_variant_names` does not let every variant share).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub enum FrameReject {
    /// No PTZ report brackets its capture time, so η at that time is unknown.
    #[serde(rename = "frame_without_pan")]
    WithoutPan,
    /// Captured while the pan unit turned too fast for η to be interpolated.
    #[serde(rename = "frame_while_slewing")]
    WhileSlewing,
    /// A newer frame arrived while it waited for the detector.
    #[serde(rename = "frame_dropped_busy")]
    DroppedBusy,
    /// Detection failed on it (an invalid image, or a panic in detection).
    #[serde(rename = "frame_invalid")]
    Invalid,
}

impl FrameReject {
    pub const ALL: [FrameReject; 4] =
        [FrameReject::WithoutPan, FrameReject::WhileSlewing, FrameReject::DroppedBusy, FrameReject::Invalid];

    pub fn as_str(&self) -> &'static str {
        match self {
            FrameReject::WithoutPan => "frame_without_pan",
            FrameReject::WhileSlewing => "frame_while_slewing",
            FrameReject::DroppedBusy => "frame_dropped_busy",
            FrameReject::Invalid => "frame_invalid",
        }
    }
}

impl std::fmt::Display for FrameReject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the detector did: frames not turned into detections by reason, and the work of the two
/// stages (for the mission report).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DetectorStats {
    pub rejected: BTreeMap<&'static str, u64>,
    pub frames: u64,
    pub stage1_frames: u64,
    pub stage1_us: f64,
    pub detections: u64,
    pub tracked: u64,
    pub stage2_us: f64,
    pub occluded: u64,
}

/// Detections in the robot frame: the camera's bearings turned by the mount and the pan η.
fn detections_of(
    found: Vec<crate::vision::twin::TargetDetection>,
    camera_heading_rad: f64,
) -> Vec<Detection> {
    found
        .into_iter()
        .map(|c| Detection {
            target: c.target,
            bearing_rad: robot_bearing(camera_heading_rad, c.bearing_rad),
            angular_width_rad: c.angular_width_rad,
            bearing_sigma_rad: c.bearing_sigma_rad,
            row_time_ns: (c.row_time_s * 1e9).round() as i64,
            truncated: c.truncated,
            confidence: c.confidence,
        })
        .collect()
}

/// Pans kept for lookup (a few seconds at the PTZ rate).
const PAN_HISTORY: usize = 256;
/// How long a detected frame may wait for the PTZ report that follows its capture.
const PAN_WAIT_NS: i64 = 200_000_000;
/// Frames captured while the pan turns faster than this are not used (2°/s).
const MAX_PAN_RATE_RAD_S: f64 = 0.035;

impl DetectorState {
    /// Emits the detections whose capture time the PTZ reports now bracket (the pan moves fast: a
    /// report from before the capture alone is not good enough); gives up on frames waiting longer
    /// than `PAN_WAIT_NS` and counts them.
    fn emit_ready(&mut self) {
        let now = self.args.timebase.now_ns();
        let newest_pan = self.pans.newest().map_or(i64::MIN, |p| p.stamp_ns);
        while let Some((stamp_ns, started_ns, _)) = self.unposed.front() {
            let (stamp_ns, started_ns) = (*stamp_ns, *started_ns);
            if newest_pan < stamp_ns {
                if now - stamp_ns > PAN_WAIT_NS {
                    self.unposed.pop_front();
                    self.reject(FrameReject::WithoutPan);
                    continue;
                }
                break;
            }
            let Some((_, _, found)) = self.unposed.pop_front() else { break };
            // A frame taken while the unit slews has an η that interpolation cannot pin down to the
            // precision a bearing needs (and, on a real camera, motion blur): not used.
            if self.pans.rate_around(stamp_ns, |p| p.pan_rad).is_some_and(|r| r > MAX_PAN_RATE_RAD_S) {
                self.reject(FrameReject::WhileSlewing);
                continue;
            }
            // η at the capture: interpolated between the reports around it, or the nearest one.
            let Some(pan) = self.pans.interpolate(stamp_ns, |p| p.pan_rad) else {
                self.reject(FrameReject::WithoutPan);
                continue;
            };
            let compute_us =
                found.stage1_us.unwrap_or(0.0) + found.detections.iter().map(|d| d.stage2_us).sum::<f64>();
            let compute_ns = (compute_us * 1e3) as i64;
            let detections = detections_of(found.detections, self.args.mount_heading_rad + pan);
            (self.args.sink)(DetectionBatch {
                stamp_ns,
                detections,
                occluded: found.occluded,
                detection_ns: (now - started_ns).max(compute_ns),
                detected_ns: now,
            });
        }
    }

    fn reject(&mut self, reason: FrameReject) {
        *self.stats.rejected.entry(reason.as_str()).or_default() += 1;
    }

    fn start(&mut self, myself: &ActorRef<DetectorMsg>, frame: CameraFrame) {
        self.busy = true;
        let mut detector = self.detector.take().unwrap_or_else(|| self.args.detector());
        let me = myself.clone();
        let started_ns = self.args.timebase.now_ns();
        tokio::task::spawn_blocking(move || {
            // A panic in detection must not leave the actor waiting for this frame forever.
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
                let result = detector.detect(&frame.image).map_err(DetectionFailure::Vision);
                (detector, result)
            }));
            let (detector, result) = match outcome {
                Ok((d, r)) => (Some(d), r),
                Err(_) => (None, Err(DetectionFailure::Panicked)),
            };
            tell(&me, DetectorMsg::Done { stamp_ns: frame.stamp_ns, started_ns, detector, result });
        });
    }
}

impl Actor for DetectorActor {
    type Msg = DetectorMsg;
    type State = DetectorState;
    type Arguments = DetectorArgs;

    async fn pre_start(
        &self,
        _: ActorRef<DetectorMsg>,
        args: DetectorArgs,
    ) -> Result<DetectorState, ActorProcessingErr> {
        let detector = args.detector();
        Ok(DetectorState {
            args,
            detector: Some(detector),
            busy: false,
            waiting: None,
            unposed: VecDeque::new(),
            pans: StampedBuffer::new(PAN_HISTORY),
            stats: DetectorStats::default(),
        })
    }

    async fn handle(
        &self,
        myself: ActorRef<DetectorMsg>,
        msg: DetectorMsg,
        state: &mut DetectorState,
    ) -> ActorResult {
        match msg {
            DetectorMsg::Frames(frames) => {
                state.args.backlog.handled();
                for frame in frames {
                    if state.busy {
                        if state.waiting.replace(frame).is_some() {
                            state.reject(FrameReject::DroppedBusy);
                        }
                    } else {
                        state.start(&myself, frame);
                    }
                }
            }
            DetectorMsg::Pan(samples) => {
                state.args.backlog.handled();
                for s in samples {
                    // A report that is not finite or not newer than the last is dropped, uncounted.
                    if s.pan_rad.is_finite() {
                        let _ = state.pans.push(s);
                    }
                }
                state.emit_ready();
            }
            DetectorMsg::Stats(reply) => {
                let _ = reply.send(state.stats.clone());
            }
            DetectorMsg::Done { stamp_ns, started_ns, detector, result } => {
                state.busy = false;
                state.detector = detector;
                match result {
                    Ok(found) => {
                        let st = &mut state.stats;
                        st.frames += 1;
                        if let Some(us) = found.stage1_us {
                            st.stage1_frames += 1;
                            st.stage1_us += us;
                        }
                        st.detections += found.detections.len() as u64;
                        st.tracked += found.detections.iter().filter(|d| d.tracked).count() as u64;
                        st.stage2_us += found.detections.iter().map(|d| d.stage2_us).sum::<f64>();
                        st.occluded += found.occluded.len() as u64;
                        state.unposed.push_back((stamp_ns, started_ns, found))
                    }
                    Err(e) => {
                        state.reject(FrameReject::Invalid);
                        health(
                            &state.args.hub,
                            &state.args.name,
                            HealthKind::Failed,
                            format!("frame rejected: {e}"),
                        );
                    }
                }
                state.emit_ready();
                if let Some(next) = state.waiting.take() {
                    state.start(&myself, next);
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::FrameReject;

    #[test]
    fn reasons_keep_their_report_names() {
        let names: Vec<&str> = FrameReject::ALL.iter().map(|r| r.as_str()).collect();
        assert_eq!(
            names,
            ["frame_without_pan", "frame_while_slewing", "frame_dropped_busy", "frame_invalid"]
        );
        for r in FrameReject::ALL {
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{r}\""));
        }
    }
}
