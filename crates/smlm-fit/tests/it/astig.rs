//! The astigmatic 3-D model on data made by itself (fixed seeds): fits
//! reach the 3-D Cramér–Rao bound in x, y and z over ±400 nm with no z bias,
//! for both estimators. The RMSE ratio's relative standard error over n fits
//! is ≈ 1/√(2n); a mean's is sd/√n.

// `!(a <= b)` comparisons deliberately catch NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use smlm_fit::{crlb, fit, Astig3d, Estimator, LmConfig, Mle, PsfModel, Roi, Wls};

use crate::common;
use common::{curves, Rng};

/// Per coordinate (x px, y px, z nm): RMSE over rms CRLB at the truth, mean
/// error, its standard error; and the fraction of fits that converged.
fn run<E: Estimator>(photons: f64, bg: f64, z: f64, n: usize, seed: u64) -> ([f64; 3], [f64; 3], [f64; 3], f64) {
    let (w, h, rn_e) = (15usize, 15usize, 1.5);
    let (cx, cy) = curves();
    let range = (-600.0, 600.0);
    let mut truth = Astig3d::exact(cx, cy, range);
    let mut m = Astig3d::new(cx, cy, range);
    let mut rng = Rng(seed);
    let rn = vec![(rn_e * rn_e) as f32; w * h];
    let (mut mu, mut d, mut wt) = (vec![0.0; w * h], vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let (mut se, mut sum, mut sq, mut cr, mut ok) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3], 0usize);
    for _ in 0..n {
        let t = [7.0 + rng.next_f64(), 7.0 + rng.next_f64(), photons, bg, z];
        truth.render(&t, w, h, &mut mu);
        common::expose(&mut rng, &mu, rn_e, &rn, &mut d, &mut wt);
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let start = m.start(&roi, 7.5, 7.5);
        let o = fit::<_, E, 5>(&mut m, &roi, start, &LmConfig::default());
        if !o.converged() || m.at_bound(&o.theta, w, h) {
            continue;
        }
        ok += 1;
        let c = crlb(&mut m, &roi, &t);
        for (k, p) in [0usize, 1, 4].into_iter().enumerate() {
            let e = o.theta[p] - t[p];
            se[k] += e * e;
            sum[k] += e;
            sq[k] += e * e;
            cr[k] += c[p];
        }
    }
    let f = ok as f64;
    let mut ratio = [0.0; 3];
    let mut bias = [0.0; 3];
    let mut sem = [0.0; 3];
    for k in 0..3 {
        ratio[k] = (se[k] / cr[k]).sqrt();
        bias[k] = sum[k] / f;
        sem[k] = ((sq[k] / f - bias[k] * bias[k]).max(0.0) / f).sqrt();
    }
    (ratio, bias, sem, f / n as f64)
}

fn check<E: Estimator>() {
    let n = 3000;
    let tol = 1.10 * (1.0 + 3.0 / (2.0 * n as f64).sqrt());
    let mut bad = Vec::new();
    for (i, photons) in [1000.0, 5000.0].into_iter().enumerate() {
        for (j, z) in [-400.0, -200.0, 0.0, 200.0, 400.0].into_iter().enumerate() {
            let (r, b, s, ok) = run::<E>(photons, 10.0, z, n, 1000 + 10 * i as u64 + j as u64);
            eprintln!(
                "{} {photons} photons, z {z:+} nm: RMSE/CRLB x {:.3} y {:.3} z {:.3}; z bias {:+.2} ± {:.2} nm; converged {ok:.3}",
                E::NAME,
                r[0],
                r[1],
                r[2],
                b[2],
                s[2]
            );
            if r.iter().any(|&v| !(v <= tol)) {
                bad.push(format!("{photons}/{z}: RMSE/CRLB {r:?}"));
            }
            // |z bias| < 2 nm, with the sampling error of the mean beyond it.
            if !(b[2].abs() < 2.0 + 3.0 * s[2]) {
                bad.push(format!("{photons}/{z}: z bias {:.2} ± {:.2}", b[2], s[2]));
            }
            if ok < 0.99 {
                bad.push(format!("{photons}/{z}: converged {ok}"));
            }
        }
    }
    assert!(bad.is_empty(), "{}: {bad:?}", E::NAME);
}

#[test]
fn mle_reaches_the_3d_crlb_over_the_z_range() {
    check::<Mle>();
}

#[test]
fn wls_reaches_the_3d_crlb_over_the_z_range() {
    check::<Wls>();
}
