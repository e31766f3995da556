//! The camera model checked on every run: a real movie's maps may come from
//! another camera, gain, exposure or temperature, or be rotated, and the fits
//! then weigh pixels wrongly without failing. Two figures say so:
//! - the median reduced cost of the trusted fits (χ²/dof for WLS, eq. 10;
//!   deviance/dof for the MLE): ~1 when the noise model (eq. 9) and the PSF
//!   describe the spots;
//! - the ratio of the observed temporal variance of background-only pixels
//!   to the model's σ²_RN + d (e⁻²), from differences of consecutive frames
//!   less their mean difference (slow changes of the background and its
//!   frame-to-frame level cancel): ~1 when the maps are this camera's.

use smlm_core::stats::LogHistogram;
use smlm_core::{CameraRoi, FrameSource};
use smlm_detect::{DetectConfig, DetectInput, Detector};

use crate::{edge_sigma_frames, PipelineError};

/// Outside this range (either figure) a run gets a warning.
pub const ACCEPTED: std::ops::RangeInclusive<f64> = 0.8..=1.25;
/// Pixels within this many PSF σ (+1 px) of a candidate of either frame of
/// a pair are not background: an emitter's light there is < 0.1 % of its peak.
const MASK_SIGMAS: f64 = 4.0;
/// A pixel's own ratio needs this many background pairs (fewer in a short
/// movie: half its pairs) before it can be told an outlier.
const MIN_PAIRS_PER_PIXEL: u32 = 8;
/// Pixels whose own ratio exceeds this many times the median pixel's are
/// left out (random-telegraph and hot pixels, cosmic rays: not the model's
/// business, and a few of them would dominate a sum).
const OUTLIER: f64 = 5.0;
/// At least this many pixel-pairs make a noise figure.
const MIN_SAMPLES: u64 = 1000;

/// The observed background noise against the camera model's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseCheck {
    /// Σ ½(d₁ − d₂ − Δ)² (Δ: the pair's mean difference) / Σ (σ²_RN + max(½(d₁ + d₂), 0)) over background pixels
    /// of consecutive frames (both e⁻²).
    pub ratio: f64,
    /// Pixel-pairs summed.
    pub samples: u64,
    /// Frame pairs read.
    pub pairs: usize,
}

impl NoiseCheck {
    /// Two checks as one (e.g. both channels of a split view): the ratios
    /// weighted by their samples.
    pub fn pooled(a: Option<NoiseCheck>, b: Option<NoiseCheck>) -> Option<NoiseCheck> {
        match (a, b) {
            (Some(a), Some(b)) => {
                let n = (a.samples + b.samples) as f64;
                Some(NoiseCheck {
                    ratio: (a.ratio * a.samples as f64 + b.ratio * b.samples as f64) / n,
                    samples: a.samples + b.samples,
                    pairs: a.pairs.max(b.pairs),
                })
            }
            (a, b) => a.or(b),
        }
    }
}

/// Measures [`NoiseCheck`] on pairs of consecutive frames (i, i+1) for i
/// in [`edge_sigma_frames`] (the frames the PSF width is measured on, so
/// that a `--follow` run checks what a run on the finished file checks).
/// Candidates are found by the run's detector (`psf_sigma_px`,
/// `threshold_snr`); blemish, saturated and non-finite pixels are left out.
/// None: too few background pixels (or frames) for a figure.
pub fn noise_ratio<S: FrameSource + ?Sized>(
    source: &mut S,
    cam: &CameraRoi,
    psf_sigma_px: f64,
    threshold_snr: f64,
) -> Result<Option<NoiseCheck>, PipelineError> {
    let (w, h, n) = (source.width(), source.height(), source.len());
    let np = w * h;
    if n < 2 || np == 0 || cam.width != w || cam.height != h {
        return Ok(None);
    }
    let mut det = Detector::new(DetectConfig {
        psf_sigma_px,
        threshold_snr,
        ..DetectConfig::default()
    });
    let mut raw = [vec![0.0f32; np], vec![0.0f32; np]];
    let mut d = [vec![0.0f32; np], vec![0.0f32; np]];
    let mut e2 = vec![0.0f32; np];
    let mut cands = Vec::new();
    let mut busy = vec![false; np];
    let mut obs = vec![0.0f64; np];
    let mut pred = vec![0.0f64; np];
    let mut cnt = vec![0u32; np];
    let r = MASK_SIGMAS * psf_sigma_px + 1.0;
    let ri = r.ceil() as isize;
    let mut pairs = 0;
    for i in edge_sigma_frames(n).filter(|&i| i + 1 < n) {
        busy.fill(false);
        for k in 0..2 {
            source
                .read(i + k, &mut raw[k])
                .map_err(|err| PipelineError::Frame { index: i + k, err })?;
            cam.correct_and_noise(&raw[k], &mut d[k], &mut e2);
            cands.clear();
            det.detect(
                &DetectInput {
                    width: w,
                    height: h,
                    d_e: &d[k],
                    noise_e2: &e2,
                    blemish_idx: &cam.blemish_idx,
                    blemish: &cam.blemish,
                    fill_var_e2: cam.median_var_e2,
                    min_noise_e2: cam.min_var_e2 + 1.0,
                },
                &mut cands,
            );
            for c in &cands {
                let (cx, cy) = (c.x_px - 0.5, c.y_px - 0.5);
                let (x0, y0) = (cx.round() as isize, cy.round() as isize);
                for y in (y0 - ri).max(0)..=(y0 + ri).min(h as isize - 1) {
                    for x in (x0 - ri).max(0)..=(x0 + ri).min(w as isize - 1) {
                        if (x as f64 - cx).hypot(y as f64 - cy) <= r {
                            busy[y as usize * w + x as usize] = true;
                        }
                    }
                }
            }
        }
        pairs += 1;
        let sat = cam.saturation_adu;
        let background = |p: usize| {
            let (r1, r2) = (raw[0][p], raw[1][p]);
            !(busy[p] || cam.blemish[p] || !(r1.is_finite() && r2.is_finite()) || r1 >= sat || r2 >= sat)
        };
        // The background's own change between the two frames (a light
        // source that flickers, bleaching) is not the camera's noise: the
        // differences' mean is taken out (1 degree of freedom of thousands
        // of pixels). Not a trend in the level: the level of one pixel is
        // itself noisy, and its noise differs between frames of different
        // backgrounds, so a fitted trend takes noise out with it (0.89 on a
        // movie of uniform backgrounds 10–100 e⁻ from frame to frame).
        let (mut n0, mut sv) = (0.0f64, 0.0);
        for p in (0..np).filter(|&p| background(p)) {
            n0 += 1.0;
            sv += (d[0][p] - d[1][p]) as f64;
        }
        let shift = sv / n0.max(1.0);
        for p in (0..np).filter(|&p| background(p)) {
            let (a, b) = (d[0][p] as f64, d[1][p] as f64);
            let r = a - b - shift;
            obs[p] += 0.5 * r * r;
            pred[p] += cam.var_e2[p] as f64 + (0.5 * (a + b)).max(0.0);
            cnt[p] += 1;
        }
    }
    let min_cnt = MIN_PAIRS_PER_PIXEL.min((pairs as u32).div_ceil(2)).max(1);
    let mut own: Vec<f64> = (0..np)
        .filter(|&p| cnt[p] >= min_cnt && pred[p] > 0.0)
        .map(|p| obs[p] / pred[p])
        .collect();
    if own.is_empty() {
        return Ok(None);
    }
    let m = own.len() / 2;
    let med = *own.select_nth_unstable_by(m, f64::total_cmp).1;
    let (mut so, mut sp, mut samples) = (0.0, 0.0, 0u64);
    for p in 0..np {
        if cnt[p] >= min_cnt && pred[p] > 0.0 && obs[p] / pred[p] <= OUTLIER * med {
            so += obs[p];
            sp += pred[p];
            samples += cnt[p] as u64;
        }
    }
    if samples < MIN_SAMPLES || sp <= 0.0 {
        return Ok(None);
    }
    Ok(Some(NoiseCheck {
        ratio: so / sp,
        samples,
        pairs,
    }))
}

/// The two figures of a run, and what they say.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunChecks {
    /// Median reduced cost of the trusted fits (None: no trusted fit).
    pub chi2_per_dof: Option<f64>,
    pub noise: Option<NoiseCheck>,
    /// The fits are MLE (the cost is a deviance), else WLS (χ²).
    pub mle: bool,
}

impl RunChecks {
    pub fn new(fits: &LogHistogram, noise: Option<NoiseCheck>, mle: bool) -> Self {
        RunChecks {
            chi2_per_dof: fits.median(),
            noise,
            mle,
        }
    }

    /// The cost's name: "χ²/dof" or "deviance/dof".
    pub fn cost_name(&self) -> &'static str {
        if self.mle {
            "deviance/dof"
        } else {
            "χ²/dof"
        }
    }

    /// For the summary line, e.g. "χ²/dof 1.01, background noise 0.98× the camera model's".
    pub fn line(&self) -> String {
        let c = match self.chi2_per_dof {
            Some(c) => format!("median {} {c:.2}", self.cost_name()),
            None => format!("median {} -", self.cost_name()),
        };
        match self.noise {
            Some(n) => format!("{c}, background noise {:.2}× the camera model's", n.ratio),
            None => format!("{c}, background noise not measured"),
        }
    }

    /// The warning (without `warning: `) when the background noise is
    /// outside [`ACCEPTED`], naming what usually causes it.
    pub fn noise_warning(&self) -> Option<String> {
        let n = self.noise.filter(|n| !ACCEPTED.contains(&n.ratio))?;
        Some(format!(
            "the background varies {:.2}× as much as the camera model predicts (σ²_RN + d, on {} pixel-pairs of {} frame pairs; ~1 expected): are the maps from this camera, at this gain, exposure and temperature, and in this orientation (not transposed or flipped)? is the gain (e⁻/ADU) right?{}",
            n.ratio,
            n.samples,
            n.pairs,
            if n.ratio > 1.0 {
                " (an EMCCD's gain register doubles the variance)"
            } else {
                ""
            }
        ))
    }

    /// The warning when the fits' median reduced cost is outside [`ACCEPTED`].
    pub fn cost_warning(&self) -> Option<String> {
        let c = self.chi2_per_dof.filter(|c| !ACCEPTED.contains(c))?;
        let why = if self.noise_warning().is_some() {
            "the camera model (see the background noise above)"
        } else if c > 1.0 {
            "a PSF the model does not describe (width, shape, a 3-D PSF fitted in 2-D), a background that is not flat (try --background plane), overlapping spots (try --multi-emitter), or the camera model"
        } else {
            "the camera model (maps that overstate the noise, a wrong gain) or a PSF width far off"
        };
        Some(format!(
            "the fits' median {} is {c:.2} (~1 expected when the model describes the data): check {why}",
            self.cost_name()
        ))
    }

    /// Both warnings, in that order.
    pub fn warnings(&self) -> Vec<String> {
        self.noise_warning().into_iter().chain(self.cost_warning()).collect()
    }

    /// The figures as (key, value) pairs for a run record or a summary
    /// (NaN: not measured; the last two are counts).
    pub fn figures(&self) -> [(&'static str, f64); 4] {
        let nan = f64::NAN;
        [
            (
                if self.mle {
                    "median_deviance_per_dof"
                } else {
                    "median_chi2_per_dof"
                },
                self.chi2_per_dof.unwrap_or(nan),
            ),
            ("background_noise_ratio", self.noise.map_or(nan, |n| n.ratio)),
            ("noise_pixel_pairs", self.noise.map_or(0.0, |n| n.samples as f64)),
            ("noise_frame_pairs", self.noise.map_or(0.0, |n| n.pairs as f64)),
        ]
    }
}
