//! One emitter seen in two spectral channels of a split view (ratiometric
//! multi-colour): parameters [x (px), y (px), N₁ (e⁻), N₂ (e⁻), b₁ (e⁻/px),
//! b₂ (e⁻/px), σ (px)], over a ROI that stacks the two channels' w×h ROIs:
//! rows 0..h are channel 1, rows h..2h channel 2. So the LM solver, both
//! estimators (per-pixel eq. 9 weights in both channels) and the CRLB take
//! it unchanged.
//!
//! The position is in channel-1 ROI coordinates. Channel 2 sees the emitter
//! at x₂ = L·(x, y) + o (channel-2 ROI coordinates), where L is the linear
//! part of the registration's inverse (channel 1 → channel 2) and o the
//! offset that puts the channel-2 ROI's origin in place ([`TwoColor::set_map`]):
//! for an affine registration this is the centre's exact image. The spot's
//! shape is not transformed beyond its scale: channel 2's width is
//! σ·√|det L| (an isotropic Gaussian under a small rotation stays itself).
//! σ is common to both channels and fitted (a dichroic's two bands differ in
//! width by a few %, far less than a free σ per channel would cost in
//! precision on the dim channel; fixing it would bias N when the PSF is not
//! the nominal one).

use crate::gauss2d::{sigma_range_px, start_at, Axes, Width, MIN_PHOTONS};
use crate::model::{NormalEq, PsfModel, Roi};
use crate::Estimator;

/// The joint two-channel Gaussian (see the module docs).
#[derive(Debug, Clone)]
pub struct TwoColor {
    /// Start value of σ (px).
    pub sigma0_px: f64,
    /// Linear part L of the channel-1 → channel-2 map (row-major).
    lin: [[f64; 2]; 2],
    /// Offset o (px) of the channel-2 ROI: x₂ = L·(x, y) + o.
    off: [f64; 2],
    /// σ₂ = scale·σ, scale = √|det L|.
    scale: f64,
    ax1: Axes,
    ax2: Axes,
}

impl TwoColor {
    /// The model with the identity map (channel 2's ROI on channel 1's).
    pub fn new(sigma0_px: f64) -> Self {
        TwoColor {
            sigma0_px,
            lin: [[1.0, 0.0], [0.0, 1.0]],
            off: [0.0, 0.0],
            scale: 1.0,
            ax1: Axes::new(),
            ax2: Axes::new(),
        }
    }

    /// Sets the map from channel-1 ROI coordinates (px) to channel-2 ROI
    /// coordinates: x₂ = `lin`·(x, y) + `off`.
    pub fn set_map(&mut self, lin: [[f64; 2]; 2], off: [f64; 2]) {
        self.lin = lin;
        self.off = off;
        let det = lin[0][0] * lin[1][1] - lin[0][1] * lin[1][0];
        self.scale = det.abs().sqrt().max(1e-6);
    }

    /// Where channel 2 sees a channel-1 ROI position (px, channel-2 ROI coordinates).
    pub fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let l = &self.lin;
        (
            l[0][0] * x + l[0][1] * y + self.off[0],
            l[1][0] * x + l[1][1] * y + self.off[1],
        )
    }

    /// Expected e⁻ in every pixel of the stacked w×2h ROI (row-major).
    pub fn render(&mut self, theta: &[f64; 7], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }

    /// The ratio N₂/(N₁ + N₂) and its variance from the covariance of
    /// (N₁, N₂) (delta method; `var` are the diagonal variances and `cov12`
    /// their covariance).
    pub fn ratio(n1: f64, n2: f64, var1: f64, var2: f64, cov12: f64) -> (f64, f64) {
        let s = n1 + n2;
        let r = n2 / s;
        // ∂r/∂N₁ = −N₂/s², ∂r/∂N₂ = N₁/s².
        let (a, b) = (-n2 / (s * s), n1 / (s * s));
        (r, a * a * var1 + b * b * var2 + 2.0 * a * b * cov12)
    }
}

/// The two channels' halves of a stacked ROI.
fn halves<'a>(roi: &Roi<'a>) -> (Roi<'a>, Roi<'a>) {
    let (w, h) = (roi.width, roi.height / 2);
    let n = w * h;
    let part = |a: &'a [f32], k: usize| &a[k * n..(k + 1) * n];
    let mk = |k| Roi {
        width: w,
        height: h,
        data: part(roi.data, k),
        weight: part(roi.weight, k),
        rn_var_e2: part(roi.rn_var_e2, k),
    };
    (mk(0), mk(1))
}

impl PsfModel<7> for TwoColor {
    const NAMES: [&'static str; 7] = [
        "x [px]",
        "y [px]",
        "photons_1 [e-]",
        "photons_2 [e-]",
        "background_1 [e-/px]",
        "background_2 [e-/px]",
        "sigma [px]",
    ];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// Each channel's photons and background from its own half (the
    /// Gaussian's start: border median, sum above it); x, y as given.
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 7] {
        let (r1, r2) = halves(roi);
        let s1 = start_at(&r1, x_px, y_px, self.sigma0_px);
        let (x2, y2) = self.map(x_px, y_px);
        let s2 = start_at(&r2, x2, y2, self.sigma0_px * self.scale);
        [x_px, y_px, s1[2], s2[2], s1[3], s2[3], self.sigma0_px]
    }

    fn constrain(&self, t: &mut [f64; 7], roi: &Roi) {
        let (w, h) = (roi.width, roi.height / 2);
        t[0] = t[0].clamp(-1.0, w as f64 + 1.0);
        t[1] = t[1].clamp(-1.0, h as f64 + 1.0);
        t[2] = t[2].max(MIN_PHOTONS);
        t[3] = t[3].max(MIN_PHOTONS);
        t[4] = t[4].max(0.0);
        t[5] = t[5].max(0.0);
        let (s0, s1) = sigma_range_px(w, h);
        t[6] = t[6].clamp(s0, s1);
    }

    /// σ at either end of its range, the position on its clamp, or both
    /// channels' photons at their floor (one empty channel is a valid
    /// ratio of 0 or 1). `h` is the stacked height.
    fn at_bound(&self, t: &[f64; 7], w: usize, h: usize) -> bool {
        let h = h / 2;
        let (s0, s1) = sigma_range_px(w, h);
        let near = |v: f64, b: f64| (v - b).abs() <= 1e-6 * b.abs().max(1.0);
        let clamped = |v: f64, n: usize| near(v, -1.0) || near(v, n as f64 + 1.0);
        let floor = |n: f64| n <= MIN_PHOTONS * (1.0 + 1e-9);
        near(t[6], s0) || near(t[6], s1) || (floor(t[2]) && floor(t[3])) || clamped(t[0], w) || clamped(t[1], h)
    }

    /// Each channel's separable normal equations (the 2-D Gaussian's row
    /// sums, [`Axes::normal_equations`]) in its own parameters [x_k, y_k,
    /// N_k, b_k, σ_k], then carried into θ by the chain rule: J = Mₖᵀ·Jₖ
    /// with Mₖ the 5×7 map of ∂(x_k, y_k, N_k, b_k, σ_k)/∂θ, so A = Σ MₖᵀAₖMₖ
    /// and g = Σ Mₖᵀgₖ (the same sums as the generic path, ~2× faster).
    fn normal_equations<E: Estimator>(&mut self, t: &[f64; 7], roi: &Roi) -> Option<NormalEq<7>> {
        let (r1, r2) = halves(roi);
        let (x, y, n1, n2, b1, b2, s) = (t[0], t[1], t[2], t[3], t[4], t[5], t[6]);
        let w1 = Width::of(s);
        let (c1, a1, g1) = self.ax1.normal_equations::<E>((x, w1), (y, w1), (n1, b1), &r1, false)?;
        let (x2, y2) = self.map(x, y);
        let w2 = Width::by_param(s * self.scale, self.scale);
        let (c2, a2, g2) = self
            .ax2
            .normal_equations::<E>((x2, w2), (y2, w2), (n2, b2), &r2, false)?;
        let l = self.lin;
        let mut m1 = [[0.0; 7]; 5];
        (m1[0][0], m1[1][1], m1[2][2], m1[3][4], m1[4][6]) = (1.0, 1.0, 1.0, 1.0, 1.0);
        let mut m2 = [[0.0; 7]; 5];
        (m2[0][0], m2[0][1], m2[1][0], m2[1][1]) = (l[0][0], l[0][1], l[1][0], l[1][1]);
        (m2[2][3], m2[3][5], m2[4][6]) = (1.0, 1.0, 1.0);
        let mut a = [[0.0; 7]; 7];
        let mut g = [0.0; 7];
        for (ak, gk, m) in [(&a1, &g1, &m1), (&a2, &g2, &m2)] {
            // (Aₖ·Mₖ) first: 5×7.
            let mut am = [[0.0; 7]; 5];
            for p in 0..5 {
                for q in 0..7 {
                    am[p][q] = (0..5).map(|r| ak[p][r] * m[r][q]).sum();
                }
            }
            for p in 0..7 {
                g[p] += (0..5).map(|r| m[r][p] * gk[r]).sum::<f64>();
                for q in 0..7 {
                    a[p][q] += (0..5).map(|r| m[r][p] * am[r][q]).sum::<f64>();
                }
            }
        }
        Some((c1 + c2, a, g))
    }

    /// `h` is the stacked height (2× a channel's).
    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 7])>(&mut self, t: &[f64; 7], w: usize, h: usize, mut visit: F) {
        let h = h / 2;
        let (x, y, n1, n2, b1, b2, s) = (t[0], t[1], t[2], t[3], t[4], t[5], t[6]);
        let w1 = Width::of(s);
        self.ax1.fill((x, w1), (y, w1), w, h, false);
        let (x2, y2) = self.map(x, y);
        let w2 = Width::by_param(s * self.scale, self.scale);
        self.ax2.fill((x2, w2), (y2, w2), w, h, false);
        let mut jac = [0.0; 7];
        self.ax1.visit((n1, b1), w, h, |i, mu, j| {
            jac = [j[0], j[1], j[2], 0.0, 1.0, 0.0, j[4]];
            visit(i, mu, &jac);
        });
        let l = self.lin;
        let n = w * h;
        self.ax2.visit((n2, b2), w, h, |i, mu, j| {
            // ∂μ/∂x = ∂μ/∂x₂·L₀₀ + ∂μ/∂y₂·L₁₀ (chain rule through the map).
            jac = [
                j[0] * l[0][0] + j[1] * l[1][0],
                j[0] * l[0][1] + j[1] * l[1][1],
                0.0,
                j[2],
                0.0,
                1.0,
                j[4],
            ];
            visit(n + i, mu, &jac);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> TwoColor {
        let mut m = TwoColor::new(1.3);
        // A 1° rotation, 1 % scale and a shift.
        let (c, s) = (1.01 * 0.01745f64.cos(), 1.01 * 0.01745f64.sin());
        m.set_map([[c, -s], [s, c]], [0.4, -0.3]);
        m
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut m = model();
        let (w, h) = (11, 22);
        let t = [5.2, 4.9, 700.0, 900.0, 12.0, 9.0, 1.37];
        let mut jac = vec![[0.0; 7]; w * h];
        let mut mu0 = vec![0.0; w * h];
        m.eval(&t, w, h, |i, mu, j| {
            jac[i] = *j;
            mu0[i] = mu;
        });
        for p in 0..7 {
            let step = 1e-6 * t[p].abs().max(1.0);
            let (mut tp, mut tm) = (t, t);
            tp[p] += step;
            tm[p] -= step;
            let (mut up, mut dn) = (vec![0.0; w * h], vec![0.0; w * h]);
            m.render(&tp, w, h, &mut up);
            m.render(&tm, w, h, &mut dn);
            for i in 0..w * h {
                let fd = (up[i] - dn[i]) / (2.0 * step);
                // The fast erf's 1.2·10⁻⁷ relative error, differenced over the step.
                let tol = 1e-4 * (1.0 + jac[i][p].abs()) + 1e-7 * mu0[i] / step;
                assert!(
                    (fd - jac[i][p]).abs() < tol,
                    "param {p} pixel {i}: fd {fd} vs {}",
                    jac[i][p]
                );
            }
        }
    }

    #[test]
    fn separable_normal_equations_equal_the_generic_ones() {
        let mut m = model();
        let (w, h) = (9, 18);
        let t = [4.2, 3.9, 700.0, 900.0, 12.0, 9.0, 1.37];
        let mut mu = vec![0.0; w * h];
        m.render(&[4.0, 4.1, 650.0, 950.0, 11.0, 9.5, 1.3], w, h, &mut mu);
        let d: Vec<f32> = mu
            .iter()
            .enumerate()
            .map(|(i, v)| (v + (i % 7) as f64 - 3.0) as f32)
            .collect();
        let wt: Vec<f32> = d.iter().map(|v| 1.0 / (2.0 + v.max(0.0) + 1.0)).collect();
        let rn = vec![2.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        fn same(a: NormalEq<7>, b: NormalEq<7>) {
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (1.0 + x.abs().max(y.abs()));
            assert!(close(a.0, b.0), "cost {} vs {}", a.0, b.0);
            for p in 0..7 {
                assert!(close(a.2[p], b.2[p]), "g[{p}] {} vs {}", a.2[p], b.2[p]);
                for q in 0..7 {
                    assert!(
                        close(a.1[p][q], b.1[p][q]),
                        "a[{p}][{q}] {} vs {}",
                        a.1[p][q],
                        b.1[p][q]
                    );
                }
            }
        }
        let fast = m.normal_equations::<crate::Wls>(&t, &roi).unwrap();
        let slow = crate::model::normal_equations_generic::<_, crate::Wls, 7>(&mut m, &roi, &t).unwrap();
        same(fast, slow);
        let fast = m.normal_equations::<crate::Mle>(&t, &roi).unwrap();
        let slow = crate::model::normal_equations_generic::<_, crate::Mle, 7>(&mut m, &roi, &t).unwrap();
        same(fast, slow);
    }

    #[test]
    fn channels_hold_their_photons_at_the_mapped_centre() {
        let mut m = model();
        let (w, h) = (31, 62);
        let t = [15.0, 15.5, 600.0, 1400.0, 0.0, 0.0, 1.2];
        let mut mu = vec![0.0; w * h];
        m.render(&t, w, h, &mut mu);
        let n = w * h / 2;
        let (s1, s2): (f64, f64) = (mu[..n].iter().sum(), mu[n..].iter().sum());
        assert!((s1 - 600.0).abs() < 1e-3 && (s2 - 1400.0).abs() < 1e-3, "{s1} {s2}");
        // Channel 2's centroid is the mapped position.
        let (x2, y2) = m.map(15.0, 15.5);
        let (mut cx, mut cy) = (0.0, 0.0);
        for r in 0..h / 2 {
            for c in 0..w {
                cx += mu[n + r * w + c] * (c as f64 + 0.5);
                cy += mu[n + r * w + c] * (r as f64 + 0.5);
            }
        }
        assert!((cx / s2 - x2).abs() < 1e-4 && (cy / s2 - y2).abs() < 1e-4);
        let (r, v) = TwoColor::ratio(300.0, 700.0, 300.0, 700.0, 0.0);
        assert!((r - 0.7).abs() < 1e-12);
        // Poisson counts: Var r = r(1 − r)/N.
        assert!((v - 0.21 / 1000.0).abs() < 1e-12);
    }
}
