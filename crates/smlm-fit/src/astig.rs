//! The astigmatic 3-D Gaussian (Huang et al., Science 2008): a cylindrical
//! lens makes the spot elliptical, wide in x on one side of focus and in y
//! on the other, so its widths give z. μ(r, c) = N·Eₓ(c; x, σₓ(z))·E_y(r;
//! y, σ_y(z)) + b, with the pixel-integrated profiles of [`crate::Gauss2d`]
//! and each axis's defocus curve σ(z) = σ₀·√(1 + u² + A·u³ + B·u⁴),
//! u = (z − c)/d. Parameters [x (px), y (px), N (e⁻), b (e⁻/px), z (nm)].

use crate::gauss2d::{edge, pixel_profile, Gauss2d, INV_SQRT_2PI, MAX_SIDE, MIN_PHOTONS, SQRT_2};
use crate::model::{PsfModel, Roi};

/// One axis's width against z: σ(z) = σ₀·√(1 + u² + A·u³ + B·u⁴),
/// u = (z − c)/d (Huang et al. 2008).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DefocusCurve {
    /// Width at this axis's focus (px).
    pub sigma0_px: f64,
    /// This axis's focal plane (nm).
    pub c_nm: f64,
    /// Depth of focus (nm).
    pub d_nm: f64,
    /// Third- and fourth-order terms.
    pub a: f64,
    pub b: f64,
}

impl DefocusCurve {
    /// σ (px) and dσ/dz (px per nm) at `z_nm`.
    #[inline]
    pub fn sigma(&self, z_nm: f64) -> (f64, f64) {
        let u = (z_nm - self.c_nm) / self.d_nm;
        // The polynomial stays ≥ a small floor (a curve fitted with large A
        // or B could dip below 0 outside its range).
        let q = (1.0 + u * u * (1.0 + u * (self.a + u * self.b))).max(1e-6);
        let dq = u * (2.0 + u * (3.0 * self.a + 4.0 * self.b * u));
        let s = self.sigma0_px * q.sqrt();
        (s, self.sigma0_px * dq / (2.0 * q.sqrt() * self.d_nm))
    }
}

/// An astigmatic calibration: both defocus curves and the z range (nm)
/// they hold over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AstigCalibration {
    pub x: DefocusCurve,
    pub y: DefocusCurve,
    pub z_range_nm: (f64, f64),
}

impl AstigCalibration {
    /// The widest σ (px) of either axis over the range (scanned in 5 nm steps).
    pub fn max_sigma_px(&self) -> f64 {
        let (z0, z1) = self.z_range_nm;
        let steps = ((z1 - z0) / Z_START_STEP_NM).ceil().max(1.0) as usize;
        (0..=steps)
            .map(|k| (z0 + k as f64 * Z_START_STEP_NM).min(z1))
            .map(|z| self.x.sigma(z).0.max(self.y.sigma(z).0))
            .fold(0.0, f64::max)
    }
}

/// One axis's pixel profiles: fraction of the spot per pixel, and its
/// derivatives by the centre and by σ.
#[derive(Debug, Clone)]
struct Profile {
    e: [f64; MAX_SIDE],
    de: [f64; MAX_SIDE],
    ds: [f64; MAX_SIDE],
}

impl Profile {
    fn new() -> Self {
        Profile {
            e: [0.0; MAX_SIDE],
            de: [0.0; MAX_SIDE],
            ds: [0.0; MAX_SIDE],
        }
    }

    /// The n pixels of an axis whose spot is centred at `c` (px) with width
    /// `sigma` (px): the same arithmetic as [`Gauss2d`]'s axes (erfc by
    /// edge, so tail pixels stay positive); `exact`: libm's erfc and exp.
    fn fill(&mut self, c: f64, n: usize, sigma: f64, exact: bool) {
        let k = 1.0 / (SQRT_2 * sigma);
        let a = INV_SQRT_2PI / sigma;
        let at = |i: usize| edge(i as f64 - c, k, exact);
        let mut lo = at(0);
        for i in 0..n {
            let hi = at(i + 1);
            (self.e[i], self.de[i], self.ds[i]) = pixel_profile(lo, hi, a, sigma);
            lo = hi;
        }
    }
}

/// The astigmatic Gaussian with its two defocus curves and the z range
/// they were calibrated over (fits are bounded to it).
#[derive(Debug, Clone)]
pub struct Astig3d {
    pub x_curve: DefocusCurve,
    pub y_curve: DefocusCurve,
    /// Calibrated z range (nm): z is kept inside, and a fit that ends on
    /// its ends is at a bound.
    pub z_range_nm: (f64, f64),
    /// libm's erf (simulation ground truth) instead of the fast one.
    pub exact: bool,
    px: Box<Profile>,
    py: Box<Profile>,
}

/// Step (nm) of the scan of the z range for a fit's start value.
const Z_START_STEP_NM: f64 = 5.0;

impl Astig3d {
    pub fn new(x_curve: DefocusCurve, y_curve: DefocusCurve, z_range_nm: (f64, f64)) -> Self {
        Astig3d {
            x_curve,
            y_curve,
            z_range_nm,
            exact: false,
            px: Box::new(Profile::new()),
            py: Box::new(Profile::new()),
        }
    }

    /// The model of a calibration.
    pub fn from_calibration(c: &AstigCalibration) -> Self {
        Self::new(c.x, c.y, c.z_range_nm)
    }

    /// The model with libm's erf (simulation ground truth).
    pub fn exact(x_curve: DefocusCurve, y_curve: DefocusCurve, z_range_nm: (f64, f64)) -> Self {
        Astig3d {
            exact: true,
            ..Self::new(x_curve, y_curve, z_range_nm)
        }
    }

    /// σₓ and σ_y (px) at `z_nm`.
    pub fn sigmas(&self, z_nm: f64) -> (f64, f64) {
        (self.x_curve.sigma(z_nm).0, self.y_curve.sigma(z_nm).0)
    }

    /// Expected e⁻ in every pixel (row-major) for parameters `theta`.
    pub fn render(&mut self, theta: &[f64; 5], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }

    /// The z (nm) in the calibrated range whose widths are nearest (least
    /// squares) to `sx`, `sy` (px).
    fn z_from_widths(&self, sx: f64, sy: f64) -> f64 {
        let (z0, z1) = self.z_range_nm;
        let steps = ((z1 - z0) / Z_START_STEP_NM).ceil().max(1.0) as usize;
        let mut best = (f64::INFINITY, 0.5 * (z0 + z1));
        for k in 0..=steps {
            let z = (z0 + k as f64 * Z_START_STEP_NM).min(z1);
            let (a, b) = self.sigmas(z);
            let r = (a - sx).powi(2) + (b - sy).powi(2);
            if r < best.0 {
                best = (r, z);
            }
        }
        best.1
    }
}

impl PsfModel<5> for Astig3d {
    const NAMES: [&'static str; 5] = ["x [px]", "y [px]", "photons [e-]", "background [e-/px]", "z [nm]"];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// Background as [`Gauss2d::start`]; then z, with the photons that fit
    /// best at it, from the candidates: the z whose widths match the spot's
    /// second moments, and five z spread over the calibrated range — the
    /// one whose spot shape (photons fitted linearly) leaves the smallest
    /// squared residual. The moments alone are noisy enough at 1000 photons
    /// to pick the wrong side of focus now and then.
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        let (z0, z1) = self.z_range_nm;
        let zc = 0.5 * (z0 + z1);
        let (sx0, sy0) = self.sigmas(zc);
        let g = Gauss2d::new((sx0 * sy0).sqrt()).start(roi, x_px, y_px);
        let (b0, n0) = (g[3], g[2]);
        let (w, h) = (roi.width, roi.height);
        let (mut m0, mut mxx, mut myy) = (0.0, 0.0, 0.0);
        for r in 0..h {
            for c in 0..w {
                let v = (roi.data[r * w + c] as f64 - b0).max(0.0);
                let (dx, dy) = (c as f64 + 0.5 - x_px, r as f64 + 0.5 - y_px);
                m0 += v;
                mxx += v * dx * dx;
                myy += v * dy * dy;
            }
        }
        // A pixel's own width adds 1/12 px² to a second moment.
        let width = |m: f64| (m / m0 - 1.0 / 12.0).max(0.01).sqrt();
        let z_mom = if m0 > 0.0 {
            self.z_from_widths(width(mxx), width(myy))
        } else {
            zc
        };
        let (mut px, mut py) = (Profile::new(), Profile::new());
        let mut best = (f64::INFINITY, z_mom, n0);
        for z in [z_mom, z0, z0 + 0.25 * (z1 - z0), zc, z0 + 0.75 * (z1 - z0), z1] {
            let (sx, sy) = self.sigmas(z);
            px.fill(x_px, w, sx, false);
            py.fill(y_px, h, sy, false);
            let (mut de, mut ee) = (0.0, 0.0);
            for r in 0..h {
                for c in 0..w {
                    let e = px.e[c] * py.e[r];
                    de += (roi.data[r * w + c] as f64 - b0) * e;
                    ee += e * e;
                }
            }
            let n = (de / ee.max(1e-300)).max(MIN_PHOTONS);
            let mut sse = 0.0;
            for r in 0..h {
                for c in 0..w {
                    let res = roi.data[r * w + c] as f64 - b0 - n * px.e[c] * py.e[r];
                    sse += res * res;
                }
            }
            if sse < best.0 {
                best = (sse, z, n);
            }
        }
        [x_px, y_px, best.2, b0, best.1]
    }

    fn constrain(&self, t: &mut [f64; 5], roi: &Roi) {
        let (w, h) = (roi.width as f64, roi.height as f64);
        t[0] = t[0].clamp(-1.0, w + 1.0);
        t[1] = t[1].clamp(-1.0, h + 1.0);
        t[2] = t[2].max(MIN_PHOTONS);
        t[3] = t[3].max(0.0);
        t[4] = t[4].clamp(self.z_range_nm.0, self.z_range_nm.1);
    }

    /// z at either end of the calibrated range, photons at their floor, or
    /// the position on its clamp.
    fn at_bound(&self, t: &[f64; 5], w: usize, h: usize) -> bool {
        let near = |v: f64, b: f64| (v - b).abs() <= 1e-6 * b.abs().max(1.0);
        let (z0, z1) = self.z_range_nm;
        near(t[4], z0)
            || near(t[4], z1)
            || t[2] <= MIN_PHOTONS * (1.0 + 1e-9)
            || near(t[0], -1.0)
            || near(t[0], w as f64 + 1.0)
            || near(t[1], -1.0)
            || near(t[1], h as f64 + 1.0)
    }

    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 5])>(&mut self, t: &[f64; 5], w: usize, h: usize, mut visit: F) {
        let (x, y, n, b, z) = (t[0], t[1], t[2], t[3], t[4]);
        let (sx, dsx_dz) = self.x_curve.sigma(z);
        let (sy, dsy_dz) = self.y_curve.sigma(z);
        self.px.fill(x, w, sx, self.exact);
        self.py.fill(y, h, sy, self.exact);
        let (px, py) = (&*self.px, &*self.py);
        let mut jac = [0.0; 5];
        jac[3] = 1.0;
        for r in 0..h {
            let (ey, dey, dsy) = (py.e[r], py.de[r], py.ds[r]);
            for c in 0..w {
                let ex = px.e[c];
                let exy = ex * ey;
                jac[0] = n * px.de[c] * ey;
                jac[1] = n * ex * dey;
                jac[2] = exy;
                jac[4] = n * (px.ds[c] * ey * dsx_dz + ex * dsy * dsy_dz);
                visit(r * w + c, n * exy + b, &jac);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Defocus curves as a cylindrical lens gives them: x in focus 200 nm
    /// below, y 200 nm above the plane where σₓ = σ_y.
    pub(crate) fn curves() -> (DefocusCurve, DefocusCurve) {
        let c = |c_nm| DefocusCurve {
            sigma0_px: 1.2,
            c_nm,
            d_nm: 400.0,
            a: 0.05,
            b: 0.02,
        };
        (c(-200.0), c(200.0))
    }

    #[test]
    fn defocus_slope_matches_finite_differences() {
        let (cx, _) = curves();
        for z in [-500.0, -200.0, 0.0, 150.0, 600.0] {
            let (_, d) = cx.sigma(z);
            let fd = (cx.sigma(z + 1e-3).0 - cx.sigma(z - 1e-3).0) / 2e-3;
            assert!((d - fd).abs() < 1e-8, "z {z}: {d} vs {fd}");
        }
        assert!((cx.sigma(-200.0).0 - 1.2).abs() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_differences_and_equals_gauss2d_when_round() {
        let (cx, cy) = curves();
        // libm's erf: the fast one's 10⁻⁷ would swamp the differences.
        let mut m = Astig3d::exact(cx, cy, (-500.0, 500.0));
        let (w, h) = (11, 9);
        for t in [[5.2, 4.1, 1500.0, 12.0, -250.0], [4.7, 4.6, 800.0, 3.0, 130.0]] {
            let mut jac = vec![[0.0; 5]; w * h];
            m.eval(&t, w, h, |i, _, j| jac[i] = *j);
            for p in 0..5 {
                let step = 1e-6 * t[p].abs().max(1.0);
                let (mut tp, mut tm) = (t, t);
                tp[p] += step;
                tm[p] -= step;
                let (mut up, mut dn) = (vec![0.0; w * h], vec![0.0; w * h]);
                m.render(&tp, w, h, &mut up);
                m.render(&tm, w, h, &mut dn);
                for i in 0..w * h {
                    let fd = (up[i] - dn[i]) / (2.0 * step);
                    assert!(
                        (jac[i][p] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                        "param {p} pixel {i}: {} vs {fd}",
                        jac[i][p]
                    );
                }
            }
        }
        // Where σₓ = σ_y (z = 0 with mirror-image curves, A = 0) the model
        // is the round Gaussian of that width.
        let sym = |c_nm| DefocusCurve { a: 0.0, c_nm, ..cx };
        let mut m = Astig3d::exact(sym(-200.0), sym(200.0), (-500.0, 500.0));
        let mut g = Gauss2d::exact(1.0);
        let (s, _) = sym(-200.0).sigma(0.0);
        let (mut a, mut b) = (vec![0.0; w * h], vec![0.0; w * h]);
        m.render(&[5.3, 4.2, 1000.0, 5.0, 0.0], w, h, &mut a);
        g.render(&[5.3, 4.2, 1000.0, 5.0, s], w, h, &mut b);
        for i in 0..w * h {
            assert!((a[i] - b[i]).abs() < 1e-9 * (1.0 + b[i]), "pixel {i}");
        }
    }

    #[test]
    fn start_finds_the_side_of_focus_from_the_spot_shape() {
        let (cx, cy) = curves();
        let mut m = Astig3d::exact(cx, cy, (-500.0, 500.0));
        let (w, h) = (15, 15);
        for z in [-400.0, -150.0, 0.0, 150.0, 400.0] {
            let mut mu = vec![0.0; w * h];
            m.render(&[7.5, 7.5, 5000.0, 0.0, z], w, h, &mut mu);
            let d: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
            let z0 = vec![0.0f32; w * h];
            let roi = Roi {
                width: w,
                height: h,
                data: &d,
                weight: &z0,
                rn_var_e2: &z0,
            };
            let s = m.start(&roi, 7.5, 7.5);
            assert!((s[4] - z).abs() < 60.0, "z {z}: start {}", s[4]);
        }
    }
}
