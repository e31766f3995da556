//! A resumable localization table: while a run goes, its rows are appended
//! to a partial table beside the output, and a sidecar (`OUT.partial.toml`,
//! rewritten atomically at each checkpoint) says which frames are complete
//! and how many bytes of the partial table hold them. A run killed at any
//! point leaves the two consistent at the last checkpoint; a resumed run
//! truncates the table to that length and goes on from the next frame.
//!
//! For a CSV output the partial table (`OUT.partial.csv`) is the final
//! table itself, readable while it grows, renamed into place at the end.
//! For HDF5 and Parquet outputs it is `OUT.partial.rows`: every field of
//! each row in binary, lossless, converted into the final table at the end.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use smlm_core::{LocSink, LocStatus, Localization};

use crate::picasso_hdf5::PicassoMeta;
use crate::table::{put_loc_row, LOC_HEADER, LOC_HEADER_3D};
use crate::{AtomicFile, IoError, TableColumns, TableFormat, TableWriter};

/// The partial table and sidecar of an output `out`.
#[derive(Debug, Clone)]
pub struct PartialPaths {
    /// `OUT.partial.csv` (a CSV output) or `OUT.partial.rows` (others).
    pub table: PathBuf,
    /// `OUT.partial.toml`.
    pub sidecar: PathBuf,
}

/// `out` with its extension replaced by `partial.<ext>`.
fn beside(out: &Path, ext: &str) -> PathBuf {
    out.with_extension(format!("partial.{ext}"))
}

impl PartialPaths {
    pub fn of(out: &Path) -> PartialPaths {
        let ext = if TableFormat::of(out) == TableFormat::Csv {
            "csv"
        } else {
            "rows"
        };
        PartialPaths {
            table: beside(out, ext),
            sidecar: beside(out, "toml"),
        }
    }

    /// Any partial file of `out` that exists (either table kind, or the sidecar).
    pub fn existing(out: &Path) -> Option<PathBuf> {
        [beside(out, "toml"), beside(out, "csv"), beside(out, "rows")]
            .into_iter()
            .find(|p| p.exists())
    }

    /// Removes the partial files of `out` (those that exist).
    pub fn remove_all(out: &Path) {
        for ext in ["toml", "csv", "rows"] {
            let _ = std::fs::remove_file(beside(out, ext));
        }
    }
}

/// What the sidecar records at a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Format version of the sidecar.
    pub smlm_partial: u32,
    /// Frames complete: rows of frames `0..frames_done` are in the table.
    pub frames_done: u64,
    /// Bytes of the partial table that hold them (a resumed run truncates to it).
    pub table_bytes: u64,
    /// Rows in those bytes (the next row's `id` is `rows + 1`).
    pub rows: u64,
    /// The σ (px) edge fits were given, as `f64::to_bits` (exact), or
    /// None: σ free there.
    pub edge_sigma_bits: Option<u64>,
    /// The PSF σ (px) the run detects and fits at when it was measured on
    /// the movie (`--psf-fwhm auto`), as `f64::to_bits`; None: the given width.
    #[serde(default)]
    pub psf_sigma_bits: Option<u64>,
    /// The PSF width measurement of the run, for its record: σ (px, as
    /// `f64::to_bits`), isolated spots, frames, rounds (None: not measured).
    #[serde(default)]
    pub psf_measurement: Option<(u64, u64, u64, u64)>,
    /// The run's counts so far: candidates fitted, trusted fits, rows
    /// written, fits by status code.
    pub localizations: u64,
    pub converged: u64,
    pub written: u64,
    pub by_status: Vec<u64>,
    /// The histogram of the trusted fits' reduced cost so far, as
    /// (bin, count) of its non-empty bins (`smlm_core::stats::LogHistogram`).
    #[serde(default)]
    pub chi2_per_dof: Vec<(u16, u64)>,
    /// What a resumed run must match: option (or input) and value.
    pub identity: Vec<(String, String)>,
}

/// Version written in [`Checkpoint::smlm_partial`].
pub const PARTIAL_VERSION: u32 = 1;

impl Checkpoint {
    /// Writes the sidecar atomically (temporary file, sync, rename).
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        let text = toml::to_string(self).map_err(|e| IoError::BadInput {
            path: path.to_path_buf(),
            detail: format!("cannot encode the checkpoint: {e}"),
        })?;
        let mut f = AtomicFile::create(path)?;
        f.write_all(text.as_bytes()).map_err(|e| f.write_err(e))?;
        f.commit()
    }

    pub fn read(path: &Path) -> Result<Checkpoint, IoError> {
        let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
            path: path.to_path_buf(),
            err,
        })?;
        let c: Checkpoint = toml::from_str(&text).map_err(|e| IoError::BadInput {
            path: path.to_path_buf(),
            detail: format!("not a partial run's sidecar: {}", e.message()),
        })?;
        if c.smlm_partial != PARTIAL_VERSION {
            return Err(IoError::BadInput {
                path: path.to_path_buf(),
                detail: format!(
                    "a partial run of sidecar version {} (this smlm reads {PARTIAL_VERSION})",
                    c.smlm_partial
                ),
            });
        }
        Ok(c)
    }

    /// The σ edge fits were given.
    pub fn edge_sigma_px(&self) -> Option<f64> {
        self.edge_sigma_bits.map(f64::from_bits)
    }

    /// The PSF σ (px) measured for the run, if it was.
    pub fn psf_sigma_px(&self) -> Option<f64> {
        self.psf_sigma_bits.map(f64::from_bits)
    }

    /// The first entry of `identity` whose value differs from `other`'s
    /// (or that one of them lacks): (key, this value, other's value).
    pub fn differs(&self, other: &[(String, String)]) -> Option<(String, String, String)> {
        let none = || "(not given)".to_string();
        let find = |list: &[(String, String)], k: &str| list.iter().find(|(a, _)| a == k).map(|(_, v)| v.clone());
        for (k, v) in &self.identity {
            match find(other, k) {
                Some(o) if &o == v => {}
                o => return Some((k.clone(), v.clone(), o.unwrap_or_else(none))),
            }
        }
        other
            .iter()
            .find(|(k, _)| find(&self.identity, k).is_none())
            .map(|(k, v)| (k.clone(), none(), v.clone()))
    }
}

/// How the partial table holds its rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// The final CSV table's own bytes.
    Csv,
    /// [`ROW_BYTES`]-byte binary records after [`ROWS_MAGIC`].
    Rows,
}

/// The first bytes of a `.partial.rows` file.
const ROWS_MAGIC: &[u8; 16] = b"smlm-rows-v1\0\0\0\n";
/// One binary row: frame, 16 floats, dof, iterations, status, saturated_px, group_size.
const ROW_BYTES: usize = 8 + 16 * 8 + 8 + 4 * 4;
/// Rows are written to the file once this many bytes are buffered.
const FLUSH_BYTES: usize = 1 << 20;

/// The partial table of a run: a [`LocSink`] whose rows reach the disk at
/// each [`flush`](Self::flush) (which the caller follows with a [`Checkpoint`]).
#[derive(Debug)]
pub struct PartialTable {
    path: PathBuf,
    file: File,
    kind: Kind,
    cols: TableColumns,
    buf: Vec<u8>,
    /// Rows pushed, and bytes in the file plus the buffer.
    rows: u64,
    bytes: u64,
    /// A write failed: the file may hold part of the buffer, and the
    /// buffer part of a frame, so nothing after the last checkpoint can be
    /// vouched for; every later flush fails (the checkpoint stays).
    failed: bool,
}

impl PartialTable {
    /// Starts the partial table of `out` (replacing any file there).
    pub fn create(out: &Path, cols: TableColumns) -> Result<PartialTable, IoError> {
        let path = PartialPaths::of(out).table;
        let file = File::create(&path).map_err(|err| IoError::Create {
            path: path.clone(),
            err,
        })?;
        let kind = if TableFormat::of(out) == TableFormat::Csv {
            Kind::Csv
        } else {
            Kind::Rows
        };
        let mut t = PartialTable {
            path,
            file,
            kind,
            cols,
            buf: Vec::with_capacity(FLUSH_BYTES + 4096),
            rows: 0,
            bytes: 0,
            failed: false,
        };
        match kind {
            Kind::Csv => {
                t.buf
                    .extend_from_slice(if cols.three_d { LOC_HEADER_3D } else { LOC_HEADER }.as_bytes());
                t.buf
                    .extend_from_slice(if cols.group_size { b",\"group_size\"\n" } else { b"\n" });
            }
            Kind::Rows => t.buf.extend_from_slice(ROWS_MAGIC),
        }
        t.bytes = t.buf.len() as u64;
        Ok(t)
    }

    /// Reopens the partial table of `out` at a checkpoint: cut to
    /// `c.table_bytes` (rows after it belong to frames not complete), to
    /// be continued with the frame after `c.frames_done`.
    pub fn resume(out: &Path, cols: TableColumns, c: &Checkpoint) -> Result<PartialTable, IoError> {
        let path = PartialPaths::of(out).table;
        let bad = |detail: String| IoError::BadInput {
            path: path.clone(),
            detail,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
            .map_err(|err| match err.kind() {
                std::io::ErrorKind::NotFound => bad(format!(
                    "it is missing, but {} is there: the run was completed (or the table deleted); delete the sidecar to start again",
                    PartialPaths::of(out).sidecar.display()
                )),
                _ => IoError::Open {
                    what: "partial table",
                    path: path.clone(),
                    err,
                },
            })?;
        let len = file
            .metadata()
            .map_err(|err| IoError::Read {
                path: path.clone(),
                err,
            })?
            .len();
        if len < c.table_bytes {
            return Err(bad(format!(
                "it has {len} bytes but its sidecar says the first {} frames fill {} bytes: delete the partial files and start again",
                c.frames_done, c.table_bytes
            )));
        }
        let kind = if TableFormat::of(out) == TableFormat::Csv {
            Kind::Csv
        } else {
            Kind::Rows
        };
        let rows_bytes = c
            .rows
            .checked_mul(ROW_BYTES as u64)
            .and_then(|b| b.checked_add(ROWS_MAGIC.len() as u64));
        if kind == Kind::Rows && rows_bytes != Some(c.table_bytes) {
            return Err(bad(format!(
                "its sidecar's {} bytes do not hold {} rows",
                c.table_bytes, c.rows
            )));
        }
        let werr = |err| IoError::Write {
            path: path.clone(),
            err,
        };
        file.set_len(c.table_bytes).map_err(werr)?;
        file.seek(SeekFrom::End(0)).map_err(werr)?;
        Ok(PartialTable {
            path: path.clone(),
            file,
            kind,
            cols,
            buf: Vec::with_capacity(FLUSH_BYTES + 4096),
            rows: c.rows,
            bytes: c.table_bytes,
            failed: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the buffered rows and syncs the file; returns (bytes, rows)
    /// of the table, for the [`Checkpoint`] that follows.
    pub fn flush(&mut self) -> Result<(u64, u64), IoError> {
        self.write_buf()?;
        self.file.sync_data().map_err(|err| IoError::Write {
            path: self.path.clone(),
            err,
        })?;
        Ok((self.bytes, self.rows))
    }

    fn write_buf(&mut self) -> Result<(), IoError> {
        if self.failed {
            return Err(IoError::Write {
                path: self.path.clone(),
                err: std::io::Error::other("an earlier write to it failed"),
            });
        }
        if !self.buf.is_empty() {
            if let Err(err) = self.file.write_all(&self.buf) {
                self.failed = true;
                return Err(IoError::Write {
                    path: self.path.clone(),
                    err,
                });
            }
            self.buf.clear();
        }
        Ok(())
    }

    /// Makes the final table `out` from the partial one (a CSV partial is
    /// renamed onto it; binary rows are written out in `out`'s format,
    /// atomically) and removes the partial table; the caller then removes the
    /// sidecar (a kill in between leaves a sidecar without its table, which
    /// a later run reports).
    pub fn complete(mut self, out: &Path, meta: Option<PicassoMeta>) -> Result<(), IoError> {
        self.flush()?;
        let PartialTable {
            path, file, kind, cols, ..
        } = self;
        drop(file);
        match kind {
            Kind::Csv => {
                std::fs::rename(&path, out).map_err(|err| IoError::Write {
                    path: out.to_path_buf(),
                    err,
                })?;
                crate::atomic::sync_dir_of(out);
                Ok(())
            }
            Kind::Rows => {
                let mut w = TableWriter::create(out, cols, meta)?;
                let f = File::open(&path).map_err(|err| IoError::Read {
                    path: path.clone(),
                    err,
                })?;
                let mut r = BufReader::with_capacity(1 << 20, f);
                let rerr = |err| IoError::Read {
                    path: path.clone(),
                    err,
                };
                let mut head = [0u8; 16];
                r.read_exact(&mut head).map_err(rerr)?;
                if &head != ROWS_MAGIC {
                    return Err(IoError::BadInput {
                        path: path.clone(),
                        detail: "not a partial table of binary rows".into(),
                    });
                }
                let mut rec = [0u8; ROW_BYTES];
                loop {
                    match r.read_exact(&mut rec) {
                        Ok(()) => w.push(&decode_row(&rec))?,
                        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
                        Err(e) => return Err(rerr(e)),
                    }
                }
                w.finish()?;
                let _ = std::fs::remove_file(&path);
                Ok(())
            }
        }
    }
}

impl LocSink for PartialTable {
    type Error = IoError;

    fn push(&mut self, loc: &Localization) -> Result<(), IoError> {
        let before = self.buf.len();
        match self.kind {
            Kind::Csv => put_loc_row(
                &mut self.buf,
                self.rows + 1,
                loc,
                self.cols.three_d,
                self.cols.group_size,
                None,
            ),
            Kind::Rows => encode_row(&mut self.buf, loc),
        }
        self.bytes += (self.buf.len() - before) as u64;
        self.rows += 1;
        if self.buf.len() >= FLUSH_BYTES {
            self.write_buf()?;
        }
        Ok(())
    }

    /// Writes the buffered rows (the table stays partial until [`PartialTable::complete`]).
    fn finish(&mut self) -> Result<(), IoError> {
        self.write_buf()
    }
}

fn encode_row(b: &mut Vec<u8>, l: &Localization) {
    b.extend_from_slice(&(l.frame as u64).to_le_bytes());
    for v in [
        l.x_nm,
        l.y_nm,
        l.z_nm,
        l.unc_z_nm,
        l.crlb_z_nm,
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
    ] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&(l.dof as u64).to_le_bytes());
    for v in [l.iterations, u32::from(l.status.code()), l.saturated_px, l.group_size] {
        b.extend_from_slice(&v.to_le_bytes());
    }
}

fn decode_row(r: &[u8; ROW_BYTES]) -> Localization {
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&r[i..i + 8]);
        u64::from_le_bytes(b)
    };
    let f = |k: usize| f64::from_bits(u64_at(8 + 8 * k));
    let u32_at = |i: usize| {
        let mut b = [0u8; 4];
        b.copy_from_slice(&r[i..i + 4]);
        u32::from_le_bytes(b)
    };
    let tail = 8 + 16 * 8 + 8;
    Localization {
        frame: u64_at(0) as usize,
        x_nm: f(0),
        y_nm: f(1),
        z_nm: f(2),
        unc_z_nm: f(3),
        crlb_z_nm: f(4),
        sigma_nm: f(5),
        photons: f(6),
        background: f(7),
        bkgstd: f(8),
        unc_x_nm: f(9),
        unc_y_nm: f(10),
        crlb_x_nm: f(11),
        crlb_y_nm: f(12),
        unc_photons: f(13),
        chi2: f(14),
        snr: f(15),
        dof: u64_at(8 + 16 * 8) as usize,
        iterations: u32_at(tail),
        status: u8::try_from(u32_at(tail + 4))
            .ok()
            .and_then(LocStatus::from_code)
            .unwrap_or(LocStatus::BadStart),
        saturated_px: u32_at(tail + 8),
        group_size: u32_at(tail + 12),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binary_rows_round_trip_every_field() {
        let l = Localization {
            frame: 7,
            x_nm: 1.25,
            y_nm: -3.5,
            z_nm: f64::NAN,
            sigma_nm: 99.125,
            dof: 116,
            iterations: 9,
            status: LocStatus::AtBound,
            saturated_px: 2,
            snr: 12.0625,
            group_size: 3,
            ..Localization::default()
        };
        let mut b = Vec::new();
        encode_row(&mut b, &l);
        assert_eq!(b.len(), ROW_BYTES);
        let r = decode_row(b.as_slice().try_into().unwrap());
        let mut again = Vec::new();
        encode_row(&mut again, &r);
        assert_eq!(b, again);
        assert_eq!((r.frame, r.status, r.group_size), (7, LocStatus::AtBound, 3));
    }

    #[test]
    fn identity_names_the_first_difference() {
        let id = |v: &[(&str, &str)]| -> Vec<(String, String)> {
            v.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect()
        };
        let c = Checkpoint {
            smlm_partial: PARTIAL_VERSION,
            frames_done: 3,
            table_bytes: 10,
            rows: 1,
            edge_sigma_bits: Some(1.3f64.to_bits()),
            psf_sigma_bits: Some(1.4f64.to_bits()),
            psf_measurement: Some((1.4f64.to_bits(), 300, 19, 2)),
            localizations: 1,
            converged: 1,
            written: 1,
            by_status: vec![1, 0],
            chi2_per_dof: vec![(200, 1)],
            identity: id(&[("--threshold", "5"), ("movie", "a.tif")]),
        };
        assert_eq!(c.differs(&id(&[("--threshold", "5"), ("movie", "a.tif")])), None);
        let d = c.differs(&id(&[("--threshold", "6"), ("movie", "a.tif")])).unwrap();
        assert_eq!(d, ("--threshold".into(), "5".into(), "6".into()));
        assert!(c.differs(&id(&[("--threshold", "5")])).is_some());
        assert!(c
            .differs(&id(&[("--threshold", "5"), ("movie", "a.tif"), ("x", "1")]))
            .is_some());
        // The sidecar reads back exactly (σ bit for bit).
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("o.partial.toml");
        c.write(&p).unwrap();
        assert_eq!(Checkpoint::read(&p).unwrap(), c);
    }
}
