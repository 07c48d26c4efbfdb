//! The vision sensor model of §III.A.3 (eqs. 2–4) and the bearing of §III.C.2a: a pinhole camera
//! with radial distortion k1, k2, k3 on a pan unit (PTZ).
//!
//! Camera frame as in OpenCV: x right, y down, z along the optical axis. We apply the radial factor
//! to normalized coordinates `(x/z, y/z)` about the principal point — the convention of Zhang's
//! calibration (the paper's ref. 13) that OpenCV implements, and what eq. (3) means once the principal point is
//! taken as the origin. Eq. (4) is then the inverse of that factor.

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::pose::Pose2;

/// Interior parameters from calibration (eqs. 2–3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub k3: f64,
    pub width_px: u32,
    pub height_px: u32,
}

/// Why a pixel could not be turned back into a ray.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("pixel coordinate is not finite")]
    NotFinite,
    #[error("pixel lies beyond the radius where the distortion model can be inverted")]
    NotInvertible,
}

impl CameraIntrinsics {
    /// `1 + k1 r² + k2 r⁴ + k3 r⁶`, the radial factor of eq. (3).
    pub fn radial_factor(&self, r2: f64) -> f64 {
        1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
    }

    /// Eq. (3): the pixel of a point in the camera frame, `None` if it is behind the camera.
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Point2<f64>> {
        if !(p_cam.z > 1e-9) {
            return None;
        }
        let (xn, yn) = (p_cam.x / p_cam.z, p_cam.y / p_cam.z);
        let f = self.radial_factor(xn * xn + yn * yn);
        Some(Point2::new(self.fx_px * xn * f + self.cx_px, self.fy_px * yn * f + self.cy_px))
    }

    /// Eq. (4): the undistorted normalized coordinates `(x/z, y/z)` of a pixel. Inverts the radial
    /// factor by Newton's method on the radius (the factor is monotone inside the usable image).
    pub fn undistort(&self, pixel: &Point2<f64>) -> Result<Point2<f64>, CameraError> {
        if !(pixel.x.is_finite() && pixel.y.is_finite()) {
            return Err(CameraError::NotFinite);
        }
        let xd = (pixel.x - self.cx_px) / self.fx_px;
        let yd = (pixel.y - self.cy_px) / self.fy_px;
        let rd = xd.hypot(yd);
        if rd < 1e-15 {
            return Ok(Point2::new(xd, yd));
        }
        let mut r = rd;
        for _ in 0..50 {
            let r2 = r * r;
            let g = r * self.radial_factor(r2) - rd;
            let dg = 1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + r2 * 7.0 * self.k3));
            if dg <= 0.0 {
                return Err(CameraError::NotInvertible);
            }
            let step = g / dg;
            r -= step;
            if step.abs() < 1e-15 * rd.max(1.0) {
                let s = r / rd;
                return Ok(Point2::new(xd * s, yd * s));
            }
        }
        Err(CameraError::NotInvertible)
    }

    /// Horizontal half field of view α for the image width (undistorted pinhole).
    pub fn half_fov_rad(&self) -> f64 {
        (0.5 * self.width_px as f64 / self.fx_px).atan()
    }

    /// Exact bearing (counter-clockwise positive, 0 on the optical axis) of the pixel at column
    /// `u`, row `v`: `−atan(x/z)` of the undistorted ray, for a level camera.
    pub fn bearing_of_pixel(&self, pixel: &Point2<f64>) -> Result<f64, CameraError> {
        Ok(-self.undistort(pixel)?.x.atan())
    }
}

/// When row `v` of an `h`-row frame was exposed, from the middle row's time (what a frame's stamp
/// refers to), for a rolling-shutter readout of `readout_s` from the first row to the last.
pub fn row_time_s(v: f64, h: f64, readout_s: f64) -> f64 {
    readout_s * ((v + 0.5) / h - 0.5)
}

/// The paper's bearing of §III.C.2a: `θ_t = atan(|w/2 − u|/(w/2) · tan α)`, signed here
/// (positive, to the left, when `u < w/2`). It equals the exact pinhole bearing when the principal
/// point is the image centre and there is no distortion.
pub fn paper_bearing_rad(u_px: f64, width_px: f64, half_fov_rad: f64) -> f64 {
    let half = 0.5 * width_px;
    let magnitude = ((half - u_px).abs() / half * half_fov_rad.tan()).atan();
    if u_px < half {
        magnitude
    } else {
        -magnitude
    }
}

/// The range of a vertical column of radius `radius_m` whose silhouette spans `angular_width_rad`
/// (the angle between its two tangent rays): `D = ρ / sin(α/2)`, exact wherever the column is in
/// the view. Rough (a pixel of width is several per cent at a few metres), but independent of the
/// laser: it tells which laser return belongs to the column.
pub fn range_from_angular_width(radius_m: f64, angular_width_rad: f64) -> Option<f64> {
    (angular_width_rad > 0.0 && angular_width_rad < std::f64::consts::PI && radius_m > 0.0)
        .then(|| radius_m / (0.5 * angular_width_rad).sin())
}

/// A pan unit carrying the camera (the PTZ of §III.C.2b: η_k is the angle between the camera axis C
/// and the robot's course N).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PanUnit {
    pub min_pan_rad: f64,
    pub max_pan_rad: f64,
}

impl PanUnit {
    /// Clamps a commanded pan to the unit's limits.
    pub fn clamp(&self, pan_rad: f64) -> f64 {
        pan_rad.clamp(self.min_pan_rad, self.max_pan_rad)
    }
}

/// Bearing in the robot frame of something seen at `camera_bearing_rad` with the pan at `eta_rad`.
pub fn robot_bearing(eta_rad: f64, camera_bearing_rad: f64) -> f64 {
    wrap_angle(eta_rad + camera_bearing_rad)
}

/// Where a camera is: its optical centre and axis in the world (planar pose, axis level) and height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    pub world_from_camera: Pose2,
    pub height_m: f64,
}

impl CameraPose {
    /// The camera-frame coordinates (x right, y down, z forward) of a world point `(x, y, z_up)`.
    pub fn camera_from_world(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        let local = self.world_from_camera.inverse().transform_point(&Point2::new(p_world.x, p_world.y));
        // local x is forward, local y is left.
        Vector3::new(-local.y, self.height_m - p_world.z, local.x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_exposed_around_the_middle_rows_time() {
        // 480 rows read out in 30 ms: row 0 at −14.97 ms, the last at +14.97 ms, the middle pair ±0.03.
        assert!((row_time_s(0.0, 480.0, 0.03) + 0.0149688).abs() < 1e-6);
        assert!((row_time_s(479.0, 480.0, 0.03) - 0.0149688).abs() < 1e-6);
        assert_eq!(row_time_s(100.0, 480.0, 0.0), 0.0);
    }
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    fn vga() -> CameraIntrinsics {
        CameraIntrinsics {
            fx_px: 600.0,
            fy_px: 600.0,
            cx_px: 320.0,
            cy_px: 240.0,
            k1: -0.25,
            k2: 0.08,
            k3: -0.01,
            width_px: 640,
            height_px: 480,
        }
    }

    #[test]
    fn pinhole_by_hand() {
        let cam = CameraIntrinsics { k1: 0.0, k2: 0.0, k3: 0.0, ..vga() };
        // 1 m right, 0.5 m down, 4 m ahead -> u = 600/4 + 320, v = 300/4 + 240.
        let px = cam.project(&Vector3::new(1.0, 0.5, 4.0)).unwrap();
        assert_abs_diff_eq!(px, Point2::new(470.0, 315.0), epsilon = 1e-12);
        assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        // With k1 only: r² = 0.0625 + 0.015625 = 0.078125, factor 1 + k1 r².
        let k1 = CameraIntrinsics { k1: -0.2, ..cam };
        let f = 1.0 - 0.2 * 0.078125;
        assert_abs_diff_eq!(
            k1.project(&Vector3::new(1.0, 0.5, 4.0)).unwrap(),
            Point2::new(150.0 * f + 320.0, 75.0 * f + 240.0),
            epsilon = 1e-12
        );
    }

    #[test]
    fn paper_bearing_equals_pinhole_without_distortion() {
        let cam = CameraIntrinsics { k1: 0.0, k2: 0.0, k3: 0.0, ..vga() };
        for u in [0.0, 100.0, 319.0, 320.0, 321.5, 500.0, 640.0] {
            let exact = cam.bearing_of_pixel(&Point2::new(u, 240.0)).unwrap();
            let paper = paper_bearing_rad(u, 640.0, cam.half_fov_rad());
            assert_abs_diff_eq!(exact, paper, epsilon = 1e-12);
        }
        // left of centre is a positive (counter-clockwise) bearing
        // atan(220/320 · tan 0.5) = 0.35928… rad
        assert_abs_diff_eq!(paper_bearing_rad(100.0, 640.0, 0.5), 0.359_281_7, epsilon = 1e-7);
        assert_abs_diff_eq!(paper_bearing_rad(540.0, 640.0, 0.5), -0.359_281_7, epsilon = 1e-7);
    }

    #[test]
    fn camera_frame_axes() {
        let pose = CameraPose {
            world_from_camera: Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2),
            height_m: 0.5,
        };
        // 2 m ahead (along +y world), 1 m to the left (−x world), on the floor.
        let p = pose.camera_from_world(&Vector3::new(0.0, 3.0, 0.0));
        assert_abs_diff_eq!(p, Vector3::new(-1.0, 0.5, 2.0), epsilon = 1e-12);
        assert_eq!(PanUnit { min_pan_rad: -1.0, max_pan_rad: 1.0 }.clamp(2.0), 1.0);
        assert_abs_diff_eq!(robot_bearing(0.5, 0.25), 0.75);
    }

    #[test]
    fn range_from_width_by_hand() {
        // A 0.1 m-radius column 4 m away: its tangent rays are ±asin(0.1/4) apart.
        let alpha = 2.0 * (0.1f64 / 4.0).asin();
        assert_abs_diff_eq!(range_from_angular_width(0.1, alpha).unwrap(), 4.0, epsilon = 1e-12);
        // Small angles: ≈ 2ρ/α.
        assert_abs_diff_eq!(range_from_angular_width(0.04, 0.008).unwrap(), 10.0, epsilon = 1e-4);
        assert_eq!(range_from_angular_width(0.1, 0.0), None);
        assert_eq!(range_from_angular_width(0.1, f64::NAN), None);
        assert_eq!(range_from_angular_width(0.1, 4.0), None);
    }

    #[test]
    fn bad_pixels_are_errors() {
        assert_eq!(vga().undistort(&Point2::new(f64::NAN, 0.0)), Err(CameraError::NotFinite));
        // Far outside the image the k1 < 0 model folds over: no inverse.
        assert_eq!(vga().undistort(&Point2::new(1e5, 0.0)), Err(CameraError::NotInvertible));
    }

    proptest! {
        #[test]
        fn undistort_inverts_project(x in -0.5..0.5f64, y in -0.4..0.4f64, z in 0.5..20.0f64) {
            let cam = vga();
            let p = Vector3::new(x * z, y * z, z);
            let px = cam.project(&p).unwrap();
            let n = cam.undistort(&px).unwrap();
            prop_assert!((n.x - x).abs() < 1e-10 && (n.y - y).abs() < 1e-10, "{n} vs {x},{y}");
        }

        #[test]
        fn bearing_of_a_projected_point_is_its_true_bearing(b in -0.45..0.45f64, d in 1.0..10.0f64, h in -0.3..0.3f64) {
            let cam = vga();
            // A point at bearing b (left positive) and distance d, height offset h.
            let p = Vector3::new(-d * b.sin(), h, d * b.cos());
            let px = cam.project(&p).unwrap();
            prop_assert!((cam.bearing_of_pixel(&px).unwrap() - b).abs() < 1e-10);
        }
    }
}
