//! Localization tables as Apache Parquet (cargo feature `parquet`).
//!
//! The columns are those of the CSV table ([`crate::table::LOC_HEADER`],
//! [`crate::table::LOC_HEADER_3D`], plus `group_size` or the merged
//! `detections`, `first_frame`, `last_frame`), with the same names (units
//! in brackets, e.g. `x [nm]`), so pandas and polars users see the same
//! columns as in the CSV file. Types: `id`, `frame`, `first_frame`,
//! `last_frame` and `dof` are Int64 (frames 1-based, as in the CSV table);
//! `iterations`, `status`, `saturated_px`, `group_size` and `detections`
//! are UInt32; everything else is Float64, so values round-trip bit-exactly
//! (NaN included). Each field carries a `unit` metadata entry, and the
//! schema's key-value metadata has `smlm.units` (a JSON object column →
//! unit), and, when known, `smlm.pixel_size_nm`, `smlm.width_px`,
//! `smlm.height_px`, `smlm.frames`. zstd compression, row groups of
//! [`ROW_GROUP_ROWS`] rows written as the rows stream in; the file appears
//! at its path only on `finish` (see [`AtomicFile`]).

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::types::{
    Float32Type, Float64Type, Int16Type, Int32Type, Int64Type, Int8Type, UInt16Type, UInt32Type, UInt64Type, UInt8Type,
};
use arrow_array::{
    Array, ArrayRef, ArrowPrimitiveType, Float64Array, Int64Array, PrimitiveArray, RecordBatch, UInt32Array,
};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;
use smlm_core::{LocSink, LocStatus, Localization};

use crate::columns::TableColumns;
use crate::columns::{columns, Get, Row};
use crate::picasso_hdf5::PicassoMeta;
use crate::{AtomicFile, IoError};

/// Rows per row group (and per batch handed to the Parquet writer).
pub const ROW_GROUP_ROWS: usize = 65_536;

/// A column's buffered values.
enum Buf {
    F(Vec<f64>),
    I(Vec<i64>),
    U(Vec<u32>),
}

/// Streams localizations to a Parquet file that appears only on `finish`.
pub struct ParquetLocWriter {
    path: PathBuf,
    out: Option<ArrowWriter<AtomicFile>>,
    schema: SchemaRef,
    cols: Vec<(Get, Buf)>,
    buffered: usize,
    rows: u64,
    merged: bool,
}

impl std::fmt::Debug for ParquetLocWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetLocWriter")
            .field("path", &self.path)
            .field("rows", &self.rows)
            .field("open", &self.out.is_some())
            .finish()
    }
}

/// A Parquet error as a one-line message.
fn one_line(e: impl std::fmt::Display) -> String {
    e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A JSON string literal.
fn json_str(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            c if (c as u32) < 0x20 => o.push_str(&format!("\\u{:04x}", c as u32)),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

impl ParquetLocWriter {
    /// Creates the (temporary) output with the columns `cols`; `meta`, when
    /// known, goes into the schema metadata (pixel size, image size, frames).
    pub fn create(path: &Path, cols: TableColumns, meta: Option<PicassoMeta>) -> Result<Self, IoError> {
        let merged = cols.merged;
        let spec = columns(cols);
        let fields: Vec<Field> = spec
            .iter()
            .map(|&(name, unit, g)| {
                let t = match g {
                    Get::F(_) => DataType::Float64,
                    Get::I(_) => DataType::Int64,
                    Get::U(_) => DataType::UInt32,
                };
                let f = Field::new(name, t, false);
                if unit.is_empty() {
                    f
                } else {
                    f.with_metadata(HashMap::from([("unit".to_string(), unit.to_string())]))
                }
            })
            .collect();
        let units = spec
            .iter()
            .map(|&(n, u, _)| format!("{}: {}", json_str(n), json_str(u)))
            .collect::<Vec<_>>()
            .join(", ");
        let mut md = HashMap::from([
            ("smlm.units".to_string(), format!("{{{units}}}")),
            (
                "smlm.frames_base".to_string(),
                "1 (frame, first_frame, last_frame are 1-based)".to_string(),
            ),
        ]);
        if let Some(m) = meta {
            md.insert("smlm.pixel_size_nm".into(), format!("{:?}", m.pixel_size_nm));
            md.insert("smlm.width_px".into(), m.width_px.to_string());
            md.insert("smlm.height_px".into(), m.height_px.to_string());
            md.insert("smlm.frames".into(), m.frames.to_string());
        }
        let schema = Arc::new(Schema::new(fields).with_metadata(md));
        // Floats byte-stream-split (zstd then compresses the exponent and
        // high mantissa bytes of each value together), integers delta-coded;
        // no dictionaries (fit results rarely repeat).
        let mut props = WriterProperties::builder().set_dictionary_enabled(false);
        for &(name, _, g) in &spec {
            let enc = match g {
                Get::F(_) => Encoding::BYTE_STREAM_SPLIT,
                Get::I(_) | Get::U(_) => Encoding::DELTA_BINARY_PACKED,
            };
            props = props.set_column_encoding(ColumnPath::from(name), enc);
        }
        let props = props
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).unwrap_or_default()))
            .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
            .set_created_by(format!("smlm {}", env!("CARGO_PKG_VERSION")))
            .build();
        let file = AtomicFile::create(path)?;
        let out = ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(|e| IoError::BadInput {
            path: path.to_path_buf(),
            detail: one_line(e),
        })?;
        let cols = spec
            .iter()
            .map(|&(_, _, g)| {
                let b = match g {
                    Get::F(_) => Buf::F(Vec::with_capacity(ROW_GROUP_ROWS)),
                    Get::I(_) => Buf::I(Vec::with_capacity(ROW_GROUP_ROWS)),
                    Get::U(_) => Buf::U(Vec::with_capacity(ROW_GROUP_ROWS)),
                };
                (g, b)
            })
            .collect();
        Ok(ParquetLocWriter {
            path: path.to_path_buf(),
            out: Some(out),
            schema,
            cols,
            buffered: 0,
            rows: 0,
            merged,
        })
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Writes one merged event: `loc` (its frame the first), how many
    /// localizations it merges and its last frame (0-based).
    pub fn push_merged(&mut self, loc: &Localization, detections: u32, last_frame: usize) -> Result<(), IoError> {
        if !self.merged {
            return Err(IoError::BadInput {
                path: self.path.clone(),
                detail: "not a table of merged events".into(),
            });
        }
        self.push_row(loc, detections, last_frame)
    }

    fn finished(&self) -> IoError {
        IoError::BadInput {
            path: self.path.clone(),
            detail: "the table was already finished".into(),
        }
    }

    fn write_err(&self, e: impl std::fmt::Display) -> IoError {
        IoError::Write {
            path: self.path.clone(),
            err: std::io::Error::other(one_line(e)),
        }
    }

    fn push_row(&mut self, loc: &Localization, detections: u32, last_frame: usize) -> Result<(), IoError> {
        if self.out.is_none() {
            return Err(self.finished());
        }
        let r = Row {
            loc,
            id: self.rows + 1,
            detections,
            last_frame,
        };
        for (g, b) in &mut self.cols {
            match (g, b) {
                (Get::F(f), Buf::F(v)) => v.push(f(&r)),
                (Get::I(f), Buf::I(v)) => v.push(f(&r)),
                (Get::U(f), Buf::U(v)) => v.push(f(&r)),
                // The buffers are made from the getters: never reached.
                _ => {}
            }
        }
        self.rows += 1;
        self.buffered += 1;
        if self.buffered >= ROW_GROUP_ROWS {
            self.flush_batch()?;
        }
        Ok(())
    }

    /// Hands the buffered rows to the Parquet writer as one row group.
    fn flush_batch(&mut self) -> Result<(), IoError> {
        if self.buffered == 0 {
            return Ok(());
        }
        let arrays: Vec<ArrayRef> = self
            .cols
            .iter_mut()
            .map(|(_, b)| -> ArrayRef {
                match b {
                    Buf::F(v) => Arc::new(Float64Array::from(std::mem::take(v))),
                    Buf::I(v) => Arc::new(Int64Array::from(std::mem::take(v))),
                    Buf::U(v) => Arc::new(UInt32Array::from(std::mem::take(v))),
                }
            })
            .collect();
        self.buffered = 0;
        let batch = RecordBatch::try_new(self.schema.clone(), arrays).map_err(|e| self.write_err(e))?;
        let res = match self.out.as_mut() {
            Some(w) => w.write(&batch).and_then(|_| w.flush()),
            None => return Err(self.finished()),
        };
        res.map_err(|e| self.write_err(e))
    }
}

impl LocSink for ParquetLocWriter {
    type Error = IoError;

    fn push(&mut self, loc: &Localization) -> Result<(), IoError> {
        self.push_row(loc, 1, loc.frame)
    }

    /// Writes the last row group and the footer, and renames the table into place.
    fn finish(&mut self) -> Result<(), IoError> {
        if self.out.is_none() {
            return Err(self.finished());
        }
        self.flush_batch()?;
        let Some(w) = self.out.take() else {
            return Err(self.finished());
        };
        let file = w.into_inner().map_err(|e| self.write_err(e))?;
        file.commit()
    }
}

/// A numeric column as optional f64 values (None for nulls); Err for a
/// column that is not numeric.
fn numbers(a: &dyn Array) -> Result<Vec<Option<f64>>, String> {
    fn conv<T: ArrowPrimitiveType>(a: &dyn Array, f: fn(T::Native) -> f64) -> Option<Vec<Option<f64>>> {
        a.as_any()
            .downcast_ref::<PrimitiveArray<T>>()
            .map(|p| p.iter().map(|v| v.map(f)).collect())
    }
    let v = match a.data_type() {
        DataType::Float64 => conv::<Float64Type>(a, |x| x),
        DataType::Float32 => conv::<Float32Type>(a, f64::from),
        DataType::Int64 => conv::<Int64Type>(a, |x| x as f64),
        DataType::Int32 => conv::<Int32Type>(a, f64::from),
        DataType::Int16 => conv::<Int16Type>(a, f64::from),
        DataType::Int8 => conv::<Int8Type>(a, f64::from),
        DataType::UInt64 => conv::<UInt64Type>(a, |x| x as f64),
        DataType::UInt32 => conv::<UInt32Type>(a, f64::from),
        DataType::UInt16 => conv::<UInt16Type>(a, f64::from),
        DataType::UInt8 => conv::<UInt8Type>(a, f64::from),
        _ => None,
    };
    v.ok_or_else(|| format!("has type {}, expected numbers", a.data_type()))
}

/// Reads a localization table written by [`ParquetLocWriter`] (or by
/// pandas/polars with the same column names): columns by name, `frame`
/// (1-based), `x [nm]` and `y [nm]` required; absent columns default as in
/// [`crate::read_locs_csv`]; nulls in float columns read as NaN. Returns the
/// metadata of the schema when it has the pixel size, image size and frames.
///
/// The `parquet` crate (60.2) panics on some corrupt pages (e.g. "Num of
/// bytes exceed MAX_VLQ_BYTE_LEN"): the decoding runs under
/// `catch_unwind`, with the panic message silenced on this thread, and such
/// a file is an [`IoError::Parquet`] like any other corrupt one.
pub fn read_parquet_table(path: &Path) -> Result<(Vec<Localization>, Option<PicassoMeta>), IoError> {
    quiet_panic_hook();
    QUIET.with(|q| q.set(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read_unguarded(path)));
    QUIET.with(|q| q.set(false));
    r.unwrap_or_else(|_| {
        Err(IoError::Parquet {
            path: path.to_path_buf(),
            detail: "corrupt data (the Parquet decoder failed)".into(),
        })
    })
}

thread_local! {
    /// Set while this thread decodes a Parquet file: panics are not printed.
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Installs (once) a panic hook that stays silent on a thread decoding a
/// Parquet file and otherwise calls the previous hook.
fn quiet_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(|q| q.get()) {
                prev(info);
            }
        }));
    });
}

fn read_unguarded(path: &Path) -> Result<(Vec<Localization>, Option<PicassoMeta>), IoError> {
    let file = File::open(path).map_err(|err| IoError::Open {
        what: "table",
        path: path.to_path_buf(),
        err,
    })?;
    if file.metadata().map(|m| m.len() == 0).unwrap_or(false) {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
        });
    }
    let bad = |detail: String| IoError::Parquet {
        path: path.to_path_buf(),
        detail,
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| bad(one_line(e)))?;
    let schema = builder.schema().clone();
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    let find = |alts: &[&str]| alts.iter().find_map(|n| names.iter().position(|h| h == n));
    let required = |n: &str| {
        find(&[n]).ok_or_else(|| {
            bad(format!(
                "the table has no \"{n}\" column (it has {})",
                names.iter().map(|n| format!("\"{n}\"")).collect::<Vec<_>>().join(", ")
            ))
        })
    };
    let frame = required("frame")?;
    let x = required("x [nm]")?;
    let y = required("y [nm]")?;
    let opt = |n: &str| find(&[n]);
    let (sigma, photons, offset, bkgstd) = (
        opt("sigma [nm]"),
        opt("intensity [photon]"),
        opt("offset [photon]"),
        opt("bkgstd [photon]"),
    );
    let unc = find(&["uncertainty_xy [nm]", "uncertainty [nm]"]);
    let (unc_x, unc_y, crlb_x, crlb_y) = (
        opt("uncertainty_x [nm]"),
        opt("uncertainty_y [nm]"),
        opt("crlb_x [nm]"),
        opt("crlb_y [nm]"),
    );
    let (z, unc_z, crlb_z, unc_n) = (
        opt("z [nm]"),
        opt("uncertainty_z [nm]"),
        opt("crlb_z [nm]"),
        opt("intensity_err [photon]"),
    );
    let (snr, chi2, dof, iterations) = (opt("snr"), opt("chi2"), opt("dof"), opt("iterations"));
    let (status, saturated, group) = (opt("status"), opt("saturated_px"), opt("group_size"));

    let meta = {
        let md = &schema.metadata;
        let num = |k: &str| md.get(k).and_then(|v| v.trim().parse::<f64>().ok());
        let int = |k: &str| md.get(k).and_then(|v| v.trim().parse::<u64>().ok());
        match (
            num("smlm.pixel_size_nm"),
            int("smlm.width_px"),
            int("smlm.height_px"),
            int("smlm.frames"),
        ) {
            (Some(p), Some(w), Some(h), Some(f)) if p.is_finite() && p > 0.0 => Some(PicassoMeta {
                width_px: w,
                height_px: h,
                frames: f,
                pixel_size_nm: p,
            }),
            _ => None,
        }
    };

    let rows_declared = builder.metadata().file_metadata().num_rows();
    let reader = builder
        .with_batch_size(ROW_GROUP_ROWS)
        .build()
        .map_err(|e| bad(one_line(e)))?;
    // The declared row count is untrusted: cap the up-front allocation.
    let mut locs = Vec::with_capacity(usize::try_from(rows_declared).unwrap_or(0).min(1 << 20));
    let mut row0 = 0usize;
    for batch in reader {
        let batch = batch.map_err(|e| bad(one_line(e)))?;
        let n = batch.num_rows();
        let col = |i: Option<usize>| -> Result<Option<Vec<Option<f64>>>, IoError> {
            match i {
                None => Ok(None),
                Some(i) => {
                    let name = names.get(i).copied().unwrap_or("?");
                    let a = batch
                        .columns()
                        .get(i)
                        .ok_or_else(|| bad(format!("column \"{name}\" is missing from a row group")))?;
                    let v = numbers(a.as_ref()).map_err(|d| bad(format!("column \"{name}\" {d}")))?;
                    if v.len() != n {
                        return Err(bad(format!("column \"{name}\" has {} rows, expected {n}", v.len())));
                    }
                    Ok(Some(v))
                }
            }
        };
        let float = |v: &Option<Vec<Option<f64>>>, r: usize| -> f64 {
            v.as_ref().and_then(|v| v.get(r).copied().flatten()).unwrap_or(f64::NAN)
        };
        // A whole number ≥ min (below 9e15, as the CSV reader), or None when the column is absent.
        let count = |v: &Option<Vec<Option<f64>>>, r: usize, name: &str, min: f64| -> Result<Option<u64>, IoError> {
            let Some(v) = v else { return Ok(None) };
            match v.get(r).copied().flatten() {
                Some(x) if x.is_finite() && x.fract() == 0.0 && x >= min && x < 9.0e15 => Ok(Some(x as u64)),
                Some(x) => Err(bad(format!(
                    "row {}: column \"{name}\": expected a whole number ≥ {min}, got {x}",
                    row0 + r + 1
                ))),
                None => Err(bad(format!("row {}: column \"{name}\" is null", row0 + r + 1))),
            }
        };
        let small = |v: Option<u64>, r: usize, name: &str| -> Result<Option<u32>, IoError> {
            v.map(|n| {
                u32::try_from(n).map_err(|_| bad(format!("row {}: column \"{name}\": {n} is too large", row0 + r + 1)))
            })
            .transpose()
        };
        let c_frame = col(Some(frame))?;
        let (c_x, c_y, c_z) = (col(Some(x))?, col(Some(y))?, col(z)?);
        let (c_sigma, c_ph, c_off, c_bs) = (col(sigma)?, col(photons)?, col(offset)?, col(bkgstd)?);
        let (c_unc, c_ux, c_uy, c_uz) = (col(unc)?, col(unc_x)?, col(unc_y)?, col(unc_z)?);
        let (c_cx, c_cy, c_cz, c_un) = (col(crlb_x)?, col(crlb_y)?, col(crlb_z)?, col(unc_n)?);
        let (c_snr, c_chi2, c_dof, c_it) = (col(snr)?, col(chi2)?, col(dof)?, col(iterations)?);
        let (c_st, c_sat, c_gs) = (col(status)?, col(saturated)?, col(group)?);
        for r in 0..n {
            let u = float(&c_unc, r);
            let f = count(&c_frame, r, "frame", 1.0)?.unwrap_or(1);
            let status = match count(&c_st, r, "status", 0.0)? {
                None => LocStatus::Ok,
                Some(s) => u8::try_from(s).ok().and_then(LocStatus::from_code).ok_or_else(|| {
                    bad(format!(
                        "row {}: column \"status\": expected a code from 0 to {}, got {s}",
                        row0 + r + 1,
                        LocStatus::ALL.len() - 1
                    ))
                })?,
            };
            locs.push(Localization {
                frame: usize::try_from(f - 1)
                    .map_err(|_| bad(format!("row {}: frame {f} is too large", row0 + r + 1)))?,
                x_nm: float(&c_x, r),
                y_nm: float(&c_y, r),
                z_nm: float(&c_z, r),
                unc_z_nm: float(&c_uz, r),
                crlb_z_nm: float(&c_cz, r),
                sigma_nm: float(&c_sigma, r),
                photons: float(&c_ph, r),
                background: float(&c_off, r),
                bkgstd: float(&c_bs, r),
                unc_x_nm: if c_ux.is_some() { float(&c_ux, r) } else { u },
                unc_y_nm: if c_uy.is_some() { float(&c_uy, r) } else { u },
                crlb_x_nm: float(&c_cx, r),
                crlb_y_nm: float(&c_cy, r),
                unc_photons: float(&c_un, r),
                chi2: float(&c_chi2, r),
                dof: count(&c_dof, r, "dof", 0.0)?.unwrap_or(0) as usize,
                iterations: small(count(&c_it, r, "iterations", 0.0)?, r, "iterations")?.unwrap_or(0),
                status,
                saturated_px: small(count(&c_sat, r, "saturated_px", 0.0)?, r, "saturated_px")?.unwrap_or(0),
                snr: float(&c_snr, r),
                group_size: small(count(&c_gs, r, "group_size", 1.0)?, r, "group_size")?.unwrap_or(1),
            });
        }
        row0 += n;
    }
    Ok((locs, meta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loc(i: usize) -> Localization {
        let f = i as f64;
        Localization {
            frame: i / 3,
            x_nm: 1_234.567_891_234_5 + f * 0.1 + 1e-9,
            y_nm: -(f * std::f64::consts::PI),
            z_nm: if i.is_multiple_of(5) {
                f64::NAN
            } else {
                f * 7.25 - 300.0
            },
            unc_z_nm: 12.0 + f / 3.0,
            crlb_z_nm: 11.0 + f / 7.0,
            sigma_nm: 130.0 + f.sin(),
            photons: 1e3 * (f + 1.0).sqrt(),
            background: if i.is_multiple_of(7) {
                f64::INFINITY
            } else {
                10.0 / (f + 1.0)
            },
            bkgstd: 3.1,
            unc_x_nm: 5.0 + f / 11.0,
            unc_y_nm: 6.0 + f / 13.0,
            crlb_x_nm: 4.0 + f / 17.0,
            crlb_y_nm: f64::NAN,
            unc_photons: 31.0,
            chi2: f64::MIN_POSITIVE * f,
            dof: 45 + i % 3,
            iterations: (i % 40) as u32,
            status: LocStatus::ALL[i % LocStatus::ALL.len()],
            saturated_px: (i % 4) as u32,
            snr: f64::MAX / (f + 1.0),
            group_size: 1 + (i % 3) as u32,
        }
    }

    /// Field-by-field, bits for floats (NaN == NaN).
    fn assert_same(a: &Localization, b: &Localization, z: bool, group: bool) {
        let bits = |l: &Localization| {
            let mut v = vec![
                l.x_nm,
                l.y_nm,
                l.sigma_nm,
                l.photons,
                l.background,
                l.bkgstd,
                l.unc_x_nm,
                l.unc_y_nm,
                l.crlb_x_nm,
                l.crlb_y_nm,
                l.unc_photons,
                l.chi2,
                l.snr,
            ];
            if z {
                v.extend([l.z_nm, l.unc_z_nm, l.crlb_z_nm]);
            }
            v.into_iter().map(f64::to_bits).collect::<Vec<_>>()
        };
        assert_eq!(bits(a), bits(b), "{a:?} vs {b:?}");
        assert_eq!(
            (a.frame, a.dof, a.iterations, a.status, a.saturated_px),
            (b.frame, b.dof, b.iterations, b.status, b.saturated_px)
        );
        if group {
            assert_eq!(a.group_size, b.group_size);
        } else {
            assert_eq!(b.group_size, 1);
        }
        if !z {
            assert!(b.z_nm.is_nan() && b.unc_z_nm.is_nan() && b.crlb_z_nm.is_nan());
        }
    }

    fn write(path: &Path, cols: TableColumns, locs: &[Localization], meta: Option<PicassoMeta>) {
        let mut w = ParquetLocWriter::create(path, cols, meta).unwrap();
        for (i, l) in locs.iter().enumerate() {
            if cols.merged {
                w.push_merged(l, 2 + i as u32, l.frame + 3).unwrap();
            } else {
                w.push(l).unwrap();
            }
        }
        assert!(!path.exists(), "the table appears only on finish");
        w.finish().unwrap();
        assert!(w.finish().is_err());
    }

    #[test]
    fn parquet_round_trip_is_bit_exact_2d_3d_group_merged() {
        let t = tempfile::tempdir().unwrap();
        // More than one row group.
        let locs: Vec<Localization> = (0..ROW_GROUP_ROWS + 1234).map(loc).collect();
        let meta = PicassoMeta {
            width_px: 64,
            height_px: 32,
            frames: 100_000,
            pixel_size_nm: 108.3,
        };
        for (three_d, group_size, merged) in [
            (false, false, false),
            (true, false, false),
            (false, true, false),
            (true, true, false),
            (false, false, true),
            (true, false, true),
        ] {
            let cols = TableColumns {
                three_d,
                group_size,
                merged,
            };
            let path = t.path().join(format!("t{three_d}{group_size}{merged}.parquet"));
            write(&path, cols, &locs, Some(meta));
            let (back, m) = read_parquet_table(&path).unwrap();
            assert_eq!(m, Some(meta));
            assert_eq!(back.len(), locs.len());
            for (a, b) in locs.iter().zip(&back) {
                assert_same(a, b, three_d, group_size && !merged);
            }
        }
        // No rows, no metadata.
        let path = t.path().join("empty.parquet");
        write(&path, TableColumns::default(), &[], None);
        assert_eq!(read_parquet_table(&path).unwrap(), (vec![], None));
    }

    #[test]
    fn parquet_schema_has_csv_names_types_and_units() {
        let t = tempfile::tempdir().unwrap();
        let path = t.path().join("s.parquet");
        let cols = TableColumns {
            three_d: true,
            group_size: false,
            merged: true,
        };
        write(&path, cols, &[loc(1), loc(2)], None);
        let b = ParquetRecordBatchReaderBuilder::try_new(File::open(&path).unwrap()).unwrap();
        let s = b.schema().clone();
        let names: Vec<String> = s.fields().iter().map(|f| format!("\"{}\"", f.name())).collect();
        let expect = format!(
            "{},\"detections\",\"first_frame\",\"last_frame\"",
            crate::table::LOC_HEADER_3D
        );
        assert_eq!(names.join(","), expect);
        let ty = |n: &str| s.field_with_name(n).unwrap().data_type().clone();
        assert_eq!(ty("frame"), DataType::Int64);
        assert_eq!(ty("x [nm]"), DataType::Float64);
        assert_eq!(ty("status"), DataType::UInt32);
        assert_eq!(ty("detections"), DataType::UInt32);
        let unit = s.field_with_name("x [nm]").unwrap().metadata().get("unit").cloned();
        assert_eq!(unit.as_deref(), Some("nm"));
        let units = s.metadata.get("smlm.units").unwrap();
        assert!(
            units.starts_with("{\"id\": \"\", \"frame\": \"\", \"x [nm]\": \"nm\""),
            "{units}"
        );
        assert!(units.contains("\"intensity [photon]\": \"photon\""), "{units}");
        // Merged: frame and first_frame 1-based, last_frame as pushed.
        let batch = b.build().unwrap().next().unwrap().unwrap();
        let col = |n: &str| {
            let i = s.index_of(n).unwrap();
            batch
                .column(i)
                .as_any()
                .downcast_ref::<Int64Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        assert_eq!(col("frame"), vec![1, 1]);
        assert_eq!(col("first_frame"), vec![1, 1]);
        assert_eq!(col("last_frame"), vec![4, 4]);
        assert_eq!(col("id"), vec![1, 2]);
    }

    #[test]
    fn parquet_corrupt_and_truncated_files_are_errors_not_panics() {
        let t = tempfile::tempdir().unwrap();
        let path = t.path().join("good.parquet");
        let cols = TableColumns {
            three_d: true,
            group_size: true,
            merged: false,
        };
        let locs: Vec<Localization> = (0..3000).map(loc).collect();
        write(&path, cols, &locs, None);
        let good = std::fs::read(&path).unwrap();
        let bad = t.path().join("bad.parquet");
        let check = |bytes: &[u8], what: &str| {
            std::fs::write(&bad, bytes).unwrap();
            match read_parquet_table(&bad) {
                Ok((l, _)) => assert!(l.len() <= locs.len() * 2, "{what}: {} rows", l.len()),
                Err(e) => {
                    let m = e.to_string();
                    assert!(!m.contains('\n'), "{what}: {m}");
                    assert!(m.contains("bad.parquet"), "{what}: {m}");
                }
            }
        };
        // xorshift: reproducible.
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for k in 0..1000 {
            let mut b = good.clone();
            // One to four flipped bytes; every fourth case near the footer.
            for _ in 0..1 + k % 4 {
                let n = b.len();
                let i = if k % 4 == 0 {
                    n - 1 - (next() as usize % 400.min(n))
                } else {
                    next() as usize % n
                };
                b[i] ^= 1 + (next() % 255) as u8;
            }
            check(&b, &format!("flip {k}"));
        }
        for _ in 0..200 {
            let n = next() as usize % good.len();
            check(&good[..n], &format!("truncated to {n}"));
        }
        std::fs::write(&bad, b"").unwrap();
        assert!(matches!(read_parquet_table(&bad), Err(IoError::Empty { .. })));
        std::fs::write(&bad, b"frame,x,y\n1,2,3\n").unwrap();
        let m = read_parquet_table(&bad).unwrap_err().to_string();
        assert!(m.contains("not a readable Parquet table"), "{m}");
    }

    /// Write speed and size of 10⁶ rows, Parquet vs CSV:
    /// `cargo test --release -p smlm-io --features parquet --lib parquet_vs_csv -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn parquet_vs_csv_speed_and_size() {
        let t = tempfile::tempdir().unwrap();
        // Realistic values: a fit's noisy floats, not the smooth test rows.
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut u = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let locs: Vec<Localization> = (0..1_000_000)
            .map(|i| Localization {
                frame: i / 100,
                x_nm: u() * 20_000.0,
                y_nm: u() * 20_000.0,
                sigma_nm: 100.0 + 10.0 * u(),
                photons: 500.0 + 2000.0 * u(),
                background: 20.0 + u(),
                bkgstd: 4.5 + 0.1 * u(),
                unc_x_nm: 5.0 + u(),
                unc_y_nm: 5.0 + u(),
                crlb_x_nm: 5.0 + u(),
                crlb_y_nm: 5.0 + u(),
                unc_photons: 50.0 + 10.0 * u(),
                chi2: 100.0 + 30.0 * u(),
                dof: 116,
                iterations: 3 + (u() * 3.0) as u32,
                snr: 20.0 + u(),
                z_nm: f64::NAN,
                unc_z_nm: f64::NAN,
                crlb_z_nm: f64::NAN,
                group_size: 1,
                ..Default::default()
            })
            .collect();
        let pq = t.path().join("a.parquet");
        let csv = t.path().join("a.csv");
        let t0 = std::time::Instant::now();
        write(&pq, TableColumns::default(), &locs, None);
        let t_pq = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let mut w = crate::CsvLocWriter::create(&csv).unwrap();
        for l in &locs {
            w.push(l).unwrap();
        }
        w.finish().unwrap();
        let t_csv = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let back = read_parquet_table(&pq).unwrap().0;
        let r_pq = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let back_csv = crate::read_locs_csv(&csv).unwrap();
        let r_csv = t0.elapsed().as_secs_f64();
        assert_eq!((back.len(), back_csv.len()), (locs.len(), locs.len()));
        let mb = |p: &Path| std::fs::metadata(p).unwrap().len() as f64 / 1e6;
        eprintln!(
            "10^6 rows: Parquet write {t_pq:.2} s, read {r_pq:.2} s, {:.1} MB; CSV write {t_csv:.2} s, read {r_csv:.2} s, {:.1} MB",
            mb(&pq),
            mb(&csv)
        );
    }
}
