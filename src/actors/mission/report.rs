//! What a mission reports at its end: the fleet's counters and tallies, each robot's track against
//! the truth, and for a replay its estimates against the recording's.

use std::collections::BTreeMap;

use super::*;
use crate::report::replayed::ReplayCheck;

impl MissionRuntime {
    /// Writes every track as CSV (t, path, truth, AR, BR, σ) for plots and debugging, when
    /// `FLEETLOC_TRACKS_CSV` names a file.
    fn dump_tracks(&self) {
        let Ok(path) = std::env::var("FLEETLOC_TRACKS_CSV") else { return };
        let named: Vec<(String, &[TrackSample])> =
            self.tracks.iter().map(|(id, t)| (id.clone(), t.as_slice())).collect();
        if let Err(e) = std::fs::write(&path, crate::report::tracks_csv(&named)) {
            tracing::warn!(%path, %e, "could not write the tracks");
        }
    }

    pub(super) async fn report(&mut self) -> Option<Report> {
        self.dump_tracks();
        let g = self.graph.as_ref()?;
        let counters = g.counters().await;
        let (blocked_s, relayed_ranges) = match &g.resolver {
            Some(r) => ractor::call!(r, ResolverMsg::BlockedSeconds).unwrap_or_default(),
            None => Default::default(),
        };
        let fusion = match &g.fusion {
            Some(f) => ractor::call!(f, FusionMsg::Stats).unwrap_or_default(),
            None => Default::default(),
        };
        let latency = self.latency.snapshot();
        let detector = match &g.detector {
            Some(d) => ractor::call!(d, DetectorMsg::Stats).unwrap_or_default(),
            None => Default::default(),
        };
        let snapshot = ractor::call!(self.hub, HubMsg::Snapshot).unwrap_or_default();
        // Members' clock estimates against the simulated clocks (leader − member = −(offset + drift·t)).
        let (mut clock_offset_error_ms, mut clock_offsets) = (BTreeMap::new(), BTreeMap::new());
        for (id, p) in &g.proxies {
            let (Ok(Some(status)), Some(cfg)) =
                (ractor::call!(p, ProxyMsg::Status), self.config.robots.iter().find(|r| &r.id == id))
            else {
                continue;
            };
            if let Some(est_ms) = status.clock_offset_ms {
                let t_s = self.timebase.now_ns() as f64 * 1e-9;
                let truth_ms = -(cfg.sim.clock_offset_ms + cfg.sim.clock_drift_ppm * 1e-3 * t_s);
                clock_offset_error_ms.insert(id.clone(), (est_ms - truth_ms).abs());
                let estimate = ClockOffsetEstimate { leader_minus_member_ms: est_ms, read_at_s: t_s };
                clock_offsets.insert(id.clone(), estimate);
            }
        }
        let outcome = MissionOutcome {
            scenario: self.config.scenario.name.clone(),
            seed: self.config.scenario.seed,
            // A mission stopped early ran less than it was planned for (0 if stopped during
            // initialization): per-second figures and the hidden share are of what it ran.
            duration_s: ((self.timebase.now_ns() - self.init_end_ns) as f64 * 1e-9)
                .clamp(0.0, self.config.scenario.duration_s),
            robots: self.config.robots.iter().map(|r| (r.id.clone(), r.role.as_str().to_owned())).collect(),
            tracks: self.tracks.clone(),
            init_end_ns: self.init_end_ns,
            counters,
            blocked_s,
            stopped_s: self
                .pilot
                .as_ref()
                .map(|p| p.stopped_seconds(self.init_end_ns, self.timebase.now_ns()))
                .unwrap_or_default(),
            relayed_ranges,
            clock_offset_error_ms,
            clock_offsets,
            restarts: snapshot
                .health
                .iter()
                .filter(|(_, h)| h.restarts > 0)
                .map(|(k, h)| (k.clone(), h.restarts))
                .collect(),
            fusion_rejected: fusion
                .rejected
                .iter()
                .chain(&detector.rejected)
                .map(|(k, v)| ((*k).to_owned(), *v))
                .collect(),
            camera: g.fusion.as_ref().map(|_| camera_tallies(&fusion)),
            detection: DetectionReport {
                frames: detector.frames,
                stage1_frames: detector.stage1_frames,
                detections: detector.detections,
                tracked: detector.tracked,
                occluded: detector.occluded,
                stage1_mean_us: detector.stage1_us / detector.stage1_frames.max(1) as f64,
                stage2_mean_us: detector.stage2_us / detector.detections.max(1) as f64,
                deviation_exceeds_half_width: fusion.deviation_exceeds_half_width,
                max_deviation_deg: fusion.max_deviation_rad.to_degrees(),
            },
            latency: latency.summary(),
        };
        let mut report = outcome.report();
        if let Some(recording) = &self.replay {
            report.replay = Some(Box::new(replay_check(recording, &self.tracks)));
        }
        Some(report)
    }

    /// Why each robot without a pose has none, from what the leader's camera made of the
    /// landmarks and of each member's column so far.
    pub(super) async fn why_uninitialized(&self, missing: &[String]) -> Vec<(String, String)> {
        let camera = match self.graph.as_ref().and_then(|g| g.fusion.as_ref()) {
            Some(f) => ractor::call!(f, FusionMsg::Stats).ok().map(|s| camera_tallies(&s)),
            None => None,
        };
        missing
            .iter()
            .map(|id| {
                let leader = self.config.robots.iter().any(|r| &r.id == id && r.role == Role::Leader);
                (id.clone(), crate::report::why_not_localized(camera.as_ref(), id, leader))
            })
            .collect()
    }
}

/// The fusion's tallies by landmark and by member id, with its failed landmark fixes.
fn camera_tallies(stats: &crate::actors::fusion::FusionStats) -> CameraTallies {
    let (mut landmarks, mut members) = (BTreeMap::new(), BTreeMap::new());
    for (target, tally) in &stats.targets {
        match target {
            TargetId::Landmark(id) => landmarks.insert(id.clone(), tally.clone()),
            TargetId::Member(id) => members.insert(id.clone(), tally.clone()),
        };
    }
    CameraTallies::new(landmarks, members, stats.rejected.iter().map(|(k, v)| (*k, *v)))
}

/// The replay's tracks against the recording's.
fn replay_check(recording: &Recording, tracks: &BTreeMap<String, Vec<TrackSample>>) -> ReplayCheck {
    ReplayCheck {
        recording: recording.path.display().to_string(),
        frames: recording.frames().to_owned(),
        truncated: recording.truncated.clone(),
        missing_devices: recording.missing_devices().iter().map(|(r, k)| format!("{r}/{k}")).collect(),
        skipped_messages: recording.skipped.clone(),
        robots: crate::report::replayed::compare(&recording.tracks(), tracks),
    }
}
