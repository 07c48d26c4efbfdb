//! The detector on frames like a real camera's ([`super::frames`]): [`Tally`] scores what it found
//! against their truth — recall over the targets in clear view, false detections, bearing error
//! (and its ratio to the σ the detector gave), and what became of partly hidden ones. Where the
//! frames have the leader's scan, each detection is also put through fusion's laser checks: how
//! many false and biased detections would still be fused, and what the checks cost in targets.
//!
//! A rolling shutter exposes each row at its own time: a detection's truth is the target's bearing
//! at its `row_time_s`, the camera having turned at `turn_rad_s` since the frame's middle row.

use std::collections::BTreeMap;

use serde::Serialize;

pub use super::frames::{Degradation, FrameSetSpec, FrameTruth, TargetTruth, Visibility};
use crate::report::rms;
use crate::vision::detect::TargetId;
use crate::vision::twin::FrameDetections;

/// A detection this far from its target's true bearing measured something else.
pub const FALSE_MATCH_DEG: f64 = 0.5;
/// A partly hidden target's bearing this far off is biased by what hides it.
pub const BIASED_DEG: f64 = 0.15;

/// What the detector did on a set of frames, against their truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Tally {
    pub frames: u64,
    /// Targets in clear view, and how many of them were found (on their bearing).
    pub clear: u64,
    pub found: u64,
    /// Detections of a target that is not in view, or far from its bearing (something else), that
    /// a consumer would take as a measurement.
    pub false_detections: u64,
    /// The same, but flagged as cut by the frame's border (confidence ≤ 0.25; fusion never uses
    /// them): a blob of the colour at the border cannot be judged by its shape.
    pub false_cut: u64,
    /// Bearing error of each clear target found, rad, and that error over the σ the detector gave.
    #[serde(skip)]
    pub errors_rad: Vec<f64>,
    #[serde(skip)]
    pub z: Vec<f64>,
    /// Partly hidden targets: how many, how many were reported, and how many of those were biased
    /// beyond [`BIASED_DEG`].
    pub partly_hidden: u64,
    pub partly_hidden_reported: u64,
    pub partly_hidden_biased: u64,
    /// Detections flagged as cut by the frame's border (their bearing biased: not fused).
    pub truncated_reported: u64,
    /// Frames with a laser scan: the detections below went through fusion's laser checks.
    pub laser_frames: u64,
    /// False detections (not flagged cut) that fusion's laser checks would still have fused.
    pub false_fused: u64,
    /// Partly hidden targets' detections fused, and those of them biased beyond [`BIASED_DEG`].
    pub partly_hidden_fused: u64,
    pub partly_hidden_fused_biased: u64,
    /// Clear targets found on their bearing that the laser checks refused, by reason.
    pub clear_refused_by_laser: BTreeMap<String, u64>,
    /// Blobs refused as not the target's column, by reason.
    pub refused: BTreeMap<String, u64>,
    /// Stage times, µs: stage 1 per frame it ran on, stage 2 per target.
    #[serde(skip)]
    pub stage1_us: Vec<f64>,
    #[serde(skip)]
    pub stage2_us: Vec<f64>,
}

impl Tally {
    /// Scores one frame's detections against its truth.
    pub fn add(&mut self, truth: &FrameTruth, found: &FrameDetections, spec: &FrameSetSpec) {
        self.count(found);
        if truth.scan.is_some() {
            self.laser_frames += 1;
        }
        let mut seen: Vec<&TargetId> = Vec::new();
        for d in &found.detections {
            let truth_of = truth.targets.iter().find(|t| t.target == d.target);
            let error = truth_of.map(|t| d.bearing_rad - truth.bearing_at(t, d.row_time_s));
            // Something that is not the target: the target is not in view, or the detection is far
            // from its bearing — unless the target is partly hidden (then it is the target's visible
            // part, biased: counted apart) or cut by the border and flagged so.
            let wrong = match (truth_of, error) {
                (Some(t), Some(e)) => match t.visibility {
                    Visibility::Hidden | Visibility::OutOfView => true,
                    Visibility::PartlyHidden => false,
                    Visibility::Truncated if d.truncated => false,
                    _ => e.abs().to_degrees() > FALSE_MATCH_DEG,
                },
                _ => true,
            };
            let fused = spec.laser_verdict(truth, d);
            if wrong {
                *if d.truncated { &mut self.false_cut } else { &mut self.false_detections } += 1;
                if matches!(fused, Some(Ok(_))) {
                    self.false_fused += 1;
                }
                continue;
            }
            let (Some(t), Some(error)) = (truth_of, error) else { continue };
            match t.visibility {
                // Reported as cut by the border: flagged biased, not fused.
                _ if d.truncated => self.truncated_reported += 1,
                Visibility::Clear => {
                    seen.push(&d.target);
                    self.errors_rad.push(error);
                    self.z.push(error / d.bearing_sigma_rad.max(1e-12));
                    if let Some(Err(why)) = fused {
                        *self.clear_refused_by_laser.entry(why.to_string()).or_default() += 1;
                    }
                }
                Visibility::PartlyHidden => {
                    let biased = error.abs().to_degrees() > BIASED_DEG;
                    self.partly_hidden_reported += 1;
                    self.partly_hidden_biased += u64::from(biased);
                    if matches!(fused, Some(Ok(_))) {
                        self.partly_hidden_fused += 1;
                        self.partly_hidden_fused_biased += u64::from(biased);
                    }
                }
                _ => {}
            }
        }
        for t in &truth.targets {
            match t.visibility {
                Visibility::Clear => {
                    self.clear += 1;
                    if seen.contains(&&t.target) {
                        self.found += 1;
                    }
                }
                Visibility::PartlyHidden => self.partly_hidden += 1,
                _ => {}
            }
        }
    }

    /// Counts a frame without its truth: the frame, its stage times and its refusals.
    pub fn count(&mut self, found: &FrameDetections) {
        self.frames += 1;
        self.stage1_us.extend(found.stage1_us);
        self.stage2_us.extend(found.detections.iter().map(|d| d.stage2_us));
        for (_, why) in &found.rejected {
            *self.refused.entry(why.to_string()).or_default() += 1;
        }
    }

    pub fn recall(&self) -> f64 {
        if self.clear == 0 {
            return f64::NAN;
        }
        self.found as f64 / self.clear as f64
    }

    pub fn false_per_1000_frames(&self) -> f64 {
        1000.0 * self.false_detections as f64 / self.frames.max(1) as f64
    }

    /// False detections fusion's laser checks would still take, per 1 000 frames with a scan.
    pub fn false_fused_per_1000_frames(&self) -> f64 {
        1000.0 * self.false_fused as f64 / self.laser_frames.max(1) as f64
    }

    /// Clear targets found whose detection the laser checks refused, all reasons.
    pub fn clear_refused(&self) -> u64 {
        self.clear_refused_by_laser.values().sum()
    }

    pub fn rms_deg(&self) -> f64 {
        rms(&self.errors_rad).to_degrees()
    }

    pub fn p99_deg(&self) -> f64 {
        percentile(&self.errors_rad.iter().map(|e| e.abs()).collect::<Vec<_>>(), 0.99).to_degrees()
    }

    /// RMS of error / σ: 1 when the detector's σ is honest.
    pub fn z_rms(&self) -> f64 {
        rms(&self.z)
    }
}

/// The `q` quantile (nearest rank) of a sample.
pub fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[rank - 1]
}

/// A markdown table of tallies, one row each.
pub fn table(rows: &[(String, Tally)]) -> String {
    let mut out = String::from(
        "| frames | degradation | clear targets | recall | false / 1000 frames | and flagged cut | bearing RMS | p99 | error/σ RMS | partly hidden: reported / biased | refused blobs |\n\
         |---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for (name, t) in rows {
        let refused: Vec<String> = t.refused.iter().map(|(k, v)| format!("{k} {v}")).collect();
        out.push_str(&format!(
            "| {} | {} | {} | {:.2} % | {:.2} | {:.2} | {:.4}° | {:.4}° | {:.2} | {} of {} / {} | {} |\n",
            t.frames,
            name,
            t.clear,
            100.0 * t.recall(),
            t.false_per_1000_frames(),
            1000.0 * t.false_cut as f64 / t.frames.max(1) as f64,
            t.rms_deg(),
            t.p99_deg(),
            t.z_rms(),
            t.partly_hidden_reported,
            t.partly_hidden,
            t.partly_hidden_biased,
            refused.join(", "),
        ));
    }
    out
}

/// A markdown table of what fusion's laser checks made of the detections, one row per tally with
/// scans: the false and biased detections still fused, and the clear targets refused.
pub fn laser_table(rows: &[(String, Tally)]) -> String {
    let mut out = String::from(
        "| degradation | frames with a scan | false fused / 1000 frames | partly hidden: fused / biased | clear targets refused |\n\
         |---|---:|---:|---:|---|\n",
    );
    for (name, t) in rows.iter().filter(|(_, t)| t.laser_frames > 0) {
        let refused: Vec<String> = t.clear_refused_by_laser.iter().map(|(k, v)| format!("{k} {v}")).collect();
        out.push_str(&format!(
            "| {} | {} | {:.2} | {} / {} | {} of {} {} |\n",
            name,
            t.laser_frames,
            t.false_fused_per_1000_frames(),
            t.partly_hidden_fused,
            t.partly_hidden_fused_biased,
            t.clear_refused(),
            t.found,
            if refused.is_empty() { String::new() } else { format!("({})", refused.join(", ")) },
        ));
    }
    out
}

/// Runs the detector over `frames` frames of one degradation (seeded: the same frames every time),
/// one detector throughout (its colours learned from frame to frame, its regions forgotten: each
/// frame is a new scene). With `out`, the frames are written there as PNG with `truth.jsonl`.
pub fn run_set(
    spec: &FrameSetSpec,
    degradation: Degradation,
    frames: u64,
    seed: u64,
    out: Option<&std::path::Path>,
) -> anyhow::Result<Tally> {
    use std::io::Write;
    let mut tally = Tally::default();
    let mut detector: Option<crate::vision::twin::TwinDetector> = None;
    let mut sidecar = match out {
        Some(dir) => {
            std::fs::create_dir_all(dir)?;
            Some(std::io::BufWriter::new(std::fs::File::create(dir.join("truth.jsonl"))?))
        }
        None => None,
    };
    for index in 0..frames {
        let (image, truth, readout_s) = spec.frame(degradation, seed, index)?;
        let det = detector.get_or_insert_with(|| {
            crate::vision::twin::TwinDetector::new(
                spec.intrinsics,
                spec.targets.clone(),
                FrameSetSpec::params(readout_s),
            )
        });
        det.forget_regions();
        let found = det.detect(&image)?;
        tally.add(&truth, &found, spec);
        if let (Some(dir), Some(w)) = (out, sidecar.as_mut()) {
            opencv::imgcodecs::imwrite(
                &dir.join(&truth.frame).to_string_lossy(),
                &image,
                &opencv::core::Vector::new(),
            )?;
            writeln!(w, "{}", serde_json::to_string(&truth)?)?;
        }
    }
    if let Some(mut w) = sidecar {
        w.flush()?;
    }
    Ok(tally)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use opencv::core::Mat;

    fn spec() -> FrameSetSpec {
        FrameSetSpec::from_config(&Config::embedded_default().unwrap()).unwrap()
    }

    #[test]
    fn a_frame_and_its_truth_are_the_same_for_the_same_seed() {
        let s = spec();
        let (a, ta, _) = s.frame(Degradation::All, 7, 3).unwrap();
        let (b, tb, _) = s.frame(Degradation::All, 7, 3).unwrap();
        assert_eq!(ta, tb);
        let mut diff = Mat::default();
        opencv::core::absdiff(&a, &b, &mut diff).unwrap();
        assert_eq!(opencv::core::norm(&diff, opencv::core::NORM_L1, &opencv::core::no_array()).unwrap(), 0.0);
        assert!(!ta.targets.is_empty());
    }

    #[test]
    fn a_partly_hidden_target_is_labelled_so() {
        let s = spec();
        let labels: Vec<Visibility> = (0..20)
            .flat_map(|i| s.frame(Degradation::PartlyHidden, 1, i).unwrap().1.targets)
            .map(|t| t.visibility)
            .collect();
        assert!(labels.contains(&Visibility::PartlyHidden), "{labels:?}");
        assert!(labels.contains(&Visibility::Clear), "{labels:?}");
    }

    #[test]
    fn the_tally_counts_a_wrong_bearing_as_false_and_a_missed_target_against_recall() {
        use crate::vision::twin::{Region, TargetDetection};
        let id = TargetId::Member("m".into());
        let truth = FrameTruth {
            frame: "0.png".into(),
            degradation: Degradation::Clean,
            turn_rad_s: 0.0,
            targets: vec![TargetTruth {
                target: id.clone(),
                bearing_rad: 0.1,
                range_m: 3.0,
                visibility: Visibility::Clear,
                hidden_fraction: 0.0,
            }],
            scan: None,
        };
        let detection = |bearing_rad: f64| TargetDetection {
            target: id.clone(),
            bearing_rad,
            bearing_sigma_rad: 1e-4,
            row_time_s: 0.0,
            u_px: 0.0,
            v_px: 0.0,
            width_px: 10.0,
            angular_width_rad: 0.02,
            region: Region { x: 0, y: 0, width: 1, height: 1 },
            column_rgb: [255, 0, 0],
            confidence: 1.0,
            truncated: false,
            tracked: false,
            stage2_us: 1.0,
        };
        let (s, mut t) = (spec(), Tally::default());
        t.add(&truth, &FrameDetections { detections: vec![detection(0.1 + 2e-4)], ..Default::default() }, &s);
        t.add(&truth, &FrameDetections { detections: vec![detection(0.2)], ..Default::default() }, &s);
        t.add(&truth, &FrameDetections::default(), &s);
        assert_eq!((t.frames, t.clear, t.found, t.false_detections), (3, 3, 1, 1));
        assert!((t.z_rms() - 2.0).abs() < 1e-6, "{}", t.z_rms());
        assert!((t.rms_deg() - 2e-4f64.to_degrees()).abs() < 1e-9);
    }

    /// The detector on every degradation at moderate strength: the targets on a small set
    /// (the README's figures are `fleetloc detect --generate` on 2 000 frames each).
    #[test]
    fn the_detector_holds_up_on_degraded_frames() {
        let s = spec();
        let mut rows = Vec::new();
        for d in Degradation::ALL {
            let t = run_set(&s, d, 40, 11, None).unwrap();
            rows.push((d.as_str().to_string(), t));
        }
        eprintln!("{}", table(&rows));
        for (name, t) in &rows {
            assert!(t.recall() >= 0.97, "{name}: recall {:.3}", t.recall());
            assert!(t.false_detections <= 1, "{name}: {} false detections", t.false_detections);
            assert!(t.rms_deg() <= 0.05, "{name}: bearing RMS {:.4}°", t.rms_deg());
            // Through fusion's laser checks nothing false or biased is fused, at a small cost.
            assert_eq!(t.laser_frames, t.frames, "{name}: every generated frame has its scan");
            assert_eq!(t.false_fused, 0, "{name}: {} false detections fused", t.false_fused);
            assert_eq!(t.partly_hidden_fused_biased, 0, "{name}: biased partly hidden targets fused");
            assert!(
                t.clear_refused() * 20 <= t.found,
                "{name}: laser refused {} of {}",
                t.clear_refused(),
                t.found
            );
        }
        eprintln!("{}", laser_table(&rows));
    }

    #[test]
    fn a_false_detection_beside_a_target_is_refused_by_the_laser() {
        // The distractor and partly hidden sets hold false and biased detections the camera alone
        // takes (the README's table); on those frames the laser refuses every one, so this would
        // fail if the checks took what the camera could not tell apart.
        let s = spec();
        let mut t = Tally::default();
        for (d, frames) in [
            (Degradation::Distractors, [220, 1414, 1772, 1782]),
            (Degradation::PartlyHidden, [24, 246, 350, 504]),
        ] {
            let mut det = crate::vision::twin::TwinDetector::new(
                s.intrinsics,
                s.targets.clone(),
                FrameSetSpec::params(0.0),
            );
            // Frames where the camera alone is fooled (seed 1: found by `fleetloc detect --generate`).
            for index in frames {
                let (image, truth, _) = s.frame(d, 1, index).unwrap();
                det.forget_regions();
                t.add(&truth, &det.detect(&image).unwrap(), &s);
            }
        }
        assert!(t.false_detections + t.partly_hidden_biased > 0, "{t:?}");
        assert_eq!((t.false_fused, t.partly_hidden_fused_biased), (0, 0), "{t:?}");
    }
}
