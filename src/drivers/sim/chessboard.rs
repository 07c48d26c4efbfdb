//! Renders a planar chessboard as the camera would see it — pinhole plus radial distortion, each
//! pixel the area average of its 3×3 sub-pixels, sensor noise — for calibration tests: images whose
//! intrinsics and distortion are known exactly.
//!
//! Every sub-pixel's ray is found once per camera (OpenCV's iterative undistortion of the pixel
//! grid); an image is then one ray–plane intersection per sub-pixel.

use nalgebra::{Matrix3, Rotation3, Vector3};
use opencv::core::{self, Mat, Point2f, Scalar, TermCriteria, Vector, CV_8UC1};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};

use crate::model::camera::CameraIntrinsics;

/// A chessboard: `inner_cols`×`inner_rows` inner corners (OpenCV's pattern size), square side in
/// metres, one white square of margin all round. Board frame: origin at the first inner corner, x
/// along a row of corners, y along a column, z out of the board's back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chessboard {
    pub inner_cols: u32,
    pub inner_rows: u32,
    pub square_m: f64,
}

impl Chessboard {
    /// Grey level at board point (x, y): black, white, or `None` off the board.
    fn shade(&self, x: f64, y: f64) -> Option<u8> {
        let s = self.square_m;
        let (cols, rows) = (self.inner_cols as f64, self.inner_rows as f64);
        if x < -2.0 * s || y < -2.0 * s || x > (cols + 1.0) * s || y > (rows + 1.0) * s {
            return None;
        }
        if x < -s || y < -s || x > cols * s || y > rows * s {
            return Some(235); // the white margin
        }
        let (i, j) = ((x / s).floor() as i64, (y / s).floor() as i64);
        Some(if (i + j).rem_euclid(2) == 0 { 20 } else { 235 })
    }
}

/// Where the board is: camera point = `rotation` · board point + `translation` (OpenCV's camera
/// frame: x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardPose {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

const SUPERSAMPLE: i32 = 3;
const BACKGROUND: u8 = 128;

/// The rays of one camera's sub-pixels, ready to render boards.
pub struct ChessboardRenderer {
    intrinsics: CameraIntrinsics,
    /// Normalized, undistorted (x, y) of every sub-pixel, row-major.
    rays: Vec<[f64; 2]>,
}

impl ChessboardRenderer {
    pub fn new(intrinsics: CameraIntrinsics) -> opencv::Result<Self> {
        let (w, h) = (intrinsics.width_px as i32 * SUPERSAMPLE, intrinsics.height_px as i32 * SUPERSAMPLE);
        let s = SUPERSAMPLE as f32;
        // Sub-pixel j of the fine grid ↔ pixel coordinate (j + ½)/S − ½ (pixel centres at integers).
        let mut grid = Vector::<Point2f>::with_capacity((w * h) as usize);
        for v in 0..h {
            for u in 0..w {
                grid.push(Point2f::new((u as f32 + 0.5) / s - 0.5, (v as f32 + 0.5) / s - 0.5));
            }
        }
        let k = &intrinsics;
        let camera =
            Mat::from_slice_2d(&[[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]])?;
        let coefficients = [k.k1, k.k2, 0.0, 0.0, k.k3];
        let dist = Mat::from_slice(&coefficients)?;
        let mut undistorted = Vector::<Point2f>::new();
        let criteria = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 100, 1e-10)?;
        calib3d::undistort_points_iter(
            &grid,
            &mut undistorted,
            &camera,
            &dist,
            &core::no_array(),
            &core::no_array(),
            criteria,
        )?;
        let rays = undistorted.iter().map(|p| [p.x as f64, p.y as f64]).collect();
        Ok(Self { intrinsics, rays })
    }

    /// One 8-bit BGR image of the board at `pose`, with Gaussian noise of `noise_sigma` grey levels.
    pub fn render(
        &self,
        board: &Chessboard,
        pose: &BoardPose,
        noise_sigma: f64,
        seed: u64,
    ) -> opencv::Result<Mat> {
        let (w, h) = (self.intrinsics.width_px as i32, self.intrinsics.height_px as i32);
        let (fw, fh) = (w * SUPERSAMPLE, h * SUPERSAMPLE);
        let rt: Matrix3<f64> = pose.rotation.matrix().transpose();
        let t_board = rt * pose.translation; // camera origin is at −Rᵀt in the board frame
        let mut fine = Mat::new_rows_cols_with_default(fh, fw, CV_8UC1, Scalar::all(BACKGROUND as f64))?;
        let data = fine.data_bytes_mut()?;
        for (px, ray) in data.iter_mut().zip(&self.rays) {
            let d = rt * Vector3::new(ray[0], ray[1], 1.0);
            if d.z.abs() < 1e-12 {
                continue;
            }
            // Board point = λ·d − Rᵀt with z = 0.
            let lambda = t_board.z / d.z;
            if lambda <= 0.0 {
                continue;
            }
            let p = d * lambda - t_board;
            if let Some(g) = board.shade(p.x, p.y) {
                *px = g;
            }
        }
        let mut grey = Mat::default();
        imgproc::resize(&fine, &mut grey, core::Size::new(w, h), 0.0, 0.0, imgproc::INTER_AREA)?;
        let mut image = Mat::default();
        imgproc::cvt_color(&grey, &mut image, imgproc::COLOR_GRAY2BGR, 0)?;
        if noise_sigma > 0.0 {
            let mut noise = Mat::new_rows_cols_with_default(h, w, core::CV_16SC3, Scalar::all(0.0))?;
            core::RNG::new(seed)?.fill(
                &mut noise,
                core::RNG_NORMAL,
                &Scalar::all(0.0),
                &Scalar::all(noise_sigma),
                false,
            )?;
            let mut noisy = Mat::default();
            core::add(&image, &noise, &mut noisy, &core::no_array(), core::CV_8UC3)?;
            image = noisy;
        }
        Ok(image)
    }
}

/// Twelve views of a board, tilted and placed so that together they cover the frame (what a careful
/// calibration session looks like).
pub fn calibration_poses(board: &Chessboard) -> Vec<BoardPose> {
    let (cx, cy) = (
        0.5 * (board.inner_cols as f64 - 1.0) * board.square_m,
        0.5 * (board.inner_rows as f64 - 1.0) * board.square_m,
    );
    let views: [(f64, f64, f64, f64, f64, f64); 12] = [
        // (roll, pitch, yaw in degrees; x, y, z of the board centre in metres)
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.55),
        (0.0, 25.0, 0.0, -0.12, -0.08, 0.5),
        (0.0, -25.0, 5.0, 0.12, 0.08, 0.5),
        (20.0, 0.0, -5.0, 0.12, -0.08, 0.5),
        (-20.0, 0.0, 10.0, -0.12, 0.08, 0.5),
        (15.0, 15.0, 0.0, -0.15, -0.1, 0.55),
        (-15.0, 15.0, -10.0, 0.15, -0.1, 0.55),
        (15.0, -15.0, 20.0, -0.15, 0.1, 0.55),
        (-15.0, -15.0, 0.0, 0.15, 0.1, 0.55),
        (10.0, -30.0, 0.0, 0.0, 0.0, 0.65),
        (-30.0, 10.0, 30.0, 0.0, 0.0, 0.7),
        (5.0, 5.0, -25.0, 0.05, -0.03, 0.45),
    ];
    views
        .iter()
        .map(|&(roll, pitch, yaw, x, y, z)| {
            let rotation =
                Rotation3::from_euler_angles(roll.to_radians(), pitch.to_radians(), yaw.to_radians());
            // Put the board's centre (not its first corner) at (x, y, z).
            let translation = Vector3::new(x, y, z) - rotation * Vector3::new(cx, cy, 0.0);
            BoardPose { rotation, translation }
        })
        .collect()
}
