//! Uneven background, end to end (fixed seeds): a gradient under every
//! emitter (`BackgroundMode::Plane`) and a static blob beside every
//! blinking emitter (`BackgroundMode::Temporal`), against the constant
//! background of the paper's model.

use rand::{RngExt, SeedableRng};
use smlm_core::{Localization, MemorySource, TruthRow};
use smlm_pipeline::eval::{error_stats, match_locs};
use smlm_pipeline::{BackgroundMode, LocalizeConfig};
use smlm_sim::{CameraSpec, SimCamera};

/// A w×h movie of emitters at `pos` (px) that are on with probability
/// `on_p` per frame, on the static background `bg(x, y)` (e⁻/px at pixel
/// centres), on a uniform sCMOS camera; with its truth.
struct Movie {
    src: MemorySource,
    truth: Vec<TruthRow>,
    cam: SimCamera,
}

fn movie(
    (w, h, frames): (usize, usize, usize),
    pos: &[(f64, f64)],
    on_p: f64,
    photons: f64,
    bg: impl Fn(f64, f64) -> f64,
    seed: u64,
) -> Movie {
    let c = LocalizeConfig::default();
    let s_px = c.psf_sigma_px();
    let cam = SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        uniform: true,
        seed,
        ..CameraSpec::default()
    });
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed + 1);
    let mut model = smlm_fit::Gauss2d::exact(s_px);
    let base: Vec<f64> = (0..w * h)
        .map(|i| bg((i % w) as f64 + 0.5, (i / w) as f64 + 0.5))
        .collect();
    // Spots are rendered in a 21×21 window around them (the model's ROI
    // is at most 64 px a side); beyond it a spot has < 10⁻¹⁰ of its photons.
    const R: usize = 10;
    let (mut mu, mut spot, mut raw) = (vec![0.0; w * h], vec![0.0; (2 * R + 1).pow(2)], vec![0u16; w * h]);
    let (mut frames_out, mut truth) = (Vec::new(), Vec::new());
    for f in 0..frames {
        mu.copy_from_slice(&base);
        for &(x, y) in pos {
            if rng.random::<f64>() >= on_p {
                continue;
            }
            let (c0, r0) = ((x as usize).saturating_sub(R), (y as usize).saturating_sub(R));
            let (ww, hh) = ((2 * R + 1).min(w - c0), (2 * R + 1).min(h - r0));
            model.render(&[x - c0 as f64, y - r0 as f64, photons, 0.0, s_px], ww, hh, &mut spot);
            for r in 0..hh {
                for c in 0..ww {
                    mu[(r0 + r) * w + c0 + c] += spot[r * ww + c];
                }
            }
            truth.push(TruthRow {
                frame: f,
                x_nm: x * c.pixel_size_nm,
                y_nm: y * c.pixel_size_nm,
                photons,
                background: bg(x, y),
                z_nm: None,
            });
        }
        cam.expose(&mu, &mut rng, &mut raw);
        frames_out.push(raw.iter().map(|&v| v as f32).collect());
    }
    Movie {
        src: MemorySource {
            width: w,
            height: h,
            frames: frames_out,
        },
        truth,
        cam,
    }
}

/// Bias in x and y (nm), its standard error, RMSE x (nm) and recall.
fn run(m: &Movie, background: BackgroundMode) -> (f64, f64, f64, f64, f64) {
    let cfg = LocalizeConfig {
        threads: 2,
        background,
        ..LocalizeConfig::default()
    };
    let roi = m.cam.measured().for_roi(0, 0, m.src.width, m.src.height).unwrap();
    let mut locs: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut m.src.clone(), &roi, &cfg, &mut locs, |_, _| {}).unwrap();
    let (pairs, det) = match_locs(&m.truth, &locs, 2.0 * cfg.pixel_size_nm);
    let e = error_stats(&m.truth, &locs, &pairs, None);
    let se = e.sd_x_nm.max(e.sd_y_nm) / (e.n as f64).sqrt();
    (e.bias_x_nm, e.bias_y_nm, se, e.rmse_x_nm, det.recall())
}

/// Emitters on a grid, `spacing` px apart, `margin` px from the edges.
fn grid(w: usize, h: usize, spacing: f64, margin: f64) -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    let mut y = margin;
    while y <= h as f64 - margin {
        let mut x = margin;
        while x <= w as f64 - margin {
            // Sub-pixel positions that differ from emitter to emitter.
            v.push((x + 0.37 * (v.len() % 3) as f64, y + 0.23 * (v.len() % 4) as f64));
            x += spacing;
        }
        y += spacing;
    }
    v
}

#[test]
fn a_plane_background_removes_the_bias_of_a_gradient() {
    let (w, h) = (96, 64);
    let pos = grid(w, h, 16.0, 10.0);
    // 3 e⁻/px per px along x under every emitter, 20 e⁻/px at the left edge.
    let m = movie((w, h, 150), &pos, 1.0, 1000.0, |x, _| 20.0 + 3.0 * x, 3);
    let (cx, cy, cse, crmse, crec) = run(&m, BackgroundMode::Constant);
    let (px, py, pse, prmse, prec) = run(&m, BackgroundMode::Plane);
    eprintln!(
        "gradient 3 e⁻/px²: constant bias x {cx:+.2} y {cy:+.2} ± {cse:.2} nm, rmse {crmse:.2}, recall {crec:.3}"
    );
    eprintln!(
        "gradient 3 e⁻/px²: plane    bias x {px:+.2} y {py:+.2} ± {pse:.2} nm, rmse {prmse:.2}, recall {prec:.3}"
    );
    assert!(prec >= 0.99, "recall {prec}");
    assert!(px.abs() < 2.0 && py.abs() < 2.0, "plane bias {px} {py}");
    // The constant model is pulled towards the bright side: the test can fail.
    assert!(cx > 2.0 + 3.0 * cse, "constant bias {cx}");

    // On flat background the plane costs two parameters, nothing else.
    let flat = movie((w, h, 150), &pos, 1.0, 1000.0, |_, _| 20.0, 4);
    let (fx, fy, fse, frmse_c, _) = run(&flat, BackgroundMode::Constant);
    let (gx, gy, gse, frmse_p, _) = run(&flat, BackgroundMode::Plane);
    eprintln!("flat: constant bias {fx:+.2} {fy:+.2} ± {fse:.2}, rmse {frmse_c:.2}; plane bias {gx:+.2} {gy:+.2} ± {gse:.2}, rmse {frmse_p:.2}");
    assert!(
        gx.abs() < 3.0 * gse + 0.3 && gy.abs() < 3.0 * gse + 0.3,
        "plane bias on flat background {gx} {gy}"
    );
    // The plane's CRLB is ~4 % above the constant model's (two more
    // parameters); RMSE ratios over n fits scatter by ~1/√(2n).
    assert!(
        frmse_p <= 1.04 * frmse_c * (1.0 + 3.0 / (2.0 * flat.truth.len() as f64).sqrt()),
        "flat rmse {frmse_p} vs {frmse_c}"
    );
}

#[test]
fn a_temporal_background_removes_the_bias_of_a_static_blob() {
    let (w, h) = (96, 64);
    let pos = grid(w, h, 20.0, 12.0);
    // A blob of σ 3 px and 30 e⁻/px peak, 4 px right of every emitter, on 10 e⁻/px.
    let blobs: Vec<(f64, f64)> = pos.iter().map(|&(x, y)| (x + 4.0, y)).collect();
    let bg = move |x: f64, y: f64| {
        10.0 + blobs
            .iter()
            .map(|&(bx, by)| 30.0 * (-((x - bx).powi(2) + (y - by).powi(2)) / (2.0 * 9.0)).exp())
            .sum::<f64>()
    };
    let m = movie((w, h, 600), &pos, 0.25, 1000.0, bg, 5);
    let (cx, cy, cse, crmse, crec) = run(&m, BackgroundMode::Constant);
    let (tx, ty, tse, trmse, trec) = run(&m, BackgroundMode::Temporal { half_window: 10 });
    eprintln!("blob: constant bias x {cx:+.2} y {cy:+.2} ± {cse:.2} nm, rmse {crmse:.2}, recall {crec:.3}");
    eprintln!("blob: temporal bias x {tx:+.2} y {ty:+.2} ± {tse:.2} nm, rmse {trmse:.2}, recall {trec:.3}");
    assert!(trec >= 0.98, "recall {trec}");
    assert!(tx.abs() < 2.0 && ty.abs() < 2.0, "temporal bias {tx} {ty}");
    assert!(cx > 2.0 + 3.0 * cse, "constant bias {cx}");

    // On a flat background the temporal median costs only its own noise
    // where emitters are on in few frames (here 5 %): each pixel's variance
    // grows by at most (π/2)/21 (a median of 21 frames), so the RMSE by at
    // most √(1 + π/42) ≈ 1.037, plus the ratio's sampling error (~1/√(2n)
    // each); no bias. An emitter on in a quarter of the frames raises the
    // median under itself and costs more precision (reported, not asserted).
    for on_p in [0.05, 0.25] {
        let flat = movie((w, h, 600), &pos, on_p, 1000.0, |_, _| 10.0, 6);
        let (fx, fy, fse, frmse_c, _) = run(&flat, BackgroundMode::Constant);
        let (gx, gy, gse, frmse_t, grec) = run(&flat, BackgroundMode::Temporal { half_window: 10 });
        eprintln!(
            "flat, emitters on in {on_p} of the frames: constant bias {fx:+.2} {fy:+.2} ± {fse:.2}, rmse {frmse_c:.2}; temporal bias {gx:+.2} {gy:+.2} ± {gse:.2}, rmse {frmse_t:.2} (×{:.3}), recall {grec:.3}",
            frmse_t / frmse_c
        );
        assert!(grec >= 0.98, "recall {grec}");
        assert!(
            gx.abs() < 3.0 * gse + 0.3 && gy.abs() < 3.0 * gse + 0.3,
            "temporal bias on flat background {gx} {gy}"
        );
        if on_p <= 0.05 {
            let n = flat.truth.len() as f64;
            let bound = (1.0 + std::f64::consts::PI / 42.0).sqrt() * (1.0 + 3.0 * (1.0 / n).sqrt());
            assert!(
                frmse_t <= bound * frmse_c,
                "flat rmse {frmse_t} vs {frmse_c} (bound ×{bound:.3})"
            );
        }
    }
}
