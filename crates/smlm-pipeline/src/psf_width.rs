//! The PSF's width measured on the movie itself (`--psf-fwhm auto`): a real
//! PSF is never the one a user types, and a detection filter or fit start
//! far from it loses spots (detection at half the width finds ~30 % of
//! them). The width is the peak of the σ of free-σ fits of **isolated**
//! spots — trusted fits of full ROIs with no other candidate near enough for
//! its light to reach the ROI, and a χ² like their peers' — and of spots
//! with neighbours fitted together with them, σ shared
//! ([`crate::crowded_width`]) — of those whose χ² is as low as noise
//! allows ([`noise_limited`]) — in the frames [`edge_sigma_frames`] names
//! (so a `--follow` run measures on the same frames as a run on the
//! finished file). Detection and the fits are run
//! again at the width found until it no longer moves: a filter of the wrong
//! width finds and fits other spots than one of the right width.

use smlm_core::{CameraRoi, FrameSource, LocStatus, Localization};

use crate::crowded_width::{joint_sigmas, CorrectedFrame, WidthSample, Windows};
use crate::{edge_sigma_frames, edge_sigma_px, BackgroundMode, FrameWorker, LocalizeConfig, PipelineError};

/// At least this many spots make a measurement (fewer: the given
/// or the default width is used, with a warning).
pub const MIN_SPOTS: usize = 20;
/// A first round with fewer spots than [`MIN_SPOTS`] but at least
/// this many moves the width for a second round (no measurement yet).
const MIN_TO_MOVE: usize = 5;
/// A round stops reading frames once this many spots are in: the
/// median σ then scatters by ~0.5 % (σ of one fit ~6 % at 1 000 photons).
const ENOUGH_SPOTS: usize = 300;
/// The width has settled when a round moves it by less than this (relative).
const SETTLED: f64 = 0.01;
/// At most this many rounds of detection and fits.
const MAX_ROUNDS: usize = 6;
/// A given width farther than this (relative) from the measured one is warned about.
pub const DISAGREES: f64 = 0.15;
/// The width `auto` starts from (nm): the paper's simulation.
pub const DEFAULT_FWHM_NM: f64 = 230.0;
/// FWHM = this × σ for a Gaussian.
pub const FWHM_PER_SIGMA: f64 = 2.354_820_045;

/// The PSF's width measured on a movie.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WidthMeasurement {
    /// The peak σ (px) of the spots' fits ([`peak_of`]).
    pub sigma_px: f64,
    /// How many spots' σ the peak rests on.
    pub spots: usize,
    /// How many frames those were found in (the last round's).
    pub frames: usize,
    /// Rounds of detection and fits until the width settled.
    pub rounds: usize,
}

/// The width a run uses, and why.
#[derive(Debug, Clone)]
pub struct ResolvedWidth {
    /// The run's settings at that width (ROI half size too, where it is not given).
    pub cfg: LocalizeConfig,
    /// The measurement (None: too few spots, or not measured).
    pub measured: Option<WidthMeasurement>,
    /// Whether the run uses the measured width (`auto`), else the given one.
    pub from_measurement: bool,
    /// σ (px) of fits of spots the frame edge cuts: the measured width, else
    /// (too few spots) the median σ of every trusted full-ROI fit
    /// ([`edge_sigma_px`]); None: edge fits keep σ free (too few of those,
    /// or a model that fits its own width there).
    pub edge_sigma_px: Option<f64>,
    /// What a user should be told (each one line, without `warning: `).
    pub warnings: Vec<String>,
    /// What a user may want to know (without `note: `): a given width that
    /// could not be checked.
    pub notes: Vec<String>,
}

impl ResolvedWidth {
    /// The PSF FWHM (nm) the run uses.
    pub fn fwhm_nm(&self) -> f64 {
        self.cfg.psf_sigma_nm * FWHM_PER_SIGMA
    }

    /// The PSF σ (px) a resumed run must use again: the measured width the
    /// run took (None: a given or default width, which its options repeat).
    pub fn measured_sigma_px(&self) -> Option<f64> {
        (self.from_measurement && self.measured.is_some()).then(|| self.cfg.psf_sigma_px())
    }

    /// One line for the user: the width used and where it came from.
    pub fn line(&self) -> String {
        let mut l = format!("PSF FWHM {:.0} nm, {}", self.fwhm_nm(), self.source());
        if let (Some(m), false) = (self.measured, self.from_measurement) {
            l += &format!(
                " (measured {:.0} nm on {} spots)",
                m.sigma_px * self.cfg.pixel_size_nm * FWHM_PER_SIGMA,
                m.spots
            );
        }
        l
    }

    /// Where the width came from, for the run record and the summary line.
    pub fn source(&self) -> String {
        match (&self.measured, self.from_measurement) {
            (Some(m), true) => format!("measured on {} spots in {} frames", m.spots, m.frames),
            (_, false) => "given".into(),
            (None, true) => "the default (not measured)".into(),
        }
    }
}

/// `cfg` at PSF σ `sigma_px`, with the ROI half size following the width
/// unless it was given.
pub fn at_sigma(cfg: &LocalizeConfig, sigma_px: f64, roi_given: bool) -> LocalizeConfig {
    let mut c = cfg.clone();
    c.psf_sigma_nm = sigma_px * cfg.pixel_size_nm;
    if !roi_given {
        c.roi_half_size = LocalizeConfig::auto_roi_half_size(sigma_px);
        if c.multi.is_some() {
            c.roi_half_size = c.roi_half_size.min(crate::MultiEmitter::MAX_ROI_HALF);
        }
    }
    c
}

/// Measures the PSF's width (see the module's doc), starting from `cfg`'s
/// width. 2-D Gaussian fits on a constant background, one emitter per ROI,
/// whatever the run's own model (a 3-D PSF's width comes from its file).
/// `Ok(Err(why))`: no width could be measured, and why (for the warning):
/// too few spots, or a width that would not settle (in frames so
/// crowded that most spots that look isolated are two emitters, each
/// round's wider filter merges more of them).
pub fn measure_psf_width<S: FrameSource + ?Sized>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    roi_given: bool,
) -> Result<Result<WidthMeasurement, String>, PipelineError> {
    let (w, h, n) = (source.width(), source.height(), source.len());
    if n == 0 {
        return Ok(Err("the movie has no frames".into()));
    }
    let mut c = LocalizeConfig {
        multi: None,
        psf3d: None,
        background: BackgroundMode::Constant,
        // Failed fits are candidates too: neighbours of the spots measured.
        keep_failed: true,
        ..cfg.clone()
    };
    let mut buf = vec![0.0f32; w * h];
    let (mut de, mut ne) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let mut scratch = Windows::default();
    let mut locs = Vec::new();
    let mut widths = Vec::new();
    for round in 1..=MAX_ROUNDS {
        let mut worker = FrameWorker::new(cam, c.clone());
        let mut samples: Vec<WidthSample> = Vec::new();
        let mut sigmas: Vec<f64> = Vec::new();
        let mut frames = 0;
        for i in edge_sigma_frames(n) {
            if sigmas.len() >= ENOUGH_SPOTS {
                break;
            }
            source
                .read(i, &mut buf)
                .map_err(|err| PipelineError::Frame { index: i, err })?;
            locs.clear();
            worker.process(i, &buf, &mut locs);
            frames += 1;
            let p = c.pixel_size_nm;
            let alone: Vec<&Localization> = isolated(&locs, &c, w, h).collect();
            samples.extend(alone.iter().map(|l| WidthSample {
                sigma_px: l.sigma_nm / p,
                red_chi2: l.chi2 / l.dof as f64,
                dof: l.dof,
            }));
            cam.correct_and_noise(&buf, &mut de, &mut ne);
            let frame = CorrectedFrame {
                width: w,
                height: h,
                data_e: &de,
                noise_e2: &ne,
                cam,
            };
            let is_alone = |l: &Localization| alone.iter().any(|q| std::ptr::eq(*q, l));
            samples.extend(joint_sigmas(&locs, is_alone, &frame, &c, &mut scratch));
            sigmas = noise_limited(&samples);
        }
        let s0 = c.psf_sigma_px();
        let (s, spots) = if sigmas.is_empty() {
            (s0, 0)
        } else {
            peak_of(&mut sigmas)
        };
        // Too few to measure on, but enough to move a first guess far off
        // the PSF (a narrow filter finds few of its wide spots): try again
        // at their width.
        if round == 1 && (MIN_TO_MOVE..MIN_SPOTS).contains(&spots) {
            widths.push(s);
            c = at_sigma(&c, s, roi_given);
            continue;
        }
        if spots < MIN_SPOTS {
            return Ok(Err(if widths.is_empty() {
                format!("too few spots ({spots} in {frames} frames, fewer than {MIN_SPOTS}; isolated, or fitted with their neighbours)")
            } else {
                unsettled(&widths, c.pixel_size_nm, spots)
            }));
        }
        widths.push(s);
        if (s - s0).abs() < SETTLED * s0 {
            return Ok(Ok(WidthMeasurement {
                sigma_px: s,
                spots,
                frames,
                rounds: round,
            }));
        }
        if !(0.3..=12.0).contains(&s) {
            break;
        }
        c = at_sigma(&c, s, roi_given);
    }
    Ok(Err(unsettled(&widths, c.pixel_size_nm, usize::MAX)))
}

/// Why a measurement whose rounds gave `widths` (σ px) is not a width.
fn unsettled(widths: &[f64], p: f64, spots: usize) -> String {
    if let ([w], true) = (widths, spots < MIN_SPOTS) {
        return format!(
            "too few spots ({spots} at the {:.0} nm a first round found, fewer than {MIN_SPOTS})",
            w * p * FWHM_PER_SIGMA
        );
    }
    let list: Vec<String> = widths
        .iter()
        .map(|s| format!("{:.0}", s * p * FWHM_PER_SIGMA))
        .collect();
    format!(
        "the width measured on the spots did not settle ({} nm, round by round{}): the frames look too crowded for it",
        list.join(" → "),
        if spots < MIN_SPOTS {
            format!(", then {spots} spots")
        } else {
            String::new()
        }
    )
}

/// σ (px) of the spots whose fits fit as well as noise allows
/// ([`smlm_core::stats::fits_to_noise`] at the scale κ the best-fitting
/// tenth gives). Light the fit does not model — a neighbour never detected,
/// two emitters under one spot — raises χ² and the fitted width together,
/// and in crowded frames it is in most spots (docs/localize.md, "The PSF
/// width"); the per-frame cut of [`isolated`] and [`joint_sigmas`], relative
/// to the frame's median, lets it through where the median itself is raised.
fn noise_limited(samples: &[WidthSample]) -> Vec<f64> {
    let red: Vec<f64> = samples.iter().map(|s| s.red_chi2).collect();
    let dof: Vec<usize> = samples.iter().map(|s| s.dof).collect();
    let kappa = smlm_core::stats::noise_scale(&red, &dof);
    samples
        .iter()
        .filter(|s| smlm_core::stats::fits_to_noise(s.red_chi2, s.dof, kappa))
        .map(|s| s.sigma_px)
        .collect()
}

/// The fits in one frame's rows that are isolated: trusted, with
/// their ROI inside the frame, no other candidate within (ROI half size
/// plus 3σ + 1 px: its light would reach the ROI), and a reduced χ² within
/// 3 robust deviations of the frame's isolated fits' median (two emitters
/// fitted as one fit worse than their peers). Duplicates are one emitter
/// fitted twice: not neighbours.
fn isolated<'a>(
    locs: &'a [Localization],
    c: &LocalizeConfig,
    w: usize,
    h: usize,
) -> impl Iterator<Item = &'a Localization> + 'a {
    let p = c.pixel_size_nm;
    let half = c.roi_half_size as f64;
    let reach = half + 3.0 * c.psf_sigma_px() + 1.0;
    let inside = move |v: f64, size: usize| v >= half + 1.0 && v <= size as f64 - half - 1.0;
    let others: Vec<(f64, f64)> = locs
        .iter()
        .filter(|l| l.status != LocStatus::Duplicate && l.x_nm.is_finite() && l.y_nm.is_finite())
        .map(|l| (l.x_nm / p, l.y_nm / p))
        .collect();
    let lonely: Vec<&Localization> = locs
        .iter()
        .filter(|l| l.status == LocStatus::Ok && l.dof > 0)
        .filter(|l| inside(l.x_nm / p, w) && inside(l.y_nm / p, h))
        .filter(|l| {
            let (x, y) = (l.x_nm / p, l.y_nm / p);
            others
                .iter()
                .filter(|&&(ox, oy)| (ox - x).hypot(oy - y) < reach)
                .count()
                == 1
        })
        .collect();
    let red: Vec<f64> = lonely.iter().map(|l| l.chi2 / l.dof as f64).collect();
    let cut = smlm_core::stats::poor_fit_cut(&red);
    lonely.into_iter().filter(move |l| l.chi2 / l.dof as f64 <= cut)
}

/// Relative half width of the window around the peak of the σ values
/// whose median is the width: wider than the scatter of single emitters'
/// σ (a few per cent at 1 000 photons), narrower than the excess of two
/// emitters fitted as one (20–60 % at 1–2 σ apart).
const PEAK_WINDOW: f64 = 0.12;

/// The width as the peak of the spots' σ (px) and how many spots
/// it rests on. In crowded frames many spots that look isolated are two
/// emitters closer than 2σ (one maximum, one candidate; their fit is wide
/// and fits as well as a single's): the median drifts up with them (+28 %
/// at 1 emitter/µm² with a 430 nm PSF at 160 nm pixels), the peak of single
/// emitters does not. The peak: the half-sample mode (Bickel & Frühwirth
/// 2006), then the median of the values within ±[`PEAK_WINDOW`] of it until
/// it stays put. With no crowding this is the median of nearly all values.
fn peak_of(v: &mut [f64]) -> (f64, usize) {
    v.sort_by(f64::total_cmp);
    let mut lo = 0;
    let mut hi = v.len();
    while hi - lo > 3 {
        let k = (hi - lo).div_ceil(2);
        let (mut best, mut at) = (f64::INFINITY, lo);
        for i in lo..=hi - k {
            let r = v[i + k - 1] - v[i];
            if r < best {
                (best, at) = (r, i);
            }
        }
        (lo, hi) = (at, at + k);
    }
    let mut m = v[lo..hi].iter().sum::<f64>() / (hi - lo) as f64;
    let mut n = 0;
    for _ in 0..20 {
        let a = v.partition_point(|&x| x < m * (1.0 - PEAK_WINDOW));
        let b = v.partition_point(|&x| x <= m * (1.0 + PEAK_WINDOW));
        if b <= a {
            break;
        }
        n = b - a;
        let next = if n % 2 == 1 {
            v[a + n / 2]
        } else {
            0.5 * (v[a + n / 2 - 1] + v[a + n / 2])
        };
        if next == m {
            break;
        }
        m = next;
    }
    (m, n)
}

/// How a run chooses its PSF width: the options that bear on it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WidthRule {
    /// `--psf-fwhm` (nm); None: `auto`.
    pub given_fwhm_nm: Option<f64>,
    /// `--roi-half-size` was given (else it follows the width).
    pub roi_given: bool,
    /// `--edge-sigma` (px).
    pub edge_given: Option<f64>,
}

impl WidthRule {
    /// [`resolve_psf_width`] under this rule.
    pub fn resolve<S: FrameSource + ?Sized>(
        &self,
        source: &mut S,
        cam: &CameraRoi,
        cfg: &LocalizeConfig,
    ) -> Result<ResolvedWidth, PipelineError> {
        resolve_psf_width(source, cam, cfg, self.given_fwhm_nm, self.roi_given)
    }

    /// σ (px) of the edge fits: --edge-sigma, else the measurement's;
    /// None where edge fits keep σ free (`applies` false: not a 2-D
    /// Gaussian on a constant background).
    pub fn edge(&self, r: &ResolvedWidth, applies: bool) -> Option<f64> {
        if applies {
            self.edge_given.or(r.edge_sigma_px)
        } else {
            None
        }
    }
}

/// The width a 2-D run uses: measured (`given_fwhm_nm` None: `auto`), or
/// the given one, checked against the measurement. `cfg` is the run at the
/// given width or the paper's default; `roi_given`: --roi-half-size was given.
pub fn resolve_psf_width<S: FrameSource + ?Sized>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    given_fwhm_nm: Option<f64>,
    roi_given: bool,
) -> Result<ResolvedWidth, PipelineError> {
    let outcome = measure_psf_width(source, cam, cfg, roi_given)?;
    let measured = outcome.as_ref().ok().copied();
    let mut warnings = Vec::new();
    let mut notes = Vec::new();
    let p = cfg.pixel_size_nm;
    let fwhm = |s_px: f64| s_px * p * FWHM_PER_SIGMA;
    let cfg_out = match (&outcome, given_fwhm_nm) {
        (Ok(m), None) => at_sigma(cfg, m.sigma_px, roi_given),
        (Ok(m), Some(g)) => {
            if (fwhm(m.sigma_px) - g).abs() > DISAGREES * g {
                warnings.push(format!(
                    "--psf-fwhm {g} nm disagrees with the PSF FWHM measured on the movie, {:.0} nm ({} spots in {} frames): using the given {g} nm; `--psf-fwhm auto` (the default) uses the measured width",
                    fwhm(m.sigma_px),
                    m.spots,
                    m.frames
                ));
            }
            cfg.clone()
        }
        (Err(why), None) => {
            warnings.push(format!(
                "cannot measure the PSF width: {why}; using the default {:.0} nm: give --psf-fwhm (nm) if that is not the PSF",
                cfg.psf_sigma_nm * FWHM_PER_SIGMA,
            ));
            cfg.clone()
        }
        (Err(why), Some(g)) => {
            notes.push(format!(
                "the given --psf-fwhm {g} nm could not be checked against the movie: {why}"
            ));
            cfg.clone()
        }
    };
    let mut cfg_out = cfg_out;
    confirm_width(&mut cfg_out, measured);
    let edge = match measured {
        _ if !cfg_out.fixes_edge_sigma() => None,
        Some(m) => Some(m.sigma_px),
        None => edge_sigma_px(source, cam, &cfg_out)?,
    };
    Ok(ResolvedWidth {
        cfg: cfg_out,
        measured,
        from_measurement: given_fwhm_nm.is_none(),
        edge_sigma_px: edge,
        warnings,
        notes,
    })
}

/// A width within this (relative) of the measured one is confirmed by it.
pub const CONFIRMED: f64 = 0.03;

/// Tells `cfg`'s multi-emitter fits whether its σ is confirmed by the
/// movie's measured width (`measured`; None: not measured): where it is
/// not, added emitters must also beat a fit with the width free
/// ([`crate::MultiEmitter::test_width_error`]).
pub fn confirm_width(cfg: &mut LocalizeConfig, measured: Option<WidthMeasurement>) {
    let s = cfg.psf_sigma_px();
    if let Some(m) = cfg.multi.as_mut() {
        m.test_width_error = !measured.is_some_and(|w| (s - w.sigma_px).abs() <= CONFIRMED * w.sigma_px);
    }
}

/// One channel of a split-view movie as a movie of its own (the width of a
/// split view is measured on channel 1).
pub struct ChannelSource<'a, S: FrameSource + ?Sized> {
    pub inner: &'a mut S,
    pub view: smlm_core::SplitView,
    /// 0 or 1.
    pub channel: usize,
    buf: Vec<f32>,
}

impl<'a, S: FrameSource + ?Sized> ChannelSource<'a, S> {
    pub fn new(inner: &'a mut S, view: smlm_core::SplitView, channel: usize) -> Self {
        let n = inner.width() * inner.height();
        ChannelSource {
            inner,
            view,
            channel,
            buf: vec![0.0; n],
        }
    }
}

impl<S: FrameSource + ?Sized> FrameSource for ChannelSource<'_, S> {
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn width(&self) -> usize {
        self.view.width
    }
    fn height(&self) -> usize {
        self.view.height
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), smlm_core::FrameError> {
        self.inner.read(index, &mut self.buf)?;
        let w = self.inner.width();
        self.view.extract(self.channel, &self.buf, w, out);
        Ok(())
    }
}
