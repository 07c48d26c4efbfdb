//! Fusing an observation whose error may be correlated, by an unknown amount, with the estimate
//! it corrects: split covariance intersection (split CI; Julier & Uhlmann, "General decentralized
//! data fusion with covariance intersection", 2001; used for cooperative localization by Li &
//! Nashashibi, 2013). Also the EKF update itself, of which the plain update is the uncorrelated
//! case.
//!
//! **Why.** A member observed by the leader is corrected through the leader's pose estimate: the
//! observation's noise carries `J P_L Jᵀ` ([`ObservedBy`](super::observation::ObservedBy)). The
//! leader's error changes slowly, so the next reading carries nearly the same error, which the
//! member's estimate already holds from the last one. Fused as if independent, the same leader
//! error is counted again and again and the member's covariance shrinks below its true error
//! (over-confidence: NEES above its degrees of freedom). Two robots that read each other (MRCLAM's
//! colo protocol) double-count in the same way.
//!
//! **Derivation.** Split the prior's error `e = e_i + e_d` with `P = P_i + P_d`, and the
//! measurement's `v = v_i + v_d` with `R = R_i + R_d`. `e_i` (the process and input noise this
//! robot integrated, the sensor noise of readings it fused) and `v_i` (the sensor's own noise,
//! [`ObservationModel::sensor_noise`]) are independent of everything else; `e_d` and `v_d` (the
//! reference robot's error mapped into the measurement, [`ObservationModel::reference_noise`]) have
//! an unknown cross-covariance `X`. For any ω ∈ (0, 1),
//!
//! `diag(P_d/ω, R_d/(1−ω)) − [[P_d, X], [Xᵀ, R_d]] = Cov([a·e_d; −v_d/a])` with `a = √((1−ω)/ω)`,
//!
//! a covariance, hence positive semi-definite: the inflated blocks bound the joint covariance
//! whatever `X` is. The linearized posterior error `e⁺ = (I − KH)e − Kv` therefore has a covariance
//! bounded by the Joseph form over `P₁ = P_i + P_d/ω` and `R₁ = R_i + R_d/(1−ω)`, for any gain `K`;
//! the Kalman gain of `(P₁, R₁)` minimizes the bound, and ω is chosen to minimize its determinant
//! (the volume of the uncertainty ellipsoid). The posterior's independent part is the Joseph form
//! over the independent parts alone, `P⁺_i = (I − KH)P_i(I − KH)ᵀ + K R_i Kᵀ`; the rest,
//! `P⁺ − P⁺_i`, may be correlated with the reference.
//!
//! **Limits.** With no reference noise (a landmark: a known point) ω = 1 and `P₁ = P`, `R₁ = R_i`:
//! the plain EKF. With a prior that has no dependent part ω = 0 and `P₁ = P_i`, `R₁ = R`: the
//! plain EKF again. Prediction adds its process and input noise to the independent part only
//! ([`SplitBelief::predict`]). The price of consistency is that the prior is inflated in every
//! direction, also those the observation does not see (a member's heading under a position
//! reading); the determinant criterion weighs that against what the reading brings.

use nalgebra::{Matrix3, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::angle::wrap_angle;
use super::belief::{is_symmetric_pd, symmetrize, Belief};
use super::chi2::Gates;
use super::motion::{arc_jacobians, predict, NoisyArcInput};
use super::observation::{ObservationModel, UpdateError, UpdateReport};

/// How an observation's correlation with the estimate it corrects is treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Correlation {
    /// Split covariance intersection (this module): consistent whatever the correlation with a
    /// reference robot's estimate.
    #[default]
    SplitCi,
    /// Every observation fused as if independent of the estimate (the paper's plain EKF):
    /// over-confident when the same reference error is fused again and again.
    Independent,
}

/// A belief whose covariance is split into a part independent of every other robot's estimate and
/// the rest, which may be correlated with them: `P = P_i + P_d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitBelief {
    pub belief: Belief,
    /// `P_i`; `belief.cov − P_i` is `P_d`.
    pub independent: Matrix3<f64>,
}

impl SplitBelief {
    /// A belief of unknown provenance: all of its covariance may be correlated with another
    /// robot's estimate (the conservative start, e.g. a member initialized from the leader's sighting).
    pub fn dependent(belief: Belief) -> Self {
        Self { belief, independent: Matrix3::zeros() }
    }

    /// `P_d = P − P_i`.
    pub fn dependent_cov(&self) -> Matrix3<f64> {
        symmetrize(&(self.belief.cov - self.independent))
    }

    /// The EKF prediction ([`predict`]): the dependent part is carried by `F`, the input and
    /// process noise join the independent part.
    pub fn predict(&self, u: &NoisyArcInput, q_add: &Matrix3<f64>) -> Self {
        let (f, g) = arc_jacobians(&self.belief.mean, &u.input);
        Self {
            belief: predict(&self.belief, u, q_add),
            independent: symmetrize(
                &(f * self.independent * f.transpose() + g * u.cov * g.transpose() + q_add),
            ),
        }
    }
}

/// A part of a covariance this small relative to the whole (`tr(W⁻¹ V)`) counts as none.
const NEGLIGIBLE: f64 = 1e-12;

/// `tr(whole⁻¹ part)`: the size of `part` in units of `whole` (dimensionless, so metres and
/// radians do not mix); ∞ if `whole` is not positive definite.
fn relative_size<const N: usize>(part: &SMatrix<f64, N, N>, whole: &SMatrix<f64, N, N>) -> f64 {
    whole.cholesky().map_or(f64::INFINITY, |c| c.solve(part).trace())
}

/// ω is searched in `[OMEGA_MIN, 1 − OMEGA_MIN]` when both sides have a correlated part.
const OMEGA_MIN: f64 = 1e-6;

/// Golden-section steps for ω: the bracket shrinks by 0.618 each, to < 1e-8 of (0, 1).
const OMEGA_STEPS: usize = 40;

/// The inflated prior and noise `(P₁, R₁)` for ω (see the module's derivation); `None` stands for
/// the plain EKF's `(P, R)`.
fn inflated<const M: usize>(
    prior: &SplitBelief,
    r_sensor: &SMatrix<f64, M, M>,
    r_reference: &SMatrix<f64, M, M>,
    omega: Option<f64>,
) -> (Matrix3<f64>, SMatrix<f64, M, M>) {
    match omega {
        None => (prior.belief.cov, r_sensor + r_reference),
        Some(w) => {
            let p = if w > 0.0 { prior.independent + prior.dependent_cov() / w } else { prior.independent };
            let r = if w < 1.0 { r_sensor + r_reference / (1.0 - w) } else { *r_sensor };
            (symmetrize(&p), symmetrize(&r))
        }
    }
}

/// A Kalman update's gain `K`, `I − KH`, and the posterior covariance.
struct Gain<const M: usize> {
    k: SMatrix<f64, 3, M>,
    i_kh: Matrix3<f64>,
    cov: Matrix3<f64>,
}

/// The Kalman gain of `(P₁, R₁)` and the Joseph-form posterior covariance
/// `P⁺ = (I − KH) P₁ (I − KH)ᵀ + K R₁ Kᵀ`, which stays symmetric PSD under rounding.
fn joseph<const M: usize>(
    p1: &Matrix3<f64>,
    r1: &SMatrix<f64, M, M>,
    jac: &SMatrix<f64, M, 3>,
) -> Result<Gain<M>, UpdateError> {
    let s = symmetrize(&(jac * p1 * jac.transpose() + r1));
    let chol = s.cholesky().ok_or(UpdateError::SingularInnovation)?;
    // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ since P and S are symmetric.
    let k = chol.solve(&(jac * p1)).transpose();
    let i_kh = Matrix3::identity() - k * jac;
    let cov = symmetrize(&(i_kh * p1 * i_kh.transpose() + k * r1 * k.transpose()));
    Ok(Gain { k, i_kh, cov })
}

/// The ω of split CI: the one whose posterior bound has the smallest determinant; exactly 1 or 0
/// where one side carries no correlated part (the plain EKF is then exact).
pub fn choose_omega<const M: usize>(
    prior: &SplitBelief,
    r_sensor: &SMatrix<f64, M, M>,
    r_reference: &SMatrix<f64, M, M>,
    jac: &SMatrix<f64, M, 3>,
) -> f64 {
    if relative_size(r_reference, &(r_sensor + r_reference)) <= NEGLIGIBLE {
        return 1.0;
    }
    if relative_size(&prior.dependent_cov(), &prior.belief.cov) <= NEGLIGIBLE {
        return 0.0;
    }
    // log det by Cholesky: ∞ for a bound that is not positive definite, never a negative det.
    let volume = |w: f64| {
        let (p1, r1) = inflated(prior, r_sensor, r_reference, Some(w));
        joseph(&p1, &r1, jac)
            .ok()
            .and_then(|g| g.cov.cholesky())
            .map_or(f64::INFINITY, |c| 2.0 * c.l().diagonal().iter().map(|d| d.ln()).sum::<f64>())
    };
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (OMEGA_MIN, 1.0 - OMEGA_MIN);
    let mut a = hi - ratio * (hi - lo);
    let mut b = lo + ratio * (hi - lo);
    let (mut fa, mut fb) = (volume(a), volume(b));
    // Ties go toward ω = 1 (keep the prior): a flat volume must not throw the prior away.
    for _ in 0..OMEGA_STEPS {
        if fa < fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - ratio * (hi - lo);
            fa = volume(a);
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + ratio * (hi - lo);
            fb = volume(b);
        }
    }
    0.5 * (lo + hi)
}

/// Innovation `z − h(X)` with angle components wrapped.
pub(crate) fn innovation<const M: usize>(
    z: &SVector<f64, M>,
    h: &SVector<f64, M>,
    angles: &[bool; M],
) -> SVector<f64, M> {
    let mut y = z - h;
    for (i, is_angle) in angles.iter().enumerate() {
        if *is_angle {
            y[i] = wrap_angle(y[i]);
        }
    }
    y
}

/// The EKF update of `prior` with `obs`: gated on the NIS of the plain innovation covariance
/// `S = HPHᵀ + R`, then fused as `correlation` says (split CI or as if independent).
pub fn fuse<const M: usize, O: ObservationModel<M>>(
    prior: &SplitBelief,
    obs: &O,
    gates: &Gates,
    correlation: Correlation,
) -> Result<(SplitBelief, UpdateReport), UpdateError> {
    let belief = &prior.belief;
    let z = obs.measured();
    if !z.iter().all(|v| v.is_finite()) {
        return Err(UpdateError::NotFinite);
    }
    let (h, jac) = obs.expected(&belief.mean)?;
    let r_sensor = obs.sensor_noise();
    let r_reference = obs.reference_noise(&belief.mean);
    if !is_symmetric_pd(&(r_sensor + r_reference)) {
        return Err(UpdateError::BadNoise);
    }
    let y = innovation(&z, &h, &O::ANGLES);
    let s = symmetrize(&(jac * belief.cov * jac.transpose() + r_sensor + r_reference));
    let chol = s.cholesky().ok_or(UpdateError::SingularInnovation)?;
    let nis = (y.transpose() * chol.solve(&y))[(0, 0)];
    if !nis.is_finite() {
        return Err(UpdateError::SingularInnovation);
    }
    let threshold = gates.threshold(M);
    if nis > threshold {
        return Err(UpdateError::Gated { nis, threshold });
    }
    let omega = match correlation {
        Correlation::Independent => None,
        Correlation::SplitCi => Some(choose_omega(prior, &r_sensor, &r_reference, &jac)),
    };
    let (p1, r1) = inflated(prior, &r_sensor, &r_reference, omega);
    let Gain { k, i_kh, cov } = joseph(&p1, &r1, &jac)?;
    let independent =
        symmetrize(&(i_kh * prior.independent * i_kh.transpose() + k * r_sensor * k.transpose()));
    let mut mean = belief.mean + k * y;
    mean.z = wrap_angle(mean.z);
    Ok((SplitBelief { belief: Belief { mean, cov }, independent }, UpdateReport { nis, dof: M }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::belief::is_symmetric_psd;
    use crate::model::observation::{Observation, ObservedBy, RangeToPoint};
    use crate::model::pose::Pose2;
    use approx::assert_abs_diff_eq;
    use nalgebra::{Matrix2, Point2, Vector3};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// x variance split 1 + 1 (independent + dependent), a range along x with noise 1 + 1: by
    /// symmetry ω = ½, P₁ = 1 + 1/ω = 3, R₁ = 1 + 1/(1 − ω) = 3, so K = −½ (H = −1 along x),
    /// P⁺ = 3·3/6 = 1.5 where the plain EKF claims 1, and P⁺_i = ¼·1 + ¼·1 = ½. A range of 8 m to a
    /// point 10 m ahead is an innovation of −2: the mean moves by K·y = +1.
    #[test]
    fn split_ci_by_hand() {
        let prior = SplitBelief {
            belief: Belief::new(Pose2::identity(), Matrix3::from_diagonal(&Vector3::new(2.0, 1.0, 1.0))),
            independent: Matrix3::identity(),
        };
        let range = RangeToPoint {
            point: Point2::new(10.0, 0.0),
            point_cov: Matrix2::new(1.0, 0.0, 0.0, 0.0),
            range_m: 8.0,
            range_var_m2: 1.0,
            estimated_var_m2: 0.0,
        };
        let (h, jac) = range.expected(&prior.belief.mean).unwrap();
        assert_abs_diff_eq!(h[0], 10.0);
        let omega =
            choose_omega(&prior, &range.sensor_noise(), &range.reference_noise(&prior.belief.mean), &jac);
        assert_abs_diff_eq!(omega, 0.5, epsilon = 1e-6);
        let (post, report) = fuse(&prior, &range, &Gates::open(), Correlation::SplitCi).unwrap();
        assert_abs_diff_eq!(post.belief.mean, Vector3::new(1.0, 0.0, 0.0), epsilon = 1e-6);
        assert_abs_diff_eq!(
            post.belief.cov,
            Matrix3::from_diagonal(&Vector3::new(1.5, 1.0, 1.0)),
            epsilon = 1e-6
        );
        assert_abs_diff_eq!(post.independent[(0, 0)], 0.5, epsilon = 1e-6);
        // Gated and reported on the plain S = 2 + 2: NIS = 4/4.
        assert_abs_diff_eq!(report.nis, 1.0, epsilon = 1e-12);
        let (plain, _) = fuse(&prior, &range, &Gates::open(), Correlation::Independent).unwrap();
        assert_abs_diff_eq!(plain.belief.cov[(0, 0)], 1.0, epsilon = 1e-12);
    }

    /// Where nothing can be correlated the split update is the plain EKF, exactly.
    #[test]
    fn with_nothing_correlated_split_ci_is_the_plain_update() {
        let belief =
            Belief::new(Pose2::new(1.0, 2.0, 0.3), Matrix3::from_diagonal(&Vector3::new(0.04, 0.02, 0.01)));
        let landmark = RangeToPoint {
            point: Point2::new(4.0, 6.0),
            point_cov: Matrix2::zeros(),
            range_m: 5.1,
            range_var_m2: 0.01,
            estimated_var_m2: 0.0,
        };
        let seen_by = ObservedBy {
            observer: Belief::new(Pose2::new(-2.0, 2.0, 0.1), Matrix3::identity() * 0.01),
            range_m: 3.05,
            bearing_rad: -0.08,
            cov: Matrix2::new(1e-3, 0.0, 0.0, 1e-4),
        };
        let gates = Gates::open();
        // A landmark (no reference noise), whatever the prior's split.
        let (plain, _) = Observation::Range(landmark).update(&belief, &gates).unwrap();
        let (split, _) =
            fuse(&SplitBelief::dependent(belief), &landmark, &gates, Correlation::SplitCi).unwrap();
        assert_abs_diff_eq!(plain.cov, split.belief.cov, epsilon = 1e-15);
        assert_abs_diff_eq!(plain.mean, split.belief.mean, epsilon = 1e-15);
        // A robot's reading of a prior that is all independent (never corrected by another robot).
        let (plain, _) = Observation::ObservedBy(seen_by).update(&belief, &gates).unwrap();
        let fresh = SplitBelief { belief, independent: belief.cov };
        let (split, _) = fuse(&fresh, &seen_by, &gates, Correlation::SplitCi).unwrap();
        assert_abs_diff_eq!(plain.cov, split.belief.cov, epsilon = 1e-15);
        assert_abs_diff_eq!(plain.mean, split.belief.mean, epsilon = 1e-15);
    }

    /// The property the module exists for. A member standing still is read 20 times by a leader
    /// whose pose error stays the same over the readings (it changes slowly in a mission); the
    /// readings' own noise is fresh each time. Over 2000 such runs the plain update's covariance
    /// shrinks far below the error that remains (the leader's), while split CI's still holds it:
    /// its mean position NEES stays within 2 degrees of freedom.
    #[test]
    fn split_ci_stays_consistent_where_the_plain_update_does_not() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let truth = Pose2::new(3.0, 1.0, 0.4);
        let leader_truth = Pose2::new(0.0, 0.0, 0.2);
        let leader_cov = Matrix3::from_diagonal(&Vector3::new(
            0.02f64.powi(2),
            0.02f64.powi(2),
            0.5f64.to_radians().powi(2),
        ));
        let sensor = Matrix2::new(0.01f64.powi(2), 0.0, 0.0, 0.1f64.to_radians().powi(2));
        let start_cov = Matrix3::from_diagonal(&Vector3::new(0.2f64.powi(2), 0.2f64.powi(2), 0.2f64.powi(2)));
        let runs = 2000;
        let (mut nees_plain, mut nees_split, mut variance_split) = (0.0, 0.0, 0.0);
        for run in 0..runs {
            let leader_error = Vector3::new(
                normal() * leader_cov[(0, 0)].sqrt(),
                normal() * leader_cov[(1, 1)].sqrt(),
                normal() * leader_cov[(2, 2)].sqrt(),
            );
            let leader = Belief { mean: leader_truth.to_vector() + leader_error, cov: leader_cov };
            let start_error = Vector3::new(normal(), normal(), normal()) * 0.2;
            let start = Belief { mean: truth.to_vector() + start_error, cov: start_cov };
            // The start came from this robot's own dead reckoning, independent of the leader; half
            // the runs say so, the other half take it as all dependent (as a history starts).
            let independent = if run % 2 == 0 { start_cov } else { Matrix3::zeros() };
            let (mut plain, mut split) = (start, SplitBelief { belief: start, independent });
            for _ in 0..20 {
                let (r, b) = leader_truth.range_bearing_to(&truth.position());
                let reading = ObservedBy {
                    observer: leader,
                    range_m: r + normal() * sensor[(0, 0)].sqrt(),
                    bearing_rad: b + normal() * sensor[(1, 1)].sqrt(),
                    cov: sensor,
                };
                plain = Observation::ObservedBy(reading).update(&plain, &Gates::open()).unwrap().0;
                split = fuse(&split, &reading, &Gates::open(), Correlation::SplitCi).unwrap().0;
                assert!(
                    is_symmetric_psd(&split.dependent_cov()) || split.dependent_cov().abs().max() < 1e-12
                );
            }
            nees_plain += plain.position_nees(&truth).unwrap() / runs as f64;
            nees_split += split.belief.position_nees(&truth).unwrap() / runs as f64;
            variance_split += split.belief.position_cov().trace() / runs as f64;
        }
        // The mean of 2000 χ²(2) draws has σ = √(4/2000) = 0.045: 2 + 3.29σ = 2.15 is its 99.9 %
        // point. Split CI may be below (conservative), never above. (It measures 2.02 over 10 000
        // runs here: with the leader's error fully correlated across readings, the bound is tight.)
        assert!(nees_split < 2.15, "split CI mean NEES {nees_split:.2}");
        assert!(nees_plain > 4.0, "the plain update should be over-confident: mean NEES {nees_plain:.2}");
        // And it still learns: from 0.2 m σ per axis to about the leader's 2 cm.
        assert!(variance_split.sqrt() < 0.05, "split CI position σ {:.3} m", variance_split.sqrt());
    }

    #[test]
    fn prediction_adds_its_noise_to_the_independent_part() {
        let b = Belief::new(Pose2::new(0.0, 0.0, 0.0), Matrix3::identity() * 0.01);
        let u = NoisyArcInput {
            input: crate::model::motion::ArcInput { distance_m: 1.0, turn_rad: 0.1 },
            cov: Matrix2::identity() * 1e-4,
        };
        let q = Matrix3::identity() * 1e-6;
        let split = SplitBelief { belief: b, independent: b.cov * 0.4 }.predict(&u, &q);
        assert_eq!(split.belief, predict(&b, &u, &q));
        let (f, g) = arc_jacobians(&b.mean, &u.input);
        // P_d (0.6 P) is carried by F alone; P_i (0.4 P) by F too, and gains G U Gᵀ + Q.
        let carried = |m: Matrix3<f64>| f * m * f.transpose();
        assert_abs_diff_eq!(split.dependent_cov(), symmetrize(&carried(b.cov * 0.6)), epsilon = 1e-15);
        let independent = carried(b.cov * 0.4) + g * u.cov * g.transpose() + q;
        assert_abs_diff_eq!(split.independent, symmetrize(&independent), epsilon = 1e-15);
    }
}
