//! Statistical checks of the fitters on simulated ROIs (fixed seeds).
//! Tolerances come from theory: the RMSE of an efficient estimator over n
//! fits equals the CRLB with relative standard error ≈ 1/√(2n).

use smlm_fit::{crlb, fit, Estimator, Gauss2d, LmConfig, Mle, PsfModel, Roi, Wls};

use crate::common;
use common::Rng;

fn run<E: Estimator>(photons: f64, bg: f64, rn_e: f64, n: usize, seed: u64) -> (f64, f64, f64, f64, usize) {
    let (w, h, s) = (11usize, 11usize, 1.4);
    let mut rng = Rng(seed);
    let mut m = Gauss2d::new(s);
    let mut mu = vec![0.0; w * h];
    let rn = vec![(rn_e * rn_e) as f32; w * h];
    let mut d = vec![0.0f32; w * h];
    let mut ne = vec![0.0f32; w * h];
    let (mut se, mut sum, mut crlb_sum, mut unc_sum, mut ok) = (0.0, 0.0, 0.0, 0.0, 0);
    for _ in 0..n {
        let x = 5.0 + rng.next_f64();
        let y = 5.0 + rng.next_f64();
        let t = [x, y, photons, bg, s];
        m.render(&t, w, h, &mut mu);
        common::expose(&mut rng, &mu, rn_e, &rn, &mut d, &mut ne);
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &ne,
            rn_var_e2: &rn,
        };
        let start = m.start(&roi, 5.5, 5.5);
        let out = fit::<_, E, 5>(&mut m, &roi, start, &LmConfig::default());
        if out.converged() {
            ok += 1;
            let e = out.theta[0] - x;
            se += e * e;
            sum += e;
            crlb_sum += crlb(&mut m, &roi, &t)[0];
            unc_sum += out.var[0];
        }
    }
    let k = ok as f64;
    (
        (se / k).sqrt(),
        sum / k,
        (crlb_sum / k).sqrt(),
        (unc_sum / k).sqrt(),
        ok,
    )
}

#[test]
fn wls_reaches_the_crlb_at_1000_photons() {
    let n = 4000;
    let (rmse, bias, crlb, unc, ok) = run::<Wls>(1000.0, 20.0, 1.5, n, 7);
    eprintln!("wls: rmse {rmse:.4} px, crlb {crlb:.4}, unc {unc:.4}, bias {bias:.5}, ok {ok}");
    assert!(ok >= n * 999 / 1000, "converged {ok}/{n}");
    // 3 standard errors of the RMSE (1/√(2n) relative) above a 5 % loss.
    let se = 1.0 / (2.0 * n as f64).sqrt();
    assert!(rmse / crlb < 1.05 + 3.0 * se, "rmse {rmse} crlb {crlb}");
    assert!(rmse / crlb > 1.0 - 3.0 * se, "rmse {rmse} below crlb {crlb}");
    assert!(bias.abs() < 3.0 * rmse / (n as f64).sqrt(), "bias {bias}");
    // The covariance at convergence predicts the error (within 5 %).
    assert!((unc / rmse - 1.0).abs() < 0.05 + 3.0 * se, "unc {unc} rmse {rmse}");
}

#[test]
fn mle_reaches_the_crlb_at_low_background() {
    let n = 4000;
    let (rmse, bias, crlb, _unc, ok) = run::<Mle>(300.0, 1.0, 1.0, n, 11);
    eprintln!("mle: rmse {rmse:.4} px, crlb {crlb:.4}, bias {bias:.5}, ok {ok}");
    assert!(ok >= n * 99 / 100, "converged {ok}/{n}");
    let se = 1.0 / (2.0 * n as f64).sqrt();
    assert!(rmse / crlb < 1.03 + 3.0 * se, "rmse {rmse} crlb {crlb}");
    assert!(bias.abs() < 3.0 * rmse / (n as f64).sqrt(), "bias {bias}");
}

#[test]
fn crlb_matches_the_mortensen_limit_for_no_background() {
    // With b = 0 and no read noise, the integrated-Gaussian CRLB of x on a
    // large ROI approaches σ_a²/N·(1 + …); at small pixels (σ = 4 px) it
    // tends to σ²/N (the continuous limit) — check within 3 %.
    let (w, h, s, n) = (41usize, 41usize, 4.0, 1000.0);
    let mut m = Gauss2d::new(s);
    let z = vec![0.0f32; w * h];
    let rn = vec![1e-9f32; w * h];
    let roi = Roi {
        width: w,
        height: h,
        data: &z,
        weight: &z,
        rn_var_e2: &rn,
    };
    // σ free and b free (b ≈ 0 is at the boundary of information): use b tiny.
    let c = crlb(&mut m, &roi, &[20.5, 20.5, n, 1e-6, s]);
    let expected = (s * s + 1.0 / 12.0) / n;
    assert!(
        (c[0] / expected - 1.0).abs() < 0.03,
        "crlb {} expected {}",
        c[0],
        expected
    );
}

/// A noise-free emitter at a pixel centre: x and y do not move by symmetry,
/// so a convergence test on the position alone would stop before σ and N fit.
#[test]
fn noise_free_centred_emitter_fits_exactly() {
    let (w, h) = (11usize, 11usize);
    let mut m = Gauss2d::new(1.4);
    let truth = [5.5, 5.5, 20000.0, 3.0, 1.0];
    let mut mu = vec![0.0; w * h];
    m.render(&truth, w, h, &mut mu);
    let d: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
    let wt: Vec<f32> = d.iter().map(|&v| 1.0 / (v.max(0.0) + 1.0)).collect();
    let rn = vec![0.0f32; w * h];
    let roi = Roi {
        width: w,
        height: h,
        data: &d,
        weight: &wt,
        rn_var_e2: &rn,
    };
    let start = m.start(&roi, 5.5, 5.5);
    let o = fit::<_, Wls, 5>(&mut m, &roi, start, &LmConfig::default());
    assert!(o.converged());
    for (p, (&got, &want)) in o.theta.iter().zip(&truth).enumerate() {
        assert!(
            (got - want).abs() < 1e-3 * (1.0 + want.abs()),
            "param {p}: {got} vs {want}"
        );
    }
}
