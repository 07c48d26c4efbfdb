//! The sonar array model of §III.A.2: ten sonars (eight in the head, two in the tail), 0.15–7 m,
//! readings as polar `(d_k, θ_k)` like the laser. Used by the blockage relay of §IV.C.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::pose::Pose2;

/// Mounting and limits of a sonar array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SonarArraySpec {
    /// Each sonar's pose in the robot frame (its axis is the pose heading).
    pub sonars: Vec<Pose2>,
    /// Half-angle of each sonar's cone.
    pub cone_half_angle_rad: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Range noise σ as a fraction of the range (≈ 1 %).
    pub range_sigma_fraction: f64,
}

/// Why a sonar reading cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SonarError {
    #[error("no sonar covers bearing {0:.3} rad")]
    NotCovered(f64),
    #[error("sonar {index} does not exist (the array has {count})")]
    NoSuchSonar { index: usize, count: usize },
    #[error("range {0} m is outside the sonar's limits or not finite")]
    OutOfRange(f64),
}

impl SonarArraySpec {
    /// The paper's member array: eight head sonars spread evenly over 120° and two tail sonars (covering ±15° astern), cones
    /// of ±(120°/16) so that the head fan is covered without gaps; 0.15–7 m; σ = 1 % of range.
    pub fn paper_ring(body_radius_m: f64) -> Self {
        let half = (120f64 / 16.0).to_radians();
        let mut sonars: Vec<Pose2> = (0..8)
            .map(|i| {
                let a = (-60.0 + 120.0 / 16.0 + i as f64 * 120.0 / 8.0f64).to_radians();
                Pose2::new(body_radius_m * a.cos(), body_radius_m * a.sin(), a)
            })
            .collect();
        for a in [172.5f64, -172.5] {
            let a = a.to_radians();
            sonars.push(Pose2::new(body_radius_m * a.cos(), body_radius_m * a.sin(), a));
        }
        Self {
            sonars,
            cone_half_angle_rad: half,
            min_range_m: 0.15,
            max_range_m: 7.0,
            range_sigma_fraction: 0.01,
        }
    }

    /// The sonar whose cone contains `bearing_rad` (robot frame) most centrally.
    pub fn sonar_facing(&self, bearing_rad: f64) -> Result<usize, SonarError> {
        self.sonars
            .iter()
            .enumerate()
            .map(|(i, s)| (i, wrap_angle(bearing_rad - s.heading_rad).abs()))
            .filter(|(_, off)| *off <= self.cone_half_angle_rad)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
            .ok_or(SonarError::NotCovered(bearing_rad))
    }

    pub fn is_valid_range(&self, range_m: f64) -> bool {
        range_m.is_finite() && range_m >= self.min_range_m && range_m <= self.max_range_m
    }

    /// The echo point of sonar `index` at `range_m` for a target known to be at `bearing_rad`
    /// (robot frame): the sonar measures from its own position, and the camera says where in the
    /// cone the target is.
    pub fn echo_point(
        &self,
        index: usize,
        range_m: f64,
        bearing_rad: f64,
    ) -> Result<Point2<f64>, SonarError> {
        let mount =
            self.sonars.get(index).ok_or(SonarError::NoSuchSonar { index, count: self.sonars.len() })?;
        if !self.is_valid_range(range_m) {
            return Err(SonarError::OutOfRange(range_m));
        }
        Ok(Point2::new(mount.x_m + range_m * bearing_rad.cos(), mount.y_m + range_m * bearing_rad.sin()))
    }

    /// Range σ at a range.
    pub fn range_sigma_m(&self, range_m: f64) -> f64 {
        self.range_sigma_fraction * range_m
    }
}

/// What one sonar of the array reported in a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SonarReading {
    /// Not read in this sample: a real ring fires a few sonars at a time, and a robot reports
    /// only those that fired. Whatever the sonar read before still stands.
    NotRead,
    /// Fired, and no echo came back within its range.
    NoEcho,
    /// Fired, and the nearest echo was this far (m).
    Echo(f64),
}

impl SonarReading {
    /// An echo's range or no echo (for a sonar that fired).
    pub fn fired(range_m: Option<f64>) -> Self {
        range_m.map_or(SonarReading::NoEcho, SonarReading::Echo)
    }

    pub fn range_m(self) -> Option<f64> {
        match self {
            SonarReading::Echo(r) => Some(r),
            _ => None,
        }
    }
}

/// Each sonar's latest reading, kept across samples that report only the sonars that fired.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LatestSonar {
    /// Per sonar: when it last fired (the sample's stamp) and its echo's range.
    readings: Vec<Option<(i64, Option<f64>)>>,
}

impl LatestSonar {
    /// Takes in a sample's readings (in the array's order) stamped `stamp_ns`.
    pub fn note(&mut self, stamp_ns: i64, readings: &[SonarReading]) {
        if self.readings.len() < readings.len() {
            self.readings.resize(readings.len(), None);
        }
        for (slot, reading) in self.readings.iter_mut().zip(readings) {
            if *reading != SonarReading::NotRead {
                *slot = Some((stamp_ns, reading.range_m()));
            }
        }
    }

    /// Sonar `i`'s latest reading: when, and its echo's range (`None`: it fired and heard none).
    /// `None` when it never fired.
    pub fn latest(&self, i: usize) -> Option<(i64, Option<f64>)> {
        *self.readings.get(i)?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sonar_that_did_not_fire_keeps_its_last_reading() {
        use SonarReading::{Echo, NoEcho, NotRead};
        let mut m = LatestSonar::default();
        assert_eq!(m.latest(0), None);
        m.note(100, &[Echo(1.5), NotRead, NoEcho]);
        m.note(200, &[NotRead, Echo(0.8), NotRead]);
        assert_eq!(m.latest(0), Some((100, Some(1.5))), "not read at 200: the 1.5 m of 100 stands");
        assert_eq!(m.latest(1), Some((200, Some(0.8))));
        assert_eq!(m.latest(2), Some((100, None)), "fired and heard nothing");
        m.note(300, &[NoEcho, NotRead, NotRead]);
        assert_eq!(m.latest(0), Some((300, None)), "a newer no-echo replaces the echo");
        assert_eq!(m.latest(7), None);
    }
    use approx::assert_abs_diff_eq;

    #[test]
    fn paper_ring_layout() {
        let spec = SonarArraySpec::paper_ring(0.15);
        assert_eq!(spec.sonars.len(), 10);
        let front = spec.sonars.iter().filter(|s| s.heading_rad.abs() < std::f64::consts::FRAC_PI_2).count();
        assert_eq!(front, 8);
        // The head fan covers ±60° without gaps; 90° to the side is not covered.
        // Head sonar i points at −52.5° + 15°·i: a bearing is served by the sonar whose 15° slice of
        // −60°…60° holds it, and one on the line between two slices by one of those two.
        for deg in -60i32..=60 {
            let got = spec.sonar_facing((deg as f64).to_radians()).unwrap();
            let slice = ((deg + 60) / 15).min(7) as usize;
            if (deg + 60) % 15 == 0 && deg > -60 && deg < 60 {
                assert!(got == slice - 1 || got == slice, "{deg}°: sonar {got}");
            } else {
                assert_eq!(got, slice, "{deg}°");
            }
        }
        // Cones of ±20° overlap: the most central sonar serves, the same slices, out to ±72.5°.
        let wide = SonarArraySpec { cone_half_angle_rad: 20f64.to_radians(), ..spec.clone() };
        for deg in (-72i32..=72).filter(|d| (d + 60) % 15 != 0) {
            let slice = ((deg + 60).div_euclid(15)).clamp(0, 7) as usize;
            assert_eq!(wide.sonar_facing((deg as f64).to_radians()).unwrap(), slice, "{deg}° in ±20° cones");
        }
        assert_eq!(spec.sonar_facing(-60f64.to_radians()).unwrap(), 0);
        assert_eq!(spec.sonar_facing(60f64.to_radians()).unwrap(), 7);
        assert!(matches!(spec.sonar_facing(90f64.to_radians()), Err(SonarError::NotCovered(_))));
        // Astern: the tail pair at ±172.5°.
        assert_eq!(spec.sonar_facing(175f64.to_radians()).unwrap(), 8);
        assert_eq!(spec.sonar_facing(-175f64.to_radians()).unwrap(), 9);
        assert!(matches!(spec.sonar_facing(std::f64::consts::PI).unwrap(), 8 | 9));
        assert_eq!(spec.sonar_facing(0.01).unwrap(), 4);
    }

    #[test]
    fn echo_point_from_the_sonar_position() {
        let spec = SonarArraySpec::paper_ring(0.15);
        let i = spec.sonar_facing(0.0).unwrap();
        let p = spec.echo_point(i, 2.0, 0.0).unwrap();
        let m = spec.sonars[i];
        assert_abs_diff_eq!(p.x, m.x_m + 2.0, epsilon = 1e-12);
        assert_eq!(spec.echo_point(i, 0.05, 0.0), Err(SonarError::OutOfRange(0.05)));
        assert!(spec.echo_point(i, f64::NAN, 0.0).is_err());
        assert_eq!(spec.echo_point(42, 1.0, 0.0), Err(SonarError::NoSuchSonar { index: 42, count: 10 }));
        assert_abs_diff_eq!(spec.range_sigma_m(5.0), 0.05);
    }
}
