//! A simulated camera's imaging defects, as a scenario states them (`robots.sim.imaging`); the
//! simulator applies them (`drivers::sim::imaging`).

use serde::{Deserialize, Serialize};

/// A camera's imaging defects, as a scenario states them (`robots.sim.imaging`). Every field's
/// default is "none".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Imaging {
    /// Exposure time: motion blur is the image motion during it, ms.
    pub exposure_ms: f64,
    /// Radius of the defocus blur disc, pixels.
    pub defocus_px: f64,
    /// Exposure against the nominal, stops (+1 doubles the light, −1 halves it).
    pub exposure_stops: f64,
    /// Auto-exposure: the exposure steps by ± this many stops (alternating) every
    /// `auto_exposure_period_frames` frames.
    pub auto_exposure_stops: f64,
    pub auto_exposure_period_frames: u32,
    /// Light lost at the image corners relative to the centre (0.4: the corners get 60 %), falling
    /// off with the square of the distance from the centre.
    pub vignetting: f64,
    /// White-balance gains of red, green and blue (1, 1, 1: balanced).
    pub white_balance: [f64; 3],
    /// JPEG quality of the frames the camera delivers (1–100); 0: uncompressed.
    pub jpeg_quality: u8,
}

impl Default for Imaging {
    fn default() -> Self {
        Self {
            exposure_ms: 0.0,
            defocus_px: 0.0,
            exposure_stops: 0.0,
            auto_exposure_stops: 0.0,
            auto_exposure_period_frames: 0,
            vignetting: 0.0,
            white_balance: [1.0; 3],
            jpeg_quality: 0,
        }
    }
}

impl Imaging {
    /// Problems with the values: (field, what it takes).
    pub fn problems(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut range = |name: String, v: f64, lo: f64, hi: f64| {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                out.push((name, format!("must be between {lo} and {hi}, got {v}")));
            }
        };
        range("exposure_ms".into(), self.exposure_ms, 0.0, 100.0);
        range("defocus_px".into(), self.defocus_px, 0.0, 10.0);
        range("exposure_stops".into(), self.exposure_stops, -3.0, 3.0);
        range("auto_exposure_stops".into(), self.auto_exposure_stops, 0.0, 2.0);
        range("vignetting".into(), self.vignetting, 0.0, 0.9);
        for (k, g) in self.white_balance.iter().enumerate() {
            range(format!("white_balance[{k}]"), *g, 0.5, 2.0);
        }
        if self.jpeg_quality > 100 {
            out.push((
                "jpeg_quality".into(),
                format!("must be 1–100 (0: uncompressed), got {}", self.jpeg_quality),
            ));
        }
        if self.auto_exposure_stops > 0.0 && self.auto_exposure_period_frames == 0 {
            out.push((
                "auto_exposure_period_frames".into(),
                "must be at least 1 when auto_exposure_stops is set".into(),
            ));
        }
        out
    }

    /// The exposure of frame `index`, stops: the fixed offset plus the auto-exposure's current step.
    pub fn stops_at(&self, index: u64) -> f64 {
        let step = match self.auto_exposure_period_frames {
            0 => 0.0,
            p if (index / p as u64) % 2 == 1 => self.auto_exposure_stops,
            _ => -self.auto_exposure_stops,
        };
        self.exposure_stops + if self.auto_exposure_stops > 0.0 { step } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_exposure_alternates_around_the_offset() {
        let i = Imaging { auto_exposure_stops: 0.5, auto_exposure_period_frames: 3, ..Imaging::default() };
        assert_eq!(i.stops_at(0), -0.5);
        assert_eq!(i.stops_at(3), 0.5);
        assert_eq!(i.stops_at(6), -0.5);
    }

    #[test]
    fn bad_values_are_named() {
        let i = Imaging { vignetting: 1.5, jpeg_quality: 120, ..Imaging::default() };
        let fields: Vec<String> = i.problems().into_iter().map(|(f, _)| f).collect();
        assert_eq!(fields, ["vignetting", "jpeg_quality"]);
    }
}
