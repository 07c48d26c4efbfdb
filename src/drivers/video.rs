//! A real camera over OpenCV's `VideoCapture`: a device (`0`, `device:0`, `/dev/video0`), a video
//! file, an image sequence (`frames/%04d.png`, numbered from 0) or a stream URL (`rtsp://…`,
//! `http://…`), behind the same trait as the simulated camera.
//!
//! Stamps: a live source's frame is stamped when it is read, minus the configured capture latency;
//! a recorded one (file or image sequence) plays at its own frame rate from the moment it was
//! opened, each frame stamped with its media time on the driver's clock. The end of a recording, or
//! a device that stops delivering, is a driver failure (the supervisor restarts it: a recording
//! starts over).

use std::sync::Arc;

use opencv::core::{Mat, CV_8UC3};
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::clock::Clock;
use super::{CameraFrame, DriverError, Source};

/// Where frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum VideoSource {
    /// A capture device by index (`0`, `device:0`).
    Device(i32),
    /// A device node, a file, an image-sequence pattern or a URL: whatever OpenCV opens.
    Path(String),
}

impl std::str::FromStr for VideoSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s.is_empty() {
            return Err("a camera source is a device index, a file, an image pattern or a URL".into());
        }
        let index = s.strip_prefix("device:").unwrap_or(s);
        match index.parse::<i32>() {
            Ok(i) if i >= 0 => Ok(VideoSource::Device(i)),
            Ok(i) => Err(format!("camera device index {i} is negative")),
            Err(_) if s.starts_with("device:") => {
                Err(format!("{s:?}: device: takes an index, e.g. device:0"))
            }
            Err(_) => Ok(VideoSource::Path(s.to_owned())),
        }
    }
}

impl VideoSource {
    /// A recording plays at its media time; anything else is live.
    fn is_recording(&self) -> bool {
        match self {
            VideoSource::Device(_) => false,
            VideoSource::Path(p) => !(p.starts_with("/dev/") || p.contains("://")),
        }
    }
}

/// A camera read through OpenCV's `VideoCapture`.
pub struct VideoCamera {
    source: VideoSource,
    capture: VideoCapture,
    clock: Arc<dyn Clock>,
    /// Subtracted from a live frame's read time.
    latency_ns: i64,
    opened_ns: i64,
    fps: f64,
    /// An image sequence: no media time, frames paced at `fps`.
    sequence: bool,
    frames: u64,
    /// A frame read ahead of its media time (recordings).
    ahead: Option<(i64, Mat)>,
}

fn open_error(source: &VideoSource, what: impl std::fmt::Display) -> DriverError {
    DriverError::Disconnected(format!("camera {source:?}: {what}"))
}

impl VideoCamera {
    /// Opens a source. `rate_hz` paces a recording that has no frame rate of its own (an image
    /// sequence).
    pub fn open(
        source: VideoSource,
        clock: Arc<dyn Clock>,
        latency_ns: i64,
        rate_hz: f64,
    ) -> Result<Self, DriverError> {
        let capture = match &source {
            VideoSource::Device(i) => VideoCapture::new(*i, videoio::CAP_ANY),
            // A printf pattern is an image sequence: OpenCV's own reader, not a video backend's.
            VideoSource::Path(p) if p.contains('%') => VideoCapture::from_file(p, videoio::CAP_IMAGES),
            VideoSource::Path(p) => VideoCapture::from_file(p, videoio::CAP_ANY),
        }
        .map_err(|e| open_error(&source, e))?;
        if !capture.is_opened().map_err(|e| open_error(&source, e))? {
            return Err(open_error(&source, "cannot be opened (no such device or file, or no codec for it)"));
        }
        let sequence = matches!(&source, VideoSource::Path(p) if p.contains('%'));
        let fps = if sequence { rate_hz } else { capture.get(videoio::CAP_PROP_FPS).unwrap_or(0.0) };
        let opened_ns = clock.now_ns();
        Ok(Self { source, capture, clock, latency_ns, opened_ns, fps, sequence, frames: 0, ahead: None })
    }

    fn read(&mut self) -> Result<Option<Mat>, DriverError> {
        let mut frame = Mat::default();
        let got = self
            .capture
            .read(&mut frame)
            .map_err(|e| DriverError::Fault(format!("camera {:?}: {e}", self.source)))?;
        if !got || frame.empty() {
            return Ok(None);
        }
        if frame.typ() != CV_8UC3 {
            return Err(DriverError::Corrupt(format!(
                "camera {:?}: frame of OpenCV type {} (8-bit BGR expected)",
                self.source,
                frame.typ()
            )));
        }
        Ok(Some(frame))
    }

    /// Media time of the frame just read (from the recording's start), falling back to its index
    /// and the frame rate (image sequences have no media time; without a rate, 10 Hz).
    fn media_ns(&self) -> i64 {
        let ms =
            if self.sequence { 0.0 } else { self.capture.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(0.0) };
        if ms > 0.0 && ms.is_finite() {
            return (ms * 1e6) as i64;
        }
        let fps = if self.fps > 0.0 && self.fps.is_finite() { self.fps } else { 10.0 };
        crate::model::time::secs_to_ns(self.frames as f64 / fps)
    }
}

impl Source<CameraFrame> for VideoCamera {
    fn poll(&mut self) -> Result<Vec<CameraFrame>, DriverError> {
        if !self.source.is_recording() {
            let Some(image) = self.read()? else {
                return Err(DriverError::Disconnected(format!("camera {:?}: no frame", self.source)));
            };
            self.frames += 1;
            return Ok(vec![CameraFrame { stamp_ns: self.clock.now_ns() - self.latency_ns, image }]);
        }
        // A recording: every frame whose media time has come.
        let now = self.clock.now_ns();
        let mut out = Vec::new();
        loop {
            let (stamp_ns, image) = match self.ahead.take() {
                Some(f) => f,
                None => match self.read()? {
                    Some(image) => (self.opened_ns + self.media_ns(), image),
                    None if out.is_empty() => {
                        return Err(DriverError::Disconnected(format!(
                            "camera {:?}: end of the recording after {} frames",
                            self.source, self.frames
                        )))
                    }
                    None => return Ok(out),
                },
            };
            if stamp_ns > now {
                self.ahead = Some((stamp_ns, image));
                return Ok(out);
            }
            self.frames += 1;
            out.push(CameraFrame { stamp_ns, image });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::clock::ManualClock;
    use crate::drivers::sim::render::{render, RenderScene};
    use crate::drivers::sim::scene::Cylinder;
    use crate::model::camera::CameraPose;
    use crate::model::pose::Pose2;
    use crate::vision::detect::TargetId;
    use crate::vision::twin::{ColorTarget, TwinDetector, TwinParams};
    use nalgebra::Point2;
    use opencv::core::{Size, Vector};
    use opencv::videoio::VideoWriter;

    /// Ten frames of a red column walking across the view.
    fn frames() -> Vec<Mat> {
        let k = crate::config::paper_camera();
        let camera = CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.0), height_m: 0.8 };
        (0..10)
            .map(|i| {
                let column = Cylinder {
                    centre: Point2::new(3.0, -0.8 + 0.16 * i as f64),
                    radius_m: 0.04,
                    z_bottom_m: 0.25,
                    z_top_m: 0.6,
                    color_rgb: [255, 0, 0],
                    owner: None,
                };
                render(&RenderScene {
                    intrinsics: k,
                    camera,
                    cylinders: vec![column],
                    noise_sigma: 2.0,
                    seed: i,
                    effects: None,
                })
                .unwrap()
            })
            .collect()
    }

    fn bearings(images: &[Mat]) -> Vec<f64> {
        let target = ColorTarget {
            id: TargetId::Member("r".into()),
            color_rgb: [255, 0, 0],
            radius_m: 0.04,
            span: None,
        };
        let mut det = TwinDetector::new(crate::config::paper_camera(), vec![target], TwinParams::default());
        images.iter().map(|im| det.detect(im).unwrap().detections[0].bearing_rad).collect()
    }

    fn write(path: &str, fourcc: i32, images: &[Mat]) {
        let mut w = VideoWriter::new(path, fourcc, 10.0, Size::new(640, 480), true).unwrap();
        assert!(w.is_opened().unwrap(), "no writer for {path}");
        for im in images {
            w.write(im).unwrap();
        }
        w.release().unwrap();
    }

    /// Reads a recording back through the driver, its clock past the end.
    fn read_back(source: &str) -> (Vec<CameraFrame>, DriverError) {
        let clock = Arc::new(ManualClock::new(0));
        let mut cam = VideoCamera::open(source.parse().unwrap(), clock.clone(), 0, 10.0).unwrap();
        clock.set(250_000_000); // 0.25 s: the first three frames at 10 Hz are due
        let mut frames = cam.poll().unwrap();
        assert_eq!(frames.len(), 3, "frames at 0, 0.1 and 0.2 s");
        clock.set(10_000_000_000);
        frames.extend(cam.poll().unwrap());
        let end = cam.poll().unwrap_err();
        (frames, end)
    }

    #[test]
    fn a_written_video_reads_back_with_the_same_bearings() {
        let images = frames();
        let truth = bearings(&images);
        let dir = std::env::temp_dir().join(format!("fleetloc-video-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Lossless: an image sequence (numbered from 0, as OpenCV's reader wants) gives the very
        // same bearings.
        for (i, im) in images.iter().enumerate() {
            let path = dir.join(format!("frame{i:03}.png")).display().to_string();
            assert!(opencv::imgcodecs::imwrite(&path, im, &Vector::new()).unwrap());
        }
        let pattern = dir.join("frame%03d.png").display().to_string();
        let (seq, end) = read_back(&pattern);
        assert_eq!(seq.len(), 10);
        assert!(matches!(end, DriverError::Disconnected(_)), "{end:?}");
        let stamps: Vec<i64> = seq.iter().map(|f| f.stamp_ns).collect();
        assert_eq!(stamps, (0..10).map(|i| i * 100_000_000).collect::<Vec<_>>());
        let decoded: Vec<Mat> = seq.into_iter().map(|f| f.image).collect();
        assert_eq!(bearings(&decoded), truth);
        // A compressed video (Motion JPEG): the same bearings to a hundredth of a degree.
        let avi = dir.join("walk.avi").display().to_string();
        write(&avi, VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap(), &images);
        let (video, _) = read_back(&avi);
        assert_eq!(video.len(), 10);
        let decoded: Vec<Mat> = video.into_iter().map(|f| f.image).collect();
        for (got, want) in bearings(&decoded).iter().zip(&truth) {
            assert!((got - want).abs().to_degrees() < 0.01, "{got} vs {want}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn sources_parse_and_a_missing_one_is_a_clear_failure() {
        assert_eq!("0".parse::<VideoSource>(), Ok(VideoSource::Device(0)));
        assert_eq!("device:2".parse::<VideoSource>(), Ok(VideoSource::Device(2)));
        assert!("device:x".parse::<VideoSource>().is_err());
        assert!("-1".parse::<VideoSource>().is_err());
        assert!("".parse::<VideoSource>().is_err());
        assert_eq!("rtsp://cam/1".parse::<VideoSource>(), Ok(VideoSource::Path("rtsp://cam/1".into())));
        let clock = Arc::new(ManualClock::new(0));
        let Err(e) = VideoCamera::open("/nonexistent/video.avi".parse().unwrap(), clock, 0, 10.0) else {
            panic!("a missing file opened")
        };
        assert!(
            matches!(e, DriverError::Disconnected(_)) && e.to_string().contains("/nonexistent/video.avi"),
            "{e}"
        );
    }
}
