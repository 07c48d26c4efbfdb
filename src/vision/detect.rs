//! Colour-column detection: each landmark and each member carries a column of a unique colour; we
//! threshold the frame in HSV for each colour, keep the largest blob, take its centroid column, and
//! undistort it into a bearing with the exact pinhole model (§III.C.2a).

use opencv::core::{self, Mat, Scalar, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::camera::CameraIntrinsics;

/// What a column belongs to.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", content = "id", rename_all = "snake_case")]
pub enum TargetId {
    Landmark(String),
    Member(String),
}

/// A colour to look for.
#[derive(Debug, Clone, PartialEq)]
pub struct ColorTarget {
    pub id: TargetId,
    pub color_rgb: [u8; 3],
}

/// One column found in a frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColumnDetection {
    pub target: TargetId,
    /// Centroid of the blob, pixels.
    pub u_px: f64,
    pub v_px: f64,
    /// Bearing in the camera frame (counter-clockwise positive, 0 on the optical axis).
    pub bearing_rad: f64,
    pub area_px: i32,
    /// Width of the blob's bounding box: with the column's known radius, a rough range.
    pub width_px: i32,
    /// The blob touches the left or right border: the column may be cut, its centre biased.
    /// (A column cut at the top or bottom still has its true centre column.)
    pub touches_border: bool,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisionError {
    #[error("empty frame")]
    Empty,
    #[error("frame is not 8-bit BGR (type {0})")]
    WrongType(i32),
    #[error("frame is {got_w}×{got_h}, the camera's calibration is for {want_w}×{want_h}")]
    WrongSize { got_w: i32, got_h: i32, want_w: u32, want_h: u32 },
    #[error("OpenCV: {0}")]
    OpenCv(String),
}

impl From<opencv::Error> for VisionError {
    fn from(e: opencv::Error) -> Self {
        VisionError::OpenCv(e.to_string())
    }
}

/// Smallest blob taken for a column (pixels).
const MIN_AREA_PX: i32 = 12;
/// Hue half-width (OpenCV hue units, 0–180) and the saturation / value floors of a column pixel.
const HUE_TOL: f64 = 9.0;
const MIN_SAT: f64 = 110.0;
const MIN_VAL: f64 = 70.0;

/// OpenCV hue (0–180) of an RGB colour.
pub fn hue_of(rgb: [u8; 3]) -> f64 {
    let [r, g, b] = rgb.map(|c| c as f64 / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    if d <= 0.0 {
        return 0.0;
    }
    let h = if max == r {
        60.0 * (((g - b) / d).rem_euclid(6.0))
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    h / 2.0
}

fn mask_for_hue(hsv: &Mat, hue: f64) -> opencv::Result<Mat> {
    let lo = hue - HUE_TOL;
    let hi = hue + HUE_TOL;
    let range = |a: f64, b: f64| -> opencv::Result<Mat> {
        let mut m = Mat::default();
        core::in_range(
            hsv,
            &Scalar::new(a, MIN_SAT, MIN_VAL, 0.0),
            &Scalar::new(b, 255.0, 255.0, 0.0),
            &mut m,
        )?;
        Ok(m)
    };
    // Hue is circular: red straddles 0/180.
    if lo < 0.0 {
        let mut m = Mat::default();
        core::bitwise_or(&range(0.0, hi)?, &range(180.0 + lo, 180.0)?, &mut m, &core::no_array())?;
        Ok(m)
    } else if hi > 180.0 {
        let mut m = Mat::default();
        core::bitwise_or(&range(lo, 180.0)?, &range(0.0, hi - 180.0)?, &mut m, &core::no_array())?;
        Ok(m)
    } else {
        range(lo, hi)
    }
}

/// Checks that a frame is what the camera's calibration describes.
pub fn validate_frame(image: &Mat, intrinsics: &CameraIntrinsics) -> Result<(), VisionError> {
    if image.empty() {
        return Err(VisionError::Empty);
    }
    if image.typ() != CV_8UC3 {
        return Err(VisionError::WrongType(image.typ()));
    }
    if image.cols() != intrinsics.width_px as i32 || image.rows() != intrinsics.height_px as i32 {
        return Err(VisionError::WrongSize {
            got_w: image.cols(),
            got_h: image.rows(),
            want_w: intrinsics.width_px,
            want_h: intrinsics.height_px,
        });
    }
    Ok(())
}

/// Finds each target's column in a BGR frame.
pub fn detect_columns(
    image: &Mat,
    intrinsics: &CameraIntrinsics,
    targets: &[ColorTarget],
) -> Result<Vec<ColumnDetection>, VisionError> {
    validate_frame(image, intrinsics)?;
    let mut hsv = Mat::default();
    imgproc::cvt_color(image, &mut hsv, imgproc::COLOR_BGR2HSV, 0)?;
    let mut out = Vec::new();
    for t in targets {
        let mask = mask_for_hue(&hsv, hue_of(t.color_rgb))?;
        let (mut labels, mut stats, mut centroids) = (Mat::default(), Mat::default(), Mat::default());
        let n = imgproc::connected_components_with_stats(
            &mask,
            &mut labels,
            &mut stats,
            &mut centroids,
            8,
            core::CV_32S,
        )?;
        let mut best: Option<(i32, i32)> = None;
        for label in 1..n {
            let area = *stats.at_2d::<i32>(label, imgproc::CC_STAT_AREA)?;
            if area >= MIN_AREA_PX && best.is_none_or(|(_, a)| area > a) {
                best = Some((label, area));
            }
        }
        let Some((label, area_px)) = best else { continue };
        let u_px = *centroids.at_2d::<f64>(label, 0)?;
        let v_px = *centroids.at_2d::<f64>(label, 1)?;
        let left = *stats.at_2d::<i32>(label, imgproc::CC_STAT_LEFT)?;
        let width = *stats.at_2d::<i32>(label, imgproc::CC_STAT_WIDTH)?;
        let touches_border = left <= 0 || left + width >= image.cols();
        let Ok(bearing_rad) = intrinsics.bearing_of_pixel(&nalgebra::Point2::new(u_px, v_px)) else {
            continue;
        };
        out.push(ColumnDetection {
            target: t.id.clone(),
            u_px,
            v_px,
            bearing_rad,
            area_px,
            width_px: width,
            touches_border,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::sim::render::{render, RenderScene};
    use crate::drivers::sim::scene::Cylinder;
    use crate::model::camera::CameraPose;
    use crate::model::pose::Pose2;
    use nalgebra::{Point2, Vector3};

    fn intrinsics() -> CameraIntrinsics {
        crate::config::paper_camera()
    }

    fn column(x: f64, y: f64, rgb: [u8; 3]) -> Cylinder {
        Cylinder {
            centre: Point2::new(x, y),
            radius_m: 0.04,
            z_bottom_m: 0.25,
            z_top_m: 0.6,
            color_rgb: rgb,
            owner: None,
        }
    }

    #[test]
    fn hues() {
        assert_eq!(hue_of([255, 0, 0]), 0.0);
        assert_eq!(hue_of([0, 255, 0]), 60.0);
        assert_eq!(hue_of([0, 0, 255]), 120.0);
        assert_eq!(hue_of([255, 0, 255]), 150.0);
        assert_eq!(hue_of([0, 255, 255]), 90.0);
    }

    #[test]
    fn finds_each_column_at_its_bearing() {
        let k = intrinsics();
        let camera = CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.1), height_m: 0.8 };
        let cols = [(3.0, 0.5, [255, 0, 0]), (5.0, -0.8, [0, 200, 0]), (2.0, 0.9, [0, 0, 255])];
        let scene = RenderScene {
            intrinsics: k,
            camera,
            cylinders: cols.iter().map(|(x, y, c)| column(*x, *y, *c)).collect(),
            noise_sigma: 3.0,
            seed: 1,
        };
        let img = render(&scene).unwrap();
        let targets: Vec<ColorTarget> = cols
            .iter()
            .enumerate()
            .map(|(i, c)| ColorTarget { id: TargetId::Member(format!("m{i}")), color_rgb: c.2 })
            .chain([ColorTarget { id: TargetId::Landmark("absent".into()), color_rgb: [255, 0, 255] }])
            .collect();
        let found = detect_columns(&img, &k, &targets).unwrap();
        assert_eq!(found.len(), 3, "{found:?}");
        for (i, (x, y, _)) in cols.iter().enumerate() {
            let d = found.iter().find(|d| d.target == TargetId::Member(format!("m{i}"))).unwrap();
            let p = camera.camera_from_world(&Vector3::new(*x, *y, 0.4));
            let truth = -(p.x / p.z).atan();
            assert!(
                (d.bearing_rad - truth).abs() < 0.1f64.to_radians(),
                "m{i}: {} vs {}",
                d.bearing_rad,
                truth
            );
            assert!(!d.touches_border);
        }
    }

    #[test]
    fn bad_frames_are_typed_errors() {
        let k = intrinsics();
        assert_eq!(detect_columns(&Mat::default(), &k, &[]), Err(VisionError::Empty));
        let gray = Mat::new_rows_cols_with_default(480, 640, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        assert!(matches!(detect_columns(&gray, &k, &[]), Err(VisionError::WrongType(_))));
        let small = Mat::new_rows_cols_with_default(10, 10, CV_8UC3, Scalar::all(0.0)).unwrap();
        assert!(matches!(detect_columns(&small, &k, &[]), Err(VisionError::WrongSize { .. })));
    }
}
