//! Reader of a UTIAS MRCLAM dataset directory (Leung et al., IJRR 2011): five robots' commanded
//! odometry, camera range/bearing measurements to barcodes, and Vicon ground truth.
//!
//! Files as published: four `#` header lines, whitespace (tab and space) separated columns, CRLF
//! line ends. A malformed row is an error naming the file and line; the data's known quirks
//! (duplicate stamps, unknown barcodes, rows out of order) are repaired and counted in
//! [`Quirks`], never fatal.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::drivers::VelocitySample;
use crate::model::pose::Pose2;

/// Robots in every MRCLAM dataset are subjects 1–5.
pub const ROBOTS: usize = 5;

/// A row that could not be read: which file, which line, what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    // (the I/O error is part of the message, not a source: printed once)
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}:{line}: {message}", path.display())]
    Malformed { path: PathBuf, line: usize, message: String },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

/// One camera measurement, as recorded: the barcode read, its range and bearing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BarcodeReading {
    pub stamp_ns: i64,
    pub barcode: u32,
    pub range_m: f64,
    pub bearing_rad: f64,
}

/// What a barcode is mounted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Subject {
    /// Robot index 0–4 (subject 1–5).
    Robot(usize),
    /// Landmark subject number (6–20 in the published sets).
    Landmark(u32),
}

/// A surveyed landmark: position and its survey σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Landmark {
    pub subject: u32,
    pub x_m: f64,
    pub y_m: f64,
    pub sigma_x_m: f64,
    pub sigma_y_m: f64,
}

/// One robot's recordings, sorted by time.
#[derive(Debug, Clone, Default)]
pub struct RobotLog {
    /// Commanded forward and angular velocity; each row holds until the next.
    pub odometry: Vec<VelocitySample>,
    pub measurements: Vec<BarcodeReading>,
    /// Vicon poses.
    pub truth: Vec<(i64, Pose2)>,
}

/// Irregularities of the recordings, by kind, as repaired while reading.
pub use crate::report::dataset::Quirks;

/// A whole dataset in memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub robots: Vec<RobotLog>,
    pub landmarks: BTreeMap<u32, Landmark>,
    /// Barcode → subject, from `Barcodes.dat`.
    pub barcodes: BTreeMap<u32, u32>,
    pub quirks: Quirks,
}

impl Dataset {
    /// Reads every file of the dataset in `dir`.
    pub fn load(dir: &Path) -> Result<Dataset, DataError> {
        let mut quirks = Quirks::default();
        let barcodes: BTreeMap<u32, u32> = read_rows(&dir.join("Barcodes.dat"), 2, |f| {
            Ok((parse_subject(f[1], "barcode")?, parse_subject(f[0], "subject")?))
        })?
        .into_iter()
        .map(|(_, row)| row)
        .collect();
        let landmarks: BTreeMap<u32, Landmark> = read_rows(&dir.join("Landmark_Groundtruth.dat"), 5, |f| {
            let subject = parse_subject(f[0], "subject")?;
            let [x_m, y_m, sigma_x_m, sigma_y_m] = [1, 2, 3, 4].map(|i| parse_f64(f[i]));
            let l = Landmark { subject, x_m: x_m?, y_m: y_m?, sigma_x_m: sigma_x_m?, sigma_y_m: sigma_y_m? };
            if !(l.sigma_x_m >= 0.0 && l.sigma_y_m >= 0.0) {
                return Err("survey σ must be ≥ 0".into());
            }
            Ok((subject, l))
        })?
        .into_iter()
        .map(|(_, row)| row)
        .collect();
        let barcodes_path = dir.join("Barcodes.dat");
        for robot in 1..=ROBOTS as u32 {
            if !barcodes.values().any(|s| *s == robot) {
                return Err(DataError::Invalid {
                    path: barcodes_path,
                    message: format!("no barcode for robot subject {robot}"),
                });
            }
        }
        let mut robots = Vec::with_capacity(ROBOTS);
        for n in 1..=ROBOTS {
            let odometry_path = dir.join(format!("Robot{n}_Odometry.dat"));
            let mut odometry = read_rows(&odometry_path, 3, |f| {
                Ok(VelocitySample {
                    stamp_ns: parse_stamp_ns(f[0])?,
                    v_mps: parse_f64(f[1])?,
                    w_rad_s: parse_f64(f[2])?,
                })
            })?;
            let odometry = sorted(&mut odometry, &mut quirks, |s| s.stamp_ns);
            // Rows sharing a stamp: the last command given at that time is the one in force.
            let odometry =
                last_of_each_stamp(odometry, &mut quirks.odometry_duplicate_stamps, |s| s.stamp_ns);
            for w in odometry.windows(2) {
                let gap_s = (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9;
                if gap_s > 0.1 {
                    quirks.odometry_gaps += 1;
                    quirks.longest_odometry_gap_s = quirks.longest_odometry_gap_s.max(gap_s);
                }
            }
            let measurement_path = dir.join(format!("Robot{n}_Measurement.dat"));
            let mut measurements = read_rows(&measurement_path, 4, |f| {
                Ok(BarcodeReading {
                    stamp_ns: parse_stamp_ns(f[0])?,
                    barcode: parse_subject(f[1], "barcode")?,
                    range_m: parse_f64(f[2])?,
                    bearing_rad: parse_f64(f[3])?,
                })
            })?;
            // Several readings may share a stamp (one frame, several barcodes): all are kept.
            let measurements = sorted(&mut measurements, &mut quirks, |m| m.stamp_ns);
            let truth_path = dir.join(format!("Robot{n}_Groundtruth.dat"));
            let mut truth = read_rows(&truth_path, 4, |f| {
                let [x, y, th] = [1, 2, 3].map(|i| parse_f64(f[i]));
                Ok((parse_stamp_ns(f[0])?, Pose2::new(x?, y?, th?)))
            })?;
            let truth = sorted(&mut truth, &mut quirks, |t| t.0);
            let truth = last_of_each_stamp(truth, &mut quirks.truth_duplicate_stamps, |t| t.0);
            for (path, empty) in [(&odometry_path, odometry.is_empty()), (&truth_path, truth.is_empty())] {
                if empty {
                    return Err(DataError::Invalid { path: path.clone(), message: "no data rows".into() });
                }
            }
            robots.push(RobotLog { odometry, measurements, truth });
        }
        Ok(Dataset { dir: dir.to_owned(), robots, landmarks, barcodes, quirks })
    }

    /// What a barcode is on, or `None` for a barcode in no list (a misread).
    pub fn subject_of(&self, barcode: u32) -> Option<Subject> {
        match *self.barcodes.get(&barcode)? {
            s @ 1..=5 => Some(Subject::Robot(s as usize - 1)),
            s if self.landmarks.contains_key(&s) => Some(Subject::Landmark(s)),
            _ => None,
        }
    }

    /// The published window start: 5 s after the latest first ground-truth time of the robots.
    pub fn window_start_ns(&self) -> i64 {
        self.robots.iter().filter_map(|r| r.truth.first().map(|t| t.0)).max().unwrap_or(0) + 5_000_000_000
    }

    /// The end of the recordings: the latest odometry stamp of any robot.
    pub fn end_ns(&self) -> i64 {
        self.robots.iter().filter_map(|r| r.odometry.last().map(|o| o.stamp_ns)).max().unwrap_or(0)
    }
}

/// Where Dataset 6 is on this machine, for tests and benchmarks: `FLEETLOC_MRCLAM_DIR`, else
/// `../shared/data/mrclam/Dataset6` beside `project_dir`, else `/work/shared/data/mrclam/Dataset6`.
/// Returns the candidates tried when none holds the dataset.
pub fn locate_dataset6(project_dir: &Path) -> Result<PathBuf, Vec<PathBuf>> {
    let candidates: Vec<PathBuf> = std::env::var_os("FLEETLOC_MRCLAM_DIR")
        .map(PathBuf::from)
        .into_iter()
        .chain([
            project_dir.join("../shared/data/mrclam/Dataset6"),
            PathBuf::from("/work/shared/data/mrclam/Dataset6"),
        ])
        .collect();
    candidates.iter().find(|p| p.join("Barcodes.dat").is_file()).cloned().ok_or(candidates)
}

/// The rows sorted by stamp (stable), counting rows found out of order.
fn sorted<T>(rows: &mut Vec<(usize, T)>, quirks: &mut Quirks, stamp: impl Fn(&T) -> i64) -> Vec<T> {
    quirks.rows_out_of_order += rows.windows(2).filter(|w| stamp(&w[1].1) < stamp(&w[0].1)).count() as u64;
    rows.sort_by_key(|(_, r)| stamp(r));
    rows.drain(..).map(|(_, r)| r).collect()
}

/// Keeps the last row of each stamp, counting the rows replaced.
fn last_of_each_stamp<T>(rows: Vec<T>, replaced: &mut u64, stamp: impl Fn(&T) -> i64) -> Vec<T> {
    let mut out: Vec<T> = Vec::with_capacity(rows.len());
    for r in rows {
        match out.last_mut() {
            Some(last) if stamp(last) == stamp(&r) => {
                *last = r;
                *replaced += 1;
            }
            _ => out.push(r),
        }
    }
    out
}

/// Reads the data rows of one file (lines starting with `#` and blank lines skipped), each split
/// into at least `columns` fields and turned into a `T` by `parse`; errors carry the line number.
fn read_rows<T>(
    path: &Path,
    columns: usize,
    parse: impl Fn(&[&str]) -> Result<T, String>,
) -> Result<Vec<(usize, T)>, DataError> {
    let text =
        std::fs::read_to_string(path).map_err(|error| DataError::Io { path: path.to_owned(), error })?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        let malformed =
            |message: String| DataError::Malformed { path: path.to_owned(), line: i + 1, message };
        if fields.len() < columns {
            return Err(malformed(format!("expected {columns} columns, found {}", fields.len())));
        }
        rows.push((i + 1, parse(&fields).map_err(malformed)?));
    }
    Ok(rows)
}

fn parse_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("{s:?} is not a finite number")),
    }
}

fn parse_subject(s: &str, what: &str) -> Result<u32, String> {
    s.parse::<u32>().map_err(|_| format!("{what} {s:?} is not a whole number"))
}

/// A decimal Unix time in seconds to integer nanoseconds, exactly (no float rounding).
fn parse_stamp_ns(s: &str) -> Result<i64, String> {
    let bad = || format!("time {s:?} is not a decimal number of seconds");
    let (whole, frac) = s.split_once('.').unwrap_or((s, ""));
    if whole.is_empty()
        || !whole.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
    {
        return Err(bad());
    }
    let secs: i64 = whole.parse().map_err(|_| bad())?;
    if secs > 9_000_000_000 {
        return Err(format!("time {s:?} is beyond the year 2255"));
    }
    let mut ns: i64 = 0;
    for (k, b) in frac.bytes().take(9).enumerate() {
        ns += i64::from(b - b'0') * 10i64.pow(8 - k as u32);
    }
    Ok(secs * 1_000_000_000 + ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "# UTIAS\r\n# produced by\r\n# Format:\r\n# columns\r\n";

    /// A tiny dataset in a fresh directory: two landmarks, five robots standing still, with the
    /// published quirks (a duplicate odometry stamp, rows out of order, a misread barcode).
    fn write_dataset(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fleetloc-mrclam-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let w = |f: &str, rows: &str| std::fs::write(dir.join(f), format!("{HEADER}{rows}")).unwrap();
        w("Barcodes.dat", "  1 \t   5 \r\n  2 \t  14 \r\n  3 \t  41 \r\n  4 \t  32 \r\n  5 \t  23 \r\n  6 \t  63 \r\n  7 \t  25 \r\n");
        w(
            "Landmark_Groundtruth.dat",
            "  6 \t 1.0 \t 2.0 \t 0.001 \t 0.002 \r\n  7 \t -1.5 \t 0.5 \t 0.001 \t 0.001 \r\n",
        );
        for n in 1..=5 {
            w(
                &format!("Robot{n}_Odometry.dat"),
                "100.000 \t 0.1 \t 0.0 \r\n100.010 \t 0.1 \t 0.0 \r\n100.010 \t 0.2 \t 0.1 \r\n100.030 \t 0.0 \t 0.0 \r\n100.020 \t 0.3 \t 0.0 \r\n",
            );
            w(
                &format!("Robot{n}_Measurement.dat"),
                "100.015 \t 63 \t 2.0 \t 0.1 \r\n100.015 \t 99 \t 3.0 \t -0.1 \r\n",
            );
            w(
                &format!("Robot{n}_Groundtruth.dat"),
                &format!("99.5 \t {n}.0 \t 0.0 \t 0.5 \r\n99.6 \t {n}.1 \t 0.0 \t 0.5 \r\n"),
            );
        }
        dir
    }

    #[test]
    fn reads_the_published_format_and_repairs_its_quirks() {
        let dir = write_dataset("ok");
        let d = Dataset::load(&dir).unwrap();
        assert_eq!(d.robots.len(), 5);
        assert_eq!(d.landmarks[&6].y_m, 2.0);
        assert_eq!(d.subject_of(14), Some(Subject::Robot(1)));
        assert_eq!(d.subject_of(63), Some(Subject::Landmark(6)));
        assert_eq!(d.subject_of(99), None, "a misread barcode maps to nothing");
        let odo = &d.robots[0].odometry;
        // Five rows: one out of order (re-sorted), one repeating a stamp (the later row kept).
        assert_eq!(
            odo.iter().map(|o| o.stamp_ns).collect::<Vec<_>>(),
            [100_000_000_000, 100_010_000_000, 100_020_000_000, 100_030_000_000]
        );
        assert_eq!((odo[1].v_mps, odo[1].w_rad_s), (0.2, 0.1));
        assert_eq!(d.quirks.odometry_duplicate_stamps, 5);
        assert_eq!(d.quirks.rows_out_of_order, 5);
        assert_eq!(d.robots[2].measurements.len(), 2, "readings sharing a stamp are all kept");
        assert_eq!(d.window_start_ns(), 99_500_000_000 + 5_000_000_000);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_malformed_row_names_its_file_and_line() {
        let dir = write_dataset("bad");
        std::fs::write(
            dir.join("Robot3_Measurement.dat"),
            format!("{HEADER}100.0 \t 63 \t 2.0 \t 0.1\r\n100.1 \t 63 \t two \t 0.1\r\n"),
        )
        .unwrap();
        let e = Dataset::load(&dir).unwrap_err().to_string();
        assert!(e.ends_with("Robot3_Measurement.dat:6: \"two\" is not a finite number"), "{e}");
        std::fs::write(dir.join("Robot3_Measurement.dat"), format!("{HEADER}100.0 \t 63\r\n")).unwrap();
        let e = Dataset::load(&dir).unwrap_err().to_string();
        assert!(e.contains("Robot3_Measurement.dat:5: expected 4 columns, found 2"), "{e}");
        std::fs::remove_file(dir.join("Robot3_Measurement.dat")).unwrap();
        let e = Dataset::load(&dir).unwrap_err().to_string();
        assert!(e.contains("Robot3_Measurement.dat") && e.contains("No such file"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    proptest::proptest! {
        #[test]
        fn no_line_makes_the_reader_panic(line in "[ -~\t]{0,60}") {
            let dir = write_dataset(&format!("fuzz-{}", line.len()));
            let path = dir.join("Robot2_Odometry.dat");
            let mut text = std::fs::read_to_string(&path).unwrap();
            text.push_str(&line);
            text.push_str("\r\n");
            std::fs::write(&path, text).unwrap();
            // Either the line is a valid row (or a comment, or blank) or an error names it.
            match Dataset::load(&dir) {
                // (a valid row adds one odometry sample, or replaces one at the same stamp)
                Ok(d) => proptest::prop_assert!((4..=5).contains(&d.robots[1].odometry.len())),
                Err(e) => proptest::prop_assert!(e.to_string().contains("Robot2_Odometry.dat:10"), "{}", e),
            }
            let _ = std::fs::remove_dir_all(dir);
        }

        #[test]
        fn stamps_round_trip(secs in 0i64..4_000_000_000, ms in 0i64..1000) {
            proptest::prop_assert_eq!(parse_stamp_ns(&format!("{secs}.{ms:03}")), Ok(secs * 1_000_000_000 + ms * 1_000_000));
        }
    }

    #[test]
    fn stamps_are_parsed_exactly() {
        assert_eq!(parse_stamp_ns("1248272272.841"), Ok(1_248_272_272_841_000_000));
        assert_eq!(parse_stamp_ns("5"), Ok(5_000_000_000));
        assert_eq!(parse_stamp_ns("0.000000001"), Ok(1));
        for bad in ["", "-1.0", "1e9", "12.3.4", "nan", "1.5x"] {
            assert!(parse_stamp_ns(bad).is_err(), "{bad:?}");
        }
    }
}
