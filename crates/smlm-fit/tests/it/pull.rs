//! Are the reported uncertainties honest? Over 100–10 000 photons and
//! background 0–200 e⁻/px, the observed scatter of x over many seeded fits,
//! divided by the reported uncertainty (the "pull"), must be 1: within
//! 0.9–1.15 for the default estimator (the MLE), and WLS must never report
//! less than its Cramér–Rao bound on average. The ratio's relative standard
//! error over n fits is ≈ 1/√(2n) (1.8 % at n = 1500), far inside the band.

use smlm_fit::{crlb, fit, Estimator, EstimatorKind, Gauss2d, LmConfig, Mle, PsfModel, Roi, Wls};

use crate::common;
use common::Rng;

/// Observed RMSE of x, rms reported uncertainty, rms CRLB at the truth (px),
/// and the fraction of fits that converged.
struct Pull {
    rmse: f64,
    reported: f64,
    crlb: f64,
    ok: f64,
}

fn pull<E: Estimator>(photons: f64, bg: f64, n: usize, seed: u64) -> Pull {
    // 70 nm pixels, FWHM 230 nm (σ = 1.395 px), read noise 1.5 e⁻, 11×11.
    let (w, h, s, rn_e) = (11usize, 11usize, 1.395, 1.5);
    let mut rng = Rng(seed);
    let mut truth = Gauss2d::exact(s);
    let mut m = Gauss2d::new(s);
    let mut mu = vec![0.0; w * h];
    let rn = vec![(rn_e * rn_e) as f32; w * h];
    let (mut d, mut wt) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let (mut se, mut var, mut cr, mut ok) = (0.0, 0.0, 0.0, 0usize);
    for _ in 0..n {
        // Sub-pixel position anywhere in the central pixel; the fit starts
        // at the pixel's centre, as from the detector's maximum.
        let (x, y) = (5.0 + rng.next_f64(), 5.0 + rng.next_f64());
        let t = [x, y, photons, bg, s];
        truth.render(&t, w, h, &mut mu);
        common::expose(&mut rng, &mu, rn_e, &rn, &mut d, &mut wt);
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let start = m.start(&roi, 5.5, 5.5);
        let o = fit::<_, E, 5>(&mut m, &roi, start, &LmConfig::default());
        if o.converged() {
            ok += 1;
            se += (o.theta[0] - x).powi(2);
            var += o.var[0];
            cr += crlb(&mut m, &roi, &t)[0];
        }
    }
    let k = ok.max(1) as f64;
    Pull {
        rmse: (se / k).sqrt(),
        reported: (var / k).sqrt(),
        crlb: (cr / k).sqrt(),
        ok: ok as f64 / n as f64,
    }
}

const PHOTONS: [f64; 5] = [100.0, 300.0, 1000.0, 3000.0, 10_000.0];
const BACKGROUNDS: [f64; 4] = [0.0, 2.0, 20.0, 200.0];

/// Whether an emitter is findable at all: the detector's threshold (SNR 5)
/// on the expected peak over its noise. 100 photons on 200 e⁻/px (SNR ≈ 1)
/// is noise, and no localization of it is ever made.
fn detectable(photons: f64, bg: f64) -> bool {
    // Photons in the PSF's central 3×3 against the noise of 9 pixels.
    let s: f64 = 1.395;
    let frac = libm::erf(1.5 / (std::f64::consts::SQRT_2 * s)).powi(2);
    photons * frac / (9.0 * (bg + 2.25) + photons * frac).sqrt() >= 5.0
}

#[test]
fn the_default_estimator_reports_honest_uncertainties() {
    assert_eq!(EstimatorKind::default(), EstimatorKind::Mle);
    let n = 1500;
    let mut bad = Vec::new();
    for (i, &p) in PHOTONS.iter().enumerate() {
        for (j, &b) in BACKGROUNDS.iter().enumerate() {
            let r = pull::<Mle>(p, b, n, 100 + 10 * i as u64 + j as u64);
            let ratio = r.rmse / r.reported;
            eprintln!(
                "mle {p:>6} photons, bg {b:>4}: observed/reported {ratio:.3}, rmse/crlb {:.3}, ok {:.3}{}",
                r.rmse / r.crlb,
                r.ok,
                if detectable(p, b) {
                    ""
                } else {
                    " (not detectable: not asserted)"
                }
            );
            if detectable(p, b) && !(0.9..=1.15).contains(&ratio) {
                bad.push(format!("{p} photons / bg {b}: {ratio:.3}"));
            }
        }
    }
    assert!(bad.is_empty(), "MLE observed/reported outside 0.9–1.15: {bad:?}");
}

#[test]
fn wls_never_reports_less_than_its_crlb() {
    let n = 1500;
    let mut bad = Vec::new();
    for (i, &p) in PHOTONS.iter().enumerate() {
        for (j, &b) in BACKGROUNDS.iter().enumerate() {
            if !detectable(p, b) {
                continue;
            }
            let r = pull::<Wls>(p, b, n, 300 + 10 * i as u64 + j as u64);
            eprintln!(
                "wls {p:>6} photons, bg {b:>4}: reported/crlb {:.3}, observed/reported {:.3}, ok {:.3}",
                r.reported / r.crlb,
                r.rmse / r.reported,
                r.ok
            );
            // The reported error is a mean over fits, the CRLB too: no
            // sampling slack is needed beyond rounding.
            if r.reported < r.crlb * (1.0 - 1e-9) {
                bad.push(format!(
                    "{p} photons / bg {b}: reported/crlb {:.3}",
                    r.reported / r.crlb
                ));
            }
        }
    }
    assert!(bad.is_empty(), "WLS reports below its CRLB: {bad:?}");
}
