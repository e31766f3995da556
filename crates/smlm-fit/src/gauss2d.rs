//! The pixel-integrated 2-D Gaussian PSF with a constant background:
//! μ(r, c) = N·Eₓ(c)·E_y(r) + b, with Eₓ(c) = ½[erf((c+1−x)/(√2σ)) − erf((c−x)/(√2σ))].
//! Separable: each evaluation costs 2(w+1) erf and exp, not w·h.

use crate::fastmath;
use crate::model::{NormalEq, PsfModel, Roi};
use crate::Estimator;

/// Largest ROI side (px) the model supports.
pub const MAX_SIDE: usize = 64;

pub(crate) const SQRT_2: f64 = std::f64::consts::SQRT_2;
pub(crate) const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// erfc(|u|) given g = exp(−u²), with a fractional error below 1.2·10⁻⁷
/// everywhere (the Chebyshev fit of Numerical Recipes' `erfcc`):
/// erfc(x) = t·exp(−x² + P(t)), t = 1/(1 + x/2). Relative accuracy in the
/// tails keeps far pixels positive and accurate (the MLE divides by them),
/// and it costs one exp beyond the g the Jacobian needs anyway.
#[inline(always)]
pub fn erfc_abs_with_exp(u: f64, g: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.5 * u.abs());
    t * g * erfcc_poly(t).exp()
}

/// The exponent polynomial P(t) of [`erfc_abs_with_exp`].
#[inline(always)]
pub(crate) fn erfcc_poly(t: f64) -> f64 {
    // Horner from the highest coefficient down (constant loop, unrolled).
    const C: [f64; 10] = [
        0.170_872_77,
        -0.822_152_23,
        1.488_515_87,
        -1.135_203_98,
        0.278_868_07,
        -0.186_288_06,
        0.096_784_18,
        0.374_091_96,
        1.000_023_68,
        -1.265_512_23,
    ];
    let mut p = C[0];
    for c in &C[1..] {
        p = p * t + c;
    }
    p
}

/// Σ coef·ln(arg) over the first `n` slots, in 8-lane chunks (the slots
/// past `n` must hold coef 0, arg 1; MAX_SIDE is a multiple of 8).
#[inline(always)]
pub(crate) fn log_sum(coef: &[f64; MAX_SIDE], arg: &[f64; MAX_SIDE], n: usize) -> f64 {
    let mut acc = [0.0f64; 8];
    for c0 in (0..n).step_by(8) {
        let (c, a) = (&coef[c0..c0 + 8], &arg[c0..c0 + 8]);
        for l in 0..8 {
            acc[l] += c[l] * fastmath::ln(a[l]);
        }
    }
    acc.iter().sum()
}

/// erf(u) from [`erfc_abs_with_exp`].
#[inline(always)]
pub fn erf_with_exp(u: f64, g: f64) -> f64 {
    (1.0 - erfc_abs_with_exp(u, g)).copysign(u)
}

/// Smallest photon count (e⁻) a fit may take.
pub const MIN_PHOTONS: f64 = 1.0;

/// Whether `v` sits on the bound `b` (to 10⁻⁶, relative beyond 1).
#[inline]
pub(crate) fn on_bound(v: f64, b: f64) -> bool {
    (v - b).abs() <= 1e-6 * b.abs().max(1.0)
}

/// The bounds every model with a position and photons shares: photons at
/// their floor, or x, y on their clamp 1 px beyond a w×h ROI.
#[inline]
pub(crate) fn xyn_at_bound(x: f64, y: f64, photons: f64, w: usize, h: usize) -> bool {
    let clamped = |v: f64, n: usize| on_bound(v, -1.0) || on_bound(v, n as f64 + 1.0);
    photons <= MIN_PHOTONS * (1.0 + 1e-9) || clamped(x, w) || clamped(y, h)
}

/// The range of σ (px) a fit of a w×h ROI may take: a quarter pixel to half
/// the ROI's larger side.
pub fn sigma_range_px(w: usize, h: usize) -> (f64, f64) {
    (0.25, 0.5 * (w.max(h) as f64))
}

/// Parameters: [x (px), y (px), N (e⁻), b (e⁻/px), σ (px)].
#[derive(Debug, Clone)]
pub struct Gauss2d {
    /// Start value of σ (px), from the expected PSF.
    pub sigma0_px: f64,
    /// Use libm's erf (≈1 ulp) instead of the 1.5·10⁻⁷ approximation:
    /// for the simulator's ground truth.
    pub exact: bool,
    axes: Axes,
}

/// One axis's pixel profiles.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    /// Integrated profile, its derivative by the centre, and by the width
    /// parameter (σ, or what σ depends on: [`Width::a_s`]) per pixel.
    pub(crate) e: [f64; MAX_SIDE],
    pub(crate) de: [f64; MAX_SIDE],
    pub(crate) ds: [f64; MAX_SIDE],
}

/// One axis's width terms for its profiles: k = 1/(√2σ) for the edges,
/// a = 1/(√(2π)σ) for the derivative by the centre, and a_s = a/σ for the
/// derivative by σ — times dσ/dθ where the fitted parameter θ is not σ but
/// sets it (the astigmatic model's z): the chain rule, folded in once per
/// axis instead of once per pixel.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Width {
    pub(crate) k: f64,
    pub(crate) a: f64,
    pub(crate) a_s: f64,
}

impl Width {
    /// The terms of width σ (px), the derivative by σ itself.
    #[inline(always)]
    pub(crate) fn of(sigma: f64) -> Self {
        let a = INV_SQRT_2PI / sigma;
        Width {
            k: 1.0 / (SQRT_2 * sigma),
            a,
            a_s: a / sigma,
        }
    }

    /// The terms of width σ (px) whose derivative is by a parameter θ with
    /// dσ/dθ = `dsigma`.
    #[inline(always)]
    pub(crate) fn by_param(sigma: f64, dsigma: f64) -> Self {
        let a = INV_SQRT_2PI / sigma;
        Width {
            k: 1.0 / (SQRT_2 * sigma),
            a,
            a_s: a / sigma * dsigma,
        }
    }
}

/// Edge slots for both axes: 2·(MAX_SIDE + 1) edges in whole 8-lane chunks.
const EDGES: usize = (2 * (MAX_SIDE + 1)).div_ceil(8) * 8;

/// Per pixel edge of both axes (x edges first): offset from the centre (px),
/// exp(−u²) and erfc(|u|).
#[derive(Debug, Clone)]
struct Edges {
    t: [f64; EDGES],
    g: [f64; EDGES],
    q: [f64; EDGES],
}

impl Edges {
    /// The nx + 1 edges of the x axis (centre cx, k = 1/(√2σₓ) = `kx`), then
    /// the ny + 1 of the y axis, in fixed 8-lane chunks (two vectorizable
    /// exps each): an 11×11 ROI's 24 edges take 3 chunks. The fast erf of
    /// [`erfc_abs_with_exp`].
    #[inline(always)]
    fn compute(&mut self, cx: f64, nx: usize, kx: f64, cy: f64, ny: usize, ky: f64) {
        let first_y = nx + 1;
        let total = (nx + ny + 2).div_ceil(8) * 8;
        for c0 in (0..total).step_by(8) {
            let (tc, gc, qc) = (
                &mut self.t[c0..c0 + 8],
                &mut self.g[c0..c0 + 8],
                &mut self.q[c0..c0 + 8],
            );
            for l in 0..8 {
                let i = c0 + l;
                let (t, k) = if i < first_y {
                    (i as f64 - cx, kx)
                } else {
                    ((i - first_y) as f64 - cy, ky)
                };
                let u = t * k;
                let g = fastmath::exp(-u * u);
                let tt = 1.0 / (1.0 + 0.5 * u.abs());
                tc[l] = t;
                gc[l] = g;
                qc[l] = tt * g * fastmath::exp(erfcc_poly(tt));
            }
        }
    }

    /// As [`Edges::compute`] with libm's erfc (≈1 ulp) and exp, one edge at a
    /// time: the simulator's ground truth.
    fn compute_exact(&mut self, cx: f64, nx: usize, kx: f64, cy: f64, ny: usize, ky: f64) {
        for i in 0..nx + ny + 2 {
            let (t, k) = if i <= nx {
                (i as f64 - cx, kx)
            } else {
                ((i - nx - 1) as f64 - cy, ky)
            };
            (self.t[i], self.g[i], self.q[i]) = edge(t, k, true);
        }
    }

    /// The n pixels of the axis whose edges start at slot `first`, with
    /// that axis's width terms.
    #[inline(always)]
    fn pixels(&self, first: usize, n: usize, wd: Width, ax: &mut Axis) {
        for i in 0..n {
            let (t0, t1) = (self.t[first + i], self.t[first + i + 1]);
            let (g0, g1) = (self.g[first + i], self.g[first + i + 1]);
            let (q0, q1) = (self.q[first + i], self.q[first + i + 1]);
            (ax.e[i], ax.de[i], ax.ds[i]) = pixel_profile((t0, g0, q0), (t1, g1, q1), wd.a, wd.a_s);
        }
    }
}

/// A pixel edge at offset `t` (px) from the spot's centre, k = 1/(√2σ):
/// (t, exp(−u²), erfc(|u|)) with u = t·k; `exact`: libm's erfc and exp,
/// else the fast ones of [`erfc_abs_with_exp`] ([`Edges::compute`]'s
/// vectorized loop is the same arithmetic).
#[inline(always)]
pub(crate) fn edge(t: f64, k: f64, exact: bool) -> (f64, f64, f64) {
    let u = t * k;
    if exact {
        (t, (-u * u).exp(), libm::erfc(u.abs()))
    } else {
        let g = fastmath::exp(-u * u);
        let tt = 1.0 / (1.0 + 0.5 * u.abs());
        (t, g, tt * g * fastmath::exp(erfcc_poly(tt)))
    }
}

/// One pixel of an axis between its edges (offset from the centre t (px),
/// exp(−u²), erfc(|u|)), with a = 1/(√(2π)σ) and a_s = a/σ (see
/// [`Width`]): the fraction of the spot in it and its derivatives by the
/// centre and by σ. Each edge keeps erfc(|u|) and the sign of u, so a pixel
/// on one side of the centre is a difference of small numbers: tail pixels
/// stay positive and relatively accurate.
#[inline(always)]
pub(crate) fn pixel_profile(
    (t0, g0, q0): (f64, f64, f64),
    (t1, g1, q1): (f64, f64, f64),
    a: f64,
    a_s: f64,
) -> (f64, f64, f64) {
    let e = if t0 >= 0.0 {
        0.5 * (q0 - q1)
    } else if t1 <= 0.0 {
        0.5 * (q1 - q0)
    } else {
        1.0 - 0.5 * (q0 + q1)
    };
    (e, a * (g0 - g1), a_s * (t0 * g0 - t1 * g1))
}

impl Axis {
    fn new() -> Self {
        Axis {
            e: [0.0; MAX_SIDE],
            de: [0.0; MAX_SIDE],
            ds: [0.0; MAX_SIDE],
        }
    }
}

/// A separable spot μ(r, c) = N·Eₓ(c)·E_y(r) + b: both axes' profiles and
/// the row sums of its normal equations with parameters [x, y, N, b, s],
/// where s is σ ([`Gauss2d`]) or any parameter that sets the axes' widths
/// through [`Width::a_s`] (the astigmatic model's z). The batched fitter's
/// lanes ([`crate::separable_lanes::SeparableLanes`]) do the same arithmetic.
#[derive(Debug, Clone)]
pub(crate) struct Axes {
    pub(crate) ex: Axis,
    pub(crate) ey: Axis,
    edges: Box<Edges>,
    /// One row's log terms of the MLE cost (coefficient, argument).
    log_coef: [f64; MAX_SIDE],
    log_arg: [f64; MAX_SIDE],
}

impl Axes {
    pub(crate) fn new() -> Self {
        Axes {
            ex: Axis::new(),
            ey: Axis::new(),
            edges: Box::new(Edges {
                t: [0.0; EDGES],
                g: [0.0; EDGES],
                q: [0.0; EDGES],
            }),
            log_coef: [0.0; MAX_SIDE],
            log_arg: [1.0; MAX_SIDE],
        }
    }

    /// Both axes' profiles for a w×h ROI: x centred at `x` (px) with width
    /// terms `wx`, y at `y` with `wy`; `exact`: libm's erf.
    #[inline]
    pub(crate) fn fill(&mut self, (x, wx): (f64, Width), (y, wy): (f64, Width), w: usize, h: usize, exact: bool) {
        if exact {
            self.edges.compute_exact(x, w, wx.k, y, h, wy.k);
            self.edges.pixels(0, w, wx, &mut self.ex);
            self.edges.pixels(w + 1, h, wy, &mut self.ey);
            return;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked just above).
                unsafe { self.fill_avx512((x, wx), (y, wy), w, h) };
                return;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                unsafe { self.fill_avx2((x, wx), (y, wy), w, h) };
                return;
            }
        }
        self.fill_fast((x, wx), (y, wy), w, h);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn fill_avx512(&mut self, x: (f64, Width), y: (f64, Width), w: usize, h: usize) {
        self.fill_fast(x, y, w, h);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fill_avx2(&mut self, x: (f64, Width), y: (f64, Width), w: usize, h: usize) {
        self.fill_fast(x, y, w, h);
    }

    /// [`Axes::fill`] with the fast erf, on whatever vector unit the caller
    /// was compiled for.
    #[inline(always)]
    pub(crate) fn fill_fast(&mut self, (x, wx): (f64, Width), (y, wy): (f64, Width), w: usize, h: usize) {
        self.edges.compute(x, w, wx.k, y, h, wy.k);
        self.edges.pixels(0, w, wx, &mut self.ex);
        self.edges.pixels(w + 1, h, wy, &mut self.ey);
    }

    /// The separable normal equations at the axes' centres and widths with
    /// photons `n` and background `b` (see [`PsfModel::normal_equations`]):
    /// every Jacobian column is a sum of (x-factor)·(y-factor) products, so
    /// each row needs 10 weighted sums of x-factor pairs and 4 residual
    /// sums, combined with the row's y-factors (15 multiply-adds per pixel
    /// instead of 21 plus the Jacobian).
    #[inline]
    pub(crate) fn normal_equations<E: Estimator>(
        &mut self,
        x: (f64, Width),
        y: (f64, Width),
        (n, b): (f64, f64),
        roi: &Roi,
        exact: bool,
    ) -> Option<NormalEq<5>> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports FMA (checked just above).
                return unsafe { self.normal_equations_fma::<E>(x, y, (n, b), roi, exact) };
            }
        }
        self.rows::<E, false>(x, y, (n, b), roi, exact)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "fma")]
    unsafe fn normal_equations_fma<E: Estimator>(
        &mut self,
        x: (f64, Width),
        y: (f64, Width),
        nb: (f64, f64),
        roi: &Roi,
        exact: bool,
    ) -> Option<NormalEq<5>> {
        self.rows::<E, true>(x, y, nb, roi, exact)
    }

    /// [`Axes::normal_equations`]; `FMA`: the row sums use fused
    /// multiply-adds (half the instructions; only where the CPU has them,
    /// else `mul_add` would be a library call).
    #[inline(always)]
    pub(crate) fn rows<E: Estimator, const FMA: bool>(
        &mut self,
        x: (f64, Width),
        y: (f64, Width),
        (n, b): (f64, f64),
        roi: &Roi,
        exact: bool,
    ) -> Option<NormalEq<5>> {
        #[inline(always)]
        fn ma<const F: bool>(a: f64, b: f64, c: f64) -> f64 {
            if F {
                a.mul_add(b, c)
            } else {
                a * b + c
            }
        }
        let (w, h) = (roi.width, roi.height);
        self.fill(x, y, w, h, exact);
        let (d, wt, rn) = (roi.data, roi.weight, roi.rn_var_e2);
        let mut a = [[0.0; 5]; 5];
        let mut g = [0.0; 5];
        let mut cost = 0.0;
        // A row's log terms of the cost (MLE), summed in one vectorized
        // batch; the slots past the row up to the next 8 hold coef 0, arg 1.
        if E::SPLIT_LOG {
            for c in w..w.next_multiple_of(8).min(MAX_SIDE) {
                self.log_coef[c] = 0.0;
                self.log_arg[c] = 1.0;
            }
        }
        for r in 0..h {
            let (ey, dey, dsy) = (self.ey.e[r], self.ey.de[r], self.ey.ds[r]);
            let (ney, ndey, ndsy) = (n * ey, n * dey, n * dsy);
            let [mut dd, mut de, mut ds, mut d1, mut ee, mut es, mut e1, mut ss, mut s1, mut one] = [0.0f64; 10];
            let [mut rd, mut re, mut rs, mut r1] = [0.0f64; 4];
            let row = r * w;
            for c in 0..w {
                let (ex, dex, dsx) = (self.ex.e[c], self.ex.de[c], self.ex.ds[c]);
                let i = row + c;
                let (di, mu, wi, ri) = (d[i] as f64, ney * ex + b, wt[i] as f64, rn[i] as f64);
                let (cc, hh, rr) = if E::SPLIT_LOG {
                    let (cc, hh, rr, co, ar) = E::pixel_split(E::prepare(di, wi, ri), mu)?;
                    self.log_coef[c] = co;
                    self.log_arg[c] = ar;
                    (cc, hh, rr)
                } else {
                    E::pixel(di, mu, wi, ri)?
                };
                cost += cc;
                let (hd, he, hs) = (hh * dex, hh * ex, hh * dsx);
                dd = ma::<FMA>(hd, dex, dd);
                de = ma::<FMA>(hd, ex, de);
                ds = ma::<FMA>(hd, dsx, ds);
                d1 += hd;
                ee = ma::<FMA>(he, ex, ee);
                es = ma::<FMA>(he, dsx, es);
                e1 += he;
                ss = ma::<FMA>(hs, dsx, ss);
                s1 += hs;
                one += hh;
                rd = ma::<FMA>(rr, dex, rd);
                re = ma::<FMA>(rr, ex, re);
                rs = ma::<FMA>(rr, dsx, rs);
                r1 += rr;
            }
            if E::SPLIT_LOG {
                cost += log_sum(&self.log_coef, &self.log_arg, w);
            }
            // J0 = ney·dex, J1 = ndey·ex, J2 = ey·ex, J3 = 1, J4 = ney·dsx + ndsy·ex.
            let j4e = ney * es + ndsy * ee;
            a[0][0] += ney * ney * dd;
            a[1][0] += ney * ndey * de;
            a[2][0] += ney * ey * de;
            a[3][0] += ney * d1;
            a[4][0] += ney * (ney * ds + ndsy * de);
            a[1][1] += ndey * ndey * ee;
            a[2][1] += ndey * ey * ee;
            a[3][1] += ndey * e1;
            a[4][1] += ndey * j4e;
            a[2][2] += ey * ey * ee;
            a[3][2] += ey * e1;
            a[4][2] += ey * j4e;
            a[3][3] += one;
            a[4][3] += ney * s1 + ndsy * e1;
            a[4][4] += ney * ney * ss + 2.0 * ney * ndsy * es + ndsy * ndsy * ee;
            g[0] += ney * rd;
            g[1] += ndey * re;
            g[2] += ey * re;
            g[3] += r1;
            g[4] += ney * rs + ndsy * re;
        }
        if !cost.is_finite() {
            return None;
        }
        for p in 0..5 {
            for q in p + 1..5 {
                a[p][q] = a[q][p];
            }
        }
        Some((cost, a, g))
    }

    /// Calls `visit(pixel, μ, ∂μ/∂θ)` for every pixel of the w×h ROI the
    /// axes were last filled for, with photons `n` and background `b`.
    #[inline(always)]
    pub(crate) fn visit<F: FnMut(usize, f64, &[f64; 5])>(&self, (n, b): (f64, f64), w: usize, h: usize, mut visit: F) {
        let mut jac = [0.0; 5];
        jac[3] = 1.0;
        for r in 0..h {
            let (ey, dey, dsy) = (self.ey.e[r], self.ey.de[r], self.ey.ds[r]);
            for c in 0..w {
                let ex = self.ex.e[c];
                let exy = ex * ey;
                jac[0] = n * self.ex.de[c] * ey;
                jac[1] = n * ex * dey;
                jac[2] = exy;
                jac[4] = n * (self.ex.ds[c] * ey + ex * dsy);
                visit(r * w + c, n * exy + b, &jac);
            }
        }
    }
}

impl Gauss2d {
    pub fn new(sigma0_px: f64) -> Self {
        Gauss2d {
            sigma0_px,
            exact: false,
            axes: Axes::new(),
        }
    }

    /// The model with libm's erf (simulation ground truth).
    pub fn exact(sigma0_px: f64) -> Self {
        Gauss2d {
            exact: true,
            ..Self::new(sigma0_px)
        }
    }

    /// Expected e⁻ in every pixel (row-major) for parameters `theta`.
    pub fn render(&mut self, theta: &[f64; 5], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }

    /// Both axes' profiles for a w×h ROI at (x, y) with width σ (px).
    #[inline]
    fn fill_axes(&mut self, x: f64, y: f64, sigma: f64, w: usize, h: usize) {
        let wd = Width::of(sigma);
        self.axes.fill((x, wd), (y, wd), w, h, self.exact);
    }
}

/// [`Gauss2d::start`] for a spot of width `sigma_px`: the background as
/// the median of the ROI's border, the photons from the sum above it (or
/// the peak, if more).
pub(crate) fn start_at(roi: &Roi, x_px: f64, y_px: f64, sigma_px: f64) -> [f64; 5] {
    let b0 = border_median(roi);
    let sum: f64 = roi.data.iter().map(|&d| d as f64 - b0).sum();
    let s = sigma_px;
    // Eight running maxima (max is exact in any order; one chain of 121
    // dependent maxima was half the start's time).
    let mut m8 = [f32::MIN; 8];
    let chunks = roi.data.chunks_exact(8);
    for (m, &v) in m8.iter_mut().zip(chunks.remainder()) {
        *m = m.max(v);
    }
    for c in chunks {
        for (m, &v) in m8.iter_mut().zip(c) {
            *m = m.max(v);
        }
    }
    let peak = m8.iter().fold(f32::MIN, |m, &v| m.max(v)) as f64 - b0;
    let n0 = sum.max(peak * 2.0 * std::f64::consts::PI * s * s).max(10.0);
    [x_px, y_px, n0, b0, s]
}

/// The background start value: the median of the ROI's border pixels
/// (robust to the spot; 0 for an empty ROI).
pub(crate) fn border_median(roi: &Roi) -> f64 {
    let (w, h) = (roi.width, roi.height);
    // (Top row, bottom row, then both ends of the rows between: the
    // median does not depend on the order.)
    let mut edge = [0.0f32; 4 * MAX_SIDE];
    let mut n = 0;
    let mut put = |v: f32| {
        edge[n] = v;
        n += 1;
    };
    let d = roi.data;
    if h > 0 {
        d[..w].iter().for_each(|&v| put(v));
    }
    if h > 1 {
        d[(h - 1) * w..h * w].iter().for_each(|&v| put(v));
    }
    for r in 1..h.saturating_sub(1) {
        put(d[r * w]);
        if w > 1 {
            put(d[r * w + w - 1]);
        }
    }
    let e = &mut edge[..n];
    if n > 0 {
        *e.select_nth_unstable_by(n / 2, |a, b| a.total_cmp(b)).1 as f64
    } else {
        0.0
    }
}

impl PsfModel<5> for Gauss2d {
    /// Separable normal equations (`gauss2d::Axes`: the row sums of the separable spot).
    #[inline]
    fn normal_equations<E: Estimator>(&mut self, t: &[f64; 5], roi: &Roi) -> Option<NormalEq<5>> {
        let wd = Width::of(t[4]);
        self.axes
            .normal_equations::<E>((t[0], wd), (t[1], wd), (t[2], t[3]), roi, self.exact)
    }

    const NAMES: [&'static str; 5] = ["x [px]", "y [px]", "photons [e-]", "background [e-/px]", "sigma [px]"];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        start_at(roi, x_px, y_px, self.sigma0_px)
    }

    fn constrain(&self, t: &mut [f64; 5], roi: &Roi) {
        let (w, h) = (roi.width as f64, roi.height as f64);
        t[0] = t[0].clamp(-1.0, w + 1.0);
        t[1] = t[1].clamp(-1.0, h + 1.0);
        t[2] = t[2].max(MIN_PHOTONS);
        // A background is a photon flux: b ≥ 0 (the paper fits b², eq. 10).
        t[3] = t[3].max(0.0);
        let (s0, s1) = sigma_range_px(roi.width, roi.height);
        t[4] = t[4].clamp(s0, s1);
    }

    /// σ pinned at either end of its range, photons at their floor, or the
    /// position on its clamp (a pixel beyond the ROI).
    fn at_bound(&self, t: &[f64; 5], w: usize, h: usize) -> bool {
        let (s0, s1) = sigma_range_px(w, h);
        on_bound(t[4], s0) || on_bound(t[4], s1) || xyn_at_bound(t[0], t[1], t[2], w, h)
    }

    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 5])>(&mut self, t: &[f64; 5], w: usize, h: usize, visit: F) {
        self.fill_axes(t[0], t[1], t[4], w, h);
        self.axes.visit((t[2], t[3]), w, h, visit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render(m: &mut Gauss2d, t: &[f64; 5], w: usize, h: usize) -> Vec<f64> {
        let mut v = vec![0.0; w * h];
        m.render(t, w, h, &mut v);
        v
    }

    #[test]
    fn integrates_to_n_on_a_large_roi() {
        let mut m = Gauss2d::new(1.3);
        let t = [20.3, 19.6, 1000.0, 0.0, 1.3];
        let s: f64 = render(&mut m, &t, 40, 40).iter().sum();
        assert!((s - 1000.0).abs() < 1e-6, "{s}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut m = Gauss2d::new(1.4);
        let (w, h) = (11, 9);
        let t = [5.2, 4.1, 1500.0, 12.0, 1.37];
        let mut jac = vec![[0.0; 5]; w * h];
        m.eval(&t, w, h, |i, _, j| jac[i] = *j);
        for p in 0..5 {
            let step = 1e-6 * t[p].abs().max(1.0);
            let mut tp = t;
            tp[p] += step;
            let mut tm = t;
            tm[p] -= step;
            let up = render(&mut m, &tp, w, h);
            let dn = render(&mut m, &tm, w, h);
            for i in 0..w * h {
                let fd = (up[i] - dn[i]) / (2.0 * step);
                let tol = 1e-6 * (1.0 + fd.abs()) * if p == 2 { 1.0 } else { 100.0 };
                assert!(
                    (fd - jac[i][p]).abs() < tol,
                    "param {p} pixel {i}: fd {fd} analytic {}",
                    jac[i][p]
                );
            }
        }
    }

    #[test]
    fn every_instruction_set_path_gives_the_same_model_and_sums() {
        // The portable profile and row sums (what a CPU without AVX2/FMA
        // runs) against the dispatched ones and against libm's erf.
        let (w, h) = (13, 9);
        let d: Vec<f32> = (0..w * h).map(|i| 8.0 + ((i * 29) % 31) as f32).collect();
        let wt: Vec<f32> = d.iter().map(|v| 1.0 / (2.0 + v + 1.0)).collect();
        let rn = vec![2.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let (mut fast, mut exact) = (Gauss2d::new(1.3), Gauss2d::exact(1.3));
        for t in [
            [6.4, 4.1, 2000.0, 10.0, 1.3],
            [0.2, 8.9, 300.0, 0.0, 0.7],
            [12.9, 0.1, 9000.0, 50.0, 3.0],
        ] {
            let (x, y, s) = (t[0], t[1], t[4]);
            let wd = Width::of(s);
            fast.fill_axes(x, y, s, w, h);
            let (ex, ey) = (fast.axes.ex.clone(), fast.axes.ey.clone());
            fast.axes.fill_fast((x, wd), (y, wd), w, h);
            exact.fill_axes(x, y, s, w, h);
            let (f, e) = (&fast.axes, &exact.axes);
            for (a, b, c, n) in [(&ex, &f.ex, &e.ex, w), (&ey, &f.ey, &e.ey, h)] {
                for i in 0..n {
                    for (u, v, z) in [
                        (a.e[i], b.e[i], c.e[i]),
                        (a.de[i], b.de[i], c.de[i]),
                        (a.ds[i], b.ds[i], c.ds[i]),
                    ] {
                        assert!((u - v).abs() < 1e-13, "dispatched vs portable: {u} {v}");
                        assert!((v - z).abs() < 3e-7, "portable vs libm: {v} {z}");
                    }
                }
            }
            let plain = fast
                .axes
                .rows::<crate::Wls, false>((x, wd), (y, wd), (t[2], t[3]), &roi, false)
                .unwrap();
            let disp = fast.normal_equations::<crate::Wls>(&t, &roi).unwrap();
            assert!((plain.0 - disp.0).abs() < 1e-9 * plain.0);
            for p in 0..5 {
                let tol = 1e-9 * (plain.1[p][p] * plain.0.max(1.0)).sqrt() + 1e-9 * plain.2[p].abs();
                assert!((plain.2[p] - disp.2[p]).abs() < tol, "g{p}");
                for q in 0..5 {
                    let scale = (plain.1[p][p] * plain.1[q][q]).sqrt();
                    assert!((plain.1[p][q] - disp.1[p][q]).abs() < 1e-9 * scale, "A{p}{q}");
                }
            }
        }
    }

    #[test]
    fn fast_erf_is_within_its_bound() {
        let mut worst = 0.0f64;
        for i in -6000..=6000 {
            let u = i as f64 * 1e-3;
            worst = worst.max((erf_with_exp(u, (-u * u).exp()) - libm::erf(u)).abs());
        }
        assert!(worst < 1.5e-7, "{worst}");
        // Fractional accuracy of erfc out to the far tails.
        let mut rel = 0.0f64;
        for i in 0..=1000 {
            let u = i as f64 * 0.01;
            rel = rel.max((erfc_abs_with_exp(u, (-u * u).exp()) / libm::erfc(u) - 1.0).abs());
        }
        assert!(rel < 1.3e-7, "{rel}");
        let (mut a, mut b) = (Gauss2d::new(1.3), Gauss2d::exact(1.3));
        let t = [5.3, 4.7, 5000.0, 10.0, 1.3];
        let (ra, rb) = (render(&mut a, &t, 11, 11), render(&mut b, &t, 11, 11));
        assert!(ra.iter().zip(&rb).all(|(x, y)| (x - y).abs() < 5000.0 * 3e-7));
    }

    #[test]
    fn tail_pixels_stay_positive_and_accurate() {
        let (mut a, mut b) = (Gauss2d::new(1.0), Gauss2d::exact(1.0));
        let t = [0.5, 0.5, 1.0, 0.0, 1.0];
        let (ra, rb) = (render(&mut a, &t, 12, 1), render(&mut b, &t, 12, 1));
        for (i, (x, y)) in ra.iter().zip(&rb).enumerate() {
            assert!(*x > 0.0, "pixel {i}: {x}");
            // Relative accuracy of the approximation where the value matters (> 1e-12).
            if *y > 1e-12 {
                assert!((x / y - 1.0).abs() < 1e-4, "pixel {i}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn separable_normal_equations_match_the_generic_sums() {
        use crate::model::normal_equations_generic;
        type Ne = Option<NormalEq<5>>;
        fn check(fast: Ne, slow: Ne, what: &str) {
            // Entries that cancel to near zero are compared on the scale of
            // the matrix (√(A_pp·A_qq)), not their own.
            let (fast, slow) = (fast.unwrap(), slow.unwrap());
            assert!((fast.0 - slow.0).abs() < 1e-9 * slow.0.abs().max(1.0), "{what}: cost");
            let scale = |p: usize, q: usize| (slow.1[p][p] * slow.1[q][q]).abs().sqrt();
            for p in 0..5 {
                let tol = 1e-9 * (slow.2[p].abs() + (slow.1[p][p] * slow.0.max(1.0)).sqrt());
                assert!((fast.2[p] - slow.2[p]).abs() < tol, "{what}: g{p}");
                for q in 0..5 {
                    let (u, v) = (fast.1[p][q], slow.1[p][q]);
                    assert!((u - v).abs() < 1e-9 * scale(p, q), "{what}: A{p}{q}: {u} vs {v}");
                }
            }
        }
        let mut m = Gauss2d::new(1.3);
        // ROI shapes around the vector chunk sizes (8 edges) and both aspect ratios.
        for (w, h) in [(11, 9), (5, 7), (8, 8), (13, 11), (16, 16), (20, 17), (1, 3)] {
            let d: Vec<f32> = (0..w * h).map(|i| 10.0 + ((i * 37) % 23) as f32).collect();
            let wt: Vec<f32> = d.iter().map(|v| 1.0 / (2.0 + v + 1.0)).collect();
            let rn = vec![2.0f32; w * h];
            let roi = Roi {
                width: w,
                height: h,
                data: &d,
                weight: &wt,
                rn_var_e2: &rn,
            };
            let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
            for t in [
                [cx - 0.3, cy + 0.6, 900.0, 12.0, 1.37],
                [0.3, h as f64 - 0.3, 50.0, 0.5, 0.8],
                [w as f64 - 0.1, 0.1, 5000.0, 100.0, 2.5],
            ] {
                let what = format!("{w}x{h} {t:?}");
                check(
                    m.normal_equations::<crate::Wls>(&t, &roi),
                    normal_equations_generic::<_, crate::Wls, 5>(&mut m, &roi, &t),
                    &format!("wls {what}"),
                );
                check(
                    m.normal_equations::<crate::Mle>(&t, &roi),
                    normal_equations_generic::<_, crate::Mle, 5>(&mut m, &roi, &t),
                    &format!("mle {what}"),
                );
                let fi = crate::lm::fisher(&mut m, &roi, &t);
                let (_, fg, _) = normal_equations_generic::<_, FisherLike, 5>(&mut m, &roi, &t).unwrap();
                for p in 0..5 {
                    for q in 0..5 {
                        let scale = (fg[p][p] * fg[q][q]).sqrt();
                        assert!((fi[p][q] - fg[p][q]).abs() < 1e-9 * scale, "fisher {what}");
                    }
                }
            }
        }
        // An invalid MLE model (μ + σ²_RN ≤ 0 somewhere) is rejected on every path.
        let (w, h) = (11, 11);
        let d = vec![5.0f32; w * h];
        let rn = vec![0.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &d,
            rn_var_e2: &rn,
        };
        let bad = [5.5, 5.5, -100.0, 0.0, 1.3];
        assert!(m.normal_equations::<crate::Mle>(&bad, &roi).is_none());
    }

    /// The Fisher weights, spelled out for the test.
    struct FisherLike;
    impl Estimator for FisherLike {
        const NAME: &'static str = "fisher-test";
        const SCALE_BY_REDUCED_CHI2: bool = false;
        fn pixel(_d: f64, mu: f64, _w: f64, rn: f64) -> Option<(f64, f64, f64)> {
            Some((0.0, 1.0 / (mu.max(0.0) + rn).max(1e-12), 0.0))
        }
    }

    #[test]
    fn at_bound_covers_sigma_photons_and_the_position_clamp() {
        let m = Gauss2d::new(1.4);
        let (w, h) = (7, 6);
        let ok = [3.2, 2.9, 500.0, 10.0, 1.4];
        assert!(!m.at_bound(&ok, w, h));
        for (p, v) in [(4, 0.25), (4, 3.5), (2, 1.0), (0, -1.0), (0, 8.0), (1, -1.0), (1, 7.0)] {
            let mut t = ok;
            t[p] = v;
            assert!(m.at_bound(&t, w, h), "parameter {p} = {v}");
        }
        // Inside the clamp is not a bound: a clipped ROI's fit may end there.
        let mut t = ok;
        t[0] = -0.5;
        assert!(!m.at_bound(&t, w, h));
    }

    #[test]
    fn pixel_centre_convention() {
        // An emitter at (c + 0.5, r + 0.5) is symmetric about pixel (r, c).
        let mut m = Gauss2d::new(1.2);
        let v = render(&mut m, &[3.5, 2.5, 100.0, 0.0, 1.2], 7, 5);
        assert!((v[2 * 7 + 2] - v[2 * 7 + 4]).abs() < 1e-12);
        assert!((v[7 + 3] - v[3 * 7 + 3]).abs() < 1e-12);
        assert!(v[2 * 7 + 3] > v[2 * 7 + 2]);
    }
}
