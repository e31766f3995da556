//! The tilted-plane background model against the constant one on simulated
//! 11×11 ROIs (fixed seeds): 1000 photons, 70 nm pixels, FWHM 230 nm
//! (σ = 1.395 px), read noise 1.5 e⁻, the emitter within half a pixel of the
//! ROI centre. Tolerances from theory: the bias's standard error is
//! RMSE/√n and the RMSE's relative standard error 1/√(2n); the constant
//! model's bias on a gradient is predicted by linearizing its fit.

use smlm_fit::linalg::{cholesky, cholesky_solve};
use smlm_fit::{crlb, fit, Estimator, FitOutput, Gauss2d, Gauss2dPlane, LmConfig, Mle, PsfModel, Roi, Wls};

use crate::common;
use common::Rng;

const W: usize = 11;
const H: usize = 11;
const PX_NM: f64 = 70.0;
const PHOTONS: f64 = 1000.0;
const RN_E: f64 = 1.5;

fn sigma_px() -> f64 {
    230.0 / (2.0 * (2.0 * std::f64::consts::LN_2).sqrt()) / PX_NM
}

/// Offset of pixel index `i` from the centre of `n` pixels.
fn centred(i: usize, n: usize) -> f64 {
    i as f64 + 0.5 - 0.5 * n as f64
}

/// A background over the ROI (expected e⁻ per pixel, row-major).
#[derive(Clone, Copy, Debug)]
enum Background {
    /// b + bx·u + by·v (the pixel mean of a plane is its centre value).
    Plane { b: f64, bx: f64, by: f64 },
    /// A flat `b` plus a Gaussian blob of width `sigma` (px) and peak
    /// density `peak` (e⁻/px) centred at (x, y) px.
    Blob {
        b: f64,
        peak: f64,
        sigma: f64,
        x: f64,
        y: f64,
    },
}

impl Background {
    fn render(self, out: &mut [f64]) {
        match self {
            Background::Plane { b, bx, by } => {
                for r in 0..H {
                    for c in 0..W {
                        out[r * W + c] = b + bx * centred(c, W) + by * centred(r, H);
                    }
                }
            }
            Background::Blob { b, peak, sigma, x, y } => {
                let n = peak * 2.0 * std::f64::consts::PI * sigma * sigma;
                Gauss2d::exact(sigma).render(&[x, y, n, b, sigma], W, H, out);
            }
        }
    }
}

/// One simulated ROI: data, WLS weights (eq. 9), read-noise variance, truth.
struct Spot {
    d: Vec<f32>,
    wt: Vec<f32>,
    rn: Vec<f32>,
    x: f64,
    y: f64,
}

impl Spot {
    fn roi(&self) -> Roi<'_> {
        Roi {
            width: W,
            height: H,
            data: &self.d,
            weight: &self.wt,
            rn_var_e2: &self.rn,
        }
    }
}

/// Poisson(PSF + background, the background clipped at 0 as a photon flux
/// must be) + Gaussian read noise, the PSF from libm's erf.
struct Sim {
    rng: Rng,
    psf: Gauss2d,
    bg: Vec<f64>,
    mu: Vec<f64>,
}

impl Sim {
    fn new(seed: u64, bg: Background) -> Self {
        let mut b = vec![0.0; W * H];
        bg.render(&mut b);
        Sim {
            rng: Rng(seed),
            psf: Gauss2d::exact(sigma_px()),
            bg: b,
            mu: vec![0.0; W * H],
        }
    }

    fn spot(&mut self) -> Spot {
        let x = 5.0 + self.rng.next_f64();
        let y = 5.0 + self.rng.next_f64();
        let s = sigma_px();
        self.psf.render(&[x, y, PHOTONS, 0.0, s], W, H, &mut self.mu);
        let rn = vec![(RN_E * RN_E) as f32; W * H];
        let mut d = vec![0.0f32; W * H];
        let mut wt = vec![0.0f32; W * H];
        for i in 0..W * H {
            let mu = self.mu[i] + self.bg[i].max(0.0);
            d[i] = (self.rng.poisson(mu) + RN_E * self.rng.normal()) as f32;
            wt[i] = 1.0 / (rn[i] + d[i].max(0.0) + 1.0);
        }
        Spot { d, wt, rn, x, y }
    }
}

/// Errors in x (nm) of converged fits and the mean CRLB variance of x (nm²).
#[derive(Default, Debug)]
struct Stats {
    se: f64,
    sum: f64,
    crlb_var: f64,
    ok: usize,
    n: usize,
}

impl Stats {
    fn add(&mut self, converged: bool, err_px: f64, crlb_var_px2: f64) {
        self.n += 1;
        if converged {
            let e = err_px * PX_NM;
            self.ok += 1;
            self.se += e * e;
            self.sum += e;
            self.crlb_var += crlb_var_px2 * PX_NM * PX_NM;
        }
    }
    fn rmse(&self) -> f64 {
        (self.se / self.ok as f64).sqrt()
    }
    fn bias(&self) -> f64 {
        self.sum / self.ok as f64
    }
    /// Standard error of the bias.
    fn bias_se(&self) -> f64 {
        self.rmse() / (self.ok as f64).sqrt()
    }
    fn crlb(&self) -> f64 {
        (self.crlb_var / self.ok as f64).sqrt()
    }
    /// Relative standard error of the RMSE.
    fn rel_se(&self) -> f64 {
        1.0 / (2.0 * self.ok as f64).sqrt()
    }
    fn line(&self, what: &str) -> String {
        format!(
            "{what}: bias {:+.2} ± {:.2} nm, rmse {:.2} nm, crlb {:.2} nm, rmse/crlb {:.3}, converged {}/{}",
            self.bias(),
            self.bias_se(),
            self.rmse(),
            self.crlb(),
            self.rmse() / self.crlb(),
            self.ok,
            self.n
        )
    }
}

/// Plane and constant-background fits of the same ROIs under estimator E:
/// (plane, constant) statistics of x, each against its own model's CRLB
/// at the truth (the constant model's truth takes the mean background).
fn run<E: Estimator>(bg: Background, n: usize, seed: u64) -> (Stats, Stats) {
    let s = sigma_px();
    let mut sim = Sim::new(seed, bg);
    let (mut plane, mut gauss) = (Gauss2dPlane::new(s), Gauss2d::new(s));
    let cfg = LmConfig::default();
    let (b, bx, by) = match bg {
        Background::Plane { b, bx, by } => (b, bx, by),
        Background::Blob { .. } => (sim.bg.iter().sum::<f64>() / (W * H) as f64, 0.0, 0.0),
    };
    let (mut sp, mut sg) = (Stats::default(), Stats::default());
    for _ in 0..n {
        let spot = sim.spot();
        let roi = spot.roi();
        let truth = [spot.x, spot.y, PHOTONS, b, s, bx, by];
        let o = fit_centre::<_, E, 7>(&mut plane, &roi, &cfg);
        sp.add(o.converged(), o.theta[0] - spot.x, crlb(&mut plane, &roi, &truth)[0]);
        let truth5 = [spot.x, spot.y, PHOTONS, b, s];
        let o = fit_centre::<_, E, 5>(&mut gauss, &roi, &cfg);
        sg.add(o.converged(), o.theta[0] - spot.x, crlb(&mut gauss, &roi, &truth5)[0]);
    }
    (sp, sg)
}

/// The constant-background model's bias in x (nm) on a plane background,
/// to first order: the fit of a model missing the ramp Δᵢ = bx·uᵢ + by·vᵢ
/// moves by δθ = (JᵀWJ)⁻¹ JᵀW Δ, with J the Jacobian at the truth (mean
/// background) and W the estimator's weights at the expected data
/// (WLS: 1/(E d + σ²_RN + 1), eq. 9; MLE: 1/(μ + σ²_RN) of the fitted model,
/// to first order the same without the +1). Averaged over the emitter's
/// sub-pixel positions.
fn predicted_constant_model_bias_nm(b: f64, bx: f64, by: f64, wls: bool) -> f64 {
    let s = sigma_px();
    let mut m = Gauss2d::exact(s);
    let (k, mut acc) = (8, 0.0);
    for i in 0..k {
        for j in 0..k {
            let (x, y) = (5.0 + (i as f64 + 0.5) / k as f64, 5.0 + (j as f64 + 0.5) / k as f64);
            let mut a = [[0.0; 5]; 5];
            let mut g = [0.0; 5];
            m.eval(&[x, y, PHOTONS, b, s], W, H, |p, mu, jac| {
                let (u, v) = (centred(p % W, W), centred(p / W, H));
                let ramp = bx * u + by * v;
                let e_d = (mu + ramp).max(0.0);
                let wt = if wls {
                    1.0 / (e_d + RN_E * RN_E + 1.0)
                } else {
                    1.0 / (mu + RN_E * RN_E)
                };
                for q in 0..5 {
                    g[q] += wt * jac[q] * ramp;
                    for r in 0..5 {
                        a[q][r] += wt * jac[q] * jac[r];
                    }
                }
            });
            acc += cholesky_solve(&cholesky(&a).unwrap(), &g)[0];
        }
    }
    acc / (k * k) as f64 * PX_NM
}

/// A fit from the model's start at the ROI centre.
fn fit_centre<M: PsfModel<P>, E: Estimator, const P: usize>(m: &mut M, roi: &Roi, cfg: &LmConfig) -> FitOutput<P> {
    let start = m.start(roi, 5.5, 5.5);
    fit::<M, E, P>(m, roi, start, cfg)
}

/// Plane fits of a gradient (b, bx, by) are unbiased in x within 2 nm and
/// 3 standard errors, and within 10 % of their CRLB; constant-background
/// fits of the same ROIs are biased toward the bright side by ≥ 10 nm.
fn check_gradient<E: Estimator>((b, bx, by): (f64, f64, f64), seed: u64) {
    let n = 5000;
    let (p, g) = run::<E>(Background::Plane { b, bx, by }, n, seed);
    let what = format!("gradient b {b} bx {bx} by {by} {}", E::NAME);
    // For the report: the constant model's bias to first order in the ramp.
    let predicted = predicted_constant_model_bias_nm(b, bx, by, E::NAME == "wls");
    eprintln!("{}", p.line(&format!("{what} plane   ")));
    eprintln!(
        "{} (linearized {predicted:+.2} nm)",
        g.line(&format!("{what} constant"))
    );
    assert!(
        p.ok >= n * 999 / 1000 && g.ok >= n * 99 / 100,
        "converged {} {}",
        p.ok,
        g.ok
    );
    // The test resolves 2 nm, and the plane model is unbiased within it and
    // within 3 standard errors.
    assert!(3.0 * p.bias_se() < 2.0, "bias se {}", p.bias_se());
    assert!(p.bias().abs() < 2.0, "plane bias {} nm", p.bias());
    assert!(
        p.bias().abs() < 3.0 * p.bias_se(),
        "plane bias {} ± {}",
        p.bias(),
        p.bias_se()
    );
    // Efficient: within 10 % of its CRLB, and not below it beyond noise.
    let ratio = p.rmse() / p.crlb();
    assert!(ratio <= 1.10, "rmse/crlb {ratio}");
    assert!(ratio > 1.0 - 3.0 * p.rel_se(), "rmse/crlb {ratio}");
    // The same ROIs do bias the constant model (so this test can fail).
    assert!(
        g.bias() - 3.0 * g.bias_se() > 10.0,
        "constant bias {} ± {}",
        g.bias(),
        g.bias_se()
    );
}

/// The 3 e⁻/px per px along x. About a mean of 10 e⁻/px on 11
/// columns the plane would be −5 e⁻/px at the dark edge, which no background
/// can be; the mean is 20 e⁻/px so that it stays ≥ 5 e⁻/px (and the fits'
/// constraint, b ≥ 5·|bx| + 5·|by|, is several standard errors away). The
/// constant model fails outright here (it takes the ramp for a wide spot).
const STEEP: (f64, f64, f64) = (20.0, 3.0, 0.0);

/// 1 e⁻/px per px about the mean of 10 e⁻/px (≥ 5 e⁻/px everywhere):
/// the constant model's linearized bias is the 11.5 nm.
const GENTLE: (f64, f64, f64) = (10.0, 1.0, 0.0);

#[test]
fn wls_plane_is_unbiased_on_a_steep_gradient() {
    check_gradient::<Wls>(STEEP, 101);
}

#[test]
fn mle_plane_is_unbiased_on_a_steep_gradient() {
    check_gradient::<Mle>(STEEP, 202);
}

#[test]
fn wls_plane_is_unbiased_on_a_gentle_gradient() {
    check_gradient::<Wls>(GENTLE, 111);
}

#[test]
fn mle_plane_is_unbiased_on_a_gentle_gradient() {
    check_gradient::<Mle>(GENTLE, 222);
}

fn check_flat<E: Estimator>(seed: u64) {
    let n = 5000;
    let (p, g) = run::<E>(
        Background::Plane {
            b: 10.0,
            bx: 0.0,
            by: 0.0,
        },
        n,
        seed,
    );
    let name = E::NAME;
    eprintln!("{}", p.line(&format!("flat {name} plane   ")));
    eprintln!("{}", g.line(&format!("flat {name} constant")));
    eprintln!(
        "flat {name}: plane crlb / constant crlb {:.4}, plane rmse / constant crlb {:.4}",
        p.crlb() / g.crlb(),
        p.rmse() / g.crlb()
    );
    assert!(p.ok >= n * 999 / 1000, "converged {}", p.ok);
    // As the constant model at its own CRLB (tests/it/fit_stats.rs): within 5 %
    // plus 3 standard errors of the RMSE, unbiased within 3 standard errors.
    let ratio = p.rmse() / p.crlb();
    assert!(ratio < 1.05 + 3.0 * p.rel_se(), "rmse/crlb {ratio}");
    assert!(ratio > 1.0 - 3.0 * p.rel_se(), "rmse/crlb {ratio}");
    assert!(
        p.bias().abs() < 3.0 * p.bias_se(),
        "bias {} ± {}",
        p.bias(),
        p.bias_se()
    );
    // Two more parameters cannot lower the bound.
    assert!(p.crlb() >= g.crlb() * (1.0 - 1e-9));
}

#[test]
fn wls_plane_on_a_flat_background_reaches_its_crlb() {
    check_flat::<Wls>(303);
}

#[test]
fn mle_plane_on_a_flat_background_reaches_its_crlb() {
    check_flat::<Mle>(404);
}

/// The plane touching zero at the dark edge (b = 15, bx = 3): the constraint
/// is active in about half the fits, and LM must still converge there.
/// Biases are reported, not asserted (the constrained fits are biased in b
/// and bx by construction).
#[test]
fn fits_converge_with_the_plane_at_its_bound() {
    let n = 2000;
    for (what, bg) in [
        (
            "zero at the dark edge",
            Background::Plane {
                b: 15.0,
                bx: 3.0,
                by: 0.0,
            },
        ),
        (
            "zero background",
            Background::Plane {
                b: 0.0,
                bx: 0.0,
                by: 0.0,
            },
        ),
    ] {
        let (p, _) = run::<Wls>(bg, n, 505);
        eprintln!("{}", p.line(&format!("{what} wls plane")));
        assert!(p.ok >= n * 99 / 100, "{what}: wls converged {}", p.ok);
        let (p, _) = run::<Mle>(bg, n, 606);
        eprintln!("{}", p.line(&format!("{what} mle plane")));
        assert!(p.ok >= n * 99 / 100, "{what}: mle converged {}", p.ok);
    }
}

/// For information: structure that is not a plane (a blob σ 3 px, 30 e⁻/px
/// peak, 4 px from the emitter, on 10 e⁻/px), and the literal issue case
/// (3 e⁻/px per px about a mean of 10 e⁻/px, clipped at 0 on the dark side).
#[test]
fn report_blob_and_clipped_gradient_biases() {
    let n = 2000;
    for (what, bg) in [
        (
            "blob",
            Background::Blob {
                b: 10.0,
                peak: 30.0,
                sigma: 3.0,
                x: 5.5 + 4.0,
                y: 5.5,
            },
        ),
        (
            "clipped gradient",
            Background::Plane {
                b: 10.0,
                bx: 3.0,
                by: 0.0,
            },
        ),
    ] {
        let (p, g) = run::<Wls>(bg, n, 707);
        eprintln!("{}", p.line(&format!("{what} wls plane   ")));
        eprintln!("{}", g.line(&format!("{what} wls constant")));
        let (p, g) = run::<Mle>(bg, n, 808);
        eprintln!("{}", p.line(&format!("{what} mle plane   ")));
        eprintln!("{}", g.line(&format!("{what} mle constant")));
    }
}

/// A model that is the plane model with the trait's generic normal
/// equations (through `eval`), for timing and as a cross-check of the fits.
struct Generic(Gauss2dPlane);

impl PsfModel<7> for Generic {
    const NAMES: [&'static str; 7] = Gauss2dPlane::NAMES;
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;
    fn start(&self, roi: &Roi, x: f64, y: f64) -> [f64; 7] {
        self.0.start(roi, x, y)
    }
    fn constrain(&self, t: &mut [f64; 7], roi: &Roi) {
        self.0.constrain(t, roi)
    }
    fn at_bound(&self, t: &[f64; 7], w: usize, h: usize) -> bool {
        self.0.at_bound(t, w, h)
    }
    fn eval<F: FnMut(usize, f64, &[f64; 7])>(&mut self, t: &[f64; 7], w: usize, h: usize, visit: F) {
        self.0.eval(t, w, h, visit)
    }
}

/// Time per fit (µs) of 11×11 ROIs on a flat 10 e⁻/px (printed, not asserted; run with
/// `--nocapture --test-threads=1` for clean numbers), and the generic and
/// row-factored normal equations give the same fits.
#[test]
fn timing_and_generic_cross_check() {
    let s = sigma_px();
    let mut sim = Sim::new(
        909,
        Background::Plane {
            b: 10.0,
            bx: 0.0,
            by: 0.0,
        },
    );
    let spots: Vec<Spot> = (0..256).map(|_| sim.spot()).collect();
    let cfg = LmConfig::default();
    let (mut plane, mut generic, mut gauss) = (Gauss2dPlane::new(s), Generic(Gauss2dPlane::new(s)), Gauss2d::new(s));
    for sp in &spots {
        let roi = sp.roi();
        let st = plane.start(&roi, 5.5, 5.5);
        let a = fit::<_, Wls, 7>(&mut plane, &roi, st, &cfg);
        let b = fit::<_, Wls, 7>(&mut generic, &roi, st, &cfg);
        assert_eq!(a.status, b.status);
        if a.converged() {
            assert!((a.theta[0] - b.theta[0]).abs() < 1e-4 && (a.theta[1] - b.theta[1]).abs() < 1e-4);
        }
    }
    let reps = 20;
    let time = |name: &str, f: &mut dyn FnMut(&Roi) -> (f64, u32)| {
        let t0 = std::time::Instant::now();
        let (mut sink, mut iters) = (0.0, 0);
        for _ in 0..reps {
            for sp in &spots {
                let (x, it) = f(&sp.roi());
                sink += x;
                iters += it;
            }
        }
        let k = (reps * spots.len()) as f64;
        let us = t0.elapsed().as_secs_f64() * 1e6 / k;
        let it = iters as f64 / k;
        eprintln!("timing {name}: {us:.2} µs per fit, {it:.2} iterations (checksum {sink:.3})");
    };
    time("gauss2d wls        ", &mut |roi| {
        let o = fit_centre::<_, Wls, 5>(&mut gauss, roi, &cfg);
        (o.theta[0], o.iterations)
    });
    time("plane wls          ", &mut |roi| {
        let o = fit_centre::<_, Wls, 7>(&mut plane, roi, &cfg);
        (o.theta[0], o.iterations)
    });
    time("plane wls (generic)", &mut |roi| {
        let o = fit_centre::<_, Wls, 7>(&mut generic, roi, &cfg);
        (o.theta[0], o.iterations)
    });
    time("gauss2d mle        ", &mut |roi| {
        let o = fit_centre::<_, Mle, 5>(&mut gauss, roi, &cfg);
        (o.theta[0], o.iterations)
    });
    time("plane mle          ", &mut |roi| {
        let o = fit_centre::<_, Mle, 7>(&mut plane, roi, &cfg);
        (o.theta[0], o.iterations)
    });
    time("plane mle (generic)", &mut |roi| {
        let o = fit_centre::<_, Mle, 7>(&mut generic, roi, &cfg);
        (o.theta[0], o.iterations)
    });
}
