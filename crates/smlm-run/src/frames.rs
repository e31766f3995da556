//! A run over frames the caller holds (a numpy array, frames in memory, a
//! TIFF it opened) with the rows handed back instead of written: the
//! camera's region, the PSF width, the noise check, the localization and
//! the run checks of [`crate::localize`] — the Python package's
//! `smlm.localize`. A chunk of a longer movie (`smlm.dask`) takes the
//! widths measured once on the whole movie ([`measure_width`]).

use crate::camera::camera_roi;
use crate::checks::{check_noise, report_width};
use crate::config::localize_config;
use crate::movie::FileOrigin;
use crate::{Events, RunSpec};
use anyhow::{bail, Result};
use smlm_core::{Camera, FrameError, FrameSource, Localization};
use smlm_io::CameraToml;
use smlm_pipeline::psf_width::{at_sigma, WidthRule};
use smlm_pipeline::{LocalizeConfig, ResolvedWidth, RunChecks, Summary};

/// The camera of frames held in memory, and what their samples imply.
#[derive(Clone, Copy)]
pub struct Held<'a> {
    pub camera: &'a Camera,
    pub toml: &'a CameraToml,
    /// The saturation level the samples' type implies (ADU; None: floats).
    pub saturation_adu: Option<f32>,
    /// The sensor origin a TIFF's metadata gives.
    pub file_origin: Option<FileOrigin>,
}

/// How much of a movie the frames are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Part {
    /// The whole movie: its width and edge σ are measured on it, its camera
    /// model checked against its background.
    Whole,
    /// A chunk of a longer movie, with the whole movie's PSF σ (px; None:
    /// the spec's width as given) and edge-fit σ (px; None: free).
    Chunk {
        psf_sigma_px: Option<f64>,
        edge_sigma_px: Option<f64>,
    },
}

/// What a held run did.
pub struct HeldRun {
    pub summary: Summary,
    /// The settings the frames were fitted with (the PSF width resolved).
    pub cfg: LocalizeConfig,
    /// The PSF width measured on the frames (a whole movie in 2-D).
    pub width: Option<ResolvedWidth>,
    /// The run checks (a whole movie).
    pub checks: Option<RunChecks>,
    /// Frame width, height (px) and frames.
    pub size: (usize, usize, usize),
}

/// The options that choose a run's PSF width.
pub fn width_rule(a: &RunSpec) -> WidthRule {
    WidthRule {
        given_fwhm_nm: a.psf_fwhm.given_nm(),
        roi_given: a.roi_half_size.is_some(),
        edge_given: a.edge_sigma,
    }
}

/// Localizes the frames of `src` (`part` of a movie) with `a`'s options at
/// `pixel_size_nm`, their rows into `out`; warnings, notes and progress to
/// `ev`. The spec's movie, camera and output paths are not used.
pub fn localize_frames(
    a: &RunSpec,
    src: &mut dyn FrameSource,
    held: Held,
    pixel_size_nm: f64,
    part: Part,
    out: &mut Vec<Localization>,
    ev: &mut dyn Events,
) -> Result<HeldRun> {
    let mut cfg = localize_config(a, pixel_size_nm)?;
    let rule = width_rule(a);
    if let Part::Chunk {
        psf_sigma_px: Some(s), ..
    } = part
    {
        cfg = at_sigma(&cfg, s, rule.roi_given);
    }
    let (w, h, n) = (src.width(), src.height(), src.len());
    if n == 0 {
        bail!("the movie has no frames");
    }
    let (_, roi, _) = camera_roi(
        held.camera.clone(),
        held.toml,
        (w, h),
        (a.roi_origin, held.file_origin),
        a.uncorrected,
        held.saturation_adu,
        "movie",
        ev,
    )?;
    let mut width = None;
    let edge = match part {
        Part::Chunk { edge_sigma_px, .. } => Some(edge_sigma_px),
        Part::Whole if cfg.psf3d.is_some() => None,
        Part::Whole => {
            let r = rule.resolve(&mut *src, &roi, &cfg)?;
            report_width(&r, ev);
            cfg = r.cfg.clone();
            let e = rule.edge(&r, cfg.fixes_edge_sigma());
            width = Some(r);
            Some(e)
        }
    };
    // The camera model against the background's noise: a chunk's movie
    // is checked as a whole, not piece by piece.
    let noise = match part {
        Part::Whole => check_noise(&mut *src, &roi, &cfg, ev)?,
        Part::Chunk { .. } => None,
    };
    ev.begin(n, 0);
    let s = smlm_pipeline::localize_with_edge_sigma(&mut &mut *src, &roi, &cfg, edge, out, |f, l| ev.frames(f, n, l));
    ev.end();
    let s = s?;
    let checks = (part == Part::Whole)
        .then(|| RunChecks::new(&s.chi2_per_dof, noise, cfg.estimator == smlm_fit::EstimatorKind::Mle));
    if let Some(w) = checks.as_ref().and_then(|c| c.cost_warning()) {
        ev.warning(&w);
    }
    Ok(HeldRun {
        summary: s,
        cfg,
        width,
        checks,
        size: (w, h, n),
    })
}

/// Frames `j·n/k` of a movie of `n` frames (the ones the width and edge σ
/// are measured on, [`smlm_pipeline::edge_sigma_frames`]), held in memory.
pub struct Sampled {
    n: usize,
    w: usize,
    h: usize,
    frames: Vec<(usize, Vec<f32>)>,
}

impl FrameSource for Sampled {
    fn len(&self) -> usize {
        self.n
    }
    fn width(&self) -> usize {
        self.w
    }
    fn height(&self) -> usize {
        self.h
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        match self.frames.iter().find(|f| f.0 == index) {
            Some(f) if f.1.len() == out.len() => {
                out.copy_from_slice(&f.1);
                Ok(())
            }
            _ => Err(FrameError::OutOfRange { index, len: self.n }),
        }
    }
}

/// The PSF's width of a movie of `n_frames` frames, from `sample` (its
/// frames [`smlm_pipeline::edge_sigma_frames`]`(n_frames)`, in that
/// order), as a whole-movie run measures it: (σ px of edge fits or None,
/// σ px of the run's PSF where measured or None). Its warnings go to `ev`.
pub fn measure_width(
    a: &RunSpec,
    sample: &mut dyn FrameSource,
    n_frames: usize,
    held: Held,
    pixel_size_nm: f64,
    ev: &mut dyn Events,
) -> Result<(Option<f64>, Option<f64>)> {
    let cfg = localize_config(a, pixel_size_nm)?;
    let idx: Vec<usize> = smlm_pipeline::edge_sigma_frames(n_frames).collect();
    let (w, h) = (sample.width(), sample.height());
    if sample.len() != idx.len() {
        bail!("the sample has {} frames; expected {}", sample.len(), idx.len());
    }
    let mut frames = Vec::with_capacity(idx.len());
    for (j, &i) in idx.iter().enumerate() {
        let mut f = vec![0.0f32; w * h];
        sample.read(j, &mut f)?;
        frames.push((i, f));
    }
    let (_, roi, _) = camera_roi(
        held.camera.clone(),
        held.toml,
        (w, h),
        (a.roi_origin, None),
        a.uncorrected,
        held.saturation_adu,
        "movie",
        ev,
    )?;
    if cfg.psf3d.is_some() {
        return Ok((None, None));
    }
    let mut s = Sampled {
        n: n_frames,
        w,
        h,
        frames,
    };
    let rule = width_rule(a);
    let r = rule.resolve(&mut s, &roi, &cfg)?;
    for msg in &r.warnings {
        ev.warning(msg);
    }
    Ok((rule.edge(&r, r.cfg.fixes_edge_sigma()), r.measured_sigma_px()))
}
