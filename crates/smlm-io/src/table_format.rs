//! Localization tables by file extension: `.csv` (ThunderSTORM-style, see
//! [`crate::table`]) or `.hdf5`/`.h5` (Picasso, see [`crate::picasso_hdf5`]).

use crate::columns::TableColumns;
use std::path::Path;

use smlm_core::{LocSink, Localization};

use crate::picasso_hdf5::{read_picasso_hdf5, PicassoHdf5Writer, PicassoMeta};
use crate::{read_locs_csv, CsvLocWriter, IoError};

/// The format of a table file, from its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableFormat {
    Csv,
    PicassoHdf5,
    /// Apache Parquet (readable and writable only with the `parquet` feature).
    Parquet,
}

impl TableFormat {
    /// `.hdf5`/`.h5` (any case) is Picasso HDF5, `.parquet` Parquet; anything else is CSV
    /// (smlm's tables have always been CSV whatever their name).
    pub fn of(path: &Path) -> TableFormat {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("hdf5" | "h5") => TableFormat::PicassoHdf5,
            Some("parquet") => TableFormat::Parquet,
            _ => TableFormat::Csv,
        }
    }
}

/// Reads a localization table, CSV, Picasso HDF5 or Parquet by its extension.
pub fn read_table(path: &Path) -> Result<Vec<Localization>, IoError> {
    Ok(read_table_meta(path)?.0)
}

/// [`read_table`], with the Picasso metadata of an HDF5 table (None for CSV;
/// for Parquet the pixel size, image size and frames of its schema metadata
/// when it has them).
pub fn read_table_meta(path: &Path) -> Result<(Vec<Localization>, Option<PicassoMeta>), IoError> {
    match TableFormat::of(path) {
        TableFormat::Csv => Ok((read_locs_csv(path)?, None)),
        TableFormat::PicassoHdf5 => {
            let (locs, meta) = read_picasso_hdf5(path)?;
            Ok((locs, Some(meta)))
        }
        #[cfg(feature = "parquet")]
        TableFormat::Parquet => crate::parquet_table::read_parquet_table(path),
        #[cfg(not(feature = "parquet"))]
        TableFormat::Parquet => Err(IoError::NoParquet {
            path: path.to_path_buf(),
        }),
    }
}

/// A table output, CSV, Picasso HDF5 or Parquet by the extension of its path.
#[derive(Debug)]
pub enum TableWriter {
    Csv(CsvLocWriter),
    Hdf5(PicassoHdf5Writer),
    #[cfg(feature = "parquet")]
    Parquet(Box<crate::parquet_table::ParquetLocWriter>),
}

impl TableWriter {
    /// Creates the output at `path`. An HDF5 table needs `meta` (its pixel
    /// size converts nm to Picasso's pixels); a Parquet table stores it in its
    /// schema metadata when given; a CSV table ignores it.
    pub fn create(path: &Path, cols: TableColumns, meta: Option<PicassoMeta>) -> Result<TableWriter, IoError> {
        match TableFormat::of(path) {
            TableFormat::Csv => Ok(TableWriter::Csv(if cols.merged {
                CsvLocWriter::create_merged(path, cols.three_d)?
            } else if cols.group_size {
                CsvLocWriter::create_with_group_size(path, cols.three_d)?
            } else if cols.three_d {
                CsvLocWriter::create_3d(path)?
            } else {
                CsvLocWriter::create(path)?
            })),
            TableFormat::PicassoHdf5 => {
                let meta = meta.ok_or_else(|| IoError::BadInput {
                    path: path.to_path_buf(),
                    detail: "a Picasso HDF5 table needs the pixel size (nm)".into(),
                })?;
                Ok(TableWriter::Hdf5(if cols.merged {
                    PicassoHdf5Writer::create_merged(path, meta)?
                } else {
                    PicassoHdf5Writer::create(path, meta)?
                }))
            }
            #[cfg(feature = "parquet")]
            TableFormat::Parquet => Ok(TableWriter::Parquet(Box::new(
                crate::parquet_table::ParquetLocWriter::create(path, cols, meta)?,
            ))),
            #[cfg(not(feature = "parquet"))]
            TableFormat::Parquet => Err(IoError::NoParquet {
                path: path.to_path_buf(),
            }),
        }
    }

    /// Writes one merged event (see [`CsvLocWriter::push_merged`]).
    pub fn push_merged(&mut self, loc: &Localization, detections: u32, last_frame: usize) -> Result<(), IoError> {
        match self {
            TableWriter::Csv(w) => w.push_merged(loc, detections, last_frame),
            TableWriter::Hdf5(w) => w.push_merged(loc, detections, last_frame),
            #[cfg(feature = "parquet")]
            TableWriter::Parquet(w) => w.push_merged(loc, detections, last_frame),
        }
    }
}

impl LocSink for TableWriter {
    type Error = IoError;
    fn push(&mut self, loc: &Localization) -> Result<(), IoError> {
        match self {
            TableWriter::Csv(w) => w.push(loc),
            TableWriter::Hdf5(w) => w.push(loc),
            #[cfg(feature = "parquet")]
            TableWriter::Parquet(w) => w.push(loc),
        }
    }
    fn finish(&mut self) -> Result<(), IoError> {
        match self {
            TableWriter::Csv(w) => w.finish(),
            TableWriter::Hdf5(w) => w.finish(),
            #[cfg(feature = "parquet")]
            TableWriter::Parquet(w) => w.finish(),
        }
    }
}

/// Writes `locs` to `path` (CSV, HDF5 or Parquet by extension), 3-D when any row has a z.
pub fn write_table(path: &Path, locs: &[Localization], meta: Option<PicassoMeta>) -> Result<(), IoError> {
    let cols = TableColumns {
        three_d: locs.iter().any(|l| l.z_nm.is_finite()),
        group_size: locs.iter().any(|l| l.group_size != 1),
        merged: false,
    };
    let mut w = TableWriter::create(path, cols, meta)?;
    for l in locs {
        w.push(l)?;
    }
    w.finish()
}
