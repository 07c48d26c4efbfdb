//! Renders the leader's camera view with OpenCV: floor and backdrop, the landmark columns, each
//! member's body and the uniquely coloured column on top (the paper's twin-imaging target), through
//! the same pinhole + radial distortion model as `model::camera`, with pixel noise.
//!
//! Each cylinder is drawn as its exact silhouette: the two vertical tangent edges and the near (or,
//! seen from above, far) rims, densely sampled so that distortion bends them as a real lens would,
//! far objects first. A pixel takes the colour in proportion to the area of it the silhouette
//! covers (filled at 8× resolution in each direction, then box-averaged), so an edge lands where the
//! model says to a fraction of a pixel — OpenCV's own anti-aliased fill would widen every object by
//! about a pixel.

use nalgebra::{Point2, Vector3};
use opencv::core::{self, Mat, Point, Scalar, Vector, CV_16SC3, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;

use super::imaging::{compress, expose, Exposure, Imaging};
use super::scene::Cylinder;
use crate::model::angle::wrap_angle;
use crate::model::camera::{CameraIntrinsics, CameraPose};

/// Sub-pixel bits of `fill_poly` coordinates.
const SHIFT: i32 = 4;
/// Supersampling factor of each object's coverage mask.
const SUPERSAMPLE: i32 = 8;
const BACKDROP_BGR: (f64, f64, f64) = (205.0, 200.0, 195.0);
const FLOOR_BGR: (f64, f64, f64) = (115.0, 120.0, 125.0);

/// Everything needed to draw one frame; captured by the world at the frame's time.
#[derive(Debug, Clone)]
pub struct RenderScene {
    pub intrinsics: CameraIntrinsics,
    pub camera: CameraPose,
    pub cylinders: Vec<Cylinder>,
    pub noise_sigma: f64,
    pub seed: u64,
    /// A real camera's defects and what moved while the frame was taken; `None`: the ideal camera.
    pub effects: Option<CameraEffects>,
}

/// The camera's imaging defects and the frame's exposure (see [`super::imaging`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraEffects {
    pub imaging: Imaging,
    pub exposure: Exposure,
}

/// A frame the world wants rendered, stamped with its capture time.
#[derive(Debug, Clone)]
pub struct FrameRequest {
    pub stamp_ns: i64,
    pub scene: RenderScene,
}

/// The largest normalized radius at which the distortion is still monotone (beyond it the model
/// folds back); points further out are pulled in to it, which only affects off-image geometry.
fn monotone_radius(k: &CameraIntrinsics) -> f64 {
    let mut r: f64 = 0.0;
    while r < 3.0 {
        let r2 = r * r;
        if 1.0 + r2 * (3.0 * k.k1 + r2 * (5.0 * k.k2 + r2 * 7.0 * k.k3)) <= 0.05 {
            break;
        }
        r += 0.01;
    }
    r.max(0.05)
}

fn project(k: &CameraIntrinsics, p: &Vector3<f64>, r_max: f64) -> Option<Point2<f64>> {
    if p.z < 0.05 {
        return None;
    }
    let (mut xn, mut yn) = (p.x / p.z, p.y / p.z);
    let r = xn.hypot(yn);
    if r > r_max {
        xn *= r_max / r;
        yn *= r_max / r;
    }
    k.project(&Vector3::new(xn, yn, 1.0))
}

/// The silhouette of a vertical cylinder as world points (x, y, z), counter-clockwise in the image.
pub fn silhouette(camera: &CameraPose, c: &Cylinder, samples: usize) -> Option<Vec<Vector3<f64>>> {
    let eye = camera.world_from_camera.position();
    let d = c.centre - eye;
    let dist = d.norm();
    if dist <= c.radius_m * 1.05 {
        return None;
    }
    let phi = d.y.atan2(d.x);
    let delta = (c.radius_m / dist).asin();
    let tangent_len = (dist * dist - c.radius_m * c.radius_m).sqrt();
    let tangent = |a: f64| Point2::new(eye.x + tangent_len * a.cos(), eye.y + tangent_len * a.sin());
    let (left, right) = (tangent(phi + delta), tangent(phi - delta));
    let angle_of = |p: &Point2<f64>| (p.y - c.centre.y).atan2(p.x - c.centre.x);
    let (a_left, a_right) = (angle_of(&left), angle_of(&right));
    // The rim arc from the left tangent point to the right one, on the side facing the camera
    // (`near`) or away from it.
    let arc = |near: bool| -> Vec<Point2<f64>> {
        let mut sweep = wrap_angle(a_right - a_left);
        let mid = a_left + 0.5 * sweep;
        let faces_camera = (mid - (phi + std::f64::consts::PI)).cos() > 0.0;
        if faces_camera != near {
            sweep -= std::f64::consts::TAU * sweep.signum();
        }
        (0..=samples)
            .map(|i| {
                let a = a_left + sweep * i as f64 / samples as f64;
                Point2::new(c.centre.x + c.radius_m * a.cos(), c.centre.y + c.radius_m * a.sin())
            })
            .collect()
    };
    let h = camera.height_m;
    let top = arc(h < c.z_top_m);
    let bottom = arc(h > c.z_bottom_m);
    let mut out = Vec::with_capacity(4 * (samples + 1));
    let edge = |p: &Point2<f64>, from: f64, to: f64, out: &mut Vec<Vector3<f64>>| {
        for i in 0..=samples {
            out.push(Vector3::new(p.x, p.y, from + (to - from) * i as f64 / samples as f64));
        }
    };
    edge(&left, c.z_bottom_m, c.z_top_m, &mut out);
    out.extend(top.iter().map(|p| Vector3::new(p.x, p.y, c.z_top_m)));
    edge(&right, c.z_top_m, c.z_bottom_m, &mut out);
    out.extend(bottom.iter().rev().map(|p| Vector3::new(p.x, p.y, c.z_bottom_m)));
    Some(out)
}

fn bgr(rgb: [u8; 3]) -> Scalar {
    Scalar::new(rgb[2] as f64, rgb[1] as f64, rgb[0] as f64, 0.0)
}

/// Blends `rgb` into `img` over the polygon `pts` (pixel coordinates, pixel centres at integers),
/// each pixel in proportion to the area of it the polygon covers.
fn paint_polygon(img: &mut Mat, pts: &[Point2<f64>], rgb: [u8; 3]) -> opencv::Result<()> {
    let (w, h) = (img.cols(), img.rows());
    let (x0, x1) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.x), b.max(p.x)));
    let (y0, y1) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.y), b.max(p.y)));
    let (bx0, by0) = (((x0 - 0.5).floor() as i32).max(0), ((y0 - 0.5).floor() as i32).max(0));
    let (bx1, by1) = (((x1 + 0.5).ceil() as i32 + 1).min(w), ((y1 + 0.5).ceil() as i32 + 1).min(h));
    if bx1 <= bx0 || by1 <= by0 {
        return Ok(());
    }
    let (bw, bh) = (bx1 - bx0, by1 - by0);
    let s = SUPERSAMPLE as f64;
    let scale = (1 << SHIFT) as f64;
    // Low-resolution x ↔ high-resolution j: j = S·(x + ½) − ½ (both with pixel centres at integers).
    let hi: Vec<Point> = pts
        .iter()
        .map(|p| {
            let hx = s * (p.x - bx0 as f64 + 0.5) - 0.5;
            let hy = s * (p.y - by0 as f64 + 0.5) - 0.5;
            Point::new((hx * scale).round() as i32, (hy * scale).round() as i32)
        })
        .collect();
    let mut mask =
        Mat::new_rows_cols_with_default(bh * SUPERSAMPLE, bw * SUPERSAMPLE, core::CV_8UC1, Scalar::all(0.0))?;
    let mut polys = Vector::<Vector<Point>>::new();
    polys.push(Vector::from_iter(hi));
    imgproc::fill_poly(&mut mask, &polys, Scalar::all(255.0), imgproc::LINE_8, SHIFT, Point::new(0, 0))?;
    let mut cover = Mat::default();
    imgproc::resize(&mask, &mut cover, core::Size::new(bw, bh), 0.0, 0.0, imgproc::INTER_AREA)?;
    let mut alpha = Mat::default();
    cover.convert_to(&mut alpha, core::CV_32F, 1.0 / 255.0, 0.0)?;
    let mut channels = Vector::<Mat>::new();
    (0..3).for_each(|_| channels.push(alpha.clone()));
    let mut alpha3 = Mat::default();
    core::merge(&channels, &mut alpha3)?;
    let rect = core::Rect::new(bx0, by0, bw, bh);
    let mut background = Mat::default();
    Mat::roi(img, rect)?.convert_to(&mut background, core::CV_32FC3, 1.0, 0.0)?;
    let colour = Mat::new_rows_cols_with_default(bh, bw, core::CV_32FC3, bgr(rgb))?;
    // out = background + α·(colour − background)
    let (mut diff, mut scaled, mut out) = (Mat::default(), Mat::default(), Mat::default());
    core::subtract(&colour, &background, &mut diff, &core::no_array(), -1)?;
    core::multiply(&diff, &alpha3, &mut scaled, 1.0, -1)?;
    core::add(&background, &scaled, &mut out, &core::no_array(), -1)?;
    let mut out8 = Mat::default();
    out.convert_to(&mut out8, CV_8UC3, 1.0, 0.0)?;
    let mut target = Mat::roi_mut(img, rect)?;
    out8.copy_to(&mut target)?;
    Ok(())
}

/// Draws one frame (BGR, 8 bits).
pub fn render(scene: &RenderScene) -> opencv::Result<Mat> {
    let k = &scene.intrinsics;
    let (w, h) = (k.width_px as i32, k.height_px as i32);
    let mut img = Mat::new_rows_cols_with_default(
        h,
        w,
        CV_8UC3,
        Scalar::new(FLOOR_BGR.0, FLOOR_BGR.1, FLOOR_BGR.2, 0.0),
    )?;
    // The horizon of a level camera is the row through the principal point (a line through the
    // centre stays straight under radial distortion).
    let horizon = (k.cy_px.round() as i32).clamp(0, h);
    imgproc::rectangle(
        &mut img,
        core::Rect::new(0, 0, w, horizon),
        Scalar::new(BACKDROP_BGR.0, BACKDROP_BGR.1, BACKDROP_BGR.2, 0.0),
        -1,
        imgproc::LINE_8,
        0,
    )?;
    let r_max = monotone_radius(k);
    let eye = scene.camera.world_from_camera.position();
    let mut order: Vec<&Cylinder> = scene.cylinders.iter().collect();
    order.sort_by(|a, b| (b.centre - eye).norm().total_cmp(&(a.centre - eye).norm()));
    for c in order {
        let Some(outline) = silhouette(&scene.camera, c, 24) else { continue };
        let pts: Option<Vec<Point2<f64>>> = outline
            .iter()
            .map(|p| {
                let px = project(k, &scene.camera.camera_from_world(p), r_max)?;
                // Far off-image points are clamped so that integer coordinates cannot overflow.
                Some(Point2::new(
                    px.x.clamp(-4.0 * w as f64, 5.0 * w as f64),
                    px.y.clamp(-4.0 * h as f64, 5.0 * h as f64),
                ))
            })
            .collect();
        let Some(pts) = pts else { continue };
        paint_polygon(&mut img, &pts, c.color_rgb)?;
    }
    if let Some(e) = &scene.effects {
        img = expose(&img, &e.imaging, &e.exposure, k)?;
    }
    if scene.noise_sigma > 0.0 {
        let mut noise = Mat::new_rows_cols_with_default(h, w, CV_16SC3, Scalar::all(0.0))?;
        let mut rng = core::RNG::new(scene.seed)?;
        rng.fill(&mut noise, core::RNG_NORMAL, &Scalar::all(0.0), &Scalar::all(scene.noise_sigma), false)?;
        let mut noisy = Mat::default();
        core::add(&img, &noise, &mut noisy, &core::no_array(), CV_8UC3)?;
        img = noisy;
    }
    match &scene.effects {
        Some(e) if e.imaging.jpeg_quality > 0 => compress(&img, e.imaging.jpeg_quality),
        _ => Ok(img),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::pose::Pose2;

    fn intrinsics() -> CameraIntrinsics {
        crate::config::paper_camera()
    }

    /// The scene with nothing in it, without noise.
    fn empty_frame(k: CameraIntrinsics, camera: CameraPose) -> Mat {
        let scene = RenderScene {
            intrinsics: k,
            camera,
            cylinders: vec![],
            noise_sigma: 0.0,
            seed: 0,
            effects: None,
        };
        render(&scene).unwrap()
    }

    fn red_column(x: f64, y: f64) -> Cylinder {
        Cylinder {
            centre: Point2::new(x, y),
            radius_m: 0.04,
            z_bottom_m: 0.25,
            z_top_m: 0.6,
            color_rgb: [255, 0, 0],
            owner: None,
        }
    }

    /// Coverage-weighted centre column of the red column on row `v`: coverage of each pixel from
    /// how far its red channel moved from the empty scene's towards pure red.
    fn red_centre(img: &Mat, empty: &Mat, v: i32) -> Option<f64> {
        let (mut sum, mut weight) = (0.0, 0.0);
        for u in 0..img.cols() {
            let p = img.at_2d::<core::Vec3b>(v, u).ok()?;
            let bg = empty.at_2d::<core::Vec3b>(v, u).ok()?;
            let cover = ((bg[0] as f64 - p[0] as f64) / bg[0] as f64).clamp(0.0, 1.0);
            sum += cover * u as f64;
            weight += cover;
        }
        (weight > 0.5).then(|| sum / weight)
    }

    /// The columns (u, px) of the two vertical edges of a column of radius `radius_m` centred at
    /// (x, y) on image row `row`, for a level camera at the origin looking along +x, worked from
    /// first principles and not from `silhouette` or `CameraIntrinsics::project`: the tangent rays
    /// from the camera centre to the circle have bearings φ ± asin(r/d) about the centre bearing
    /// φ; a ray at bearing b has x/z = −tan b (x right, bearing to the left); the lens multiplies
    /// the normalized (x/z, y/z) by 1 + k1 ρ² + k2 ρ⁴ + k3 ρ⁶ (ρ² = (x/z)² + (y/z)², OpenCV's
    /// radial model, which `model::camera` says it is); the row fixes the distorted y/z, from
    /// which the undistorted y/z is found by bisection (the factor is monotone there).
    fn edge_columns(k: &CameraIntrinsics, (x, y): (f64, f64), radius_m: f64, row: f64) -> (f64, f64) {
        let radial = |rho2: f64| 1.0 + k.k1 * rho2 + k.k2 * rho2 * rho2 + k.k3 * rho2 * rho2 * rho2;
        let (d, phi) = (x.hypot(y), y.atan2(x));
        let delta = (radius_m / d).asin();
        let distorted_y = (row - k.cy_px) / k.fy_px;
        let u = |bearing: f64| {
            let xn = -bearing.tan();
            let (mut lo, mut hi) = (0.0f64.min(2.0 * distorted_y), 0.0f64.max(2.0 * distorted_y));
            for _ in 0..100 {
                let mid = 0.5 * (lo + hi);
                if mid * radial(xn * xn + mid * mid) < distorted_y {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let yn = 0.5 * (lo + hi);
            k.cx_px + k.fx_px * xn * radial(xn * xn + yn * yn)
        };
        (u(phi + delta), u(phi - delta))
    }

    #[test]
    fn the_edge_oracle_by_hand() {
        // The column at (3, 0), r = 4 cm, on row 304 of the paper's camera (fx = fy = 554.3,
        // cx = 320, cy = 240, k1 = −0.28, k2 = 0.09, k3 = −0.01): δ = asin(0.04/3) = 0.0133337,
        // tan δ = 0.0133345; row 304 is a distorted y/z of 64/554.3 = 0.115461, undistorted
        // 0.115901 (0.115901·(1 − 0.28·0.013611 + 0.09·0.013611²) = 0.115461 with
        // ρ² = 0.0133345² + 0.115901² = 0.013611); the factor there is 0.996206, so the edges are
        // 320 ∓ 554.3·0.0133345·0.996206 = 320 ∓ 7.3633 px.
        let (left, right) = edge_columns(&intrinsics(), (3.0, 0.0), 0.04, 304.0);
        assert!((left - 312.6367).abs() < 1e-3 && (right - 327.3633).abs() < 1e-3, "{left} {right}");
    }

    #[test]
    fn a_rendered_column_lands_where_the_model_projects_it() {
        let k = intrinsics();
        let camera = CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.0), height_m: 0.8 };
        let empty = empty_frame(k, camera);
        let (mut worst_centre, mut worst_width) = (0.0f64, 0.0f64);
        for (x, y) in [(3.0, 0.0), (4.0, 1.2), (2.5, -0.9), (8.0, 2.0), (1.5, 0.6)] {
            let c = red_column(x, y);
            let img = render(&RenderScene {
                intrinsics: k,
                camera,
                cylinders: vec![c],
                noise_sigma: 0.0,
                seed: 0,
                effects: None,
            })
            .unwrap();
            // The row of the column's middle height (0.45 m, 0.35 m below the camera) on its axis:
            // y/z = 0.35/(d cos φ) undistorted, times the lens factor.
            let phi = y.atan2(x);
            let (xa, ya) = (-phi.tan(), 0.35 / (x.hypot(y) * phi.cos()));
            let rho2 = xa * xa + ya * ya;
            let v = (k.cy_px + k.fy_px * ya * (1.0 + k.k1 * rho2 + k.k2 * rho2 * rho2 + k.k3 * rho2.powi(3)))
                .round() as i32;
            let (left, right) = edge_columns(&k, (x, y), c.radius_m, v as f64);
            let expected = 0.5 * (left + right);
            let got = red_centre(&img, &empty, v).unwrap();
            // Coverage is area: the row's total is the silhouette's width (to the 1/8 px of the
            // supersampling).
            let width: f64 = (0..img.cols())
                .map(|u| {
                    let (p, bg) =
                        (img.at_2d::<core::Vec3b>(v, u).unwrap(), empty.at_2d::<core::Vec3b>(v, u).unwrap());
                    ((bg[0] as f64 - p[0] as f64) / bg[0] as f64).clamp(0.0, 1.0)
                })
                .sum();
            eprintln!(
                "({x}, {y}) row {v}: centre {got:.4} px vs {expected:.4}, width {width:.4} px vs {:.4}",
                right - left
            );
            worst_centre = worst_centre.max((got - expected).abs());
            worst_width = worst_width.max((width - (right - left)).abs());
            // And the renderer's own projection of the axis agrees with the first-principles one.
            let axis = k.project(&camera.camera_from_world(&Vector3::new(x, y, 0.45))).unwrap();
            assert!(
                (axis.x - expected).abs() < 0.5,
                "({x}, {y}): axis at {:.3} px, edges' middle {expected:.3}",
                axis.x
            );
        }
        eprintln!("worst: centre {worst_centre:.4} px, width {worst_width:.4} px");
        // Measured: centre 0.022 px at worst, width 0.135 px (the rendering is 0.03–0.11 px wider
        // than the exact silhouette: the supersampled fill takes in its boundary sub-pixels).
        assert!(worst_centre < 0.045, "rendered centre {worst_centre:.4} px off the edges' middle");
        assert!(worst_width < 0.2, "rendered width {worst_width:.4} px off the edges' span");
    }

    #[test]
    fn objects_behind_or_beside_are_not_drawn_and_noise_is_seeded() {
        let k = intrinsics();
        let camera = CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.0), height_m: 0.8 };
        let behind = render(&RenderScene {
            intrinsics: k,
            camera,
            cylinders: vec![red_column(-3.0, 0.0), red_column(0.0, 3.0)],
            noise_sigma: 0.0,
            seed: 0,
            effects: None,
        })
        .unwrap();
        let empty = empty_frame(k, camera);
        let mut diff = Mat::default();
        core::absdiff(&behind, &empty, &mut diff).unwrap();
        assert_eq!(core::norm(&diff, core::NORM_L1, &core::no_array()).unwrap(), 0.0);
        let scene = RenderScene {
            intrinsics: k,
            camera,
            cylinders: vec![red_column(3.0, 0.0)],
            noise_sigma: 3.0,
            seed: 42,
            effects: None,
        };
        let (a, b) = (render(&scene).unwrap(), render(&scene).unwrap());
        core::absdiff(&a, &b, &mut diff).unwrap();
        assert_eq!(
            core::norm(&diff, core::NORM_L1, &core::no_array()).unwrap(),
            0.0,
            "same seed, same noise"
        );
        let c = render(&RenderScene { seed: 43, ..scene }).unwrap();
        core::absdiff(&a, &c, &mut diff).unwrap();
        let mean_abs = core::norm(&diff, core::NORM_L1, &core::no_array()).unwrap() / (640.0 * 480.0 * 3.0);
        let differ = (0..3)
            .map(|c| {
                let mut ch = Mat::default();
                core::extract_channel(&diff, &mut ch, c).unwrap();
                core::count_non_zero(&ch).unwrap()
            })
            .sum::<i32>() as f64
            / (640.0 * 480.0 * 3.0);
        // Two independent N(0, 3²) noises: |Δ| has mean 2·3/√π = 3.385 and Δ rounds to 0 for
        // |Δ| < 0.5, P ≈ 0.094. Measured: 3.386 and 90.5 %.
        eprintln!("seed 42 vs 43: mean |Δ| {mean_abs:.3}, {:.1} % of values differ", differ * 100.0);
        assert!((3.2..3.6).contains(&mean_abs) && (0.87..0.94).contains(&differ), "{mean_abs} {differ}");
        assert_eq!((a.cols(), a.rows(), a.typ()), (640, 480, CV_8UC3));
    }
}
