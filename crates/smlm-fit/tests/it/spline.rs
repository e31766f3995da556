//! The cubic-spline 3-D model: a spline of an astigmatic PSF sampled in
//! 20 nm steps reproduces the astigmatic model between its knots, and on
//! data made by the spline itself (fixed seeds, sCMOS per-pixel read noise)
//! fits reach the 3-D Cramér–Rao bound in x, y and z over ±400 nm with no z
//! bias, for both estimators (2000 fits per condition: the RMSE ratio's
//! relative standard error is ≈ 1/√(2n) = 1.6 %, a mean's sd/√n). An
//! ignored test times a spline fit against a 2-D Gaussian fit.

// `!(a <= b)` comparisons deliberately catch NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::sync::Arc;
use std::time::Instant;

use smlm_fit::{
    crlb, fit, Astig3d, Estimator, Gauss2d, LmConfig, Mle, PsfModel, PsfVolume, Roi, Spline3d, SplinePsf, Wls,
};

use crate::common;
use common::{curves, Rng};

const Z_RANGE: (f64, f64) = (-600.0, 600.0);

/// The astigmatic PSF as a calibration would sample it: 25×25 px, planes
/// every `step_nm` over ±600 nm, each the pixel-integrated spot of an
/// emitter on the centre pixel's centre, normalized to sum 1.
fn astig_volume(step_nm: f64) -> PsfVolume {
    let (cx, cy) = curves();
    let mut m = Astig3d::exact(cx, cy, Z_RANGE);
    let n = 25;
    let nz = ((Z_RANGE.1 - Z_RANGE.0) / step_nm).round() as usize + 1;
    let mut data = Vec::with_capacity(n * n * nz);
    let mut plane = vec![0.0; n * n];
    for k in 0..nz {
        let z = Z_RANGE.0 + k as f64 * step_nm;
        m.render(&[n as f64 / 2.0, n as f64 / 2.0, 1.0, 0.0, z], n, n, &mut plane);
        let sum: f64 = plane.iter().sum();
        data.extend(plane.iter().map(|&v| (v / sum) as f32));
    }
    PsfVolume {
        nx: n,
        ny: n,
        nz,
        z0_nm: Z_RANGE.0,
        z_step_nm: step_nm,
        data,
    }
}

fn astig_spline() -> Arc<SplinePsf> {
    Arc::new(SplinePsf::from_volume(&astig_volume(20.0)).unwrap())
}

/// Worst pixel error (fraction of the peak) and rms error (fraction of the
/// rms signal) of the spline against the astigmatic model over `n` random
/// emitters; `centred`: on pixel centres (the spline's lateral knots), so
/// only its z interpolation differs.
fn spline_error(psf: &Arc<SplinePsf>, n: usize, centred: bool, z_range: (f64, f64), seed: u64) -> (f64, f64) {
    let (cx, cy) = curves();
    let mut astig = Astig3d::exact(cx, cy, Z_RANGE);
    let mut spline = Spline3d::new(psf.clone());
    let (w, h) = (15, 15);
    let mut rng = Rng(seed);
    let (mut a, mut s) = (vec![0.0; w * h], vec![0.0; w * h]);
    let (mut worst, mut sq, mut norm) = (0.0f64, 0.0, 0.0);
    for _ in 0..n {
        let mut t = [
            6.5 + 2.0 * rng.next_f64(),
            6.5 + 2.0 * rng.next_f64(),
            1.0,
            0.0,
            z_range.0 + (z_range.1 - z_range.0) * rng.next_f64(),
        ];
        if centred {
            t[0] = t[0].floor() + 0.5;
            t[1] = t[1].floor() + 0.5;
        }
        astig.render(&t, w, h, &mut a);
        spline.render(&t, w, h, &mut s);
        let peak = a.iter().fold(0.0f64, |m, &v| m.max(v));
        for i in 0..w * h {
            worst = worst.max((s[i] - a[i]).abs() / peak);
            sq += (s[i] - a[i]).powi(2);
            norm += a[i] * a[i];
        }
    }
    (worst, (sq / norm).sqrt())
}

#[test]
fn spline_of_a_dense_astigmatic_volume_reproduces_the_astigmatic_model_between_knots() {
    let psf = astig_spline();
    // Anywhere: the lateral interpolation of pixel-spaced samples of a
    // σ ≥ 1.2 px spot dominates (measured: worst 0.55 % of the peak, rms
    // 0.33 % of the signal).
    let (worst, rms) = spline_error(&psf, 2000, false, Z_RANGE, 7);
    eprintln!("anywhere: worst pixel {worst:.2e} of the peak, rms {rms:.2e} of the signal");
    assert!(worst < 1e-2 && rms < 5e-3, "anywhere: worst {worst}, rms {rms}");
    // On pixel centres, between the 20 nm planes: the z interpolation alone
    // (measured: worst 1.3·10⁻⁴, rms 8·10⁻⁶; the natural ends' error stays
    // within the outer planes).
    let (worst, rms) = spline_error(&psf, 2000, true, Z_RANGE, 8);
    eprintln!("between planes: worst pixel {worst:.2e} of the peak, rms {rms:.2e} of the signal");
    assert!(worst < 3e-4 && rms < 3e-5, "between planes: worst {worst}, rms {rms}");
    let (worst_in, rms_in) = spline_error(&psf, 2000, true, (-550.0, 550.0), 9);
    eprintln!("between planes inside ±550 nm: worst pixel {worst_in:.2e} of the peak, rms {rms_in:.2e} of the signal");
}

/// A fresh sCMOS read-noise variance map (e⁻²): 1–10 e⁻² with a few hot
/// pixels at 50 e⁻².
fn variance_map(rng: &mut Rng, out: &mut [f32]) {
    for v in out.iter_mut() {
        let u = rng.next_f64();
        *v = if u < 0.02 {
            50.0
        } else {
            (1.0 + 9.0 * rng.next_f64().powi(3)) as f32
        };
    }
}

/// Poisson photons plus Gaussian read noise of each pixel's variance into
/// `d`, and the paper's eq. 9 weights 1/(σ²_RN + max(d, 0) + 1) into `wt`.
fn expose(rng: &mut Rng, mu: &[f64], rn_var_e2: &[f32], d: &mut [f32], wt: &mut [f32]) {
    for i in 0..mu.len() {
        d[i] = (rng.poisson(mu[i]) + (rn_var_e2[i] as f64).sqrt() * rng.normal()) as f32;
        wt[i] = 1.0 / (rn_var_e2[i] + d[i].max(0.0) + 1.0);
    }
}

/// Fits of `n` noisy spots at `z` (nm) from the spline model itself, per
/// coordinate (x px, y px, z nm): RMSE over rms CRLB at the truth, mean
/// error and its standard error; and the fraction that converged off the
/// bounds.
fn run<E: Estimator>(
    psf: &Arc<SplinePsf>,
    photons: f64,
    bg: f64,
    z: f64,
    n: usize,
    seed: u64,
) -> ([f64; 3], [f64; 3], [f64; 3], f64) {
    let (w, h) = (15usize, 15usize);
    let mut m = Spline3d::new(psf.clone());
    let mut rng = Rng(seed);
    let (mut mu, mut d, mut wt, mut rn) = (
        vec![0.0; w * h],
        vec![0.0f32; w * h],
        vec![0.0f32; w * h],
        vec![0.0f32; w * h],
    );
    let (mut sum, mut sq, mut cr, mut ok) = ([0.0; 3], [0.0; 3], [0.0; 3], 0usize);
    for _ in 0..n {
        let t = [7.0 + rng.next_f64(), 7.0 + rng.next_f64(), photons, bg, z];
        variance_map(&mut rng, &mut rn);
        m.render(&t, w, h, &mut mu);
        expose(&mut rng, &mu, &rn, &mut d, &mut wt);
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let start = m.start(&roi, 7.5, 7.5);
        let o = fit::<_, E, 5>(&mut m, &roi, start, &LmConfig::default());
        if !o.converged() {
            continue;
        }
        ok += 1;
        let c = crlb(&mut m, &roi, &t);
        for (k, p) in [0usize, 1, 4].into_iter().enumerate() {
            let e = o.theta[p] - t[p];
            sum[k] += e;
            sq[k] += e * e;
            cr[k] += c[p];
        }
    }
    let f = ok as f64;
    let (mut ratio, mut bias, mut sem) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    for k in 0..3 {
        ratio[k] = (sq[k] / cr[k]).sqrt();
        bias[k] = sum[k] / f;
        sem[k] = ((sq[k] / f - bias[k] * bias[k]).max(0.0) / f).sqrt();
    }
    (ratio, bias, sem, f / n as f64)
}

fn check<E: Estimator>() {
    let psf = astig_spline();
    let n = 2000;
    let mut bad = Vec::new();
    for (i, photons) in [1000.0, 5000.0].into_iter().enumerate() {
        for (j, z) in [-400.0, -200.0, 0.0, 200.0, 400.0].into_iter().enumerate() {
            let (r, b, s, ok) = run::<E>(&psf, photons, 10.0, z, n, 2000 + 10 * i as u64 + j as u64);
            eprintln!(
                "{} {photons} photons, z {z:+} nm: RMSE/CRLB x {:.3} y {:.3} z {:.3}; z bias {:+.2} ± {:.2} nm; converged {ok:.4}",
                E::NAME,
                r[0],
                r[1],
                r[2],
                b[2],
                s[2]
            );
            if r.iter().any(|&v| !(v <= 1.10)) {
                bad.push(format!("{photons}/{z}: RMSE/CRLB {r:?}"));
            }
            // |z bias| < 2 nm where the mean resolves it, else < 3 SE.
            if !(b[2].abs() < (3.0 * s[2]).max(2.0)) {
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

/// Fit cost against the 2-D Gaussian: both one by one through
/// `fit::<_, Wls, 5>` on the same 11×11 ROIs (1000 photons, 10 e⁻/px,
/// spots of the spline at z = 0, where they are round, and over ±400 nm).
/// `cargo test --release -p smlm-fit --test it spline:: -- --ignored --nocapture`
#[test]
#[ignore]
fn timing_against_gauss2d() {
    let psf = astig_spline();
    let (w, h) = (11usize, 11usize);
    for spread in [0.0, 400.0] {
        let mut truth = Spline3d::new(psf.clone());
        let mut rng = Rng(99);
        let mut rois = Vec::new();
        let mut mu = vec![0.0; w * h];
        for _ in 0..256 {
            let z = spread * (2.0 * rng.next_f64() - 1.0);
            let t = [5.0 + rng.next_f64(), 5.0 + rng.next_f64(), 1000.0, 10.0, z];
            truth.render(&t, w, h, &mut mu);
            let rn = vec![2.25f32; w * h];
            let (mut d, mut wt) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
            expose(&mut rng, &mu, &rn, &mut d, &mut wt);
            rois.push((d, wt, rn));
        }
        let roi = |i: usize| Roi {
            width: w,
            height: h,
            data: &rois[i].0,
            weight: &rois[i].1,
            rn_var_e2: &rois[i].2,
        };
        let cfg = LmConfig::default();
        let mut g = Gauss2d::new(1.3);
        let mut s = Spline3d::new(psf.clone());
        let (mut tg, mut ts) = (Vec::new(), Vec::new());
        let (mut ig, mut is, mut sink) = (0u64, 0u64, 0.0);
        const ROUNDS: usize = 100;
        for _ in 0..ROUNDS {
            let t0 = Instant::now();
            for i in 0..rois.len() {
                let r = roi(i);
                let st = g.start(&r, 5.5, 5.5);
                let o = fit::<_, Wls, 5>(&mut g, &r, st, &cfg);
                ig += o.iterations as u64;
                sink += o.theta[0];
            }
            tg.push(t0.elapsed().as_secs_f64() / rois.len() as f64);
            let t0 = Instant::now();
            for i in 0..rois.len() {
                let r = roi(i);
                let st = s.start(&r, 5.5, 5.5);
                let o = fit::<_, Wls, 5>(&mut s, &r, st, &cfg);
                is += o.iterations as u64;
                sink += o.theta[0];
            }
            ts.push(t0.elapsed().as_secs_f64() / rois.len() as f64);
        }
        // Median and fastest round: the host is shared, the fastest is the
        // least disturbed.
        let stats = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            (v[v.len() / 2], v[0])
        };
        let ((mg, fg), (ms, fs)) = (stats(&mut tg), stats(&mut ts));
        let nf = (ROUNDS * rois.len()) as f64;
        eprintln!(
            "z ±{spread} nm: Gauss2d {:.2} µs/fit (fastest round {:.2}; {:.2} iterations), spline {:.2} µs/fit \
             (fastest {:.2}; {:.2} iterations): ratio {:.2} (fastest rounds {:.2}) [{sink:.0}]",
            mg * 1e6,
            fg * 1e6,
            ig as f64 / nf,
            ms * 1e6,
            fs * 1e6,
            is as f64 / nf,
            ms / mg,
            fs / fg
        );
        // The parts: a start, and one evaluation of the WLS normal equations
        // at the start (fastest of the rounds, per ROI).
        let fastest = |f: &mut dyn FnMut(&Roi) -> f64| {
            let mut best = f64::INFINITY;
            let mut acc = 0.0;
            for _ in 0..ROUNDS {
                let t0 = Instant::now();
                for i in 0..rois.len() {
                    acc += f(&roi(i));
                }
                best = best.min(t0.elapsed().as_secs_f64() / rois.len() as f64);
            }
            (best * 1e6, acc)
        };
        let (gs, a) = fastest(&mut |r| g.start(r, 5.5, 5.5)[2]);
        let (ss, b) = fastest(&mut |r| s.start(r, 5.5, 5.5)[4]);
        let (gstarts, sstarts): (Vec<_>, Vec<_>) = (0..rois.len())
            .map(|i| (g.start(&roi(i), 5.5, 5.5), s.start(&roi(i), 5.5, 5.5)))
            .unzip();
        let mut k = 0;
        let (ge, c) = fastest(&mut |r| {
            k += 1;
            g.normal_equations::<Wls>(&gstarts[k % rois.len()], r)
                .map_or(0.0, |v| v.0)
        });
        let (se, d) = fastest(&mut |r| {
            k += 1;
            s.normal_equations::<Wls>(&sstarts[k % rois.len()], r)
                .map_or(0.0, |v| v.0)
        });
        eprintln!(
            "    start: Gauss2d {gs:.2} µs, spline {ss:.2} µs; one evaluation: Gauss2d {ge:.3} µs, spline {se:.3} µs \
             ({:.2}×) [{:.0}]",
            se / ge,
            a + b + c + d
        );
    }
}
