//! k pixel-integrated 2-D Gaussians sharing one **free** width σ and a
//! constant background: θ = [x₁, y₁, N₁, …, x_k, y_k, N_k, σ, b] (px, px,
//! e⁻, …, px, e⁻/px), P = 3k + 2.
//!
//! The PSF's width measured where spots overlap (issue 22 §2): a one-emitter
//! fit with σ free widens to take in a neighbour's light, so in crowded
//! frames the width of single fits is the PSF's plus its neighbours'. With
//! every detected neighbour in the model, σ is the PSF's own. It is *not*
//! the model of the joint fits themselves ([`crate::MultiGauss2d`] holds σ
//! fixed): one σ per fit lets an unresolved pair trade its separation for
//! width. As a measurement over many fits, that trade only widens the
//! spread above the peak that the estimator takes.

use crate::gauss2d::{sigma_range_px, Axes, Width};
use crate::lm::{fit_within, FitStatus, LmConfig, PositionBox};
use crate::model::{PsfModel, Roi};
use crate::multi::{constrain_emitters, emitter_at_bound, start_values, MAX_EMITTERS};
use crate::Estimator;

/// Parameters of `k` emitters with a shared free σ: 3k + 2.
pub const fn params(k: usize) -> usize {
    3 * k + 2
}

/// k = (P − 2)/3 integrated Gaussians of one free width on one background.
#[derive(Debug, Clone)]
pub struct MultiGauss2dSigma<const P: usize> {
    /// The start value of σ (px).
    sigma0_px: f64,
    axes: Vec<Axes>,
}

impl<const P: usize> MultiGauss2dSigma<P> {
    /// Emitters in the model.
    pub const K: usize = (P - 2) / 3;
    /// Index of σ in θ.
    pub const SIGMA: usize = P - 2;

    /// The model of (P − 2)/3 emitters starting at width `sigma0_px`;
    /// panics unless P = 3k + 2 with 1 ≤ k ≤ [`MAX_EMITTERS`].
    pub fn new(sigma0_px: f64) -> Self {
        assert!(
            P % 3 == 2 && (1..=MAX_EMITTERS).contains(&Self::K),
            "P = 3k + 2 with 1 ≤ k ≤ {MAX_EMITTERS}"
        );
        MultiGauss2dSigma {
            sigma0_px,
            axes: (0..Self::K).map(|_| Axes::new()).collect(),
        }
    }

    /// Start values for emitters at `pos` (px, ROI coordinates; missing
    /// ones repeat the last): as [`crate::MultiGauss2d`]'s, σ at its start.
    pub fn start_at(&self, roi: &Roi, pos: &[(f64, f64)]) -> [f64; P] {
        let k = Self::K;
        let mut p = [(0.0, 0.0); MAX_EMITTERS];
        for (j, q) in p.iter_mut().enumerate().take(k) {
            *q = pos[j.min(pos.len().saturating_sub(1))];
        }
        let mut t0 = [0.0; 3 * MAX_EMITTERS + 1];
        start_values(roi, self.sigma0_px, &p[..k], &mut t0[..3 * k + 1]);
        let mut t = [0.0; P];
        t[..3 * k].copy_from_slice(&t0[..3 * k]);
        t[Self::SIGMA] = self.sigma0_px;
        t[P - 1] = t0[3 * k];
        t
    }

    /// Expected e⁻ in every pixel (row-major) of a w×h ROI at θ.
    pub fn render(&mut self, theta: &[f64; P], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }
}

impl<const P: usize> PsfModel<P> for MultiGauss2dSigma<P> {
    const NAMES: [&'static str; P] = {
        let mut n = ["x [px]"; P];
        let mut j = 0;
        while j < P - 2 {
            n[j + 1] = "y [px]";
            n[j + 2] = "photons [e-]";
            j += 3;
        }
        n[P - 2] = "sigma [px]";
        n[P - 1] = "background [e-/px]";
        n
    };
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; P] {
        self.start_at(roi, &[(x_px, y_px)])
    }

    /// As [`crate::MultiGauss2d`], σ within the single Gaussian's range.
    fn constrain(&self, t: &mut [f64; P], roi: &Roi) {
        constrain_emitters(&mut t[..3 * Self::K], roi);
        let (s0, s1) = sigma_range_px(roi.width, roi.height);
        t[Self::SIGMA] = t[Self::SIGMA].clamp(s0, s1);
        t[P - 1] = t[P - 1].max(0.0);
    }

    /// σ at either end of its range, or any emitter's photons at their
    /// floor or its position on its clamp.
    fn at_bound(&self, t: &[f64; P], w: usize, h: usize) -> bool {
        let near = |v: f64, b: f64| (v - b).abs() <= 1e-6 * b.abs().max(1.0);
        let (s0, s1) = sigma_range_px(w, h);
        near(t[Self::SIGMA], s0) || near(t[Self::SIGMA], s1) || emitter_at_bound(&t[..3 * Self::K], w, h)
    }

    fn eval<F: FnMut(usize, f64, &[f64; P])>(&mut self, t: &[f64; P], w: usize, h: usize, mut visit: F) {
        let wd = Width::of(t[Self::SIGMA]);
        for (j, a) in self.axes.iter_mut().enumerate() {
            a.fill((t[3 * j], wd), (t[3 * j + 1], wd), w, h, false);
        }
        let mut jac = [0.0; P];
        jac[P - 1] = 1.0;
        let b = t[P - 1];
        for r in 0..h {
            for c in 0..w {
                let mut mu = b;
                let mut ds = 0.0;
                for (j, a) in self.axes.iter().enumerate() {
                    let n = t[3 * j + 2];
                    let (ex, ey) = (a.ex.e[c], a.ey.e[r]);
                    let exy = ex * ey;
                    mu += n * exy;
                    jac[3 * j] = n * a.ex.de[c] * ey;
                    jac[3 * j + 1] = n * ex * a.ey.de[r];
                    jac[3 * j + 2] = exy;
                    ds += n * (a.ex.ds[c] * ey + ex * a.ey.ds[r]);
                }
                jac[Self::SIGMA] = ds;
                visit(r * w + c, mu, &jac);
            }
        }
    }
}

/// A fit of emitters with their width free ([`fit_free_width`]).
#[derive(Debug, Clone, Copy)]
pub struct FreeWidthFit {
    /// The fitted σ (px).
    pub sigma_px: f64,
    /// Final cost (χ² for WLS, deviance for MLE) and degrees of freedom.
    pub cost: f64,
    pub dof: usize,
    pub status: FitStatus,
}

/// Fits k = (`start.len()` − 1)/3 emitters (x, y, N each, then b, as
/// [`crate::MultiGauss2d`] orders them) with one free width from
/// `sigma0_px`, the first emitter's position to converge in `bounds`;
/// None unless 1 ≤ k ≤ [`MAX_EMITTERS`] and `start` holds 3k + 1 values.
pub fn fit_free_width<E: Estimator>(
    roi: &Roi,
    start: &[f64],
    sigma0_px: f64,
    lm: &LmConfig,
    bounds: PositionBox,
) -> Option<FreeWidthFit> {
    fn one<E: Estimator, const P: usize>(
        roi: &Roi,
        start: &[f64],
        sigma0_px: f64,
        lm: &LmConfig,
        bounds: PositionBox,
    ) -> FreeWidthFit {
        let mut m = MultiGauss2dSigma::<P>::new(sigma0_px);
        let mut s = [0.0; P];
        s[..P - 2].copy_from_slice(&start[..P - 2]);
        s[P - 2] = sigma0_px;
        s[P - 1] = start[P - 2];
        let o = fit_within::<_, E, P>(&mut m, roi, s, lm, bounds);
        FreeWidthFit {
            sigma_px: o.theta[P - 2],
            cost: o.cost,
            dof: o.dof,
            status: o.status,
        }
    }
    if start.len() % 3 != 1 {
        return None;
    }
    Some(match start.len() / 3 {
        1 => one::<E, 5>(roi, start, sigma0_px, lm, bounds),
        2 => one::<E, 8>(roi, start, sigma0_px, lm, bounds),
        3 => one::<E, 11>(roi, start, sigma0_px, lm, bounds),
        4 => one::<E, 14>(roi, start, sigma0_px, lm, bounds),
        5 => one::<E, 17>(roi, start, sigma0_px, lm, bounds),
        6 => one::<E, 20>(roi, start, sigma0_px, lm, bounds),
        7 => one::<E, 23>(roi, start, sigma0_px, lm, bounds),
        8 => one::<E, 26>(roi, start, sigma0_px, lm, bounds),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{fit, Gauss2d, LmConfig, MultiGauss2d, Wls};

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut m = MultiGauss2dSigma::<8>::new(1.2);
        let (w, h) = (13, 11);
        let t = [3.3, 4.2, 1500.0, 7.1, 6.35, 900.0, 1.27, 11.0];
        let mut jac = vec![[0.0; 8]; w * h];
        m.eval(&t, w, h, |i, _, j| jac[i] = *j);
        let render = |m: &mut MultiGauss2dSigma<8>, t: &[f64; 8]| {
            let mut v = vec![0.0; w * h];
            m.render(t, w, h, &mut v);
            v
        };
        for p in 0..8 {
            let step = 1e-6 * t[p].abs().max(1.0);
            let (mut tp, mut tm) = (t, t);
            tp[p] += step;
            tm[p] -= step;
            let (up, dn) = (render(&mut m, &tp), render(&mut m, &tm));
            for i in 0..w * h {
                let fd = (up[i] - dn[i]) / (2.0 * step);
                // As MultiGauss2d's test: the fast erf is smooth, positions looser.
                let tol = 1e-6 * (1.0 + fd.abs()) * if p == 2 || p == 5 || p == 7 { 1.0 } else { 100.0 };
                assert!((jac[i][p] - fd).abs() < tol, "p {p} px {i}: {} vs {fd}", jac[i][p]);
            }
        }
        assert_eq!(MultiGauss2dSigma::<8>::NAMES[6], "sigma [px]");
        assert_eq!(MultiGauss2dSigma::<8>::NAMES[4], "y [px]");
        assert_eq!(MultiGauss2dSigma::<8>::NAMES[5], "photons [e-]");
    }

    #[test]
    fn it_renders_as_the_fixed_width_model_at_its_sigma() {
        let (w, h) = (12, 10);
        let mut a = MultiGauss2dSigma::<8>::new(1.0);
        let mut b = MultiGauss2d::<7>::new(1.35);
        let (mut u, mut v) = (vec![0.0; w * h], vec![0.0; w * h]);
        a.render(&[3.3, 4.2, 1500.0, 7.1, 6.35, 900.0, 1.35, 11.0], w, h, &mut u);
        b.render(&[3.3, 4.2, 1500.0, 7.1, 6.35, 900.0, 11.0], w, h, &mut v);
        assert_eq!(u, v);
    }

    /// Two overlapping spots 2.5σ apart, noiseless: the joint fit with σ
    /// free recovers the width exactly, where a single emitter with σ free
    /// fitted to the pair comes out much wider.
    #[test]
    fn a_pair_fitted_jointly_gives_the_psf_width() {
        let (w, h, s) = (17, 15, 1.2);
        let mut truth = MultiGauss2d::<7>::new(s);
        let mut mu = vec![0.0; w * h];
        truth.render(&[6.2, 7.1, 2000.0, 9.2, 7.6, 1500.0, 20.0], w, h, &mut mu);
        let d: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
        let wt: Vec<f32> = mu.iter().map(|&v| (1.0 / (4.0 + v + 1.0)) as f32).collect();
        let rn = vec![4.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let mut m = MultiGauss2dSigma::<8>::new(1.6);
        let start = m.start_at(&roi, &[(6.0, 7.0), (9.5, 7.5)]);
        let out = fit::<_, Wls, 8>(&mut m, &roi, start, &LmConfig::default());
        assert!(out.converged(), "{:?}", out.status);
        assert!((out.theta[6] - s).abs() < 1e-3, "σ {}", out.theta[6]);
        // The same through fit_free_width, from MultiGauss2d's θ layout.
        let mut t = [0.0; 7];
        crate::multi::start_values(&roi, 1.6, &[(6.0, 7.0), (9.5, 7.5)], &mut t);
        let f = fit_free_width::<Wls>(&roi, &t, 1.6, &LmConfig::default(), PositionBox::roi(w, h)).unwrap();
        assert!(
            f.status == FitStatus::Converged && (f.sigma_px - s).abs() < 1e-3,
            "{f:?}"
        );
        assert_eq!(f.dof, w * h - 8);
        assert!(fit_free_width::<Wls>(&roi, &t[..6], 1.6, &LmConfig::default(), PositionBox::roi(w, h)).is_none());
        let mut one = Gauss2d::new(1.6);
        let st = one.start(&roi, 7.7, 7.3);
        let single = fit::<_, Wls, 5>(&mut one, &roi, st, &LmConfig::default());
        assert!(single.theta[4] > 1.15 * s, "single σ {}", single.theta[4]);
    }
}
