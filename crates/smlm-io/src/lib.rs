//! File formats of smlm: reading camera movies (multi-page TIFF and
//! BigTIFF, including ImageJ and OME-TIFF stacks) as a
//! [`smlm_core::FrameSource`], writing TIFF stacks and float32 maps, the
//! camera directory (`camera.toml` + offset/variance/flat-field/blemish
//! maps) that describes an sCMOS camera, and localization / ground-truth
//! tables as ThunderSTORM-compatible CSV.
//!
//! Every writer goes through [`AtomicFile`], so a failed run never leaves a
//! half-written output. Every error is an [`IoError`] whose message is one
//! line naming the file.

#![deny(unsafe_code)]

pub mod atomic;
pub mod camera_dir;
mod error;
pub mod psf_file;
pub mod record;
pub mod split_file;
pub mod table;
mod tiff_parse;
pub mod tiff_source;
pub mod tiff_write;

pub use atomic::AtomicFile;
pub use camera_dir::{load_camera, read_camera_toml, write_camera, write_camera_toml, CameraToml};
pub use error::IoError;
pub use psf_file::{read_psf, write_psf, PsfFile, SplineSamples};
pub use record::{Record, Value};
pub use split_file::{read_split, read_split_csv, write_split, write_split_csv, SplitFile};
pub use table::{read_locs_csv, read_truth_csv, write_truth_csv, CsvLocWriter};
pub use tiff_source::{Hyperstack, TiffSource};
pub use tiff_write::{read_map, write_map_f32, StackWriter};
