//! Estimators: how one pixel's data d, model μ and noise become a cost, a
//! curvature weight h and a residual weight r. The LM solver builds the
//! normal equations Σ h·J·Jᵀ δ = Σ r·J from them.

/// One pixel's contribution, given data d (e⁻), model μ (e⁻), WLS weight
/// w = 1/ε² and read-noise variance σ²_RN (e⁻²): `cost`, curvature `h` and residual `r`, or
/// `None` where the model is invalid (MLE: μ + σ²_RN ≤ 0).
pub trait Estimator {
    /// Name for output ("wls", "mle").
    const NAME: &'static str;
    /// Whether the covariance at convergence is scaled by the reduced cost
    /// (WLS, as PYME does: it absorbs a misestimated noise model).
    const SCALE_BY_REDUCED_CHI2: bool;
    /// Whether the curvature h of [`Estimator::pixel`] is the Fisher
    /// information's weight 1/(μ + σ²_RN) (Fisher scoring): then the normal
    /// matrix at convergence is the Fisher information and gives the CRLB.
    const FISHER_CURVATURE: bool = false;
    fn pixel(d: f64, mu: f64, weight: f64, rn_var_e2: f64) -> Option<(f64, f64, f64)>;

    /// Whether [`Estimator::pixel_split`] returns a logarithmic cost term
    /// separately, so that a model can evaluate a row's logs in one
    /// vectorized batch instead of one libm call per pixel.
    const SPLIT_LOG: bool = false;

    /// What [`Estimator::pixel_split`] and [`Estimator::pixel_lane`] take
    /// of a pixel instead of its data d, weight and σ²_RN: the terms that do
    /// not depend on the model, so that a fit computes them once per ROI,
    /// not at every evaluation. The third stays σ²_RN (the CRLB's weights
    /// read it). Default: (d, w, σ²_RN) as they are.
    #[inline(always)]
    fn prepare(d: f64, weight: f64, rn_var_e2: f64) -> [f64; 3] {
        [d, weight, rn_var_e2]
    }

    /// As [`Estimator::pixel`] with the cost split as rest + coef·ln(arg)
    /// (arg > 0): `(rest, h, r, coef, arg)`, from a pixel's
    /// [`Estimator::prepare`]d terms `q`.
    #[inline(always)]
    fn pixel_split(q: [f64; 3], mu: f64) -> Option<(f64, f64, f64, f64, f64)> {
        Self::pixel(q[0], mu, q[1], q[2]).map(|(c, h, r)| (c, h, r, 0.0, 1.0))
    }

    /// [`Estimator::pixel_split`] without a branch, for SIMD lanes: an
    /// invalid model gives a NaN cost (and coef 0, arg 1) instead of None.
    #[inline(always)]
    fn pixel_lane(q: [f64; 3], mu: f64) -> (f64, f64, f64, f64, f64) {
        Self::pixel_split(q, mu).unwrap_or((f64::NAN, f64::NAN, f64::NAN, 0.0, 1.0))
    }
}

/// Weighted least squares, the paper's estimator: χ² = Σ wᵢ (dᵢ − μᵢ)² (eq. 10)
/// with wᵢ = 1/εᵢ², εᵢ² = σ²_RN + max(dᵢ, 0) + 1 (eq. 9), fixed from the data.
#[derive(Debug, Clone, Copy, Default)]
pub struct Wls;

impl Estimator for Wls {
    const NAME: &'static str = "wls";
    const SCALE_BY_REDUCED_CHI2: bool = true;
    #[inline(always)]
    fn pixel(d: f64, mu: f64, w: f64, _rn: f64) -> Option<(f64, f64, f64)> {
        let res = d - mu;
        Some((w * res * res, w, w * res))
    }
}

/// The sCMOS maximum-likelihood estimator of Huang et al. 2013: Poisson
/// noise plus Gaussian read noise approximated by a Poisson of mean μ + σ²_RN
/// evaluated at d + σ²_RN. The cost is the Poisson deviance
/// 2 Σ [(μ' − d') − d' ln(μ'/d')] with μ' = μ + σ²_RN, d' = max(d + σ²_RN, 0);
/// the curvature is the expected (Fisher) one, 1/μ' (Fisher scoring).
#[derive(Debug, Clone, Copy, Default)]
pub struct Mle;

impl Estimator for Mle {
    const NAME: &'static str = "mle";
    const SCALE_BY_REDUCED_CHI2: bool = false;
    /// h = 1/μ' (μ' = μ + σ²_RN, floored at 10⁻⁶ e⁻ where the Fisher
    /// weights floor μ at 0: the same wherever μ ≥ 0 and μ' ≥ 10⁻⁶).
    const FISHER_CURVATURE: bool = true;
    #[inline(always)]
    fn pixel(d: f64, mu: f64, _w: f64, rn: f64) -> Option<(f64, f64, f64)> {
        let m = mu + rn;
        if !(m > 0.0) {
            return None;
        }
        // Far tails of a PSF on zero background and zero read noise: keep
        // the curvature finite.
        let m = m.max(1e-6);
        let dd = (d + rn).max(0.0);
        let cost = if dd > 0.0 {
            2.0 * ((m - dd) - dd * (m / dd).ln())
        } else {
            2.0 * m
        };
        let inv = 1.0 / m;
        Some((cost, inv, (dd - m) * inv))
    }

    const SPLIT_LOG: bool = true;

    /// d' = max(d + σ²_RN, 0) and the data's part of the deviance,
    /// 2d'·ln d' − 2d' (0 where d' = 0): per ROI, not per evaluation.
    /// (The deviance is then a difference of terms up to ~4·10⁹ at a
    /// blemish's σ²_RN of 10⁸; their rounding, ~10⁻⁶ per pixel, is far below
    /// the solver's tolerance of 10⁻⁵ of the cost.)
    #[inline(always)]
    fn prepare(d: f64, _w: f64, rn: f64) -> [f64; 3] {
        let dd = (d + rn).max(0.0);
        // Both sides computed, then chosen (vectorizes; ln(0) is finite here).
        let k = 2.0 * dd * crate::fastmath::ln(dd);
        let k = if dd > 0.0 { k } else { 0.0 };
        [dd, k, rn]
    }

    /// The deviance 2(μ' − d') − 2d'·ln(μ'/d') as the rest
    /// 2(μ' − d') + 2d'·ln d' plus the log term (−2d')·ln μ', from the
    /// [`Mle::prepare`]d d', its constant and σ²_RN: one logarithm and one
    /// division per pixel and evaluation (the ratio μ'/d' is not formed).
    #[inline(always)]
    fn pixel_split(q: [f64; 3], mu: f64) -> Option<(f64, f64, f64, f64, f64)> {
        let [dd, k, rn] = q;
        let m = mu + rn;
        if !(m > 0.0) {
            return None;
        }
        let m = m.max(1e-6);
        let inv = 1.0 / m;
        Some((2.0 * (m - dd) + k, inv, (dd - m) * inv, -2.0 * dd, m))
    }

    /// The same arithmetic as [`Mle::pixel_split`], every operation done
    /// and the invalid case selected at the end (vectorizes).
    #[inline(always)]
    fn pixel_lane(q: [f64; 3], mu: f64) -> (f64, f64, f64, f64, f64) {
        let [dd, k, rn] = q;
        let m0 = mu + rn;
        let valid = m0 > 0.0;
        let m = m0.max(1e-6);
        let inv = 1.0 / m;
        let rest = 2.0 * (m - dd) + k;
        if valid {
            (rest, inv, (dd - m) * inv, -2.0 * dd, m)
        } else {
            (f64::NAN, f64::NAN, f64::NAN, 0.0, 1.0)
        }
    }
}

/// Run-time choice of estimator (command line, config). The default is
/// the sCMOS MLE: unbiased in photons and background, with honest errors at
/// every background, at least as precise as WLS in every case measured and
/// ~5 % slower end to end; WLS is the paper's eq. 10.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EstimatorKind {
    Wls,
    #[default]
    Mle,
}

impl EstimatorKind {
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::Wls => Wls::NAME,
            EstimatorKind::Mle => Mle::NAME,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mle_residual_is_the_cost_gradient() {
        // d cost / d mu = -2 r (r = residual weight); check numerically.
        let (d, rn) = (7.0, 2.5);
        for mu in [0.5, 3.0, 9.0, 20.0] {
            let h = 1e-6;
            let c1 = Mle::pixel(d, mu + h, 0.0, rn).unwrap().0;
            let c0 = Mle::pixel(d, mu - h, 0.0, rn).unwrap().0;
            let r = Mle::pixel(d, mu, 0.0, rn).unwrap().2;
            assert!(((c1 - c0) / (2.0 * h) + 2.0 * r).abs() < 1e-6);
        }
        assert!(Mle::pixel(1.0, -3.0, 0.0, 2.0).is_none());
    }

    #[test]
    fn split_costs_add_up_to_the_pixel_cost() {
        for (d, mu, rn) in [
            (7.0, 3.0, 2.5),
            (0.0, 4.0, 0.0),
            (-3.0, 1.0, 2.0),
            (1000.0, 950.0, 1.0),
            (2.0, 1e-9, 0.0),
        ] {
            let (c, h, r) = Mle::pixel(d, mu, 0.0, rn).unwrap();
            let q = Mle::prepare(d, 0.0, rn);
            let (rest, h2, r2, coef, arg) = Mle::pixel_split(q, mu).unwrap();
            let c2 = rest + coef * arg.ln();
            // The split cost is a difference of terms up to ~2d'·ln d'.
            let scale = 1.0 + 2.0 * q[0] * q[0].max(1.0).ln();
            assert!((c - c2).abs() < 1e-12 * scale, "{d} {mu} {rn}: {c} vs {c2}");
            assert_eq!((h, r), (h2, r2));
            assert_eq!(Mle::pixel_lane(q, mu), Mle::pixel_split(q, mu).unwrap());
        }
        assert!(Mle::pixel_split(Mle::prepare(1.0, 0.0, 2.0), -3.0).is_none());
        let (c, h, r, coef, arg) = Wls::pixel_split(Wls::prepare(10.0, 0.25, 0.0), 7.0).unwrap();
        assert_eq!((c, h, r, coef, arg), (9.0 / 4.0, 0.25, 0.75, 0.0, 1.0));
    }

    #[test]
    fn wls_is_weighted_squares() {
        let (c, h, r) = Wls::pixel(10.0, 7.0, 0.25, 0.0).unwrap();
        assert_eq!((c, h, r), (9.0 / 4.0, 0.25, 0.75));
    }
}
