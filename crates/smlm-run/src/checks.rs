//! The run checks told as they are made: the camera model against the
//! background's noise, and the PSF width a run uses.

use crate::Events;
use anyhow::Result;
use smlm_pipeline::LocalizeConfig;

/// A run check's figure as a record value: counts as integers.
pub fn figure(key: &str, v: f64) -> smlm_io::record::Value {
    if key.ends_with("_pairs") {
        smlm_io::record::Value::Int(v as u64)
    } else {
        smlm_io::record::Value::Num(v)
    }
}

/// The background-noise check of a run ([`smlm_pipeline::run_checks`]) on
/// `src` at `cfg`'s PSF width, its warning (if any) told now.
pub fn check_noise(
    src: &mut dyn smlm_core::FrameSource,
    roi: &smlm_core::CameraRoi,
    cfg: &LocalizeConfig,
    ev: &mut dyn Events,
) -> Result<Option<smlm_pipeline::NoiseCheck>> {
    let noise = smlm_pipeline::noise_ratio(src, roi, cfg.psf_sigma_px(), cfg.threshold_snr)?;
    let c = smlm_pipeline::RunChecks {
        noise,
        ..Default::default()
    };
    if let Some(w) = c.noise_warning() {
        ev.warning(&w);
    }
    Ok(noise)
}

/// Tells the PSF width a run uses and where it came from, and any warning about it.
pub fn report_width(r: &smlm_pipeline::ResolvedWidth, ev: &mut dyn Events) {
    ev.say(&r.line());
    for w in &r.warnings {
        ev.warning(w);
    }
    for n in &r.notes {
        ev.note(n);
    }
}
