//! The proprioceptive Kalman filter of §III.B: fuses the odometer's wheel speeds with the gyro's
//! yaw rate and yields the arc input (ΔD, Δθ) of eq. (5) for each time step.
//!
//! State `X = [v_L, v_R, ω_g]ᵀ` (m/s, m/s, rad/s); transition (from the paper's ref. 12)
//!
//! ```text
//!     ⎡    1          0      0 ⎤
//! A = ⎢    0          1      0 ⎥ ,   Z = H X + v,  H = I
//!     ⎣ −1/(βD_RL)  1/(βD_RL) 0 ⎦
//! ```
//!
//! so the predicted yaw rate is the wheel-speed difference over the effective wheel base βD_RL (β is
//! the revision coefficient that absorbs skid, large on a four-wheel skid-steer Pioneer 3-AT), and the
//! gyro measurement then corrects it.

use nalgebra::{Matrix2x3, Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use super::belief::symmetrize;
use super::motion::{ArcInput, NoisyArcInput};

/// Fixed parameters of one robot's proprioceptive filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProprioParams {
    /// D_RL, the distance between the left and right wheels.
    pub wheel_base_m: f64,
    /// β, the revision coefficient (1 for an ideal differential drive).
    pub beta: f64,
    /// Process noise: how much a wheel speed can change per second, as a random walk (m/s per √s).
    pub wheel_speed_walk: f64,
    /// Process noise on the yaw rate beyond what the wheels predict (rad/s per √s).
    pub yaw_rate_walk: f64,
    /// Odometer wheel-speed noise σ (m/s).
    pub wheel_speed_sigma_mps: f64,
    /// Gyro yaw-rate noise σ (rad/s).
    pub gyro_sigma_rad_s: f64,
    /// How long an error of the fused speeds persists (s): the step's motion noise is a density,
    /// see [`ProprioFilter::step`].
    pub error_correlation_s: f64,
}

/// One proprioceptive sample set for a step. A sensor without a fresh sample is `None`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ProprioMeasurement {
    /// Wheel speeds (left, right) from the odometer.
    pub wheel_speeds_mps: Option<(f64, f64)>,
    /// Yaw rate from the gyro.
    pub yaw_rate_rad_s: Option<f64>,
}

/// Why a proprioceptive step was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ProprioError {
    #[error("time step must be positive and finite, got {0} s")]
    BadStep(f64),
    #[error("proprioceptive sample is not finite")]
    NotFinite,
    #[error("innovation covariance is not positive definite")]
    Singular,
}

/// The filter: state and covariance of `[v_L, v_R, ω_g]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ProprioFilter {
    params: ProprioParams,
    state: Vector3<f64>,
    cov: Matrix3<f64>,
}

impl ProprioFilter {
    /// Starts at rest with the given uncertainty of the initial speeds.
    pub fn new(params: ProprioParams, initial_sigma_mps: f64) -> Self {
        let var = initial_sigma_mps * initial_sigma_mps;
        let yaw_var = var / (params.beta * params.wheel_base_m).powi(2);
        Self {
            params,
            state: Vector3::zeros(),
            cov: Matrix3::from_diagonal(&Vector3::new(var, var, yaw_var)),
        }
    }

    pub fn params(&self) -> &ProprioParams {
        &self.params
    }

    /// Fused `[v_L, v_R, ω_g]`.
    pub fn state(&self) -> Vector3<f64> {
        self.state
    }

    pub fn cov(&self) -> Matrix3<f64> {
        self.cov
    }

    /// The transition matrix A of §III.B.
    pub fn transition(&self) -> Matrix3<f64> {
        let k = 1.0 / (self.params.beta * self.params.wheel_base_m);
        Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -k, k, 0.0)
    }

    /// Predicts over `dt_s`, fuses whatever samples there are, and returns the arc input
    /// (ΔD, Δθ) travelled during the step with its covariance.
    ///
    /// The step's motion uses the fused speeds at its end (the samples are the speeds over
    /// the step, as odometers report them). Its noise is a density: with P the fused speeds'
    /// covariance and T the time an error of them persists, a step of `dt` gets `J P Jᵀ · dt · T`
    /// (J: ΔD = (v_L + v_R)/2 and Δθ = ω_g per second), so a second of motion gets `J P Jᵀ · T`
    /// at any sample rate. (Propagating `dt²·P` per step, as if each step's speed error were new,
    /// gave a 50 Hz odometer a fifth of the motion noise of the same sensor at 10 Hz.)
    pub fn step(&mut self, dt_s: f64, z: &ProprioMeasurement) -> Result<NoisyArcInput, ProprioError> {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return Err(ProprioError::BadStep(dt_s));
        }
        let finite_wheels = z.wheel_speeds_mps.is_none_or(|(l, r)| l.is_finite() && r.is_finite());
        if !finite_wheels || !z.yaw_rate_rad_s.is_none_or(f64::is_finite) {
            return Err(ProprioError::NotFinite);
        }
        let a = self.transition();
        let p = &self.params;
        let q = Matrix3::from_diagonal(&Vector3::new(
            p.wheel_speed_walk.powi(2) * dt_s,
            p.wheel_speed_walk.powi(2) * dt_s,
            p.yaw_rate_walk.powi(2) * dt_s,
        ));
        let mut x = a * self.state;
        let mut cov = symmetrize(&(a * self.cov * a.transpose() + q));
        let wheel_var = p.wheel_speed_sigma_mps.powi(2);
        let gyro_var = p.gyro_sigma_rad_s.powi(2);
        match (z.wheel_speeds_mps, z.yaw_rate_rad_s) {
            (Some((l, r)), Some(w)) => {
                let h = Matrix3::identity();
                let noise = Matrix3::from_diagonal(&Vector3::new(wheel_var, wheel_var, gyro_var));
                kf_update(&mut x, &mut cov, &Vector3::new(l, r, w), &h, &noise)?;
            }
            (Some((l, r)), None) => {
                let h = Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
                let noise = nalgebra::Matrix2::from_diagonal(&nalgebra::Vector2::new(wheel_var, wheel_var));
                kf_update(&mut x, &mut cov, &nalgebra::Vector2::new(l, r), &h, &noise)?;
            }
            (None, Some(w)) => {
                let h = SMatrix::<f64, 1, 3>::new(0.0, 0.0, 1.0);
                let noise = SMatrix::<f64, 1, 1>::new(gyro_var);
                kf_update(&mut x, &mut cov, &SVector::<f64, 1>::new(w), &h, &noise)?;
            }
            (None, None) => {}
        }
        self.state = x;
        self.cov = cov;
        // ΔD = dt·(v_L + v_R)/2, Δθ = dt·ω_g; the noise as a density (see above).
        let j = Matrix2x3::new(0.5, 0.5, 0.0, 0.0, 0.0, 1.0);
        Ok(NoisyArcInput {
            input: ArcInput { distance_m: 0.5 * dt_s * (x.x + x.y), turn_rad: dt_s * x.z },
            cov: symmetrize(&(j * cov * j.transpose() * (dt_s * p.error_correlation_s))),
        })
    }
}

/// Linear Kalman update in Joseph form.
fn kf_update<const M: usize>(
    x: &mut Vector3<f64>,
    cov: &mut Matrix3<f64>,
    z: &SVector<f64, M>,
    h: &SMatrix<f64, M, 3>,
    r: &SMatrix<f64, M, M>,
) -> Result<(), ProprioError> {
    let s = symmetrize(&(h * *cov * h.transpose() + r));
    let chol = s.cholesky().ok_or(ProprioError::Singular)?;
    let k = chol.solve(&(h * *cov)).transpose();
    *x += k * (z - h * *x);
    let i_kh = Matrix3::identity() - k * h;
    *cov = symmetrize(&(i_kh * *cov * i_kh.transpose() + k * r * k.transpose()));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::belief::is_symmetric_psd;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;

    fn params() -> ProprioParams {
        ProprioParams {
            wheel_base_m: 0.28,
            beta: 1.0,
            wheel_speed_walk: 0.5,
            yaw_rate_walk: 0.5,
            wheel_speed_sigma_mps: 0.01,
            gyro_sigma_rad_s: 0.01,
            error_correlation_s: 0.1,
        }
    }

    #[test]
    fn motion_noise_per_second_is_the_same_at_any_sample_rate() {
        // One second at 0.3 m/s straight, sampled at 10 Hz and at 50 Hz by the same sensors.
        let second = |rate_hz: f64| {
            let mut f = ProprioFilter::new(params(), 0.01);
            let dt = 1.0 / rate_hz;
            let z = ProprioMeasurement { wheel_speeds_mps: Some((0.3, 0.3)), yaw_rate_rad_s: Some(0.0) };
            // (settle first: the speeds' covariance reaches its steady state)
            for _ in 0..(rate_hz as usize) {
                f.step(dt, &z).unwrap();
            }
            (0..(rate_hz as usize)).map(|_| f.step(dt, &z).unwrap().cov).sum::<nalgebra::Matrix2<f64>>()
        };
        let (slow, fast) = (second(10.0), second(50.0));
        // By hand: the speeds track their measurements (q·dt ≫ σ²), so P ≈ σ² = 1e-4 per wheel
        // and ΔD's variance per second ≈ ½·σ²·T = 5e-6 m², Δθ's ≈ σ_g²·T = 1e-5 rad².
        for m in [slow, fast] {
            assert!((m[(0, 0)] - 5e-6).abs() < 0.03 * 5e-6, "{m}");
            assert!((m[(1, 1)] - 1e-5).abs() < 0.03 * 1e-5, "{m}");
        }
        assert!((fast[(0, 0)] / slow[(0, 0)] - 1.0).abs() < 0.03, "{slow} vs {fast}");
    }

    #[test]
    fn transition_matches_the_paper() {
        let f = ProprioFilter::new(ProprioParams { beta: 2.0, wheel_base_m: 0.5, ..params() }, 0.1);
        let a = f.transition();
        assert_abs_diff_eq!(a, Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 1.0, 0.0), epsilon = 1e-15);
    }

    #[test]
    fn the_effective_wheel_base_is_beta_times_d() {
        // β 1.5, D 0.4: βD = 0.6 (βD = 1 would not tell βD from 1/(βD), nor β from 1/β).
        let p = ProprioParams { beta: 1.5, wheel_base_m: 0.4, ..params() };
        let f = ProprioFilter::new(p, 0.1);
        let k = 1.0 / 0.6;
        assert_abs_diff_eq!(
            f.transition(),
            Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -k, k, 0.0),
            epsilon = 1e-12
        );
        // The initial yaw-rate variance is the wheel-speed variance over (βD)²: 0.01 / 0.36.
        assert_abs_diff_eq!(
            f.cov(),
            Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.01 / 0.36)),
            epsilon = 1e-15
        );
        // Wheels only (left 0.2, right 0.32 m/s): the yaw rate is all prediction, (0.32 − 0.2)/0.6
        // = 0.2 rad/s (βD would give 0.072, D/β 0.45, β/D 0.032), so a 10 ms step turns 2 mrad
        // and travels 10 ms · 0.26 m/s = 2.6 mm.
        let mut f = ProprioFilter::new(p, 0.1);
        let z = ProprioMeasurement { wheel_speeds_mps: Some((0.2, 0.32)), yaw_rate_rad_s: None };
        let mut last = None;
        for _ in 0..300 {
            last = Some(f.step(0.01, &z).unwrap());
        }
        let u = last.unwrap();
        assert_abs_diff_eq!(f.state(), Vector3::new(0.2, 0.32, 0.2), epsilon = 1e-6);
        assert_abs_diff_eq!(u.input.turn_rad, 0.002, epsilon = 1e-8);
        assert_abs_diff_eq!(u.input.distance_m, 0.0026, epsilon = 1e-8);
    }

    #[test]
    fn consistent_sensors_converge_to_the_true_motion() {
        // Left 0.2, right 0.3 m/s on a 0.28 m base: ω = 0.1/0.28 rad/s. Both sensors agree.
        let mut f = ProprioFilter::new(params(), 0.1);
        let w = 0.1 / 0.28;
        let z = ProprioMeasurement { wheel_speeds_mps: Some((0.2, 0.3)), yaw_rate_rad_s: Some(w) };
        let mut last = None;
        for _ in 0..200 {
            last = Some(f.step(0.01, &z).unwrap());
        }
        let u = last.unwrap();
        assert_abs_diff_eq!(u.input.distance_m, 0.0025, epsilon = 1e-6);
        assert_abs_diff_eq!(u.input.turn_rad, w * 0.01, epsilon = 1e-6);
        assert!(is_symmetric_psd(&u.cov));
    }

    #[test]
    fn gyro_and_wheels_are_weighted_by_their_noise() {
        // Wheels say ω = 0.5 rad/s, gyro says 0.3. With a far better gyro the fused rate sits near 0.3.
        let mut f = ProprioFilter::new(
            ProprioParams { gyro_sigma_rad_s: 0.001, wheel_speed_sigma_mps: 0.05, ..params() },
            0.1,
        );
        let z =
            ProprioMeasurement { wheel_speeds_mps: Some((0.1, 0.1 + 0.5 * 0.28)), yaw_rate_rad_s: Some(0.3) };
        for _ in 0..100 {
            f.step(0.02, &z).unwrap();
        }
        assert!((f.state().z - 0.3).abs() < 0.01, "fused yaw rate {}", f.state().z);
        // And the other way round.
        let mut g = ProprioFilter::new(
            ProprioParams { gyro_sigma_rad_s: 1.0, wheel_speed_sigma_mps: 0.001, ..params() },
            0.1,
        );
        for _ in 0..100 {
            g.step(0.02, &z).unwrap();
        }
        assert!((g.state().z - 0.5).abs() < 0.02, "fused yaw rate {}", g.state().z);
    }

    #[test]
    fn missing_samples_only_predict_and_grow_uncertainty() {
        // Worked by hand: D 0.28, β 1 (k = 1/0.28), initial σ 0.1 (var 0.01), walks 0.5 (Q = 0.025
        // per 0.1 s on each diagonal entry), σ 0.01 on every sensor.
        let k2 = 1.0 / (0.28 * 0.28);
        let mut f = ProprioFilter::new(params(), 0.1);
        assert_abs_diff_eq!(f.cov().trace(), 0.02 + 0.01 * k2, epsilon = 1e-12);
        // No sample: P = A P₀ Aᵀ + Q, with P_zz = k²(0.01 + 0.01) + 0.025; the state stays at rest.
        let u = f.step(0.1, &ProprioMeasurement::default()).unwrap();
        assert_eq!(f.state(), Vector3::zeros());
        assert_eq!((u.input.distance_m, u.input.turn_rad), (0.0, 0.0));
        assert_abs_diff_eq!(f.cov().trace(), 0.035 * 2.0 + 0.02 * k2 + 0.025, epsilon = 1e-12);
        assert_abs_diff_eq!(f.cov()[(2, 0)], -0.01 / 0.28, epsilon = 1e-12);
        // The gyro alone (0.1 rad/s): predicted P_zz = k²(0.035 + 0.035) + 0.025 and P_zL = −P_zR =
        // −k·0.035; the scalar update pulls ω to 0.1·P_zz/(P_zz + 10⁻⁴) and the wheels apart by
        // ∓0.1·(k·0.035)/(P_zz + 10⁻⁴), so the step turns and does not travel.
        let pzz = 0.07 * k2 + 0.025;
        let s = pzz + 1e-4;
        let u =
            f.step(0.1, &ProprioMeasurement { wheel_speeds_mps: None, yaw_rate_rad_s: Some(0.1) }).unwrap();
        let wheel = 0.1 * 0.035 / 0.28 / s;
        assert_abs_diff_eq!(f.state(), Vector3::new(-wheel, wheel, 0.1 * pzz / s), epsilon = 1e-12);
        assert_abs_diff_eq!(u.input.turn_rad, 0.01 * pzz / s, epsilon = 1e-12);
        assert_abs_diff_eq!(u.input.distance_m, 0.0, epsilon = 1e-15);
        // The wheels alone (0.1, 0.1 m/s, σ 0.01 against a prior σ ≈ 0.25): both speeds land within
        // 0.3 % of 0.1, so the step travels 0.1 s · 0.1 m/s = 10 mm.
        let u = f
            .step(0.1, &ProprioMeasurement { wheel_speeds_mps: Some((0.1, 0.1)), yaw_rate_rad_s: None })
            .unwrap();
        assert_abs_diff_eq!(f.state().x, 0.1, epsilon = 3e-4);
        assert_abs_diff_eq!(f.state().y, 0.1, epsilon = 3e-4);
        assert_abs_diff_eq!(u.input.distance_m, 0.01, epsilon = 3e-5);
    }

    #[test]
    fn bad_input_is_refused_and_leaves_the_state_alone() {
        let mut f = ProprioFilter::new(params(), 0.1);
        let before = f.clone();
        assert_eq!(f.step(0.0, &ProprioMeasurement::default()), Err(ProprioError::BadStep(0.0)));
        assert!(matches!(f.step(f64::NAN, &ProprioMeasurement::default()), Err(ProprioError::BadStep(_))));
        let nan = ProprioMeasurement { wheel_speeds_mps: Some((f64::NAN, 0.0)), yaw_rate_rad_s: None };
        assert_eq!(f.step(0.01, &nan), Err(ProprioError::NotFinite));
        let inf = ProprioMeasurement { wheel_speeds_mps: None, yaw_rate_rad_s: Some(f64::INFINITY) };
        assert_eq!(f.step(0.01, &inf), Err(ProprioError::NotFinite));
        assert_eq!(f, before);
    }

    proptest! {
        #[test]
        fn covariance_stays_psd(l in -0.6..0.6f64, r in -0.6..0.6f64, w in -2.0..2.0f64, dt in 1e-3..0.5f64, n in 1usize..50) {
            let mut f = ProprioFilter::new(params(), 0.1);
            for i in 0..n {
                let z = ProprioMeasurement {
                    wheel_speeds_mps: (i % 3 != 0).then_some((l, r)),
                    yaw_rate_rad_s: (i % 2 == 0).then_some(w),
                };
                let u = f.step(dt, &z).unwrap();
                prop_assert!(is_symmetric_psd(&u.cov));
                prop_assert!(is_symmetric_psd(&f.cov()));
            }
        }
    }
}
