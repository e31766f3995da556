//! Levenberg–Marquardt over any `PsfModel × Estimator`, with no heap
//! allocation: the normal equations are P×P arrays on the stack.

use crate::estimator::Estimator;
use crate::linalg::{cholesky, cholesky_solve, spd_inverse_diag};
use crate::model::{NormalEq, PsfModel, Roi};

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
    /// The position converged outside its allowed box (the ROI, plus up to
    /// a pixel beyond an edge where the frame clipped the ROI).
    LeftRoi,
    /// Converged with a parameter pinned at a bound of the model (e.g. σ at
    /// its smallest or largest value, photons at their floor): the
    /// minimum lies outside the model's valid range.
    AtBound,
}

/// Result of one fit, in ROI pixel coordinates.
#[derive(Debug, Clone, Copy)]
pub struct FitOutput<const P: usize> {
    pub theta: [f64; P],
    /// Parameter variances from the covariance at convergence: (JᵀWJ)⁻¹,
    /// for WLS scaled by the reduced χ² when it exceeds 1 (NaN if singular).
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

/// Fisher information of the model at θ under Poisson noise plus per-pixel
/// Gaussian read noise: I = Σᵢ ∂μᵢ ∂μᵢᵀ / (μᵢ + σ²_RN,i) (Huang et al. 2013).
pub fn fisher<M: PsfModel<P>, const P: usize>(model: &mut M, roi: &Roi, theta: &[f64; P]) -> [[f64; P]; P] {
    match model.normal_equations::<FisherWeights>(theta, roi) {
        Some((_, f, _)) => f,
        None => [[f64::NAN; P]; P],
    }
}

/// The Fisher information as normal equations: h = 1/(μ + σ²_RN).
pub(crate) struct FisherWeights;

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
/// Marquardt's diagonal scaling, under estimator `E`.
/// Converged fits also carry their errors: `var` from the inverse of the
/// normal matrix at convergence (scaled by the reduced χ² for WLS) and
/// `crlb_var` from the Fisher information at the fitted parameters.
pub fn fit<M, E, const P: usize>(model: &mut M, roi: &Roi, start: [f64; P], cfg: &LmConfig) -> FitOutput<P>
where
    M: PsfModel<P>,
    E: Estimator,
{
    fit_within::<M, E, P>(model, roi, start, cfg, PositionBox::roi(roi.width, roi.height))
}

/// [`fit`] with the box the position must converge in (else
/// [`FitStatus::LeftRoi`]).
pub fn fit_within<M, E, const P: usize>(
    model: &mut M,
    roi: &Roi,
    start: [f64; P],
    cfg: &LmConfig,
    bounds: PositionBox,
) -> FitOutput<P>
where
    M: PsfModel<P>,
    E: Estimator,
{
    let (lane, mut req) = LmLane::new(start, roi.len(), (M::X, M::Y), bounds, |t| model.constrain(t, roi));
    let mut lane = lane.with_fisher_curvature(E::FISHER_CURVATURE);
    loop {
        let res = if req.fisher {
            model.normal_equations::<FisherWeights>(&req.theta, roi)
        } else {
            model.normal_equations::<E>(&req.theta, roi)
        };
        match lane.feed(res, cfg, E::SCALE_BY_REDUCED_CHI2, |t| model.constrain(t, roi)) {
            Step::Eval(r) => req = r,
            Step::Done(mut out) => {
                mark_at_bound(model, roi.width, roi.height, &mut out);
                return out;
            }
        }
    }
}

/// A converged fit whose parameters sit on a bound of the model becomes
/// [`FitStatus::AtBound`].
pub fn mark_at_bound<M: PsfModel<P>, const P: usize>(model: &M, w: usize, h: usize, out: &mut FitOutput<P>) {
    if out.status == FitStatus::Converged && model.at_bound(&out.theta, w, h) {
        out.status = FitStatus::AtBound;
    }
}

/// Where a fit's position (px, ROI coordinates) must converge:
/// x ∈ [x0, x1], y ∈ [y0, y1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionBox {
    pub x0: f64,
    pub x1: f64,
    pub y0: f64,
    pub y1: f64,
}

impl PositionBox {
    /// The ROI itself: [0, w] × [0, h].
    pub fn roi(w: usize, h: usize) -> Self {
        PositionBox {
            x0: 0.0,
            x1: w as f64,
            y0: 0.0,
            y1: h as f64,
        }
    }

    /// The ROI, extended by `margin_px` beyond each side where the frame
    /// edge clipped it (`clipped`: left, right, top, bottom): an emitter
    /// just outside the frame still puts photons into it, and calling its
    /// fit failed would bias the survivors inward.
    pub fn clipped(w: usize, h: usize, clipped: [bool; 4], margin_px: f64) -> Self {
        let m = |c: bool| if c { margin_px } else { 0.0 };
        PositionBox {
            x0: -m(clipped[0]),
            x1: w as f64 + m(clipped[1]),
            y0: -m(clipped[2]),
            y1: h as f64 + m(clipped[3]),
        }
    }

    fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
}

/// An evaluation a fit asks for: the normal equations at `theta`, under the
/// fit's estimator or (`fisher`) with the Fisher weights of the CRLB.
#[derive(Debug, Clone, Copy)]
pub struct EvalRequest<const P: usize> {
    pub theta: [f64; P],
    pub fisher: bool,
}

/// What a fit does next: evaluate, or it is done.
#[derive(Debug, Clone, Copy)]
pub enum Step<const P: usize> {
    Eval(EvalRequest<P>),
    Done(FitOutput<P>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Start,
    Trial,
    Fisher,
}

/// One Levenberg–Marquardt fit as a state machine between model
/// evaluations: [`fit`] drives one, a batched fitter drives several whose
/// evaluations it computes together (SIMD lanes), with the same steps and
/// results. Holds no reference to the ROI: the caller passes its size and
/// the model's `constrain`.
#[derive(Debug, Clone, Copy)]
pub struct LmLane<const P: usize> {
    theta: [f64; P],
    trial: [f64; P],
    small_step: bool,
    cost: f64,
    a: [[f64; P]; P],
    g: [f64; P],
    var: [f64; P],
    lambda: f64,
    it: u32,
    status: FitStatus,
    phase: Phase,
    dof: usize,
    /// Indices of x and y (px) in θ.
    xy: (usize, usize),
    /// Where the position must converge.
    bounds: PositionBox,
    /// The normal matrix is the Fisher information ([`Estimator::FISHER_CURVATURE`]).
    fisher_curvature: bool,
}

impl<const P: usize> LmLane<P> {
    /// A fit of a ROI of `n` pixels from `start` (projected by `constrain`;
    /// x, y at indices `xy`, to converge inside `bounds`); returns it with
    /// its first evaluation.
    pub fn new(
        start: [f64; P],
        n: usize,
        xy: (usize, usize),
        bounds: PositionBox,
        mut constrain: impl FnMut(&mut [f64; P]),
    ) -> (Self, EvalRequest<P>) {
        let mut theta = start;
        constrain(&mut theta);
        let lane = LmLane {
            theta,
            trial: theta,
            small_step: false,
            cost: f64::NAN,
            a: [[0.0; P]; P],
            g: [0.0; P],
            var: [f64::NAN; P],
            lambda: 0.0,
            it: 0,
            status: FitStatus::MaxIterations,
            phase: Phase::Start,
            dof: n.saturating_sub(P),
            xy,
            bounds,
            fisher_curvature: false,
        };
        (lane, EvalRequest { theta, fisher: false })
    }

    /// Marks the lane's estimator as one whose curvature is the Fisher
    /// information ([`Estimator::FISHER_CURVATURE`]): the CRLB then comes
    /// from the normal matrix at convergence, with no extra evaluation.
    pub fn with_fisher_curvature(mut self, yes: bool) -> Self {
        self.fisher_curvature = yes;
        self
    }

    /// Takes the requested evaluation's result (None: the estimator
    /// rejected the model there) and says what comes next. `scale_chi2`:
    /// the estimator's [`Estimator::SCALE_BY_REDUCED_CHI2`].
    pub fn feed(
        &mut self,
        res: Option<NormalEq<P>>,
        cfg: &LmConfig,
        scale_chi2: bool,
        constrain: impl FnMut(&mut [f64; P]),
    ) -> Step<P> {
        match self.phase {
            Phase::Start => {
                let Some((c, a, g)) = res else {
                    return Step::Done(FitOutput {
                        theta: self.theta,
                        var: [f64::NAN; P],
                        crlb_var: [f64::NAN; P],
                        cost: f64::NAN,
                        dof: self.dof,
                        iterations: 0,
                        status: FitStatus::BadStart,
                    });
                };
                (self.cost, self.a, self.g) = (c, a, g);
                self.lambda = cfg.lambda0;
            }
            Phase::Trial => match res {
                Some((c, a1, g1)) if c <= self.cost => {
                    let rel = (self.cost - c) / c.max(1e-300);
                    self.theta = self.trial;
                    self.cost = c;
                    self.a = a1;
                    self.g = g1;
                    self.lambda = (self.lambda * 0.1).max(1e-9);
                    if rel < cfg.rel_tol || self.small_step {
                        self.status = FitStatus::Converged;
                        return self.finish_iterating(scale_chi2);
                    }
                }
                _ => {
                    // At the minimum to within rounding, no step lowers the cost.
                    if self.small_step && self.lambda > 1.0 {
                        self.status = FitStatus::Converged;
                        return self.finish_iterating(scale_chi2);
                    }
                    self.lambda *= 10.0;
                    if self.lambda > 1e12 {
                        self.status = FitStatus::Singular;
                        return self.finish_iterating(scale_chi2);
                    }
                }
            },
            Phase::Fisher => {
                let crlb_var = match res {
                    Some((_, f, _)) => diag_of_inverse(&f, 1.0),
                    None => [f64::NAN; P],
                };
                return self.done(crlb_var);
            }
        }
        self.iterate(cfg, scale_chi2, constrain)
    }

    /// Steps until the next trial needs an evaluation, or the fit stops.
    fn iterate(&mut self, cfg: &LmConfig, scale_chi2: bool, mut constrain: impl FnMut(&mut [f64; P])) -> Step<P> {
        while self.it < cfg.max_iter {
            self.it += 1;
            let a = &self.a;
            let mut damped = *a;
            for p in 0..P {
                damped[p][p] += self.lambda * a[p][p].max(1e-12);
            }
            let Some(l) = cholesky(&damped) else {
                self.lambda *= 10.0;
                if self.lambda > 1e12 {
                    self.status = FitStatus::Singular;
                    break;
                }
                continue;
            };
            let delta = cholesky_solve(&l, &self.g);
            // The quadratic model predicts the cost decrease 2δᵀg − δᵀAδ (our g is
            // minus half the gradient). When even that is below the tolerance, θ
            // is the minimum to within it: stop without evaluating the step
            // (saves one model pass per fit; the cost is the same to 10⁻⁷).
            if self.lambda < 1e-2 {
                let mut pred = 0.0;
                for p in 0..P {
                    let ad: f64 = (0..P).map(|q| a[p][q] * delta[q]).sum();
                    pred += delta[p] * (2.0 * self.g[p] - ad);
                }
                if pred >= 0.0 && pred < cfg.rel_tol * self.cost {
                    self.status = FitStatus::Converged;
                    break;
                }
            }
            let mut trial = self.theta;
            for p in 0..P {
                trial[p] += delta[p];
            }
            constrain(&mut trial);
            self.small_step =
                (0..P).all(|p| (trial[p] - self.theta[p]).abs() <= cfg.step_tol * (1.0 + self.theta[p].abs()));
            self.trial = trial;
            self.phase = Phase::Trial;
            return Step::Eval(EvalRequest {
                theta: trial,
                fisher: false,
            });
        }
        self.finish_iterating(scale_chi2)
    }

    /// The fit's result with Cramér–Rao variances `crlb_var`; a converged
    /// position outside its box is [`FitStatus::LeftRoi`], and a converged
    /// fit whose covariance or Fisher information cannot be inverted (a
    /// variance not finite: a parameter the data do not determine, as an
    /// emitter stacked on another) is [`FitStatus::Singular`], not a result
    /// without errors.
    fn done(&self, crlb_var: [f64; P]) -> Step<P> {
        let mut status = self.status;
        if status == FitStatus::Converged && !self.var.iter().chain(&crlb_var).all(|v| v.is_finite()) {
            status = FitStatus::Singular;
        }
        if status == FitStatus::Converged {
            let (x, y) = (self.theta[self.xy.0], self.theta[self.xy.1]);
            if !self.bounds.contains(x, y) {
                status = FitStatus::LeftRoi;
            }
        }
        Step::Done(FitOutput {
            theta: self.theta,
            var: self.var,
            crlb_var,
            cost: self.cost,
            dof: self.dof,
            iterations: self.it,
            status,
        })
    }

    /// The iterations are over: the errors from the normal matrix, then the
    /// Fisher information at θ — which an estimator whose curvature is the
    /// Fisher information (the MLE's scoring) already has in its normal
    /// matrix: its fit ends here, one evaluation earlier.
    fn finish_iterating(&mut self, scale_chi2: bool) -> Step<P> {
        // The reduced χ² absorbs a noise model that understates the scatter
        // (model mismatch, a misestimated gain); it never shrinks the errors:
        // at low background eq. 9's "+1" and max(d, 0) overstate the noise,
        // χ²/dof falls to 0.6–0.8, and scaling by it would report errors
        // below the Cramér–Rao bound.
        let scale = if scale_chi2 && self.dof > 0 {
            (self.cost / self.dof as f64).max(1.0)
        } else {
            1.0
        };
        self.var = diag_of_inverse(&self.a, scale);
        if self.fisher_curvature {
            return self.done(diag_of_inverse(&self.a, 1.0));
        }
        self.phase = Phase::Fisher;
        Step::Eval(EvalRequest {
            theta: self.theta,
            fisher: true,
        })
    }
}
