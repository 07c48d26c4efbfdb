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
pub const HUE_TOL: f64 = 9.0;
pub const MIN_SAT: f64 = 110.0;
pub const MIN_VAL: f64 = 70.0;
/// How many σ of pixel noise a colour's hue, saturation and value must keep clear of a window's
/// edge or a floor: 3σ leaves 0.3 % of a column's pixels beyond it. (The blob filter, which takes
/// only blobs that fill half their box, tolerates far more; the margin is so that stray pixels
/// neither join a neighbouring column of the other colour nor pull stage 2's colour and coverage.)
pub const NOISE_MARGIN_SIGMAS: f64 = 3.0;
/// OpenCV rounds an 8-bit pixel's hue to a whole unit, and `in_range` rounds the window's bounds
/// for an 8-bit image: a pixel lands in a window up to one unit further out than the exact hues say.
const HUE_ROUNDING: f64 = 1.0;

/// Target colours for scenarios the detector can tell apart: ten fully saturated hues, 18 OpenCV
/// units (36°) apart, well beyond the separation [`hue_separation_needed`] asks under image noise
/// up to σ 16. The scenario generator draws its landmarks' and members' colours from here.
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

/// Circular distance between two OpenCV hues (0–90).
pub fn hue_distance(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(180.0);
    d.min(180.0 - d)
}

/// σ of the hue (OpenCV units) of the pixels of colour `rgb` under independent Gaussian noise of
/// σ `noise_sigma` intensity levels on each channel.
///
/// In the sector of the largest channel, h = offset ± 30·(mid − min)/C with C = max − min, so
/// ∂h/∂mid = ±30/C, ∂h/∂max = ∓30·f/C and ∂h/∂min = ∓30·(1 − f)/C where f = (mid − min)/C:
/// σ_h = 30·σ·√(1 + f² + (1 − f)²) / C, between 30·√1.5·σ/C and 30·√2·σ/C. (Clipping at 0 and 255
/// only lowers the noise of a saturated channel, so this is an upper bound there.) A grey has no
/// hue: infinite.
pub fn hue_sigma(rgb: [u8; 3], noise_sigma: f64) -> f64 {
    let mut c = rgb.map(f64::from);
    c.sort_by(f64::total_cmp);
    let [min, mid, max] = c;
    let chroma = max - min;
    if chroma <= 0.0 {
        return f64::INFINITY;
    }
    let f = (mid - min) / chroma;
    30.0 * noise_sigma * (1.0 + f * f + (1.0 - f) * (1.0 - f)).sqrt() / chroma
}

/// The hue distance two colours need so that neither one's pixels fall into the other's window:
/// a pixel of colour a has hue h_a ± k·σ_a (k = [`NOISE_MARGIN_SIGMAS`]) and is taken for b when it
/// is within [`HUE_TOL`] (plus the rounding of 8-bit hues) of h_b, so |h_a − h_b| must exceed
/// HUE_TOL + 1 + k·max(σ_a, σ_b). At σ 3 a fully saturated pair needs 11.5 units; [`PALETTE`]'s 18
/// hold to σ 16.
pub fn hue_separation_needed(a: [u8; 3], b: [u8; 3], noise_sigma: f64) -> f64 {
    HUE_TOL + HUE_ROUNDING + NOISE_MARGIN_SIGMAS * hue_sigma(a, noise_sigma).max(hue_sigma(b, noise_sigma))
}

/// Whether two colours are far enough apart in hue for the detector to tell them apart.
pub fn distinguishable(a: [u8; 3], b: [u8; 3], noise_sigma: f64) -> bool {
    hue_distance(hue_of(a), hue_of(b)) >= hue_separation_needed(a, b, noise_sigma)
}

/// Why the detector cannot find a colour's column at all.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Undetectable {
    #[error("its saturation {saturation:.0} is below the detector's floor of {MIN_SAT} + {NOISE_MARGIN_SIGMAS}σ noise margin = {needed:.0} (OpenCV units, 0–255): use a purer colour (its smallest channel much below its largest)")]
    Unsaturated { saturation: f64, needed: f64 },
    #[error("its value (brightest channel) {value:.0} is below the detector's floor of {MIN_VAL} + {NOISE_MARGIN_SIGMAS}σ noise margin = {needed:.0}: use a brighter colour")]
    Dark { value: f64, needed: f64 },
    #[error("its hue scatters by ±{spread:.1} units ({NOISE_MARGIN_SIGMAS}σ) under the image noise, beyond its own window of ±{HUE_TOL}: use a purer, brighter colour")]
    HueNoise { spread: f64 },
}

/// Whether the detector finds the pixels of colour `rgb` under pixel noise σ `noise_sigma`: their
/// saturation S = 255·C/V and value V (the largest channel) must stay above the floors by k σ
/// (σ_V = σ; σ_S = 255·σ·√(1 + (min/V)²)/V from ∂S/∂min = −255/V, ∂S/∂V = 255·min/V²), and their
/// hue inside its own window.
pub fn detectable(rgb: [u8; 3], noise_sigma: f64) -> Result<(), Undetectable> {
    let k = NOISE_MARGIN_SIGMAS;
    let c = rgb.map(f64::from);
    let (value, min) = (c[0].max(c[1]).max(c[2]), c[0].min(c[1]).min(c[2]));
    let needed = MIN_VAL + k * noise_sigma;
    if value < needed {
        return Err(Undetectable::Dark { value, needed });
    }
    let saturation = 255.0 * (value - min) / value;
    let sat_sigma = 255.0 * noise_sigma * (1.0 + (min / value).powi(2)).sqrt() / value;
    let needed = MIN_SAT + k * sat_sigma;
    if saturation < needed {
        return Err(Undetectable::Unsaturated { saturation, needed });
    }
    let spread = k * hue_sigma(rgb, noise_sigma);
    if spread + HUE_ROUNDING > HUE_TOL {
        return Err(Undetectable::HueNoise { spread });
    }
    Ok(())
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
    fn separation_rule_by_hand() {
        assert_eq!(hue_distance(2.0, 178.0), 4.0);
        assert_eq!(hue_distance(90.0, 0.0), 90.0);
        // Saturated red: σ_h = 30·3·√2/255 = 0.499; twice as dark, twice the hue noise.
        assert!((hue_sigma([255, 0, 0], 3.0) - 0.4991).abs() < 1e-4);
        assert!((hue_sigma([128, 0, 0], 3.0) - 2.0 * 0.4991 * 255.0 / 256.0).abs() < 1e-3);
        assert_eq!(hue_sigma([90, 90, 90], 3.0), f64::INFINITY);
        assert!(
            (hue_separation_needed([255, 0, 0], [0, 128, 128], 3.0) - (10.0 + 3.0 * 0.9943)).abs() < 1e-3
        );
        assert_eq!(hue_separation_needed([255, 0, 0], [0, 255, 0], 0.0), HUE_TOL + 1.0);
        // The palette: every colour found, every pair told apart, up to σ 16 (not at 17).
        for sigma in [0.0, 3.0, 16.0] {
            for (i, a) in PALETTE.iter().enumerate() {
                assert_eq!(detectable(*a, sigma), Ok(()), "{a:?} at σ {sigma}");
                for b in &PALETTE[..i] {
                    assert!(distinguishable(*a, *b, sigma), "{a:?} and {b:?} at σ {sigma}");
                }
            }
        }
        assert!(!distinguishable(PALETTE[0], PALETTE[1], 17.0));
        assert!(matches!(detectable([255, 160, 160], 3.0), Err(Undetectable::Unsaturated { .. })));
        assert!(matches!(detectable([0, 0, 78], 3.0), Err(Undetectable::Dark { .. })));
        assert_eq!(detectable([0, 0, 79], 3.0), Ok(()));
        assert!(matches!(detectable([255, 0, 0], 40.0), Err(Undetectable::HueNoise { .. })));
    }

    /// The derivation of `hue_sigma` against OpenCV's own conversion of noisy pixels (noise drawn
    /// as the renderer draws it): within 10 % where no channel clips, and an upper bound where
    /// the noise is clipped at 0 or 255.
    #[test]
    fn hue_sigma_matches_opencv_on_noisy_pixels() {
        use opencv::imgproc;
        let spread = |rgb: [u8; 3], sigma: f64| -> f64 {
            let colour = Scalar::new(rgb[2] as f64, rgb[1] as f64, rgb[0] as f64, 0.0);
            let flat = Mat::new_rows_cols_with_default(200, 200, CV_8UC3, colour).unwrap();
            let mut noise =
                Mat::new_rows_cols_with_default(200, 200, core::CV_16SC3, Scalar::all(0.0)).unwrap();
            core::RNG::new(5)
                .unwrap()
                .fill(&mut noise, core::RNG_NORMAL, &Scalar::all(0.0), &Scalar::all(sigma), false)
                .unwrap();
            let (mut noisy, mut hsv) = (Mat::default(), Mat::default());
            core::add(&flat, &noise, &mut noisy, &core::no_array(), CV_8UC3).unwrap();
            imgproc::cvt_color(&noisy, &mut hsv, imgproc::COLOR_BGR2HSV, 0).unwrap();
            let h0 = hue_of(rgb);
            let d: Vec<f64> = hsv
                .data_bytes()
                .unwrap()
                .chunks(3)
                .map(|p| {
                    let d = (p[0] as f64 - h0).rem_euclid(180.0);
                    if d > 90.0 {
                        d - 180.0
                    } else {
                        d
                    }
                })
                .collect();
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt()
        };
        for (rgb, sigma) in
            [([200, 100, 40], 3.0), ([40, 180, 120], 3.0), ([150, 60, 200], 6.0), ([120, 200, 30], 6.0)]
        {
            let (measured, derived) = (spread(rgb, sigma), hue_sigma(rgb, sigma));
            // (whole-unit rounding of the hue adds 1/12 to the variance)
            let derived = (derived * derived + 1.0 / 12.0).sqrt();
            assert!(
                (measured / derived - 1.0).abs() < 0.1,
                "{rgb:?} at σ {sigma}: {measured:.3} vs {derived:.3}"
            );
        }
        for rgb in PALETTE {
            let (measured, derived) = (spread(rgb, 8.0), hue_sigma(rgb, 8.0));
            assert!(
                measured <= (derived * derived + 1.0 / 12.0).sqrt() * 1.05,
                "{rgb:?}: {measured:.3} vs {derived:.3}"
            );
        }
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
