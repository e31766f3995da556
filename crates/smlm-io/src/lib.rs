//! File formats of smlm: reading camera movies (multi-page TIFF and
//! BigTIFF, including ImageJ and OME-TIFF stacks) as a
//! [`smlm_core::FrameSource`] with their acquisition metadata ([`ome`]), writing TIFF stacks and float32 maps, the
//! camera directory (`camera.toml` + offset/variance/flat-field/blemish
//! maps) that describes an sCMOS camera, and localization / ground-truth
//! tables as ThunderSTORM-compatible CSV, Picasso HDF5 (`/locs` + `.yaml`)
//! or, with the cargo feature `parquet`, Apache Parquet.
//!
//! Every writer goes through [`AtomicFile`], so a failed run never leaves a
//! half-written output. Every error is an [`IoError`] whose message is one
//! line naming the file.

#![deny(unsafe_code)]

pub mod atomic;
pub mod camera_dir;
pub mod columns;
mod error;
#[doc(hidden)]
pub mod fuzz;
pub mod ome;
#[cfg(feature = "parquet")]
pub mod parquet_table;
pub mod partial;
pub mod picasso_hdf5;
pub mod psf_file;
pub mod record;
pub mod split_file;
pub mod table;
pub mod table_format;
mod tiff_parse;
pub mod tiff_source;
pub mod tiff_write;

pub use atomic::AtomicFile;
pub use camera_dir::{load_camera, read_camera_toml, write_camera, write_camera_toml, CameraToml};
pub use columns::TableColumns;
pub use error::IoError;
pub use ome::MovieMetadata;
#[cfg(feature = "parquet")]
pub use parquet_table::{read_parquet_table, ParquetLocWriter};
pub use partial::{Checkpoint, PartialPaths, PartialTable};
pub use picasso_hdf5::{
    read_picasso_hdf5, read_sidecar, write_picasso_hdf5, write_picasso_hdf5_merged, PicassoHdf5Writer, PicassoMeta,
};
pub use psf_file::{read_psf, write_psf, PsfFile, SplineSamples};
pub use record::{Record, Value};
pub use split_file::{read_split, read_split_csv, write_split, write_split_csv, SplitFile};
pub use table::{read_locs_csv, read_truth_csv, write_truth_csv, CsvLocWriter};
pub use table_format::{read_table, read_table_meta, write_table, TableFormat, TableWriter};
pub use tiff_source::{read_metadata, Hyperstack, TiffSource};
pub use tiff_write::{read_map, write_map_f32, StackWriter};
