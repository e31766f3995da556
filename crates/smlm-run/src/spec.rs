//! What one localization run is asked to do: the movie and its pages, the
//! camera, the PSF, the estimator and background, detection, joint fits,
//! the split view and the output. The CLI builds a [`RunSpec`] from its
//! flags and the Python package from its keywords; [`crate::localize`]
//! runs it.

use smlm_core::SplitLayout;
use smlm_fit::EstimatorKind;
use smlm_pipeline::BackgroundMode;
use std::path::PathBuf;

/// One `smlm localize` run (the fields are its options, by their long names).
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// The movie: a multi-page TIFF or BigTIFF.
    pub movie: PathBuf,
    /// The camera directory (camera.toml and maps).
    pub camera: PathBuf,
    /// Pixel size in the sample (nm); None: the movie's metadata or record.
    pub pixel_size: Option<f64>,
    /// The output table (.csv, .hdf5/.h5, .parquet); its record goes beside it.
    pub out: PathBuf,
    /// Sensor position (column, row; px) of the movie's top-left pixel;
    /// None: the movie's metadata, else 0,0.
    pub roi_origin: Option<(usize, usize)>,
    /// A 3-D PSF calibration (smlm-psf TOML) instead of a 2-D width.
    pub psf: Option<PathBuf>,
    /// Which model of the `psf` file (None: the file's own default).
    pub model: Option<Model3d>,
    /// Channel (1-based) of an ImageJ hyperstack.
    pub channel: Option<usize>,
    /// Z slice (1-based) of an ImageJ hyperstack.
    pub slice: Option<usize>,
    /// Median offset and read noise, no flat field (the paper's fallback).
    pub uncorrected: bool,
    /// Detection threshold (SNR of the difference-of-Gaussians response).
    pub threshold: f64,
    /// Fit ROI half size (px); None: from the PSF.
    pub roi_half_size: Option<usize>,
    /// Minimum distance between candidates (px); None: 3, or 1 for joint fits.
    pub min_distance: Option<usize>,
    /// The 2-D PSF's FWHM: measured on the movie, or given (nm).
    pub psf_fwhm: Fwhm,
    pub estimator: EstimatorKind,
    pub background: BackgroundMode,
    /// Write untrusted and failed fits too (flagged).
    pub keep_failed: bool,
    /// Iteration cap of the Levenberg–Marquardt solver.
    pub max_iterations: u32,
    /// Worker threads; None: all cores.
    pub threads: Option<usize>,
    /// A split view's layout (two channels on one chip).
    pub split: Option<SplitLayout>,
    /// The split view's channel registration (smlm-split TOML).
    pub registration: Option<PathBuf>,
    /// The dyes' split ratios N₂/(N₁+N₂).
    pub dyes: Vec<f64>,
    /// Fit overlapping spots jointly.
    pub multi_emitter: bool,
    /// The most emitters in one joint fit.
    pub max_emitters: usize,
    /// The cost (χ² or deviance) an emitter must be worth to be kept.
    pub emitter_threshold: f64,
    /// Continue an interrupted run from its partial table.
    pub resume: bool,
    /// Localize a movie still being written.
    pub follow: bool,
    /// With `follow`: the movie is complete after this many seconds without a frame.
    pub idle: f64,
    /// σ (px) of fits of spots the frame edge cuts; None: measured.
    pub edge_sigma: Option<f64>,
}

impl RunSpec {
    /// A run of `movie` with `camera` into `out` with every other option
    /// at `smlm localize`'s default.
    pub fn new(movie: impl Into<PathBuf>, camera: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        RunSpec {
            movie: movie.into(),
            camera: camera.into(),
            pixel_size: None,
            out: out.into(),
            roi_origin: None,
            psf: None,
            model: None,
            channel: None,
            slice: None,
            uncorrected: false,
            threshold: 5.0,
            roi_half_size: None,
            min_distance: None,
            psf_fwhm: Fwhm::Auto,
            estimator: EstimatorKind::Mle,
            background: BackgroundMode::Constant,
            keep_failed: false,
            max_iterations: 100,
            threads: None,
            split: None,
            registration: None,
            dyes: Vec::new(),
            multi_emitter: false,
            max_emitters: 8,
            emitter_threshold: smlm_pipeline::multi::CHI2_3DOF_999,
            resume: false,
            follow: false,
            idle: 10.0,
            edge_sigma: None,
        }
    }
}

/// The model of a 3-D PSF file a run fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model3d {
    /// The astigmatic Gaussian (defocus curves σx(z), σy(z)).
    Astig,
    /// The cubic spline of the measured PSF.
    Spline,
}

impl Model3d {
    /// The model's name in a PSF file (`model = "…"`).
    pub fn file_name(self) -> &'static str {
        match self {
            Model3d::Astig => "astigmatic",
            Model3d::Spline => "spline",
        }
    }
}

/// A PSF FWHM: measured on the movie, or given in nm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fwhm {
    Auto,
    Nm(f64),
}

impl Fwhm {
    /// The given width (nm), None for `auto`.
    pub fn given_nm(self) -> Option<f64> {
        match self {
            Fwhm::Auto => None,
            Fwhm::Nm(v) => Some(v),
        }
    }
}

impl std::fmt::Display for Fwhm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fwhm::Auto => f.write_str("auto"),
            Fwhm::Nm(v) => write!(f, "{v:?}"),
        }
    }
}
