//! A Gaussian belief over a robot's pose `X = [x, y, θ]ᵀ`: mean and covariance, plus the
//! covariance checks every filter step relies on.

use nalgebra::{Matrix3, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::pose::Pose2;

/// Mean and covariance of a pose estimate (the EKF state of §III.C).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Belief {
    pub mean: Vector3<f64>,
    pub cov: Matrix3<f64>,
}

impl Belief {
    pub fn new(pose: Pose2, cov: Matrix3<f64>) -> Self {
        Self { mean: pose.to_vector(), cov: symmetrize(&cov) }
    }

    pub fn pose(&self) -> Pose2 {
        Pose2::from_vector(&self.mean)
    }

    /// The 2×2 position block of the covariance (what the dashboard draws as an ellipse).
    pub fn position_cov(&self) -> nalgebra::Matrix2<f64> {
        self.cov.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// The position's worst-direction σ: the longest 1σ semi-axis of its ellipse.
    pub fn position_sigma_m(&self) -> f64 {
        position_ellipse(&self.position_cov()).semi_major_m
    }

    /// Normalized estimation error squared against a true pose (heading difference wrapped).
    /// `None` if the covariance is not invertible.
    pub fn nees(&self, truth: &Pose2) -> Option<f64> {
        let mut e = self.mean - truth.to_vector();
        e.z = wrap_angle(e.z);
        let inv = self.cov.cholesky()?.inverse();
        Some((e.transpose() * inv * e)[(0, 0)])
    }

    /// Whether the true position lies inside the `k_sigma` ellipse of the position covariance
    /// (the dashboard draws 2σ); false if the covariance is not invertible.
    pub fn holds(&self, truth: &Pose2, k_sigma: f64) -> bool {
        self.position_nees(truth).is_some_and(|n| n <= k_sigma * k_sigma)
    }

    /// NEES of the position only (2 degrees of freedom), for estimators whose heading is not scored.
    pub fn position_nees(&self, truth: &Pose2) -> Option<f64> {
        let e = self.mean.xy() - truth.to_vector().xy();
        let inv = self.position_cov().cholesky()?.inverse();
        Some((e.transpose() * inv * e)[(0, 0)])
    }
}

/// The 1σ ellipse of a 2×2 position covariance: semi-axes and the major axis's direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ellipse {
    pub semi_major_m: f64,
    pub semi_minor_m: f64,
    /// Angle of the major axis from the world x axis, in (−π/2, π/2].
    pub orientation_rad: f64,
}

/// Eigen-decomposition of a symmetric 2×2 covariance in closed form: λ = m ± √(((a−d)/2)² + b²)
/// with m = (a+d)/2, major axis at ½·atan2(2b, a−d). Negative rounding residue counts as zero.
pub fn position_ellipse(cov: &nalgebra::Matrix2<f64>) -> Ellipse {
    let (a, b, d) = (cov[(0, 0)], 0.5 * (cov[(0, 1)] + cov[(1, 0)]), cov[(1, 1)]);
    let mid = 0.5 * (a + d);
    let r = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    Ellipse {
        semi_major_m: (mid + r).max(0.0).sqrt(),
        semi_minor_m: (mid - r).max(0.0).sqrt(),
        orientation_rad: 0.5 * libm::atan2(2.0 * b, a - d),
    }
}

/// `(M + Mᵀ)/2`: removes the asymmetry that rounding leaves after products.
pub fn symmetrize<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (m + m.transpose()) * 0.5
}

/// True when `m` is symmetric (to a relative 1e-9) and positive semi-definite (smallest eigenvalue
/// not below −1e-12 relative to the largest): the check used for configured covariances and in tests.
pub fn is_symmetric_psd<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    if !m.iter().all(|v| v.is_finite()) {
        return false;
    }
    let scale = m.abs().max().max(f64::MIN_POSITIVE);
    if (m - m.transpose()).abs().max() > 1e-9 * scale {
        return false;
    }
    // Dynamic storage: the eigen decomposition of a generic fixed size needs bounds we cannot name.
    let dynamic = nalgebra::DMatrix::from_column_slice(N, N, symmetrize(m).as_slice());
    let eig = nalgebra::SymmetricEigen::new(dynamic);
    eig.eigenvalues.iter().all(|&l| l >= -1e-12 * scale)
}

/// True when `m` is symmetric (to a relative 1e-9) and positive definite: it has a Cholesky factor
/// whose every pivot (squared diagonal entry) is above 1e-12 of the largest entry — a singular
/// matrix leaves only rounding residue there. The check of an observation's noise `R`, once per
/// update, so on the fixed-size type (no eigen decomposition, no allocation).
pub fn is_symmetric_pd<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    if !m.iter().all(|v| v.is_finite()) {
        return false;
    }
    let scale = m.abs().max();
    if scale <= 0.0 || (m - m.transpose()).abs().max() > 1e-9 * scale {
        return false;
    }
    let Some(chol) = symmetrize(m).cholesky() else { return false };
    let l = chol.l_dirty();
    (0..N).all(|i| l[(i, i)] * l[(i, i)] > 1e-12 * scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn ellipse_of_a_rotated_covariance_by_hand() {
        // diag(4, 1) rotated by 30°: semi-axes 2 and 1, major axis at 30°.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let rot = nalgebra::Matrix2::new(c, -s, s, c);
        let cov = rot * nalgebra::Matrix2::new(4.0, 0.0, 0.0, 1.0) * rot.transpose();
        let e = position_ellipse(&cov);
        assert_abs_diff_eq!(e.semi_major_m, 2.0, epsilon = 1e-12);
        let mut full = Matrix3::identity() * 9.0;
        full.fixed_view_mut::<2, 2>(0, 0).copy_from(&cov);
        assert_abs_diff_eq!(Belief::new(Pose2::identity(), full).position_sigma_m(), 2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(e.semi_minor_m, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(e.orientation_rad, 30f64.to_radians(), epsilon = 1e-12);
        // A circle has no preferred axis; a degenerate one keeps its zero axis at zero.
        let circle = position_ellipse(&nalgebra::Matrix2::new(0.01, 0.0, 0.0, 0.01));
        assert_abs_diff_eq!(circle.semi_major_m, 0.1, epsilon = 1e-12);
        assert_abs_diff_eq!(circle.semi_minor_m, 0.1, epsilon = 1e-12);
        let line = position_ellipse(&nalgebra::Matrix2::new(0.0, 0.0, 0.0, 9.0));
        assert_abs_diff_eq!(line.semi_major_m, 3.0, epsilon = 1e-12);
        assert_eq!(line.semi_minor_m, 0.0);
        assert_abs_diff_eq!(line.orientation_rad.abs(), std::f64::consts::FRAC_PI_2, epsilon = 1e-12);
    }

    #[test]
    fn nees_by_hand() {
        let b =
            Belief::new(Pose2::new(1.0, 2.0, 0.1), Matrix3::from_diagonal(&Vector3::new(0.04, 0.01, 0.0025)));
        // errors 0.2, 0.1, 0.05 -> 1 + 1 + 1
        let nees = b.nees(&Pose2::new(0.8, 1.9, 0.05)).unwrap();
        assert_abs_diff_eq!(nees, 3.0, epsilon = 1e-9);
        assert_abs_diff_eq!(b.position_nees(&Pose2::new(0.8, 1.9, 0.05)).unwrap(), 2.0, epsilon = 1e-9);
        let singular = Belief::new(Pose2::identity(), Matrix3::zeros());
        assert!(singular.nees(&Pose2::identity()).is_none());
    }

    #[test]
    fn psd_check() {
        assert!(is_symmetric_psd(&Matrix3::<f64>::identity()));
        assert!(is_symmetric_psd(&Matrix3::<f64>::zeros()));
        assert!(!is_symmetric_psd(&Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0)));
        assert!(!is_symmetric_psd(&Matrix3::new(1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)));
        assert!(!is_symmetric_psd(&Matrix3::from_diagonal(&Vector3::new(1.0, f64::NAN, 1.0))));
    }

    #[test]
    fn pd_check() {
        assert!(is_symmetric_pd(&Matrix3::<f64>::identity()));
        // Tiny but well conditioned, and correlated but definite (eigenvalues 0.1 and 1.9).
        assert!(is_symmetric_pd(&(Matrix3::<f64>::identity() * 1e-12)));
        assert!(is_symmetric_pd(&nalgebra::Matrix2::new(1.0, 0.9, 0.9, 1.0)));
        // Positive diagonals, yet a negative eigenvalue (−1) or a zero one.
        assert!(!is_symmetric_pd(&nalgebra::Matrix2::new(1.0, 2.0, 2.0, 1.0)));
        assert!(!is_symmetric_pd(&nalgebra::Matrix2::new(1.0, 1.0, 1.0, 1.0)));
        assert!(!is_symmetric_pd(&Matrix3::new(2.0, 1.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.5)));
        assert!(!is_symmetric_pd(&Matrix3::<f64>::zeros()));
        assert!(!is_symmetric_pd(&Matrix3::from_diagonal(&Vector3::new(1.0, 0.0, 1.0))));
        assert!(!is_symmetric_pd(&nalgebra::Matrix2::new(1.0, 0.5, 0.0, 1.0)));
        assert!(!is_symmetric_pd(&nalgebra::Matrix1::new(f64::INFINITY)));
        // Singular but for rounding (rank 1, rotated): Cholesky may still find a tiny last pivot.
        for deg in (5..90).step_by(5) {
            let (c, s) = (f64::from(deg).to_radians().cos(), f64::from(deg).to_radians().sin());
            let rot = nalgebra::Matrix2::new(c, -s, s, c);
            let m = rot * nalgebra::Matrix2::new(0.3, 0.0, 0.0, 0.0) * rot.transpose();
            assert!(!is_symmetric_pd(&m), "{deg}°: {m}");
            assert!(is_symmetric_pd(&(m + nalgebra::Matrix2::identity() * 1e-6)), "{deg}°");
        }
    }
}
