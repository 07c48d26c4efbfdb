//! The VISCA pan-tilt models this driver knows (EVI-D30, EVI-D70, EVI-D100): code ranges, units
//! per degree, speed codes and what they mean in °/s (protocols/visca.md §4, §6).

/// A Sony EVI pan-tilt camera model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViscaModel {
    /// EVI-D30/D31: pan ±100° (±880), tilt ±25° (±300); the only model whose axes differ in units.
    EviD30,
    /// EVI-D70/P: pan ±170° (±2267), tilt −30°…+90° (−400…+1200, Image Flip off).
    EviD70,
    /// EVI-D100/P: pan ±100° (±1440), tilt ±25° (±360).
    EviD100,
}

/// One axis of a model: its code range and the degrees at the range's positive end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    pub min_code: i16,
    pub max_code: i16,
    /// Code and angle of a reference point on the axis (`deg = code × ref_deg / ref_code`).
    pub ref_code: i16,
    pub ref_deg: f64,
    pub min_speed: u8,
    pub max_speed: u8,
}

impl Axis {
    pub fn units_per_deg(&self) -> f64 {
        self.ref_code as f64 / self.ref_deg
    }

    /// The angle of a position code (positive: right for pan, up for tilt).
    pub fn deg(&self, code: i16) -> f64 {
        code as f64 * self.ref_deg / self.ref_code as f64
    }

    /// The nearest code to `deg`, within the axis's range (non-finite angles give 0).
    pub fn code(&self, deg: f64) -> i16 {
        if !deg.is_finite() {
            return 0;
        }
        let c = (deg * self.units_per_deg()).round();
        c.clamp(self.min_code as f64, self.max_code as f64) as i16
    }

    pub fn clamp_code(&self, code: i16) -> i16 {
        code.clamp(self.min_code, self.max_code)
    }

    pub fn min_deg(&self) -> f64 {
        self.deg(self.min_code)
    }

    pub fn max_deg(&self) -> f64 {
        self.deg(self.max_code)
    }
}

/// EVI-D100 speed table (the same curve on both axes), VV → °/s; values between the listed points
/// are interpolated geometrically (the curve is close to exponential between them).
const D100_SPEEDS: [(u8, f64); 6] =
    [(0x01, 2.0), (0x08, 9.1), (0x0F, 42.0), (0x13, 100.0), (0x14, 125.0), (0x18, 300.0)];

impl ViscaModel {
    pub const ALL: [ViscaModel; 3] = [ViscaModel::EviD30, ViscaModel::EviD70, ViscaModel::EviD100];

    /// `evi-d30`, `evi-d70` or `evi-d100` (case-insensitive; `d30`, `evi-d31`, `evi-d70p`… too).
    pub fn named(name: &str) -> Option<ViscaModel> {
        let n = name.trim().to_ascii_lowercase().replace(['-', '_', '/'], "");
        let n = n.strip_prefix("evi").unwrap_or(&n);
        match n {
            "d30" | "d31" => Some(ViscaModel::EviD30),
            "d70" | "d70p" => Some(ViscaModel::EviD70),
            "d100" | "d100p" => Some(ViscaModel::EviD100),
            _ => None,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            ViscaModel::EviD30 => "evi-d30",
            ViscaModel::EviD70 => "evi-d70",
            ViscaModel::EviD100 => "evi-d100",
        }
    }

    pub fn pan(&self) -> Axis {
        match self {
            ViscaModel::EviD30 => axis(-880, 880, 880, 100.0, 0x18),
            ViscaModel::EviD70 => axis(-2267, 2267, 2267, 170.0, 0x18),
            ViscaModel::EviD100 => axis(-1440, 1440, 1440, 100.0, 0x18),
        }
    }

    pub fn tilt(&self) -> Axis {
        match self {
            ViscaModel::EviD30 => axis(-300, 300, 300, 25.0, 0x14),
            ViscaModel::EviD70 => axis(-400, 1200, 1200, 90.0, 0x17),
            ViscaModel::EviD100 => axis(-360, 360, 360, 25.0, 0x14),
        }
    }

    /// Pan speed of code VV in °/s (VV outside the model's range is clamped to it).
    ///
    /// The EVI-D70's manual gives no table: it is taken to be linear like the D30's
    /// (3.33 °/s per step), an assumption to check on hardware.
    pub fn pan_speed_deg_s(&self, vv: u8) -> f64 {
        let a = self.pan();
        let vv = vv.clamp(a.min_speed, a.max_speed);
        match self {
            ViscaModel::EviD30 | ViscaModel::EviD70 => vv as f64 * 80.0 / 24.0,
            ViscaModel::EviD100 => d100_speed(vv),
        }
    }

    /// Tilt speed of code WW in °/s (D30 and, by assumption, D70: 2.5 °/s per step).
    pub fn tilt_speed_deg_s(&self, ww: u8) -> f64 {
        let a = self.tilt();
        let ww = ww.clamp(a.min_speed, a.max_speed);
        match self {
            ViscaModel::EviD30 | ViscaModel::EviD70 => ww as f64 * 2.5,
            ViscaModel::EviD100 => d100_speed(ww),
        }
    }

    /// The fastest pan speed code whose speed does not exceed `max_deg_s`, and whether one exists
    /// (`false`: even the slowest code is faster, and that one is returned).
    pub fn pan_speed_within(&self, max_deg_s: f64) -> (u8, bool) {
        let a = self.pan();
        fastest_within(a.min_speed, a.max_speed, max_deg_s, |v| self.pan_speed_deg_s(v))
    }

    /// As [`Self::pan_speed_within`], for tilt.
    pub fn tilt_speed_within(&self, max_deg_s: f64) -> (u8, bool) {
        let a = self.tilt();
        fastest_within(a.min_speed, a.max_speed, max_deg_s, |v| self.tilt_speed_deg_s(v))
    }

    /// The model ID its CAM_VersionInq reply carries, where known (none was found for the D100).
    pub fn model_id(&self) -> Option<u16> {
        match self {
            ViscaModel::EviD30 => Some(0x0402),
            ViscaModel::EviD70 => Some(0x040E),
            ViscaModel::EviD100 => None,
        }
    }
}

impl std::fmt::Display for ViscaModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Sony's vendor IDs: `0020` on the EVI-D70, `0001` in newer manuals.
pub fn is_sony_vendor(vendor: u16) -> bool {
    matches!(vendor, 0x0001 | 0x0020)
}

fn axis(min_code: i16, max_code: i16, ref_code: i16, ref_deg: f64, max_speed: u8) -> Axis {
    Axis { min_code, max_code, ref_code, ref_deg, min_speed: 1, max_speed }
}

fn d100_speed(v: u8) -> f64 {
    let mut prev = D100_SPEEDS[0];
    for &(code, speed) in &D100_SPEEDS {
        if v == code {
            return speed;
        }
        if v < code {
            let t = v.saturating_sub(prev.0) as f64 / code.saturating_sub(prev.0).max(1) as f64;
            return prev.1 * (speed / prev.1).powf(t);
        }
        prev = (code, speed);
    }
    prev.1
}

fn fastest_within(min: u8, max: u8, limit: f64, speed: impl Fn(u8) -> f64) -> (u8, bool) {
    // A hair of tolerance: 12 × 80/24 is 40 °/s, which a 40 °/s limit allows.
    let best = (min..=max).rev().find(|v| speed(*v) <= limit * (1.0 + 1e-9));
    match best {
        Some(v) => (v, true),
        None => (min, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn ranges_and_units_of_the_sheet() {
        let d30 = ViscaModel::EviD30;
        assert_abs_diff_eq!(d30.pan().units_per_deg(), 8.8);
        assert_abs_diff_eq!(d30.tilt().units_per_deg(), 12.0);
        assert_eq!(d30.pan().code(-50.0), -440);
        assert_eq!(d30.tilt().code(10.0), 120);
        let d70 = ViscaModel::EviD70;
        assert_eq!(d70.pan().code(90.0), 1200);
        assert_eq!(d70.tilt().code(-10.0), -133);
        assert_abs_diff_eq!(d70.pan().max_deg(), 170.0);
        assert_abs_diff_eq!(d70.tilt().min_deg(), -30.0, epsilon = 1e-9);
        assert_abs_diff_eq!(ViscaModel::EviD100.pan().units_per_deg(), 14.4);
        // Out of range is clamped, not wrapped.
        assert_eq!(d30.pan().code(250.0), 880);
        assert_eq!(d30.pan().code(f64::NAN), 0);
    }

    #[test]
    fn speeds() {
        let d30 = ViscaModel::EviD30;
        assert_abs_diff_eq!(d30.pan_speed_deg_s(0x18), 80.0, epsilon = 1e-9);
        assert_abs_diff_eq!(d30.tilt_speed_deg_s(0x14), 50.0);
        assert_eq!(d30.pan_speed_within(40.0), (12, true));
        assert_eq!(d30.pan_speed_within(39.9), (11, true));
        assert_eq!(d30.pan_speed_within(1.0), (1, false));
        assert_eq!(d30.pan_speed_within(1000.0), (0x18, true));
        let d100 = ViscaModel::EviD100;
        assert_abs_diff_eq!(d100.pan_speed_deg_s(0x13), 100.0);
        assert_abs_diff_eq!(d100.pan_speed_deg_s(0x18), 300.0);
        assert_abs_diff_eq!(d100.tilt_speed_deg_s(0x18), 125.0); // tilt ends at 14
        let mid = d100.pan_speed_deg_s(0x0B);
        assert!(mid > 9.1 && mid < 42.0, "{mid}");
        // Monotonic on every model and axis.
        for m in ViscaModel::ALL {
            for v in 1..0x18 {
                assert!(m.pan_speed_deg_s(v + 1) >= m.pan_speed_deg_s(v), "{m} {v}");
            }
        }
    }

    #[test]
    fn names() {
        for m in ViscaModel::ALL {
            assert_eq!(ViscaModel::named(m.name()), Some(m));
        }
        assert_eq!(ViscaModel::named("EVI-D31"), Some(ViscaModel::EviD30));
        assert_eq!(ViscaModel::named("evi-d90"), None);
    }
}
