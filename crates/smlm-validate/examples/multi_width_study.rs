//! Multi-emitter fits with the PSF width measured, never given (issue 22 §2):
//! `smlm localize --multi-emitter` as a user runs it, against the same run
//! given the true width, and given a width 16 % narrow (what single fits of
//! the pairs measured before: extra emitters that only explain a width
//! error must not pass).
//! - **pairs**: emitters in pairs 4 px apart on a diagonal (100 nm pixels,
//!   σ 97.7 nm = FWHM 230 nm, 2 000 photons on 20 e⁻/px), 4 000 emitters:
//!   rows per true emitter and the share of emitters with a row within 100 nm.
//! - **2/um2**: 2 emitters/µm² at random (σ 125 nm, 100 nm pixels, 1 000–
//!   5 000 photons, 20–50 e⁻/px, 64 frames of 128² px): Jaccard (250 nm), RMSE.
//!
//! `cargo run --release -p smlm-validate --features studies --example multi_width_study [-- pairs|2/um2]`

use smlm_core::Localization;
use smlm_pipeline::eval::{density_score, match_locs};
use smlm_pipeline::psf_width::{resolve_psf_width, DEFAULT_FWHM_NM, FWHM_PER_SIGMA};
use smlm_pipeline::{LocalizeConfig, MultiEmitter};
use smlm_validate::width_movies::{diagonal_pairs, random_movie, RandomMovie, WidthMovie};

fn main() {
    let only = std::env::args().nth(1);
    println!("case,sigma_true_nm,sigma_measured_nm,sigma_error_pct,spots,run,rows_per_emitter,within_100nm,jaccard_pct,recall,precision,rmse_nm");
    for case in ["pairs", "2/um2"] {
        if only.as_deref().is_some_and(|o| o != case) {
            continue;
        }
        let movie = if case == "pairs" {
            Ok(diagonal_pairs(500, 230.0 / FWHM_PER_SIGMA, 41))
        } else {
            random_movie(&RandomMovie {
                side_px: 128,
                frames: 64,
                pixel_size_nm: 100.0,
                fwhm_nm: 125.0 * FWHM_PER_SIGMA,
                density_um2: Some(2.0),
                photons: (1000.0, 5000.0),
                background: (20.0, 50.0),
                seed: 51,
            })
        };
        if let Err(e) = movie.and_then(|mut m| report(case, &mut m)) {
            println!("{case},error: {e}");
        }
    }
}

/// The run as `smlm localize --multi-emitter` makes it at σ `s_px`:
/// minimum distance 1 px, the ROI following the width (at most the joint
/// fits' largest).
fn multi_at(pixel_nm: f64, s_px: f64) -> LocalizeConfig {
    LocalizeConfig {
        pixel_size_nm: pixel_nm,
        psf_sigma_nm: s_px * pixel_nm,
        roi_half_size: LocalizeConfig::auto_roi_half_size(s_px).min(MultiEmitter::MAX_ROI_HALF),
        min_distance_px: 1,
        threads: 2,
        multi: Some(MultiEmitter::default()),
        ..LocalizeConfig::default()
    }
}

fn report(case: &str, m: &mut WidthMovie) -> Result<(), String> {
    let p = m.pixel_size_nm;
    let (src, roi, truth) = (&mut m.source, &m.cam, &m.truth);
    let r = resolve_psf_width(
        src,
        roi,
        &multi_at(p, DEFAULT_FWHM_NM / FWHM_PER_SIGMA / p),
        None,
        false,
    )
    .map_err(|e| e.to_string())?;
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    let measured_nm = r.edge_sigma_px.map_or(f64::NAN, |s| s * p);
    let spots = r.measured.map_or(0, |w| w.spots);
    let true_px = m.sigma_nm / p;
    // Given widths as `--psf-fwhm` gives them (checked against the movie).
    let mut given = |s_px: f64| {
        resolve_psf_width(src, roi, &multi_at(p, s_px), Some(s_px * p * FWHM_PER_SIGMA), false)
            .map(|r| r.cfg)
            .map_err(|e| e.to_string())
    };
    let (true_cfg, narrow_cfg) = (given(true_px)?, given(0.84 * true_px)?);
    let narrow = narrow_cfg.psf_sigma_px();
    for (run, cfg, edge) in [
        ("measured", r.cfg.clone(), r.edge_sigma_px),
        ("true", true_cfg, Some(true_px)),
        ("16% narrow", narrow_cfg, Some(narrow)),
    ] {
        let mut locs: Vec<Localization> = Vec::new();
        smlm_pipeline::localize_with_edge_sigma(src, roi, &cfg, Some(edge), &mut locs, |_, _| {})
            .map_err(|e| e.to_string())?;
        let s = density_score(truth, &locs, 250.0);
        let near = match_locs(truth, &locs, 100.0).1.recall();
        println!(
            "{case},{:.1},{measured_nm:.1},{:.2},{spots},{run},{:.4},{near:.4},{:.2},{:.4},{:.4},{:.2}",
            m.sigma_nm,
            100.0 * (measured_nm - m.sigma_nm) / m.sigma_nm,
            locs.len() as f64 / truth.len() as f64,
            s.jaccard_pct,
            s.recall,
            s.precision,
            s.rmse_nm
        );
    }
    Ok(())
}
