//! Twin-imaging detection (§III.A.3, §IV.A): stage 1 finds each target's coloured column in the
//! whole frame and marks a region of interest around it; stage 2 looks only inside that region and
//! measures the column's centre with sub-pixel precision ([`super::column`]). Later frames start
//! from the last region (tracking) and fall back to stage 1 for a target whose region no longer
//! holds it.
//!
//! The two edges of each measured row are undistorted and turned into bearings; the column's
//! bearing is their mean — for a vertical cylinder the tangent rays are symmetric about the ray to
//! its axis, which the mean of the edge columns in pixels is not. The median over rows rejects rows
//! spoilt by an occluder or noise; the rows' scatter gives the bearing's σ.
//!
//! On a real camera the colours move: exposure and white balance shift a column's hue. Each
//! target's hue window follows the colour its column was last measured with (smoothed), within a
//! bound that keeps it clear of every other target's colour. A blob of the right colour is taken
//! for the target's column only if it has the column's shape: rows of one width, as tall as a
//! column of its height at the range its width gives, standing where that column would (stage 1
//! tries the next largest blob when one fails).
//!
//! Two targets whose regions overlap: the nearer (the wider for its known radius) wins; the other
//! is reported occluded, not measured (its visible part is cut, its centre biased).
//!
//! (Over 600 lines with its unit tests, which draw frames and take the last third.)

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::Point2;
use opencv::core::{self, Mat, Rect};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

use super::column::{
    centre_sigma_px, check_shape, check_widths, expected_rows, fit_rows, measure_rows, median, BlobBox,
    ColumnReject, ColumnSpan,
};
use super::detect::{hue_distance, hue_of, mask_for_hue, validate_frame, TargetId, VisionError, HUE_TOL};
use crate::model::camera::{range_from_angular_width, row_time_s, CameraIntrinsics};

/// A coloured column to look for.
#[derive(Debug, Clone, PartialEq)]
pub struct ColorTarget {
    pub id: TargetId,
    pub color_rgb: [u8; 3],
    /// Radius of the column: with its apparent width, how near it is.
    pub radius_m: f64,
    /// Where the column is, in height, relative to the camera: with its range, where in the image
    /// it stands and how tall it looks. `None`: not known (no shape check).
    pub span: Option<ColumnSpan>,
}

impl ColorTarget {
    /// Where stage 2 measures the column: the bottom of its middle band (`band_fraction` of its
    /// height), above the camera (m); `None` without its span.
    pub fn band_bottom_m(&self, band_fraction: f64) -> Option<f64> {
        self.span.map(|s| s.bottom_m + 0.5 * (1.0 - band_fraction) * (s.top_m - s.bottom_m))
    }
}

/// A rectangle of the frame, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Region {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
}

impl Region {
    fn rect(&self) -> Rect {
        Rect::new(self.x, self.y, self.width, self.height)
    }

    /// Grown by `m` pixels on every side and clipped to a `w`×`h` frame.
    fn grown(&self, m: i32, w: i32, h: i32) -> Region {
        let (x0, y0) = ((self.x - m).max(0), (self.y - m).max(0));
        let (x1, y1) = ((self.x + self.width + m).min(w), (self.y + self.height + m).min(h));
        Region { x: x0, y: y0, width: (x1 - x0).max(0), height: (y1 - y0).max(0) }
    }

    /// Whether two regions share pixels, or touch within `slack` pixels.
    fn overlaps(&self, o: &Region, slack: i32) -> bool {
        self.x < o.x + o.width + slack
            && o.x < self.x + self.width + slack
            && self.y < o.y + o.height + slack
            && o.y < self.y + self.height + slack
    }
}

/// One target found in a frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TargetDetection {
    pub target: TargetId,
    /// Bearing of the column's axis in the camera frame (counter-clockwise positive, 0 on the
    /// optical axis).
    pub bearing_rad: f64,
    /// σ of `bearing_rad` from the rows' agreement (the camera's part only: not the pan's).
    pub bearing_sigma_rad: f64,
    /// When the column's rows were exposed, from the frame's stamp (its middle row), seconds: non-zero
    /// only for a rolling-shutter camera.
    pub row_time_s: f64,
    /// Centre column and the row it was measured around, pixels (distorted image).
    pub u_px: f64,
    pub v_px: f64,
    /// Apparent width of the column (sub-pixel; median over rows).
    pub width_px: f64,
    /// Angle between the column's two silhouette edges (median over rows): with its radius ρ, its
    /// range is ρ / sin(α/2).
    pub angular_width_rad: f64,
    /// The column as found (its blob's bounding box).
    pub region: Region,
    /// The column's colour as the frame shows it (RGB).
    pub column_rgb: [u8; 3],
    /// 0–1: rows measured, agreement between rows, consistency with the last frame, not cut by
    /// the border.
    pub confidence: f64,
    /// The column touches the left or right border of the frame: it may be cut, its centre biased.
    pub truncated: bool,
    /// Found in the region tracked from an earlier frame (stage 1 was not needed for it).
    pub tracked: bool,
    /// Time stage 2 took for this target.
    pub stage2_us: f64,
}

/// What one frame gave.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct FrameDetections {
    pub detections: Vec<TargetDetection>,
    /// Targets whose column is behind a nearer one's: (hidden, in front).
    pub occluded: Vec<(TargetId, TargetId)>,
    /// Blobs of a target's colour not taken for its column, and why (a target is listed once).
    pub rejected: Vec<(TargetId, ColumnReject)>,
    /// Time of stage 1 over the whole frame, when it ran.
    pub stage1_us: Option<f64>,
}

/// Stage 1 searches an image this many times smaller than the frame (OpenCV's pyramid step).
const STAGE1_SCALE: i32 = 2;
/// Stage 1 tries at most this many blobs of a target's colour, largest first.
const STAGE1_CANDIDATES: usize = 3;
/// A column shorter than this in the image is not measured (too few rows to trust).
const MIN_HEIGHT_PX: i32 = 6;
/// Stage 2 takes a column's colour from its interior pixels (both neighbours in the mask too): a
/// column needs at least this many pixels across to be measured.
pub const MIN_WIDTH_PX: f64 = 3.0;
/// How much of the colour last measured a target's hue window follows per frame.
const HUE_LEARNING: f64 = 0.3;
/// The farthest a target's hue window follows its measured colour, OpenCV hue units (and never
/// nearer another target's colour than the separation the detector needs).
const MAX_HUE_DRIFT: f64 = 5.0;
/// A tracked column whose angular width changed by more than this fraction since the last frame is
/// suspect (another blob, or a change of what hides it): its confidence is halved.
const WIDTH_JUMP: f64 = 0.3;

/// The farthest a column of radius `radius_m` is measured by a camera of focal length `fx_px`:
/// where its apparent width, 2ρ·fx/d near the optical axis, falls to [`MIN_WIDTH_PX`].
pub fn max_detection_range_m(radius_m: f64, fx_px: f64) -> f64 {
    2.0 * radius_m * fx_px / MIN_WIDTH_PX
}

/// Detector thresholds, and the camera's readout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwinParams {
    /// Smallest blob taken for a column, pixels.
    pub min_area_px: i32,
    /// Pixels added around a column's box for the next frame's search (its motion between frames).
    pub track_margin_px: i32,
    /// Fraction of the column's height (centred) whose rows are measured.
    pub band_fraction: f64,
    /// Rolling-shutter readout time from the first row to the last, seconds (0: global shutter).
    pub readout_s: f64,
}

impl Default for TwinParams {
    fn default() -> Self {
        Self { min_area_px: 12, track_margin_px: 24, band_fraction: 0.6, readout_s: 0.0 }
    }
}

/// What the detector keeps of a target between frames.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    region: Region,
    angular_width_rad: f64,
}

/// The stateful detector of one camera: its targets, the regions tracked from the last frame and
/// the hue each target's column was last seen with.
#[derive(Debug, Clone)]
pub struct TwinDetector {
    intrinsics: CameraIntrinsics,
    targets: Vec<ColorTarget>,
    params: TwinParams,
    tracks: BTreeMap<TargetId, Track>,
    /// Per target (in `targets` order): the hue its window is centred on, and how far that may move
    /// from the configured colour's.
    hues: Vec<(f64, f64)>,
}

/// A blob of one colour: bounding box (frame coordinates) and area.
#[derive(Debug, Clone, Copy)]
struct Blob {
    region: Region,
    area: i32,
}

/// What stage 2 made of a region.
enum Measured {
    Found(TargetDetection),
    /// A blob of the colour that is not the target's column.
    NotColumn(ColumnReject),
    Nothing,
}

/// Signed hue difference a − b, OpenCV units in (−90, 90].
fn hue_offset(a: f64, b: f64) -> f64 {
    90.0 - (b - a + 90.0).rem_euclid(180.0)
}

impl TwinDetector {
    pub fn new(intrinsics: CameraIntrinsics, targets: Vec<ColorTarget>, params: TwinParams) -> Self {
        let configured: Vec<f64> = targets.iter().map(|t| hue_of(t.color_rgb)).collect();
        let hues = configured
            .iter()
            .enumerate()
            .map(|(i, &h)| {
                // Its window (±HUE_TOL) kept clear of every other target's colour, with 3 units
                // for that colour's own scatter under noise and the 8-bit hue's rounding.
                let nearest = configured
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(_, &o)| hue_distance(h, o))
                    .fold(f64::INFINITY, f64::min);
                (h, (nearest - HUE_TOL - 3.0).clamp(0.0, MAX_HUE_DRIFT))
            })
            .collect();
        Self { intrinsics, targets, params, tracks: BTreeMap::new(), hues }
    }

    /// Forgets every tracked region (the next frame is searched whole) and learned colour.
    pub fn reset(&mut self) {
        self.tracks.clear();
        for (hue, t) in self.hues.iter_mut().zip(&self.targets) {
            hue.0 = hue_of(t.color_rgb);
        }
    }

    /// Forgets the tracked regions but keeps the learned colours (the next frame shows another
    /// scene through the same camera).
    pub fn forget_regions(&mut self) {
        self.tracks.clear();
    }

    /// Detects every target in a BGR frame.
    pub fn detect(&mut self, image: &Mat) -> Result<FrameDetections, VisionError> {
        validate_frame(image, &self.intrinsics)?;
        let (w, h) = (image.cols(), image.rows());
        let mut found: Vec<TargetDetection> = Vec::new();
        let mut rejected: BTreeMap<TargetId, ColumnReject> = BTreeMap::new();
        let mut untracked: Vec<usize> = Vec::new();
        // Stage 2 straight away where a region is tracked.
        for i in 0..self.targets.len() {
            let Some(track) = self.tracks.get(&self.targets[i].id).copied() else {
                untracked.push(i);
                continue;
            };
            match self.measure(image, i, track.region.grown(self.params.track_margin_px, w, h), true)? {
                Measured::Found(d) => found.push(d),
                Measured::NotColumn(_) | Measured::Nothing => untracked.push(i),
            }
        }
        // Stage 1 for the rest: the whole frame at half resolution (a 10 m column is still a few
        // pixels wide there), once, then stage 2 at full resolution in each blob's region.
        let mut stage1_us = None;
        if !untracked.is_empty() {
            let started = Instant::now();
            let mut small = Mat::default();
            imgproc::pyr_down(image, &mut small, core::Size::default(), core::BORDER_DEFAULT)?;
            let mut hsv = Mat::default();
            imgproc::cvt_color(&small, &mut hsv, imgproc::COLOR_BGR2HSV, 0)?;
            let mut candidates = Vec::new();
            let whole = Region { x: 0, y: 0, width: small.cols(), height: small.rows() };
            for &i in &untracked {
                let mask = mask_for_hue(&hsv, self.hues[i].0)?;
                let blobs: Vec<Blob> = self
                    .blobs(&mask, whole, STAGE1_SCALE)?
                    .into_iter()
                    .take(STAGE1_CANDIDATES)
                    .map(|b| Blob {
                        region: Region {
                            x: b.region.x * STAGE1_SCALE,
                            y: b.region.y * STAGE1_SCALE,
                            width: b.region.width * STAGE1_SCALE,
                            height: b.region.height * STAGE1_SCALE,
                        },
                        ..b
                    })
                    .collect();
                candidates.push((i, blobs));
            }
            stage1_us = Some(started.elapsed().as_secs_f64() * 1e6);
            for (i, blobs) in candidates {
                let id = self.targets[i].id.clone();
                self.tracks.remove(&id);
                // The first blob that is the column, preferring one the frame's border does not cut
                // (a cut one cannot be judged by its shape).
                let mut cut: Option<TargetDetection> = None;
                for blob in blobs {
                    match self.measure(image, i, blob.region.grown(4 + STAGE1_SCALE, w, h), false)? {
                        Measured::Found(d) if d.truncated => {
                            cut.get_or_insert(d);
                        }
                        Measured::Found(d) => {
                            cut = None;
                            rejected.remove(&id);
                            found.push(d);
                            break;
                        }
                        Measured::NotColumn(why) => {
                            rejected.entry(id.clone()).or_insert(why);
                        }
                        Measured::Nothing => {}
                    }
                }
                if let Some(d) = cut {
                    rejected.remove(&id);
                    found.push(d);
                }
            }
        }
        let (detections, occluded) = self.resolve_overlaps(found);
        for (hidden, _) in &occluded {
            self.tracks.remove(hidden);
        }
        for d in &detections {
            self.tracks
                .insert(d.target.clone(), Track { region: d.region, angular_width_rad: d.angular_width_rad });
            self.learn_hue(d);
        }
        let rejected = rejected.into_iter().collect();
        Ok(FrameDetections { detections, occluded, rejected, stage1_us })
    }

    /// Moves the target's hue window towards the colour its column was just measured with.
    fn learn_hue(&mut self, d: &TargetDetection) {
        let Some(i) = self.targets.iter().position(|t| t.id == d.target) else { return };
        let configured = hue_of(self.targets[i].color_rgb);
        let (hue, drift) = &mut self.hues[i];
        let seen = hue_of(d.column_rgb);
        let moved = *hue + HUE_LEARNING * hue_offset(seen, *hue);
        let from_configured = hue_offset(moved, configured).clamp(-*drift, *drift);
        *hue = (configured + from_configured).rem_euclid(180.0);
    }

    /// The upright, solid blobs of a colour mask, largest first, whose top-left pixel is at
    /// `within`'s corner, in the coordinates of an image `scale` times smaller than the frame.
    fn blobs(&self, mask: &Mat, within: Region, scale: i32) -> Result<Vec<Blob>, VisionError> {
        let (mut labels, mut stats, mut centroids) = (Mat::default(), Mat::default(), Mat::default());
        let n = imgproc::connected_components_with_stats(
            mask,
            &mut labels,
            &mut stats,
            &mut centroids,
            8,
            core::CV_32S,
        )?;
        let mut out = Vec::new();
        for label in 1..n {
            let s = |k| stats.at_2d::<i32>(label, k).copied();
            let (area, bw, bh) =
                (s(imgproc::CC_STAT_AREA)?, s(imgproc::CC_STAT_WIDTH)?, s(imgproc::CC_STAT_HEIGHT)?);
            let (bx, by) = (s(imgproc::CC_STAT_LEFT)?, s(imgproc::CC_STAT_TOP)?);
            // A column stands upright: a blob much wider than tall is not one (unless the frame's
            // top or bottom border cuts it).
            let cut_vertically =
                within.y + by <= 0 || within.y + by + bh >= self.intrinsics.height_px as i32 / scale;
            // And it fills its box: scattered pixels of the right hue (noise, texture) do not.
            let solid = area * 2 >= bw * bh;
            let (min_area, min_height) = (self.params.min_area_px / (scale * scale), MIN_HEIGHT_PX / scale);
            if area < min_area.max(2) || bh < min_height || !solid || (bh * 5 < bw * 4 && !cut_vertically) {
                continue;
            }
            out.push(Blob {
                region: Region { x: within.x + bx, y: within.y + by, width: bw, height: bh },
                area,
            });
        }
        out.sort_by_key(|b| std::cmp::Reverse(b.area));
        Ok(out)
    }

    /// Stage 2: the column of target `i` inside `search`, measured row by row and checked.
    fn measure(&self, image: &Mat, i: usize, search: Region, tracked: bool) -> Result<Measured, VisionError> {
        if search.width < 3 || search.height < 3 {
            return Ok(Measured::Nothing);
        }
        let t = &self.targets[i];
        let started = Instant::now();
        let roi = Mat::roi(image, search.rect())?.try_clone()?;
        let mut hsv = Mat::default();
        imgproc::cvt_color(&roi, &mut hsv, imgproc::COLOR_BGR2HSV, 0)?;
        let mask = mask_for_hue(&hsv, self.hues[i].0)?;
        let local = Region { x: 0, y: 0, width: search.width, height: search.height };
        let Some(blob) = self.blobs(&mask, local, 1)?.into_iter().next() else {
            return Ok(Measured::Nothing);
        };
        let b = blob.region;
        let (frame_w, frame_h) = (self.intrinsics.width_px as i32, self.intrinsics.height_px as i32);
        // A blob cut by the search region (not by the frame) has moved out of it: search wider.
        let cut_by_search = (b.x == 0 && search.x > 0)
            || (b.x + b.width == search.width && search.x + search.width < frame_w);
        if tracked && cut_by_search {
            return Ok(Measured::Nothing);
        }
        let truncated = search.x + b.x <= 0 || search.x + b.x + b.width >= frame_w;
        let boxed = BlobBox { x: b.x, y: b.y, width: b.width, height: b.height };
        let Some(measured) = measure_rows(&roi, &mask, boxed, self.params.band_fraction)? else {
            return Ok(Measured::Nothing);
        };
        // Per row: bearing, centre, width, angular width (frame coordinates).
        let mut per_row: Vec<(f64, f64, f64, f64)> = Vec::new();
        let mut rows = Vec::new();
        for row in measured.rows {
            let (v_frame, c_frame) = ((search.y + row.v) as f64, search.x as f64 + row.centre);
            let edge = |u: f64| self.intrinsics.bearing_of_pixel(&Point2::new(u, v_frame));
            if let (Ok(left), Ok(right)) = (edge(c_frame - 0.5 * row.width), edge(c_frame + 0.5 * row.width))
            {
                per_row.push((0.5 * (left + right), c_frame, row.width, left - right));
                rows.push(row);
            }
        }
        if per_row.is_empty() {
            return Ok(Measured::Nothing);
        }
        if let Err(why) = check_widths(&rows) {
            return Ok(Measured::NotColumn(why));
        }
        let n = per_row.len();
        let med =
            |f: fn(&(f64, f64, f64, f64)) -> f64| median(&mut per_row.iter().map(f).collect::<Vec<_>>());
        let (bearing_rad, u_px, width_px) = (med(|r| r.0), med(|r| r.1), med(|r| r.2));
        let angular_width_rad = med(|r| r.3);
        let region = Region { x: search.x + b.x, y: search.y + b.y, width: b.width, height: b.height };
        // (A column cut by the frame's border is narrower than it is: flagged, not judged by shape.)
        let shape_known = if truncated { None } else { t.span };
        if let (Some(span), Some(range)) =
            (shape_known, range_from_angular_width(t.radius_m, angular_width_rad))
        {
            if let Some(expected) = expected_rows(&self.intrinsics, &span, bearing_rad, range) {
                let (top, bottom) = (region.y as f64, (region.y + region.height) as f64);
                if let Err(why) = check_shape(expected, top, bottom, frame_h as f64, self.intrinsics.cy_px) {
                    return Ok(Measured::NotColumn(why));
                }
            }
        }
        let fit = fit_rows(&rows);
        let v_px = search.y as f64 + median(&mut rows.iter().map(|r| r.v as f64).collect::<Vec<_>>());
        // The bearing's σ: the centre's, through the lens's local scale (radians per pixel).
        let sigma_px = centre_sigma_px(&fit, n);
        let per_px = self
            .intrinsics
            .bearing_of_pixel(&Point2::new(u_px - 0.5, v_px))
            .and_then(|a| Ok(a - self.intrinsics.bearing_of_pixel(&Point2::new(u_px + 0.5, v_px))?))
            .unwrap_or(1.0 / self.intrinsics.fx_px);
        let width_jump = tracked
            && self.tracks.get(&t.id).is_some_and(|p| {
                (angular_width_rad - p.angular_width_rad).abs() > WIDTH_JUMP * p.angular_width_rad
            });
        let confidence = (n as f64 / 8.0).min(1.0)
            * (-fit.row_sigma_px).exp()
            * if truncated { 0.25 } else { 1.0 }
            * if width_jump { 0.5 } else { 1.0 };
        Ok(Measured::Found(TargetDetection {
            target: t.id.clone(),
            bearing_rad,
            bearing_sigma_rad: sigma_px * per_px.abs(),
            row_time_s: row_time_s(v_px, frame_h as f64, self.params.readout_s),
            u_px,
            v_px,
            width_px,
            angular_width_rad,
            region,
            column_rgb: measured.column_rgb,
            confidence,
            truncated,
            tracked,
            stage2_us: started.elapsed().as_secs_f64() * 1e6,
        }))
    }

    /// Where two detections' columns overlap, the nearer one (smaller range for its radius from
    /// its apparent width) is kept and the other reported occluded.
    fn resolve_overlaps(
        &self,
        found: Vec<TargetDetection>,
    ) -> (Vec<TargetDetection>, Vec<(TargetId, TargetId)>) {
        let radius = |id: &TargetId| self.targets.iter().find(|t| &t.id == id).map_or(0.05, |t| t.radius_m);
        // The inverse of the range the angular width implies (ρ / sin(α/2)).
        let nearness = |d: &TargetDetection| (0.5 * d.angular_width_rad).sin() / radius(&d.target);
        let mut hidden: BTreeMap<TargetId, TargetId> = BTreeMap::new();
        for (i, a) in found.iter().enumerate() {
            for b in &found[i + 1..] {
                if a.region.overlaps(&b.region, 1) {
                    let (far, near) = if nearness(a) >= nearness(b) { (b, a) } else { (a, b) };
                    hidden.entry(far.target.clone()).or_insert_with(|| near.target.clone());
                }
            }
        }
        let occluded = hidden.iter().map(|(h, by)| (h.clone(), by.clone())).collect();
        (found.into_iter().filter(|d| !hidden.contains_key(&d.target)).collect(), occluded)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::sim::render::{render, RenderScene};
    use crate::drivers::sim::scene::Cylinder;
    use crate::model::camera::CameraPose;
    use crate::model::pose::Pose2;
    use nalgebra::Vector3;

    const RED: [u8; 3] = [255, 0, 0];
    const GREEN: [u8; 3] = [0, 200, 0];

    fn camera() -> CameraPose {
        CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.0), height_m: 0.8 }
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

    fn target(name: &str, rgb: [u8; 3]) -> ColorTarget {
        // The test columns stand 0.25–0.6 m high; the camera is at 0.8 m.
        let span = Some(ColumnSpan { bottom_m: -0.55, top_m: -0.2 });
        ColorTarget { id: TargetId::Member(name.into()), color_rgb: rgb, radius_m: 0.04, span }
    }

    fn detector(targets: Vec<ColorTarget>) -> TwinDetector {
        TwinDetector::new(crate::config::paper_camera(), targets, TwinParams::default())
    }

    fn frame(cylinders: Vec<Cylinder>, seed: u64) -> Mat {
        let scene = RenderScene {
            intrinsics: crate::config::paper_camera(),
            camera: camera(),
            cylinders,
            noise_sigma: 3.0,
            seed,
            effects: None,
        };
        render(&scene).unwrap()
    }

    /// How far (°) a detected bearing is from the column's axis at (x, y); printed, for the
    /// bounds below, each at about twice the worst measured (the frames are rendered with seeded
    /// noise: the same every run). Measured: tracked 0.00144°, searched again 0.00113°, the
    /// nearer of two 0.00104°, half hidden 0.00023°, at three gains 0.00160°, colours beyond the
    /// separation 0.00158°, within the window 0.00112°.
    fn bearing_error_deg(what: &str, bearing_rad: f64, x: f64, y: f64) -> f64 {
        let e = (bearing_rad - truth(x, y)).abs().to_degrees();
        eprintln!("{what}: bearing off by {e:.5}°");
        e
    }

    /// The bearing of a column's axis in the camera frame.
    fn truth(x: f64, y: f64) -> f64 {
        let p = camera().camera_from_world(&Vector3::new(x, y, 0.4));
        -(p.x / p.z).atan()
    }

    #[test]
    fn bearings_are_within_a_twentieth_of_a_degree_from_1_to_10_m() {
        let mut errors = Vec::new();
        let mut ranges = Vec::new();
        for d in [1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0] {
            for (i, deg) in [-24.0f64, -12.0, -3.0, 0.0, 7.0, 15.0, 25.0].into_iter().enumerate() {
                let (x, y) = (d * deg.to_radians().cos(), d * deg.to_radians().sin());
                let mut det = detector(vec![target("r", RED)]);
                let found = det.detect(&frame(vec![column(x, y, RED)], 100 + i as u64)).unwrap();
                assert_eq!(found.detections.len(), 1, "column at {d} m, {deg}°: {found:?}");
                let got = &found.detections[0];
                assert!(!got.truncated && !got.tracked && found.stage1_us.is_some());
                errors.push((got.bearing_rad - truth(x, y)).to_degrees());
                // The angular width, for the range it implies: ρ / sin(α/2).
                let range =
                    crate::model::camera::range_from_angular_width(0.04, got.angular_width_rad).unwrap();
                assert!((range - d).abs() < 0.07 * d, "{d} m, {deg}°: the width says {range:.2} m");
                ranges.push((d, range));
            }
        }
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        let max = errors.iter().fold(0f64, |m, e| m.max(e.abs()));
        let widths: Vec<f64> = ranges.iter().map(|(d, r)| (r - d).abs() / d).collect();
        let worst_width = widths.iter().fold(0f64, |m, e| m.max(*e));
        eprintln!(
            "bearing error RMS {rms:.4}°, max {max:.4}° over {} columns; range from width worst {:.1} %",
            errors.len(),
            worst_width * 100.0
        );
        // The README claims a twentieth of a degree; measured: RMS 0.0011°, max 0.0041°, range from
        // the width 3.3 % off at worst.
        assert!(rms <= 0.0025, "bearing error RMS {rms:.4}° (max {max:.4}°) over {} columns", errors.len());
        assert!(max <= 0.01, "bearing error max {max:.4}°");
        assert!(worst_width <= 0.07, "range from the width off by {:.1} %", worst_width * 100.0);
    }

    #[test]
    fn nothing_is_found_where_there_is_nothing() {
        let mut det = detector(vec![target("r", RED), target("g", GREEN), target("b", [0, 0, 255])]);
        assert!(det.detect(&frame(vec![], 1)).unwrap().detections.is_empty());
        // Pure noise: every pixel a random colour.
        let mut noise =
            Mat::new_rows_cols_with_default(480, 640, core::CV_8UC3, core::Scalar::all(0.0)).unwrap();
        core::RNG::new(7)
            .unwrap()
            .fill(&mut noise, core::RNG_UNIFORM, &core::Scalar::all(0.0), &core::Scalar::all(256.0), false)
            .unwrap();
        let found = det.detect(&noise).unwrap();
        assert!(found.detections.is_empty(), "{:?}", found.detections);
        // A column of another colour is not one of ours.
        assert!(det.detect(&frame(vec![column(3.0, 0.0, [255, 255, 0])], 2)).unwrap().detections.is_empty());
    }

    #[test]
    fn the_next_frame_is_measured_in_the_tracked_region_and_a_lost_target_is_searched_again() {
        let mut det = detector(vec![target("r", RED)]);
        let first = det.detect(&frame(vec![column(3.0, 0.2, RED)], 1)).unwrap();
        assert!(first.stage1_us.is_some() && !first.detections[0].tracked);
        // It moved a little: found in its region, stage 1 not run.
        let second = det.detect(&frame(vec![column(3.0, 0.23, RED)], 2)).unwrap();
        assert_eq!(second.stage1_us, None);
        let d = &second.detections[0];
        assert!(d.tracked);
        assert!(bearing_error_deg("tracked", d.bearing_rad, 3.0, 0.23) < 0.003);
        // It jumped across the frame (the camera panned): the region is empty, stage 1 finds it.
        let third = det.detect(&frame(vec![column(3.0, -1.2, RED)], 3)).unwrap();
        assert!(third.stage1_us.is_some());
        assert!(!third.detections[0].tracked);
        assert!(bearing_error_deg("searched again", third.detections[0].bearing_rad, 3.0, -1.2) < 0.0025);
        // Gone: nothing reported, and the next frame searches the whole frame again.
        assert!(det.detect(&frame(vec![], 4)).unwrap().detections.is_empty());
        assert!(det.detect(&frame(vec![], 5)).unwrap().stage1_us.is_some());
    }

    #[test]
    fn of_two_overlapping_columns_the_nearer_wins_and_the_farther_is_occluded() {
        let mut det = detector(vec![target("near", RED), target("far", GREEN)]);
        // The far column straight behind the near one's edge: partly hidden.
        let found = det.detect(&frame(vec![column(2.0, 0.0, RED), column(5.0, 0.09, GREEN)], 1)).unwrap();
        let ids: Vec<&TargetId> = found.detections.iter().map(|d| &d.target).collect();
        assert_eq!(ids, [&TargetId::Member("near".into())], "{found:?}");
        assert_eq!(found.occluded, vec![(TargetId::Member("far".into()), TargetId::Member("near".into()))]);
        assert!(bearing_error_deg("nearer of two", found.detections[0].bearing_rad, 2.0, 0.0) < 0.0022);
        // Apart, both are seen.
        let apart = det.detect(&frame(vec![column(2.0, 0.0, RED), column(5.0, 1.0, GREEN)], 2)).unwrap();
        assert_eq!(apart.detections.len(), 2);
        assert!(apart.occluded.is_empty());
    }

    #[test]
    fn a_column_cut_by_the_frame_border_is_flagged() {
        let mut det = detector(vec![target("r", RED)]);
        // At 3 m on the bearing of the frame's left border (at the column's middle row): half cut.
        let k = crate::config::paper_camera();
        let edge = k.bearing_of_pixel(&Point2::new(0.0, 300.0)).unwrap();
        let (x, y) = (3.0 * edge.cos(), 3.0 * edge.sin());
        let found = det.detect(&frame(vec![column(x, y, RED)], 1)).unwrap();
        let d = &found.detections[0];
        assert!(d.truncated, "{d:?}");
        assert!(d.confidence <= 0.25);
        let whole = det.detect(&frame(vec![column(3.0, 0.0, RED)], 2)).unwrap();
        assert!(!whole.detections[0].truncated && whole.detections[0].confidence > 0.5);
    }

    #[test]
    fn a_column_partly_hidden_by_a_body_in_front_keeps_its_bearing() {
        let mut det = detector(vec![target("r", RED)]);
        // A grey box in front hides the column's lower half.
        let box_in_front = Cylinder {
            centre: Point2::new(2.0, 0.02),
            radius_m: 0.08,
            z_bottom_m: 0.0,
            z_top_m: 0.5,
            color_rgb: [90, 90, 90],
            owner: None,
        };
        let found = det.detect(&frame(vec![column(4.0, 0.0, RED), box_in_front], 1)).unwrap();
        let d = &found.detections[0];
        assert!(bearing_error_deg("half hidden", d.bearing_rad, 4.0, 0.0) < 0.0005, "{d:?}");
    }

    #[test]
    fn darker_and_brighter_scenes_give_the_same_bearings() {
        let image = frame(vec![column(3.0, 0.4, RED), column(6.0, -0.9, GREEN)], 1);
        for gain in [0.45, 1.0, 1.5] {
            let mut lit = Mat::default();
            image.convert_to(&mut lit, -1, gain, 0.0).unwrap();
            let mut det = detector(vec![target("r", RED), target("g", GREEN)]);
            let found = det.detect(&lit).unwrap();
            assert_eq!(found.detections.len(), 2, "gain {gain}: {found:?}");
            for (d, (x, y)) in found.detections.iter().zip([(3.0, 0.4), (6.0, -0.9)]) {
                let err = bearing_error_deg(&format!("gain {gain}"), d.bearing_rad, x, y);
                assert!(err < 0.0032, "gain {gain}, {:?}: {err:.4}°", d.target);
            }
        }
    }

    /// The separation rule of `detect::hue_separation_needed`, against the detector on rendered
    /// frames (image noise σ 3): two hues just beyond it are each found as themselves and never
    /// as the other; one within the other's window is taken for it.
    #[test]
    fn colours_just_beyond_the_needed_separation_are_told_apart() {
        use crate::vision::detect::{distinguishable, hue_distance, hue_separation_needed};
        let orange = [255, 98, 0]; // hue 11.53
        let (apart, needed) =
            (hue_distance(hue_of(RED), hue_of(orange)), hue_separation_needed(RED, orange, 3.0));
        assert!(apart > needed && apart < needed + 0.1, "{apart} vs {needed}");
        // One level of green less (hue 11.29) is refused by the rule.
        assert!(!distinguishable(RED, [255, 96, 0], 3.0));
        let (r, o) = (target("r", RED), target("o", orange));
        for seed in 1..=4 {
            let both = frame(vec![column(3.0, 0.5, RED), column(3.5, -0.6, orange)], seed);
            let found = det_all(&mut detector(vec![r.clone(), o.clone()]), &both);
            assert_eq!(found.len(), 2, "seed {seed}: {found:?}");
            for (d, (id, x, y)) in found.iter().zip([("o", 3.5, -0.6), ("r", 3.0, 0.5)]) {
                assert_eq!(d.target, TargetId::Member(id.into()), "seed {seed}");
                let err = bearing_error_deg(&format!("beyond the separation, {id}"), d.bearing_rad, x, y);
                assert!(err < 0.0032, "seed {seed}, {id}: {err:.4}°");
            }
            // Alone in the frame, neither is taken for the other.
            let red_only = frame(vec![column(3.0, 0.5, RED)], seed + 10);
            assert!(det_all(&mut detector(vec![o.clone()]), &red_only).is_empty(), "seed {seed}");
            let orange_only = frame(vec![column(3.5, -0.6, orange)], seed + 20);
            assert!(det_all(&mut detector(vec![r.clone()]), &orange_only).is_empty(), "seed {seed}");
            // A hue within red's window (8 units: 68 levels of green) is found where red is.
            let near = target("near", [255, 68, 0]);
            let confused = det_all(&mut detector(vec![near]), &red_only);
            assert_eq!(confused.len(), 1, "seed {seed}: {confused:?}");
            assert!(bearing_error_deg("within the window", confused[0].bearing_rad, 3.0, 0.5) < 0.0023);
        }
    }

    /// The detections of a frame, sorted by target.
    fn det_all(det: &mut TwinDetector, image: &Mat) -> Vec<TargetDetection> {
        let mut found = det.detect(image).unwrap().detections;
        found.sort_by(|a, b| a.target.cmp(&b.target));
        found
    }

    #[test]
    fn empty_and_malformed_frames_are_typed_errors_and_keep_the_tracks() {
        let mut det = detector(vec![target("r", RED)]);
        det.detect(&frame(vec![column(3.0, 0.0, RED)], 1)).unwrap();
        assert_eq!(det.detect(&Mat::default()), Err(VisionError::Empty));
        let gray = Mat::new_rows_cols_with_default(480, 640, core::CV_8UC1, core::Scalar::all(0.0)).unwrap();
        assert!(matches!(det.detect(&gray), Err(VisionError::WrongType(_))));
        let small = Mat::new_rows_cols_with_default(10, 10, core::CV_8UC3, core::Scalar::all(0.0)).unwrap();
        assert!(matches!(det.detect(&small), Err(VisionError::WrongSize { .. })));
        assert!(det.detect(&frame(vec![column(3.0, 0.01, RED)], 2)).unwrap().detections[0].tracked);
    }
}
