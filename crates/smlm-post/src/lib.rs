#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(a > b)` deliberately catches NaN.

//! After localization: tables in, pictures and tables out. Post-processing
//! reads localization tables (the `smlm-io` types), never movies.
//!
//! - [`render`]: a super-resolution image of a table — histogram (2-D
//!   binning), Gaussian (each localization a pixel-integrated Gaussian of
//!   its own uncertainty, or of a fixed σ) or jittered triangulation
//!   (Delaunay density averaged over jittered copies) — as a float32 TIFF
//!   with its pixel size, or a PNG with a perceptual colour map (3-D tables
//!   coloured by z, with a colour bar), percentile contrast and a scale bar.
//! - [`filter`]: a small expression language over a table's columns.
//! - [`merge`]: events over consecutive frames linked and merged.
//! - [`drift`]: drift by redundant cross-correlation, or from fiducial
//!   beads ([`fiducial`]).

pub mod drift;
pub mod fiducial;
pub mod filter;
mod fourier;
pub mod frc;
pub mod merge;
pub mod render;

/// What can go wrong; one line, naming what the user gave.
#[derive(Debug, thiserror::Error)]
pub enum PostError {
    /// A request that cannot be met (bad option, empty region, …).
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Io(#[from] smlm_io::IoError),
}
