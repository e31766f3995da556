//! The pixel-integrated elliptical Gaussian with widths of its own in x and
//! y: μ(r, c) = N·Eₓ(c; x, σₓ)·E_y(r; y, σ_y) + b. Parameters [x (px),
//! y (px), N (e⁻), b (e⁻/px), σₓ (px), σ_y (px)]. Its job is PSF
//! calibration: the widths of a bead in every plane of a z-stack give the
//! astigmatic defocus curves (Huang et al., Science 2008).

use crate::gauss2d::{
    edge, on_bound, pixel_profile, sigma_range_px, xyn_at_bound, Gauss2d, INV_SQRT_2PI, MAX_SIDE, MIN_PHOTONS, SQRT_2,
};
use crate::model::{PsfModel, Roi};

/// One axis's pixel profiles and their derivatives by centre and width.
#[derive(Debug, Clone)]
struct Axis {
    e: [f64; MAX_SIDE],
    de: [f64; MAX_SIDE],
    ds: [f64; MAX_SIDE],
}

impl Axis {
    fn new() -> Self {
        Axis {
            e: [0.0; MAX_SIDE],
            de: [0.0; MAX_SIDE],
            ds: [0.0; MAX_SIDE],
        }
    }

    /// The n pixels of an axis whose spot is centred at `c` (px), width `sigma` (px).
    fn fill(&mut self, c: f64, n: usize, sigma: f64, exact: bool) {
        let k = 1.0 / (SQRT_2 * sigma);
        let a = INV_SQRT_2PI / sigma;
        let at = |i: usize| edge(i as f64 - c, k, exact);
        let mut lo = at(0);
        for i in 0..n {
            let hi = at(i + 1);
            (self.e[i], self.de[i], self.ds[i]) = pixel_profile(lo, hi, a, a / sigma);
            lo = hi;
        }
    }
}

/// The elliptical Gaussian; `sigma0_px` is the start width of both axes.
#[derive(Debug, Clone)]
pub struct Gauss2dElliptic {
    pub sigma0_px: f64,
    /// libm's erf (simulation ground truth) instead of the fast one.
    pub exact: bool,
    px: Box<Axis>,
    py: Box<Axis>,
}

impl Gauss2dElliptic {
    pub fn new(sigma0_px: f64) -> Self {
        Gauss2dElliptic {
            sigma0_px,
            exact: false,
            px: Box::new(Axis::new()),
            py: Box::new(Axis::new()),
        }
    }

    /// Expected e⁻ in every pixel (row-major) for parameters `theta`.
    pub fn render(&mut self, theta: &[f64; 6], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }
}

impl PsfModel<6> for Gauss2dElliptic {
    const NAMES: [&'static str; 6] = [
        "x [px]",
        "y [px]",
        "photons [e-]",
        "background [e-/px]",
        "sigma_x [px]",
        "sigma_y [px]",
    ];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// Position, photons and background as [`Gauss2d::start`]; each width
    /// from the spot's second moment along its axis (less a pixel's own
    /// 1/12 px²), which tells a defocused bead's elongation.
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 6] {
        let g = Gauss2d::new(self.sigma0_px).start(roi, x_px, y_px);
        let (w, h) = (roi.width, roi.height);
        let (mut m0, mut mxx, mut myy) = (0.0, 0.0, 0.0);
        for r in 0..h {
            for c in 0..w {
                let v = (roi.data[r * w + c] as f64 - g[3]).max(0.0);
                let (dx, dy) = (c as f64 + 0.5 - x_px, r as f64 + 0.5 - y_px);
                m0 += v;
                mxx += v * dx * dx;
                myy += v * dy * dy;
            }
        }
        let (s0, s1) = sigma_range_px(w, h);
        let width = |m: f64| {
            if m0 > 0.0 {
                (m / m0 - 1.0 / 12.0).max(s0 * s0).sqrt().min(0.8 * s1)
            } else {
                self.sigma0_px
            }
        };
        [g[0], g[1], g[2], g[3], width(mxx), width(myy)]
    }

    fn constrain(&self, t: &mut [f64; 6], roi: &Roi) {
        let (w, h) = (roi.width as f64, roi.height as f64);
        t[0] = t[0].clamp(-1.0, w + 1.0);
        t[1] = t[1].clamp(-1.0, h + 1.0);
        t[2] = t[2].max(MIN_PHOTONS);
        t[3] = t[3].max(0.0);
        let (s0, s1) = sigma_range_px(roi.width, roi.height);
        t[4] = t[4].clamp(s0, s1);
        t[5] = t[5].clamp(s0, s1);
    }

    /// A width on either bound, photons at their floor, or the position on its clamp.
    fn at_bound(&self, t: &[f64; 6], w: usize, h: usize) -> bool {
        let (s0, s1) = sigma_range_px(w, h);
        [t[4], t[5]].iter().any(|&s| on_bound(s, s0) || on_bound(s, s1)) || xyn_at_bound(t[0], t[1], t[2], w, h)
    }

    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 6])>(&mut self, t: &[f64; 6], w: usize, h: usize, mut visit: F) {
        let (x, y, n, b, sx, sy) = (t[0], t[1], t[2], t[3], t[4], t[5]);
        self.px.fill(x, w, sx, self.exact);
        self.py.fill(y, h, sy, self.exact);
        let (px, py) = (&*self.px, &*self.py);
        let mut jac = [0.0; 6];
        jac[3] = 1.0;
        for r in 0..h {
            let (ey, dey, dsy) = (py.e[r], py.de[r], py.ds[r]);
            for c in 0..w {
                let ex = px.e[c];
                jac[0] = n * px.de[c] * ey;
                jac[1] = n * ex * dey;
                jac[2] = ex * ey;
                jac[4] = n * px.ds[c] * ey;
                jac[5] = n * ex * dsy;
                visit(r * w + c, n * ex * ey + b, &jac);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobian_matches_finite_differences_and_round_is_gauss2d() {
        let mut m = Gauss2dElliptic::new(1.3);
        m.exact = true;
        let (w, h) = (11, 9);
        crate::model::testing::assert_jacobian(&mut m, &[5.2, 4.1, 1500.0, 12.0, 1.1, 1.9], w, h);
        let mut g = Gauss2d::exact(1.0);
        let (mut a, mut b) = (vec![0.0; w * h], vec![0.0; w * h]);
        m.render(&[5.3, 4.2, 1000.0, 5.0, 1.4, 1.4], w, h, &mut a);
        g.render(&[5.3, 4.2, 1000.0, 5.0, 1.4], w, h, &mut b);
        for i in 0..w * h {
            assert!((a[i] - b[i]).abs() < 1e-9 * (1.0 + b[i]), "pixel {i}");
        }
    }

    #[test]
    fn fits_recover_both_widths() {
        let mut m = Gauss2dElliptic::new(1.3);
        let (w, h) = (15, 15);
        let truth = [7.3, 7.6, 20000.0, 3.0, 1.1, 2.2];
        let mut mu = vec![0.0; w * h];
        m.render(&truth, w, h, &mut mu);
        let d: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
        let wt: Vec<f32> = mu.iter().map(|&v| (1.0 / (v + 2.0)) as f32).collect();
        let rn = vec![1.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let s = m.start(&roi, 7.5, 7.5);
        assert!(s[5] > s[4] * 1.4, "moments see the elongation: {s:?}");
        let out = crate::fit::<_, crate::Wls, 6>(&mut m, &roi, s, &crate::LmConfig::default());
        for p in 0..6 {
            assert!(
                (out.theta[p] - truth[p]).abs() < 1e-4 * truth[p],
                "param {p}: {:?}",
                out.theta
            );
        }
    }
}
