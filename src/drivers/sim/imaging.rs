//! What a real camera does to the light the renderer draws: defocus, vignetting, motion blur over
//! the exposure, rolling-shutter skew, exposure (with auto-exposure steps), white balance, pixel
//! noise and JPEG compression — so that the detector can be tried on frames like a real camera's,
//! not only on the renderer's ideal ones.
//!
//! The optical and temporal effects act on linear light (the 8-bit frame is taken as sRGB-like,
//! γ 2.2), in the order light meets them: the lens (defocus, vignetting), the scene's motion while
//! the shutter is open (a box blur of the image motion's length), the rows read out one after the
//! other (each row shifted by the motion between its exposure and the middle row's, which is what
//! the frame's stamp refers to), then the sensor's gain (exposure, white balance), clipping at full
//! scale. Noise is added to the encoded 8-bit values, and compression comes last, as on a camera
//! that streams MJPEG.

pub use crate::config::imaging::Imaging;
use crate::model::camera::{row_time_s, CameraIntrinsics};
use nalgebra::Point2;
use opencv::core::{self, Mat, Scalar, Vector, CV_32F, CV_32FC3, CV_8UC3};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;

/// What the camera did while one frame was taken.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Exposure {
    /// The camera's turn rate about its vertical axis, rad/s (counter-clockwise positive: the scene
    /// slides to the right in the image).
    pub turn_rad_s: f64,
    /// Rolling-shutter readout time from the first row to the last, seconds (0: global shutter).
    pub readout_s: f64,
    /// Frame number (auto-exposure steps with it).
    pub index: u64,
}

const GAMMA: f64 = 2.2;

/// What does not change from frame to frame for one camera: each pixel's undistorted normalized
/// coordinates (for the rolling shutter) and its squared distance from the centre (vignetting),
/// kept per thread for the last camera seen (undistorting every pixel of every frame would cost more
/// than drawing it).
struct Grid {
    intrinsics: CameraIntrinsics,
    normalized: Vec<(f32, f32)>,
    radius2: Vec<f32>,
}

impl Grid {
    fn new(k: &CameraIntrinsics) -> Self {
        let (w, h) = (k.width_px as usize, k.height_px as usize);
        let (cx, cy) = (0.5 * (w - 1) as f64, 0.5 * (h - 1) as f64);
        let corner2 = cx * cx + cy * cy;
        let mut normalized = Vec::with_capacity(w * h);
        let mut radius2 = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let n = k
                    .undistort(&Point2::new(u as f64, v as f64))
                    .map_or((f32::NAN, f32::NAN), |n| (n.x as f32, n.y as f32));
                normalized.push(n);
                radius2.push((((u as f64 - cx).powi(2) + (v as f64 - cy).powi(2)) / corner2) as f32);
            }
        }
        Self { intrinsics: *k, normalized, radius2 }
    }
}

thread_local! {
    static GRID: std::cell::RefCell<Option<std::rc::Rc<Grid>>> = const { std::cell::RefCell::new(None) };
}

fn grid(k: &CameraIntrinsics) -> std::rc::Rc<Grid> {
    GRID.with(|g| {
        let mut g = g.borrow_mut();
        match g.as_ref() {
            Some(grid) if grid.intrinsics == *k => grid.clone(),
            _ => {
                let grid = std::rc::Rc::new(Grid::new(k));
                *g = Some(grid.clone());
                grid
            }
        }
    })
}

/// 8-bit encoded value → linear light.
fn to_linear(img: &Mat) -> opencv::Result<Mat> {
    let table: Vec<f32> = (0..256).map(|i| (i as f64 / 255.0).powf(GAMMA) as f32).collect();
    let mut lin = Mat::new_rows_cols_with_default(img.rows(), img.cols(), CV_32FC3, Scalar::all(0.0))?;
    // (`data_bytes` needs the pixels in one block: a region of a larger frame is copied first.)
    let owned;
    let img = if img.is_continuous() {
        img
    } else {
        owned = img.try_clone()?;
        &owned
    };
    for (o, c) in lin.data_typed_mut::<core::Vec3f>()?.iter_mut().zip(img.data_bytes()?.chunks_exact(3)) {
        *o = core::Vec3f::from([table[c[0] as usize], table[c[1] as usize], table[c[2] as usize]]);
    }
    Ok(lin)
}

/// Linear light → 8-bit encoded, clipped at full scale (a table of 4096 steps: finer than the
/// 8-bit output needs everywhere but in the darkest few levels).
fn to_encoded(lin: &Mat) -> opencv::Result<Mat> {
    const STEPS: usize = 4096;
    let table: Vec<u8> =
        (0..=STEPS).map(|i| (255.0 * (i as f64 / STEPS as f64).powf(1.0 / GAMMA)).round() as u8).collect();
    let mut out = Mat::new_rows_cols_with_default(lin.rows(), lin.cols(), CV_8UC3, Scalar::all(0.0))?;
    let src = lin.data_typed::<core::Vec3f>()?;
    for (o, p) in out.data_bytes_mut()?.chunks_exact_mut(3).zip(src) {
        for k in 0..3 {
            let x = (p[k].clamp(0.0, 1.0) * STEPS as f32).round() as usize;
            o[k] = table[x.min(STEPS)];
        }
    }
    Ok(out)
}

/// A normalized disc of radius `r` pixels (anti-aliased by 4× supersampling).
fn disc_kernel(r: f64) -> opencv::Result<Mat> {
    let half = r.ceil() as i32;
    let n = 2 * half + 1;
    let mut k = Mat::new_rows_cols_with_default(n, n, CV_32F, Scalar::all(0.0))?;
    for y in 0..n {
        for x in 0..n {
            let mut inside = 0;
            for sy in 0..4 {
                for sx in 0..4 {
                    let dx = (x - half) as f64 + (sx as f64 + 0.5) / 4.0 - 0.5;
                    let dy = (y - half) as f64 + (sy as f64 + 0.5) / 4.0 - 0.5;
                    inside += i32::from(dx * dx + dy * dy <= r * r);
                }
            }
            *k.at_2d_mut::<f32>(y, x)? = inside as f32;
        }
    }
    let sum = core::sum_elems(&k)?[0];
    let mut out = Mat::default();
    k.convert_to(&mut out, CV_32F, 1.0 / sum.max(1.0), 0.0)?;
    Ok(out)
}

/// A horizontal box of length `len` pixels centred on the pixel (fractional ends weighted).
fn box_kernel(len: f64) -> opencv::Result<Mat> {
    let half = (0.5 * len).ceil() as i32;
    let n = 2 * half + 1;
    let mut k = Mat::new_rows_cols_with_default(1, n, CV_32F, Scalar::all(0.0))?;
    for x in 0..n {
        let (a, b) = ((x - half) as f64 - 0.5, (x - half) as f64 + 0.5);
        let overlap = (b.min(0.5 * len) - a.max(-0.5 * len)).max(0.0);
        *k.at_2d_mut::<f32>(0, x)? = (overlap / len) as f32;
    }
    Ok(k)
}

fn filter(img: &Mat, kernel: &Mat) -> opencv::Result<Mat> {
    let mut out = Mat::default();
    imgproc::filter_2d(img, &mut out, -1, kernel, core::Point::new(-1, -1), 0.0, core::BORDER_REPLICATE)?;
    Ok(out)
}

/// The optics, motion and sensor-gain part of the camera (everything before noise), on an 8-bit
/// BGR frame drawn for the middle row's time by a camera with intrinsics `k`.
pub fn expose(
    img: &Mat,
    imaging: &Imaging,
    exposure: &Exposure,
    k: &CameraIntrinsics,
) -> opencv::Result<Mat> {
    let (w, h) = (img.cols(), img.rows());
    if (w, h) != (k.width_px as i32, k.height_px as i32) {
        return Err(opencv::Error::new(core::StsBadSize, format!("frame {w}×{h} is not the camera's")));
    }
    let grid = grid(k);
    let mut lin = to_linear(img)?;
    if imaging.defocus_px > 0.05 {
        lin = filter(&lin, &disc_kernel(imaging.defocus_px)?)?;
    }
    if imaging.vignetting > 0.0 {
        let v = imaging.vignetting as f32;
        for (p, r2) in lin.data_typed_mut::<core::Vec3f>()?.iter_mut().zip(&grid.radius2) {
            let gain = 1.0 - v * r2;
            *p = core::Vec3f::from([p[0] * gain, p[1] * gain, p[2] * gain]);
        }
    }
    // Motion blur: the image slides by the turn over the exposure (at the image centre's scale).
    let blur_px = (exposure.turn_rad_s * imaging.exposure_ms * 1e-3 * k.fx_px).abs();
    if blur_px > 0.05 {
        lin = filter(&lin, &box_kernel(blur_px)?)?;
    }
    if (exposure.turn_rad_s * exposure.readout_s * k.fx_px).abs() > 0.01 {
        // Row v was exposed τ(v) after the middle row, when the camera had turned on by δ = ω·τ: a
        // ray at bearing b then was at bearing b + δ in the middle row's view, which the frame was
        // drawn for. So output pixel (u, v) shows the drawn pixel of its ray turned by δ about the
        // vertical axis (exact for a camera turning about its optical centre).
        let mut map = Mat::new_rows_cols_with_default(h, w, core::CV_32FC2, Scalar::all(-1.0))?;
        {
            let out = map.data_typed_mut::<core::Vec2f>()?;
            for v in 0..h as usize {
                let delta = exposure.turn_rad_s * row_time_s(v as f64, h as f64, exposure.readout_s);
                let (sin, cos) = (delta.sin() as f32, delta.cos() as f32);
                for u in 0..w as usize {
                    let i = v * w as usize + u;
                    let (x, y) = grid.normalized[i];
                    let z = x * sin + cos;
                    if !(x.is_finite() && z > 1e-3) {
                        continue;
                    }
                    let (xn, yn) = ((x * cos - sin) / z, y / z);
                    let f = k.radial_factor((xn * xn + yn * yn) as f64) as f32;
                    out[i] = core::Vec2f::from([
                        k.fx_px as f32 * xn * f + k.cx_px as f32,
                        k.fy_px as f32 * yn * f + k.cy_px as f32,
                    ]);
                }
            }
        }
        let mut out = Mat::default();
        imgproc::remap(
            &lin,
            &mut out,
            &map,
            &core::no_array(),
            imgproc::INTER_LINEAR,
            core::BORDER_REPLICATE,
            Scalar::all(0.0),
        )?;
        lin = out;
    }
    let gain = 2f64.powf(imaging.stops_at(exposure.index));
    let [r, g, b] = imaging.white_balance;
    let mut out = Mat::default();
    core::multiply(&lin, &Scalar::new(gain * b, gain * g, gain * r, 0.0), &mut out, 1.0, -1)?;
    to_encoded(&out)
}

/// A frame as the camera delivers it: JPEG-compressed at `quality` and decoded again.
pub fn compress(img: &Mat, quality: u8) -> opencv::Result<Mat> {
    let mut buf = Vector::<u8>::new();
    let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, i32::from(quality.clamp(1, 100))]);
    imgcodecs::imencode(".jpg", img, &mut buf, &params)?;
    imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pinhole without distortion, 64×48.
    fn k() -> CameraIntrinsics {
        CameraIntrinsics {
            fx_px: 100.0,
            fy_px: 100.0,
            cx_px: 31.5,
            cy_px: 23.5,
            k1: 0.0,
            k2: 0.0,
            k3: 0.0,
            width_px: 64,
            height_px: 48,
        }
    }

    fn flat(bgr: [f64; 3]) -> Mat {
        Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::new(bgr[0], bgr[1], bgr[2], 0.0)).unwrap()
    }

    /// A black frame with a white bar `width` pixels wide from column `u`, top to bottom.
    fn white_bar(u: i32, width: i32) -> Mat {
        let mut img = flat([0.0; 3]);
        imgproc::rectangle(
            &mut img,
            core::Rect::new(u, 0, width, 48),
            Scalar::all(255.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        img
    }

    fn at(img: &Mat, v: i32, u: i32) -> [u8; 3] {
        let p = img.at_2d::<core::Vec3b>(v, u).unwrap();
        [p[0], p[1], p[2]]
    }

    #[test]
    fn nothing_configured_leaves_the_frame_as_it_was() {
        let img = flat([10.0, 128.0, 250.0]);
        let out = expose(&img, &Imaging::default(), &Exposure::default(), &k()).unwrap();
        assert_eq!(at(&out, 5, 5), [10, 128, 250]);
    }

    #[test]
    fn one_stop_doubles_linear_light_and_clips() {
        // 128 encoded is 0.2158 linear; doubled 0.4317, encoded 0.683·255 = 174.
        let img = flat([128.0, 128.0, 250.0]);
        let i = Imaging { exposure_stops: 1.0, ..Imaging::default() };
        let out = expose(&img, &i, &Exposure::default(), &k()).unwrap();
        let p = at(&out, 5, 5);
        assert!((p[0] as i32 - 174).abs() <= 1, "{p:?}");
        assert_eq!(p[2], 255, "clipped at full scale");
    }

    #[test]
    fn motion_blur_keeps_an_edge_pairs_centre_and_spreads_it() {
        // A 5-pixel white bar blurred over 4 px: its intensity-weighted centre does not move.
        let img = white_bar(30, 5);
        let i = Imaging { exposure_ms: 10.0, ..Imaging::default() };
        // 4 rad/s at 100 px/rad over 10 ms: 4 px.
        let out = expose(&img, &i, &Exposure { turn_rad_s: 4.0, ..Exposure::default() }, &k()).unwrap();
        let lin: Vec<f64> = (0..64).map(|u| (at(&out, 20, u)[0] as f64 / 255.0).powf(GAMMA)).collect();
        let mass: f64 = lin.iter().sum();
        let centre = lin.iter().enumerate().map(|(u, l)| u as f64 * l).sum::<f64>() / mass;
        assert!((centre - 32.0).abs() < 0.02, "centre {centre}");
        assert!((mass - 5.0).abs() < 0.1, "mass {mass}");
        assert!(lin[28] > 0.05 && lin[36] > 0.05, "spread beyond the bar: {:?}", &lin[26..39]);
    }

    #[test]
    fn rolling_shutter_shifts_rows_by_their_readout_time() {
        let img = white_bar(30, 4);
        // 8 px of skew over the frame (8 rad/s · 10 ms · 100 px/rad): the bottom row about 4 px
        // right of the middle, the top 4 px left.
        let e = Exposure { turn_rad_s: 8.0, readout_s: 0.01, index: 0 };
        let out = expose(&img, &Imaging::default(), &e, &k()).unwrap();
        let centre = |v: i32| {
            let row: Vec<f64> = (0..64).map(|u| at(&out, v, u)[0] as f64).collect();
            row.iter().enumerate().map(|(u, x)| u as f64 * x).sum::<f64>() / row.iter().sum::<f64>()
        };
        assert!(centre(47) - centre(0) > 7.0, "{} {}", centre(0), centre(47));
        assert!((centre(24) - 31.5).abs() < 0.3, "the middle row stays: {}", centre(24));
    }

    #[test]
    fn vignetting_darkens_the_corners_not_the_centre() {
        let img = flat([200.0; 3]);
        let i = Imaging { vignetting: 0.5, ..Imaging::default() };
        let out = expose(&img, &i, &Exposure::default(), &k()).unwrap();
        assert!(at(&out, 24, 32)[0] >= 199);
        assert!(at(&out, 0, 0)[0] < 160, "{:?}", at(&out, 0, 0));
    }

    #[test]
    fn white_balance_scales_each_channel() {
        let img = flat([100.0, 100.0, 100.0]);
        let i = Imaging { white_balance: [1.2, 1.0, 0.8], ..Imaging::default() };
        let p = at(&expose(&img, &i, &Exposure::default(), &k()).unwrap(), 3, 3);
        assert!(p[2] > 100 && p[0] < 100 && (p[1] as i32 - 100).abs() <= 1, "{p:?}");
    }

    #[test]
    fn compression_round_trips_a_frame_of_the_same_size() {
        let img = flat([30.0, 90.0, 200.0]);
        let out = compress(&img, 60).unwrap();
        assert_eq!((out.cols(), out.rows(), out.typ()), (64, 48, CV_8UC3));
    }
}
