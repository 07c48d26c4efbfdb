//! χ² quantiles for innovation gating (1 to 3 degrees of freedom, the sizes our observations have),
//! and the bands a consistent filter's NEES falls in.

/// CDF of the χ² distribution with `dof` ∈ {1, 2, 3} degrees of freedom, in closed form.
fn chi2_cdf(x: f64, dof: usize) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let half = x / 2.0;
    match dof {
        1 => libm::erf(half.sqrt()),
        2 => 1.0 - (-half).exp(),
        _ => libm::erf(half.sqrt()) - (2.0 * x / std::f64::consts::PI).sqrt() * (-half).exp(),
    }
}

/// Errors for a gate request the model cannot compute.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GateError {
    #[error("gate probability must be in (0, 1), got {0}")]
    Probability(f64),
    #[error("χ² gates are available for 1 to 3 degrees of freedom, not {0}")]
    Dof(usize),
}

/// The χ² quantile: the Mahalanobis distance² below which an innovation of `dof` dimensions falls
/// with probability `p`. Gating keeps innovations whose NIS is below this.
pub fn chi2_quantile(p: f64, dof: usize) -> Result<f64, GateError> {
    if !(p > 0.0 && p < 1.0) {
        return Err(GateError::Probability(p));
    }
    if !(1..=3).contains(&dof) {
        return Err(GateError::Dof(dof));
    }
    // The CDF is monotone: bisection to full precision in < 100 steps.
    let (mut lo, mut hi) = (0.0, 1.0);
    while chi2_cdf(hi, dof) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 * hi {
            break;
        }
    }
    Ok(0.5 * (lo + hi))
}

/// z of the standard normal for a two-sided 95 % band.
const Z_95: f64 = 1.959_964;

/// The 95 % band of the mean of `samples` independent χ²(`dof`) values: where the mean NEES of a
/// consistent filter falls, `[χ²_0.025(N·dof), χ²_0.975(N·dof)] / N`, by the Wilson–Hilferty
/// approximation `χ²_q(k) ≈ k(1 − 2/(9k) + z_q·√(2/(9k)))³` (within 0.1 % of the table from k = 30
/// on; its lower end is rough for a handful of values). Samples along one run are correlated, so for them the honest band is wider: this is the
/// band of the number of samples, as the reports state. `None` without samples.
pub fn mean_band_95(dof: usize, samples: usize) -> Option<(f64, f64)> {
    if dof == 0 || samples == 0 {
        return None;
    }
    let k = (dof * samples) as f64;
    let q = |z: f64| k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3) / samples as f64;
    Some((q(-Z_95), q(Z_95)))
}

/// The probability that a consistent 2-D position error lies inside the `k`σ ellipse of its
/// covariance (position NEES ≤ k²): `1 − exp(−k²/2)`; 86.5 % for the dashboard's 2σ ellipse.
pub fn ellipse_probability(k_sigma: f64) -> f64 {
    1.0 - (-0.5 * k_sigma * k_sigma).exp()
}

/// Precomputed gates for 1, 2 and 3 degrees of freedom at one probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gates {
    thresholds: [f64; 3],
}

impl Gates {
    pub fn new(probability: f64) -> Result<Self, GateError> {
        Ok(Self {
            thresholds: [
                chi2_quantile(probability, 1)?,
                chi2_quantile(probability, 2)?,
                chi2_quantile(probability, 3)?,
            ],
        })
    }

    /// No gating at all (every innovation passes).
    pub fn open() -> Self {
        Self { thresholds: [f64::INFINITY; 3] }
    }

    /// The NIS threshold for an observation of `dof` dimensions (∞ beyond 3: not gated).
    pub fn threshold(&self, dof: usize) -> f64 {
        dof.checked_sub(1).and_then(|i| self.thresholds.get(i)).copied().unwrap_or(f64::INFINITY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn matches_tables() {
        // Standard χ² table values.
        assert_abs_diff_eq!(chi2_quantile(0.95, 1).unwrap(), 3.841459, epsilon = 1e-5);
        assert_abs_diff_eq!(chi2_quantile(0.99, 1).unwrap(), 6.634897, epsilon = 1e-5);
        assert_abs_diff_eq!(chi2_quantile(0.95, 2).unwrap(), 5.991465, epsilon = 1e-5);
        assert_abs_diff_eq!(chi2_quantile(0.99, 2).unwrap(), 9.210340, epsilon = 1e-5);
        assert_abs_diff_eq!(chi2_quantile(0.95, 3).unwrap(), 7.814728, epsilon = 1e-5);
        assert_abs_diff_eq!(chi2_quantile(0.995, 3).unwrap(), 12.838156, epsilon = 1e-5);
        assert_abs_diff_eq!(chi2_quantile(0.999, 3).unwrap(), 16.266236, epsilon = 1e-5);
        assert_eq!(chi2_quantile(1.0, 2), Err(GateError::Probability(1.0)));
        assert_eq!(chi2_quantile(0.9, 4), Err(GateError::Dof(4)));
    }

    #[test]
    fn band_of_the_mean_nees() {
        // Ten samples of 3 dof: the χ² table's 2.5 % and 97.5 % points of 30 dof (16.791, 46.979)
        // over ten.
        let (lo, hi) = mean_band_95(3, 10).unwrap();
        assert_abs_diff_eq!(lo, 1.6791, epsilon = 0.002);
        assert_abs_diff_eq!(hi, 4.6979, epsilon = 0.002);
        // Many: 3 ± 1.96·√(6/N) to first order (the mean of N χ²(3) has variance 6/N).
        let (lo, hi) = mean_band_95(3, 1000).unwrap();
        let half = Z_95 * (6.0f64 / 1000.0).sqrt();
        assert_abs_diff_eq!(lo, 3.0 - half, epsilon = 0.01);
        assert_abs_diff_eq!(hi, 3.0 + half, epsilon = 0.01);
        assert_eq!(mean_band_95(3, 0), None);
        // 2σ: the dashboard's ellipse holds a consistent error 86.5 % of the time; 2.45σ 95 %.
        assert_abs_diff_eq!(ellipse_probability(2.0), 0.864_665, epsilon = 1e-6);
        assert_abs_diff_eq!(
            ellipse_probability(chi2_quantile(0.95, 2).unwrap().sqrt()),
            0.95,
            epsilon = 1e-9
        );
    }

    #[test]
    fn gates_lookup() {
        let g = Gates::new(0.99).unwrap();
        assert!(g.threshold(1) < g.threshold(2) && g.threshold(2) < g.threshold(3));
        assert_eq!(g.threshold(0), f64::INFINITY);
        assert_eq!(Gates::open().threshold(2), f64::INFINITY);
    }
}
