//! Stage 2's measurement of one column, row by row, and the checks that it is the target's column
//! seen whole: what the twin detector ([`super::twin`]) runs inside each region.
//!
//! Per row across the middle of the column, each pixel's coverage α by the column is its colour's
//! position between the local background (beyond the column on each side) and the column's own
//! colour (the median of its interior pixels, so a darker or brighter scene does not bias it). The
//! row's coverage sum is the column's width and its coverage-weighted mean column the centre.
//! Blur (defocus, motion) spreads an edge over several pixels without moving the coverage's centre
//! or changing its sum, so the background is taken beyond the blurred edge: the margin grows until
//! the outermost summed pixels carry no coverage.
//!
//! The rows then say how far to trust the result: their centres' scatter about a straight line (a
//! rolling shutter slants a column; anything else that scatters them is noise or damage) gives the
//! bearing's σ, and a column whose rows disagree in width, that is taller than its width allows
//! for its height, or that does not stand where the target's column would, is not taken.

use nalgebra::{Point2, Vector3};
use opencv::core::{Mat, Vec3b};
use opencv::prelude::*;
use serde::Serialize;

use super::detect::VisionError;
use crate::model::camera::CameraIntrinsics;

/// One measured row: its image row, centre column and width (pixels, in the region's coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub v: i32,
    pub centre: f64,
    pub width: f64,
}

/// What stage 2 measured of a column: its rows and its colour (RGB, as the frame shows it).
#[derive(Debug, Clone, PartialEq)]
pub struct Rows {
    pub rows: Vec<Row>,
    pub column_rgb: [u8; 3],
}

/// A rectangle of the region, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobBox {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
}

/// The widest margin (pixels beyond the column's mask) the background is looked for at.
const MAX_MARGIN_PX: i32 = 9;
/// A summed pixel with more coverage than this (mean over the band's rows) is still on the edge's
/// blurred ramp: the margin grows past it.
const RAMP_COVERAGE: f64 = 0.06;

/// Per row of the column's middle band (`band_fraction` of its height): the row's centre and width
/// from its pixels' coverage between the local background and the column's colour.
pub fn measure_rows(
    roi: &Mat,
    mask: &Mat,
    blob: BlobBox,
    band_fraction: f64,
) -> Result<Option<Rows>, VisionError> {
    let (w, h) = (roi.cols(), roi.rows());
    let band = ((blob.height as f64 * band_fraction).round() as i32).max(1);
    let top = blob.y + (blob.height - band) / 2;
    let rows: Vec<i32> = (top..(top + band).min(h)).collect();
    let pixel = |v: i32, u: i32| -> Result<[f64; 3], VisionError> {
        let p = roi.at_2d::<Vec3b>(v, u.clamp(0, w - 1))?;
        Ok([p[0] as f64, p[1] as f64, p[2] as f64])
    };
    let in_mask = |v: i32, u: i32| -> Result<bool, VisionError> {
        Ok((0..w).contains(&u) && *mask.at_2d::<u8>(v, u)? > 0)
    };
    // The column's colour: the median of its interior pixels (both neighbours in the mask too, so
    // that no partly covered edge pixel pulls it towards the background).
    let mut samples: [Vec<f64>; 3] = Default::default();
    for &v in &rows {
        for u in blob.x..blob.x + blob.width {
            if in_mask(v, u)? && in_mask(v, u - 1)? && in_mask(v, u + 1)? {
                let p = pixel(v, u)?;
                (0..3).for_each(|k| samples[k].push(p[k]));
            }
        }
    }
    if samples[0].is_empty() {
        return Ok(None);
    }
    let column: [f64; 3] = std::array::from_fn(|k| median(&mut samples[k]));
    let alpha = |p: [f64; 3], bg: [f64; 3]| -> Option<f64> {
        let d: [f64; 3] = std::array::from_fn(|k| column[k] - bg[k]);
        let norm2: f64 = d.iter().map(|x| x * x).sum();
        // A column that does not stand out from its background gives no measurement there.
        (norm2 >= 400.0)
            .then(|| ((0..3).map(|k| (p[k] - bg[k]) * d[k]).sum::<f64>() / norm2).clamp(-0.5, 1.5))
    };
    let side_bg = |v: i32, u0: i32| -> Result<[f64; 3], VisionError> {
        let (a, b) = (pixel(v, u0)?, pixel(v, u0 + 1)?);
        Ok(std::array::from_fn(|k| 0.5 * (a[k] + b[k])))
    };
    // The margin on each side: grown while the outermost summed pixel still carries coverage (the
    // blurred edge reaches beyond the mask), but never past the region's border.
    let (mut left_m, mut right_m) = (3, 3);
    // Outermost summed pixel on each side (at the least margin, the pixel just beyond the mask).
    let left_edge = |m: i32| blob.x - m + 2;
    let right_edge = |m: i32| blob.x + blob.width + m - 3;
    // Mean coverage of pixel `u` over the band, against the background at `bg_u`, `bg_u + 1`.
    let ramp = |u: i32, bg_u: i32| -> Result<f64, VisionError> {
        let mut sum = 0.0;
        for &v in &rows {
            sum += alpha(pixel(v, u)?, side_bg(v, bg_u)?).unwrap_or(0.0);
        }
        Ok(sum / rows.len() as f64)
    };
    while left_m < MAX_MARGIN_PX
        && left_edge(left_m) - 4 >= 0
        && ramp(left_edge(left_m), left_edge(left_m) - 4)? > RAMP_COVERAGE
    {
        left_m += 1;
    }
    while right_m < MAX_MARGIN_PX
        && right_edge(right_m) + 4 < w
        && ramp(right_edge(right_m), right_edge(right_m) + 3)? > RAMP_COVERAGE
    {
        right_m += 1;
    }
    // Background: the two pixels just beyond the summed span on each side; where the region's
    // border cuts one side, the other side's stands in.
    let (bl, br) = (left_edge(left_m) - 2, right_edge(right_m) + 1);
    let (left_ok, right_ok) = (bl >= 0, br + 1 < w);
    let mid = blob.x as f64 + 0.5 * blob.width as f64;
    let mut out = Vec::new();
    for &v in &rows {
        let (bg_l, bg_r) = match (left_ok, right_ok) {
            (true, true) => (side_bg(v, bl)?, side_bg(v, br)?),
            (true, false) => (side_bg(v, bl)?, side_bg(v, bl)?),
            (false, true) => (side_bg(v, br)?, side_bg(v, br)?),
            (false, false) => continue,
        };
        let (mut cover, mut moment) = (0.0, 0.0);
        let mut usable = true;
        for u in left_edge(left_m).max(0)..=right_edge(right_m).min(w - 1) {
            let bg = if (u as f64) < mid { bg_l } else { bg_r };
            let Some(a) = alpha(pixel(v, u)?, bg) else {
                usable = false;
                break;
            };
            cover += a;
            moment += a * u as f64;
        }
        if usable && cover > 0.5 {
            out.push(Row { v, centre: moment / cover, width: cover });
        }
    }
    let [b, g, r] = column.map(|c| c.round().clamp(0.0, 255.0) as u8);
    Ok(Some(Rows { rows: out, column_rgb: [r, g, b] }))
}

/// The median of a non-empty slice (sorted in place).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Robust σ of a sample about `centre`: 1.4826 × the median absolute deviation.
pub fn robust_sigma(values: impl Iterator<Item = f64>, centre: f64) -> f64 {
    let mut dev: Vec<f64> = values.map(|x| (x - centre).abs()).collect();
    if dev.is_empty() {
        return 0.0;
    }
    1.4826 * median(&mut dev)
}

/// How the rows' centres lie about the least-squares line through them, centre = a + s·v.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowFit {
    /// Slope, pixels per row (a rolling shutter under image motion slants a column).
    pub slope: f64,
    /// Robust σ of one row's centre about the line, pixels.
    pub row_sigma_px: f64,
    /// Correlation of neighbouring rows' residuals (blur and compression blocks make rows err
    /// together), clamped to 0–0.95.
    pub lag1: f64,
}

pub fn fit_rows(rows: &[Row]) -> RowFit {
    let n = rows.len() as f64;
    let (mv, mc) =
        (rows.iter().map(|r| r.v as f64).sum::<f64>() / n, rows.iter().map(|r| r.centre).sum::<f64>() / n);
    let svv: f64 = rows.iter().map(|r| (r.v as f64 - mv).powi(2)).sum();
    let svc: f64 = rows.iter().map(|r| (r.v as f64 - mv) * (r.centre - mc)).sum();
    let slope = if svv > 0.0 { svc / svv } else { 0.0 };
    let residuals: Vec<f64> = rows.iter().map(|r| r.centre - (mc + slope * (r.v as f64 - mv))).collect();
    let var: f64 = residuals.iter().map(|e| e * e).sum();
    let cov: f64 = residuals.windows(2).map(|w| w[0] * w[1]).sum();
    let lag1 = if var > 0.0 { (cov / var).clamp(0.0, 0.95) } else { 0.0 };
    RowFit { slope, row_sigma_px: robust_sigma(residuals.into_iter(), 0.0), lag1 }
}

/// The least σ of one row's centre, pixels: what noise of σ 1–2 levels on a strong edge gives.
pub const MIN_ROW_SIGMA_PX: f64 = 0.05;

/// σ of the column's centre (the rows' median), pixels, from the rows' scatter. Neighbouring rows
/// share blur, compression blocks and background, so they are not independent: with lag-one
/// correlation ρ, n rows weigh as n·(1 − ρ)/(1 + ρ) independent ones (an AR(1) sequence's
/// effective size), never more than half of them (correlation the residuals do not show: the
/// shared background, the lens).
pub fn centre_sigma_px(fit: &RowFit, rows: usize) -> f64 {
    let n = rows as f64;
    let independent = (n * (1.0 - fit.lag1) / (1.0 + fit.lag1)).min(0.5 * n).max(1.0);
    // The median of normal samples has √(π/2) the σ of their mean.
    fit.row_sigma_px.max(MIN_ROW_SIGMA_PX) * (std::f64::consts::FRAC_PI_2).sqrt() / independent.sqrt()
}

/// Why a measured column is not taken as the target's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ColumnReject {
    /// Its rows disagree on its width: something covers part of it, or it is not a column.
    UnevenWidth,
    /// Taller in the image than a column of its height at the range its width gives: its width is
    /// cut (something hides a side of it), so its centre is biased.
    TallerThanItsWidthAllows,
    /// Less than half as tall as a column of its height at the range its width gives: another
    /// object of the colour, or a column mostly hidden.
    ShorterThanItsWidthAllows,
    /// Neither its top nor its bottom is where the target's column would be at that range: another
    /// object of the same colour.
    Misplaced,
}

impl ColumnReject {
    pub fn as_str(&self) -> &'static str {
        match self {
            ColumnReject::UnevenWidth => "uneven_width",
            ColumnReject::TallerThanItsWidthAllows => "taller_than_its_width_allows",
            ColumnReject::ShorterThanItsWidthAllows => "shorter_than_its_width_allows",
            ColumnReject::Misplaced => "misplaced",
        }
    }
}

impl std::fmt::Display for ColumnReject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The rows' widths must agree within this fraction of their median (robust σ), or this many
/// pixels, whichever is more.
const WIDTH_SPREAD_FRACTION: f64 = 0.12;
const WIDTH_SPREAD_PX: f64 = 0.6;

/// The rows' widths agree: their 10–90 % range (2.56 σ of a normal sample) is small. Not the
/// median deviation: an occluder that cuts a third of the rows is exactly what this must see.
pub fn check_widths(rows: &[Row]) -> Result<(), ColumnReject> {
    let mut widths: Vec<f64> = rows.iter().map(|r| r.width).collect();
    let med = median(&mut widths);
    let at = |q: f64| widths[((q * (widths.len() - 1) as f64).round() as usize).min(widths.len() - 1)];
    let spread = (at(0.9) - at(0.1)) / 2.56;
    if spread > (WIDTH_SPREAD_FRACTION * med).max(WIDTH_SPREAD_PX) {
        return Err(ColumnReject::UnevenWidth);
    }
    Ok(())
}

/// Heights of a target column's bottom and top above the camera's optical centre, m (negative:
/// below it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColumnSpan {
    pub bottom_m: f64,
    pub top_m: f64,
}

/// Rows of the image where a column spanning `span` stands at `range_m` on `bearing_rad`: (top,
/// bottom) in the distorted image.
pub fn expected_rows(
    k: &CameraIntrinsics,
    span: &ColumnSpan,
    bearing_rad: f64,
    range_m: f64,
) -> Option<(f64, f64)> {
    let (x, z) = (-range_m * bearing_rad.sin(), range_m * bearing_rad.cos());
    let row = |height: f64| k.project(&Vector3::new(x, -height, z)).map(|p: Point2<f64>| p.y);
    Some((row(span.top_m)?, row(span.bottom_m)?))
}

/// A column's image height may exceed what its width implies by this fraction (plus
/// [`SHAPE_SLACK_PX`]): the width's range is a few per cent off, and rims round the ends.
const TALLER_FRACTION: f64 = 0.2;
/// At least this much of the part of the column the frame could show must be seen: less is another
/// object of the colour, or a column mostly hidden (whose width cannot be trusted either).
const MIN_SEEN_FRACTION: f64 = 0.5;
/// Where its top or bottom must be: the range from the width is a few per cent off, which moves an
/// end by that fraction of its distance from the horizon row (plus the slack).
const PLACE_FRACTION: f64 = 0.15;
const SHAPE_SLACK_PX: f64 = 4.0;

/// Whether a blob spanning rows `blob_top..blob_bottom` of a frame `frame_h` rows high, whose
/// horizon is row `horizon`, fits the target's column at the range its angular width gives,
/// expected at rows `expected` (top, bottom). The frame's border may cut a blob — it then shows less
/// of the column, never more. At least one end must be inside the frame and where the column's
/// would be (an end hidden behind something nearer is not), unless the border cuts both.
pub fn check_shape(
    expected: (f64, f64),
    blob_top: f64,
    blob_bottom: f64,
    frame_h: f64,
    horizon: f64,
) -> Result<(), ColumnReject> {
    let (top, bottom) = expected;
    let seen = blob_bottom - blob_top;
    if seen > (1.0 + TALLER_FRACTION) * (bottom - top) + SHAPE_SLACK_PX {
        return Err(ColumnReject::TallerThanItsWidthAllows);
    }
    let could_see = bottom.min(frame_h) - top.max(0.0);
    if seen < MIN_SEEN_FRACTION * could_see - SHAPE_SLACK_PX {
        return Err(ColumnReject::ShorterThanItsWidthAllows);
    }
    let (cut_top, cut_bottom) = (blob_top <= 0.0, blob_bottom >= frame_h);
    let fits = |seen: f64, want: f64| {
        (0.0..=frame_h).contains(&want)
            && (seen - want).abs() <= PLACE_FRACTION * (want - horizon).abs() + SHAPE_SLACK_PX
    };
    if (!cut_top && fits(blob_top, top))
        || (!cut_bottom && fits(blob_bottom, bottom))
        || (cut_top && cut_bottom)
    {
        Ok(())
    } else {
        Err(ColumnReject::Misplaced)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(centres: &[f64], widths: &[f64]) -> Vec<Row> {
        centres
            .iter()
            .zip(widths)
            .enumerate()
            .map(|(i, (&c, &w))| Row { v: i as i32, centre: c, width: w })
            .collect()
    }

    #[test]
    fn a_slanted_column_fits_its_slope_without_scatter() {
        let r = rows(&[10.0, 10.5, 11.0, 11.5, 12.0, 12.5], &[5.0; 6]);
        let fit = fit_rows(&r);
        assert!((fit.slope - 0.5).abs() < 1e-12 && fit.row_sigma_px < 1e-9, "{fit:?}");
        // Rows off the line by ±0.2 px: robust σ 1.4826 × 0.2.
        let r = rows(&[10.2, 9.8, 9.8, 10.2, 10.2, 9.8, 9.8, 10.2], &[5.0; 8]);
        assert!((fit_rows(&r).row_sigma_px - 0.2965).abs() < 0.01, "{:?}", fit_rows(&r));
        // Rows that err together in pairs are correlated.
        let pairs = rows(&[10.2, 10.2, 9.8, 9.8, 10.2, 10.2, 9.8, 9.8], &[5.0; 8]);
        assert!(fit_rows(&pairs).lag1 > 0.05, "{:?}", fit_rows(&pairs));
    }

    #[test]
    fn the_centres_sigma_falls_with_independent_rows_and_has_a_floor() {
        // 64 rows correlated at 0.6 weigh as 64·0.4/1.6 = 16 independent: 0.4·√(π/2)/4.
        let fit = RowFit { slope: 0.0, row_sigma_px: 0.4, lag1: 0.6 };
        assert!((centre_sigma_px(&fit, 64) - 0.4 * 1.2533 / 4.0).abs() < 1e-3);
        // Uncorrelated: at most half of them count.
        let white = RowFit { lag1: 0.0, ..fit };
        assert!((centre_sigma_px(&white, 64) - 0.4 * 1.2533 / 32f64.sqrt()).abs() < 1e-3);
        let clean = RowFit { slope: 0.0, row_sigma_px: 0.0, lag1: 0.0 };
        assert!(centre_sigma_px(&clean, 4) >= MIN_ROW_SIGMA_PX * 1.2533 / 2f64.sqrt());
    }

    #[test]
    fn rows_that_disagree_on_width_are_refused() {
        assert_eq!(check_widths(&rows(&[0.0; 6], &[8.0, 8.1, 7.9, 8.0, 8.05, 7.95])), Ok(()));
        let cut = [8.0, 8.0, 8.0, 5.0, 5.2, 4.8, 5.1, 4.9];
        assert_eq!(check_widths(&rows(&[0.0; 8], &cut)), Err(ColumnReject::UnevenWidth));
    }

    #[test]
    fn expected_rows_follow_the_pinhole_without_distortion() {
        let k = CameraIntrinsics {
            fx_px: 500.0,
            fy_px: 500.0,
            cx_px: 320.0,
            cy_px: 240.0,
            k1: 0.0,
            k2: 0.0,
            k3: 0.0,
            width_px: 640,
            height_px: 480,
        };
        // 0.35 m column from 0.55 to 0.2 m below the camera, 2 m ahead: rows 240 + 500·0.2/2 = 290
        // to 240 + 500·0.55/2 = 377.5.
        let span = ColumnSpan { bottom_m: -0.55, top_m: -0.2 };
        let (top, bottom) = expected_rows(&k, &span, 0.0, 2.0).unwrap();
        assert!((top - 290.0).abs() < 1e-9 && (bottom - 377.5).abs() < 1e-9, "{top} {bottom}");
    }

    #[test]
    fn a_column_taller_or_shorter_than_its_width_allows_or_elsewhere_is_refused() {
        let check = |expected, top, bottom| check_shape(expected, top, bottom, 480.0, 240.0);
        let expected = (290.0, 377.5);
        assert_eq!(check(expected, 291.0, 376.0), Ok(()));
        // Its lower third hidden by a body in front: the top still fits.
        assert_eq!(check(expected, 290.5, 350.0), Ok(()));
        // A third of its width hidden: it looks 1.5× farther, so 1.5× taller than expected.
        let (t, b) = (290.0 + 29.0, 377.5 - 29.0);
        assert_eq!(check((t, b), 290.0, 377.5), Err(ColumnReject::TallerThanItsWidthAllows));
        // A pole of the colour filling the frame's height, as thin as the column far away.
        assert_eq!(check((207.0, 277.0), 0.0, 480.0), Err(ColumnReject::TallerThanItsWidthAllows));
        // A wide pillar of the colour: its width says near, so it should look far taller.
        assert_eq!(check(expected, 300.0, 330.0), Err(ColumnReject::ShorterThanItsWidthAllows));
        // A pillar whose width says a landmark 1 m away, reaching beyond both borders, but which
        // ends inside the frame at both.
        assert_eq!(check((-98.7, 615.3), 4.0, 412.0), Err(ColumnReject::Misplaced));
        // The same colour on a poster high on the wall.
        assert_eq!(check(expected, 120.0, 190.0), Err(ColumnReject::Misplaced));
        // Cut by the frame's bottom: judged by its top.
        assert_eq!(check((290.0, 560.0), 290.0, 480.0), Ok(()));
        assert_eq!(check((290.0, 560.0), 380.0, 480.0), Err(ColumnReject::Misplaced));
        // A near landmark filling the frame's height.
        assert_eq!(check((-50.0, 600.0), 0.0, 480.0), Ok(()));
    }
}
