//! What a Hokuyo says it is (`PP`: range limits, steps, motor speed), the models we know
//! (URG-04LX, UTM-30LX, UST-10LX, `protocols/scip2.md` §4), and the check that a configured
//! [`LaserSpec`] is a fan the sensor can produce — and the `MD` request that produces it.

use std::collections::BTreeMap;
use std::f64::consts::TAU;

use super::command::ScanRequest;
use crate::model::laser::LaserSpec;

/// The `PP` reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScipParams {
    pub model: String,
    pub dmin_mm: u32,
    pub dmax_mm: u32,
    /// Steps in a full turn.
    pub ares: u32,
    /// First and last usable step.
    pub amin: u32,
    pub amax: u32,
    /// The step straight ahead.
    pub afrt: u32,
    /// Motor speed (rpm): a scan every 60/SCAN s.
    pub scan_rpm: u32,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParamsError {
    #[error("PP reply has no {0} line")]
    Missing(&'static str),
    #[error("PP {key} is {value:?}, not a whole number")]
    NotANumber { key: &'static str, value: String },
    #[error("PP parameters are inconsistent: {0}")]
    Inconsistent(String),
}

impl ScipParams {
    /// From the reply's lines by key (not by position: SCIP 2.2 units add `PROT`).
    pub fn from_key_values(kv: &BTreeMap<String, String>) -> Result<Self, ParamsError> {
        let number = |key: &'static str| -> Result<u32, ParamsError> {
            let value = kv.get(key).ok_or(ParamsError::Missing(key))?;
            // Some firmware appends a unit or comment: `SCAN:600[rpm]`.
            let digits: String = value.trim().chars().take_while(|c| c.is_ascii_digit()).collect();
            digits.parse().map_err(|_| ParamsError::NotANumber { key, value: value.clone() })
        };
        let p = ScipParams {
            model: kv.get("MODL").cloned().ok_or(ParamsError::Missing("MODL"))?,
            dmin_mm: number("DMIN")?,
            dmax_mm: number("DMAX")?,
            ares: number("ARES")?,
            amin: number("AMIN")?,
            amax: number("AMAX")?,
            afrt: number("AFRT")?,
            scan_rpm: number("SCAN")?,
        };
        if p.ares == 0 || p.scan_rpm == 0 {
            return Err(ParamsError::Inconsistent(format!(
                "ARES {} and SCAN {} must be positive",
                p.ares, p.scan_rpm
            )));
        }
        if !(p.amin <= p.afrt && p.afrt <= p.amax && p.amax < p.ares.saturating_mul(2)) {
            return Err(ParamsError::Inconsistent(format!(
                "need AMIN ≤ AFRT ≤ AMAX, got {} {} {}",
                p.amin, p.afrt, p.amax
            )));
        }
        if p.dmin_mm >= p.dmax_mm {
            return Err(ParamsError::Inconsistent(format!("DMIN {} ≥ DMAX {}", p.dmin_mm, p.dmax_mm)));
        }
        Ok(p)
    }

    /// The `PP` lines, in the sensor's order.
    pub fn key_values(&self) -> Vec<(String, String)> {
        [
            ("MODL", self.model.clone()),
            ("DMIN", self.dmin_mm.to_string()),
            ("DMAX", self.dmax_mm.to_string()),
            ("ARES", self.ares.to_string()),
            ("AMIN", self.amin.to_string()),
            ("AMAX", self.amax.to_string()),
            ("AFRT", self.afrt.to_string()),
            ("SCAN", self.scan_rpm.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect()
    }

    /// One step's angle.
    pub fn step_rad(&self) -> f64 {
        TAU / self.ares as f64
    }

    /// θ(i) = (i − AFRT)·2π/ARES: counter-clockwise positive, 0 straight ahead.
    pub fn step_angle_rad(&self, step: u32) -> f64 {
        (step as f64 - self.afrt as f64) * self.step_rad()
    }

    /// 60 / SCAN.
    pub fn scan_period_s(&self) -> f64 {
        60.0 / self.scan_rpm as f64
    }

    /// Time from one step to the next, 60 / (SCAN·ARES).
    pub fn step_time_s(&self) -> f64 {
        60.0 / (self.scan_rpm as f64 * self.ares as f64)
    }

    /// The `MD` request (cluster, start and end step) whose output is the configured fan, or why
    /// there is none: the step must be a whole number of the sensor's steps, the fan must be
    /// centred on AFRT and fit in AMIN..AMAX, and the range limits must lie in DMIN..DMAX.
    pub fn plan(&self, spec: &LaserSpec) -> Result<ScanPlan, SpecMismatch> {
        let model = self.model.clone();
        let native_deg = 360.0 / self.ares as f64;
        if spec.beams == 0 {
            return Err(SpecMismatch::NoBeams);
        }
        let ratio = spec.step_rad / self.step_rad();
        let cluster = ratio.round();
        let edges = spec.beams.saturating_sub(1) as f64 / 2.0;
        // The fan's outermost beam may be off by a tenth of the sensor's step at most.
        let off = (spec.step_rad - cluster * self.step_rad()).abs() * edges;
        if !(1.0..=99.0).contains(&cluster) || !(off <= 0.1 * self.step_rad()) {
            let (lo, hi) = (ratio.floor().clamp(1.0, 99.0), ratio.ceil().clamp(1.0, 99.0));
            return Err(SpecMismatch::Step {
                model,
                step_deg: spec.step_rad.to_degrees(),
                native_deg,
                nearest_deg: [lo * native_deg, hi * native_deg],
            });
        }
        let cluster = cluster as u32;
        let beams = spec.beams as u32;
        let half_steps = cluster as u64 * (beams as u64 - 1);
        if half_steps % 2 == 1 {
            return Err(SpecMismatch::Centre { model, beams: spec.beams, cluster });
        }
        let half = half_steps / 2;
        let last_group_start = self.afrt as u64 + half;
        if half > self.afrt as u64
            || self.afrt as u64 - half < self.amin as u64
            || last_group_start > self.amax as u64
        {
            let max_half =
                self.afrt.saturating_sub(self.amin).min(self.amax.saturating_sub(self.afrt)) as u64;
            let max_beams = 2 * (max_half / cluster as u64) + 1;
            return Err(SpecMismatch::Fan {
                model,
                beams: spec.beams,
                step_deg: spec.step_rad.to_degrees(),
                max_beams: max_beams as usize,
                fov_deg: self.amax.saturating_sub(self.amin) as f64 * native_deg,
            });
        }
        let (dmin_m, dmax_m) = (self.dmin_mm as f64 / 1000.0, self.dmax_mm as f64 / 1000.0);
        if !(spec.min_range_m >= dmin_m) {
            return Err(SpecMismatch::MinRange { model, min_range_m: spec.min_range_m, dmin_m });
        }
        if !(spec.max_range_m <= dmax_m) {
            return Err(SpecMismatch::MaxRange { model, max_range_m: spec.max_range_m, dmax_m });
        }
        let start = self.afrt - half as u32;
        // The last group complete where the sensor has the steps, else as far as AMAX goes.
        let end = (last_group_start as u32 + cluster - 1).min(self.amax);
        Ok(ScanPlan { start, end, cluster, beams: spec.beams })
    }
}

/// The `MD` request that makes the configured fan: output `k` is beam `k` of the spec (the
/// rightmost first), taken at the group's first step `start + k·cluster`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanPlan {
    pub start: u32,
    pub end: u32,
    pub cluster: u32,
    pub beams: usize,
}

impl ScanPlan {
    pub fn request(&self) -> ScanRequest {
        ScanRequest::md(self.start, self.end, self.cluster)
    }
}

/// A configured laser the sensor cannot be: each message names the setting to change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecMismatch {
    #[error("the laser has no beams: set beams to at least 1")]
    NoBeams,
    #[error(
        "step_deg {step_deg} is not a whole number of the {model}'s {native_deg}° steps: set step_deg to \
         a multiple of it, e.g. {} or {}",
        nearest_deg[0],
        nearest_deg[1]
    )]
    Step { model: String, step_deg: f64, native_deg: f64, nearest_deg: [f64; 2] },
    #[error(
        "{beams} beams of {cluster} step(s) cannot be centred on the {model}'s axis (the middle falls \
         between two steps): use an odd number of beams, e.g. {} or {}",
        beams - 1,
        beams + 1
    )]
    Centre { model: String, beams: usize, cluster: u32 },
    #[error(
        "{beams} beams of {step_deg}° do not fit in the {model}'s {fov_deg}° field of view: set beams to \
         at most {max_beams} at that step"
    )]
    Fan { model: String, beams: usize, step_deg: f64, max_beams: usize, fov_deg: f64 },
    #[error("min_range_m {min_range_m} is below the {model}'s minimum range {dmin_m} m: set min_range_m ≥ {dmin_m}")]
    MinRange { model: String, min_range_m: f64, dmin_m: f64 },
    #[error("max_range_m {max_range_m} is beyond the {model}'s maximum range {dmax_m} m: set max_range_m ≤ {dmax_m}")]
    MaxRange { model: String, max_range_m: f64, dmax_m: f64 },
}

/// The Hokuyo models of the fact sheet: their `PP`, `VV` and `II` answers for the emulator,
/// and their parameters for checking a configuration before there is a sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScipModel {
    /// URG-04LX(-UG01): 5.6 m, 240°, 10 Hz; no ME/GE.
    Urg04lx,
    /// UTM-30LX(-EW): 60 m, 270°, 40 Hz (answers as the -EW, the variant reached over TCP).
    Utm30lx,
    /// UST-10LX: 30 m reported (10 m rated), 270°, 40 Hz, SCIP 2.2.
    Ust10lx,
}

impl ScipModel {
    pub const NAMES: &'static str = "utm-30lx, urg-04lx or ust-10lx";

    pub fn named(name: &str) -> Option<ScipModel> {
        match name.to_ascii_lowercase().as_str() {
            "urg-04lx" | "urg-04lx-ug01" => Some(ScipModel::Urg04lx),
            "utm-30lx" | "utm-30lx-ew" => Some(ScipModel::Utm30lx),
            "ust-10lx" => Some(ScipModel::Ust10lx),
            _ => None,
        }
    }

    pub fn params(self) -> ScipParams {
        let (model, dmin_mm, dmax_mm, ares, amin, amax, afrt, scan_rpm) = match self {
            ScipModel::Urg04lx => ("URG-04LX", 20, 5600, 1024, 44, 725, 384, 600),
            ScipModel::Utm30lx => ("UTM-30LX-EW", 23, 60000, 1440, 0, 1080, 540, 2400),
            ScipModel::Ust10lx => ("UST-10LX", 20, 30000, 1440, 0, 1080, 540, 2400),
        };
        ScipParams { model: model.to_owned(), dmin_mm, dmax_mm, ares, amin, amax, afrt, scan_rpm }
    }

    /// The `VV` lines.
    pub fn version(self) -> Vec<(String, String)> {
        let (prod, firm, prot, seri) = match self {
            ScipModel::Urg04lx => {
                ("SOKUIKI Sensor URG-04LX", "3.3.00,06/10/17(20-4095[mm],240[deg])", "SCIP 2.0", "H0614967")
            }
            ScipModel::Utm30lx => {
                ("SOKUIKI Sensor TOP-URG UTM-30LX-EW", "1.1.8 (2011-05-25)", "SCIP 2.0", "H1307712")
            }
            ScipModel::Ust10lx => ("SOKUIKI Sensor UST-10LX", "4.0.2-A", "SCIP 2.2", "H1528051"),
        };
        [
            ("VEND", "Hokuyo Automatic Co.,Ltd."),
            ("PROD", prod),
            ("FIRM", firm),
            ("PROT", prot),
            ("SERI", seri),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect()
    }

    /// The `II` lines for the laser's state and the timer's value.
    pub fn info(self, laser_on: bool, timer_ms: u32) -> Vec<(String, String)> {
        let p = self.params();
        let link = match self {
            ScipModel::Urg04lx => "19200[bps]",
            _ => "Ethernet 100[Mbps]",
        };
        [
            ("MODL", p.model),
            ("LASR", (if laser_on { "ON" } else { "OFF" }).to_owned()),
            ("SCSP", format!("Initial(Default)[{}rpm]", p.scan_rpm)),
            ("MESM", "Measuring mode normal".to_owned()),
            ("SBPS", link.to_owned()),
            ("TIME", format!("{timer_ms:06X}")),
            ("STAT", "Sensor works well.".to_owned()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect()
    }

    /// Whether the model has ME/GE (range and intensity).
    pub fn has_intensity(self) -> bool {
        self != ScipModel::Urg04lx
    }

    /// Whether TM1 is answered outside the adjust mode (UTM/UST do, per urg_stamped).
    pub fn tm1_anytime(self) -> bool {
        self != ScipModel::Urg04lx
    }
}
