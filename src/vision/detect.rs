//! What detection shares: target identities, frame checks and typed errors, and the colour
//! segmentation (each landmark and each member carries a column of a unique colour, found by its
//! hue in HSV). The twin-imaging detector itself is in [`super::twin`].

use opencv::core::{self, Mat, Scalar, CV_8UC3};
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

/// Hue half-width (OpenCV hue units, 0–180) and the saturation / value floors of a column pixel.
const HUE_TOL: f64 = 9.0;
const MIN_SAT: f64 = 110.0;
const MIN_VAL: f64 = 70.0;

/// Target colours for scenarios the detector can tell apart: ten fully saturated hues, 18 OpenCV
/// units (36°) apart, so that each one's window of ±9 hue units ends where the next begins. The
/// scenario generator draws its landmarks' and members' colours from here.
pub const PALETTE: [[u8; 3]; 10] = [
    [255, 0, 0],
    [255, 153, 0],
    [204, 255, 0],
    [51, 255, 0],
    [0, 255, 102],
    [0, 255, 255],
    [0, 102, 255],
    [51, 0, 255],
    [204, 0, 255],
    [255, 0, 153],
];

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

/// The pixels of an HSV image within the hue window of `hue`, saturated and bright enough.
pub fn mask_for_hue(hsv: &Mat, hue: f64) -> opencv::Result<Mat> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hues() {
        assert_eq!(hue_of([255, 0, 0]), 0.0);
        assert_eq!(hue_of([0, 255, 0]), 60.0);
        assert_eq!(hue_of([0, 0, 255]), 120.0);
        assert_eq!(hue_of([255, 0, 255]), 150.0);
        assert_eq!(hue_of([0, 255, 255]), 90.0);
    }

    #[test]
    fn palette_hues_are_evenly_spaced_by_two_windows() {
        for (k, c) in PALETTE.iter().enumerate() {
            assert!((hue_of(*c) - 18.0 * k as f64).abs() < 1e-9, "{c:?}: {}", hue_of(*c));
        }
        assert_eq!(2.0 * HUE_TOL, 18.0);
    }

    #[test]
    fn bad_frames_are_typed_errors() {
        let k = crate::config::paper_camera();
        assert_eq!(validate_frame(&Mat::default(), &k), Err(VisionError::Empty));
        let gray = Mat::new_rows_cols_with_default(480, 640, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        assert!(matches!(validate_frame(&gray, &k), Err(VisionError::WrongType(_))));
        let small = Mat::new_rows_cols_with_default(10, 10, CV_8UC3, Scalar::all(0.0)).unwrap();
        assert!(matches!(validate_frame(&small, &k), Err(VisionError::WrongSize { .. })));
    }
}
