//! Parameters of a replay of recorded data (`fleetloc replay mrclam`): the noise the estimators
//! assume for the recorded odometry and camera, the gate, the start uncertainty and the scoring
//! rate. The shipped values (`config/replay/mrclam.toml`) are compiled in; `--params FILE` replaces them.

use nalgebra::{Matrix2, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::model::motion::VelocityNoise;

/// `config/replay/mrclam.toml`, compiled in.
pub const MRCLAM_DEFAULT: &str = include_str!("../../config/replay/mrclam.toml");

/// Who uses which readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// CoLo's published protocol: every robot reads; robots 4 and 5 never use landmarks.
    Colo,
    /// The paper's scheme: robot 1 leads and alone uses landmarks; the others are corrected only
    /// by robot 1's readings of them.
    Leader,
}

impl Protocol {
    /// Whether robot `r` (0-based) uses its readings of landmarks.
    pub fn uses_landmarks(self, r: usize) -> bool {
        match self {
            Protocol::Colo => r < 3,
            Protocol::Leader => r == 0,
        }
    }

    /// Whether robot `r`'s readings of other robots are used.
    pub fn reads_robots(self, r: usize) -> bool {
        match self {
            Protocol::Colo => true,
            Protocol::Leader => r == 0,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Protocol::Colo => "colo",
            Protocol::Leader => "leader",
        }
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "colo" => Ok(Protocol::Colo),
            "leader" => Ok(Protocol::Leader),
            _ => Err(format!("the protocols are colo and leader, not {s:?}")),
        }
    }
}

/// Why replay parameters were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayConfigError {
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: {}", problems.join("; "))]
    Invalid { origin: String, problems: Vec<String> },
}

/// How a reading of one robot by another is fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotReadingUse {
    /// The observed robot is corrected, the observer is the reference (the paper's scheme).
    Observed,
    /// Whichever of the two is less certain (larger position covariance) is corrected, the other
    /// is the reference: one reading is never fused twice.
    LessCertain,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// Uncertainty of the recorded (commanded) velocities.
    pub velocity: VelocityNoise,
    /// Additive EKF process noise σ per √s: x, y (m) and heading (degrees).
    pub process_sigma_xy_m: f64,
    pub process_sigma_heading_deg: f64,
    /// Camera range σ: a constant part and a part per metre of range.
    pub range_sigma_m: f64,
    pub range_sigma_per_m: f64,
    pub bearing_sigma_deg: f64,
    /// χ² gate probability for every reading (heavy-tailed errors: the gate matters).
    pub gate_probability: f64,
    /// Readings beyond this range are rejected as implausible for the camera.
    pub max_range_m: f64,
    pub robot_readings: RobotReadingUse,
    /// How a reading is fused with the estimate it corrects (`"split_ci"` by default, or
    /// `"independent"`): see `model::intersection`.
    #[serde(default)]
    pub correlation: crate::model::intersection::Correlation,
    /// σ of the start pose (position m, heading degrees).
    pub start_sigma_m: f64,
    pub start_heading_sigma_deg: f64,
    /// How often every robot's estimate is sampled for scoring.
    pub sample_hz: f64,
}

impl ReplayConfig {
    pub fn shipped() -> Result<Self, ReplayConfigError> {
        Self::from_toml_str(MRCLAM_DEFAULT, "<embedded config/replay/mrclam.toml>")
    }

    pub fn load(path: &std::path::Path) -> Result<Self, ReplayConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ReplayConfigError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates; every problem is listed with what to change.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ReplayConfigError> {
        let c: ReplayConfig = toml::from_str(text)
            .map_err(|e| ReplayConfigError::Parse { origin: origin.to_owned(), message: e.to_string() })?;
        let mut problems = Vec::new();
        let v = &c.velocity;
        let non_negative = [
            ("velocity.v_sigma_mps", v.v_sigma_mps),
            ("velocity.v_sigma_per_mps", v.v_sigma_per_mps),
            ("velocity.w_sigma_rad_s", v.w_sigma_rad_s),
            ("velocity.w_sigma_per_rad_s", v.w_sigma_per_rad_s),
            ("velocity.w_sigma_per_mps", v.w_sigma_per_mps),
            ("process_sigma_xy_m", c.process_sigma_xy_m),
            ("process_sigma_heading_deg", c.process_sigma_heading_deg),
            ("range_sigma_per_m", c.range_sigma_per_m),
        ];
        for (name, x) in non_negative {
            if !(x >= 0.0 && x.is_finite()) {
                problems.push(format!("{name} must be a finite number ≥ 0, got {x}"));
            }
        }
        let positive = [
            ("range_sigma_m", c.range_sigma_m),
            ("bearing_sigma_deg", c.bearing_sigma_deg),
            ("max_range_m", c.max_range_m),
            ("start_sigma_m", c.start_sigma_m),
            ("start_heading_sigma_deg", c.start_heading_sigma_deg),
            ("sample_hz", c.sample_hz),
        ];
        for (name, x) in positive {
            if !(x > 0.0 && x.is_finite()) {
                problems.push(format!("{name} must be a finite number > 0, got {x}"));
            }
        }
        if !(c.gate_probability > 0.5 && c.gate_probability < 1.0) {
            problems.push(format!("gate_probability must be in (0.5, 1), got {}", c.gate_probability));
        }
        if c.sample_hz > 1000.0 {
            problems.push(format!("sample_hz must be at most 1000, got {}", c.sample_hz));
        }
        if problems.is_empty() {
            Ok(c)
        } else {
            Err(ReplayConfigError::Invalid { origin: origin.to_owned(), problems })
        }
    }

    pub fn process_noise_per_s(&self) -> Matrix3<f64> {
        let h = self.process_sigma_heading_deg.to_radians();
        let xy = self.process_sigma_xy_m;
        Matrix3::from_diagonal(&Vector3::new(xy * xy, xy * xy, h * h))
    }

    /// The camera noise of a reading at `range_m`.
    pub fn reading_cov(&self, range_m: f64) -> Matrix2<f64> {
        let sr = self.range_sigma_m + self.range_sigma_per_m * range_m;
        let sb = self.bearing_sigma_deg.to_radians();
        Matrix2::new(sr * sr, 0.0, 0.0, sb * sb)
    }

    pub fn start_cov(&self) -> Matrix3<f64> {
        let h = self.start_heading_sigma_deg.to_radians();
        let p = self.start_sigma_m;
        Matrix3::from_diagonal(&Vector3::new(p * p, p * p, h * h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_parameters_load() {
        let c = ReplayConfig::shipped().unwrap();
        let expected = ReplayConfig {
            velocity: crate::model::motion::VelocityNoise {
                v_sigma_mps: 0.014,
                v_sigma_per_mps: 0.035,
                w_sigma_rad_s: 0.0098,
                w_sigma_per_rad_s: 0.049,
                w_sigma_per_mps: 0.2,
            },
            process_sigma_xy_m: 0.02,
            process_sigma_heading_deg: 1.0,
            range_sigma_m: 0.147,
            range_sigma_per_m: 0.2,
            bearing_sigma_deg: 0.75,
            gate_probability: 0.99,
            max_range_m: 15.0,
            robot_readings: RobotReadingUse::LessCertain,
            correlation: Default::default(),
            start_sigma_m: 0.02,
            start_heading_sigma_deg: 2.0,
            sample_hz: 20.0,
        };
        assert_eq!(c, expected, "config/replay/mrclam.toml as written");
    }

    #[test]
    fn every_bad_value_is_named() {
        let text = MRCLAM_DEFAULT
            .replace("gate_probability = ", "gate_probability = 1.5 #")
            .replace("sample_hz = ", "sample_hz = -1 #");
        let e = ReplayConfig::from_toml_str(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("gate_probability must be in (0.5, 1)") && e.contains("sample_hz must be"), "{e}");
        let e = ReplayConfig::from_toml_str("nonsense = 1", "x.toml").unwrap_err().to_string();
        assert!(e.starts_with("x.toml:"), "{e}");
        // A key in the wrong table (here after `[velocity]`) is refused, not silently ignored.
        let text = format!("{MRCLAM_DEFAULT}\ncorrelation = \"independent\"\n");
        let e = ReplayConfig::from_toml_str(&text, "x.toml").unwrap_err().to_string();
        assert!(e.contains("unknown field `correlation`"), "{e}");
    }
}
