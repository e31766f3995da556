//! Streaming, parallel localization: `threads` workers each take the next
//! frame from the source (under a lock), decode it into their own buffer,
//! correct it (eq. 3), estimate its noise (eq. 9), detect and fit; the calling
//! thread pushes results into the sink in frame order. The result queue is
//! bounded, so memory stays flat for any movie length.

use std::collections::BTreeMap;

use crossbeam_channel::bounded;
use smlm_core::{CameraError, CameraRoi, FrameError, FrameSource, LocSink, LocStatus, Localization};
use smlm_detect::{Candidate, DetectConfig, Detector};
use smlm_fit::{
    fit_within, Astig3d, Estimator, EstimatorKind, FitBatch, FitOutput, Gauss2d, Gauss2dFixedSigma, Gauss2dPlane,
    LaneModel, LmConfig, Mle, PsfModel, Roi, Spline3d, Wls,
};

use crate::multi::{MultiEmitter, MultiFitter, Neighbour};
use crate::psf3d::Psf3d;
use crate::roi_store::{localization, RoiMeta, RoiStore};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PipelineError {
    /// (`err` is not a `source`: its text is already in the message, and a
    /// source would be printed twice by error chains.)
    #[error("reading frame {}: {err}", index + 1)]
    Frame { index: usize, err: FrameError },
    #[error("writing localizations: {0}")]
    Sink(String),
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error("{0}")]
    Config(String),
    #[error("interrupted")]
    Interrupted,
}

/// Largest minimum distance between candidates (px) a run accepts.
pub const MAX_MIN_DISTANCE_PX: usize = 100;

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
                    format!(" (both are in nm: a pixel size of {} nm looks like µm, {} nm?)", self.pixel_size_nm, self.pixel_size_nm * 1000.0)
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
        if self.threads == 0 {
            return bad("threads must be at least 1".into());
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

/// CPU seconds per stage, summed over threads.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    /// Decoding frames (reader thread).
    pub read: f64,
    /// Correction (eq. 3) and noise (eq. 9).
    pub correct: f64,
    pub detect: f64,
    pub fit: f64,
    /// Pushing into the sink (writer, on the calling thread).
    pub write: f64,
}

impl Summary {
    /// Fits of status `s`.
    pub fn count(&self, s: LocStatus) -> usize {
        self.by_status[s.code() as usize]
    }

    /// The untrusted fits by reason, e.g. "12 at_bound, 3 left_roi" (empty if none).
    pub fn dropped_by_reason(&self) -> String {
        LocStatus::ALL
            .iter()
            .filter(|s| !s.trusted() && self.count(**s) > 0)
            .map(|s| format!("{} {}", self.count(*s), s.name()))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl StageTimes {
    fn add(&mut self, o: &StageTimes) {
        self.read += o.read;
        self.correct += o.correct;
        self.detect += o.detect;
        self.fit += o.fit;
        self.write += o.write;
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default)]
pub struct Summary {
    pub frames: usize,
    /// Candidates fitted.
    pub localizations: usize,
    /// Fits that can be trusted ([`LocStatus::trusted`]).
    pub converged: usize,
    /// Rows written to the sink (the trusted fits, or every fit with
    /// [`LocalizeConfig::keep_failed`]).
    pub written: usize,
    /// Fits by status, indexed by [`LocStatus::code`].
    pub by_status: [usize; LocStatus::ALL.len()],
    /// σ (px) that fits within [`EDGE_PX`] of the frame edge were given
    /// (None: σ was free there).
    pub edge_sigma_px: Option<f64>,
    /// Reduced cost (χ²/dof for WLS, deviance/dof for the MLE) of the
    /// trusted fits: ~1 where the camera model and the PSF describe the data.
    pub chi2_per_dof: smlm_core::stats::LogHistogram,
    /// Wall-clock seconds.
    pub seconds: f64,
    pub stages: StageTimes,
}

/// Per-thread state: buffers, detector and model, reused for every frame.
pub struct FrameWorker<'a> {
    cam: &'a CameraRoi,
    cfg: LocalizeConfig,
    detector: Detector,
    /// The run's 5-parameter model (2-D Gaussian or a 3-D PSF) and its
    /// batch of full-size ROIs.
    psf: Psf5,
    /// The model with a tilted-plane background (`BackgroundMode::Plane`).
    plane: Option<Gauss2dPlane>,
    /// The model for candidates within [`EDGE_PX`] of the frame edge: σ
    /// fixed at the movie's measured PSF width (see [`edge_sigma_px`]).
    edge: Option<Gauss2dFixedSigma>,
    /// Joint fits of overlapping candidates (`cfg.multi`).
    multi: Option<MultiFitter>,
    /// Rings of corrected rows (e⁻) and their noise (e⁻²): only the rows in
    /// use are held, so they stay in cache for any frame size.
    d: Vec<f32>,
    noise: Vec<f32>,
    ring_rows: usize,
    cands: Vec<Candidate>,
    /// Multi-emitter: the frame less every fit (e⁻) and its peaks.
    resid: Vec<f32>,
    peaks: Vec<Candidate>,
    /// The fit ROIs of this frame's candidates, copied out as they are found.
    rois: RoiStore,
    /// Frames whose tables are not complete yet (at most the one just
    /// detected and the one before), in frame order.
    pending: std::collections::VecDeque<Pending>,
    /// The fits in the batch, by job id: frame, candidate index, candidate
    /// and ROI (for the table row).
    jobs: Vec<Option<Job>>,
    /// Blemish pixels' own values while detection sees them filled.
    saved: Vec<(f32, f32)>,
    /// Time spent per stage by this worker.
    pub times: StageTimes,
}

impl<'a> FrameWorker<'a> {
    pub fn new(cam: &'a CameraRoi, cfg: LocalizeConfig) -> Self {
        let s = cfg.psf_sigma_px();
        FrameWorker {
            cam,
            detector: Detector::new(DetectConfig {
                psf_sigma_px: s,
                threshold_snr: cfg.threshold_snr,
                min_distance_px: cfg.min_distance_px,
                ..DetectConfig::default()
            }),
            psf: Psf5::new(&cfg),
            plane: (cfg.background == BackgroundMode::Plane).then(|| Gauss2dPlane::new(s)),
            multi: cfg.multi.map(|m| MultiFitter::new(m, s, cfg.threshold_snr, s)),
            cfg,
            edge: None,
            d: Vec::new(),
            noise: Vec::new(),
            ring_rows: 1,
            cands: Vec::new(),
            resid: Vec::new(),
            peaks: Vec::new(),
            rois: RoiStore::default(),
            saved: Vec::new(),
            pending: Default::default(),
            jobs: Vec::new(),
            times: StageTimes::default(),
        }
    }

    /// Fits candidates within [`EDGE_PX`] of the frame edge with σ fixed at
    /// `sigma_px` (the PSF's width measured on full ROIs, [`edge_sigma_px`]),
    /// or free (None, the default). 2-D only: a 3-D PSF fits its own model
    /// there too.
    pub fn set_edge_sigma(&mut self, sigma_px: Option<f64>) {
        let two_d = matches!(self.psf, Psf5::Gauss2d(_));
        self.edge = sigma_px.filter(|_| two_d).map(Gauss2dFixedSigma::new);
        if let (Some(m), Some(s)) = (self.multi.as_mut(), sigma_px) {
            m.set_sigma_px(s);
        }
    }

    /// Localizes one raw frame (ADU) into `out` (after the tables of any
    /// frames still in flight from [`feed`](Self::feed)).
    pub fn process(&mut self, frame: usize, raw_adu: &[f32], out: &mut Vec<Localization>) {
        self.process_one(frame, Raw::F32(raw_adu), out);
    }

    /// [`process`](Self::process) for a uint16 frame's own counts (ADU).
    pub fn process_u16(&mut self, frame: usize, raw_adu: &[u16], out: &mut Vec<Localization>) {
        self.process_one(frame, Raw::U16(raw_adu), out);
    }

    fn process_one(&mut self, frame: usize, raw: Raw, out: &mut Vec<Localization>) {
        let mut got = |_: usize, locs: Vec<Localization>| out.extend(locs);
        self.feed_raw(frame, raw, None, &mut got);
        self.finish(&mut got);
    }

    /// Localizes one raw frame (ADU) of a stream of frames; `done(frame,
    /// table)` gets each frame's table once it is complete: this frame's,
    /// or the frame before's (the batched fits of a frame finish while the
    /// next is detected). Call [`finish`](Self::finish) after the last frame.
    pub fn feed(&mut self, frame: usize, raw_adu: &[f32], done: &mut impl FnMut(usize, Vec<Localization>)) {
        self.feed_raw(frame, Raw::F32(raw_adu), None, done);
    }

    /// [`feed`](Self::feed) for a uint16 frame's own counts (ADU).
    pub fn feed_u16(&mut self, frame: usize, raw_adu: &[u16], done: &mut impl FnMut(usize, Vec<Localization>)) {
        self.feed_raw(frame, Raw::U16(raw_adu), None, done);
    }

    /// [`feed`](Self::feed) on top of a known per-pixel background `bg_e`
    /// (e⁻/px, e.g. [`crate::background`]'s temporal median) whose estimate
    /// has variance `bg_var_e2` (e⁻²): detection sees the frame minus it, and
    /// the fit models the emitter plus a constant on top of it.
    pub fn feed_on_background(
        &mut self,
        frame: usize,
        raw_adu: &[f32],
        bg_e: &[f32],
        bg_var_e2: &[f32],
        done: &mut impl FnMut(usize, Vec<Localization>),
    ) {
        let n = self.cam.width * self.cam.height;
        assert!(
            bg_e.len() == n && bg_var_e2.len() == n,
            "background of the frame's size"
        );
        self.feed_raw(frame, Raw::F32(raw_adu), Some((bg_e, bg_var_e2)), done);
    }

    /// Completes the fits still in flight and hands over their tables.
    pub fn finish(&mut self, done: &mut impl FnMut(usize, Vec<Localization>)) {
        let t = std::time::Instant::now();
        match self.cfg.estimator {
            EstimatorKind::Wls => self.fit_until::<Wls>(None),
            EstimatorKind::Mle => self.fit_until::<Mle>(None),
        }
        self.times.fit += t.elapsed().as_secs_f64();
        self.emit(done);
    }

    fn feed_raw(&mut self, frame: usize, raw: Raw, bg: Background, done: &mut impl FnMut(usize, Vec<Localization>)) {
        let t1 = std::time::Instant::now();
        let cam = self.cam;
        // The frame is corrected (eq. 3, 9) a few rows ahead of the DoG into
        // rings of rows, blemish pixels are filled for detection as soon as
        // their neighbours are corrected, and each candidate's fit ROI is
        // copied out (with the blemishes' own values) as soon as it is found.
        let (mut correct_s, bad) = self.detect_streamed(raw, bg, &cam.blemish, &cam.blemish_idx);
        let mut own: Option<(Vec<bool>, Vec<usize>)> = None;
        if let (Some(bad), Raw::F32(raw_adu)) = (bad, raw) {
            if bad > 0 {
                // NaN/Inf pixels of this frame are blemishes for detection too
                // (rare: detect again, with a mask built for this frame).
                let mask = cam
                    .blemish
                    .iter()
                    .zip(raw_adu)
                    .map(|(&b, r)| b || !r.is_finite())
                    .collect::<Vec<bool>>();
                let idx = mask
                    .iter()
                    .enumerate()
                    .filter(|(_, &b)| b)
                    .map(|(i, _)| i)
                    .collect::<Vec<usize>>();
                correct_s += self.detect_streamed(raw, bg, &mask, &idx).0;
                own = Some((mask, idx));
            }
        }
        let (blemish, blemish_idx) = match &own {
            Some((m, i)) => (&m[..], &i[..]),
            None => (&cam.blemish[..], &cam.blemish_idx[..]),
        };
        let ctx = FrameCtx {
            raw,
            bg,
            blemish,
            blemish_idx,
        };
        let t2 = std::time::Instant::now();
        match self.cfg.estimator {
            EstimatorKind::Wls => self.fit_all::<Wls>(frame, &ctx),
            EstimatorKind::Mle => self.fit_all::<Mle>(frame, &ctx),
        }
        let t3 = std::time::Instant::now();
        self.emit(done);
        // Correction ran inside detection, a few rows at a time.
        self.times.correct += correct_s;
        self.times.detect += (t2 - t1).as_secs_f64() - correct_s;
        self.times.fit += (t3 - t2).as_secs_f64();
    }

    /// Streamed detection of the frame `raw` with these blemishes; fills
    /// `cands` and `rois`. Returns the seconds spent correcting and the
    /// NaN/Inf pixels met (None where the raw type has none).
    fn detect_streamed(
        &mut self,
        raw: Raw,
        bg: Background,
        blemish: &[bool],
        blemish_idx: &[usize],
    ) -> (f64, Option<usize>) {
        let (w, h) = (self.cam.width, self.cam.height);
        // The ring also holds the rows corrected ahead of the filter's need.
        // Multi-emitter fits look at the whole frame again (its residual).
        self.ring_rows = if self.multi.is_some() {
            h.max(1)
        } else {
            (self.detector.source_ring_rows(self.cfg.roi_half_size) + AHEAD_ROWS).min(h.max(1))
        };
        self.d.resize(self.ring_rows * w, 0.0);
        self.noise.resize(self.ring_rows * w, 0.0);
        self.cands.clear();
        self.rois.clear();
        self.saved.clear();
        let mut src = Streamed {
            bg,
            cam: self.cam,
            raw,
            d: &mut self.d,
            noise: &mut self.noise,
            ring: smlm_detect::Ring::new(self.ring_rows),
            corrected: 0,
            blemish,
            blemish_idx,
            next_blemish: 0,
            saved: &mut self.saved,
            rois: &mut self.rois,
            roi_half: self.cfg.roi_half_size,
            non_finite: 0,
            seconds: 0.0,
        };
        self.detector
            .detect_rows(w, h, self.cam.min_var_e2 + 1.0, &mut src, &mut self.cands);
        let bad = matches!(raw, Raw::F32(_)).then_some(src.non_finite);
        (src.seconds, bad)
    }

    /// Fits every candidate of the frame into a table in candidate order:
    /// full-size ROIs eight at a time in SIMD lanes ([`FitBatch`], the same
    /// results as one by one), ROIs clipped by the frame edge one by one.
    /// Fits of this frame may stay in the batch; those of earlier frames are
    /// finished before this returns (a frame is at most one frame late).
    fn fit_all<E: Estimator>(&mut self, frame: usize, ctx: &FrameCtx) {
        let n = self.cands.len();
        debug_assert_eq!(self.rois.meta.len(), n);
        self.pending.push_back(Pending {
            frame,
            locs: vec![Localization::default(); n],
            left: n,
        });
        let p = self.cfg.pixel_size_nm;
        // Multi-emitter: groups of overlapping candidates fitted jointly
        // first (the added emitters' rows follow the candidates' rows).
        let mut grouped = Vec::new();
        let mut joint: Vec<(Vec<usize>, Vec<Localization>)> = Vec::new();
        if let Some(mf) = self.multi.as_mut() {
            grouped.resize(n, false);
            let max = self.cfg.multi.map_or(1, |m| m.max_emitters);
            let link = crate::multi::LINK_SIGMA * mf.sigma_px();
            let gmax = max.min(crate::multi::GROUP_CANDIDATES);
            for g in crate::multi::groups(&self.rois.meta, &self.cands, gmax, link) {
                let Some((rows, extra)) = mf.fit_group::<E>(
                    frame,
                    &g,
                    &self.cands,
                    &self.rois,
                    &[],
                    &[],
                    0.0,
                    false,
                    &self.cfg.lm,
                    p,
                ) else {
                    continue;
                };
                let f = self.pending.back_mut().expect("this frame is pending");
                for &(k, l) in &rows {
                    f.locs[k] = l;
                    f.left -= 1;
                    grouped[k] = true;
                }
                joint.push((g, extra));
            }
        }
        for k in 0..n {
            if grouped.get(k).copied().unwrap_or(false) {
                continue;
            }
            let (c, m) = (self.cands[k], self.rois.meta[k]);
            if let Some(plane) = self.plane.as_mut() {
                // Seven parameters: fitted one by one (no batched evaluation yet).
                let roi = self.rois.roi(k);
                let start = plane.start(&roi, c.x_px - m.c0 as f64, c.y_px - m.r0 as f64);
                let o = fit_within::<_, E, 7>(plane, &roi, start, &self.cfg.lm, m.bounds());
                let f = self.pending.back_mut().expect("this frame is pending");
                let bg = Gauss2dPlane::background_at(&o.theta, m.w, m.h, o.theta[0], o.theta[1]);
                f.locs[k] = localization(p, frame, &c, &m, &o, bg);
                f.left -= 1;
                continue;
            }
            if let Some(edge) = self
                .edge
                .as_mut()
                .filter(|_| near_edge(&c, self.cam.width, self.cam.height))
            {
                let roi = self.rois.roi(k);
                let start = edge.start(&roi, c.x_px - m.c0 as f64, c.y_px - m.r0 as f64);
                let o = with_sigma(
                    &fit_within::<_, E, 4>(edge, &roi, start, &self.cfg.lm, m.bounds()),
                    edge.sigma_px(),
                );
                let f = self.pending.back_mut().expect("this frame is pending");
                f.locs[k] = localization(p, frame, &c, &m, &o, o.theta[3] + m.bg_shift);
                f.left -= 1;
                continue;
            }
            let job = Job { frame, k, c, m };
            let mut fits = InFlight {
                jobs: &mut self.jobs,
                pending: &mut self.pending,
                lm: &self.cfg.lm,
                pixel_size_nm: p,
            };
            with_psf5!(&mut self.psf, b => b.fit::<E>(&mut fits, job, self.rois.roi(k)));
        }
        if self.multi.is_some() {
            // This frame's single fits finish now, while its ROIs are here.
            self.fit_until::<E>(None);
            self.refit_jointly::<E>(frame, joint, &grouped, ctx);
        } else {
            self.fit_until::<E>(Some(frame));
        }
    }

    /// Multi-emitter, once a frame's first fits are done: every group
    /// (its candidates and the rows of the emitters its residual added), every
    /// single fit whose ROI overlaps another's, and every other single fit
    /// that fits poorly (its cost more than [`crate::multi::SINGLE_COST_SD`]
    /// standard deviations above its degrees of freedom, or a failed fit:
    /// it may hide a second emitter within the detector's minimum
    /// distance) is fitted again, in turn, with the light of every other
    /// trusted fit of the frame (at its latest values) held fixed in its
    /// box, [`crate::multi::REFIT_PASSES`] times over the frame (as
    /// 3D-DAOSTORM iterates): a group cut from a dense cluster no longer
    /// pulls its emitters toward neighbours it does not model, and an
    /// emitter added in one group is a neighbour, not a new emitter, for
    /// the next. A poor single fit keeps its single fit unless an emitter
    /// from the residual paid for itself; isolated good fits are not touched.
    fn refit_jointly<E: Estimator>(
        &mut self,
        frame: usize,
        mut joint: Vec<(Vec<usize>, Vec<Localization>)>,
        grouped: &[bool],
        ctx: &FrameCtx,
    ) {
        let Some(mf) = self.multi.as_mut() else { return };
        let Some(f) = self.pending.back_mut().filter(|f| f.frame == frame) else {
            return;
        };
        let p = self.cfg.pixel_size_nm;
        // The candidates' rows (more come from the frame's residual).
        let n0 = f.locs.len();
        let mut n = n0;
        // The single fits refitted, and the rows of the poor ones, kept unless
        // their refit adds an emitter or their neighbours' light matters.
        let mut kept: Vec<(usize, Localization)> = Vec::new();
        // Groups and poor single fits are always refitted; good crowded single
        // fits only where their neighbours' light matters.
        let mut min_chi2 = vec![0.0; joint.len()];
        for (k, c) in crate::multi::crowded(&self.rois.meta).into_iter().enumerate() {
            if grouped[k] {
                continue;
            }
            let poor = crate::multi::worth_a_second_look(&f.locs[k]);
            if c {
                min_chi2.push(if poor { 0.0 } else { crate::multi::NEIGHBOUR_MIN_CHI2 });
                joint.push((vec![k], Vec::new()));
            } else if poor {
                kept.push((joint.len(), f.locs[k]));
                min_chi2.push(0.0);
                joint.push((vec![k], Vec::new()));
            }
        }
        let emitter = |l: &Localization| {
            (l.status.trusted() && l.photons.is_finite()).then_some((l.x_nm / p, l.y_nm / p, l.photons))
        };
        let mut member = vec![usize::MAX; n];
        for (gi, (g, _)) in joint.iter().enumerate() {
            for &k in g {
                member[k] = gi;
            }
        }
        let mut boxes: Vec<[f64; 4]> = joint
            .iter()
            .map(|(g, _)| crate::multi::unit_box(&self.rois.meta, g))
            .collect();
        // Which units hold a candidate found in the frame's residual.
        let mut born = vec![false; joint.len()];
        let reach = crate::multi::NEIGHBOUR_REACH_SIGMA * mf.sigma_px() + 1.0;
        let near = |boxes: &[[f64; 4]], a: usize, b: usize| {
            let (u, v) = (boxes[a], boxes[b]);
            u[0] < v[2] + reach && v[0] < u[2] + reach && u[1] < v[3] + reach && v[1] < u[3] + reach
        };
        let emitters_of = |locs: &[Localization], (g, extra): &(Vec<usize>, Vec<Localization>)| -> Vec<Neighbour> {
            g.iter()
                .map(|&k| &locs[k])
                .chain(extra)
                .map(|l| (l.x_nm / p, l.y_nm / p, l.photons))
                .collect()
        };
        let same = |a: &[Neighbour], b: &[Neighbour]| {
            let tol = crate::multi::UNCHANGED_PX;
            a.len() == b.len()
                && a.iter().zip(b).all(|(u, v)| {
                    (u.0 - v.0).abs() <= tol && (u.1 - v.1).abs() <= tol && (u.2 - v.2).abs() <= tol * u.2.abs()
                        || (u.2.is_nan() && v.2.is_nan())
                })
        };
        // Whether a unit's emitters changed in the last pass (the first fits: all new).
        let mut changed = vec![true; joint.len()];
        // Whether its last fit had neighbours' light that matters in its box.
        let mut lit = vec![false; joint.len()];
        let mut nb = Vec::new();
        let mut pass = 0;
        loop {
            let mut now = vec![false; joint.len()];
            for gi in 0..joint.len() {
                if joint[gi].0.is_empty() {
                    continue;
                }
                let due = pass == 0
                    || (0..joint.len()).any(|gj| gj != gi && (changed[gj] || now[gj]) && near(&boxes, gi, gj));
                if !due {
                    continue;
                }
                nb.clear();
                nb.extend((0..n).filter(|&k| member[k] != gi).filter_map(|k| emitter(&f.locs[k])));
                for (gj, (_, extra)) in joint.iter().enumerate() {
                    if gj != gi {
                        nb.extend(extra.iter().filter_map(emitter));
                    }
                }
                let (g, starts) = (&joint[gi].0, &joint[gi].1);
                let Some((rows, extra)) = mf.fit_group::<E>(
                    frame,
                    g,
                    &self.cands,
                    &self.rois,
                    &nb,
                    starts,
                    min_chi2[gi],
                    born[gi],
                    &self.cfg.lm,
                    p,
                ) else {
                    continue;
                };
                lit[gi] = mf.neighbour_chi2() >= crate::multi::NEIGHBOUR_MIN_CHI2;
                let before = emitters_of(&f.locs, &joint[gi]);
                for (k, l) in rows {
                    f.locs[k] = l;
                }
                joint[gi].1 = extra;
                now[gi] = !same(&before, &emitters_of(&f.locs, &joint[gi]));
            }
            // An added emitter belongs to the unit with the nearest
            // candidate: fitted there, next pass, jointly with it rather
            // than as its fixed neighbour.
            for u in 0..joint.len() {
                let mut k = 0;
                while k < joint[u].1.len() {
                    let l = joint[u].1[k];
                    let (x, y) = (l.x_nm / p, l.y_nm / p);
                    let d = |v: usize| {
                        joint[v]
                            .0
                            .iter()
                            .map(|&c| (self.cands[c].x_px - x).hypot(self.cands[c].y_px - y))
                            .fold(f64::INFINITY, f64::min)
                    };
                    let best = (0..joint.len()).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap_or(u);
                    if best != u && d(best) < d(u) {
                        joint[u].1.remove(k);
                        joint[best].1.push(l);
                        (now[u], now[best]) = (true, true);
                    } else {
                        k += 1;
                    }
                }
            }
            // Two fits of one emitter (candidates closer than the detector
            // could tell apart, in different units) each hold the other's
            // light fixed and share it: the weaker goes now (as at the end
            // of the frame, `mark_duplicates`), not as a neighbour any more,
            // and the units of both are fitted again.
            let mut found = false;
            if pass + 1 < crate::multi::MAX_REFIT_PASSES {
                // The candidates' rows, then every unit's added emitters.
                let mut all: Vec<Localization> = f.locs[..n].to_vec();
                let mut origin: Vec<(usize, usize)> = Vec::new();
                for (u, (_, extra)) in joint.iter().enumerate() {
                    for (q, l) in extra.iter().enumerate() {
                        all.push(*l);
                        origin.push((u, q));
                    }
                }
                let pairs = mark_duplicates(&mut all, p);
                let unit_of = |member: &[usize], i: usize| if i < n { member[i] } else { origin[i - n].0 };
                let mut gone: Vec<(usize, usize)> = Vec::new();
                for (loser, winner) in pairs {
                    let (u, uw) = (unit_of(&member, loser), unit_of(&member, winner));
                    if (loser >= n || winner >= n) && u == uw {
                        // Emitters of one joint fit: its own test kept both.
                        continue;
                    }
                    found = true;
                    if loser >= n {
                        // An added emitter: it leaves its unit.
                        gone.push(origin[loser - n]);
                        now[u] = true;
                    } else if u != usize::MAX {
                        if joint[u].0.len() == 1 && !joint[u].1.is_empty() {
                            // Its unit's added emitters go with the winner.
                            if uw == usize::MAX || uw == u {
                                continue;
                            }
                            let e = std::mem::take(&mut joint[u].1);
                            joint[uw].1.extend(e);
                        }
                        f.locs[loser].status = LocStatus::Duplicate;
                        joint[u].0.retain(|&c| c != loser);
                        member[loser] = usize::MAX;
                        now[u] = true;
                    } else {
                        f.locs[loser].status = LocStatus::Duplicate;
                    }
                    if uw != usize::MAX {
                        now[uw] = true;
                    }
                }
                gone.sort_unstable_by(|a, b| b.cmp(a));
                gone.dedup();
                for (u, q) in gone {
                    if q < joint[u].1.len() {
                        joint[u].1.remove(q);
                    }
                }
            }
            if pass == 0 {
                // Emitters no fit holds: a dim spot beside bright ones (whose
                // DoG response the outer Gaussian took down) or one a unit
                // lost. The frame less every fit is searched as the frame was
                // (the same DoG, noise and threshold); a peak 1 px or more
                // from every fit becomes a candidate of its own unit, which
                // must pay for itself as an added emitter does.
                let mut ems: Vec<Neighbour> = (0..n).filter_map(|k| emitter(&f.locs[k])).collect();
                for (_, extra) in &joint {
                    ems.extend(extra.iter().filter_map(emitter));
                }
                let (w, h) = (self.cam.width, self.cam.height);
                mf.residual_of(w, h, &self.d, &ems, &mut self.resid);
                self.peaks.clear();
                let (fill, min) = (self.cam.median_var_e2, self.cam.min_var_e2 + 1.0);
                let input = smlm_detect::DetectInput::without_blemishes(w, h, &self.resid, &self.noise, fill, min);
                self.detector.detect(&input, &mut self.peaks);
                let mut src = Streamed {
                    cam: self.cam,
                    bg: ctx.bg,
                    raw: ctx.raw,
                    d: &mut self.d,
                    noise: &mut self.noise,
                    ring: smlm_detect::Ring::new(self.ring_rows),
                    corrected: h,
                    blemish: ctx.blemish,
                    blemish_idx: ctx.blemish_idx,
                    next_blemish: self.saved.len(),
                    saved: &mut self.saved,
                    rois: &mut self.rois,
                    roi_half: self.cfg.roi_half_size,
                    non_finite: 0,
                    seconds: 0.0,
                };
                for c in &self.peaks {
                    if !ems.iter().all(|e| (c.x_px - e.0).hypot(c.y_px - e.1) >= 1.0) {
                        continue;
                    }
                    let k = self.cands.len();
                    self.cands.push(*c);
                    smlm_detect::RowSource::found(&mut src, c);
                    let row = Localization {
                        frame,
                        photons: f64::NAN,
                        status: LocStatus::Duplicate,
                        ..Localization::default()
                    };
                    f.locs.insert(n, row);
                    n += 1;
                    member.push(joint.len());
                    boxes.push(crate::multi::unit_box(&src.rois.meta, &[k]));
                    joint.push((vec![k], Vec::new()));
                    min_chi2.push(0.0);
                    lit.push(false);
                    now.push(true);
                    born.push(true);
                }
            }
            changed = now;
            pass += 1;
            // Past REFIT_PASSES only while duplicates were just resolved:
            // their winners take the light the losers held.
            if pass >= crate::multi::MAX_REFIT_PASSES || (pass >= crate::multi::REFIT_PASSES && !found) {
                break;
            }
        }
        for (gi, l) in kept {
            // (Refitted with its neighbours' light held fixed, a poor fit
            // whose box holds some is better than the fit that ignored it.)
            if joint[gi].1.is_empty() && joint[gi].0.len() == 1 && !lit[gi] {
                f.locs[joint[gi].0[0]] = l;
            }
        }
        // Candidates from the residual whose emitter did not pay go.
        let mut i = 0;
        f.locs.retain(|l| {
            i += 1;
            i <= n0 || l.status.trusted()
        });
        for (_, extra) in joint {
            f.locs.extend(extra);
        }
        // Fits within 1 px of each other go now (as they would when the
        // frame is handed over), so that no bound below counts them twice.
        mark_duplicates(&mut f.locs, p);
        let cam = self.cam;
        let sat = cam.saturation_adu;
        let rn_at = |i: usize| {
            let raw: f32 = match ctx.raw {
                Raw::F32(r) => r[i],
                Raw::U16(r) => r[i].into(),
            };
            if ctx.blemish[i] || !raw.is_finite() || (sat.is_finite() && raw >= sat) {
                smlm_core::BLEMISH_VARIANCE_E2
            } else {
                cam.var_e2[i] + ctx.bg.map_or(0.0, |(bg, _)| bg[i])
            }
        };
        let (w, h, s) = (cam.width, cam.height, mf.sigma_px());
        crate::multi::joint_bounds(&mut f.locs, w, h, rn_at, ctx.bg.is_some(), s, self.cfg.roi_half_size, p);
    }

    /// Steps the batch until no frame but `keep` (None: no frame) has fits
    /// in flight.
    fn fit_until<E: Estimator>(&mut self, keep: Option<usize>) {
        while self.pending.iter().any(|f| f.left > 0 && Some(f.frame) != keep) {
            if with_psf5!(&self.psf, b => b.is_idle()) {
                debug_assert!(false, "a frame waits for fits that are not in the batch");
                break;
            }
            let mut fits = InFlight {
                jobs: &mut self.jobs,
                pending: &mut self.pending,
                lm: &self.cfg.lm,
                pixel_size_nm: self.cfg.pixel_size_nm,
            };
            with_psf5!(&mut self.psf, b => b.step::<E>(&mut fits));
        }
    }

    /// Hands over the complete tables at the front of the pending frames.
    fn emit(&mut self, done: &mut impl FnMut(usize, Vec<Localization>)) {
        while self.pending.front().is_some_and(|f| f.left == 0) {
            if let Some(mut f) = self.pending.pop_front() {
                mark_duplicates(&mut f.locs, self.cfg.pixel_size_nm);
                done(f.frame, f.locs);
            }
        }
    }
}

/// Marks [`LocStatus::Duplicate`] every trusted fit of a frame that lies
/// within 1 px of a trusted fit with a higher detection SNR: two candidates
/// whose fits converged to one emitter (one-emitter fits cannot resolve
/// two emitters that close anyway). A sweep over the fits sorted by x.
/// Returns the pairs (marked, the fit it lost to).
fn mark_duplicates(locs: &mut [Localization], pixel_size_nm: f64) -> Vec<(usize, usize)> {
    let r = pixel_size_nm;
    let mut marked = Vec::new();
    let mut idx: Vec<usize> = (0..locs.len()).filter(|&i| locs[i].status.trusted()).collect();
    if idx.len() < 2 {
        return marked;
    }
    idx.sort_by(|&a, &b| locs[a].x_nm.total_cmp(&locs[b].x_nm));
    for (k, &i) in idx.iter().enumerate() {
        for &j in &idx[k + 1..] {
            if locs[j].x_nm - locs[i].x_nm >= r {
                break;
            }
            let (a, b) = (&locs[i], &locs[j]);
            if !(a.status.trusted() && b.status.trusted()) {
                continue;
            }
            if (a.x_nm - b.x_nm).hypot(a.y_nm - b.y_nm) < r {
                // The weaker detection (ties: the later candidate) goes.
                let (loser, winner) = if (b.snr, j) > (a.snr, i) { (i, j) } else { (j, i) };
                locs[loser].status = LocStatus::Duplicate;
                marked.push((loser, winner));
            }
        }
    }
    marked
}

/// A frame whose table waits for fits still in the batch.
#[derive(Debug)]
struct Pending {
    frame: usize,
    locs: Vec<Localization>,
    /// Fits not finished yet.
    left: usize,
}

/// A 5-parameter PSF model the localizer fits, θ = [x (px), y (px), N (e⁻),
/// b (e⁻/px), ·] (σ for the 2-D Gaussian, z (nm) for a 3-D PSF): batched
/// through [`LaneModel`], and how a fit becomes a table row.
trait LocModel: LaneModel<5> {
    /// Fit `o` of candidate `c` in ROI `m` (pixel size `p` nm) as a table row.
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization;
}

impl LocModel for Gauss2d {
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization {
        localization(p, frame, c, m, o, o.theta[3] + m.bg_shift)
    }
}

impl LocModel for Astig3d {
    /// The σ column holds √(σₓσ_y) at the fitted z.
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization {
        let (sx, sy) = self.sigmas(o.theta[4]);
        row_3d(p, frame, c, m, o, (sx * sy).sqrt())
    }
}

impl LocModel for Spline3d {
    /// The σ column holds √(σₓσ_y) of the spline's core at the fitted z.
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization {
        let (sx, sy) = self.psf().widths_px(o.theta[4]);
        row_3d(p, frame, c, m, o, (sx * sy).sqrt())
    }
}

/// A 3-D fit (x, y, N, b, z) as a table row, with `sigma_px` (the PSF's
/// width at the fitted z, not a fitted parameter) in the σ column.
fn row_3d(p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>, sigma_px: f64) -> Localization {
    let mut l = localization(p, frame, c, m, &with_z(o, sigma_px), o.theta[3]);
    l.z_nm = o.theta[4];
    if l.status < LocStatus::MaxIterations {
        (l.unc_z_nm, l.crlb_z_nm) = (o.var[4].sqrt(), o.crlb_var[4].sqrt());
    }
    l
}

/// The run's 5-parameter model, one arm per model; each is fitted by the
/// same [`Batched`] code. A new model implements [`LocModel`] (and
/// [`LaneModel`] in smlm-fit), gets an arm here, in [`with_psf5`] and in
/// [`Psf5::new`].
enum Psf5 {
    Gauss2d(Batched<Gauss2d>),
    Astig3d(Batched<Astig3d>),
    Spline3d(Batched<Spline3d>),
}

/// `$body` with `$b` bound to the [`Batched`] model of whichever arm `$psf`
/// is: the one place that lists the arms (monomorphized code per model).
macro_rules! with_psf5 {
    ($psf:expr, $b:ident => $body:expr) => {
        match $psf {
            Psf5::Gauss2d($b) => $body,
            Psf5::Astig3d($b) => $body,
            Psf5::Spline3d($b) => $body,
        }
    };
}
// (Imported by path, so that the worker's methods above may use it.)
use with_psf5;

impl Psf5 {
    /// The model `cfg` asks for: its 3-D PSF, else the 2-D Gaussian.
    fn new(cfg: &LocalizeConfig) -> Self {
        let side = 2 * cfg.roi_half_size + 1;
        match &cfg.psf3d {
            Some(Psf3d::Astig(cal)) => Psf5::Astig3d(Batched::new(Astig3d::from_calibration(cal), side)),
            Some(Psf3d::Spline(psf)) => Psf5::Spline3d(Batched::new(Spline3d::new(psf.clone()), side)),
            None => Psf5::Gauss2d(Batched::new(Gauss2d::new(cfg.psf_sigma_px()), side)),
        }
    }
}

/// A model and its batch of full-size (side × side) ROIs, None where the CPU
/// lacks FMA. The batch's lanes carry over from one frame to the next: the
/// last fits of a frame finish beside the first of the next instead of in
/// half-empty lanes.
struct Batched<M: LocModel> {
    model: M,
    batch: Option<FitBatch<M, 5>>,
}

/// The worker's fits in flight and where their rows go.
struct InFlight<'a> {
    /// The fits in the batch, by job id.
    jobs: &'a mut Vec<Option<Job>>,
    /// Frames whose tables are not complete yet.
    pending: &'a mut std::collections::VecDeque<Pending>,
    lm: &'a LmConfig,
    pixel_size_nm: f64,
}

impl<M: LocModel> Batched<M> {
    fn new(model: M, side: usize) -> Self {
        Batched {
            model,
            // (A model whose single fit is as fast fits one by one.)
            batch: (M::BATCH_PAYS && FitBatch::available()).then(|| FitBatch::new(side, side)),
        }
    }

    /// Fits `job`'s candidate in `roi`: a full-size ROI in the batch (the
    /// same result as one by one), any other one by one into its frame's
    /// table (the newest pending frame's).
    fn fit<E: Estimator>(&mut self, fits: &mut InFlight, job: Job, roi: Roi) {
        let (c, m) = (job.c, job.m);
        let start = self.model.start(&roi, c.x_px - m.c0 as f64, c.y_px - m.r0 as f64);
        let bounds = m.bounds();
        match self.batch.as_mut().filter(|b| b.size() == (m.w, m.h)) {
            Some(b) => {
                while !b.has_room() {
                    Self::step_batch::<E>(b, &self.model, fits);
                }
                let id = match fits.jobs.iter().position(|j| j.is_none()) {
                    Some(i) => i,
                    None => {
                        fits.jobs.push(None);
                        fits.jobs.len() - 1
                    }
                };
                fits.jobs[id] = Some(job);
                b.push::<E>(id, &self.model, &roi, start, bounds);
            }
            None => {
                let o = fit_within::<_, E, 5>(&mut self.model, &roi, start, fits.lm, bounds);
                let f = fits.pending.back_mut().expect("this frame is pending");
                f.locs[job.k] = self.model.row(fits.pixel_size_nm, job.frame, &c, &m, &o);
                f.left -= 1;
            }
        }
    }

    /// True if no fit is in the batch.
    fn is_idle(&self) -> bool {
        self.batch.as_ref().is_none_or(|b| b.is_empty())
    }

    /// One batched evaluation and LM step; finished fits go to their frames' tables.
    fn step<E: Estimator>(&mut self, fits: &mut InFlight) {
        if let Some(b) = self.batch.as_mut() {
            Self::step_batch::<E>(b, &self.model, fits);
        }
    }

    fn step_batch<E: Estimator>(b: &mut FitBatch<M, 5>, model: &M, fits: &mut InFlight) {
        let (jobs, pending, p) = (&mut *fits.jobs, &mut *fits.pending, fits.pixel_size_nm);
        b.step::<E>(model, fits.lm, |id, o| {
            let Some(j) = jobs[id].take() else { return };
            if let Some(f) = pending.iter_mut().find(|f| f.frame == j.frame) {
                f.locs[j.k] = model.row(p, j.frame, &j.c, &j.m, &o);
                f.left -= 1;
            }
        });
    }
}

/// A fit in the batch: its frame, candidate index, candidate and ROI.
#[derive(Debug, Clone, Copy)]
struct Job {
    frame: usize,
    k: usize,
    c: Candidate,
    m: RoiMeta,
}

/// Candidates this close to the frame edge (px) are fitted with σ fixed
/// where the movie's PSF width is known: their ROIs lose a side of the spot.
pub const EDGE_PX: usize = 2;

fn near_edge(c: &Candidate, w: usize, h: usize) -> bool {
    c.col < EDGE_PX || c.col + EDGE_PX >= w || c.row < EDGE_PX || c.row + EDGE_PX >= h
}

/// A fixed-σ fit as a fit of the 5-parameter Gaussian with σ = `sigma_px`
/// (its variance and bound 0: it was not fitted).
fn with_sigma(o: &FitOutput<4>, sigma_px: f64) -> FitOutput<5> {
    let ext = |v: &[f64; 4], last: f64| [v[0], v[1], v[2], v[3], last];
    FitOutput {
        theta: ext(&o.theta, sigma_px),
        var: ext(&o.var, 0.0),
        crlb_var: ext(&o.crlb_var, 0.0),
        cost: o.cost,
        dof: o.dof,
        iterations: o.iterations,
        status: o.status,
    }
}

/// An astigmatic fit (x, y, N, b, z) as a row of the 2-D layout, with σ =
/// `sigma_px` (its value at the fitted z; not a fitted parameter) in z's
/// slot; the caller fills in z.
fn with_z(o: &FitOutput<5>, sigma_px: f64) -> FitOutput<5> {
    let mut r = *o;
    r.theta[4] = sigma_px;
    (r.var[4], r.crlb_var[4]) = (0.0, 0.0);
    r
}

/// At most this many frames are read to measure the PSF's width ([`edge_sigma_px`]):
/// [`edge_sigma_frames`] says which,
pub const EDGE_SIGMA_FRAMES: usize = 64;
/// every this many frames from the start of the movie, so that the frames
/// read are among the first [`EDGE_SIGMA_SPAN`] of any movie that long: a run
/// on a growing file ([`EDGE_SIGMA_SPAN`] frames in) reads the same frames,
/// and so measures the same σ, as a run on the finished file,
pub const EDGE_SIGMA_STRIDE: usize = 4;
/// (that many frames; a shorter movie has its frames spread over it).
pub const EDGE_SIGMA_SPAN: usize = EDGE_SIGMA_FRAMES * EDGE_SIGMA_STRIDE;
/// until this many full-ROI fits are in: their median σ then scatters by
/// ~0.2 % (a σ 1 % off biases a fit 0.6 px from a corner by ~1 nm);
const EDGE_SIGMA_ENOUGH: usize = 200;
/// fewer than this many, and edge fits keep σ free.
const EDGE_SIGMA_FITS: usize = 20;

/// The frames, in the order read, that the PSF's width for edge fits is
/// measured on in a movie of `n` frames: every [`EDGE_SIGMA_STRIDE`]th of
/// the first [`EDGE_SIGMA_SPAN`], or spread over a shorter movie.
pub fn edge_sigma_frames(n: usize) -> impl Iterator<Item = usize> {
    let m = n.min(EDGE_SIGMA_SPAN);
    let k = EDGE_SIGMA_FRAMES.min(m);
    (0..k).map(move |j| j * m / k)
}

/// The PSF's width (px) as the median σ of trusted fits of full ROIs in
/// the frames of [`edge_sigma_frames`] (see the constants above); None if
/// there are too few. Deterministic: every worker then fits the edges alike.
pub fn edge_sigma_px<S: FrameSource + ?Sized>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
) -> Result<Option<f64>, PipelineError> {
    let (w, h, n) = (source.width(), source.height(), source.len());
    if n == 0 {
        return Ok(None);
    }
    // (Single-emitter fits: a joint fit's σ is fixed, not measured.)
    let one = LocalizeConfig {
        multi: None,
        ..cfg.clone()
    };
    let mut worker = FrameWorker::new(cam, one);
    let (mut buf, mut locs) = (vec![0.0f32; w * h], Vec::new());
    let (p, half) = (cfg.pixel_size_nm, cfg.roi_half_size as f64);
    let inside = |v: f64, size: usize| v >= half + 1.0 && v <= size as f64 - half - 1.0;
    let mut s: Vec<f64> = Vec::new();
    for i in edge_sigma_frames(n) {
        if s.len() >= EDGE_SIGMA_ENOUGH {
            break;
        }
        source
            .read(i, &mut buf)
            .map_err(|err| PipelineError::Frame { index: i, err })?;
        locs.clear();
        worker.process(i, &buf, &mut locs);
        s.extend(
            locs.iter()
                .filter(|l| l.status == LocStatus::Ok && inside(l.x_nm / p, w) && inside(l.y_nm / p, h))
                .map(|l| l.sigma_nm / p),
        );
    }
    if s.len() < EDGE_SIGMA_FITS {
        return Ok(None);
    }
    let m = s.len() / 2;
    Ok(Some(*s.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1))
}

/// Where a worker's frame is: lent by the source's memory map, or read
/// into the worker's uint16 or float buffer.
enum Frame {
    Mapped(Box<dyn smlm_core::MappedU16>),
    U16,
    F32,
}

/// A raw frame (ADU): floats, or a uint16 movie's own counts.
#[derive(Clone, Copy)]
enum Raw<'a> {
    F32(&'a [f32]),
    U16(&'a [u16]),
}

/// A known background of the frame: e⁻/px and the variance of its estimate (e⁻²).
type Background<'a> = Option<(&'a [f32], &'a [f32])>;

/// What a frame's fits may still read of it besides the corrected rows:
/// the raw frame (for saturation), its known background and its blemishes.
#[derive(Clone, Copy)]
struct FrameCtx<'x> {
    raw: Raw<'x>,
    bg: Background<'x>,
    blemish: &'x [bool],
    blemish_idx: &'x [usize],
}

/// Rows the streamed source corrects beyond what the filter asks for.
const AHEAD_ROWS: usize = 12;

/// A raw frame corrected for the detector a few rows at a time into rings
/// of rows (see [`smlm_detect::RowSource`]), with blemish pixels filled as
/// soon as their neighbours are corrected (their own values kept in
/// `saved`), and each candidate's fit ROI copied out when it is found.
struct Streamed<'a, 'b> {
    cam: &'a CameraRoi,
    /// A known background (e⁻/px) and its variance (e⁻²), subtracted for
    /// detection and modelled in the fit ([`FrameWorker::feed_on_background`]).
    bg: Option<(&'b [f32], &'b [f32])>,
    raw: Raw<'b>,
    d: &'b mut [f32],
    noise: &'b mut [f32],
    /// The rings' rows: frame row y is slot y mod rows.
    ring: smlm_detect::Ring,
    /// Rows corrected so far.
    corrected: usize,
    blemish: &'b [bool],
    blemish_idx: &'b [usize],
    /// Index into `blemish_idx` of the next one to fill.
    next_blemish: usize,
    /// Own values of `blemish_idx[..next_blemish]`.
    saved: &'b mut Vec<(f32, f32)>,
    rois: &'b mut RoiStore,
    roi_half: usize,
    /// NaN/Inf pixels met.
    non_finite: usize,
    /// Time spent correcting (s).
    seconds: f64,
}

impl smlm_detect::RowSource for Streamed<'_, '_> {
    fn prepare(&mut self, upto: usize) {
        let (w, h) = (self.cam.width, self.cam.height);
        // One row more than asked: a blemish's fill reads the row below.
        let to = (upto + 1).min(h);
        let idx = self.blemish_idx;
        // A blemish to fill before rows `..upto` are final.
        let blemish_due = |next: usize| next < idx.len() && idx[next] < upto * w;
        if self.corrected >= to && !blemish_due(self.next_blemish) {
            return; // already made (no clock read: this is called every few rows)
        }
        let t = std::time::Instant::now();
        // Rows are corrected up to AHEAD_ROWS beyond the need, so most calls
        // find their rows made.
        let to = (to + AHEAD_ROWS).min(h);
        while self.corrected < to {
            // Rows up to the ring's wrap are contiguous slots.
            let y = self.corrected;
            let slot = y % self.ring.rows();
            let n = (to - y).min(self.ring.rows() - slot);
            let (d, e) = (
                &mut self.d[slot * w..(slot + n) * w],
                &mut self.noise[slot * w..(slot + n) * w],
            );
            let px = y * w..(y + n) * w;
            self.non_finite += match self.raw {
                Raw::F32(r) => self.cam.correct_into(r, px.clone(), d, e),
                Raw::U16(r) => self.cam.correct_into(r, px.clone(), d, e),
            };
            if let Some((bg, var)) = self.bg {
                for ((dv, ev), (b, v)) in d.iter_mut().zip(e.iter_mut()).zip(bg[px.clone()].iter().zip(&var[px])) {
                    *dv -= b;
                    *ev += v;
                }
            }
            self.corrected += n;
        }
        while blemish_due(self.next_blemish) {
            let i = idx[self.next_blemish];
            let k = ((i / w) % self.ring.rows()) * w + i % w;
            self.saved.push((self.d[k], self.noise[k]));
            // Blemishes get the median read noise for detection.
            let fill_var = self.cam.median_var_e2;
            smlm_detect::fill_blemish_ring(self.d, self.noise, self.ring.rows(), i, self.blemish, fill_var, w, h);
            self.next_blemish += 1;
        }
        self.seconds += t.elapsed().as_secs_f64();
    }

    fn d(&self) -> smlm_detect::Rows<'_> {
        smlm_detect::Rows::in_ring(self.d, self.cam.width, self.ring)
    }

    fn noise(&self) -> smlm_detect::Rows<'_> {
        smlm_detect::Rows::in_ring(self.noise, self.cam.width, self.ring)
    }

    /// Copies the candidate's ROI (clipped at the frame edges) out of the
    /// rings, with the blemish pixels' own values (the fit must see their
    /// blemish noise, not the detector's stand-ins).
    fn found(&mut self, c: &Candidate) {
        let (w, h) = (self.cam.width, self.cam.height);
        let (c0, r0, c1, r1) = smlm_core::clipped_window(c.col, c.row, self.roi_half, w, h);
        let st = &mut *self.rois;
        let at = st.d.len();
        // With a known background the fit sees d − (B − B_min): the ROI's
        // structure is taken out and its darkest level stays for b. Under the
        // MLE's shifted Poisson that is exact when B − B_min joins σ²_RN:
        // (d − S) + (σ² + S) = d + σ², so the emitter is fitted on top of B.
        let bg_min = self.bg.map(|(bg, _)| {
            (r0..r1)
                .flat_map(|r| r * w + c0..r * w + c1)
                .filter(|&i| !self.cam.blemish[i])
                .map(|i| bg[i])
                .fold(f32::INFINITY, f32::min)
        });
        let bg_min = bg_min.filter(|m| m.is_finite());
        let (mut rn_sum, mut rn_n) = (0.0f64, 0usize);
        let mut saturated = 0u32;
        let sat = self.cam.saturation_adu;
        for r in r0..r1 {
            let slot = (r % self.ring.rows()) * w;
            st.d.extend_from_slice(&self.d[slot + c0..slot + c1]);
            st.w.extend(self.noise[slot + c0..slot + c1].iter().map(|&e| 1.0 / e));
            let row = r * w;
            st.rn.extend_from_slice(&self.cam.var_e2[row + c0..row + c1]);
            if let (Some((bg, _)), Some(m)) = (self.bg, bg_min) {
                let base = at + (r - r0) * (c1 - c0);
                for (j, i) in (row + c0..row + c1).enumerate() {
                    st.d[base + j] += m;
                    st.rn[base + j] += bg[i] - m;
                }
            }
            for i in row + c0..row + c1 {
                if !self.cam.blemish[i] {
                    rn_sum += self.cam.var_e2[i] as f64;
                    rn_n += 1;
                }
            }
            // Blemishes of this row inside the ROI (all filled by now).
            let idx = &self.blemish_idx[..self.next_blemish];
            let (j0, j1) = (
                idx.partition_point(|&i| i < row + c0),
                idx.partition_point(|&i| i < row + c1),
            );
            for (&i, &(v, e)) in idx[j0..j1].iter().zip(&self.saved[j0..j1]) {
                let k = at + (r - r0) * (c1 - c0) + i - row - c0;
                st.d[k] = v;
                st.w[k] = 1.0 / e;
                // A pixel without data in this frame (NaN/Inf in a float
                // movie): the MLE must not weight it by its read noise.
                st.rn[k] = st.rn[k].max(e.min(smlm_core::BLEMISH_VARIANCE_E2));
            }
            // Saturated pixels are censored: the clipped value says only
            // that the signal was at least this high, so they get the
            // blemish noise (no weight, WLS and MLE alike). Blemishes are
            // censored already.
            if sat.is_finite() {
                let base = at + (r - r0) * (c1 - c0);
                for (j, i) in (row + c0..row + c1).enumerate() {
                    let v: f32 = match self.raw {
                        Raw::F32(raw) => raw[i],
                        Raw::U16(raw) => raw[i].into(),
                    };
                    if v >= sat && !self.cam.blemish[i] {
                        saturated += 1;
                        st.w[base + j] = 1.0 / smlm_core::BLEMISH_VARIANCE_E2;
                        st.rn[base + j] = smlm_core::BLEMISH_VARIANCE_E2;
                    }
                }
            }
        }
        st.meta.push(RoiMeta {
            c0,
            r0,
            w: c1 - c0,
            h: r1 - r0,
            rn_mean: if rn_n > 0 { rn_sum / rn_n as f64 } else { 0.0 },
            at,
            clipped: [
                c.col < self.roi_half,
                c.col + self.roi_half + 1 > w,
                c.row < self.roi_half,
                c.row + self.roi_half + 1 > h,
            ],
            saturated,
            bg_shift: match (self.bg, bg_min) {
                (Some((bg, _)), Some(m)) => (bg[c.row * w + c.col] - m) as f64,
                _ => 0.0,
            },
        });
    }
}

/// Memory the system can give (bytes), where it says (Linux: MemAvailable).
fn available_memory_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// Frames a worker takes at a time with a temporal background: its window
/// slides within a block and is refilled (2F frames read again) at the next.
const TEMPORAL_BLOCK: usize = 256;

/// A worker's temporal background: the sliding window and the background of
/// the frame it is at.
struct Temporal {
    median: crate::background::TemporalMedian,
    half: usize,
    med: Vec<f32>,
    bg_e: Vec<f32>,
    bg_var_e2: Vec<f32>,
}

impl Temporal {
    fn new(npx: usize, half: usize) -> Self {
        Temporal {
            median: crate::background::TemporalMedian::new(npx, half),
            half,
            med: vec![0.0; npx],
            bg_e: vec![0.0; npx],
            bg_var_e2: vec![0.0; npx],
        }
    }

    /// Moves the window to frame `i` of an `n`-frame movie and computes
    /// its background; a read error names its frame.
    fn prepare<F: FrameSource + ?Sized>(
        &mut self,
        cam: &CameraRoi,
        src: &mut F,
        i: usize,
        n: usize,
    ) -> Result<(), (usize, FrameError)> {
        let (lo, hi) = (i.saturating_sub(self.half), (i + self.half + 1).min(n));
        self.median
            .move_to(lo, hi, |k, buf| src.read(k, buf).map_err(|e| (k, e)))?;
        self.median.median_into(&mut self.med);
        crate::background::background_e(cam, &self.med, self.median.len(), &mut self.bg_e, &mut self.bg_var_e2);
        Ok(())
    }
}

/// A worker sends its finished tables once it holds this many frames, or
/// this many localizations.
const OUTBOX_FRAMES: usize = 16;
const OUTBOX_LOCS: usize = 4096;

/// Gets frame `i` of `src`: uint16 movies as their own counts, lent from
/// the memory map where they lie as one run, else copied into `buf16`;
/// others as floats into `buf`.
fn acquire<F: FrameSource + ?Sized>(
    src: &mut F,
    i: usize,
    (w, h): (usize, usize),
    buf16: &mut Vec<u16>,
    buf: &mut Vec<f32>,
) -> Result<Frame, smlm_core::FrameError> {
    if let Some(m) = src.map_u16(i)? {
        return Ok(Frame::Mapped(m));
    }
    buf16.resize(w * h, 0);
    if src.read_u16(i, buf16)? {
        return Ok(Frame::U16);
    }
    buf.resize(w * h, 0.0);
    src.read(i, buf)?;
    Ok(Frame::F32)
}

/// Localizes every frame of `source` with the camera terms `cam` (which
/// must match the frame size) and pushes the results, in frame order, into
/// `sink`. `progress(frames_done, localizations)` is called from this thread.
pub fn localize<S, K>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    sink: &mut K,
    progress: impl FnMut(usize, usize),
) -> Result<Summary, PipelineError>
where
    S: FrameSource,
    K: LocSink,
    K::Error: std::fmt::Display,
{
    localize_with_edge_sigma(source, cam, cfg, None, sink, progress)
}

/// [`localize`] with the PSF width for edge fits given (`Some(σ px)`, or
/// `Some(None)`: σ free there) instead of measured on this source: a movie
/// localized in pieces (the Python package's Dask chunks) measures it once
/// on the whole movie ([`edge_sigma_px`]), so every piece fits its edges
/// as one run over the whole movie would.
pub fn localize_with_edge_sigma<S, K>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    edge_sigma: Option<Option<f64>>,
    sink: &mut K,
    progress: impl FnMut(usize, usize),
) -> Result<Summary, PipelineError>
where
    S: FrameSource,
    K: LocSink,
    K::Error: std::fmt::Display,
{
    let span = Span {
        end: source.len(),
        edge_sigma,
        ..Span::default()
    };
    localize_span(source, cam, cfg, span, sink, progress, |_, _| Ok(()))
}

/// Which frames a run localizes, and what an earlier part of it did: a
/// resumed run starts at `before.frames`, a live one (a movie still being
/// written) localizes the frames in so far, piece by piece.
#[derive(Debug, Clone, Copy, Default)]
pub struct Span {
    /// The run so far (its counts carry on; `frames` is where this part
    /// starts). Default: nothing done, start at frame 0.
    pub before: Summary,
    /// One past the last frame to localize (≤ the source's length; with a
    /// temporal background, frames up to `end + half_window` must be in the
    /// source, or `end` must be its length, for the window to be the
    /// finished movie's).
    pub end: usize,
    /// σ (px) for edge fits, as in [`localize_with_edge_sigma`] (None: measured here).
    pub edge_sigma: Option<Option<f64>>,
}

/// Whether `cfg` can run on a movie of `n` frames of `w`×`h` px with the
/// camera region `cam` (checked before any work, e.g. before the PSF width
/// is measured, so that a bad option is one error and nothing else).
pub fn check_movie(cfg: &LocalizeConfig, cam: &CameraRoi, w: usize, h: usize, n: usize) -> Result<(), PipelineError> {
    if cam.width != w || cam.height != h {
        return Err(PipelineError::Config(format!(
            "camera region is {}×{} px but the movie is {w}×{h} px",
            cam.width, cam.height
        )));
    }
    if let BackgroundMode::Temporal { half_window } = cfg.background {
        let window = 2 * half_window + 1;
        if n < window {
            return Err(PipelineError::Config(format!(
                "a temporal background over ±{half_window} frames needs at least {window} frames, but the movie has {n}: choose temporal:F with 2F + 1 ≤ {n}, or another background"
            )));
        }
        // Each worker holds its window's frames and their sorted values.
        let bytes = 2.0 * window as f64 * (w * h) as f64 * 4.0 * cfg.threads.max(1) as f64;
        if let Some(avail) = available_memory_bytes() {
            if bytes > 0.8 * avail {
                return Err(PipelineError::Config(format!(
                    "a temporal background over ±{half_window} frames of {w}×{h} px needs {:.1} GB with {} threads but {:.1} GB are available: use a smaller window or fewer --threads",
                    bytes / 1e9,
                    cfg.threads,
                    avail / 1e9
                )));
            }
        }
    }
    Ok(())
}

/// Localizes frames `span.before.frames..span.end` of `source` (rows carry
/// the source's own frame numbers) into `sink`, in frame order;
/// `after_frame(sink, summary)` is called after each frame's rows are in
/// the sink with the run's counts so far (a resumable run checkpoints
/// there; its error stops the run). The result is the whole run's
/// summary (`before`'s counts plus this part's). Every frame's table is
/// the one a run over the whole source gives: fits do not depend on which
/// worker, block or part a frame falls in.
pub fn localize_span<S, K>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    span: Span,
    sink: &mut K,
    mut progress: impl FnMut(usize, usize),
    mut after_frame: impl FnMut(&mut K, &Summary) -> Result<(), String>,
) -> Result<Summary, PipelineError>
where
    S: FrameSource,
    K: LocSink,
    K::Error: std::fmt::Display,
{
    cfg.validate()?;
    let (w, h, n) = (source.width(), source.height(), source.len());
    let (start, end) = (span.before.frames, span.end);
    if start > end || end > n {
        return Err(PipelineError::Config(format!(
            "frames {}..{end} asked of a movie of {n} frames (internal error)",
            start + 1
        )));
    }
    let edge_sigma = span.edge_sigma;
    check_movie(cfg, cam, w, h, n)?;
    let t0 = std::time::Instant::now();
    // Edge fits need the PSF's width: measured first, on a few frames, for
    // the constant-background model (the others keep σ free at the edges).
    let edge_sigma = if cfg.fixes_edge_sigma() {
        match edge_sigma {
            Some(given) => given,
            None => edge_sigma_px(source, cam, cfg)?,
        }
    } else {
        None
    };
    let workers = cfg.threads.max(1);
    // Tables travel in batches of frames: one message per frame woke the
    // writer (and spun in the channel) ~10⁴ times a second on small frames.
    let (res_tx, res_rx) = bounded::<Vec<(usize, Vec<Localization>)>>(2 * workers + 2);
    // Each worker takes the next frame index and decodes that frame itself,
    // so a frame is corrected and filtered on the core that just wrote it
    // (cache-warm), and no thread sits between source and workers. Workers
    // read through their own fork of the source where it gives one (its own
    // decoder: compressed frames decode in parallel), else share it.
    let mut forks: Vec<Option<Box<dyn FrameSource>>> = (1..workers).map(|_| source.fork()).collect();
    forks.push(None); // the last worker reads the source itself
    let shared = std::sync::Mutex::new(source);
    let next_frame = std::sync::atomic::AtomicUsize::new(start);
    let temporal_half = match cfg.background {
        BackgroundMode::Temporal { half_window } => Some(half_window),
        _ => None,
    };
    let mut summary = Summary {
        seconds: 0.0,
        stages: StageTimes::default(),
        ..span.before
    };
    let mut first_error: Option<PipelineError> = None;
    std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for mut own in forks {
            let res_tx = res_tx.clone();
            let (shared, next_frame) = (&shared, &next_frame);
            let cfg = cfg.clone();
            handles.push(scope.spawn(move || -> (StageTimes, Option<PipelineError>) {
                let mut worker = FrameWorker::new(cam, cfg);
                worker.set_edge_sigma(edge_sigma);
                // Sized on first use: a memory-mapped uint16 movie needs neither.
                let mut buf = Vec::new();
                let mut buf16 = Vec::new();
                let mut read = 0.0;
                let mut failure = None;
                let (mut outbox, mut outbox_locs) = (Vec::new(), 0);
                // A temporal background slides over consecutive frames, so
                // workers take blocks of frames; otherwise one at a time.
                let mut temporal = temporal_half.map(|half| Temporal::new(w * h, half));
                let block = if temporal.is_some() { TEMPORAL_BLOCK } else { 1 };
                let (mut i, mut block_end) = (0usize, 0usize);
                loop {
                    if smlm_core::cancel::requested() {
                        failure = Some(PipelineError::Interrupted);
                        break;
                    }
                    i += 1;
                    if i >= block_end {
                        i = next_frame.fetch_add(block, std::sync::atomic::Ordering::Relaxed);
                        block_end = (i + block).min(end);
                    }
                    if i >= end {
                        break;
                    }
                    let t = std::time::Instant::now();
                    // The frame: lent or read (Some), or, with a temporal
                    // background, the window moved to it (None).
                    let got = {
                        let mut get = |src: &mut dyn FrameSource| match temporal.as_mut() {
                            Some(tb) => tb.prepare(cam, src, i, n).map(|()| None),
                            None => acquire(src, i, (w, h), &mut buf16, &mut buf)
                                .map(Some)
                                .map_err(|e| (i, e)),
                        };
                        match own.as_deref_mut() {
                            Some(src) => get(src),
                            None => match shared.lock() {
                                Ok(mut src) => get(&mut **src),
                                Err(_) => break,
                            },
                        }
                    };
                    let frame = match got {
                        Ok(v) => v,
                        Err((k, e)) => {
                            // The others stop too.
                            next_frame.store(end, std::sync::atomic::Ordering::Relaxed);
                            failure = Some(PipelineError::Frame { index: k, err: e });
                            break;
                        }
                    };
                    read += t.elapsed().as_secs_f64();
                    // Tables come out when complete: this frame's or the one before's.
                    let mut done = |k: usize, locs: Vec<Localization>| {
                        outbox_locs += locs.len();
                        outbox.push((k, locs));
                    };
                    match (&frame, temporal.as_ref()) {
                        (Some(Frame::Mapped(m)), _) => worker.feed_u16(i, m.samples(), &mut done),
                        (Some(Frame::U16), _) => worker.feed_u16(i, &buf16, &mut done),
                        (Some(Frame::F32), _) => worker.feed(i, &buf, &mut done),
                        (None, Some(tb)) => {
                            let raw = tb.median.frame(i).expect("the window holds its frame");
                            worker.feed_on_background(i, raw, &tb.bg_e, &tb.bg_var_e2, &mut done)
                        }
                        (None, None) => unreachable!("a frame is read unless the window holds it"),
                    }
                    drop(frame);
                    if outbox.len() >= OUTBOX_FRAMES || outbox_locs >= OUTBOX_LOCS {
                        outbox_locs = 0;
                        if res_tx.send(std::mem::take(&mut outbox)).is_err() {
                            break;
                        }
                    }
                }
                if failure.is_none() {
                    worker.finish(&mut |k, locs| outbox.push((k, locs)));
                    let _ = res_tx.send(outbox);
                }
                worker.times.read = read;
                (worker.times, failure)
            }));
        }
        // Only workers hold senders now: the loop below ends when they stop.
        drop(res_tx);
        // Ordered writer on this thread.
        let mut pending: BTreeMap<usize, Vec<Localization>> = BTreeMap::new();
        let mut next = start;
        for (i, locs) in res_rx.iter().flatten() {
            pending.insert(i, locs);
            while let Some(locs) = pending.remove(&next) {
                let tw = std::time::Instant::now();
                for l in &locs {
                    summary.by_status[l.status.code() as usize] += 1;
                    let trusted = l.status.trusted();
                    summary.converged += trusted as usize;
                    if trusted && l.dof > 0 {
                        summary.chi2_per_dof.add(l.chi2 / l.dof as f64);
                    }
                    if !(trusted || cfg.keep_failed) {
                        continue;
                    }
                    summary.written += 1;
                    if first_error.is_none() {
                        if let Err(e) = sink.push(l) {
                            first_error = Some(PipelineError::Sink(e.to_string()));
                        }
                    }
                }
                summary.localizations += locs.len();
                summary.stages.write += tw.elapsed().as_secs_f64();
                next += 1;
                summary.frames = next;
                if first_error.is_none() {
                    if let Err(e) = after_frame(sink, &summary) {
                        first_error = Some(PipelineError::Sink(e));
                    }
                }
                progress(next, summary.localizations);
            }
            if first_error.is_some() {
                break;
            }
        }
        drop(res_rx);
        summary.frames = next;
        for h in handles {
            match h.join() {
                Ok((t, failure)) => {
                    summary.stages.add(&t);
                    if let Some(e) = failure {
                        first_error.get_or_insert(e);
                    }
                }
                Err(_) => {
                    first_error.get_or_insert(PipelineError::Config(
                        "a localization worker stopped unexpectedly (internal error); the output is incomplete".into(),
                    ));
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    if summary.frames != end {
        return Err(PipelineError::Config(format!(
            "only {} of {end} frames were localized (internal error); the output is incomplete",
            summary.frames
        )));
    }
    sink.finish().map_err(|e| PipelineError::Sink(e.to_string()))?;
    summary.edge_sigma_px = edge_sigma;
    summary.seconds = t0.elapsed().as_secs_f64();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_sigma_frames_are_the_same_for_a_movie_and_its_longer_self() {
        // A run on a growing file, EDGE_SIGMA_SPAN frames in, reads the
        // frames a run on the finished file reads, however long it becomes.
        let first: Vec<usize> = edge_sigma_frames(EDGE_SIGMA_SPAN).collect();
        assert_eq!(first.len(), EDGE_SIGMA_FRAMES);
        assert!(first.windows(2).all(|w| w[1] - w[0] == EDGE_SIGMA_STRIDE));
        for n in [EDGE_SIGMA_SPAN + 1, 1000, 100_000] {
            assert_eq!(edge_sigma_frames(n).collect::<Vec<_>>(), first);
        }
        // A shorter movie: distinct frames spread over all of it.
        for n in [1, 7, 64, 65, 200, EDGE_SIGMA_SPAN - 1] {
            let f: Vec<usize> = edge_sigma_frames(n).collect();
            assert_eq!(f.len(), EDGE_SIGMA_FRAMES.min(n));
            assert!(f.windows(2).all(|w| w[1] > w[0]) && *f.last().unwrap() < n);
            assert!(*f.last().unwrap() >= n - n.div_ceil(EDGE_SIGMA_FRAMES));
        }
        assert_eq!(edge_sigma_frames(0).count(), 0);
    }

    #[test]
    fn a_spot_fitted_twice_is_marked_once() {
        let at = |x: f64, y: f64, snr: f64| Localization {
            x_nm: x,
            y_nm: y,
            snr,
            ..Localization::default()
        };
        // 100 nm pixels: 50 nm apart is one spot; 150 nm apart are two.
        let mut locs = vec![
            at(1000.0, 1000.0, 20.0),
            at(1040.0, 1030.0, 25.0),
            at(1150.0, 1000.0, 10.0),
            at(5000.0, 0.0, 5.0),
        ];
        locs[3].status = LocStatus::MaxIterations;
        let mut far = at(5010.0, 0.0, 6.0);
        far.status = LocStatus::Ok;
        locs.push(far);
        mark_duplicates(&mut locs, 100.0);
        let st: Vec<LocStatus> = locs.iter().map(|l| l.status).collect();
        assert_eq!(
            st,
            [
                LocStatus::Duplicate,
                LocStatus::Ok,
                LocStatus::Ok,
                LocStatus::MaxIterations,
                LocStatus::Ok
            ]
        );
    }
}
