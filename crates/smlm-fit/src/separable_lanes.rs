//! The batched lanes of the separable models μ(r, c) = N·Eₓ(c)·E_y(r) + b
//! ([`crate::Gauss2d`], [`crate::Astig3d`]): both axes' width terms and
//! pixel profiles in every lane and their normal equations, the same
//! arithmetic in the same order as the single fit's separable sums, so a
//! batched fit gives bit for bit what the single fit gives.

use crate::batch::{add_row_logs, lanes_out, pixel_terms, LaneModel, LaneRois, Lanes, LANES, ZERO};
use crate::estimator::Estimator;
use crate::fastmath;
use crate::gauss2d::{erfcc_poly, Gauss2d, Width, MAX_SIDE};
use crate::model::NormalEq;

/// One axis's width terms in every lane (see [`Width`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneWidths {
    k: Lanes,
    a: Lanes,
    a_s: Lanes,
}

impl LaneWidths {
    /// Each lane's [`Width::of`] σ = `sigma[l]`.
    #[inline(always)]
    pub(crate) fn of(sigma: &Lanes) -> Self {
        let mut v = Self::zero();
        for l in 0..LANES {
            v.set(l, Width::of(sigma[l]));
        }
        v
    }

    /// Each lane's [`Width::by_param`] σ = `sigma[l]`, dσ/dθ = `dsigma[l]`.
    #[inline(always)]
    pub(crate) fn by_param(sigma: &Lanes, dsigma: &Lanes) -> Self {
        let mut v = Self::zero();
        for l in 0..LANES {
            v.set(l, Width::by_param(sigma[l], dsigma[l]));
        }
        v
    }

    #[inline(always)]
    fn zero() -> Self {
        LaneWidths {
            k: ZERO,
            a: ZERO,
            a_s: ZERO,
        }
    }

    #[inline(always)]
    fn set(&mut self, l: usize, wd: Width) {
        (self.k[l], self.a[l], self.a_s[l]) = (wd.k, wd.a, wd.a_s);
    }
}

/// The lane scratch of the separable models μ(r, c) = N·Eₓ(c)·E_y(r) + b
/// with parameters [x, y, N, b, s] (s: σ, or z through the widths): both
/// axes' edges and pixel profiles in every lane, and their normal
/// equations — the same arithmetic as the single fit's separable sums
/// (`gauss2d::Axes`), lane by lane.
#[derive(Debug, Clone)]
pub struct SeparableLanes {
    w: usize,
    h: usize,
    /// Edges of both axes (x first), [edge][lane]: offset, exp(−u²), erfc(|u|).
    et: Vec<Lanes>,
    eg: Vec<Lanes>,
    eq: Vec<Lanes>,
    /// Per-pixel profiles of both axes (x first): value, ∂/∂centre, ∂/∂s.
    pe: Vec<Lanes>,
    pd: Vec<Lanes>,
    ps: Vec<Lanes>,
}

impl SeparableLanes {
    /// Scratch for w×h ROIs (w, h ≤ [`MAX_SIDE`]).
    pub(crate) fn new(w: usize, h: usize) -> Self {
        assert!(w <= MAX_SIDE && h <= MAX_SIDE, "ROI larger than the model supports");
        let ne = w + h + 2;
        SeparableLanes {
            w,
            h,
            et: vec![ZERO; ne],
            eg: vec![ZERO; ne],
            eq: vec![ZERO; ne],
            pe: vec![ZERO; w + h],
            pd: vec![ZERO; w + h],
            ps: vec![ZERO; w + h],
        }
    }

    /// Both axes' profiles in every lane: x centred at `x[l]` with width
    /// terms `wx`, y at `y[l]` with `wy` (the fast erf of
    /// `Axes::fill_fast`, lane-wise).
    #[inline(always)]
    pub(crate) fn fill(&mut self, x: &Lanes, wx: &LaneWidths, y: &Lanes, wy: &LaneWidths) {
        let (w, h) = (self.w, self.h);
        // Offsets from the centre (x edges, then y edges) and u = t·k; then
        // exp(−u²) and erfc(|u|) in one flat loop over every (edge, lane),
        // which vectorizes fully.
        for i in 0..w + h + 2 {
            let (o, c, k) = if i <= w {
                (i as f64, x, &wx.k)
            } else {
                ((i - w - 1) as f64, y, &wy.k)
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
        // Pixel profiles (`pixel_profile`): x pixels 0..w from edges 0..=w,
        // y pixels w..w+h from edges w+1..=w+h+1.
        for j in 0..w + h {
            let (e0, wd) = if j < w { (j, wx) } else { (j + 1, wy) };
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
                self.pd[j][l] = wd.a[l] * (g0[l] - g1[l]);
                self.ps[j][l] = wd.a_s[l] * (t0[l] * g0[l] - t1[l] * g1[l]);
            }
        }
    }

    /// μ and ∂μ/∂θ of row `r` from the profiles, photons `n`, background `b`
    /// (the generic path's [`LaneModel::lane_row`]).
    #[inline(always)]
    pub(crate) fn row(&self, n: &Lanes, b: &Lanes, r: usize, mu: &mut [Lanes], jac: &mut [[Lanes; 5]]) {
        let w = self.w;
        let (ey, dey, dsy) = (&self.pe[w + r], &self.pd[w + r], &self.ps[w + r]);
        for c in 0..w.min(mu.len()).min(jac.len()) {
            let (ex, dex, dsx) = (&self.pe[c], &self.pd[c], &self.ps[c]);
            let j = &mut jac[c];
            for l in 0..LANES {
                let exy = ex[l] * ey[l];
                mu[c][l] = n[l] * exy + b[l];
                j[0][l] = n[l] * dex[l] * ey[l];
                j[1][l] = n[l] * ex[l] * dey[l];
                j[2][l] = exy;
                j[3][l] = 1.0;
                j[4][l] = n[l] * (dsx[l] * ey[l] + ex[l] * dsy[l]);
            }
        }
    }

    /// The separable normal equations (fast profile, FMA row sums) of every
    /// lane from the profiles, photons `n`, background `b`: lane l under
    /// `E`, or the Fisher weights where `fisher[l]`. The single fit's
    /// `Axes::rows`, in the same order.
    #[inline(always)]
    pub(crate) fn normal_equations<E: Estimator, const ANY_FISHER: bool>(
        &self,
        rois: &mut LaneRois<5>,
        n: &Lanes,
        b: &Lanes,
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<5>>; LANES] {
        let (w, h) = (self.w, self.h);
        debug_assert_eq!(rois.size(), (w, h));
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
            let (dr, wr, rr_) = (&rois.d[row..row + w], &rois.wt[row..row + w], &rois.rn[row..row + w]);
            let (log_coef, log_arg) = (&mut rois.log_coef[..w], &mut rois.log_arg[..w]);
            for c in 0..w {
                let (ex, dex, dsx) = (pe[c], pd[c], ps[c]);
                let (di, wi, ri) = (&dr[c], &wr[c], &rr_[c]);
                // Log terms gathered in registers, stored after the lanes
                // (a store through a reference inside would keep the loop scalar).
                let (mut cos, mut ars) = (ZERO, [1.0; LANES]);
                for l in 0..LANES {
                    let mu = ney[l] * ex[l] + b[l];
                    // A rejected model gives NaN, and the lane's evaluation
                    // is None below, as in the single fit.
                    let (cc, hh, rr, co, ar) = pixel_terms::<E, ANY_FISHER>([di[l], wi[l], ri[l]], mu, fisher[l]);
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
                    log_coef[c] = cos;
                    log_arg[c] = ars;
                }
            }
            if E::SPLIT_LOG {
                add_row_logs(log_coef, log_arg, w, &mut cost);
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
        lanes_out(&cost, &a, &g)
    }
}

/// The batched fit's lanes: the separable arithmetic of
/// `Axes::normal_equations` across lanes (the fast erf: a batch fits
/// [`Gauss2d::new`]'s model, bit for bit as its single fit).
impl LaneModel<5> for Gauss2d {
    type LaneScratch = SeparableLanes;

    fn lane_scratch(w: usize, h: usize) -> SeparableLanes {
        SeparableLanes::new(w, h)
    }

    #[inline(always)]
    fn lane_begin(&self, s: &mut SeparableLanes, th: &[Lanes; 5], _w: usize, _h: usize) {
        debug_assert!(!self.exact, "the batched lanes use the fast erf");
        let wd = LaneWidths::of(&th[4]);
        s.fill(&th[0], &wd, &th[1], &wd);
    }

    #[inline(always)]
    fn lane_row(&self, s: &SeparableLanes, th: &[Lanes; 5], r: usize, mu: &mut [Lanes], jac: &mut [[Lanes; 5]]) {
        s.row(&th[2], &th[3], r, mu, jac);
    }

    #[inline(always)]
    fn lane_normal_equations<E: Estimator, const ANY_FISHER: bool>(
        &self,
        s: &mut SeparableLanes,
        rois: &mut LaneRois<5>,
        th: &[Lanes; 5],
        fisher: &[bool; LANES],
    ) -> [Option<NormalEq<5>>; LANES] {
        let (w, h) = rois.size();
        self.lane_begin(s, th, w, h);
        s.normal_equations::<E, ANY_FISHER>(rois, &th[2], &th[3], fisher)
    }
}
