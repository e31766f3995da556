//! The PSF width measured where spots crowd (issue 22 §1–2), on the movies
//! of `smlm_validate::width_movies` at a small size (release mode: ~10 s).

use smlm_core::Localization;
use smlm_pipeline::eval::match_locs;
use smlm_pipeline::psf_width::{resolve_psf_width, DEFAULT_FWHM_NM, FWHM_PER_SIGMA};
use smlm_pipeline::{LocalizeConfig, MultiEmitter};
use smlm_validate::width_movies::{diagonal_pairs, random_movie, RandomMovie};

/// `smlm localize --multi-emitter` at σ `s_px` (100 nm pixels).
fn multi_at(s_px: f64) -> LocalizeConfig {
    LocalizeConfig {
        pixel_size_nm: 100.0,
        psf_sigma_nm: s_px * 100.0,
        roi_half_size: LocalizeConfig::auto_roi_half_size(s_px).min(MultiEmitter::MAX_ROI_HALF),
        min_distance_px: 1,
        threads: 2,
        multi: Some(MultiEmitter::default()),
        ..LocalizeConfig::default()
    }
}

/// Every emitter has a neighbour 4 px away: no spot is isolated, single
/// fits measure σ 16 % narrow, and multi-emitter fits at that width split
/// each emitter into 2–3. Measured inside joint fits, the width is within
/// 3 % (the scatter of a peak of ~300 fits is ~0.5 %), and the multi-emitter
/// run writes one row per emitter (0.98–1.02; 800 emitters: ±0.5 % is 3
/// standard errors of a spurious-row rate of 1 %), ≥ 98 % within 100 nm.
/// Given that narrow width, the width is not confirmed, and extra emitters
/// must beat a fit with σ free: ≤ 1.25 rows per emitter (2.6 without).
#[test]
fn pairs_4_px_apart_measure_the_width_and_are_not_split() {
    let sigma_nm = 230.0 / FWHM_PER_SIGMA;
    let mut m = diagonal_pairs(100, sigma_nm, 7);
    let (src, roi, truth) = (&mut m.source, &m.cam, &m.truth);
    let r = resolve_psf_width(
        src,
        roi,
        &multi_at(DEFAULT_FWHM_NM / FWHM_PER_SIGMA / 100.0),
        None,
        false,
    )
    .unwrap();
    let w = r.measured.expect("a width measured on spots with neighbours");
    let err = w.sigma_px * 100.0 / sigma_nm - 1.0;
    assert!(err.abs() < 0.03, "σ {:.1} nm vs {sigma_nm:.1} nm", w.sigma_px * 100.0);
    assert!(!r.cfg.multi.unwrap().test_width_error, "a measured width is confirmed");
    let narrow = 0.84 * sigma_nm / 100.0;
    let given = resolve_psf_width(
        src,
        roi,
        &multi_at(narrow),
        Some(narrow * 100.0 * FWHM_PER_SIGMA),
        false,
    )
    .unwrap();
    let mut run = |cfg: &LocalizeConfig, edge: f64| {
        let mut locs: Vec<Localization> = Vec::new();
        smlm_pipeline::localize_with_edge_sigma(src, roi, cfg, Some(Some(edge)), &mut locs, |_, _| {}).unwrap();
        let near = match_locs(truth, &locs, 100.0).1.recall();
        (locs.len() as f64 / truth.len() as f64, near)
    };
    let (rows, near) = run(&r.cfg, w.sigma_px);
    assert!((0.98..=1.02).contains(&rows), "{rows} rows per emitter");
    assert!(near >= 0.98, "{near} of emitters with a row within 100 nm");
    assert!(
        given.cfg.multi.unwrap().test_width_error,
        "a width 16 % off is not confirmed"
    );
    assert!(!given.warnings.is_empty(), "a given width 16 % off is warned about");
    let (rows, _) = run(&given.cfg, narrow);
    assert!(rows <= 1.25, "{rows} rows per emitter at a width 16 % narrow");
}

/// The FWHM (nm) `auto` measures on a 12 µm square movie of a 600 nm PSF at
/// 1 emitter/µm², 64 frames, 1 000–3 000 photons on `background_e` e⁻/px.
fn wide_psf_measured(pixel_size_nm: f64, background_e: f64, seed: u64) -> f64 {
    let mut m = random_movie(&RandomMovie {
        side_px: (12_000.0 / pixel_size_nm).round() as usize,
        frames: 64,
        pixel_size_nm,
        fwhm_nm: 600.0,
        density_um2: Some(1.0),
        photons: (1000.0, 3000.0),
        background: (background_e, background_e),
        seed,
    })
    .unwrap();
    let s0 = DEFAULT_FWHM_NM / FWHM_PER_SIGMA / pixel_size_nm;
    let cfg = LocalizeConfig {
        pixel_size_nm,
        psf_sigma_nm: s0 * pixel_size_nm,
        roi_half_size: LocalizeConfig::auto_roi_half_size(s0),
        threads: 2,
        ..LocalizeConfig::default()
    };
    let r = resolve_psf_width(&mut m.source, &m.cam, &cfg, None, false).unwrap();
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    r.fwhm_nm()
}

/// A 600 nm PSF at 1 emitter/µm² (100 nm pixels): no spot is isolated by
/// the 2.5-FWHM reach of its light (before: "too few isolated spots", and
/// the default 230 nm). Joint fits measure it within 3 %.
#[test]
fn a_wide_psf_in_crowded_frames_is_measured() {
    let fwhm = wide_psf_measured(100.0, 20.0, 600_100);
    assert!((fwhm / 600.0 - 1.0).abs() < 0.03, "FWHM {fwhm:.0} nm");
}

/// The same PSF on 160 nm pixels over 5 e⁻/px: most spots carry light
/// their fits do not model (median χ²/dof ~3), which widens them; only the
/// fits whose χ² is as low as noise allows measure the width (within 3 %;
/// all fits' peak: +5.8 %).
#[test]
fn fits_with_unmodelled_light_do_not_measure_the_width() {
    let fwhm = wide_psf_measured(160.0, 5.0, 17);
    assert!((fwhm / 600.0 - 1.0).abs() < 0.03, "FWHM {fwhm:.0} nm");
}
