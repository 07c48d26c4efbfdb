//! χ² quantiles for innovation gating (1 to 3 degrees of freedom, the sizes our observations have).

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
    fn gates_lookup() {
        let g = Gates::new(0.99).unwrap();
        assert!(g.threshold(1) < g.threshold(2) && g.threshold(2) < g.threshold(3));
        assert_eq!(g.threshold(0), f64::INFINITY);
        assert_eq!(Gates::open().threshold(2), f64::INFINITY);
    }
}
