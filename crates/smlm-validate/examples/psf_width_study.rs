//! The PSF width measured by `--psf-fwhm auto` (issue 22 §1) against the
//! truth: simulated sCMOS movies at FWHM 200, 300, 430 and 600 nm and 70,
//! 100 and 160 nm pixels, isolated emitters (a 6-FWHM grid, 40 frames) and
//! 1 random emitter/µm² (64 frames: as many as a long movie's measurement
//! reads), 12 µm square, 1 000–3 000 photons on 20 e⁻/px. Each cell is
//! localized twice, as `smlm localize` does: at the width measured from the
//! paper's default (230 nm), and at the true width; recall is matched at 250 nm.
//!
//! `cargo run --release -p smlm-validate --features studies --example psf_width_study [-- CELLS]
//! [--background E] [--width-only]` prints one CSV row per cell (CELLS: a
//! subset, e.g. `1/um2:600,isolated`; E: the background in e⁻/px, default
//! 20; `--width-only`: the measurement alone, no localization runs).

use smlm_core::Localization;
use smlm_pipeline::eval::match_locs;
use smlm_pipeline::psf_width::{resolve_psf_width, DEFAULT_FWHM_NM, FWHM_PER_SIGMA};
use smlm_pipeline::LocalizeConfig;
use smlm_validate::width_movies::{random_movie, RandomMovie};

/// What one cell is run with besides its layout, width and pixel size.
struct Options {
    background_e: f64,
    width_only: bool,
}

fn main() {
    let mut only: Option<Vec<String>> = None;
    let mut o = Options {
        background_e: 20.0,
        width_only: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--width-only" => o.width_only = true,
            "--background" => match args.next().and_then(|v| v.parse().ok()) {
                Some(b) => o.background_e = b,
                None => {
                    eprintln!("error: --background needs a number (e⁻/px)");
                    std::process::exit(2);
                }
            },
            _ => only = Some(a.split(',').map(str::to_owned).collect()),
        }
    }
    println!("layout,fwhm_nm,pixel_nm,emitters,measured_fwhm_nm,error_pct,spots,rounds,recall_auto,recall_true,recall_ratio,note");
    for layout in ["isolated", "1/um2"] {
        for fwhm in [200.0, 300.0, 430.0, 600.0] {
            for pixel in [70.0, 100.0, 160.0] {
                let key = format!("{layout}:{fwhm}x{pixel}");
                if only
                    .as_ref()
                    .is_some_and(|o| !o.iter().any(|k| key.contains(k.as_str())))
                {
                    continue;
                }
                match cell(layout, fwhm, pixel, &o) {
                    Ok(row) => println!("{row}"),
                    Err(e) => println!("{layout},{fwhm},{pixel},,,,,,,,,error: {e}"),
                }
            }
        }
    }
}

fn cell(layout: &str, fwhm: f64, pixel: f64, o: &Options) -> Result<String, String> {
    let dense = layout != "isolated";
    let mut m = random_movie(&RandomMovie {
        side_px: (12_000.0 / pixel).round() as usize,
        frames: if dense { smlm_pipeline::EDGE_SIGMA_FRAMES } else { 40 },
        pixel_size_nm: pixel,
        fwhm_nm: fwhm,
        density_um2: dense.then_some(1.0),
        photons: (1000.0, 3000.0),
        background: (o.background_e, o.background_e),
        seed: (fwhm as u64) * 1000 + pixel as u64,
    })?;
    let base = |fwhm_nm: f64| {
        let s_px = fwhm_nm / FWHM_PER_SIGMA / pixel;
        LocalizeConfig {
            pixel_size_nm: pixel,
            psf_sigma_nm: s_px * pixel,
            roi_half_size: LocalizeConfig::auto_roi_half_size(s_px),
            threads: 2,
            ..LocalizeConfig::default()
        }
    };
    let (src, roi, truth) = (&mut m.source, &m.cam, &m.truth);
    let r = resolve_psf_width(src, roi, &base(DEFAULT_FWHM_NM), None, false).map_err(|e| e.to_string())?;
    let mut run = |cfg: LocalizeConfig, edge: Option<f64>| -> Result<f64, String> {
        let mut locs: Vec<Localization> = Vec::new();
        smlm_pipeline::localize_with_edge_sigma(src, roi, &cfg, Some(edge), &mut locs, |_, _| {})
            .map_err(|e| e.to_string())?;
        Ok(match_locs(truth, &locs, 250.0).1.recall())
    };
    let (mf, spots, rounds) = match r.measured {
        Some(w) => (w.sigma_px * pixel * FWHM_PER_SIGMA, w.spots, w.rounds),
        None => (f64::NAN, 0, 0),
    };
    let (auto, given) = if o.width_only {
        (f64::NAN, f64::NAN)
    } else {
        let true_cfg = base(fwhm);
        let true_sigma = true_cfg.psf_sigma_px();
        (run(r.cfg.clone(), r.edge_sigma_px)?, run(true_cfg, Some(true_sigma))?)
    };
    Ok(format!(
        "{layout},{fwhm},{pixel},{},{mf:.1},{:.2},{spots},{rounds},{auto:.4},{given:.4},{:.4},{}",
        truth.len(),
        100.0 * (mf - fwhm) / fwhm,
        auto / given,
        r.warnings.join(" | ").replace(',', ";")
    ))
}
