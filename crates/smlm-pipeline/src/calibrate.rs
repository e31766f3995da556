//! Calibration from image series (paper §2), one frame in memory at a time.

use crate::PipelineError;
use smlm_core::calibrate::{local_flat_field, BlemishRule, DarkCalibration, PixelStats};
use smlm_core::FrameSource;

/// Per-pixel offset (ADU) and variance (e⁻²) of a dark series, with dead or
/// stuck pixels (variance implausibly low, see
/// [`smlm_core::calibrate::dead_threshold_e2`]) and those of `rule` flagged
/// as blemishes. Series shorter than
/// [`MIN_DARK_FRAMES`](smlm_core::calibrate::MIN_DARK_FRAMES) work but are
/// noisy: see [`DarkCalibration::warnings`].
pub fn dark_series<S: FrameSource>(
    src: &mut S,
    gain_e_per_adu: f64,
    rule: BlemishRule,
    mut progress: impl FnMut(usize),
) -> Result<DarkCalibration, PipelineError> {
    if !(gain_e_per_adu > 0.0 && gain_e_per_adu.is_finite()) {
        return Err(PipelineError::Config(format!(
            "gain must be a positive number of e⁻ per ADU, got {gain_e_per_adu}"
        )));
    }
    if src.len() < 2 {
        return Err(PipelineError::Config(format!(
            "a dark series needs at least 2 frames to measure a variance, got {}",
            src.len()
        )));
    }
    let stats = accumulate(src, &mut progress)?;
    Ok(DarkCalibration::from_stats(&stats, gain_e_per_adu, rule))
}

/// The local flat field (eq. 1–2) of a smooth illumination series, given
/// the offset map (ADU) of the same region. Returns f, the number of pixels
/// without signal (set to 1), and the sensitivity variation (sd of f).
pub fn flat_series<S: FrameSource>(
    src: &mut S,
    offset_adu: &[f32],
    mut progress: impl FnMut(usize),
) -> Result<(Vec<f32>, usize, f64), PipelineError> {
    let (w, h) = (src.width(), src.height());
    if src.is_empty() {
        return Err(PipelineError::Config("the flat series has no frames".into()));
    }
    if offset_adu.len() != w * h {
        return Err(PipelineError::Config(
            "offset map does not match the flat series".into(),
        ));
    }
    let stats = accumulate(src, &mut progress)?;
    let (f, bad) = local_flat_field(&stats.mean(), offset_adu, w, h);
    let v: Vec<f64> = f.iter().map(|&x| x as f64).collect();
    let (_, sd) = smlm_core::stats::mean_sd(&v);
    Ok((f, bad, sd))
}

/// Per-pixel mean and variance over every frame of `src`, one frame in memory.
fn accumulate<S: FrameSource>(src: &mut S, progress: &mut impl FnMut(usize)) -> Result<PixelStats, PipelineError> {
    let mut stats = PixelStats::new(src.width(), src.height());
    let mut buf = vec![0.0f32; src.width() * src.height()];
    for i in 0..src.len() {
        if smlm_core::cancel::requested() {
            return Err(PipelineError::Interrupted);
        }
        src.read(i, &mut buf)
            .map_err(|e| PipelineError::Frame { index: i, err: e })?;
        finite(i, &buf)?;
        stats.push(&buf);
        progress(i + 1);
    }
    Ok(stats)
}

/// Calibration series must be clean: a NaN or Inf pixel would spread through
/// the flat-field filter or poison a pixel's offset.
fn finite(i: usize, frame: &[f32]) -> Result<(), PipelineError> {
    match frame.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(p) => Err(PipelineError::Config(format!(
            "frame {} has a non-finite value (NaN or Inf) at pixel {p}; calibration series must be camera data",
            i + 1
        ))),
    }
}
