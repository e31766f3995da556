//! Levenberg–Marquardt over any `PsfModel × Estimator`, with no heap
//! allocation: the normal equations are P×P arrays on the stack.

use crate::estimator::Estimator;
use crate::linalg::{cholesky, cholesky_solve, spd_inverse_diag};
use crate::model::{PsfModel, Roi};

/// Solver settings.
#[derive(Debug, Clone, Copy)]
pub struct LmConfig {
    /// Iteration cap (accepted plus rejected steps).
    pub max_iter: u32,
    /// Converged when an accepted step lowers the cost by less than this
    /// fraction, or the quadratic model predicts less. A predicted decrease
    /// δᵀAδ bounds every parameter's remaining error: |δₚ| ≤ √((A⁻¹)ₚₚ·δᵀAδ),
    /// so with a χ² of ~dof (≈ 116 on 11×11) the default 10⁻⁵ leaves at most
    /// 0.034 σ in x, y (≤ 0.12 % of the variance).
    pub rel_tol: f64,
    /// … or moves every parameter θₚ by less than step_tol·(1 + |θₚ|) (for
    /// positions in px this is ~10⁻⁴ px; all parameters must settle, since
    /// by symmetry x and y may not move while σ and N still do).
    pub step_tol: f64,
    /// Initial damping, relative to the diagonal of JᵀWJ.
    pub lambda0: f64,
}

impl Default for LmConfig {
    fn default() -> Self {
        LmConfig {
            max_iter: 100,
            rel_tol: 1e-5,
            step_tol: 1e-5,
            lambda0: 1e-3,
        }
    }
}

/// How a fit ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitStatus {
    Converged,
    /// The iteration cap was reached.
    MaxIterations,
    /// The normal equations could not be solved (no curvature).
    Singular,
    /// The cost was not finite at the start.
    BadStart,
    /// The position converged outside the ROI.
    LeftRoi,
}

/// Result of one fit, in ROI pixel coordinates.
#[derive(Debug, Clone, Copy)]
pub struct FitOutput<const P: usize> {
    pub theta: [f64; P],
    /// Parameter variances from the covariance at convergence: (JᵀWJ)⁻¹,
    /// scaled by the reduced χ² for WLS (NaN if singular).
    pub var: [f64; P],
    /// Cramér–Rao variances at the fitted parameters (NaN if singular).
    pub crlb_var: [f64; P],
    /// Final cost (χ² for WLS, deviance for MLE).
    pub cost: f64,
    pub dof: usize,
    pub iterations: u32,
    pub status: FitStatus,
}

impl<const P: usize> FitOutput<P> {
    pub fn converged(&self) -> bool {
        self.status == FitStatus::Converged
    }
}

/// Cost, curvature matrix and gradient vector at θ through
/// [`PsfModel::eval`], for any model; None if invalid.
#[inline]
pub fn normal_equations_generic<M, E, const P: usize>(
    model: &mut M,
    roi: &Roi,
    theta: &[f64; P],
) -> Option<(f64, [[f64; P]; P], [f64; P])>
where
    M: PsfModel<P>,
    E: Estimator,
{
    let mut a = [[0.0; P]; P];
    let mut g = [0.0; P];
    let mut cost = 0.0;
    let mut ok = true;
    let (d, wt, rn) = (roi.data, roi.weight, roi.rn_var_e2);
    model.eval(theta, roi.width, roi.height, |i, mu, jac| {
        match E::pixel(d[i] as f64, mu, wt[i] as f64, rn[i] as f64) {
            Some((c, h, r)) => {
                cost += c;
                for p in 0..P {
                    let hj = h * jac[p];
                    g[p] += r * jac[p];
                    for q in 0..=p {
                        a[p][q] += hj * jac[q];
                    }
                }
            }
            None => ok = false,
        }
    });
    if !ok || !cost.is_finite() {
        return None;
    }
    for p in 0..P {
        for q in p + 1..P {
            a[p][q] = a[q][p];
        }
    }
    Some((cost, a, g))
}

/// Fisher information of the model at θ under Poisson noise plus per-pixel
/// Gaussian read noise: I = Σᵢ ∂μᵢ ∂μᵢᵀ / (μᵢ + σ²_RN,i) (Huang et al. 2013).
pub fn fisher<M: PsfModel<P>, const P: usize>(model: &mut M, roi: &Roi, theta: &[f64; P]) -> [[f64; P]; P] {
    match model.normal_equations::<FisherWeights>(theta, roi) {
        Some((_, f, _)) => f,
        None => [[f64::NAN; P]; P],
    }
}

/// The Fisher information as normal equations: h = 1/(μ + σ²_RN).
struct FisherWeights;

impl Estimator for FisherWeights {
    const NAME: &'static str = "fisher";
    const SCALE_BY_REDUCED_CHI2: bool = false;
    #[inline(always)]
    fn pixel(_d: f64, mu: f64, _w: f64, rn: f64) -> Option<(f64, f64, f64)> {
        Some((0.0, 1.0 / (mu.max(0.0) + rn).max(1e-12), 0.0))
    }
}

/// Cramér–Rao variances (diagonal of I⁻¹); NaN where I is singular.
pub fn crlb<M: PsfModel<P>, const P: usize>(model: &mut M, roi: &Roi, theta: &[f64; P]) -> [f64; P] {
    diag_of_inverse(&fisher(model, roi, theta), 1.0)
}

fn diag_of_inverse<const P: usize>(a: &[[f64; P]; P], scale: f64) -> [f64; P] {
    match spd_inverse_diag(a) {
        Some(d) => d.map(|v| v * scale),
        None => [f64::NAN; P],
    }
}

/// Fits `model` to `roi` from `start` by Levenberg–Marquardt with
/// Marquardt's diagonal scaling.
pub fn fit<M, E, const P: usize>(model: &mut M, roi: &Roi, start: [f64; P], cfg: &LmConfig) -> FitOutput<P>
where
    M: PsfModel<P>,
    E: Estimator,
{
    let n = roi.len();
    let dof = n.saturating_sub(P);
    let mut theta = start;
    model.constrain(&mut theta, roi);
    let fail = |theta, status| FitOutput {
        theta,
        var: [f64::NAN; P],
        crlb_var: [f64::NAN; P],
        cost: f64::NAN,
        dof,
        iterations: 0,
        status,
    };
    let Some((mut cost, mut a, mut g)) = model.normal_equations::<E>(&theta, roi) else {
        return fail(theta, FitStatus::BadStart);
    };
    let mut lambda = cfg.lambda0;
    let mut status = FitStatus::MaxIterations;
    let mut it = 0;
    while it < cfg.max_iter {
        it += 1;
        let mut damped = a;
        for p in 0..P {
            damped[p][p] += lambda * a[p][p].max(1e-12);
        }
        let Some(l) = cholesky(&damped) else {
            lambda *= 10.0;
            if lambda > 1e12 {
                status = FitStatus::Singular;
                break;
            }
            continue;
        };
        let delta = cholesky_solve(&l, &g);
        // The quadratic model predicts the cost decrease 2δᵀg − δᵀAδ (our g is
        // minus half the gradient). When even that is below the tolerance, θ
        // is the minimum to within it: stop without evaluating the step
        // (saves one model pass per fit; the cost is the same to 10⁻⁷).
        if lambda < 1e-2 {
            let mut pred = 0.0;
            for p in 0..P {
                let ad: f64 = (0..P).map(|q| a[p][q] * delta[q]).sum();
                pred += delta[p] * (2.0 * g[p] - ad);
            }
            if pred >= 0.0 && pred < cfg.rel_tol * cost {
                status = FitStatus::Converged;
                break;
            }
        }
        let mut trial = theta;
        for p in 0..P {
            trial[p] += delta[p];
        }
        model.constrain(&mut trial, roi);
        let small_step = (0..P).all(|p| (trial[p] - theta[p]).abs() <= cfg.step_tol * (1.0 + theta[p].abs()));
        match model.normal_equations::<E>(&trial, roi) {
            Some((c, a1, g1)) if c <= cost => {
                let rel = (cost - c) / c.max(1e-300);
                theta = trial;
                cost = c;
                a = a1;
                g = g1;
                lambda = (lambda * 0.1).max(1e-9);
                if rel < cfg.rel_tol || small_step {
                    status = FitStatus::Converged;
                    break;
                }
            }
            _ => {
                // At the minimum to within rounding, no step lowers the cost.
                if small_step && lambda > 1.0 {
                    status = FitStatus::Converged;
                    break;
                }
                lambda *= 10.0;
                if lambda > 1e12 {
                    status = FitStatus::Singular;
                    break;
                }
            }
        }
    }
    let scale = if E::SCALE_BY_REDUCED_CHI2 && dof > 0 {
        cost / dof as f64
    } else {
        1.0
    };
    let var = diag_of_inverse(&a, scale);
    let crlb_var = crlb(model, roi, &theta);
    if status == FitStatus::Converged {
        let (x, y) = (theta[M::X], theta[M::Y]);
        if !(x >= 0.0 && x <= roi.width as f64 && y >= 0.0 && y <= roi.height as f64) {
            status = FitStatus::LeftRoi;
        }
    }
    FitOutput {
        theta,
        var,
        crlb_var,
        cost,
        dof,
        iterations: it,
        status,
    }
}
