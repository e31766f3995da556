//! A localization run's settings ([`LocalizeConfig`]: the PSF, detection,
//! the fit and its estimator, the background model, joint fits, threads),
//! checked before any work.

use crate::error::PipelineError;
use crate::multi::MultiEmitter;
use crate::psf3d::Psf3d;
use smlm_fit::{EstimatorKind, LmConfig};

/// Largest minimum distance between candidates (px) a run accepts.
pub const MAX_MIN_DISTANCE_PX: usize = 100;

/// `v` as a message shows it: plain where that is short, else in
/// exponent form (`{}` of 1e-308 is 310 characters).
fn short(v: f64) -> String {
    if v == 0.0 || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// The most worker threads a run takes: more is a typo (`--threads 40000`
/// cannot be spawned; each worker holds its own frame buffers).
pub const MAX_THREADS: usize = 1024;

/// How the background under an emitter is modelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BackgroundMode {
    /// A constant b per ROI (the paper's model).
    #[default]
    Constant,
    /// A tilted plane b + bₓ·x + b_y·y per ROI: two more fit parameters,
    /// for background gradients (cell edges, uneven illumination).
    Plane,
    /// Each pixel's background from the median of its values over the
    /// frames within ±`half_window` of the frame (static structure under
    /// blinking emitters, as PYME and ThunderSTORM do); detection runs on
    /// the frame minus it and the fit puts the emitter on top of it, with
    /// the median's own noise in the weights.
    Temporal { half_window: usize },
}

impl BackgroundMode {
    pub fn name(&self) -> String {
        match self {
            BackgroundMode::Constant => "constant".into(),
            BackgroundMode::Plane => "plane".into(),
            BackgroundMode::Temporal { half_window } => format!("temporal:{half_window}"),
        }
    }
}

/// Localization settings (defaults: the paper's conditions).
#[derive(Debug, Clone)]
pub struct LocalizeConfig {
    /// Camera pixel size in the sample (nm).
    pub pixel_size_nm: f64,
    /// Expected PSF σ (nm): detection filter and fit start value.
    pub psf_sigma_nm: f64,
    /// Fit ROI half size (px): ROIs are (2h+1)², clipped at the edges.
    pub roi_half_size: usize,
    /// Detection SNR threshold.
    pub threshold_snr: f64,
    /// Minimum separation of candidates (px).
    pub min_distance_px: usize,
    pub estimator: EstimatorKind,
    pub lm: LmConfig,
    /// Worker threads (≥ 1).
    pub threads: usize,
    /// Write every fit, failed ones too (with NaN errors); by default only
    /// trusted fits ([`LocStatus::trusted`]) reach the sink and the others
    /// are counted by status in the [`Summary`].
    pub keep_failed: bool,
    pub background: BackgroundMode,
    /// A 3-D PSF (the astigmatic Gaussian or a spline): fits give z (nm)
    /// too; σ comes from z. None: 2-D.
    pub psf3d: Option<Psf3d>,
    /// Multi-emitter fitting ([`crate::multi`]): candidates whose ROIs
    /// overlap are fitted jointly. None: one emitter per ROI.
    pub multi: Option<MultiEmitter>,
}

impl Default for LocalizeConfig {
    fn default() -> Self {
        LocalizeConfig {
            pixel_size_nm: 70.0,
            psf_sigma_nm: 230.0 / 2.354_820_045,
            roi_half_size: 5,
            threshold_snr: 5.0,
            min_distance_px: 3,
            estimator: EstimatorKind::default(),
            lm: LmConfig::default(),
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            keep_failed: false,
            background: BackgroundMode::Constant,
            psf3d: None,
            multi: None,
        }
    }
}

impl LocalizeConfig {
    pub fn validate(&self) -> Result<(), PipelineError> {
        let bad = |m: String| Err(PipelineError::Config(m));
        if !(self.pixel_size_nm > 0.0 && self.pixel_size_nm.is_finite()) {
            return bad(format!(
                "pixel size must be a positive number of nm, got {}",
                self.pixel_size_nm
            ));
        }
        if !(self.psf_sigma_nm > 0.0 && self.psf_sigma_nm.is_finite()) {
            return bad(format!(
                "the PSF FWHM must be a positive number of nm, got {}",
                self.psf_sigma_nm * 2.354_820_045
            ));
        }
        let s = self.psf_sigma_px();
        if !(0.3..=12.0).contains(&s) {
            return bad(format!(
                "the PSF would be {s:.3} px wide (σ = FWHM/2.355 over the pixel size); expected 0.3–12 px: check --pixel-size and --psf-fwhm{}",
                if self.pixel_size_nm < 1.0 {
                    format!(
                        " (both are in nm: a pixel size of {} nm looks like µm, {} nm?)",
                        short(self.pixel_size_nm),
                        short(self.pixel_size_nm * 1000.0)
                    )
                } else {
                    String::new()
                }
            ));
        }
        let max = smlm_fit::gauss2d::MAX_SIDE / 2 - 1;
        if self.roi_half_size < 1 || self.roi_half_size > max {
            return bad(format!(
                "ROI half size must be 1 to {max} px, got {}",
                self.roi_half_size
            ));
        }
        if !(self.threshold_snr > 0.0) {
            return bad(format!("threshold must be a positive SNR, got {}", self.threshold_snr));
        }
        if !(1..=MAX_THREADS).contains(&self.threads) {
            return bad(format!(
                "threads must be 1 to {MAX_THREADS} (each worker holds its own frame buffers), got {}",
                self.threads
            ));
        }
        if let BackgroundMode::Temporal { half_window } = self.background {
            if !(1..=1000).contains(&half_window) {
                return bad(format!(
                    "the temporal background's half window must be 1 to 1000 frames, got {half_window}"
                ));
            }
        }
        if self.psf3d.is_some() && self.background != BackgroundMode::Constant {
            return bad("a 3-D PSF is fitted with a constant background only, so far".into());
        }
        if self.min_distance_px > MAX_MIN_DISTANCE_PX {
            return bad(format!(
                "the minimum distance must be at most {MAX_MIN_DISTANCE_PX} px, got {}",
                self.min_distance_px
            ));
        }
        if let Some(m) = &self.multi {
            m.validate().map_err(PipelineError::Config)?;
            if self.background != BackgroundMode::Constant {
                return bad(format!(
                    "multi-emitter fitting needs the constant background, not {}",
                    self.background.name()
                ));
            }
            if self.psf3d.is_some() {
                return bad("multi-emitter fitting is 2-D only, so far (no 3-D PSF)".into());
            }
            if self.roi_half_size > MultiEmitter::MAX_ROI_HALF {
                return bad(format!(
                    "multi-emitter fitting needs an ROI half size of at most {} px (joint boxes of up to {} px), got {}",
                    MultiEmitter::MAX_ROI_HALF,
                    smlm_fit::gauss2d::MAX_SIDE,
                    self.roi_half_size
                ));
            }
        }
        if self.lm.max_iter == 0 {
            return bad("the iteration cap must be at least 1 (every fit would fail)".into());
        }
        Ok(())
    }

    pub fn psf_sigma_px(&self) -> f64 {
        self.psf_sigma_nm / self.pixel_size_nm
    }

    /// Whether candidates near the frame edge are fitted with σ fixed at the
    /// movie's measured PSF width ([`edge_sigma_px`]): a 2-D Gaussian on a
    /// constant background (a 3-D PSF fits its own model there; a temporal
    /// or plane background keeps σ free).
    pub fn fixes_edge_sigma(&self) -> bool {
        self.background == BackgroundMode::Constant && self.psf3d.is_none()
    }

    /// The default fit ROI half size (px) for a PSF of σ `sigma_px`: ⌈3σ⌉
    /// (at least 2), which holds > 99 % of the spot's photons. 5 (11×11) at
    /// the paper's 70 nm pixels; 3 (7×7) at 100 nm, where 11×11 ROIs held
    /// neighbours 4 px away and their one-emitter fits merged.
    pub fn auto_roi_half_size(sigma_px: f64) -> usize {
        let max = smlm_fit::gauss2d::MAX_SIDE / 2 - 1;
        ((3.0 * sigma_px).ceil() as usize).clamp(2, max)
    }

    /// The default fit ROI half size (px) of a 3-D PSF and what set it (the
    /// run record's `roi_from`): the least of
    /// - *light*: ⌈3σ⌉ of its widest spot over the calibrated z range;
    /// - *crowding*: the in-focus spot's 2-D window ([`Self::auto_roi_half_size`]
    ///   of its narrowest width) + 1 px. A window that holds a defocused
    ///   spot's every photon is 49×49 px for a spot 8 px wide; at 30
    ///   emitters per 256² px frame it holds neighbours, and the background
    ///   of its many pixels outweighs the faint wings it gains (on
    ///   docs/calibrate-psf.md's example half sizes 5–7 gave the best x, y,
    ///   z and recall, 24 the worst, at a tenth of the speed);
    /// - *spline extent*: the spline's half extent − 3 px: a defocused
    ///   emitter sits up to ~2 px from its candidate pixel, and ROI pixels
    ///   beyond the spline's extent are modelled dark (a ROI as wide as the
    ///   spline made z 1.7–1.9× its CRLB on a 10⁴-photon bead, 1.1× at 3
    ///   px less).
    pub fn auto_roi_half_size_3d(psf: &Psf3d) -> (usize, &'static str) {
        let light = Self::auto_roi_half_size(psf.max_sigma_px());
        let crowding = Self::auto_roi_half_size(psf.narrowest_sigma_px()) + 1;
        let extent = psf.half_extent_px().map(|e| e.saturating_sub(3).max(2));
        let mut best = (light, "light: 3σ of the widest spot over the calibrated z range");
        if crowding < best.0 {
            best = (crowding, "crowding: the in-focus spot's 2-D window + 1 px");
        }
        if let Some(e) = extent {
            if e < best.0 {
                best = (e, "the spline's extent less 3 px");
            }
        }
        best
    }
}
