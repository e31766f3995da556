//! The stages of smlm wired together. Stages know nothing about files or the
//! command line: they take a [`smlm_core::FrameSource`] and push into a
//! [`smlm_core::LocSink`].
//!
//! - [`localize`]: workers (read, correct, detect, fit) → ordered sink.
//! - [`calibrate`]: dark and flat series to camera maps (paper §2).
//! - [`multi`]: joint fits of overlapping spots (`--multi-emitter`).
//! - [`eval`]: matching to ground truth, precision, bias and CRLB.
//! - [`psf_width`]: the PSF width measured on isolated spots (`--psf-fwhm auto`).
//! - [`run_checks`]: the camera model checked on every run (χ²/dof, background noise).
//! - [`demo`]: the paper's read-noise and hot-pixel cases on simulated data.

// `!(a > b)` comparisons deliberately reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod background;
pub mod calibrate;
pub mod config;
pub mod crowded_width;
pub mod demo;
pub mod edge_sigma;
pub mod error;
pub mod eval;
pub mod frame_worker;
pub mod multi;
pub mod psf3d;
pub mod psf_calibrate;
pub mod psf_width;
mod roi_store;
pub mod run_checks;
pub mod run_loop;
pub mod split;
mod streamed;
pub mod summary;

pub use config::{BackgroundMode, LocalizeConfig};
pub use edge_sigma::{edge_sigma_frames, edge_sigma_px, EDGE_SIGMA_FRAMES, EDGE_SIGMA_SPAN};
pub use error::PipelineError;
pub use frame_worker::FrameWorker;
pub use multi::MultiEmitter;
pub use psf_width::{resolve_psf_width, ResolvedWidth, WidthMeasurement};
pub use run_checks::{noise_ratio, NoiseCheck, RunChecks};
pub use run_loop::{check_movie, localize, localize_span, localize_with_edge_sigma, Span};
pub use summary::{StageTimes, Summary};
