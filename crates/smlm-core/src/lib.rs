//! Core types of smlm, with no I/O: the sCMOS camera model, frame sources,
//! localizations, the Gaussian filter and the calibration arithmetic.
//!
//! Units are in the names: `_adu` (camera counts), `_e` (photo-electrons),
//! `_e2` (e⁻²), `_px` (camera pixels), `_nm`.
//! Pixel (row r, column c) covers [c, c+1) × [r, r+1) in pixel coordinates,
//! so its centre is at (c + 0.5, r + 0.5).

pub mod calibrate;
pub mod camera;
pub mod cancel;
pub mod filter;
pub mod frame;
pub mod loc;
pub mod split;
pub mod stats;

pub use camera::{Camera, CameraError, CameraRoi, BLEMISH_VARIANCE_E2};
pub use frame::{clipped_window, FrameError, FrameSource, MappedU16, MemorySource, Strided};
pub use loc::{LocSink, LocStatus, Localization, TruthRow};
pub use split::{Affine, SplitLayout, SplitLoc, SplitView};
