//! k pixel-integrated 2-D Gaussians of one known width σ sharing a constant
//! background: μ(r, c) = b + Σⱼ Nⱼ·Eₓ(c; xⱼ)·E_y(r; yⱼ), parameters
//! θ = [x₁, y₁, N₁, x₂, y₂, N₂, …, b] (px, px, e⁻, …, e⁻/px), P = 3k + 1.
//!
//! The joint model of overlapping spots that multi-emitter fitting uses
//! (3D-DAOSTORM: Babcock et al., Opt. Nanoscopy 2012; PYME's multi-emitter
//! fit). σ is fixed at the PSF's width the run measured: with σ free, two
//! overlapping emitters trade their separation against their widths (one
//! wide spot looks like two narrow ones), which is exactly the ambiguity
//! the joint fit must resolve; PYME and 3D-DAOSTORM's fixed-width mode
//! fit it fixed too. Each emitter is separable (its own x and y profiles,
//! 2(w + h + 2) erf per emitter per evaluation); the profiles live in
//! scratch space allocated once, so evaluations allocate nothing.

use crate::gauss2d::{border_median, log_sum, Axes, Width, MAX_SIDE, MIN_PHOTONS};
use crate::model::{NormalEq, PsfModel, Roi};
use crate::Estimator;

/// The most emitters one joint fit holds (P = 3k + 1 ≤ 25).
pub const MAX_EMITTERS: usize = 8;

/// Parameters of a joint model of `k` emitters: 3k + 1.
pub const fn params(k: usize) -> usize {
    3 * k + 1
}

/// CRLB variances (px², px², e⁻²) of the first emitter's x, y and N in a
/// joint model of `k` emitters (1 to [`MAX_EMITTERS`]; θ in `th` as
/// [`MultiGauss2d`] orders it: 3k emitter parameters, then b) on `roi`:
/// the bound when the neighbours' positions and photons are unknown too,
/// larger the closer they are. NaN where the information is singular.
pub fn first_emitter_crlb(k: usize, sigma_px: f64, roi: &Roi, th: &[f64]) -> [f64; 3] {
    fn of<const P: usize>(sigma_px: f64, roi: &Roi, th: &[f64]) -> [f64; 3] {
        let mut m = MultiGauss2d::<P>::new(sigma_px);
        let t: [f64; P] = std::array::from_fn(|i| th[i]);
        let v = crate::lm::crlb(&mut m, roi, &t);
        [v[0], v[1], v[2]]
    }
    match k {
        1 => of::<4>(sigma_px, roi, th),
        2 => of::<7>(sigma_px, roi, th),
        3 => of::<10>(sigma_px, roi, th),
        4 => of::<13>(sigma_px, roi, th),
        5 => of::<16>(sigma_px, roi, th),
        6 => of::<19>(sigma_px, roi, th),
        7 => of::<22>(sigma_px, roi, th),
        _ => of::<25>(sigma_px, roi, th),
    }
}

/// Start values θ (3k + 1 of them, into `out`) for k = `pos.len()` emitters
/// of width `sigma_px` at `pos` (px, ROI coordinates): the background as the
/// median of the ROI's border, each emitter's photons from the data above it
/// at its pixel over the fraction of a spot that pixel holds (an
/// overestimate where spots overlap, which the fit corrects).
pub fn start_values(roi: &Roi, sigma_px: f64, pos: &[(f64, f64)], out: &mut [f64]) {
    let k = pos.len();
    let b0 = border_median(roi);
    out[3 * k] = b0;
    let (w, h) = (roi.width, roi.height);
    let s2 = std::f64::consts::SQRT_2 * sigma_px;
    let frac = |v: f64, i: usize| 0.5 * (libm::erf((i as f64 + 1.0 - v) / s2) - libm::erf((i as f64 - v) / s2));
    for (j, &(x, y)) in pos.iter().enumerate() {
        let c = (x.floor().max(0.0) as usize).min(w.saturating_sub(1));
        let r = (y.floor().max(0.0) as usize).min(h.saturating_sub(1));
        let peak = roi.data.get(r * w + c).map_or(0.0, |&d| d as f64 - b0);
        let f = (frac(x, c) * frac(y, r)).max(1e-3);
        out[3 * j] = x;
        out[3 * j + 1] = y;
        out[3 * j + 2] = (peak / f).max(10.0);
    }
}

/// Clamps emitters (x, y, N per emitter in `t`) as [`crate::Gauss2d`]
/// does: positions within a pixel beyond the ROI, photons ≥ [`MIN_PHOTONS`].
pub(crate) fn constrain_emitters(t: &mut [f64], roi: &Roi) {
    let (w, h) = (roi.width as f64, roi.height as f64);
    for e in t.chunks_exact_mut(3) {
        e[0] = e[0].clamp(-1.0, w + 1.0);
        e[1] = e[1].clamp(-1.0, h + 1.0);
        e[2] = e[2].max(MIN_PHOTONS);
    }
}

/// Whether any emitter (x, y, N per emitter in `t`) of a `w`×`h` ROI has its
/// photons at their floor or its position on its clamp.
pub(crate) fn emitter_at_bound(t: &[f64], w: usize, h: usize) -> bool {
    let near = |v: f64, b: f64| (v - b).abs() <= 1e-6 * b.abs().max(1.0);
    let clamped = |v: f64, n: usize| near(v, -1.0) || near(v, n as f64 + 1.0);
    t.chunks_exact(3)
        .any(|e| e[2] <= MIN_PHOTONS * (1.0 + 1e-9) || clamped(e[0], w) || clamped(e[1], h))
}

/// k = (P − 1)/3 integrated Gaussians of width `sigma_px` on one background.
#[derive(Debug, Clone)]
pub struct MultiGauss2d<const P: usize> {
    sigma_px: f64,
    /// One emitter's axis profiles each (allocated once, in `new`).
    axes: Vec<Axes>,
}

impl<const P: usize> MultiGauss2d<P> {
    /// Emitters in the model.
    pub const K: usize = (P - 1) / 3;

    /// The model of (P − 1)/3 emitters of width `sigma_px`; panics unless
    /// P = 3k + 1 with 1 ≤ k ≤ [`MAX_EMITTERS`] (a programming error).
    pub fn new(sigma_px: f64) -> Self {
        assert!(
            P % 3 == 1 && (1..=MAX_EMITTERS).contains(&Self::K),
            "P = 3k + 1 with 1 ≤ k ≤ {MAX_EMITTERS}"
        );
        MultiGauss2d {
            sigma_px,
            axes: (0..Self::K).map(|_| Axes::new()).collect(),
        }
    }

    /// The fixed σ (px).
    pub fn sigma_px(&self) -> f64 {
        self.sigma_px
    }

    /// Start values for emitters at `pos` (see [`start_values`]; missing
    /// emitters repeat the last position).
    pub fn start_at(&self, roi: &Roi, pos: &[(f64, f64)]) -> [f64; P] {
        let mut t = [0.0; P];
        let mut p = [(0.0, 0.0); MAX_EMITTERS];
        for j in 0..Self::K {
            p[j] = pos[j.min(pos.len().saturating_sub(1))];
        }
        start_values(roi, self.sigma_px, &p[..Self::K], &mut t);
        t
    }

    /// Expected e⁻ in every pixel (row-major) of a w×h ROI at θ.
    pub fn render(&mut self, theta: &[f64; P], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }
}

impl<const P: usize> PsfModel<P> for MultiGauss2d<P> {
    /// The first emitter's names and the background; the others repeat them.
    const NAMES: [&'static str; P] = {
        let mut n = ["x [px]"; P];
        let mut j = 0;
        while j + 3 < P {
            n[j + 1] = "y [px]";
            n[j + 2] = "photons [e-]";
            j += 3;
        }
        n[P - 1] = "background [e-/px]";
        n
    };
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// Every emitter at (x, y) (use [`MultiGauss2d::start_at`] for distinct ones).
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; P] {
        self.start_at(roi, &[(x_px, y_px)])
    }

    /// As [`crate::Gauss2d`]: positions within a pixel beyond the ROI,
    /// photons ≥ [`MIN_PHOTONS`], b ≥ 0.
    fn constrain(&self, t: &mut [f64; P], roi: &Roi) {
        constrain_emitters(&mut t[..3 * Self::K], roi);
        t[P - 1] = t[P - 1].max(0.0);
    }

    /// Any emitter's photons at their floor or its position on its clamp.
    fn at_bound(&self, t: &[f64; P], w: usize, h: usize) -> bool {
        emitter_at_bound(&t[..3 * Self::K], w, h)
    }

    /// The normal equations with each emitter's Jacobian confined to its
    /// window (5σ + 1 px around it: beyond, its profile and derivatives are
    /// below 10⁻⁵ of their peak, but μ keeps every emitter), accumulated
    /// over the active emitters' 3×3 blocks only, and the MLE's logarithms
    /// summed a row at a time in vectorized batches (as the single Gaussian).
    fn normal_equations<E: Estimator>(&mut self, t: &[f64; P], roi: &Roi) -> Option<NormalEq<P>> {
        let (w, h) = (roi.width, roi.height);
        let wd = Width::of(self.sigma_px);
        let reach = 5.0 * self.sigma_px + 1.0;
        let k = Self::K;
        // Each emitter's window [c0, c1) × [r0, r1).
        let mut win = [(0usize, 0usize, 0usize, 0usize); MAX_EMITTERS];
        for (j, a) in self.axes.iter_mut().enumerate() {
            let (x, y) = (t[3 * j], t[3 * j + 1]);
            a.fill((x, wd), (y, wd), w, h, false);
            let lo = |v: f64, n: usize| ((v - reach).floor().max(0.0) as usize).min(n);
            let hi = |v: f64, n: usize| ((v + reach).ceil().max(0.0) as usize).min(n);
            win[j] = (lo(x, w), hi(x, w), lo(y, h), hi(y, h));
        }
        let (d, wt, rn) = (roi.data, roi.weight, roi.rn_var_e2);
        let b = t[P - 1];
        let mut a = [[0.0; P]; P];
        let mut g = [0.0; P];
        let mut cost = 0.0;
        let (mut log_coef, mut log_arg) = ([0.0f64; MAX_SIDE], [1.0f64; MAX_SIDE]);
        // The active parameters of a pixel (increasing) and their ∂μ/∂θ.
        let (mut ix, mut jv) = ([0usize; 3 * MAX_EMITTERS + 1], [0.0f64; 3 * MAX_EMITTERS + 1]);
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                let mut mu = b;
                let mut m = 0;
                for j in 0..k {
                    let ax = &self.axes[j];
                    let n = t[3 * j + 2];
                    let (ex, ey) = (ax.ex.e[c], ax.ey.e[r]);
                    mu += n * ex * ey;
                    let (c0, c1, r0, r1) = win[j];
                    if c >= c0 && c < c1 && r >= r0 && r < r1 {
                        ix[m..m + 3].copy_from_slice(&[3 * j, 3 * j + 1, 3 * j + 2]);
                        jv[m] = n * ax.ex.de[c] * ey;
                        jv[m + 1] = n * ex * ax.ey.de[r];
                        jv[m + 2] = ex * ey;
                        m += 3;
                    }
                }
                ix[m] = P - 1;
                jv[m] = 1.0;
                m += 1;
                let (di, wi, ri) = (d[i] as f64, wt[i] as f64, rn[i] as f64);
                let (cc, hh, rr) = if E::SPLIT_LOG {
                    let (cc, hh, rr, co, ar) = E::pixel_split(E::prepare(di, wi, ri), mu)?;
                    log_coef[c] = co;
                    log_arg[c] = ar;
                    (cc, hh, rr)
                } else {
                    E::pixel(di, mu, wi, ri)?
                };
                cost += cc;
                for p in 0..m {
                    let (pp, hj) = (ix[p], hh * jv[p]);
                    g[pp] += rr * jv[p];
                    for q in 0..=p {
                        a[pp][ix[q]] += hj * jv[q];
                    }
                }
            }
            if E::SPLIT_LOG {
                cost += log_sum(&log_coef, &log_arg, w);
            }
        }
        if !cost.is_finite() {
            return None;
        }
        for p in 0..P {
            for q in p + 1..P {
                a[p][q] = a[q][p];
            }
        }
        Some((cost, a, g))
    }

    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; P])>(&mut self, t: &[f64; P], w: usize, h: usize, mut visit: F) {
        let wd = Width::of(self.sigma_px);
        for (j, a) in self.axes.iter_mut().enumerate() {
            a.fill((t[3 * j], wd), (t[3 * j + 1], wd), w, h, false);
        }
        let mut jac = [0.0; P];
        jac[P - 1] = 1.0;
        let b = t[P - 1];
        for r in 0..h {
            for c in 0..w {
                let mut mu = b;
                for (j, a) in self.axes.iter().enumerate() {
                    let n = t[3 * j + 2];
                    let (ex, ey) = (a.ex.e[c], a.ey.e[r]);
                    let exy = ex * ey;
                    mu += n * exy;
                    jac[3 * j] = n * a.ex.de[c] * ey;
                    jac[3 * j + 1] = n * ex * a.ey.de[r];
                    jac[3 * j + 2] = exy;
                }
                visit(r * w + c, mu, &jac);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Gauss2d;

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut m = MultiGauss2d::<10>::new(1.2);
        let (w, h) = (13, 11);
        let t = [3.3, 4.2, 1500.0, 5.1, 6.35, 900.0, 9.4, 3.7, 2500.0, 11.0];
        let mut jac = vec![[0.0; 10]; w * h];
        m.eval(&t, w, h, |i, _, j| jac[i] = *j);
        let render = |m: &mut MultiGauss2d<10>, t: &[f64; 10]| {
            let mut v = vec![0.0; w * h];
            m.render(t, w, h, &mut v);
            v
        };
        for p in 0..10 {
            let step = 1e-6 * t[p].abs().max(1.0);
            let (mut tp, mut tm) = (t, t);
            tp[p] += step;
            tm[p] -= step;
            let (up, dn) = (render(&mut m, &tp), render(&mut m, &tm));
            for i in 0..w * h {
                let fd = (up[i] - dn[i]) / (2.0 * step);
                // As Gauss2d's test: the fast erf is smooth, positions looser.
                let tol = 1e-6 * (1.0 + fd.abs()) * if p % 3 == 2 || p == 9 { 1.0 } else { 100.0 };
                assert!((jac[i][p] - fd).abs() < tol, "p {p} px {i}: {} vs {fd}", jac[i][p]);
            }
        }
    }

    #[test]
    fn windowed_normal_equations_match_the_generic_sums() {
        use crate::{Mle, Wls};
        let (w, h) = (17, 13);
        let mut m = MultiGauss2d::<10>::new(1.1);
        let t = [3.3, 4.2, 1500.0, 8.1, 6.35, 900.0, 14.4, 9.7, 2500.0, 11.0];
        let mut mu = vec![0.0; w * h];
        m.render(&t, w, h, &mut mu);
        let d: Vec<f32> = mu
            .iter()
            .enumerate()
            .map(|(i, v)| (v + ((i * 37) % 11) as f64 - 5.0) as f32)
            .collect();
        let wt: Vec<f32> = d.iter().map(|v| 1.0 / (4.0 + v.max(0.0) + 1.0)).collect();
        let rn = vec![4.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        fn check<E: Estimator>(m: &mut MultiGauss2d<10>, roi: &Roi, t: &[f64; 10]) {
            let (c1, a1, g1) = m.normal_equations::<E>(t, roi).unwrap();
            let (c2, a2, g2) = crate::model::normal_equations_generic::<_, E, 10>(m, roi, t).unwrap();
            // The windows leave out Jacobian terms below 10⁻⁵ of their peak.
            assert!((c1 - c2).abs() <= 1e-9 * c2.abs().max(1.0), "{c1} {c2}");
            for p in 0..10 {
                let scale = a2[p][p].sqrt();
                assert!(
                    (g1[p] - g2[p]).abs() <= 1e-4 * (g2[p].abs() + scale),
                    "g{p}: {} {}",
                    g1[p],
                    g2[p]
                );
                for q in 0..10 {
                    let s = (a2[p][p] * a2[q][q]).sqrt();
                    assert!(
                        (a1[p][q] - a2[p][q]).abs() <= 1e-5 * s,
                        "a{p}{q}: {} {}",
                        a1[p][q],
                        a2[p][q]
                    );
                }
            }
        }
        check::<Wls>(&mut m, &roi, &t);
        check::<Mle>(&mut m, &roi, &t);
    }

    #[test]
    fn one_emitter_is_the_gaussian_of_that_width() {
        let (w, h) = (9, 8);
        let mut one = MultiGauss2d::<4>::new(1.3);
        let mut g = Gauss2d::new(1.3);
        let (mut a, mut b) = (vec![0.0; w * h], vec![0.0; w * h]);
        one.render(&[4.2, 3.6, 1000.0, 7.0], w, h, &mut a);
        g.render(&[4.2, 3.6, 1000.0, 7.0, 1.3], w, h, &mut b);
        assert_eq!(a, b);
        assert_eq!(MultiGauss2d::<13>::NAMES[12], "background [e-/px]");
        assert_eq!(MultiGauss2d::<13>::NAMES[7], "y [px]");
        assert!(one.at_bound(&[4.0, 3.0, 1.0, 0.0], w, h));
        assert!(!one.at_bound(&[4.0, 3.0, 100.0, 0.0], w, h));
    }
}
