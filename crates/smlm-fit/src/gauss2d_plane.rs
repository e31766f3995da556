//! The pixel-integrated 2-D Gaussian PSF on a tilted-plane background:
//! μ(r, c) = N·Eₓ(c)·E_y(r) + b + bx·u(c) + by·v(r), with u(c) = c + ½ − w/2
//! and v(r) = r + ½ − h/2 the pixel centre's offset from the ROI centre.
//!
//! A constant background per ROI turns background structure into position
//! bias toward the bright side (on an 11×11 ROI with 1000 photons, a
//! gradient of 1 e⁻/px per px about 10 e⁻/px moves the emitter by ~13 nm;
//! at 3 e⁻/px per px the constant fit takes the ramp for a wide spot); the
//! two slopes absorb the linear part at the cost of two parameters (+4 % in
//! the CRLB of x on a flat background; `tests/it/plane.rs`). The slopes are
//! taken about the ROI centre, so Σu = Σv = 0 over the ROI: b stays the mean
//! background and is nearly uncorrelated with them.
//!
//! The Gaussian part is a composed [`Gauss2d`] (its separable profiles and
//! analytic Jacobian, through its public [`PsfModel::eval`]); this model adds
//! the plane, its start values, its constraint and row-factored normal
//! equations.

use crate::gauss2d::{log_sum, Gauss2d, MAX_SIDE};
use crate::model::{NormalEq, PsfModel, Roi};
use crate::Estimator;

/// Parameters: [x (px), y (px), N (e⁻), b (e⁻/px), σ (px), bx (e⁻/px per px),
/// by (e⁻/px per px)]; the first five mean what they mean in [`Gauss2d`]
/// (b is the background at the ROI centre, which is its mean over the ROI).
#[derive(Debug, Clone)]
pub struct Gauss2dPlane {
    gauss: Gauss2d,
    /// One row's log terms of the MLE cost (coefficient, argument); slots
    /// past the row up to the next multiple of 8 hold coef 0, arg 1.
    log_coef: [f64; MAX_SIDE],
    log_arg: [f64; MAX_SIDE],
}

/// Offset of pixel index `i` (column or row) from the centre of `n` pixels.
#[inline(always)]
fn centred(i: usize, n: usize) -> f64 {
    i as f64 + 0.5 - 0.5 * n as f64
}

/// Half-extent of the pixel centres, (n − 1)/2, and the mean square offset
/// over them, (n² − 1)/12 (the background block of the Fisher information
/// per pixel at uniform weight, relative to b's).
#[inline(always)]
fn extent(n: usize) -> (f64, f64) {
    let n = n as f64;
    (0.5 * (n - 1.0), (n * n - 1.0) / 12.0)
}

/// Projects the plane (b, bx, by) of a w×h ROI onto {b ≥ U|bx| + V|by|}
/// (U, V = half-extents of the pixel centres): the background is then
/// non-negative at the four corner pixels, hence at every pixel. The
/// projection is the nearest point in the metric of the plane's Fisher block
/// at uniform weight, diag(1, kx, ky) with k = (n² − 1)/12, so that a step
/// that leaves the set is pulled back the way the cost rises least: b up and
/// the slopes down in proportion to their variances (Lagrange: b = b₀ + λ,
/// |bx| = max(0, |bx₀| − λU/kx), likewise by, with λ the root of the
/// piecewise-linear constraint).
pub fn project_plane(b: f64, bx: f64, by: f64, w: usize, h: usize) -> (f64, f64, f64) {
    let ((u, kx), (v, ky)) = (extent(w), extent(h));
    // A one-pixel-wide direction has no slope (nothing to fit, no constraint).
    let bx = if w > 1 { bx } else { 0.0 };
    let by = if h > 1 { by } else { 0.0 };
    let (ax, ay) = (bx.abs(), by.abs());
    if b >= u * ax + v * ay {
        return (b, bx, by);
    }
    // Terms (U_i, k_i, |slope_i|) still above zero at the root.
    let mut live = [(u, kx, ax, w > 1 && ax > 0.0), (v, ky, ay, h > 1 && ay > 0.0)];
    let mut lambda = 0.0;
    for _ in 0..=2 {
        let (mut num, mut den) = (-b, 1.0);
        for &(ui, ki, ai, on) in &live {
            if on {
                num += ui * ai;
                den += ui * ui / ki;
            }
        }
        lambda = num / den;
        // The first term whose slope would cross zero before λ is inactive at
        // the root (the linear function with it kept lies below the true one).
        let mut drop = None;
        let mut first = f64::INFINITY;
        for (i, &(ui, ki, ai, on)) in live.iter().enumerate() {
            let t = ai * ki / ui;
            if on && t < lambda && t < first {
                first = t;
                drop = Some(i);
            }
        }
        match drop {
            Some(i) => live[i].3 = false,
            None => break,
        }
    }
    let shrink = |(ui, ki, ai, on): (f64, f64, f64, bool), s: f64| {
        if on {
            (ai - lambda * ui / ki).max(0.0).copysign(s)
        } else {
            0.0
        }
    };
    let (px, py) = (shrink(live[0], bx), shrink(live[1], by));
    // b on the boundary (exactly the corner sum, so the darkest corner is 0
    // to rounding rather than slightly negative).
    (u * px.abs() + v * py.abs(), px, py)
}

impl Gauss2dPlane {
    /// The model with start σ `sigma0_px` (the fast erf of [`Gauss2d::new`]).
    pub fn new(sigma0_px: f64) -> Self {
        Self::from_gauss(Gauss2d::new(sigma0_px))
    }

    /// The model with libm's erf (simulation ground truth), as [`Gauss2d::exact`].
    pub fn exact(sigma0_px: f64) -> Self {
        Self::from_gauss(Gauss2d::exact(sigma0_px))
    }

    /// The plane model around a configured Gaussian.
    pub fn from_gauss(gauss: Gauss2d) -> Self {
        Gauss2dPlane {
            gauss,
            log_coef: [0.0; MAX_SIDE],
            log_arg: [1.0; MAX_SIDE],
        }
    }

    /// Start value of σ (px).
    pub fn sigma0_px(&self) -> f64 {
        self.gauss.sigma0_px
    }

    /// Expected e⁻ in every pixel (row-major) for parameters `theta`.
    pub fn render(&mut self, theta: &[f64; 7], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }

    /// The background (e⁻/px) of a w×h ROI's plane at (x, y) px, ROI
    /// coordinates; at the emitter's fitted position it is the background
    /// under the spot: b + bx·(x − w/2) + by·(y − h/2).
    pub fn background_at(theta: &[f64; 7], w: usize, h: usize, x_px: f64, y_px: f64) -> f64 {
        theta[3] + theta[5] * (x_px - 0.5 * w as f64) + theta[6] * (y_px - 0.5 * h as f64)
    }

    /// The [`Gauss2d`] parameters of the Gaussian part (background 0).
    #[inline(always)]
    fn gauss_theta(t: &[f64; 7]) -> [f64; 5] {
        [t[0], t[1], t[2], 0.0, t[4]]
    }

    /// The normal equations, summed pixel by pixel from the composed
    /// Gaussian's evaluation. Columns 3, 5, 6 of the Jacobian are 1, u, v:
    /// per pixel only the 10 products of the Gaussian columns, their h- and
    /// h·u-weighted sums and h, h·u, h·u² are accumulated (27 multiply-adds
    /// with the residual sums, against 35 for the generic sums); everything
    /// with v is a row sum times the row's v.
    #[inline(always)]
    fn normal_equations_rows<E: Estimator>(&mut self, t: &[f64; 7], roi: &Roi) -> Option<NormalEq<7>> {
        const G: [usize; 4] = [0, 1, 2, 4];
        let (w, h) = (roi.width, roi.height);
        let (b, bx, by) = (t[3], t[5], t[6]);
        let (d, wt, rn) = (roi.data, roi.weight, roi.rn_var_e2);
        if E::SPLIT_LOG {
            for c in w..w.next_multiple_of(8).min(MAX_SIDE) {
                self.log_coef[c] = 0.0;
                self.log_arg[c] = 1.0;
            }
        }
        let (log_coef, log_arg) = (&mut self.log_coef, &mut self.log_arg);
        // Whole-ROI sums: Gaussian pairs, h·J_g·u, h·u, h·u², r·J_g, r·u.
        let mut gg = [[0.0f64; 4]; 4];
        let mut hgu = [0.0f64; 4];
        let (mut su, mut suu) = (0.0f64, 0.0f64);
        let mut rg = [0.0f64; 4];
        let mut ru = 0.0f64;
        // Row sums (h·J_g, h, h·u, r) and their totals, plain and times v.
        let mut row_hg = [0.0f64; 4];
        let (mut row_h, mut row_hu, mut row_r) = (0.0f64, 0.0f64, 0.0f64);
        let mut hg = [0.0f64; 4];
        let mut hgv = [0.0f64; 4];
        let [mut s1, mut s1v, mut s1vv, mut suv, mut r1, mut rv] = [0.0f64; 6];
        let mut cost = 0.0f64;
        let mut ok = true;
        let u0 = centred(0, w);
        let mut c = 0usize;
        let mut v = centred(0, h);
        self.gauss.eval(&Self::gauss_theta(t), w, h, |i, mu_g, j| {
            let u = c as f64 + u0;
            let mu = mu_g + (b + bx * u + by * v);
            let (di, wi, ri) = (d[i] as f64, wt[i] as f64, rn[i] as f64);
            let res = if E::SPLIT_LOG {
                E::pixel_split(E::prepare(di, wi, ri), mu).map(|(cc, hh, rr, co, ar)| {
                    log_coef[c] = co;
                    log_arg[c] = ar;
                    (cc, hh, rr)
                })
            } else {
                E::pixel(di, mu, wi, ri)
            };
            match res {
                Some((cc, hh, rr)) => {
                    cost += cc;
                    let jg = [j[0], j[1], j[2], j[4]];
                    let hu = hh * u;
                    for p in 0..4 {
                        let hj = hh * jg[p];
                        for q in 0..=p {
                            gg[p][q] += hj * jg[q];
                        }
                        row_hg[p] += hj;
                        hgu[p] += hu * jg[p];
                        rg[p] += rr * jg[p];
                    }
                    row_h += hh;
                    row_hu += hu;
                    suu += hu * u;
                    row_r += rr;
                    ru += rr * u;
                }
                None => {
                    ok = false;
                    if E::SPLIT_LOG {
                        log_coef[c] = 0.0;
                        log_arg[c] = 1.0;
                    }
                }
            }
            c += 1;
            if c == w {
                if E::SPLIT_LOG {
                    cost += log_sum(log_coef, log_arg, w);
                }
                for p in 0..4 {
                    hg[p] += row_hg[p];
                    hgv[p] += v * row_hg[p];
                }
                s1 += row_h;
                s1v += v * row_h;
                s1vv += v * v * row_h;
                su += row_hu;
                suv += v * row_hu;
                r1 += row_r;
                rv += v * row_r;
                row_hg = [0.0; 4];
                (row_h, row_hu, row_r) = (0.0, 0.0, 0.0);
                c = 0;
                v += 1.0;
            }
        });
        if !ok || !cost.is_finite() {
            return None;
        }
        let mut a = [[0.0f64; 7]; 7];
        let mut g = [0.0f64; 7];
        // The lower triangle (G is increasing, and b's column 3 lies between
        // the Gaussian columns 2 and 4), mirrored below.
        for p in 0..4 {
            for q in 0..=p {
                a[G[p]][G[q]] = gg[p][q];
            }
            if G[p] < 3 {
                a[3][G[p]] = hg[p];
            } else {
                a[G[p]][3] = hg[p];
            }
            a[5][G[p]] = hgu[p];
            a[6][G[p]] = hgv[p];
            g[G[p]] = rg[p];
        }
        a[3][3] = s1;
        a[5][3] = su;
        a[6][3] = s1v;
        a[5][5] = suu;
        a[6][5] = suv;
        a[6][6] = s1vv;
        g[3] = r1;
        g[5] = ru;
        g[6] = rv;
        for p in 0..7 {
            for q in p + 1..7 {
                a[p][q] = a[q][p];
            }
        }
        Some((cost, a, g))
    }
}

impl PsfModel<7> for Gauss2dPlane {
    const NAMES: [&'static str; 7] = [
        "x [px]",
        "y [px]",
        "photons [e-]",
        "background [e-/px]",
        "sigma [px]",
        "background x slope [e-/px/px]",
        "background y slope [e-/px/px]",
    ];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// The plane by least squares over the ROI's border ring (one pixel
    /// wide); the ring is symmetric about the ROI centre, so Σu = Σv = Σuv = 0
    /// over it and the fit is b = mean, bx = Σd·u/Σu², by = Σd·v/Σv². Then N
    /// as [`Gauss2d`] does, above the plane: the larger of the ROI's sum and
    /// the peak's 2πσ² share, at least 10.
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 7] {
        let (w, h) = (roi.width, roi.height);
        let d = roi.data;
        let [mut n, mut sd, mut sdu, mut suu, mut sdv, mut svv] = [0.0f64; 6];
        let mut put = |r: usize, c: usize| {
            let (u, v, x) = (centred(c, w), centred(r, h), d[r * w + c] as f64);
            n += 1.0;
            sd += x;
            sdu += x * u;
            suu += u * u;
            sdv += x * v;
            svv += v * v;
        };
        for r in [0, h.saturating_sub(1)].into_iter().take(h.min(2)) {
            for c in 0..w {
                put(r, c);
            }
        }
        for r in 1..h.saturating_sub(1) {
            put(r, 0);
            if w > 1 {
                put(r, w - 1);
            }
        }
        let b0 = if n > 0.0 { sd / n } else { 0.0 };
        let bx0 = if suu > 0.0 { sdu / suu } else { 0.0 };
        let by0 = if svv > 0.0 { sdv / svv } else { 0.0 };
        let (mut sum, mut peak) = (0.0f64, f64::MIN);
        for r in 0..h {
            let row_bg = b0 + by0 * centred(r, h);
            for c in 0..w {
                let x = d[r * w + c] as f64 - (row_bg + bx0 * centred(c, w));
                sum += x;
                peak = peak.max(x);
            }
        }
        let s = self.gauss.sigma0_px;
        let n0 = sum.max(peak * 2.0 * std::f64::consts::PI * s * s).max(10.0);
        [x_px, y_px, n0, b0, s, bx0, by0]
    }

    /// x, y, N and σ as [`Gauss2d`]; the plane by [`project_plane`]
    /// (non-negative at every pixel of the ROI).
    fn constrain(&self, t: &mut [f64; 7], roi: &Roi) {
        let mut g = Self::gauss_theta(t);
        self.gauss.constrain(&mut g, roi);
        (t[0], t[1], t[2], t[4]) = (g[0], g[1], g[2], g[4]);
        (t[3], t[5], t[6]) = project_plane(t[3], t[5], t[6], roi.width, roi.height);
    }

    /// The Gaussian's bounds (σ at either end of its range, photons at their
    /// floor); the plane on its boundary (a dark corner) is a valid fit.
    fn at_bound(&self, t: &[f64; 7], w: usize, h: usize) -> bool {
        self.gauss.at_bound(&Self::gauss_theta(t), w, h)
    }

    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 7])>(&mut self, t: &[f64; 7], w: usize, h: usize, mut visit: F) {
        let (b, bx, by) = (t[3], t[5], t[6]);
        let mut jac = [0.0; 7];
        jac[3] = 1.0;
        let u0 = centred(0, w);
        let mut c = 0usize;
        let mut v = centred(0, h);
        self.gauss.eval(&Self::gauss_theta(t), w, h, |i, mu_g, j| {
            let u = c as f64 + u0;
            (jac[0], jac[1], jac[2], jac[4]) = (j[0], j[1], j[2], j[4]);
            (jac[5], jac[6]) = (u, v);
            visit(i, mu_g + (b + bx * u + by * v), &jac);
            c += 1;
            if c == w {
                c = 0;
                v += 1.0;
            }
        });
    }

    #[inline]
    fn normal_equations<E: Estimator>(&mut self, t: &[f64; 7], roi: &Roi) -> Option<NormalEq<7>> {
        self.normal_equations_rows::<E>(t, roi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::normal_equations_generic;

    fn roi_of<'a>(w: usize, h: usize, d: &'a [f32], wt: &'a [f32], rn: &'a [f32]) -> Roi<'a> {
        Roi {
            width: w,
            height: h,
            data: d,
            weight: wt,
            rn_var_e2: rn,
        }
    }

    fn render(m: &mut Gauss2dPlane, t: &[f64; 7], w: usize, h: usize) -> Vec<f64> {
        let mut v = vec![0.0; w * h];
        m.render(t, w, h, &mut v);
        v
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut m = Gauss2dPlane::new(1.4);
        for (w, h) in [(11, 9), (7, 12), (2, 3)] {
            let t = [w as f64 * 0.47, h as f64 * 0.52, 1500.0, 12.0, 1.37, 0.8, -0.6];
            let mut jac = vec![[0.0; 7]; w * h];
            m.eval(&t, w, h, |i, _, j| jac[i] = *j);
            for p in 0..7 {
                let step = 1e-6 * t[p].abs().max(1.0);
                let (mut tp, mut tm) = (t, t);
                tp[p] += step;
                tm[p] -= step;
                let (up, dn) = (render(&mut m, &tp, w, h), render(&mut m, &tm, w, h));
                for i in 0..w * h {
                    let fd = (up[i] - dn[i]) / (2.0 * step);
                    // N, b and the slopes enter linearly (exact up to rounding).
                    let tol = 1e-6 * (1.0 + fd.abs()) * if [2, 3, 5, 6].contains(&p) { 1.0 } else { 100.0 };
                    assert!(
                        (fd - jac[i][p]).abs() < tol,
                        "{w}x{h} param {p} pixel {i}: fd {fd} analytic {}",
                        jac[i][p]
                    );
                }
            }
        }
    }

    #[test]
    fn zero_slopes_give_the_gaussian_bit_for_bit() {
        let (w, h) = (11, 11);
        let (mut p, mut g) = (Gauss2dPlane::new(1.3), Gauss2d::new(1.3));
        let t5 = [5.3, 4.8, 2000.0, 17.0, 1.3];
        let t7 = [t5[0], t5[1], t5[2], t5[3], t5[4], 0.0, 0.0];
        let mut pj = vec![(0.0, [0.0; 7]); w * h];
        p.eval(&t7, w, h, |i, mu, j| pj[i] = (mu, *j));
        g.eval(&t5, w, h, |i, mu, j| {
            assert_eq!(mu, pj[i].0, "pixel {i}");
            for k in 0..5 {
                assert_eq!(j[k], pj[i].1[k], "pixel {i} column {k}");
            }
        });
    }

    #[test]
    fn slopes_are_about_the_roi_centre() {
        // N = 0: the plane alone; its mean over the ROI is b, and the corner
        // pixels are b ∓ bx·(w−1)/2 ∓ by·(h−1)/2.
        let (w, h) = (6, 5);
        let mut m = Gauss2dPlane::new(1.3);
        let t = [3.0, 2.5, 0.0, 10.0, 1.3, 1.5, -2.0];
        let v = render(&mut m, &t, w, h);
        let mean = v.iter().sum::<f64>() / (w * h) as f64;
        assert!((mean - 10.0).abs() < 1e-12, "{mean}");
        assert!((v[0] - (10.0 - 1.5 * 2.5 + 2.0 * 2.0)).abs() < 1e-12);
        assert!((v[w * h - 1] - (10.0 + 1.5 * 2.5 - 2.0 * 2.0)).abs() < 1e-12);
        // The background under an emitter at a pixel centre is that pixel's.
        let bg = Gauss2dPlane::background_at(&t, w, h, 4.5, 1.5);
        assert!((bg - v[w + 4]).abs() < 1e-12);
    }

    /// The plane's value at its darkest pixel.
    fn darkest(b: f64, bx: f64, by: f64, w: usize, h: usize) -> f64 {
        let mut lo = f64::INFINITY;
        for r in 0..h {
            for c in 0..w {
                lo = lo.min(b + bx * centred(c, w) + by * centred(r, h));
            }
        }
        lo
    }

    #[test]
    fn projection_is_onto_the_nonnegative_planes() {
        let (w, h) = (11, 9);
        let ((u, kx), (v, ky)) = (extent(w), extent(h));
        let metric = |a: (f64, f64, f64), z: (f64, f64, f64)| {
            (a.0 - z.0).powi(2) + kx * (a.1 - z.1).powi(2) + ky * (a.2 - z.2).powi(2)
        };
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for k in 0..2000 {
            let z = (20.0 * rnd(), 5.0 * rnd(), 5.0 * rnd());
            let p = project_plane(z.0, z.1, z.2, w, h);
            // Feasible: non-negative at every pixel (to rounding).
            assert!(darkest(p.0, p.1, p.2, w, h) >= -1e-12, "{k}: {z:?} → {p:?}");
            if z.0 >= u * z.1.abs() + v * z.2.abs() {
                assert_eq!(p, z, "feasible points stay");
                continue;
            }
            // Nearest in the metric: no feasible point on a grid around p is nearer.
            let dp = metric(p, z);
            for i in -3..=3 {
                for j in -3..=3 {
                    let (bx, by) = (p.1 + 0.01 * i as f64, p.2 + 0.01 * j as f64);
                    // The best b for these slopes is the boundary (or z's b if above it).
                    let q = ((u * bx.abs() + v * by.abs()).max(z.0), bx, by);
                    assert!(metric(q, z) >= dp - 1e-9, "{k}: {z:?} → {p:?}, {q:?} nearer");
                }
            }
            // Idempotent.
            let pp = project_plane(p.0, p.1, p.2, w, h);
            assert!((pp.0 - p.0).abs() < 1e-12 && pp.1 == p.1 && pp.2 == p.2);
        }
        // One-pixel-wide ROIs have no slope in that direction.
        assert_eq!(project_plane(3.0, 2.0, 0.5, 1, 5).1, 0.0);
        assert_eq!(project_plane(3.0, 2.0, 0.5, 5, 1).2, 0.0);
    }

    #[test]
    fn start_recovers_a_noise_free_plane() {
        let (w, h) = (11, 11);
        let mut m = Gauss2dPlane::exact(1.4);
        let truth = [5.4, 5.7, 1000.0, 20.0, 1.4, 3.0, -1.0];
        let mu = render(&mut m, &truth, w, h);
        let d: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
        let roi = roi_of(w, h, &d, &d, &d);
        let s = m.start(&roi, 5.5, 5.5);
        // The PSF's tail on the border (σ = 1.4 px, ≥ 4.9 px away) is < 0.1 e⁻/px.
        assert!(
            (s[3] - 20.0).abs() < 0.1 && (s[5] - 3.0).abs() < 0.05 && (s[6] + 1.0).abs() < 0.05,
            "{s:?}"
        );
        assert!((s[2] - 1000.0).abs() < 30.0, "{s:?}");
    }

    #[test]
    fn row_factored_normal_equations_match_the_generic_sums() {
        type Ne = Option<NormalEq<7>>;
        fn check(fast: Ne, slow: Ne, what: &str) {
            let (fast, slow) = (fast.unwrap(), slow.unwrap());
            assert!((fast.0 - slow.0).abs() < 1e-9 * slow.0.abs().max(1.0), "{what}: cost");
            for p in 0..7 {
                let tol = 1e-9 * (slow.2[p].abs() + (slow.1[p][p] * slow.0.max(1.0)).sqrt());
                assert!((fast.2[p] - slow.2[p]).abs() < tol, "{what}: g{p}");
                for q in 0..7 {
                    let (u, v) = (fast.1[p][q], slow.1[p][q]);
                    let scale = (slow.1[p][p] * slow.1[q][q]).sqrt();
                    assert!((u - v).abs() < 1e-9 * scale, "{what}: A{p}{q}: {u} vs {v}");
                    assert_eq!(fast.1[p][q], fast.1[q][p], "{what}: symmetric");
                }
            }
        }
        let mut m = Gauss2dPlane::new(1.3);
        for (w, h) in [(11, 11), (5, 7), (8, 8), (13, 9), (17, 16), (2, 3)] {
            let d: Vec<f32> = (0..w * h).map(|i| 10.0 + ((i * 37) % 23) as f32).collect();
            let wt: Vec<f32> = d.iter().map(|v| 1.0 / (2.0 + v + 1.0)).collect();
            let rn = vec![2.0f32; w * h];
            let roi = roi_of(w, h, &d, &wt, &rn);
            let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
            for t in [
                [cx - 0.3, cy + 0.6, 900.0, 12.0, 1.37, 0.7, -0.4],
                [0.3, h as f64 - 0.3, 50.0, 2.0, 0.8, 0.0, 0.0],
                [w as f64 - 0.1, 0.1, 5000.0, 100.0, 2.5, -3.0, 2.0],
            ] {
                let what = format!("{w}x{h} {t:?}");
                check(
                    m.normal_equations::<crate::Wls>(&t, &roi),
                    normal_equations_generic::<_, crate::Wls, 7>(&mut m, &roi, &t),
                    &format!("wls {what}"),
                );
                check(
                    m.normal_equations::<crate::Mle>(&t, &roi),
                    normal_equations_generic::<_, crate::Mle, 7>(&mut m, &roi, &t),
                    &format!("mle {what}"),
                );
            }
        }
        // An invalid MLE model (μ + σ²_RN ≤ 0 somewhere) is rejected.
        let (w, h) = (11, 11);
        let d = vec![5.0f32; w * h];
        let rn = vec![0.0f32; w * h];
        let roi = roi_of(w, h, &d, &d, &rn);
        let bad = [5.5, 5.5, 100.0, 1.0, 1.3, 2.0, 0.0];
        assert!(m.normal_equations::<crate::Mle>(&bad, &roi).is_none());
        assert!(normal_equations_generic::<_, crate::Mle, 7>(&mut m, &roi, &bad).is_none());
    }
}
