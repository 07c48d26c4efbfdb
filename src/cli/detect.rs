//! `fleetloc detect`: the twin-imaging detector, with a scenario's camera and target colours, over
//! recorded frames (a directory of images or anything OpenCV opens) or over generated degraded
//! frames; per frame what it found, optionally annotated frames and a CSV, and — with a truth
//! sidecar — recall, false detections and bearing error.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use opencv::core::{Mat, Point, Rect, Scalar, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};

use crate::eval::detection::{
    laser_table, percentile, run_set, table, Degradation, FrameSetSpec, FrameTruth, Tally,
};
use crate::vision::calibrate::image_files;
use crate::vision::twin::{FrameDetections, TwinDetector, TwinParams};

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["images", "video", "generate"])))]
pub struct DetectArgs {
    /// Scenario file (the leader's camera intrinsics and readout, the target colours); without it
    /// the embedded default.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A directory of frames (.png, .jpg, .bmp, .tif), taken in name order.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// A video file, image pattern (`frames/%04d.png`), device (`0`) or stream URL: whatever
    /// OpenCV opens.
    #[arg(long)]
    pub video: Option<String>,
    /// Instead of recorded frames: N generated frames for each camera degradation (and all of them
    /// at once), scored against their truth; prints the table the README shows.
    #[arg(long, value_name = "N")]
    pub generate: Option<u64>,
    /// With `--generate`: only this degradation (clean, motion_blur, defocus, exposure, vignetting,
    /// white_balance, jpeg, rolling_shutter, distractors, partly_hidden, all).
    #[arg(long, requires = "generate")]
    pub degradation: Option<Degradation>,
    /// With `--generate`: the seed of the scenes.
    #[arg(long, default_value = "1")]
    pub seed: u64,
    /// Truth of the frames (JSON lines, one per frame, as `--generate --out` writes them); without
    /// it, `truth.jsonl` in the images directory when there is one.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Frames are unrelated scenes (a generated set): forget the tracked regions between frames.
    #[arg(long)]
    pub no_tracking: bool,
    /// Write annotated frames and detections.csv here (with `--generate`: the frames and their
    /// truth, a directory per degradation).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print only the summary, not a line per frame.
    #[arg(long)]
    pub quiet: bool,
}

pub fn detect(args: &DetectArgs) -> anyhow::Result<()> {
    let cfg = super::load_config(args.config.as_ref())?;
    let spec = FrameSetSpec::from_config(&cfg)?;
    if let Some(n) = args.generate {
        return generated(args, &spec, n);
    }
    let readout_s = cfg.leader().and_then(|l| l.camera.as_ref()).map_or(0.0, |c| c.readout_ms * 1e-3);
    let mut detector = TwinDetector::new(
        spec.intrinsics,
        spec.targets.clone(),
        TwinParams { readout_s, ..TwinParams::default() },
    );
    let truth_path = args
        .truth
        .clone()
        .or_else(|| args.images.as_ref().map(|d| d.join("truth.jsonl")).filter(|p| p.exists()));
    let truths = match &truth_path {
        Some(p) => read_truth(p)?,
        None => BTreeMap::new(),
    };
    let mut csv = match &args.out {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let mut w = std::io::BufWriter::new(std::fs::File::create(dir.join("detections.csv"))?);
            writeln!(
                w,
                "frame,target,bearing_deg,sigma_deg,row_time_ms,angular_width_deg,u_px,v_px,width_px,confidence,truncated,tracked,stage1_us,stage2_us,truth_deg,error_deg,laser"
            )?;
            Some(w)
        }
        None => None,
    };
    let mut tally = Tally::default();
    let mut frames = 0u64;
    let mut each = |name: &str, image: Mat| -> anyhow::Result<()> {
        frames += 1;
        if args.no_tracking {
            detector.forget_regions();
        }
        let found = detector.detect(&image).with_context(|| format!("frame {name}"))?;
        let truth = truths.get(name);
        match truth {
            Some(t) => tally.add(t, &found, &spec),
            None => tally.count(&found),
        }
        if !args.quiet {
            println!("{}", frame_line(name, &found));
        }
        if let Some(w) = csv.as_mut() {
            for d in &found.detections {
                let truth_deg = truth
                    .and_then(|t| {
                        t.targets.iter().find(|x| x.target == d.target).map(|x| t.bearing_at(x, d.row_time_s))
                    })
                    .map(f64::to_degrees);
                writeln!(
                    w,
                    "{name},{},{:.5},{:.5},{:.3},{:.4},{:.3},{:.3},{:.3},{:.3},{},{},{},{:.1},{},{},{}",
                    target_name(&d.target),
                    d.bearing_rad.to_degrees(),
                    d.bearing_sigma_rad.to_degrees(),
                    d.row_time_s * 1e3,
                    d.angular_width_rad.to_degrees(),
                    d.u_px,
                    d.v_px,
                    d.width_px,
                    d.confidence,
                    d.truncated,
                    d.tracked,
                    found.stage1_us.map_or(String::new(), |s| format!("{s:.1}")),
                    d.stage2_us,
                    truth_deg.map_or(String::new(), |t| format!("{t:.5}")),
                    truth_deg.map_or(String::new(), |t| format!("{:.5}", d.bearing_rad.to_degrees() - t)),
                    // What fusion's laser checks made of it, where the truth has the scan.
                    match truth.and_then(|t| spec.laser_verdict(t, d)) {
                        Some(Ok(_)) => "fused".to_string(),
                        Some(Err(why)) => why.to_string(),
                        None => String::new(),
                    },
                )?;
            }
        }
        if let Some(dir) = &args.out {
            let annotated = annotate(&image, &found)?;
            let file = dir.join(Path::new(name).with_extension("png").file_name().unwrap_or_default());
            imgcodecs::imwrite(&file.to_string_lossy(), &annotated, &Vector::new())?;
        }
        Ok(())
    };
    if let Some(dir) = &args.images {
        for path in image_files(dir)? {
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let image = imgcodecs::imread(&path.to_string_lossy(), imgcodecs::IMREAD_COLOR)?;
            anyhow::ensure!(!image.empty(), "{}: not an image OpenCV can read", path.display());
            each(&name, image)?;
        }
    } else if let Some(uri) = &args.video {
        let mut cap = match uri.parse::<i32>() {
            Ok(i) => videoio::VideoCapture::new(i, videoio::CAP_ANY)?,
            Err(_) => videoio::VideoCapture::from_file(uri, videoio::CAP_ANY)?,
        };
        anyhow::ensure!(
            cap.is_opened()?,
            "{uri}: OpenCV cannot open it (a file, an image pattern, a device index or a URL)"
        );
        let mut i = 0u64;
        loop {
            let mut image = Mat::default();
            if !cap.read(&mut image)? || image.empty() {
                break;
            }
            each(&format!("{i:05}"), image)?;
            i += 1;
        }
    }
    if let Some(mut w) = csv {
        w.flush()?;
    }
    println!("{frames} frames; {}", timing(&tally));
    if !truths.is_empty() {
        let rows = [("recorded".to_string(), tally)];
        print!("{}", table(&rows));
        print!("{}", laser_table(&rows));
    }
    Ok(())
}

fn generated(args: &DetectArgs, spec: &FrameSetSpec, n: u64) -> anyhow::Result<()> {
    let degradations: Vec<Degradation> = match args.degradation {
        Some(d) => vec![d],
        None => Degradation::ALL.to_vec(),
    };
    // Two workers (the machines have two cores), each taking every other degradation.
    let results: Vec<anyhow::Result<(Degradation, Tally)>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..2)
            .map(|w| {
                let mine: Vec<Degradation> = degradations.iter().copied().skip(w).step_by(2).collect();
                scope.spawn(move || {
                    mine.into_iter()
                        .map(|d| {
                            let out = args.out.as_ref().map(|o| o.join(d.as_str()));
                            let tally = run_set(spec, d, n, args.seed, out.as_deref())?;
                            eprintln!("{}: {n} frames done", d.as_str());
                            Ok((d, tally))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|_| vec![Err(anyhow::anyhow!("a worker panicked"))]))
            .collect()
    });
    let mut rows = Vec::new();
    for r in results {
        let (d, t) = r?;
        rows.push((d, t));
    }
    rows.sort_by_key(|(d, _)| *d);
    let rows: Vec<(String, Tally)> = rows.into_iter().map(|(d, t)| (d.as_str().to_string(), t)).collect();
    print!("{}", table(&rows));
    println!("\nThe same detections through fusion's laser checks (a first sighting: no estimate to predict from):\n");
    print!("{}", laser_table(&rows));
    let mut all = Tally::default();
    for (_, t) in &rows {
        all.stage1_us.extend(&t.stage1_us);
        all.stage2_us.extend(&t.stage2_us);
    }
    println!("{}", timing(&all));
    Ok(())
}

/// Stage times over the frames (this build, this machine).
fn timing(t: &Tally) -> String {
    format!(
        "stage 1 p50 {:.2} ms, p99 {:.2} ms ({} frames); stage 2 p50 {:.3} ms, p99 {:.3} ms per target",
        percentile(&t.stage1_us, 0.5) * 1e-3,
        percentile(&t.stage1_us, 0.99) * 1e-3,
        t.stage1_us.len(),
        percentile(&t.stage2_us, 0.5) * 1e-3,
        percentile(&t.stage2_us, 0.99) * 1e-3,
    )
}

fn target_name(t: &crate::vision::detect::TargetId) -> String {
    match t {
        crate::vision::detect::TargetId::Landmark(id) => format!("landmark:{id}"),
        crate::vision::detect::TargetId::Member(id) => format!("member:{id}"),
    }
}

fn frame_line(name: &str, found: &FrameDetections) -> String {
    let mut parts: Vec<String> = found
        .detections
        .iter()
        .map(|d| {
            format!(
                "{} {:+.4}° σ {:.4}° width {:.3}° conf {:.2}{}{} ({:.0} µs)",
                target_name(&d.target),
                d.bearing_rad.to_degrees(),
                d.bearing_sigma_rad.to_degrees(),
                d.angular_width_rad.to_degrees(),
                d.confidence,
                if d.tracked { " tracked" } else { "" },
                if d.truncated { " TRUNCATED" } else { "" },
                d.stage2_us,
            )
        })
        .collect();
    parts.extend(
        found.occluded.iter().map(|(h, by)| format!("{} hidden by {}", target_name(h), target_name(by))),
    );
    parts.extend(found.rejected.iter().map(|(t, why)| format!("{} refused: {why}", target_name(t))));
    let stage1 = found.stage1_us.map_or(String::new(), |s| format!(" [stage 1 {:.2} ms]", s * 1e-3));
    format!("{name}:{stage1} {}", if parts.is_empty() { "nothing".into() } else { parts.join("; ") })
}

/// The frame with each detection's region, measured centre line and label drawn on it.
fn annotate(image: &Mat, found: &FrameDetections) -> anyhow::Result<Mat> {
    let mut out = image.try_clone()?;
    let green = Scalar::new(0.0, 255.0, 0.0, 0.0);
    for d in &found.detections {
        let r = d.region;
        imgproc::rectangle(
            &mut out,
            Rect::new(r.x - 2, r.y - 2, r.width + 4, r.height + 4),
            green,
            1,
            imgproc::LINE_8,
            0,
        )?;
        for edge in [d.u_px - 0.5 * d.width_px, d.u_px + 0.5 * d.width_px] {
            let x = edge.round() as i32;
            imgproc::line(
                &mut out,
                Point::new(x, r.y),
                Point::new(x, r.y + r.height),
                Scalar::new(255.0, 255.0, 0.0, 0.0),
                1,
                imgproc::LINE_8,
                0,
            )?;
        }
        let label = format!("{} {:+.3}", target_name(&d.target), d.bearing_rad.to_degrees());
        imgproc::put_text(
            &mut out,
            &label,
            Point::new(r.x, (r.y - 6).max(10)),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.4,
            green,
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    Ok(out)
}

/// A truth sidecar: one [`FrameTruth`] per line, keyed by frame name.
fn read_truth(path: &Path) -> anyhow::Result<BTreeMap<String, FrameTruth>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let t: FrameTruth = serde_json::from_str(line).with_context(|| {
            format!(
                "{} line {}: not a frame's truth (as `detect --generate --out` writes)",
                path.display(),
                i + 1
            )
        })?;
        out.insert(t.frame.clone(), t);
    }
    Ok(out)
}
