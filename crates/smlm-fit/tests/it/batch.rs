//! The batched fitter gives bit for bit what the single fit gives: same
//! parameters, errors, CRLB, cost, iterations and status, for WLS and MLE,
//! on easy, dim, zero-background and hopeless ROIs, with lanes refilled —
//! for the 2-D Gaussian and the astigmatic 3-D one; through the generic
//! lane path (μ and ∂μ/∂θ per pixel) a model's batched fits agree with its
//! single fits to rounding.

use smlm_fit::batch::GenericLanes;
use smlm_fit::{
    fit, Astig3d, DefocusCurve, Estimator, FitBatch, FitOutput, Gauss2d, LaneModel, LmConfig, Mle, PsfModel, Roi, Wls,
};

use crate::common;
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

/// Defocus curves of a cylindrical lens (x in focus 200 nm below, y 200 nm
/// above the plane where the spot is round), with 3rd/4th-order terms.
fn curves() -> (DefocusCurve, DefocusCurve) {
    let c = |c_nm, a| DefocusCurve {
        sigma0_px: 1.2,
        c_nm,
        d_nm: 400.0,
        a,
        b: 0.02,
    };
    (c(-200.0, 0.05), c(200.0, -0.03))
}

const Z_RANGE: (f64, f64) = (-600.0, 600.0);

/// Astigmatic ROIs of w×h pixels at z over ±700 nm (some beyond the range,
/// so some fits end at its bound), with their start points.
#[allow(clippy::type_complexity)]
fn astig_rois(w: usize, h: usize, n: usize, seed: u64) -> Vec<(Vec<f32>, Vec<f32>, Vec<f32>, [f64; 5])> {
    let mut rng = Rng(seed);
    let (cx, cy) = curves();
    let mut truth = Astig3d::exact(cx, cy, Z_RANGE);
    let model = Astig3d::new(cx, cy, Z_RANGE);
    let mut mu = vec![0.0; w * h];
    (0..n)
        .map(|k| {
            let photons = [5000.0, 300.0, 1500.0, 40.0, 0.0, 1000.0][k % 6];
            let bg = [20.0, 0.0, 100.0, 5.0, 10.0][(k / 6) % 5];
            let x = w as f64 / 2.0 + 2.0 * (rng.next_f64() - 0.5);
            let y = h as f64 / 2.0 + 2.0 * (rng.next_f64() - 0.5);
            let z = -700.0 + 1400.0 * rng.next_f64();
            truth.render(&[x, y, photons, bg, z], w, h, &mut mu);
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
            let start = model.start(&roi, x + 0.3, y - 0.2);
            (d, wt, rn, start)
        })
        .collect()
}

/// Single fits and batched fits (lanes refilled) of `model` on `set`.
#[allow(clippy::type_complexity)]
fn single_and_batched<M, E>(
    model: &M,
    set: &[(Vec<f32>, Vec<f32>, Vec<f32>, [f64; 5])],
    w: usize,
    h: usize,
) -> (Vec<FitOutput<5>>, Vec<FitOutput<5>>)
where
    M: LaneModel<5> + Clone,
    E: Estimator,
{
    let cfg = LmConfig::default();
    let roi = |k: usize| Roi {
        width: w,
        height: h,
        data: &set[k].0,
        weight: &set[k].1,
        rn_var_e2: &set[k].2,
    };
    let single: Vec<FitOutput<5>> = (0..set.len())
        .map(|k| fit::<_, E, 5>(&mut model.clone(), &roi(k), set[k].3, &cfg))
        .collect();
    let mut got: Vec<Option<FitOutput<5>>> = vec![None; set.len()];
    let mut batch = FitBatch::<M, 5>::new(w, h);
    let mut next = 0;
    loop {
        while batch.has_room() && next < set.len() {
            batch.push::<E>(next, model, &roi(next), set[next].3, smlm_fit::PositionBox::roi(w, h));
            next += 1;
        }
        if batch.is_empty() {
            break;
        }
        batch.step::<E>(model, &cfg, |job, out| {
            assert!(got[job].is_none(), "job {job} finished twice");
            got[job] = Some(out);
        });
    }
    let batched = got
        .into_iter()
        .enumerate()
        .map(|(k, g)| g.unwrap_or_else(|| panic!("job {k} never finished")))
        .collect();
    (single, batched)
}

fn check_astig<E: Estimator>(w: usize, h: usize) {
    if !FitBatch::available() {
        eprintln!("no FMA on this CPU: the batched fitter is not used");
        return;
    }
    let (cx, cy) = curves();
    let model = Astig3d::new(cx, cy, Z_RANGE);
    let set = astig_rois(w, h, 67, 29 + w as u64);
    let (want, got) = single_and_batched::<_, E>(&model, &set, w, h);
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(same(g, w), "{} ROI {k}: batched {g:?}\nsingle {w:?}", E::NAME);
    }
    let statuses: std::collections::BTreeSet<String> = want.iter().map(|o| format!("{:?}", o.status)).collect();
    assert!(statuses.len() >= 2, "{} {w}×{h}: only {statuses:?} seen", E::NAME);
    let converged = want.iter().filter(|o| o.converged()).count();
    assert!(converged > want.len() / 2, "{} {w}×{h}: {converged} converged", E::NAME);
}

#[test]
fn batched_astig_wls_equals_single_fits() {
    check_astig::<Wls>(15, 15);
    check_astig::<Wls>(11, 11);
}

#[test]
fn batched_astig_mle_equals_single_fits() {
    check_astig::<Mle>(15, 15);
    check_astig::<Mle>(13, 10);
}

/// Through the generic lane path the batched fits are the single fits to
/// rounding: the same status, and parameters within 10⁻⁸ of their
/// standard errors where both converged (measured: ≤ 3·10⁻¹³; the sums'
/// order differs, so a fit may stop one iteration apart: then within 0.05
/// standard errors, well inside the solver's tolerance).
fn check_generic<E: Estimator>(w: usize, h: usize) {
    if !FitBatch::available() {
        return;
    }
    let (cx, cy) = curves();
    // The astigmatic model's per-pixel μ and ∂μ/∂θ (LaneModel::lane_row),
    // with no structure-aware override, as a new model (the spline) gets it.
    let model = GenericLanes(Astig3d::new(cx, cy, Z_RANGE));
    let set = astig_rois(w, h, 67, 31 + w as u64);
    let (want, got) = single_and_batched::<_, E>(&model, &set, w, h);
    assert_agree::<E>(&want, &got, true);
}

/// Batched fits `got` agree with single fits `want` to rounding: the same
/// status, parameters within 10⁻⁸ standard errors (0.05 where the fits
/// stopped an iteration apart), CRLBs too if `crlb`, and ≥ 90 % of the
/// converged fits in the same number of iterations.
fn assert_agree<E: Estimator>(want: &[FitOutput<5>], got: &[FitOutput<5>], crlb: bool) {
    let (mut same_iter, mut close) = (0, 0);
    for (k, (g, s)) in got.iter().zip(want).enumerate() {
        assert_eq!(g.status, s.status, "{} ROI {k}: batched {g:?}\nsingle {s:?}", E::NAME);
        if !s.converged() {
            continue;
        }
        let tol = if g.iterations == s.iterations { 1e-8 } else { 0.05 };
        for p in 0..5 {
            let d = (g.theta[p] - s.theta[p]).abs() / s.var[p].sqrt();
            assert!(
                d < tol,
                "{} ROI {k} θ{p}: {} vs {} ({d} σ)",
                E::NAME,
                g.theta[p],
                s.theta[p]
            );
            let rel = (g.crlb_var[p] / s.crlb_var[p] - 1.0).abs();
            assert!(
                !crlb || rel < if tol < 1e-3 { 1e-6 } else { 1e-2 },
                "{} ROI {k} CRLB{p}: {rel}",
                E::NAME
            );
        }
        close += 1;
        same_iter += (g.iterations == s.iterations) as usize;
    }
    assert!(close > want.len() / 2, "{}: {close} converged", E::NAME);
    assert!(
        same_iter * 10 >= close * 9,
        "{}: {same_iter} of {close} same iterations",
        E::NAME
    );
}

#[test]
fn generic_lane_path_agrees_with_single_fits() {
    check_generic::<Wls>(15, 15);
    check_generic::<Mle>(13, 10);
}

/// The cubic spline through the batch (the generic lane path): its batched
/// fits are its single fits to rounding, as for [`check_generic`].
fn check_spline<E: Estimator>(w: usize, h: usize) {
    if !FitBatch::available() {
        return;
    }
    // A spline of the astigmatic model, sampled at pixel centres every 20 nm.
    let (cx, cy) = curves();
    let mut truth = Astig3d::exact(cx, cy, (-2000.0, 2000.0));
    let (half, nz) = (10usize, 71usize);
    let side = 2 * half + 1;
    let mut plane = vec![0.0; side * side];
    let mut data = Vec::new();
    for k in 0..nz {
        let z = -700.0 + 20.0 * k as f64;
        truth.render(
            &[half as f64 + 0.5, half as f64 + 0.5, 1.0, 0.0, z],
            side,
            side,
            &mut plane,
        );
        data.extend(plane.iter().map(|&v| v as f32));
    }
    let v = smlm_fit::PsfVolume {
        nx: side,
        ny: side,
        nz,
        z0_nm: -700.0,
        z_step_nm: 20.0,
        data,
    };
    let model = smlm_fit::Spline3d::from_volume(&v).unwrap();
    let mut set = astig_rois(w, h, 67, 37 + w as u64);
    for (d, wt, rn, start) in set.iter_mut() {
        let roi = Roi {
            width: w,
            height: h,
            data: d,
            weight: wt,
            rn_var_e2: rn,
        };
        *start = model.start(&roi, w as f64 / 2.0 + 0.3, h as f64 / 2.0 - 0.2);
    }
    let (want, got) = single_and_batched::<_, E>(&model, &set, w, h);
    assert_agree::<E>(&want, &got, false);
}

#[test]
fn batched_spline_agrees_with_single_fits() {
    check_spline::<Wls>(15, 15);
    check_spline::<Mle>(13, 10);
}
