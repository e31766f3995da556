//! Fitting of single-molecule images: PSF models, estimators and the
//! Levenberg–Marquardt solver, written once over `PsfModel × Estimator`.
//!
//! - [`PsfModel`]: expected e⁻ per pixel and its Jacobian (analytic).
//! - [`Estimator`]: how data and model become a cost: [`Wls`] (the paper's
//!   weighted least squares, eq. 9–10) or [`Mle`] (the sCMOS MLE of Huang et
//!   al. 2013, shifted Poisson).
//! - [`fit`]: Levenberg–Marquardt with no heap allocation per fit;
//!   [`FitBatch`]: the same fits, eight at a time in SIMD lanes, for any
//!   model that evaluates lanes ([`LaneModel`]: the 2-D and the astigmatic
//!   Gaussian, bit for bit as their single fits).
//! - [`fisher`]/[`crlb`]: Cramér–Rao bounds under Poisson + per-pixel read noise.
//! - [`Spline3d`]: the 3-D PSF of a bead calibration as an interpolating cubic
//!   spline ([`SplinePsf`] of a [`PsfVolume`]; Babcock & Zhuang 2017, Li et al. 2018).
//! - [`MultiGauss2d`]: k overlapping emitters of one known width;
//!   [`MultiGauss2dSigma`]: the same with the width free (to measure it).
//! - [`TwoColor`]: one emitter in the two channels of a split view
//!   (ratiometric multi-colour), over the channels' ROIs stacked.

// Index loops mirror the maths; `!(a > b)` comparisons deliberately catch NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod astig;
pub mod batch;
pub mod estimator;
pub mod fastmath;
pub mod gauss2d;
pub mod gauss2d_elliptic;
pub mod gauss2d_fixed;
pub mod gauss2d_plane;
pub mod linalg;
pub mod lm;
pub mod model;
pub mod multi;
pub mod multi_sigma;
pub mod separable_lanes;
pub mod spline;
pub mod two_color;

pub use astig::{Astig3d, AstigCalibration, DefocusCurve};
pub use batch::{FitBatch, LaneModel};
pub use estimator::{Estimator, EstimatorKind, Mle, Wls};
pub use gauss2d::Gauss2d;
pub use gauss2d_elliptic::Gauss2dElliptic;
pub use gauss2d_fixed::Gauss2dFixedSigma;
pub use gauss2d_plane::Gauss2dPlane;
pub use lm::{crlb, fisher, fit, fit_within, FitOutput, FitStatus, LmConfig, PositionBox};
pub use model::{NormalEq, PsfModel, Roi};
pub use multi::MultiGauss2d;
pub use multi_sigma::{fit_free_width, FreeWidthFit, MultiGauss2dSigma};
pub use spline::{PsfVolume, Spline3d, SplineLanes, SplinePsf};
pub use two_color::TwoColor;
