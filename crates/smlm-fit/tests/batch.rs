//! The batched fitter gives bit for bit what the single fit gives: same
//! parameters, errors, CRLB, cost, iterations and status, for WLS and MLE,
//! on easy, dim, zero-background and hopeless ROIs, with lanes refilled.

use smlm_fit::{fit, Estimator, FitBatch, FitOutput, Gauss2d, LmConfig, Mle, PsfModel, Roi, Wls};

mod common;
use common::Rng;

/// ROIs: (data, weights, read-noise variance) of w×h pixels, and start points.
#[allow(clippy::type_complexity)]
fn rois(w: usize, h: usize, n: usize, seed: u64) -> Vec<(Vec<f32>, Vec<f32>, Vec<f32>, [f64; 5])> {
    let mut rng = Rng(seed);
    let mut m = Gauss2d::exact(1.4);
    let mut mu = vec![0.0; w * h];
    (0..n)
        .map(|k| {
            let photons = [5000.0, 300.0, 1500.0, 40.0, 0.0][k % 5];
            let bg = [20.0, 0.0, 100.0, 5.0, 10.0][(k / 5) % 5];
            let x = w as f64 / 2.0 + 2.0 * (rng.next_f64() - 0.5);
            let y = h as f64 / 2.0 + 2.0 * (rng.next_f64() - 0.5);
            m.render(&[x, y, photons, bg, 1.4], w, h, &mut mu);
            let rn: Vec<f32> = (0..w * h).map(|_| (1.0 + 4.0 * rng.next_f64()) as f32).collect();
            let d: Vec<f32> = (0..w * h)
                .map(|i| (mu[i] + (mu[i] + rn[i] as f64).sqrt() * rng.normal()) as f32)
                .collect();
            let wt: Vec<f32> = d.iter().zip(&rn).map(|(&d, &r)| 1.0 / (r + d.max(0.0) + 1.0)).collect();
            let roi = Roi {
                width: w,
                height: h,
                data: &d,
                weight: &wt,
                rn_var_e2: &rn,
            };
            let start = Gauss2d::new(1.4).start(&roi, x + 0.3, y - 0.2);
            (d, wt, rn, start)
        })
        .collect()
}

fn same(a: &FitOutput<5>, b: &FitOutput<5>) -> bool {
    let bits = |v: &[f64; 5]| v.map(f64::to_bits);
    bits(&a.theta) == bits(&b.theta)
        && bits(&a.var) == bits(&b.var)
        && bits(&a.crlb_var) == bits(&b.crlb_var)
        && a.cost.to_bits() == b.cost.to_bits()
        && (a.iterations, a.status, a.dof) == (b.iterations, b.status, b.dof)
}

fn check<E: Estimator>(w: usize, h: usize) {
    if !FitBatch::available() {
        eprintln!("no FMA on this CPU: the batched fitter is not used");
        return;
    }
    let set = rois(w, h, 61, 11 + w as u64);
    let cfg = LmConfig::default();
    let model = Gauss2d::new(1.4);
    let roi = |k: usize| Roi {
        width: w,
        height: h,
        data: &set[k].0,
        weight: &set[k].1,
        rn_var_e2: &set[k].2,
    };
    let want: Vec<FitOutput<5>> = (0..set.len())
        .map(|k| fit::<_, E, 5>(&mut model.clone(), &roi(k), set[k].3, &cfg))
        .collect();
    let mut got: Vec<Option<FitOutput<5>>> = vec![None; set.len()];
    let mut batch = FitBatch::new(w, h);
    let mut next = 0;
    loop {
        while batch.has_room() && next < set.len() {
            batch.push::<E>(next, &model, &roi(next), set[next].3, smlm_fit::PositionBox::roi(w, h));
            next += 1;
        }
        if batch.is_empty() {
            break;
        }
        batch.step::<E>(&model, &cfg, |job, out| {
            assert!(got[job].is_none(), "job {job} finished twice");
            got[job] = Some(out);
        });
    }
    let statuses: std::collections::BTreeSet<String> = want.iter().map(|o| format!("{:?}", o.status)).collect();
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        let g = g.as_ref().unwrap_or_else(|| panic!("job {k} never finished"));
        assert!(same(g, w), "{} ROI {k}: batched {g:?}\nsingle {w:?}", E::NAME);
    }
    assert!(statuses.len() >= 2, "{} {w}×{h}: only {statuses:?} seen", E::NAME);
}

#[test]
fn batched_wls_equals_single_fits() {
    check::<Wls>(11, 11);
    check::<Wls>(7, 9);
}

#[test]
fn batched_mle_equals_single_fits() {
    check::<Mle>(11, 11);
    check::<Mle>(13, 10);
}
