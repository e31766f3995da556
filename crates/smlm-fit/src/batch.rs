//! Batched fitting: up to [`LANES`] fits of equal-size ROIs advance
//! together, one ROI per SIMD lane, for any PSF model that says how to
//! evaluate [`LANES`] parameter vectors at once ([`LaneModel`]). Each fit is
//! the same [`LmLane`] state machine that [`crate::fit`] drives; a lane whose
//! fit ends takes the next ROI, so the lanes stay full while ROIs remain.
//!
//! A model gets the batch through the generic lane path: it fills μ and
//! ∂μ/∂θ of a row of pixels for every lane ([`LaneModel::lane_row`]), and
//! [`lane_normal_equations_generic`] accumulates the normal equations,
//! vectorized across lanes. A model may override
//! [`LaneModel::lane_normal_equations`] with a structure-aware evaluation:
//! the separable ones ([`crate::Gauss2d`], [`crate::Astig3d`]) use
//! [`crate::separable_lanes::SeparableLanes`], the same arithmetic in the same order as their single
//! fit's normal equations, so a batched fit gives bit for bit what the
//! single fit gives (tested). Through the generic path the results agree with
//! the single fit to rounding (the sums are taken in another order; ≤ 3·10⁻¹³
//! standard errors measured on the astigmatic model, [`GenericLanes`]), at
//! ~1.2–1.3× the separable path's time per fit.
//!
//! Why: one 11×11 fit is a chain of dependent scalar multiply-adds (~4 µs);
//! eight side by side fill the vector units. Used where the CPU has
//! AVX-512F or AVX2 with FMA (the single fit's FMA arithmetic); elsewhere
//! [`FitBatch::available`] is false and callers fit one by one.

use crate::estimator::Estimator;
use crate::fastmath;
use crate::gauss2d::Gauss2d;
use crate::lm::{mark_at_bound, EvalRequest, FisherWeights, FitOutput, LmConfig, LmLane, PositionBox, Step};
use crate::model::{NormalEq, PsfModel, Roi};

/// Fits per batch (f64 lanes of one AVX-512 register).
pub const LANES: usize = 8;

/// One f64 per lane: lane l holds fit l's value.
pub type Lanes = [f64; LANES];
pub(crate) const ZERO: Lanes = [0.0; LANES];

/// A PSF model that evaluates [`LANES`] parameter vectors at once on
/// equal-size ROIs, for [`FitBatch`].
///
/// A new model implements [`lane_scratch`](Self::lane_scratch),
/// [`lane_begin`](Self::lane_begin) and [`lane_row`](Self::lane_row) (μ and
/// ∂μ/∂θ per pixel, lane-wise) and gets the generic accumulation of the
/// normal equations; it may override
/// [`lane_normal_equations`](Self::lane_normal_equations) where its structure
/// gives the same sums faster. Every method is called from code compiled for
/// AVX-512 or AVX2 + FMA and must be `#[inline(always)]` to run there (an
/// out-of-line method runs, correct but scalar, without them). The model's
/// [`PsfModel::constrain`] and [`PsfModel::at_bound`] may read only the
/// ROI's size: the batch holds the ROIs' prepared terms, not the ROIs.
pub trait LaneModel<const P: usize>: PsfModel<P> + Sized {
    /// Whether batching pays for this model: false where its single fit is
    /// as fast (a model whose evaluation is already vectorized across the
    /// pixels, and whose per-lane work the batch cannot share). Callers
    /// that choose between a batch and single fits read it; the batch
    /// itself works either way.
    const BATCH_PAYS: bool = true;

    /// The lane evaluation's working memory for w×h ROIs, made once per
    /// batch ([`FitBatch::new`]): nothing is allocated per evaluation.
    type LaneScratch: Clone + std::fmt::Debug;

    /// Scratch for w×h ROIs (panics where the model cannot fit that size).
    fn lane_scratch(w: usize, h: usize) -> Self::LaneScratch;

    /// Starts an evaluation of every lane l at θ = `th[·][l]` on w×h ROIs
    /// (e.g. the per-axis profiles); [`lane_row`](Self::lane_row) follows
    /// for each row.
    fn lane_begin(&self, s: &mut Self::LaneScratch, th: &[Lanes; P], w: usize, h: usize);

    /// μ (e⁻) and ∂μ/∂θ of row `r`'s pixels for every lane, after
    /// [`lane_begin`](Self::lane_begin): `mu[c][l]`, `jac[c][p][l]` for the
    /// row's columns c < w (`mu.len() == jac.len() == w`).
    fn lane_row(&self, s: &Self::LaneScratch, th: &[Lanes; P], r: usize, mu: &mut [Lanes], jac: &mut [[Lanes; P]]);

    /// The normal equations of every lane under estimator `E`, or under the
    /// Fisher weights where `fisher[l]` (`ANY_FISHER`: some lane is); None
    /// where the estimator rejects a lane's model. Default: the generic path
    /// ([`lane_normal_equations_generic`]).
    #[inline(always)]
    fn lane_normal_equations<E: Estimator, const ANY_FISHER: bool>(
        &self,
        s: &mut Self::LaneScratch,
        rois: &mut LaneRois<P>,
        th: &[Lanes; P],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<P>>; LANES] {
        lane_normal_equations_generic::<Self, E, ANY_FISHER, P>(self, s, rois, th, fisher)
    }
}

/// The batch's ROIs as an evaluation sees them: each pixel's three terms
/// from [`Estimator::prepare`], pixel-major (`[pixel][lane]`, row-major
/// pixels), and working rows (one row of log terms, μ and ∂μ/∂θ).
#[derive(Debug, Clone)]
pub struct LaneRois<const P: usize> {
    w: usize,
    h: usize,
    pub(crate) d: Vec<Lanes>,
    pub(crate) wt: Vec<Lanes>,
    pub(crate) rn: Vec<Lanes>,
    /// One row's log terms of the MLE cost, [column][lane].
    pub(crate) log_coef: Vec<Lanes>,
    pub(crate) log_arg: Vec<Lanes>,
    /// One row's μ and ∂μ/∂θ (the generic path), [column][lane].
    mu: Vec<Lanes>,
    jac: Vec<[Lanes; P]>,
}

impl<const P: usize> LaneRois<P> {
    fn new(w: usize, h: usize) -> Self {
        let n = w * h;
        LaneRois {
            w,
            h,
            d: vec![ZERO; n],
            wt: vec![ZERO; n],
            rn: vec![ZERO; n],
            log_coef: vec![ZERO; w.next_multiple_of(8)],
            log_arg: vec![[1.0; LANES]; w.next_multiple_of(8)],
            mu: vec![ZERO; w],
            jac: vec![[ZERO; P]; w],
        }
    }

    /// ROI size (px).
    pub fn size(&self) -> (usize, usize) {
        (self.w, self.h)
    }
}

/// A pixel's cost, curvature and residual weights and log term
/// (`(rest, h, r, coef, arg)`, see [`Estimator::pixel_lane`]) under `E`, or
/// under the Fisher weights where `fisher` (only if `ANY_FISHER`): both
/// computed and one chosen, with no branch, so the lanes vectorize.
#[inline(always)]
pub(crate) fn pixel_terms<E: Estimator, const ANY_FISHER: bool>(
    q: [f64; 3],
    mu: f64,
    fisher: bool,
) -> (f64, f64, f64, f64, f64) {
    let (ec, eh, er, co, ar) = E::pixel_lane(q, mu);
    if ANY_FISHER && fisher {
        let (fc, fh, fr) = FisherWeights::pixel(q[0], mu, q[1], q[2]).unwrap_or((0.0, 0.0, 0.0));
        (fc, fh, fr, 0.0, 1.0)
    } else {
        (ec, eh, er, co, ar)
    }
}

/// Adds a row's log terms Σ coef·ln(arg) to each lane's cost as
/// [`crate::gauss2d`]'s `log_sum` does: 8 partial sums over columns
/// c ≡ j (mod 8), added in order.
#[inline(always)]
pub(crate) fn add_row_logs(log_coef: &[Lanes], log_arg: &[Lanes], w: usize, cost: &mut Lanes) {
    let mut acc = [ZERO; 8];
    for c in 0..w.next_multiple_of(8) {
        let (co, ar) = if c < w {
            (log_coef[c], log_arg[c])
        } else {
            (ZERO, [1.0; LANES])
        };
        for l in 0..LANES {
            acc[c % 8][l] += co[l] * fastmath::ln(ar[l]);
        }
    }
    for l in 0..LANES {
        let mut sum = 0.0;
        for j in 0..8 {
            sum += acc[j][l];
        }
        cost[l] += sum;
    }
}

/// Each lane's normal equations from the lower triangle of `a`: None where
/// its cost is not finite (a rejected model is NaN).
#[inline(always)]
pub(crate) fn lanes_out<const P: usize>(
    cost: &Lanes,
    a: &[[Lanes; P]; P],
    g: &[Lanes; P],
) -> [Option<NormalEq<P>>; LANES] {
    let mut out = [None; LANES];
    for l in 0..LANES {
        if !cost[l].is_finite() {
            continue;
        }
        let mut m = [[0.0; P]; P];
        let mut v = [0.0; P];
        for p in 0..P {
            for q in 0..=p {
                m[p][q] = a[p][q][l];
                m[q][p] = a[p][q][l];
            }
            v[p] = g[p][l];
        }
        out[l] = Some((cost[l], m, v));
    }
    out
}

/// The generic lane path: every lane's normal equations Σ h·J·Jᵀ, Σ r·J
/// and cost from the model's μ and ∂μ/∂θ per row ([`LaneModel::lane_row`]),
/// with fused multiply-adds, vectorized across lanes. Written once for
/// every model; the sums run pixel by pixel in row-major order.
#[inline(always)]
pub fn lane_normal_equations_generic<M, E, const ANY_FISHER: bool, const P: usize>(
    model: &M,
    s: &mut M::LaneScratch,
    rois: &mut LaneRois<P>,
    th: &[Lanes; P],
    fisher: &[bool; LANES],
) -> [Option<NormalEq<P>>; LANES]
where
    M: LaneModel<P>,
    E: Estimator,
{
    let (w, h) = (rois.w, rois.h);
    model.lane_begin(s, th, w, h);
    let mut a = [[ZERO; P]; P];
    let mut g = [ZERO; P];
    let mut cost = ZERO;
    for r in 0..h {
        let LaneRois {
            d,
            wt,
            rn,
            log_coef,
            log_arg,
            mu,
            jac,
            ..
        } = rois;
        let (mu, jac) = (&mut mu[..w], &mut jac[..w]);
        model.lane_row(s, th, r, mu, jac);
        let row = r * w;
        let (dr, wr, rr_) = (&d[row..row + w], &wt[row..row + w], &rn[row..row + w]);
        for c in 0..w {
            let j = &jac[c];
            // One loop over the lanes holding everything (the parameters'
            // loops unroll inside it): it vectorizes as one vector
            // operation per step, the accumulators in registers. (Separate
            // loops over the lanes per parameter stayed scalar.)
            let (mut cos, mut ars) = (ZERO, [1.0; LANES]);
            for l in 0..LANES {
                let (cc, hh, rr, co, ar) =
                    pixel_terms::<E, ANY_FISHER>([dr[c][l], wr[c][l], rr_[c][l]], mu[c][l], fisher[l]);
                cos[l] = co;
                ars[l] = ar;
                cost[l] += cc;
                for p in 0..P {
                    let jp = j[p][l];
                    let hj = hh * jp;
                    g[p][l] = rr.mul_add(jp, g[p][l]);
                    // (Not `0..=p`: an inclusive range kept the loop scalar.)
                    for q in 0..p + 1 {
                        a[p][q][l] = hj.mul_add(j[q][l], a[p][q][l]);
                    }
                }
            }
            if E::SPLIT_LOG {
                log_coef[c] = cos;
                log_arg[c] = ars;
            }
        }
        if E::SPLIT_LOG {
            add_row_logs(log_coef, log_arg, w, &mut cost);
        }
    }
    lanes_out(&cost, &a, &g)
}

/// Model `M` through the generic lane path only: its
/// [`LaneModel::lane_row`], never its structure-aware
/// [`LaneModel::lane_normal_equations`]; everything else (start, bounds,
/// single fit) is `M`'s. To test and time that path on a model that has
/// both (it is the path a model without structure gets).
#[derive(Debug, Clone)]
pub struct GenericLanes<M>(pub M);

impl<M: LaneModel<P>, const P: usize> PsfModel<P> for GenericLanes<M> {
    const NAMES: [&'static str; P] = M::NAMES;
    const X: usize = M::X;
    const Y: usize = M::Y;
    const PHOTONS: usize = M::PHOTONS;

    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; P] {
        self.0.start(roi, x_px, y_px)
    }

    fn constrain(&self, theta: &mut [f64; P], roi: &Roi) {
        self.0.constrain(theta, roi)
    }

    fn at_bound(&self, theta: &[f64; P], w: usize, h: usize) -> bool {
        self.0.at_bound(theta, w, h)
    }

    fn eval<F: FnMut(usize, f64, &[f64; P])>(&mut self, theta: &[f64; P], w: usize, h: usize, visit: F) {
        self.0.eval(theta, w, h, visit)
    }

    fn normal_equations<E: Estimator>(&mut self, theta: &[f64; P], roi: &Roi) -> Option<NormalEq<P>> {
        self.0.normal_equations::<E>(theta, roi)
    }
}

impl<M: LaneModel<P>, const P: usize> LaneModel<P> for GenericLanes<M> {
    type LaneScratch = M::LaneScratch;

    fn lane_scratch(w: usize, h: usize) -> Self::LaneScratch {
        M::lane_scratch(w, h)
    }

    #[inline(always)]
    fn lane_begin(&self, s: &mut Self::LaneScratch, th: &[Lanes; P], w: usize, h: usize) {
        self.0.lane_begin(s, th, w, h)
    }

    #[inline(always)]
    fn lane_row(&self, s: &Self::LaneScratch, th: &[Lanes; P], r: usize, mu: &mut [Lanes], jac: &mut [[Lanes; P]]) {
        self.0.lane_row(s, th, r, mu, jac)
    }
}

/// A lane's fit: the caller's job id and the LM state with its pending evaluation.
#[derive(Debug, Clone, Copy)]
struct Busy<const P: usize> {
    job: usize,
    lm: LmLane<P>,
    req: EvalRequest<P>,
}

/// Whether this CPU runs batched evaluations (FMA; else fit one by one).
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Up to [`LANES`] fits of model `M` (P parameters) on w×h ROIs; buffers
/// are sized once per ROI size. The defaults are the 2-D Gaussian.
#[derive(Debug, Clone)]
pub struct FitBatch<M: LaneModel<P> = Gauss2d, const P: usize = 5> {
    w: usize,
    h: usize,
    lanes: [Option<Busy<P>>; LANES],
    /// The lanes' ROIs as the estimator prepared them.
    rois: LaneRois<P>,
    /// The model's lane scratch.
    scratch: M::LaneScratch,
    /// A pushed ROI's prepared terms, the three one after another.
    prep: Vec<f64>,
}

/// `E::prepare` of every pixel of `roi` into `out` (three runs of the ROI's
/// length), on the widest vector unit the CPU has.
fn prepare<E: Estimator>(roi: &Roi, out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            return unsafe { prepare_avx512::<E>(roi, out) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { prepare_avx2::<E>(roi, out) };
        }
    }
    prepare_any::<E>(roi, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn prepare_avx512<E: Estimator>(roi: &Roi, out: &mut [f64]) {
    prepare_any::<E>(roi, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn prepare_avx2<E: Estimator>(roi: &Roi, out: &mut [f64]) {
    prepare_any::<E>(roi, out)
}

#[inline(always)]
fn prepare_any<E: Estimator>(roi: &Roi, out: &mut [f64]) {
    let n = roi.len();
    let (qa, rest) = out.split_at_mut(n);
    let (qb, qc) = rest.split_at_mut(n);
    let (d, w, rn) = (&roi.data[..n], &roi.weight[..n], &roi.rn_var_e2[..n]);
    for i in 0..n {
        let [a, b, c] = E::prepare(d[i] as f64, w[i] as f64, rn[i] as f64);
        qa[i] = a;
        qb[i] = b;
        qc[i] = c;
    }
}

impl FitBatch {
    /// Whether this CPU runs the batched evaluation (else fit one by one);
    /// the same for every model ([`available`]).
    pub fn available() -> bool {
        available()
    }
}

impl<M: LaneModel<P>, const P: usize> FitBatch<M, P> {
    /// A batch for w×h ROIs (within the model's limits, e.g. `MAX_SIDE`).
    pub fn new(w: usize, h: usize) -> Self {
        FitBatch {
            w,
            h,
            lanes: [None; LANES],
            rois: LaneRois::new(w, h),
            scratch: M::lane_scratch(w, h),
            prep: Vec::new(),
        }
    }

    /// ROI size (px).
    pub fn size(&self) -> (usize, usize) {
        (self.w, self.h)
    }

    /// True if a lane is free for [`push`](Self::push).
    pub fn has_room(&self) -> bool {
        self.lanes.iter().any(|l| l.is_none())
    }

    /// True if no fit is in progress.
    pub fn is_empty(&self) -> bool {
        self.lanes.iter().all(|l| l.is_none())
    }

    /// Starts fitting `roi` (this batch's size) from `start` in a free lane,
    /// as job `job`, its position to converge inside `bounds`, under
    /// estimator `E` (the one [`step`](Self::step) is then called with).
    /// Panics if no lane is free or the size differs.
    pub fn push<E: Estimator>(&mut self, job: usize, model: &M, roi: &Roi, start: [f64; P], bounds: PositionBox) {
        assert_eq!(
            (roi.width, roi.height),
            (self.w, self.h),
            "ROI size differs from the batch's"
        );
        let l = self.lanes.iter().position(|l| l.is_none()).expect("a free lane");
        // The estimator's per-pixel terms, once per fit (E::prepare), in
        // contiguous rows (vectorized), then into the lane.
        let n = self.w * self.h;
        self.prep.resize(3 * n, 0.0);
        prepare::<E>(roi, &mut self.prep);
        let (qa, rest) = self.prep.split_at(n);
        let (qb, qc) = rest.split_at(n);
        let r = &mut self.rois;
        for i in 0..n {
            r.d[i][l] = qa[i];
            r.wt[i][l] = qb[i];
            r.rn[i][l] = qc[i];
        }
        let (lm, req) = LmLane::new(start, roi.len(), (M::X, M::Y), bounds, |t| model.constrain(t, roi));
        let lm = lm.with_fisher_curvature(E::FISHER_CURVATURE);
        self.lanes[l] = Some(Busy { job, lm, req });
    }

    /// One batched evaluation and one LM step of every busy lane under
    /// estimator `E`; finished fits go to `done(job, output)`, and their
    /// lanes are free again.
    pub fn step<E: Estimator>(&mut self, model: &M, cfg: &LmConfig, mut done: impl FnMut(usize, FitOutput<P>)) {
        let Some(first) = self.lanes.iter().flatten().next().map(|b| b.req) else {
            return;
        };
        // Idle lanes compute a copy of a busy one (results unused).
        let mut th = [ZERO; P];
        let mut fisher = [false; LANES];
        for (l, lane) in self.lanes.iter().enumerate() {
            let r = lane.map_or(first, |b| b.req);
            for p in 0..P {
                th[p][l] = r.theta[p];
            }
            fisher[l] = r.fisher;
        }
        let res = self.eval::<E>(model, &th, &fisher);
        let (w, h) = (self.w, self.h);
        // A lane model's constrain reads only the ROI size.
        let shape = Roi {
            width: w,
            height: h,
            data: &[],
            weight: &[],
            rn_var_e2: &[],
        };
        for (l, lane) in self.lanes.iter_mut().enumerate() {
            let Some(b) = lane else { continue };
            match b
                .lm
                .feed(res[l], cfg, E::SCALE_BY_REDUCED_CHI2, |t| model.constrain(t, &shape))
            {
                Step::Eval(r) => b.req = r,
                Step::Done(mut out) => {
                    mark_at_bound(model, w, h, &mut out);
                    done(b.job, out);
                    *lane = None;
                }
            }
        }
    }

    /// Every lane's normal equations at `th`, on the widest vector unit the
    /// CPU has.
    fn eval<E: Estimator>(
        &mut self,
        model: &M,
        th: &[Lanes; P],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<P>>; LANES] {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
                return unsafe { self.eval_avx512::<E>(model, th, fisher) };
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { self.eval_avx2::<E>(model, th, fisher) };
            }
            if std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports FMA (checked just above).
                return unsafe { self.eval_fma::<E>(model, th, fisher) };
            }
        }
        panic!("FitBatch needs FMA (check FitBatch::available)");
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    unsafe fn eval_avx512<E: Estimator>(
        &mut self,
        model: &M,
        th: &[Lanes; P],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<P>>; LANES] {
        self.eval_any::<E>(model, th, fisher)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn eval_avx2<E: Estimator>(
        &mut self,
        model: &M,
        th: &[Lanes; P],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<P>>; LANES] {
        self.eval_any::<E>(model, th, fisher)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "fma")]
    unsafe fn eval_fma<E: Estimator>(
        &mut self,
        model: &M,
        th: &[Lanes; P],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<P>>; LANES] {
        self.eval_any::<E>(model, th, fisher)
    }

    /// Most evaluations have no Fisher lane: they skip its weights (a
    /// division per pixel).
    #[inline(always)]
    fn eval_any<E: Estimator>(
        &mut self,
        model: &M,
        th: &[Lanes; P],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<P>>; LANES] {
        if fisher.iter().any(|&f| f) {
            model.lane_normal_equations::<E, true>(&mut self.scratch, &mut self.rois, th, fisher)
        } else {
            model.lane_normal_equations::<E, false>(&mut self.scratch, &mut self.rois, th, fisher)
        }
    }
}
