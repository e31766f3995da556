//! Batched fitting of the integrated Gaussian: up to [`LANES`] fits of
//! equal-size ROIs advance together, one ROI per SIMD lane. Each fit is the
//! same [`LmLane`] state machine that [`crate::fit`] drives, and each lane's
//! evaluation is the same arithmetic as [`Gauss2d`]'s separable normal
//! equations, in the same order, so a batched fit gives bit for bit what
//! the single fit gives (tested). A lane whose fit ends takes the next ROI,
//! so the lanes stay full while ROIs remain.
//!
//! Why: one 11×11 fit is a chain of dependent scalar multiply-adds (~4 µs);
//! eight side by side fill the vector units. Used where the CPU has
//! AVX-512F or AVX2 with FMA (the single fit's FMA arithmetic); elsewhere
//! [`FitBatch::available`] is false and callers fit one by one.

use crate::estimator::Estimator;
use crate::fastmath;
use crate::gauss2d::{erfcc_poly, Gauss2d, INV_SQRT_2PI, MAX_SIDE, SQRT_2};
use crate::lm::{mark_at_bound, EvalRequest, FisherWeights, FitOutput, LmConfig, LmLane, PositionBox, Step};
use crate::model::{NormalEq, PsfModel, Roi};

/// Fits per batch (f64 lanes of one AVX-512 register).
pub const LANES: usize = 8;

type V = [f64; LANES];
const ZERO: V = [0.0; LANES];

/// A lane's fit: the caller's job id and the LM state with its pending evaluation.
#[derive(Debug, Clone, Copy)]
struct Busy {
    job: usize,
    lm: LmLane<5>,
    req: EvalRequest<5>,
}

/// Up to [`LANES`] fits of w×h ROIs; buffers are sized once per ROI size.
#[derive(Debug, Clone)]
pub struct FitBatch {
    w: usize,
    h: usize,
    lanes: [Option<Busy>; LANES],
    /// ROI data, weights and read-noise variance as the estimator prepared
    /// them ([`Estimator::prepare`]), pixel-major: [pixel][lane].
    d: Vec<V>,
    wt: Vec<V>,
    rn: Vec<V>,
    /// Edges of both axes (x first), [edge][lane]: offset, exp(−u²), erfc(|u|).
    et: Vec<V>,
    eg: Vec<V>,
    eq: Vec<V>,
    /// Per-pixel profiles of both axes (x first): value, ∂/∂centre, ∂/∂σ.
    pe: Vec<V>,
    pd: Vec<V>,
    ps: Vec<V>,
    /// One row's log terms of the MLE cost, [column][lane].
    log_coef: Vec<V>,
    log_arg: Vec<V>,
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
    /// A batch for w×h ROIs (w, h ≤ [`MAX_SIDE`]).
    pub fn new(w: usize, h: usize) -> Self {
        assert!(w <= MAX_SIDE && h <= MAX_SIDE, "ROI larger than the model supports");
        let (n, ne) = (w * h, w + h + 2);
        FitBatch {
            w,
            h,
            lanes: [None; LANES],
            d: vec![ZERO; n],
            wt: vec![ZERO; n],
            rn: vec![ZERO; n],
            et: vec![ZERO; ne],
            eg: vec![ZERO; ne],
            eq: vec![ZERO; ne],
            pe: vec![ZERO; w + h],
            pd: vec![ZERO; w + h],
            ps: vec![ZERO; w + h],
            log_coef: vec![ZERO; w.next_multiple_of(8)],
            log_arg: vec![[1.0; LANES]; w.next_multiple_of(8)],
            prep: Vec::new(),
        }
    }

    /// Whether this CPU runs the batched evaluation (else fit one by one).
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
    pub fn push<E: Estimator>(&mut self, job: usize, model: &Gauss2d, roi: &Roi, start: [f64; 5], bounds: PositionBox) {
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
        for i in 0..n {
            self.d[i][l] = qa[i];
            self.wt[i][l] = qb[i];
            self.rn[i][l] = qc[i];
        }
        let xy = (<Gauss2d as PsfModel<5>>::X, <Gauss2d as PsfModel<5>>::Y);
        let (lm, req) = LmLane::new(start, roi.len(), xy, bounds, |t| model.constrain(t, roi));
        let lm = lm.with_fisher_curvature(E::FISHER_CURVATURE);
        self.lanes[l] = Some(Busy { job, lm, req });
    }

    /// One batched evaluation and one LM step of every busy lane under
    /// estimator `E`; finished fits go to `done(job, output)`, and their
    /// lanes are free again.
    pub fn step<E: Estimator>(&mut self, model: &Gauss2d, cfg: &LmConfig, mut done: impl FnMut(usize, FitOutput<5>)) {
        let Some(first) = self.lanes.iter().flatten().next().map(|b| b.req) else {
            return;
        };
        // Idle lanes compute a copy of a busy one (results unused).
        let mut th = [[0.0; LANES]; 5];
        let mut fisher = [false; LANES];
        for (l, lane) in self.lanes.iter().enumerate() {
            let r = lane.map_or(first, |b| b.req);
            for p in 0..5 {
                th[p][l] = r.theta[p];
            }
            fisher[l] = r.fisher;
        }
        let res = self.eval::<E>(&th, &fisher);
        let (w, h) = (self.w, self.h);
        // Gauss2d's constrain reads only the ROI size.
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

    fn eval<E: Estimator>(&mut self, th: &[V; 5], fisher: &[bool; LANES]) -> [Option<NormalEq<5>>; LANES] {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
                return unsafe { self.eval_avx512::<E>(th, fisher) };
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { self.eval_avx2::<E>(th, fisher) };
            }
            if std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports FMA (checked just above).
                return unsafe { self.eval_fma::<E>(th, fisher) };
            }
        }
        panic!("FitBatch needs FMA (check FitBatch::available)");
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    unsafe fn eval_avx512<E: Estimator>(
        &mut self,
        th: &[V; 5],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<5>>; LANES] {
        self.eval_any::<E>(th, fisher)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn eval_avx2<E: Estimator>(&mut self, th: &[V; 5], fisher: &[bool; LANES]) -> [Option<NormalEq<5>>; LANES] {
        self.eval_any::<E>(th, fisher)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "fma")]
    unsafe fn eval_fma<E: Estimator>(&mut self, th: &[V; 5], fisher: &[bool; LANES]) -> [Option<NormalEq<5>>; LANES] {
        self.eval_any::<E>(th, fisher)
    }

    /// Most evaluations have no Fisher lane: they skip its weights (a
    /// division per pixel).
    #[inline(always)]
    fn eval_any<E: Estimator>(&mut self, th: &[V; 5], fisher: &[bool; LANES]) -> [Option<NormalEq<5>>; LANES] {
        if fisher.iter().any(|&f| f) {
            self.eval_lanes::<E, true>(th, fisher)
        } else {
            self.eval_lanes::<E, false>(th, fisher)
        }
    }

    /// [`Gauss2d`]'s normal equations (fast profile, FMA row sums) for every
    /// lane: lane l at θ = th[·][l] under `E`, or the Fisher weights where
    /// `fisher[l]`.
    #[inline(always)]
    fn eval_lanes<E: Estimator, const ANY_FISHER: bool>(
        &mut self,
        th: &[V; 5],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<5>>; LANES] {
        let (w, h) = (self.w, self.h);
        let [x, y, n, b, s] = *th;
        // Edges (Edges::compute, lane-wise).
        let mut k = ZERO;
        for l in 0..LANES {
            k[l] = 1.0 / (SQRT_2 * s[l]);
        }
        // Offsets from the centre (x edges, then y edges) and u = t·k; then
        // exp(−u²) and erfc(|u|) in one flat loop over every (edge, lane),
        // which vectorizes fully.
        for i in 0..w + h + 2 {
            let (o, c) = if i <= w {
                (i as f64, &x)
            } else {
                ((i - w - 1) as f64, &y)
            };
            let (et, eu) = (&mut self.et[i], &mut self.eq[i]);
            for l in 0..LANES {
                et[l] = o - c[l];
                eu[l] = et[l] * k[l];
            }
        }
        let ne = w + h + 2;
        for (g, q) in self.eg[..ne]
            .as_flattened_mut()
            .iter_mut()
            .zip(self.eq[..ne].as_flattened_mut())
        {
            let u = *q;
            *g = fastmath::exp(-u * u);
            let tt = 1.0 / (1.0 + 0.5 * u.abs());
            *q = tt * *g * fastmath::exp(erfcc_poly(tt));
        }
        // Pixel profiles (Edges::pixels): x pixels 0..w from edges 0..=w,
        // y pixels w..w+h from edges w+1..=w+h+1.
        let (mut a_, mut a_s) = (ZERO, ZERO);
        for l in 0..LANES {
            a_[l] = INV_SQRT_2PI / s[l];
            // (a/σ) once per lane, not per pixel: the same quotient.
            a_s[l] = a_[l] / s[l];
        }
        for j in 0..w + h {
            let e0 = if j < w { j } else { j + 1 };
            let (t0, t1) = (self.et[e0], self.et[e0 + 1]);
            let (g0, g1) = (self.eg[e0], self.eg[e0 + 1]);
            let (q0, q1) = (self.eq[e0], self.eq[e0 + 1]);
            for l in 0..LANES {
                self.pe[j][l] = if t0[l] >= 0.0 {
                    0.5 * (q0[l] - q1[l])
                } else if t1[l] <= 0.0 {
                    0.5 * (q1[l] - q0[l])
                } else {
                    1.0 - 0.5 * (q0[l] + q1[l])
                };
                self.pd[j][l] = a_[l] * (g0[l] - g1[l]);
                self.ps[j][l] = a_s[l] * (t0[l] * g0[l] - t1[l] * g1[l]);
            }
        }
        let mut a = [[ZERO; 5]; 5];
        let mut g = [ZERO; 5];
        let mut cost = ZERO;
        for r in 0..h {
            let (ey, dey, dsy) = (self.pe[w + r], self.pd[w + r], self.ps[w + r]);
            let (mut ney, mut ndey, mut ndsy) = (ZERO, ZERO, ZERO);
            for l in 0..LANES {
                ney[l] = n[l] * ey[l];
                ndey[l] = n[l] * dey[l];
                ndsy[l] = n[l] * dsy[l];
            }
            let [mut dd, mut de, mut ds, mut d1, mut ee, mut es, mut e1, mut ss, mut s1, mut one] = [ZERO; 10];
            let [mut rd, mut re, mut rs, mut r1] = [ZERO; 4];
            let row = r * w;
            // Row slices of exactly w: the loop below indexes with no bounds checks.
            let (pe, pd, ps) = (&self.pe[..w], &self.pd[..w], &self.ps[..w]);
            let (dr, wr, rr_) = (&self.d[row..row + w], &self.wt[row..row + w], &self.rn[row..row + w]);
            for c in 0..w {
                let (ex, dex, dsx) = (pe[c], pd[c], ps[c]);
                let (di, wi, ri) = (&dr[c], &wr[c], &rr_[c]);
                // Log terms gathered in registers, stored after the lanes
                // (a store into `self` inside would keep the loop scalar).
                let (mut cos, mut ars) = (ZERO, [1.0; LANES]);
                for l in 0..LANES {
                    let mu = ney[l] * ex[l] + b[l];
                    // Both weightings, then a per-lane choice (no branch, so
                    // the lanes vectorize); a rejected model gives NaN, and
                    // the lane's evaluation is None below, as in the single fit.
                    let (ec, eh, er, co, ar) = E::pixel_lane([di[l], wi[l], ri[l]], mu);
                    let (cc, hh, rr, co, ar) = if ANY_FISHER && fisher[l] {
                        let (fc, fh, fr) = FisherWeights::pixel(di[l], mu, wi[l], ri[l]).unwrap_or((0.0, 0.0, 0.0));
                        (fc, fh, fr, 0.0, 1.0)
                    } else {
                        (ec, eh, er, co, ar)
                    };
                    cos[l] = co;
                    ars[l] = ar;
                    cost[l] += cc;
                    let (hd, he, hs) = (hh * dex[l], hh * ex[l], hh * dsx[l]);
                    dd[l] = hd.mul_add(dex[l], dd[l]);
                    de[l] = hd.mul_add(ex[l], de[l]);
                    ds[l] = hd.mul_add(dsx[l], ds[l]);
                    d1[l] += hd;
                    ee[l] = he.mul_add(ex[l], ee[l]);
                    es[l] = he.mul_add(dsx[l], es[l]);
                    e1[l] += he;
                    ss[l] = hs.mul_add(dsx[l], ss[l]);
                    s1[l] += hs;
                    one[l] += hh;
                    rd[l] = rr.mul_add(dex[l], rd[l]);
                    re[l] = rr.mul_add(ex[l], re[l]);
                    rs[l] = rr.mul_add(dsx[l], rs[l]);
                    r1[l] += rr;
                }
                if E::SPLIT_LOG {
                    self.log_coef[c] = cos;
                    self.log_arg[c] = ars;
                }
            }
            if E::SPLIT_LOG {
                // Gauss2d's log_sum: 8 partial sums over columns c ≡ j (mod 8),
                // added in order.
                let mut acc = [ZERO; 8];
                for c in 0..w.next_multiple_of(8) {
                    let (co, ar) = if c < w {
                        (self.log_coef[c], self.log_arg[c])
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
            for l in 0..LANES {
                let (ney, ndey, ndsy, ey) = (ney[l], ndey[l], ndsy[l], ey[l]);
                let j4e = ney * es[l] + ndsy * ee[l];
                a[0][0][l] += ney * ney * dd[l];
                a[1][0][l] += ney * ndey * de[l];
                a[2][0][l] += ney * ey * de[l];
                a[3][0][l] += ney * d1[l];
                a[4][0][l] += ney * (ney * ds[l] + ndsy * de[l]);
                a[1][1][l] += ndey * ndey * ee[l];
                a[2][1][l] += ndey * ey * ee[l];
                a[3][1][l] += ndey * e1[l];
                a[4][1][l] += ndey * j4e;
                a[2][2][l] += ey * ey * ee[l];
                a[3][2][l] += ey * e1[l];
                a[4][2][l] += ey * j4e;
                a[3][3][l] += one[l];
                a[4][3][l] += ney * s1[l] + ndsy * e1[l];
                a[4][4][l] += ney * ney * ss[l] + 2.0 * ney * ndsy * es[l] + ndsy * ndsy * ee[l];
                g[0][l] += ney * rd[l];
                g[1][l] += ndey * re[l];
                g[2][l] += ey * re[l];
                g[3][l] += r1[l];
                g[4][l] += ney * rs[l] + ndsy * re[l];
            }
        }
        let mut out = [None; LANES];
        for l in 0..LANES {
            if !cost[l].is_finite() {
                continue;
            }
            let mut m = [[0.0; 5]; 5];
            let mut v = [0.0; 5];
            for p in 0..5 {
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
}
