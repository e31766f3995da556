//! The one error type of this crate.

use std::io;
use std::path::{Path, PathBuf};

use smlm_core::CameraError;
use thiserror::Error;

/// Everything that can go wrong reading or writing smlm files. The message
/// is one line, names the file and says what was wrong or expected.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum IoError {
    /// The file could not be opened (`what` is "movie", "map", …).
    #[error("cannot open {what} {}: {err}", .path.display())]
    Open {
        what: &'static str,
        path: PathBuf,
        err: io::Error,
    },
    /// Reading an open file failed.
    #[error("cannot read {}: {err}", .path.display())]
    Read { path: PathBuf, err: io::Error },
    /// The output (or its temporary file) could not be created.
    #[error("cannot create {}: {err}", .path.display())]
    Create { path: PathBuf, err: io::Error },
    /// Writing, flushing or renaming the output failed.
    #[error("cannot write {}: {err}", .path.display())]
    Write { path: PathBuf, err: io::Error },
    /// A 0-byte file.
    #[error("{} is empty (0 bytes)", .path.display())]
    Empty { path: PathBuf },
    /// No TIFF signature ("II*\0", "MM\0*" or their BigTIFF forms).
    #[error("{} is not a TIFF file", .path.display())]
    NotTiff { path: PathBuf },
    /// The file ends before data that its directories point to.
    #[error("{} is truncated: {detail}", .path.display())]
    Truncated { path: PathBuf, detail: String },
    /// A TIFF whose structure makes no sense (loops, bad tag types, …).
    #[error("{} is a corrupt TIFF file: {detail}", .path.display())]
    Corrupt { path: PathBuf, detail: String },
    /// A TIFF with no full-resolution image page.
    #[error("{} contains no image pages", .path.display())]
    NoPages { path: PathBuf },
    /// A pixel type or coding this crate does not read (RGB, 1-bit, complex, JPEG…).
    #[error("{} has an unsupported image format: {detail}", .path.display())]
    Unsupported { path: PathBuf, detail: String },
    /// A page whose size or sample type differs from page 0.
    #[error("{} mixes page formats: page {page} is {got} but page 0 is {first} (all pages must share size and sample type)", .path.display())]
    MixedPages {
        path: PathBuf,
        page: usize,
        got: String,
        first: String,
    },
    /// Frame dimensions beyond 2^28 px.
    #[error("{} has absurd frame dimensions {width}×{height} px (the limit is 2^28 px per frame)", .path.display())]
    TooLarge { path: PathBuf, width: u64, height: u64 },
    /// A compressed frame failed to decode.
    #[error("cannot decode frame {} of {}: {detail}", .frame + 1, .path.display())]
    Decode {
        path: PathBuf,
        frame: usize,
        detail: String,
    },
    /// A writer was given data of the wrong shape or in the wrong state.
    #[error("cannot write {}: {detail}", .path.display())]
    BadInput { path: PathBuf, detail: String },
    /// A configuration file (camera.toml) with a syntax or value error.
    #[error("{}: {detail}", .path.display())]
    Config { path: PathBuf, detail: String },
    /// A camera directory that is missing, incomplete or inconsistent.
    #[error("camera directory {}: {detail}", .path.display())]
    CameraDir { path: PathBuf, detail: String },
    /// Maps that the camera model rejects (NaN, negative variance, bad gain).
    #[error("invalid camera in {}: {err}", .path.display())]
    Camera { path: PathBuf, err: CameraError },
    /// A Parquet table that cannot be read (corrupt, truncated, bad columns).
    #[error("{} is not a readable Parquet table: {detail}", .path.display())]
    Parquet { path: PathBuf, detail: String },
    /// A Picasso HDF5 table that cannot be read (corrupt, truncated, bad columns).
    #[error("{} is not a readable Picasso HDF5 table: {detail}", .path.display())]
    Hdf5 { path: PathBuf, detail: String },
    /// A `.parquet` path in a build without the `parquet` feature.
    #[error("{}: this build has no Parquet support (built with --no-default-features); rebuild with `cargo build --release`", .path.display())]
    NoParquet { path: PathBuf },
    /// A malformed table row or header.
    #[error("{}, line {line}: {detail}", .path.display())]
    Csv { path: PathBuf, line: usize, detail: String },
}

impl IoError {
    /// The file or directory the error is about.
    pub fn path(&self) -> &Path {
        match self {
            IoError::Open { path, .. }
            | IoError::Read { path, .. }
            | IoError::Create { path, .. }
            | IoError::Write { path, .. }
            | IoError::Empty { path }
            | IoError::NotTiff { path }
            | IoError::Truncated { path, .. }
            | IoError::Corrupt { path, .. }
            | IoError::NoPages { path }
            | IoError::Unsupported { path, .. }
            | IoError::MixedPages { path, .. }
            | IoError::TooLarge { path, .. }
            | IoError::Decode { path, .. }
            | IoError::BadInput { path, .. }
            | IoError::Config { path, .. }
            | IoError::CameraDir { path, .. }
            | IoError::Camera { path, .. }
            | IoError::Hdf5 { path, .. }
            | IoError::Parquet { path, .. }
            | IoError::NoParquet { path }
            | IoError::Csv { path, .. } => path,
        }
    }
}
