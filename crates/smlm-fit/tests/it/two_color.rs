//! The joint two-channel model reaches its Cramér–Rao bound and measures
//! the split ratio without bias (fixed seeds; tolerances from the standard
//! errors: an efficient estimator's RMSE over n fits equals the CRLB with
//! relative standard error ≈ 1/√(2n)).

use smlm_fit::{crlb, fit, Estimator, LmConfig, Mle, PsfModel, Roi, TwoColor, Wls};

use crate::common;
use common::Rng;

struct Stats {
    rmse_x: f64,
    crlb_x: f64,
    rmse_y: f64,
    crlb_y: f64,
    ratio_bias: f64,
    ratio_rmse: f64,
    ratio_err: f64,
    ok: usize,
}

fn run<E: Estimator>(photons: f64, ratio: f64, bg: f64, n: usize, seed: u64) -> Stats {
    let (w, h, s) = (11usize, 11usize, 1.3);
    let mut rng = Rng(seed);
    let mut m = TwoColor::new(s);
    // A small rotation and scale between the channels, the ROI half a pixel off.
    let (c, sn) = (0.995 * 0.02f64.cos(), 0.995 * 0.02f64.sin());
    m.set_map([[c, -sn], [sn, c]], [0.45, -0.35]);
    let np = 2 * w * h;
    let mut mu = vec![0.0; np];
    let rn_e = 1.5;
    let rn = vec![(rn_e * rn_e) as f32; np];
    let (mut d, mut wt) = (vec![0.0f32; np], vec![0.0f32; np]);
    let (mut sx, mut sy, mut cx, mut cy) = (0.0, 0.0, 0.0, 0.0);
    let (mut rb, mut rs, mut re, mut ok) = (0.0, 0.0, 0.0, 0);
    for _ in 0..n {
        let (x, y) = (5.0 + rng.next_f64(), 5.0 + rng.next_f64());
        let t = [x, y, photons * (1.0 - ratio), photons * ratio, bg, 1.3 * bg, s];
        m.render(&t, w, 2 * h, &mut mu);
        common::expose(&mut rng, &mu, rn_e, &rn, &mut d, &mut wt);
        let roi = Roi {
            width: w,
            height: 2 * h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let start = m.start(&roi, 5.5, 5.5);
        let out = fit::<_, E, 7>(&mut m, &roi, start, &LmConfig::default());
        if !out.converged() {
            continue;
        }
        ok += 1;
        let cr = crlb(&mut m, &roi, &t);
        sx += (out.theta[0] - x).powi(2);
        sy += (out.theta[1] - y).powi(2);
        cx += cr[0];
        cy += cr[1];
        // The ratio's error from the diagonal variances (its covariance term
        // is small at these counts: N₁, N₂ share only σ and x, y).
        let (r, v) = TwoColor::ratio(out.theta[2], out.theta[3], out.var[2], out.var[3], 0.0);
        rb += r - ratio;
        rs += (r - ratio).powi(2);
        re += v;
    }
    let k = ok as f64;
    Stats {
        rmse_x: (sx / k).sqrt(),
        crlb_x: (cx / k).sqrt(),
        rmse_y: (sy / k).sqrt(),
        crlb_y: (cy / k).sqrt(),
        ratio_bias: rb / k,
        ratio_rmse: (rs / k).sqrt(),
        ratio_err: (re / k).sqrt(),
        ok,
    }
}

fn check(name: &str, st: &Stats, n: usize) {
    eprintln!(
        "{name}: x {:.4}/{:.4} px, y {:.4}/{:.4} px, ratio bias {:.5} rmse {:.4} err {:.4}, ok {}",
        st.rmse_x, st.crlb_x, st.rmse_y, st.crlb_y, st.ratio_bias, st.ratio_rmse, st.ratio_err, st.ok
    );
    assert!(st.ok >= n * 99 / 100, "{name}: converged {}/{n}", st.ok);
    let se = 1.0 / (2.0 * st.ok as f64).sqrt();
    for (r, c) in [(st.rmse_x, st.crlb_x), (st.rmse_y, st.crlb_y)] {
        // Within 10 % of the joint model's CRLB (3 standard errors).
        assert!(r / c < 1.10 + 3.0 * se, "{name}: rmse {r} vs crlb {c}");
        assert!(r / c > 1.0 - 3.0 * se, "{name}: rmse {r} below crlb {c}");
    }
    // The ratio is unbiased to 3 standard errors of its mean …
    assert!(
        st.ratio_bias.abs() < 3.0 * st.ratio_rmse / (st.ok as f64).sqrt(),
        "{name}: ratio bias {}",
        st.ratio_bias
    );
    // … and its reported error predicts its scatter (within 10 %).
    assert!(
        (st.ratio_err / st.ratio_rmse - 1.0).abs() < 0.10 + 3.0 * se,
        "{name}: ratio err"
    );
}

#[test]
fn wls_reaches_the_joint_crlb() {
    let n = 2000;
    check("wls 2000 ph, r 0.3", &run::<Wls>(2000.0, 0.3, 10.0, n, 3), n);
    check("wls 5000 ph, r 0.7", &run::<Wls>(5000.0, 0.7, 20.0, n, 5), n);
}

#[test]
fn mle_reaches_the_joint_crlb() {
    let n = 2000;
    check("mle 1000 ph, r 0.3", &run::<Mle>(1000.0, 0.3, 5.0, n, 7), n);
    check("mle 3000 ph, r 0.7", &run::<Mle>(3000.0, 0.7, 20.0, n, 9), n);
}

/// Cost of one joint fit against one 2-D single-channel fit of the same
/// photons on a channel-sized ROI (`cargo test --release -p smlm-fit --test
/// two_color cost -- --ignored --nocapture`): prints µs per fit.
#[test]
#[ignore = "timing, run by hand"]
fn cost_per_fit_against_a_single_channel_fit() {
    use smlm_fit::Gauss2d;
    let (w, h, s, n) = (9usize, 9usize, 1.3, 20000);
    let mut rng = Rng(17);
    let mut tc = TwoColor::new(s);
    tc.set_map([[1.0, 0.004], [-0.004, 1.0]], [0.3, -0.2]);
    let mut g = Gauss2d::new(s);
    let rn = vec![2.25f32; 2 * w * h];
    let mk = |rng: &mut Rng, m: &mut dyn FnMut(&mut [f64]), len: usize| {
        let mut mu = vec![0.0; len];
        m(&mut mu);
        let (mut d, mut wt) = (vec![0f32; len], vec![0f32; len]);
        common::expose(rng, &mu, 1.5, &rn[..len], &mut d, &mut wt);
        (d, wt)
    };
    let joint: Vec<_> = (0..64)
        .map(|_| {
            let t = [4.3, 4.6, 600.0, 1400.0, 10.0, 10.0, s];
            mk(&mut rng, &mut |mu| tc.render(&t, w, 2 * h, mu), 2 * w * h)
        })
        .collect();
    let single: Vec<_> = (0..64)
        .map(|_| {
            let t = [4.3, 4.6, 2000.0, 10.0, s];
            mk(&mut rng, &mut |mu| g.render(&t, w, h, mu), w * h)
        })
        .collect();
    fn time<E: Estimator>(
        tc: &mut TwoColor,
        g: &mut smlm_fit::Gauss2d,
        joint: &[(Vec<f32>, Vec<f32>)],
        single: &[(Vec<f32>, Vec<f32>)],
        rn: &[f32],
        n: usize,
    ) -> (f64, f64) {
        let (w, h) = (9, 9);
        let t0 = std::time::Instant::now();
        let mut it = 0u64;
        for k in 0..n {
            let (d, wt) = &joint[k % joint.len()];
            let roi = Roi {
                width: w,
                height: 2 * h,
                data: d,
                weight: wt,
                rn_var_e2: rn,
            };
            let st = tc.start(&roi, 4.5, 4.5);
            it += fit::<_, E, 7>(tc, &roi, st, &LmConfig::default()).iterations as u64;
        }
        let tj = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
        let t0 = std::time::Instant::now();
        for k in 0..n {
            let (d, wt) = &single[k % single.len()];
            let roi = Roi {
                width: w,
                height: h,
                data: d,
                weight: wt,
                rn_var_e2: &rn[..w * h],
            };
            let st = g.start(&roi, 4.5, 4.5);
            it += fit::<_, E, 5>(g, &roi, st, &LmConfig::default()).iterations as u64;
        }
        let ts = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
        assert!(it > 0);
        (tj, ts)
    }
    let (jw, sw) = time::<Wls>(&mut tc, &mut g, &joint, &single, &rn, n);
    let (jm, sm) = time::<Mle>(&mut tc, &mut g, &joint, &single, &rn, n);
    eprintln!("9×9 per channel: WLS joint {jw:.2} µs vs 2-D {sw:.2} µs ({:.2}×); MLE joint {jm:.2} µs vs 2-D {sm:.2} µs ({:.2}×)", jw / sw, jm / sm);
}
