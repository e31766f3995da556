//! The run record of a localization (`<table stem>.yaml`): what was run,
//! on what, with which settings, and what it counted and measured.

use crate::camera::Origin;
use crate::checks::figure;
use crate::RunSpec;
use anyhow::Result;
use smlm_pipeline::LocalizeConfig;

/// The run record of a localization (`<table stem>.yaml`); `maps_hash`:
/// [`camera_maps_hash`] when the maps were read.
#[allow(clippy::too_many_arguments)]
pub fn run_record(
    a: &RunSpec,
    command: &str,
    cfg: &LocalizeConfig,
    (width, measured_before): (Option<&smlm_pipeline::ResolvedWidth>, bool),
    (pixel_size_from, origin): (&str, &Origin),
    (mode, unusable_px, maps_hash): (&str, usize, &str),
    roi: &smlm_core::CameraRoi,
    (w, h, n): (usize, usize, usize),
    (s, checks): (&smlm_pipeline::Summary, &smlm_pipeline::RunChecks),
) -> Result<smlm_io::Record> {
    use smlm_io::record::{hash_files, Value};
    let by_status = smlm_core::LocStatus::ALL
        .iter()
        .map(|st| (st.name().to_string(), Value::Int(s.count(*st) as u64)))
        .collect();
    let (x0, y0) = origin.px;
    let mut r = smlm_io::Record::new();
    r.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("command", command)
        .set("movie", a.movie.display().to_string())
        .set("table", a.out.display().to_string())
        .set("camera", a.camera.display().to_string())
        .set("camera_maps_hash", maps_hash)
        .set("correction", mode)
        .set("unusable_map_px", unusable_px)
        .set("roi_origin_px", format!("{x0},{y0}"))
        .set("roi_origin_from", origin.from.as_str())
        .set("Pixelsize", cfg.pixel_size_nm)
        .set("pixel_size_from", pixel_size_from)
        .set("Width", w)
        .set("Height", h)
        .set("Frames", n)
        .set(
            "psf",
            match &a.psf {
                Some(f) => Value::Map(vec![
                    (
                        "model".into(),
                        cfg.psf3d.as_ref().map_or("astigmatic", |m| m.name()).into(),
                    ),
                    ("file".into(), f.display().to_string().into()),
                    ("file_hash".into(), hash_files(std::slice::from_ref(f))?.into()),
                ]),
                None => {
                    let mut m = vec![
                        ("model".into(), "gauss2d".into()),
                        (
                            "fwhm_nm".into(),
                            Value::Num(cfg.psf_sigma_nm * smlm_pipeline::psf_width::FWHM_PER_SIGMA),
                        ),
                        (
                            "fwhm_from".into(),
                            match (width, measured_before) {
                                (Some(w), _) => w.source().into(),
                                (None, true) => "measured (by the partial run resumed)".into(),
                                (None, false) => "given".into(),
                            },
                        ),
                        ("fwhm_option".into(), a.psf_fwhm.to_string().into()),
                    ];
                    if let Some(x) = width.and_then(|w| w.measured) {
                        m.push((
                            "measured_fwhm_nm".into(),
                            Value::Num(x.sigma_px * cfg.pixel_size_nm * smlm_pipeline::psf_width::FWHM_PER_SIGMA),
                        ));
                        m.push(("measured_on_spots".into(), Value::Int(x.spots as u64)));
                        m.push(("measured_in_frames".into(), Value::Int(x.frames as u64)));
                    }
                    Value::Map(m)
                }
            },
        )
        .set("estimator", cfg.estimator.name())
        .set("background", cfg.background.name())
        .set(
            "options",
            Value::Map(vec![
                ("threshold_snr".into(), Value::Num(cfg.threshold_snr)),
                ("roi_half_size_px".into(), Value::Int(cfg.roi_half_size as u64)),
                (
                    "roi_from".into(),
                    match (a.roi_half_size, &cfg.psf3d) {
                        (Some(_), _) => "given (--roi-half-size)".into(),
                        (None, Some(m)) => LocalizeConfig::auto_roi_half_size_3d(m).1.into(),
                        (None, None) => "3σ of the PSF width".into(),
                    },
                ),
                ("min_distance_px".into(), Value::Int(cfg.min_distance_px as u64)),
                ("max_iterations".into(), Value::Int(u64::from(cfg.lm.max_iter))),
                ("threads".into(), Value::Int(cfg.threads as u64)),
                ("keep_failed".into(), Value::Bool(cfg.keep_failed)),
                ("multi_emitter".into(), Value::Bool(cfg.multi.is_some())),
                (
                    "max_emitters".into(),
                    Value::Int(cfg.multi.map_or(1, |m| m.max_emitters) as u64),
                ),
                (
                    "emitter_threshold".into(),
                    Value::Num(cfg.multi.map_or(f64::NAN, |m| m.keep_delta_cost)),
                ),
                (
                    "saturation_adu".into(),
                    Value::Num(if roi.saturation_adu.is_finite() {
                        roi.saturation_adu as f64
                    } else {
                        f64::NAN
                    }),
                ),
            ]),
        )
        .set("edge_sigma_px", Value::Num(s.edge_sigma_px.unwrap_or(f64::NAN)))
        .set("candidates", s.localizations)
        .set("localizations_written", s.written)
        .set("fits_by_status", Value::Map(by_status))
        .set(
            "checks",
            Value::Map(
                checks
                    .figures()
                    .into_iter()
                    .map(|(k, v)| (k.to_string(), figure(k, v)))
                    .collect(),
            ),
        )
        .set("seconds", s.seconds);
    Ok(r)
}
