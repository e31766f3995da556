//! The astigmatic 3-D Gaussian (Huang et al., Science 2008): a cylindrical
//! lens makes the spot elliptical, wide in x on one side of focus and in y
//! on the other, so its widths give z. μ(r, c) = N·Eₓ(c; x, σₓ(z))·E_y(r;
//! y, σ_y(z)) + b, with the pixel-integrated profiles of [`crate::Gauss2d`]
//! and each axis's defocus curve σ(z) = σ₀·√(1 + u² + A·u³ + B·u⁴),
//! u = (z − c)/d. Parameters [x (px), y (px), N (e⁻), b (e⁻/px), z (nm)].

use crate::batch::{LaneModel, LaneRois, Lanes, LANES};
use crate::estimator::Estimator;
use crate::fastmath;
use crate::gauss2d::{border_median, on_bound, xyn_at_bound, Axes, Width, INV_SQRT_2PI, MAX_SIDE, MIN_PHOTONS};
use crate::model::{NormalEq, PsfModel, Roi};
use crate::separable_lanes::{LaneWidths, SeparableLanes};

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
    #[inline(always)]
    pub fn sigma(&self, z_nm: f64) -> (f64, f64) {
        let u = (z_nm - self.c_nm) / self.d_nm;
        let q = self.q(u);
        let dq = u * (2.0 + u * (3.0 * self.a + 4.0 * self.b * u));
        let s = self.sigma0_px * q.sqrt();
        (s, self.sigma0_px * dq / (2.0 * q.sqrt() * self.d_nm))
    }

    /// (σ/σ₀)² at u = (z − c)/d. The polynomial stays ≥ a small floor (a
    /// curve fitted with large A or B could dip below 0 outside its range).
    #[inline(always)]
    fn q(&self, u: f64) -> f64 {
        (1.0 + u * u * (1.0 + u * (self.a + u * self.b))).max(1e-6)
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

/// z candidates of the start's shape scan (the moments' z and five spread
/// over the range), padded with copies of the first to a whole vector.
const START_Z: usize = 8;

/// Each candidate's share of the spot in each of an axis's n pixels, for
/// the start's shape scan, into `out[i][k]`: centre `c` (px), candidate
/// k's width `sigma[k]` (px). The Gaussian at the pixel centres with its
/// width broadened by the pixel's (σ² + 1/12 px²), within ~1 % of the
/// pixel integral at σ ≥ 1 px: one exp per pixel instead of the integral's
/// two exps and a polynomial per edge, which were half the start's time
/// (the fit itself integrates).
#[inline(always)]
fn profiles_into(c: f64, n: usize, sigma: &[f64; START_Z], out: &mut [[f64; START_Z]; MAX_SIDE]) {
    let (mut a, mut norm) = ([0.0; START_Z], [0.0; START_Z]);
    for l in 0..START_Z {
        let var = sigma[l] * sigma[l] + 1.0 / 12.0;
        a[l] = -0.5 / var;
        norm[l] = INV_SQRT_2PI / var.sqrt();
    }
    for i in 0..n {
        let t = i as f64 + 0.5 - c;
        for l in 0..START_Z {
            out[i][l] = norm[l] * fastmath::exp(a[l] * (t * t));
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
    /// Both axes' profiles, with dσ/dz folded into their width derivatives.
    axes: Axes,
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
            axes: Axes::new(),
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

    /// Both axes' width terms at `z_nm`, their σ-derivatives by z (chain
    /// rule through the defocus curves' dσ/dz): the same arithmetic in the
    /// single fit and in the batched lanes.
    #[inline(always)]
    pub(crate) fn widths(&self, z_nm: f64) -> (Width, Width) {
        let (sx, dsx) = self.x_curve.sigma(z_nm);
        let (sy, dsy) = self.y_curve.sigma(z_nm);
        (Width::by_param(sx, dsx), Width::by_param(sy, dsy))
    }

    /// Expected e⁻ in every pixel (row-major) for parameters `theta`.
    pub fn render(&mut self, theta: &[f64; 5], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }

    /// The z (nm) in the calibrated range, on a 5 nm grid, whose widths are
    /// nearest (least squares) to `sx`, `sy` (px): a scan of every 16th grid
    /// point (80 nm), then of every 4th around the best of them, then of
    /// every point around the best of those. (The widths change smoothly
    /// with z, over hundreds of nm; the full scan was a third of the start's
    /// time.)
    #[inline(always)]
    fn z_from_widths(&self, sx: f64, sy: f64) -> f64 {
        let (z0, z1) = self.z_range_nm;
        let steps = ((z1 - z0) / Z_START_STEP_NM).ceil().max(1.0) as usize;
        let mut best = (f64::INFINITY, steps / 2);
        self.scan_widths((sx, sy), (0, 16, steps), &mut best);
        for stride in [4, 1] {
            // The points of this stride between the best one's neighbours
            // at the previous stride.
            let (kc, reach) = (best.1, 3 * stride);
            let mut near = (f64::INFINITY, kc);
            let span = (kc.saturating_sub(reach), stride, (kc + reach).min(steps));
            self.scan_widths((sx, sy), span, &mut near);
            if near.0 <= best.0 {
                best = near;
            }
        }
        self.z_grid(best.1)
    }

    /// Point k of the start's 5 nm grid over the z range (nm).
    #[inline(always)]
    fn z_grid(&self, k: usize) -> f64 {
        (self.z_range_nm.0 + k as f64 * Z_START_STEP_NM).min(self.z_range_nm.1)
    }

    /// The grid points k0, k0 + stride, … and `last`, 8 at a time: their
    /// squared width errors from (`sx`, `sy`) (vectorized), then the first
    /// smallest into `best` (error, k) where smaller.
    #[inline(always)]
    fn scan_widths(&self, (sx, sy): (f64, f64), (k0, stride, last): (usize, usize, usize), best: &mut (f64, usize)) {
        let (cx, cy) = (&self.x_curve, &self.y_curve);
        // σ(z) with a multiplication by 1/d (a division per point was most
        // of the scan's time; ranking needs no last bit).
        let (ix, iy) = (1.0 / cx.d_nm, 1.0 / cy.d_nm);
        let mut k = k0;
        loop {
            // Points past `last` are `last` (so it is always scanned).
            let (mut r, mut at) = ([0.0; 8], [0; 8]);
            for l in 0..8 {
                at[l] = (k + stride * l).min(last);
                let z = self.z_grid(at[l]);
                let a = cx.sigma0_px * cx.q((z - cx.c_nm) * ix).sqrt();
                let b = cy.sigma0_px * cy.q((z - cy.c_nm) * iy).sqrt();
                r[l] = (a - sx).powi(2) + (b - sy).powi(2);
            }
            for l in 0..8 {
                // (A select, not a branch: which point wins is data, and
                // mispredicted branches were a tenth of the start's time.)
                let better = r[l] < best.0;
                best.0 = if better { r[l] } else { best.0 };
                best.1 = if better { at[l] } else { best.1 };
            }
            if k + 7 * stride >= last {
                break;
            }
            k += 8 * stride;
        }
    }

    /// [`PsfModel::start`] on whatever vector unit the caller was compiled for.
    #[inline(always)]
    fn start_any(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        let (z0, z1) = self.z_range_nm;
        let zc = 0.5 * (z0 + z1);
        let b0 = border_median(roi);
        let (w, h) = (roi.width, roi.height);
        let d = &roi.data[..w * h];
        // The spot's second moments above b₀, row by row (short chains of
        // sums, which overlap).
        let (mut m0, mut mxx, mut myy) = (0.0, 0.0, 0.0);
        for r in 0..h {
            let (mut s0, mut sxx) = (0.0, 0.0);
            for c in 0..w {
                let v = (d[r * w + c] as f64 - b0).max(0.0);
                let dx = c as f64 + 0.5 - x_px;
                s0 += v;
                sxx += v * dx * dx;
            }
            let dy = r as f64 + 0.5 - y_px;
            m0 += s0;
            mxx += sxx;
            myy += s0 * dy * dy;
        }
        // A pixel's own width adds 1/12 px² to a second moment.
        let width = |m: f64| (m / m0 - 1.0 / 12.0).max(0.01).sqrt();
        let z_mom = if m0 > 0.0 {
            self.z_from_widths(width(mxx), width(myy))
        } else {
            zc
        };
        let zs = [
            z_mom,
            z0,
            z0 + 0.25 * (z1 - z0),
            zc,
            z0 + 0.75 * (z1 - z0),
            z1,
            z_mom,
            z_mom,
        ];
        let (mut sx, mut sy) = ([0.0; START_Z], [0.0; START_Z]);
        for k in 0..START_Z {
            (sx[k], sy[k]) = (self.x_curve.sigma(zs[k]).0, self.y_curve.sigma(zs[k]).0);
        }
        let (mut ex, mut ey) = ([[0.0; START_Z]; MAX_SIDE], [[0.0; START_Z]; MAX_SIDE]);
        profiles_into(x_px, w, &sx, &mut ex);
        profiles_into(y_px, h, &sy, &mut ey);
        // Each candidate's photons fitted linearly to D = d − b₀ (N =
        // ⟨D, E⟩/|E|², at least MIN_PHOTONS) and its squared residual
        // |D − N·E|² = |D|² − 2N⟨D, E⟩ + N²|E|², compared without the
        // common |D|²; the shape E = Eₓ·E_yᵀ is separable, so one pass over
        // the pixels serves every candidate.
        let mut de = [0.0; START_Z];
        for r in 0..h {
            let mut v = [0.0; START_Z];
            for c in 0..w {
                let dv = d[r * w + c] as f64 - b0;
                for k in 0..START_Z {
                    v[k] += dv * ex[c][k];
                }
            }
            for k in 0..START_Z {
                de[k] += ey[r][k] * v[k];
            }
        }
        let (mut xx, mut yy) = ([0.0; START_Z], [0.0; START_Z]);
        for c in 0..w {
            for k in 0..START_Z {
                xx[k] += ex[c][k] * ex[c][k];
            }
        }
        for r in 0..h {
            for k in 0..START_Z {
                yy[k] += ey[r][k] * ey[r][k];
            }
        }
        // (Photons where no candidate compares, e.g. NaN data: the sum above b₀.)
        let mut best = (f64::INFINITY, z_mom, m0.max(10.0));
        for k in 0..6 {
            let ee = xx[k] * yy[k];
            let n = (de[k] / ee.max(1e-300)).max(MIN_PHOTONS);
            let sse = n * (n * ee - 2.0 * de[k]);
            if sse < best.0 {
                best = (sse, zs[k], n);
            }
        }
        [x_px, y_px, best.2, b0, best.1]
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn start_avx512(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        self.start_any(roi, x_px, y_px)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn start_avx2(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        self.start_any(roi, x_px, y_px)
    }
}

impl PsfModel<5> for Astig3d {
    const NAMES: [&'static str; 5] = ["x [px]", "y [px]", "photons [e-]", "background [e-/px]", "z [nm]"];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// Background as [`crate::Gauss2d::start`]; then z, with the photons
    /// that fit best at it, from the candidates: the z whose widths match the
    /// spot's second moments, and five z spread over the calibrated range —
    /// the one whose spot shape (photons fitted linearly) leaves the smallest
    /// squared residual. The moments alone are noisy enough at 1000 photons
    /// to pick the wrong side of focus now and then. Vectorized (the
    /// candidates side by side): it was twice a batched fit's cost.
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked just above).
                return unsafe { self.start_avx512(roi, x_px, y_px) };
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { self.start_avx2(roi, x_px, y_px) };
            }
        }
        self.start_any(roi, x_px, y_px)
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
        let (z0, z1) = self.z_range_nm;
        on_bound(t[4], z0) || on_bound(t[4], z1) || xyn_at_bound(t[0], t[1], t[2], w, h)
    }

    /// ∂μ/∂z = N·(∂Eₓ/∂σₓ·dσₓ/dz·E_y + Eₓ·∂E_y/∂σ_y·dσ_y/dz), the chain
    /// rule folded into each axis's width derivative (`Width::by_param`).
    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 5])>(&mut self, t: &[f64; 5], w: usize, h: usize, visit: F) {
        let (wx, wy) = self.widths(t[4]);
        self.axes.fill((t[0], wx), (t[1], wy), w, h, self.exact);
        self.axes.visit((t[2], t[3]), w, h, visit);
    }

    /// Separable normal equations, as [`crate::Gauss2d`]'s with a width per axis
    /// and the z-derivative through the defocus curves.
    #[inline]
    fn normal_equations<E: Estimator>(&mut self, t: &[f64; 5], roi: &Roi) -> Option<NormalEq<5>> {
        let (wx, wy) = self.widths(t[4]);
        self.axes
            .normal_equations::<E>((t[0], wx), (t[1], wy), (t[2], t[3]), roi, self.exact)
    }
}

/// The batched fit's lanes: [`crate::Gauss2d`]'s separable lane arithmetic with
/// each lane's widths from its z (`Astig3d::widths`), bit for bit as the
/// single fit (the fast erf: a batch fits [`Astig3d::new`]'s model).
impl LaneModel<5> for Astig3d {
    type LaneScratch = SeparableLanes;

    fn lane_scratch(w: usize, h: usize) -> SeparableLanes {
        SeparableLanes::new(w, h)
    }

    #[inline(always)]
    fn lane_begin(&self, s: &mut SeparableLanes, th: &[Lanes; 5], _w: usize, _h: usize) {
        debug_assert!(!self.exact, "the batched lanes use the fast erf");
        let [mut sx, mut dsx, mut sy, mut dsy] = [[0.0; LANES]; 4];
        for l in 0..LANES {
            (sx[l], dsx[l]) = self.x_curve.sigma(th[4][l]);
            (sy[l], dsy[l]) = self.y_curve.sigma(th[4][l]);
        }
        let (wx, wy) = (LaneWidths::by_param(&sx, &dsx), LaneWidths::by_param(&sy, &dsy));
        s.fill(&th[0], &wx, &th[1], &wy);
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
            crate::model::testing::assert_jacobian(&mut m, &t, w, h);
        }
        // Where σₓ = σ_y (z = 0 with mirror-image curves, A = 0) the model
        // is the round Gaussian of that width.
        let sym = |c_nm| DefocusCurve { a: 0.0, c_nm, ..cx };
        let mut m = Astig3d::exact(sym(-200.0), sym(200.0), (-500.0, 500.0));
        let mut g = crate::Gauss2d::exact(1.0);
        let (s, _) = sym(-200.0).sigma(0.0);
        let (mut a, mut b) = (vec![0.0; w * h], vec![0.0; w * h]);
        m.render(&[5.3, 4.2, 1000.0, 5.0, 0.0], w, h, &mut a);
        g.render(&[5.3, 4.2, 1000.0, 5.0, s], w, h, &mut b);
        for i in 0..w * h {
            assert!((a[i] - b[i]).abs() < 1e-9 * (1.0 + b[i]), "pixel {i}");
        }
    }

    #[test]
    fn separable_normal_equations_match_the_generic_sums() {
        use crate::model::normal_equations_generic;
        let (cx, cy) = curves();
        let mut m = Astig3d::new(cx, cy, (-600.0, 600.0));
        for (w, h) in [(11, 11), (15, 13), (7, 9)] {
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
            for t in [
                [w as f64 / 2.0 - 0.3, h as f64 / 2.0 + 0.6, 900.0, 12.0, -350.0],
                [0.3, h as f64 - 0.3, 50.0, 0.5, 20.0],
                [w as f64 - 0.1, 0.1, 5000.0, 100.0, 480.0],
            ] {
                for (fast, slow) in [
                    (
                        m.normal_equations::<crate::Wls>(&t, &roi),
                        normal_equations_generic::<_, crate::Wls, 5>(&mut m, &roi, &t),
                    ),
                    (
                        m.normal_equations::<crate::Mle>(&t, &roi),
                        normal_equations_generic::<_, crate::Mle, 5>(&mut m, &roi, &t),
                    ),
                ] {
                    let (fast, slow) = (fast.unwrap(), slow.unwrap());
                    assert!(
                        (fast.0 - slow.0).abs() < 1e-9 * slow.0.abs().max(1.0),
                        "{w}×{h} {t:?}: cost"
                    );
                    for p in 0..5 {
                        let tol = 1e-9 * (slow.2[p].abs() + (slow.1[p][p] * slow.0.max(1.0)).sqrt());
                        assert!((fast.2[p] - slow.2[p]).abs() < tol, "{w}×{h} {t:?}: g{p}");
                        for q in 0..5 {
                            let scale = (slow.1[p][p] * slow.1[q][q]).sqrt();
                            let (u, v) = (fast.1[p][q], slow.1[p][q]);
                            assert!((u - v).abs() < 1e-9 * scale, "{w}×{h} {t:?}: A{p}{q}: {u} vs {v}");
                        }
                    }
                }
            }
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
