//! The arc process model of §III.C.1, eq. (5): the pose after driving an arc of length ΔD while
//! turning by Δθ, with its analytic Jacobians. Exact and smooth through Δθ = 0.

use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector3};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::belief::{symmetrize, Belief};

/// The proprioceptive input `u_k = (ΔD_k, Δθ_k)ᵀ` of eq. (5): arc length and turning angle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ArcInput {
    pub distance_m: f64,
    pub turn_rad: f64,
}

impl ArcInput {
    /// The first `fraction` of this arc (constant curvature and speed assumed within a step):
    /// how a step is split when a delayed observation lands inside it.
    pub fn scaled(&self, fraction: f64) -> ArcInput {
        ArcInput { distance_m: self.distance_m * fraction, turn_rad: self.turn_rad * fraction }
    }
}

/// An input with its 2×2 covariance (from the proprioceptive Kalman filter).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoisyArcInput {
    pub input: ArcInput,
    pub cov: Matrix2<f64>,
}

impl NoisyArcInput {
    /// Splits into the part before and after `fraction` of the step. The covariance is split in
    /// the same proportion, as for a white-noise rate integrated over each part.
    pub fn split(&self, fraction: f64) -> (NoisyArcInput, NoisyArcInput) {
        let first = NoisyArcInput { input: self.input.scaled(fraction), cov: self.cov * fraction };
        let second =
            NoisyArcInput { input: self.input.scaled(1.0 - fraction), cov: self.cov * (1.0 - fraction) };
        (first, second)
    }
}

/// Below this |Δθ| the series forms of sin(a)/a and (1−cos a)/a are used (truncation < 1e-16).
const SERIES_BELOW_RAD: f64 = 1e-2;

/// `sin(a)/a` and its derivative, exact through a = 0.
fn sinc(a: f64) -> (f64, f64) {
    if a.abs() < SERIES_BELOW_RAD {
        let a2 = a * a;
        (1.0 - a2 / 6.0 + a2 * a2 / 120.0, -a / 3.0 + a * a2 / 30.0)
    } else {
        let (s, c) = a.sin_cos();
        (s / a, (a * c - s) / (a * a))
    }
}

/// `(1 − cos a)/a` and its derivative, exact through a = 0.
fn cosc(a: f64) -> (f64, f64) {
    if a.abs() < SERIES_BELOW_RAD {
        let a2 = a * a;
        (a / 2.0 - a * a2 / 24.0 + a * a2 * a2 / 720.0, 0.5 - a2 / 8.0 + a2 * a2 / 144.0)
    } else {
        let (s, c) = a.sin_cos();
        ((1.0 - c) / a, (a * s - (1.0 - c)) / (a * a))
    }
}

/// `f(X_k, u_k)` of eq. (5).
///
/// The paper writes `x + ΔD/Δθ·(sin(θ+Δθ) − sin θ)` (valid for |Δθ| > 0); expanding the sines
/// gives `x + ΔD·(cos θ·sin(Δθ)/Δθ − sin θ·(1−cos Δθ)/Δθ)`, which we evaluate with series near
/// zero so that the straight-line limit `x + ΔD·cos θ` is reached continuously.
pub fn arc_step(state: &Vector3<f64>, u: &ArcInput) -> Vector3<f64> {
    let (s, _) = sinc(u.turn_rad);
    let (c, _) = cosc(u.turn_rad);
    let (sin_t, cos_t) = state.z.sin_cos();
    Vector3::new(
        state.x + u.distance_m * (cos_t * s - sin_t * c),
        state.y + u.distance_m * (sin_t * s + cos_t * c),
        wrap_angle(state.z + u.turn_rad),
    )
}

/// Jacobians of eq. (5): `F = ∂f/∂X` (3×3) and `G = ∂f/∂u` (3×2).
pub fn arc_jacobians(state: &Vector3<f64>, u: &ArcInput) -> (Matrix3<f64>, Matrix3x2<f64>) {
    let (s, ds) = sinc(u.turn_rad);
    let (c, dc) = cosc(u.turn_rad);
    let (sin_t, cos_t) = state.z.sin_cos();
    let d = u.distance_m;
    let mut f = Matrix3::identity();
    f[(0, 2)] = d * (-sin_t * s - cos_t * c);
    f[(1, 2)] = d * (cos_t * s - sin_t * c);
    let g = Matrix3x2::new(
        cos_t * s - sin_t * c,
        d * (cos_t * ds - sin_t * dc),
        sin_t * s + cos_t * c,
        d * (sin_t * ds + cos_t * dc),
        0.0,
        1.0,
    );
    (f, g)
}

/// EKF prediction over one arc step: `X⁻ = f(X, u)`, `P⁻ = F P Fᵀ + G U Gᵀ + Q_add`, where U is the
/// input covariance and `Q_add` an additive process noise (unmodelled slip) for this step.
pub fn predict(belief: &Belief, u: &NoisyArcInput, q_add: &Matrix3<f64>) -> Belief {
    let (f, g) = arc_jacobians(&belief.mean, &u.input);
    Belief {
        mean: arc_step(&belief.mean, &u.input),
        cov: symmetrize(&(f * belief.cov * f.transpose() + g * u.cov * g.transpose() + q_add)),
    }
}

/// Uncertainty of a unicycle velocity input `(v, ω)` (a base that reports, or was commanded, its
/// forward and turn rate rather than wheel speeds). Each σ is that of the error the input
/// accumulates over one second of driving (a velocity error that is white on the scale of a step),
/// so the variance of a step grows with its duration; it grows with speed as well.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityNoise {
    /// σ of the forward velocity at rest (m/s) and per m/s of forward speed.
    pub v_sigma_mps: f64,
    pub v_sigma_per_mps: f64,
    /// σ of the turn rate at rest (rad/s), per rad/s of turn rate and per m/s of forward speed.
    pub w_sigma_rad_s: f64,
    pub w_sigma_per_rad_s: f64,
    pub w_sigma_per_mps: f64,
}

/// The arc input of eq. (5) for a velocity `(v, ω)` held over `dt_s`: `ΔD = v·dt`, `Δθ = ω·dt`.
pub fn velocity_input(v_mps: f64, w_rad_s: f64, dt_s: f64, noise: &VelocityNoise) -> NoisyArcInput {
    let sv = noise.v_sigma_mps + noise.v_sigma_per_mps * v_mps.abs();
    let sw =
        noise.w_sigma_rad_s + noise.w_sigma_per_rad_s * w_rad_s.abs() + noise.w_sigma_per_mps * v_mps.abs();
    NoisyArcInput {
        input: ArcInput { distance_m: v_mps * dt_s, turn_rad: w_rad_s * dt_s },
        cov: Matrix2::new(sv * sv * dt_s, 0.0, 0.0, sw * sw * dt_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::belief::is_symmetric_psd;
    use approx::assert_abs_diff_eq;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn quarter_circle_by_hand() {
        // Start at origin facing +x, drive a quarter circle of radius 2 turning left:
        // ΔD = π, Δθ = π/2 -> end at (2, 2) facing +y.
        let end = arc_step(&Vector3::zeros(), &ArcInput { distance_m: PI, turn_rad: FRAC_PI_2 });
        assert_abs_diff_eq!(end, Vector3::new(2.0, 2.0, FRAC_PI_2), epsilon = 1e-12);
        // The paper's closed form (|Δθ| > 0) gives the same.
        let (x, y, t, d, dt) = (0.3, -0.2, 0.7, 0.5, 0.4f64);
        let paper = Vector3::new(
            x + d / dt * ((t + dt).sin() - t.sin()),
            y - d / dt * ((t + dt).cos() - t.cos()),
            t + dt,
        );
        let ours = arc_step(&Vector3::new(x, y, t), &ArcInput { distance_m: d, turn_rad: dt });
        assert_abs_diff_eq!(ours, paper, epsilon = 1e-12);
    }

    #[test]
    fn velocity_input_by_hand() {
        let noise = VelocityNoise {
            v_sigma_mps: 0.01,
            v_sigma_per_mps: 0.1,
            w_sigma_rad_s: 0.02,
            w_sigma_per_rad_s: 0.2,
            w_sigma_per_mps: 0.05,
        };
        let u = velocity_input(0.2, -0.5, 0.25, &noise);
        assert_abs_diff_eq!(u.input.distance_m, 0.05, epsilon = 1e-15);
        assert_abs_diff_eq!(u.input.turn_rad, -0.125, epsilon = 1e-15);
        // σv = 0.01 + 0.1·0.2 = 0.03; σω = 0.02 + 0.2·0.5 + 0.05·0.2 = 0.13; variances × dt.
        assert_abs_diff_eq!(u.cov[(0, 0)], 0.03 * 0.03 * 0.25, epsilon = 1e-15);
        assert_abs_diff_eq!(u.cov[(1, 1)], 0.13 * 0.13 * 0.25, epsilon = 1e-15);
        assert_eq!(u.cov[(0, 1)], 0.0);
        // Two half steps carry the variance of one whole step.
        let half = velocity_input(0.2, -0.5, 0.125, &noise);
        assert_abs_diff_eq!(half.cov * 2.0, u.cov, epsilon = 1e-15);
    }

    #[test]
    fn straight_line_limit() {
        let s = Vector3::new(1.0, 1.0, 0.5);
        let end = arc_step(&s, &ArcInput { distance_m: 2.0, turn_rad: 0.0 });
        assert_abs_diff_eq!(
            end,
            Vector3::new(1.0 + 2.0 * 0.5f64.cos(), 1.0 + 2.0 * 0.5f64.sin(), 0.5),
            epsilon = 1e-15
        );
    }

    fn numeric_jacobians(x: &Vector3<f64>, u: &ArcInput) -> (Matrix3<f64>, Matrix3x2<f64>) {
        let h = 1e-6;
        let mut f = Matrix3::zeros();
        for j in 0..3 {
            let mut xp = *x;
            let mut xm = *x;
            xp[j] += h;
            xm[j] -= h;
            let mut d = arc_step(&xp, u) - arc_step(&xm, u);
            d.z = wrap_angle(d.z);
            f.set_column(j, &(d / (2.0 * h)));
        }
        let mut g = Matrix3x2::zeros();
        for j in 0..2 {
            let (mut up, mut um) = (*u, *u);
            if j == 0 {
                up.distance_m += h;
                um.distance_m -= h;
            } else {
                up.turn_rad += h;
                um.turn_rad -= h;
            }
            let mut d = arc_step(x, &up) - arc_step(x, &um);
            d.z = wrap_angle(d.z);
            g.set_column(j, &(d / (2.0 * h)));
        }
        (f, g)
    }

    proptest! {
        #[test]
        fn jacobians_match_finite_differences(
            x in -10.0..10.0f64, y in -10.0..10.0f64, t in -3.1..3.1f64,
            d in -1.0..1.0f64, dt in prop_oneof![-1.0..1.0f64, -0.02..0.02f64, Just(0.0)],
        ) {
            let s = Vector3::new(x, y, t);
            let u = ArcInput { distance_m: d, turn_rad: dt };
            let (f, g) = arc_jacobians(&s, &u);
            let (fn_, gn) = numeric_jacobians(&s, &u);
            prop_assert!((f - fn_).abs().max() < 1e-7, "F {f} vs {fn_}");
            prop_assert!((g - gn).abs().max() < 1e-7, "G {g} vs {gn}");
        }

        #[test]
        fn continuous_through_zero_turn(t in -3.1..3.1f64, d in -1.0..1.0f64, eps in 1e-9..2e-2f64) {
            // Either side of the series threshold, and from both signs, the step changes smoothly.
            let s = Vector3::new(0.0, 0.0, t);
            let at = |a: f64| arc_step(&s, &ArcInput { distance_m: d, turn_rad: a });
            let jac = |a: f64| arc_jacobians(&s, &ArcInput { distance_m: d, turn_rad: a }).1;
            prop_assert!((at(eps) - at(-eps)).abs().max() <= 2.0 * eps * (1.0 + d.abs()) + 1e-15);
            prop_assert!((jac(eps) - jac(-eps)).abs().max() <= 2.0 * eps * (1.0 + d.abs()) + 1e-12);
            // Across the switch between series and closed form: a 2e-11 rad change moves the
            // result by its derivative times 2e-11, nothing more.
            let th = SERIES_BELOW_RAD;
            prop_assert!((at(th * (1.0 - 1e-9)) - at(th * (1.0 + 1e-9))).abs().max() < 1e-10);
            prop_assert!((jac(th * (1.0 - 1e-9)) - jac(th * (1.0 + 1e-9))).abs().max() < 1e-10);
        }

        #[test]
        fn prediction_keeps_covariance_psd(
            t in -3.1..3.1f64, d in -1.0..1.0f64, dt in -1.0..1.0f64,
            p in prop::array::uniform3(1e-6..1.0f64), ud in 1e-8..1e-2f64, ut in 1e-8..1e-2f64,
        ) {
            let b = Belief::new(crate::model::pose::Pose2::new(0.0, 0.0, t), Matrix3::from_diagonal(&Vector3::from(p)));
            let u = NoisyArcInput { input: ArcInput { distance_m: d, turn_rad: dt }, cov: Matrix2::new(ud, 0.0, 0.0, ut) };
            let out = predict(&b, &u, &Matrix3::zeros());
            prop_assert!(is_symmetric_psd(&out.cov));
        }

        #[test]
        fn split_step_composes_to_whole(t in -3.1..3.1f64, d in -1.0..1.0f64, dt in -1.0..1.0f64, f in 0.0..1.0f64) {
            // Constant curvature: the two parts of a split arc end where the whole arc does.
            let s = Vector3::new(0.2, -0.3, t);
            let u = NoisyArcInput { input: ArcInput { distance_m: d, turn_rad: dt }, cov: Matrix2::identity() * 1e-4 };
            let (a, b) = u.split(f);
            let two = arc_step(&arc_step(&s, &a.input), &b.input);
            let one = arc_step(&s, &u.input);
            prop_assert!((two.xy() - one.xy()).norm() < 1e-12);
            prop_assert!(wrap_angle(two.z - one.z).abs() < 1e-12);
        }
    }
}
