//! Camera calibration from chessboard images (Zhang's method, as the paper cites, through OpenCV's
//! `calibrateCamera`): focal lengths, principal point and the radial distortion k1, k2, k3 of the
//! model in `model::camera` (tangential distortion is held at zero, as that model has none).

use std::path::{Path, PathBuf};

use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgcodecs, imgproc};

use crate::model::camera::CameraIntrinsics;

/// The board: inner corners per row and per column (OpenCV's pattern size) and the square's side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardSpec {
    pub cols: u32,
    pub rows: u32,
    pub square_m: f64,
}

impl std::str::FromStr for BoardSpec {
    type Err = String;
    /// `COLSxROWS` (inner corners), e.g. `9x6`; the square size is set separately.
    fn from_str(s: &str) -> Result<Self, String> {
        let err = || format!("--board takes the inner corners as COLSxROWS, e.g. 9x6, not {s:?}");
        let (c, r) = s.split_once(['x', 'X']).ok_or_else(err)?;
        let (cols, rows): (u32, u32) =
            (c.trim().parse().map_err(|_| err())?, r.trim().parse().map_err(|_| err())?);
        if cols < 3 || rows < 3 || cols > 64 || rows > 64 {
            return Err(format!("--board {s}: each side needs 3 to 64 inner corners"));
        }
        Ok(BoardSpec { cols, rows, square_m: 0.0 })
    }
}

/// The result of a calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub intrinsics: CameraIntrinsics,
    /// Root-mean-square reprojection error over every corner of every image used (pixels).
    pub rms_px: f64,
    /// Images whose board was found and used.
    pub used: Vec<String>,
    /// Images left out, and why.
    pub skipped: Vec<(String, String)>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{0}: no images (.png, .jpg, .jpeg, .bmp, .tif, .tiff) in it")]
    NoImages(String),
    #[error("{0}: {1}")]
    Io(String, String),
    #[error("the board ({cols}x{rows} inner corners) was found in {found} image(s); calibration needs at least {needed}. Not found in: {}", missing.join(", "))]
    TooFewBoards { cols: u32, rows: u32, found: usize, needed: usize, missing: Vec<String> },
    #[error("images differ in size: {first} is {first_w}x{first_h}, {other} is {other_w}x{other_h}")]
    MixedSizes { first: String, first_w: i32, first_h: i32, other: String, other_w: i32, other_h: i32 },
    #[error("the square size must be a positive length, got {0} mm")]
    BadSquare(f64),
    #[error("OpenCV: {0}")]
    OpenCv(String),
}

impl From<opencv::Error> for CalibrationError {
    fn from(e: opencv::Error) -> Self {
        CalibrationError::OpenCv(e.to_string())
    }
}

/// Fewest boards for a calibration of 4 intrinsics and 3 distortion terms worth the name.
pub const MIN_BOARDS: usize = 3;

/// The board's inner corners in an image, refined to sub-pixel precision; `None` if not found.
pub fn find_corners(image: &Mat, board: &BoardSpec) -> Result<Option<Vector<Point2f>>, CalibrationError> {
    let mut grey = Mat::default();
    if image.channels() == 1 {
        grey = image.clone();
    } else {
        imgproc::cvt_color(image, &mut grey, imgproc::COLOR_BGR2GRAY, 0)?;
    }
    let size = Size::new(board.cols as i32, board.rows as i32);
    let mut corners = Vector::<Point2f>::new();
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE;
    if !calib3d::find_chessboard_corners(&grey, size, &mut corners, flags)? {
        return Ok(None);
    }
    let criteria = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 100, 1e-4)?;
    imgproc::corner_sub_pix(&grey, &mut corners, Size::new(7, 7), Size::new(-1, -1), criteria)?;
    Ok(Some(corners))
}

/// Calibrates from named images (name, image); images without the board are skipped and named.
pub fn calibrate(images: &[(String, Mat)], board: &BoardSpec) -> Result<Calibration, CalibrationError> {
    if !(board.square_m > 0.0 && board.square_m.is_finite()) {
        return Err(CalibrationError::BadSquare(board.square_m * 1e3));
    }
    let mut object_points = Vector::<Vector<Point3f>>::new();
    let mut image_points = Vector::<Vector<Point2f>>::new();
    let (mut used, mut skipped) = (Vec::new(), Vec::new());
    let mut size: Option<(String, i32, i32)> = None;
    let corners_3d: Vector<Point3f> = (0..board.rows)
        .flat_map(|r| (0..board.cols).map(move |c| (c, r)))
        .map(|(c, r)| {
            Point3f::new((c as f64 * board.square_m) as f32, (r as f64 * board.square_m) as f32, 0.0)
        })
        .collect();
    for (name, image) in images {
        if image.empty() {
            skipped.push((name.clone(), "empty or unreadable image".into()));
            continue;
        }
        match &size {
            None => size = Some((name.clone(), image.cols(), image.rows())),
            Some((first, w, h)) if (*w, *h) != (image.cols(), image.rows()) => {
                return Err(CalibrationError::MixedSizes {
                    first: first.clone(),
                    first_w: *w,
                    first_h: *h,
                    other: name.clone(),
                    other_w: image.cols(),
                    other_h: image.rows(),
                });
            }
            Some(_) => {}
        }
        match find_corners(image, board)? {
            Some(c) => {
                image_points.push(c);
                object_points.push(corners_3d.clone());
                used.push(name.clone());
            }
            None => skipped.push((name.clone(), "board not found".into())),
        }
    }
    if used.len() < MIN_BOARDS {
        return Err(CalibrationError::TooFewBoards {
            cols: board.cols,
            rows: board.rows,
            found: used.len(),
            needed: MIN_BOARDS,
            missing: skipped.iter().map(|(n, _)| n.clone()).collect(),
        });
    }
    let Some((_, w, h)) = size else { return Err(CalibrationError::NoImages("(none)".into())) };
    let mut camera = Mat::default();
    let mut dist = Mat::default();
    let (mut rvecs, mut tvecs) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let criteria = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 200, 1e-12)?;
    let rms_px = calib3d::calibrate_camera(
        &object_points,
        &image_points,
        Size::new(w, h),
        &mut camera,
        &mut dist,
        &mut rvecs,
        &mut tvecs,
        calib3d::CALIB_ZERO_TANGENT_DIST,
        criteria,
    )?;
    let k = |r: i32, c: i32| camera.at_2d::<f64>(r, c).copied();
    let d = |i: i32| dist.at::<f64>(i).copied();
    let intrinsics = CameraIntrinsics {
        fx_px: k(0, 0)?,
        fy_px: k(1, 1)?,
        cx_px: k(0, 2)?,
        cy_px: k(1, 2)?,
        k1: d(0)?,
        k2: d(1)?,
        k3: d(4)?,
        width_px: w as u32,
        height_px: h as u32,
    };
    Ok(Calibration { intrinsics, rms_px, used, skipped })
}

/// Image files in a directory (by extension), sorted by name.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>, CalibrationError> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| CalibrationError::Io(dir.display().to_string(), e.to_string()))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg" | "bmp" | "tif" | "tiff")
            })
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(CalibrationError::NoImages(dir.display().to_string()));
    }
    Ok(files)
}

/// Calibrates from every image in a directory.
pub fn calibrate_dir(dir: &Path, board: &BoardSpec) -> Result<Calibration, CalibrationError> {
    let mut images = Vec::new();
    for path in image_files(dir)? {
        let name =
            path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
        let file = path
            .to_str()
            .ok_or_else(|| CalibrationError::Io(path.display().to_string(), "not UTF-8".into()))?;
        images.push((name, imgcodecs::imread(file, imgcodecs::IMREAD_COLOR)?));
    }
    calibrate(&images, board)
}

/// The camera section for a scenario file: paste it into the leader's `[robots.camera]`.
pub fn camera_toml(c: &Calibration) -> String {
    let k = &c.intrinsics;
    format!(
        "# fleetloc calibrate: {} of {} image(s) used, RMS reprojection error {:.3} px\n\
         intrinsics = {{ fx_px = {:.3}, fy_px = {:.3}, cx_px = {:.3}, cy_px = {:.3}, k1 = {:.6}, k2 = {:.6}, k3 = {:.6}, width_px = {}, height_px = {} }}\n",
        c.used.len(),
        c.used.len() + c.skipped.len(),
        c.rms_px,
        k.fx_px,
        k.fy_px,
        k.cx_px,
        k.cy_px,
        k.k1,
        k.k2,
        k.k3,
        k.width_px,
        k.height_px
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::sim::chessboard::{calibration_poses, Chessboard, ChessboardRenderer};

    fn board() -> (Chessboard, BoardSpec) {
        (
            Chessboard { inner_cols: 9, inner_rows: 6, square_m: 0.03 },
            BoardSpec { cols: 9, rows: 6, square_m: 0.03 },
        )
    }

    /// The radial factor 1 + k1 r² + k2 r⁴ + k3 r⁶.
    fn radial(k: &CameraIntrinsics, r: f64) -> f64 {
        let r2 = r * r;
        1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3))
    }

    #[test]
    fn rendered_boards_give_back_the_camera_within_a_fifth_of_a_percent() {
        let truth = crate::config::paper_camera();
        let renderer = ChessboardRenderer::new(truth).unwrap();
        let (b, spec) = board();
        let images: Vec<(String, Mat)> = calibration_poses(&b)
            .iter()
            .enumerate()
            .map(|(i, pose)| (format!("view{i:02}.png"), renderer.render(&b, pose, 2.0, i as u64).unwrap()))
            .collect();
        let cal = calibrate(&images, &spec).unwrap();
        assert_eq!(cal.used.len(), images.len(), "the board is found in every view: {:?}", cal.skipped);
        assert!(cal.rms_px < 0.3, "RMS reprojection error {} px", cal.rms_px);
        let k = &cal.intrinsics;
        for (name, got, want) in [
            ("fx", k.fx_px, truth.fx_px),
            ("fy", k.fy_px, truth.fy_px),
            ("cx", k.cx_px, truth.cx_px),
            ("cy", k.cy_px, truth.cy_px),
        ] {
            eprintln!("{name}: {got:.3} vs {want:.3}: {:.4} %", (got - want).abs() / want * 100.0);
            // Measured 0.062, 0.077, 0.081, 0.013 % (the README says 0.1 %).
            assert!((got - want).abs() <= 0.002 * want, "{name}: {got} vs {want}");
        }
        // The distortion as a function (k1..k3 trade off against each other): within 0.2 % of the
        // true radial factor out to the frame's corner.
        let mut worst_radial = 0f64;
        let r_corner = (truth.cx_px / truth.fx_px).hypot(truth.cy_px / truth.fy_px);
        for i in 0..=20 {
            let r = r_corner * i as f64 / 20.0;
            let (got, want) = (radial(k, r), radial(&truth, r));
            worst_radial = worst_radial.max((got - want).abs() / want);
            assert!((got - want).abs() <= 0.002 * want, "radial factor at r = {r:.3}: {got:.4} vs {want:.4}");
        }
        eprintln!(
            "radial factor worst {:.4} %; k1 {} vs {}; RMS {} px",
            worst_radial * 100.0,
            k.k1,
            truth.k1,
            cal.rms_px
        );
        // Measured: radial factor 0.089 % off at worst, k1 0.78 %, RMS 0.093 px.
        assert!((k.k1 - truth.k1).abs() < 0.015 * truth.k1.abs(), "k1 {} vs {}", k.k1, truth.k1);
        assert!(cal.rms_px < 0.2, "RMS reprojection error {} px", cal.rms_px);
        let toml = camera_toml(&cal);
        println!("{toml}");
        assert!(toml.contains("intrinsics = { fx_px = "), "{toml}");
    }

    #[test]
    fn images_without_a_board_are_named_in_the_error() {
        let blank =
            Mat::new_rows_cols_with_default(480, 640, core::CV_8UC3, core::Scalar::all(128.0)).unwrap();
        let images = vec![
            ("a.png".to_owned(), blank.clone()),
            ("b.png".to_owned(), blank),
            ("c.png".to_owned(), Mat::default()),
        ];
        let err = calibrate(&images, &board().1).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, CalibrationError::TooFewBoards { found: 0, .. }), "{text}");
        for name in ["a.png", "b.png", "c.png"] {
            assert!(text.contains(name), "{text}");
        }
        assert!(matches!(
            calibrate(&[], &BoardSpec { square_m: 0.0, ..board().1 }),
            Err(CalibrationError::BadSquare(_))
        ));
    }

    #[test]
    fn board_specs_parse() {
        assert_eq!("9x6".parse::<BoardSpec>().unwrap(), BoardSpec { cols: 9, rows: 6, square_m: 0.0 });
        assert!("9".parse::<BoardSpec>().is_err());
        assert!("2x6".parse::<BoardSpec>().is_err());
        assert!("axb".parse::<BoardSpec>().is_err());
    }
}
