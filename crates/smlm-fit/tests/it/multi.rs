//! Joint fits of two overlapping emitters (MultiGauss2d, σ fixed) reach the
//! joint model's Cramér–Rao bound, WLS and MLE (fixed seeds). The RMSE over
//! n fits scatters around the CRLB by ≈ 1/√(2n) relative.

use smlm_fit::{crlb, fit, Estimator, LmConfig, Mle, MultiGauss2d, Roi, Wls};

use crate::common;
use common::Rng;

/// Two emitters `sep_px` apart along a random direction, `photons` each, on
/// 10 e⁻/px; the fit starts 0.3 px off each true position. Returns (RMSE of
/// the lateral coordinates / rms CRLB, converged fits).
fn pair<E: Estimator>(sep_px: f64, photons: f64, n: usize, seed: u64) -> (f64, usize) {
    let (w, h, s, bg, rn_e) = (13usize, 13usize, 1.0, 10.0, 1.5);
    let mut rng = Rng(seed);
    let mut m = MultiGauss2d::<7>::new(s);
    let mut truth_model = MultiGauss2d::<7>::new(s);
    let mut mu = vec![0.0; w * h];
    let rn = vec![(rn_e * rn_e) as f32; w * h];
    let (mut d, mut wt) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let (mut se, mut cr, mut ok) = (0.0, 0.0, 0usize);
    for _ in 0..n {
        let a = std::f64::consts::TAU * rng.next_f64();
        let (cx, cy) = (6.0 + rng.next_f64(), 6.0 + rng.next_f64());
        let (dx, dy) = (0.5 * sep_px * a.cos(), 0.5 * sep_px * a.sin());
        let t = [cx - dx, cy - dy, photons, cx + dx, cy + dy, photons, bg];
        truth_model.render(&t, w, h, &mut mu);
        common::expose(&mut rng, &mu, rn_e, &rn, &mut d, &mut wt);
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &wt,
            rn_var_e2: &rn,
        };
        let mut off = |v: f64| v + 0.3 * (2.0 * rng.next_f64() - 1.0);
        let start = m.start_at(&roi, &[(off(t[0]), off(t[1])), (off(t[3]), off(t[4]))]);
        let o = fit::<_, E, 7>(&mut m, &roi, start, &LmConfig::default());
        if !o.converged() {
            continue;
        }
        ok += 1;
        // The fit's labels may swap: pair each fitted emitter with the nearer truth.
        let d2 = |i: usize, j: usize| (o.theta[i] - t[j]).powi(2) + (o.theta[i + 1] - t[j + 1]).powi(2);
        let swap = d2(0, 3) + d2(3, 0) < d2(0, 0) + d2(3, 3);
        se += if swap { d2(0, 3) + d2(3, 0) } else { d2(0, 0) + d2(3, 3) };
        let c = crlb(&mut m, &roi, &t);
        cr += c[0] + c[1] + c[3] + c[4];
    }
    ((se / cr).sqrt(), ok)
}

fn check<E: Estimator>(name: &str, sep_px: f64, photons: f64, seed: u64) {
    let n = 600;
    let (ratio, ok) = pair::<E>(sep_px, photons, n, seed);
    eprintln!("{name}: {sep_px} px apart, {photons} photons: RMSE/CRLB {ratio:.3}, {ok}/{n} converged");
    assert!(ok >= n * 98 / 100, "converged {ok}/{n}");
    // Four coordinates per fit, correlated: count n samples, not 4n.
    let se = 1.0 / (2.0 * ok as f64).sqrt();
    assert!(ratio <= 1.10 + 3.0 * se, "RMSE/CRLB {ratio}");
    assert!(ratio >= 1.0 - 3.0 * se, "RMSE/CRLB {ratio} below the bound");
}

#[test]
fn two_emitters_1_5_px_apart_at_5000_photons_reach_the_joint_crlb() {
    check::<Wls>("wls", 1.5, 5000.0, 3);
    check::<Mle>("mle", 1.5, 5000.0, 4);
}

#[test]
fn two_emitters_2_px_apart_at_2000_photons_reach_the_joint_crlb() {
    check::<Wls>("wls", 2.0, 2000.0, 5);
    check::<Mle>("mle", 2.0, 2000.0, 6);
}

#[test]
fn two_emitters_3_px_apart_at_1000_photons_reach_the_joint_crlb() {
    check::<Wls>("wls", 3.0, 1000.0, 7);
    check::<Mle>("mle", 3.0, 1000.0, 8);
}
