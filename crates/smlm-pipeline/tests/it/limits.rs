//! The 2-D core at its limits, end to end on simulated movies with fixed
//! seeds: saturated spots and emitters at the frame's corners.

use smlm_core::{LocStatus, Localization};
use smlm_fit::EstimatorKind;
use smlm_pipeline::demo::simulate;
use smlm_pipeline::eval::{error_stats, match_locs};
use smlm_pipeline::LocalizeConfig;
use smlm_sim::{CameraSpec, Layout, SceneSpec};

fn cfg(estimator: EstimatorKind) -> LocalizeConfig {
    LocalizeConfig {
        threads: 2,
        estimator,
        ..LocalizeConfig::default()
    }
}

/// Photon bias (fraction), observed/reported x error, mean saturated pixels
/// per fit and the fraction of emitters found, for bright emitters on a
/// 16-bit camera of gain 0.46 e⁻/ADU (65535 ADU = 30 100 e⁻).
fn bright(photons: f64, estimator: EstimatorKind, censor: bool) -> (f64, f64, f64, f64) {
    let camera = CameraSpec {
        width: 96,
        height: 96,
        gain_e_per_adu: 0.46,
        seed: 41,
        ..CameraSpec::default()
    };
    let scene = SceneSpec {
        frames: 60,
        photons: (photons, photons),
        background: (20.0, 20.0),
        layout: Layout::Grid { spacing_px: 16.0 },
        seed: 42,
        ..SceneSpec::default()
    };
    let mut m = simulate(&camera, &scene).unwrap();
    let mut roi = m.sensor.measured().for_roi(0, 0, 96, 96).unwrap();
    if censor {
        roi.saturation_adu = 65535.0;
    }
    let c = cfg(estimator);
    let mut locs: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut m.source, &roi, &c, &mut locs, |_, _| {}).unwrap();
    let (pairs, det) = match_locs(&m.truth, &locs, 2.0 * c.pixel_size_nm);
    let e = error_stats(&m.truth, &locs, &pairs, None);
    let k = pairs.len() as f64;
    let n_bias = pairs
        .iter()
        .map(|&(i, j)| locs[j].photons / m.truth[i].photons - 1.0)
        .sum::<f64>()
        / k;
    let reported = (pairs.iter().map(|&(_, j)| locs[j].unc_x_nm.powi(2)).sum::<f64>() / k).sqrt();
    let sat = pairs.iter().map(|&(_, j)| locs[j].saturated_px as f64).sum::<f64>() / k;
    if censor {
        let flagged = pairs
            .iter()
            .filter(|&&(_, j)| locs[j].status == LocStatus::Saturated)
            .count();
        assert_eq!(
            flagged,
            pairs.iter().filter(|&&(_, j)| locs[j].saturated_px > 0).count(),
            "a fit with saturated pixels has the saturated status"
        );
    }
    (n_bias, e.rmse_x_nm / reported, sat, det.recall())
}

/// Saturated pixels are censored: photons unbiased to < 3 % and errors
/// honest (observed/reported 0.85–1.2) with 4–10 clipped pixels per spot,
/// where fitting the clipped values as data loses 15–50 % of the photons.
#[test]
fn saturated_pixels_are_censored() {
    for photons in [4e5, 6e5, 1e6] {
        let (nb, pull, sat, recall) = bright(photons, EstimatorKind::default(), true);
        eprintln!(
            "censored, {photons:e} photons: photon bias {:+.2} %, observed/reported {pull:.3}, {sat:.1} saturated px per fit, recall {recall:.3}",
            100.0 * nb
        );
        assert!(recall >= 0.99, "recall {recall}");
        assert!(sat >= 0.5, "the case must saturate: {sat} px per fit");
        assert!(nb.abs() < 0.03, "photon bias {nb}");
        assert!((0.85..=1.2).contains(&pull), "observed/reported {pull}");
        let (nb_wls, pull_wls, _, _) = bright(photons, EstimatorKind::Wls, true);
        eprintln!(
            "censored WLS, {photons:e} photons: photon bias {:+.2} %, observed/reported {pull_wls:.3}",
            100.0 * nb_wls
        );
        assert!(nb_wls.abs() < 0.03, "WLS photon bias {nb_wls}");
    }
    // Without censoring the clipped values pull the photons down: the test
    // above could fail.
    let (nb, pull, _, _) = bright(1e6, EstimatorKind::default(), false);
    eprintln!(
        "not censored, 1e6 photons: photon bias {:+.2} %, observed/reported {pull:.3}",
        100.0 * nb
    );
    assert!(nb < -0.1, "uncensored photon bias {nb}");
}

/// Emitters `d` px from each corner of the frame (ROIs clipped on two
/// sides), `photons` each on 20 e⁻/px, localized with a PSF FWHM `psf_error`
/// times the true one: inward bias ± its standard error (nm), the fraction
/// of corner emitters lost, and the recall.
fn corners(photons: f64, d: f64, psf_error: f64) -> (f64, f64, f64, f64) {
    use rand::SeedableRng;
    let (w, h, frames) = (40usize, 40usize, 400usize);
    let mut c = cfg(EstimatorKind::default());
    let s_px = c.psf_sigma_px();
    let s_true = s_px;
    c.psf_sigma_nm *= psf_error;
    let cam = smlm_sim::SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        uniform: true,
        seed: 5,
        ..CameraSpec::default()
    });
    let corners = [
        (d, d),
        (w as f64 - d, d),
        (d, h as f64 - d),
        (w as f64 - d, h as f64 - d),
    ];
    // Emitters inside the frame too, as in any sample: the run measures the
    // PSF's width on them (not scored here).
    let inner = [(12.3, 12.6), (27.7, 12.2), (12.5, 27.4), (27.2, 27.9)];
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(9);
    let mut model = smlm_fit::Gauss2d::exact(s_px);
    let bg = 20.0;
    let (mut mu, mut spot, mut raw) = (vec![0.0f64; w * h], vec![0.0f64; w * h], vec![0u16; w * h]);
    let (mut movie, mut truth) = (Vec::new(), Vec::new());
    for f in 0..frames {
        mu.iter_mut().for_each(|v| *v = bg);
        for &(x, y) in &inner {
            model.render(&[x, y, photons, 0.0, s_px], w, h, &mut spot);
            mu.iter_mut().zip(&spot).for_each(|(m, s)| *m += s);
        }
        for &(x, y) in &corners {
            model.render(&[x, y, photons, 0.0, s_px], w, h, &mut spot);
            mu.iter_mut().zip(&spot).for_each(|(m, s)| *m += s);
            truth.push(smlm_core::TruthRow {
                frame: f,
                x_nm: x * c.pixel_size_nm,
                y_nm: y * c.pixel_size_nm,
                photons,
                background: bg,
                z_nm: None,
            });
        }
        cam.expose(&mu, &mut rng, &mut raw);
        movie.push(raw.iter().map(|&v| v as f32).collect());
    }
    let mut src = smlm_core::MemorySource {
        width: w,
        height: h,
        frames: movie,
    };
    let roi = cam.measured().for_roi(0, 0, w, h).unwrap();
    let mut locs: Vec<Localization> = Vec::new();
    let s = smlm_pipeline::localize(&mut src, &roi, &c, &mut locs, |_, _| {}).unwrap();
    let (pairs, det) = match_locs(&truth, &locs, 2.0 * c.pixel_size_nm);
    // Inward error: positive towards the frame's centre.
    let (cx, cy) = (0.5 * w as f64 * c.pixel_size_nm, 0.5 * h as f64 * c.pixel_size_nm);
    let inward: Vec<f64> = pairs
        .iter()
        .flat_map(|&(i, j)| {
            let (t, l) = (&truth[i], &locs[j]);
            [
                (l.x_nm - t.x_nm) * (cx - t.x_nm).signum(),
                (l.y_nm - t.y_nm) * (cy - t.y_nm).signum(),
            ]
        })
        .collect();
    let n = inward.len() as f64;
    let mean = inward.iter().sum::<f64>() / n;
    let sd = (inward.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // Corner emitters without a trusted fit near them (dropped or missed).
    let dropped = 1.0 - det.recall();
    eprintln!(
        "corners, {photons} photons {d} px, PSF FWHM ×{psf_error}: inward bias {mean:+.2} ± {:.2} nm (sd {sd:.1} nm), lost {:.2} %, edge σ {:?} px (true {s_true:.3}), fits by status {:?}",
        sd / n.sqrt(),
        100.0 * dropped,
        s.edge_sigma_px,
        s.by_status
    );
    (mean, sd / n.sqrt(), dropped, det.recall())
}

/// Near the frame's corners a fit may end up to a pixel beyond the clipped
/// edges, so almost none is dropped (before: 22 % at 0.3 px, which biased
/// the survivors inward), and σ is fixed at the PSF width the run measured
/// on full ROIs, so the cut spot's σ cannot trade off against its position
/// (with σ free: −2.5 ± 0.4 nm outward at 0.6 px, and twice the scatter) —
/// also when the given PSF FWHM is 5 % off.
#[test]
fn corner_emitters_are_kept_and_unbiased() {
    for (photons, d, psf_error) in [
        (1000.0, 0.6, 1.0),
        (1000.0, 0.3, 1.0),
        (1000.0, 0.6, 1.05),
        (5000.0, 0.6, 1.0),
    ] {
        let (bias, se, lost, _) = corners(photons, d, psf_error);
        let case = format!("{photons} photons, {d} px, PSF ×{psf_error}");
        assert!(lost < 0.05, "{case}: lost {lost}");
        if d >= 0.6 {
            assert!(bias.abs() < 1.5, "{case}: bias {bias} ± {se} nm");
        }
    }
}

/// Pairs of emitters 4 px apart along a diagonal (100 nm pixels, FWHM
/// 230 nm: two clear peaks) are both detected with the default minimum
/// distance of 3 px: it is a disc, not a square (a square of half width 3
/// suppressed one of each such pair). Fitting such a pair one emitter at a
/// time is another matter (the multi-emitter fit's): reported, not asserted.
#[test]
fn diagonal_pairs_4_px_apart_are_both_detected() {
    use rand::{RngExt, SeedableRng};
    use smlm_detect::{DetectConfig, DetectInput, Detector};
    let (w, h, frames) = (64usize, 64usize, 100usize);
    let mut c = LocalizeConfig {
        pixel_size_nm: 100.0,
        ..cfg(EstimatorKind::default())
    };
    let s_px = c.psf_sigma_px();
    c.roi_half_size = LocalizeConfig::auto_roi_half_size(s_px);
    let cam = smlm_sim::SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        uniform: true,
        seed: 8,
        ..CameraSpec::default()
    });
    let roi = cam.measured().for_roi(0, 0, w, h).unwrap();
    let mut det = Detector::new(DetectConfig {
        psf_sigma_px: s_px,
        threshold_snr: c.threshold_snr,
        min_distance_px: c.min_distance_px,
        ..DetectConfig::default()
    });
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(10);
    let mut model = smlm_fit::Gauss2d::exact(s_px);
    let d = 4.0 / std::f64::consts::SQRT_2;
    let (mut mu, mut spot, mut raw) = (vec![0.0f64; w * h], vec![0.0f64; w * h], vec![0u16; w * h]);
    let (mut de, mut ne, mut cands) = (vec![0.0f32; w * h], vec![0.0f32; w * h], Vec::new());
    let (mut movie, mut truth) = (Vec::new(), Vec::new());
    let (mut found, mut pairs) = (0usize, 0usize);
    for f in 0..frames {
        mu.iter_mut().for_each(|v| *v = 20.0);
        let mut here = Vec::new();
        // Four pairs per frame at random sub-pixel positions, both diagonals.
        for (k, (x0, y0)) in [(12.0, 12.0), (40.0, 12.0), (12.0, 40.0), (40.0, 40.0)]
            .into_iter()
            .enumerate()
        {
            let (x, y) = (x0 + rng.random::<f64>(), y0 + rng.random::<f64>());
            let sy = if k % 2 == 0 { d } else { -d };
            for (ex, ey) in [(x, y), (x + d, y + sy)] {
                model.render(&[ex, ey, 2000.0, 0.0, s_px], w, h, &mut spot);
                mu.iter_mut().zip(&spot).for_each(|(m, s)| *m += s);
                here.push((ex, ey));
                truth.push(smlm_core::TruthRow {
                    frame: f,
                    x_nm: ex * c.pixel_size_nm,
                    y_nm: ey * c.pixel_size_nm,
                    photons: 2000.0,
                    background: 20.0,
                    z_nm: None,
                });
            }
        }
        cam.expose(&mu, &mut rng, &mut raw);
        let frame: Vec<f32> = raw.iter().map(|&v| v as f32).collect();
        roi.correct_and_noise(&frame, &mut de, &mut ne);
        det.detect(
            &DetectInput {
                width: w,
                height: h,
                d_e: &de,
                noise_e2: &ne,
                blemish_idx: &roi.blemish_idx,
                blemish: &roi.blemish,
                fill_var_e2: roi.median_var_e2,
                min_noise_e2: roi.min_var_e2 + 1.0,
            },
            &mut cands,
        );
        // Each emitter has a candidate within a pixel of it.
        for p in here.chunks(2) {
            pairs += 1;
            let near = |(x, y): (f64, f64)| cands.iter().any(|q| (q.x_px - x).hypot(q.y_px - y) < 1.0);
            found += (near(p[0]) && near(p[1])) as usize;
        }
        movie.push(frame);
    }
    let recall = found as f64 / pairs as f64;
    let side = 2 * c.roi_half_size + 1;
    let mut src = smlm_core::MemorySource {
        width: w,
        height: h,
        frames: movie,
    };
    let mut locs: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut src, &roi, &c, &mut locs, |_, _| {}).unwrap();
    let (_, fitted) = match_locs(&truth, &locs, c.pixel_size_nm);
    eprintln!(
        "diagonal pairs 4 px apart: both detected in {recall:.3} of pairs; one-emitter fits ({side}×{side} px ROIs) within 1 px: recall {:.3}",
        fitted.recall()
    );
    assert!(recall >= 0.98, "pairs with both emitters detected: {recall}");
}
