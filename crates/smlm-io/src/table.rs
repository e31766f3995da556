//! Localization and ground-truth tables as CSV.
//!
//! The localization header starts with ThunderSTORM's first nine columns, so
//! ThunderSTORM, SMAP and pandas read the files directly. Frames are 1-based
//! in the files and 0-based in memory.

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use smlm_core::{LocSink, LocStatus, Localization, TruthRow};

use crate::{AtomicFile, IoError};

/// The header of a localization table (one line, no newline).
pub const LOC_HEADER: &str = r#""id","frame","x [nm]","y [nm]","sigma [nm]","intensity [photon]","offset [photon]","bkgstd [photon]","uncertainty_xy [nm]","uncertainty_x [nm]","uncertainty_y [nm]","crlb_x [nm]","crlb_y [nm]","intensity_err [photon]","snr","chi2","dof","iterations","status","saturated_px""#;

/// The header of a 3-D localization table: `z [nm]` after `y [nm]` (as
/// ThunderSTORM writes 3-D tables), its uncertainty and CRLB after the
/// lateral ones.
pub const LOC_HEADER_3D: &str = r#""id","frame","x [nm]","y [nm]","z [nm]","sigma [nm]","intensity [photon]","offset [photon]","bkgstd [photon]","uncertainty_xy [nm]","uncertainty_x [nm]","uncertainty_y [nm]","uncertainty_z [nm]","crlb_x [nm]","crlb_y [nm]","crlb_z [nm]","intensity_err [photon]","snr","chi2","dof","iterations","status","saturated_px""#;

/// The header of a 3-D ground-truth table (one line, no newline).
pub const TRUTH_HEADER_3D: &str = r#""frame","x [nm]","y [nm]","z [nm]","photons","background""#;

/// The header of a ground-truth table (one line, no newline).
pub const TRUTH_HEADER: &str = r#""frame","x [nm]","y [nm]","photons","background""#;

/// Decimals written for lengths (nm) and photon counts.
const NM_DECIMALS: usize = 3;
/// Decimals written for χ² and SNR.
const STAT_DECIMALS: usize = 4;

const POW10: [u64; 10] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// Appends an unsigned integer in decimal.
pub(crate) fn put_uint(buf: &mut Vec<u8>, mut v: u64) {
    let mut digits = [0u8; 20];
    let mut i = digits.len();
    // u64::MAX has 20 digits, so the slots never run out.
    for slot in digits.iter_mut().rev() {
        *slot = b'0' + (v % 10) as u8;
        v /= 10;
        i -= 1;
        if v == 0 {
            break;
        }
    }
    buf.extend_from_slice(digits.get(i..).unwrap_or_default());
}

/// Appends `v` with `decimals` digits after the point (at most 9); NaN as
/// `NaN`, infinities as `Infinity`/`-Infinity` (what Java and pandas read).
pub(crate) fn put_fixed(buf: &mut Vec<u8>, v: f64, decimals: usize) {
    if v.is_nan() {
        buf.extend_from_slice(b"NaN");
        return;
    }
    if v.is_infinite() {
        buf.extend_from_slice(if v > 0.0 { b"Infinity" } else { b"-Infinity" });
        return;
    }
    let d = decimals.min(POW10.len() - 1);
    let p = POW10.get(d).copied().unwrap_or(1);
    let scaled = (v.abs() * p as f64).round_ties_even();
    if scaled >= 9.0e15 {
        // Beyond exact integer arithmetic: let std do it (rare, slow path).
        let _ = write!(buf, "{v:.d$}");
        return;
    }
    let s = scaled as u64;
    if v < 0.0 && s != 0 {
        buf.push(b'-');
    }
    put_uint(buf, s / p);
    if d > 0 {
        buf.push(b'.');
        let mut frac = s % p;
        let mut digits = [b'0'; 9];
        for slot in digits.iter_mut().take(d).rev() {
            *slot = b'0' + (frac % 10) as u8;
            frac /= 10;
        }
        buf.extend_from_slice(digits.get(..d).unwrap_or_default());
    }
}

/// Streams localizations to a CSV file that appears only on `finish`.
#[derive(Debug)]
pub struct CsvLocWriter {
    out: Option<AtomicFile>,
    path: PathBuf,
    line: Vec<u8>,
    rows: u64,
    /// 3-D columns ([`LOC_HEADER_3D`]).
    three_d: bool,
    /// A last column `group_size` (multi-emitter runs).
    group_size: bool,
    /// Last columns `detections`, `first_frame`, `last_frame` (merged events).
    merged: bool,
}

impl CsvLocWriter {
    /// Creates the (temporary) output and writes the header.
    pub fn create(path: &Path) -> Result<Self, IoError> {
        Self::create_with(path, false, false)
    }

    /// [`create`](Self::create) for 3-D localizations (`z [nm]` and its errors).
    pub fn create_3d(path: &Path) -> Result<Self, IoError> {
        Self::create_with(path, true, false)
    }

    /// Creates the table (2-D or `three_d`) with a last column
    /// `"group_size"`: the emitters in each row's joint fit (multi-emitter
    /// fitting; 1 for a spot fitted alone).
    pub fn create_with_group_size(path: &Path, three_d: bool) -> Result<Self, IoError> {
        Self::create_with(path, three_d, true)
    }

    /// Creates a table of merged events (2-D or `three_d`): rows go in by
    /// [`push_merged`](Self::push_merged), with last columns `"detections"`
    /// (the localizations merged, ThunderSTORM's name), `"first_frame"` and
    /// `"last_frame"` (1-based, as `frame`, which is the first).
    pub fn create_merged(path: &Path, three_d: bool) -> Result<Self, IoError> {
        let mut w = Self::create_with_end(path, three_d, b",\"detections\",\"first_frame\",\"last_frame\"\n")?;
        w.merged = true;
        Ok(w)
    }

    fn create_with(path: &Path, three_d: bool, group_size: bool) -> Result<Self, IoError> {
        let end: &[u8] = if group_size { b",\"group_size\"\n" } else { b"\n" };
        let mut w = Self::create_with_end(path, three_d, end)?;
        w.group_size = group_size;
        Ok(w)
    }

    fn create_with_end(path: &Path, three_d: bool, end: &[u8]) -> Result<Self, IoError> {
        let mut out = AtomicFile::create(path)?;
        let header = if three_d { LOC_HEADER_3D } else { LOC_HEADER };
        out.write_all(header.as_bytes())
            .and_then(|_| out.write_all(end))
            .map_err(|e| out.write_err(e))?;
        Ok(CsvLocWriter {
            out: Some(out),
            path: path.to_path_buf(),
            line: Vec::with_capacity(256),
            rows: 0,
            three_d,
            group_size: false,
            merged: false,
        })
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
        self.push_with(loc, Some((detections, last_frame)))
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    fn finished(&self) -> IoError {
        IoError::BadInput {
            path: self.path.clone(),
            detail: "the table was already finished".into(),
        }
    }
}

impl LocSink for CsvLocWriter {
    type Error = IoError;

    fn push(&mut self, loc: &Localization) -> Result<(), IoError> {
        if self.merged {
            return self.push_with(loc, Some((1, loc.frame)));
        }
        self.push_with(loc, None)
    }

    /// Flushes and renames the table into place.
    fn finish(&mut self) -> Result<(), IoError> {
        match self.out.take() {
            Some(out) => out.commit(),
            None => Err(self.finished()),
        }
    }
}

impl CsvLocWriter {
    fn push_with(&mut self, loc: &Localization, merged: Option<(u32, usize)>) -> Result<(), IoError> {
        if self.out.is_none() {
            return Err(self.finished());
        }
        let b = &mut self.line;
        b.clear();
        put_loc_row(b, self.rows + 1, loc, self.three_d, self.group_size, merged);
        if let Some(out) = self.out.as_mut() {
            if let Err(e) = out.write_all(&self.line) {
                return Err(out.write_err(e));
            }
        }
        self.rows += 1;
        Ok(())
    }
}

/// Appends one row of a localization table (`id` 1-based, the columns of
/// [`LOC_HEADER`] or [`LOC_HEADER_3D`], then `group_size` and the merged
/// columns where asked), with its newline.
pub(crate) fn put_loc_row(
    b: &mut Vec<u8>,
    id: u64,
    loc: &Localization,
    three_d: bool,
    group_size: bool,
    merged: Option<(u32, usize)>,
) {
    put_uint(b, id);
    b.push(b',');
    put_uint(b, loc.frame as u64 + 1);
    // 3-D tables add z after y and its errors after the lateral ones.
    let z = three_d;
    for (v, d, on) in [
        (loc.x_nm, NM_DECIMALS, true),
        (loc.y_nm, NM_DECIMALS, true),
        (loc.z_nm, NM_DECIMALS, z),
        (loc.sigma_nm, NM_DECIMALS, true),
        (loc.photons, NM_DECIMALS, true),
        (loc.background, NM_DECIMALS, true),
        (loc.bkgstd, NM_DECIMALS, true),
        (loc.uncertainty_nm(), NM_DECIMALS, true),
        (loc.unc_x_nm, NM_DECIMALS, true),
        (loc.unc_y_nm, NM_DECIMALS, true),
        (loc.unc_z_nm, NM_DECIMALS, z),
        (loc.crlb_x_nm, NM_DECIMALS, true),
        (loc.crlb_y_nm, NM_DECIMALS, true),
        (loc.crlb_z_nm, NM_DECIMALS, z),
        (loc.unc_photons, NM_DECIMALS, true),
        (loc.snr, STAT_DECIMALS, true),
        (loc.chi2, STAT_DECIMALS, true),
    ] {
        if on {
            b.push(b',');
            put_fixed(b, v, d);
        }
    }
    b.push(b',');
    put_uint(b, loc.dof as u64);
    b.push(b',');
    put_uint(b, u64::from(loc.iterations));
    b.push(b',');
    put_uint(b, u64::from(loc.status.code()));
    b.push(b',');
    put_uint(b, u64::from(loc.saturated_px));
    if group_size {
        b.push(b',');
        put_uint(b, u64::from(loc.group_size));
    }
    if let Some((n, last)) = merged {
        b.push(b',');
        put_uint(b, u64::from(n));
        b.push(b',');
        put_uint(b, loc.frame as u64 + 1);
        b.push(b',');
        put_uint(b, last as u64 + 1);
    }
    b.push(b'\n');
}

/// Writes a ground-truth table (frames 1-based), atomically.
pub fn write_truth_csv(path: &Path, rows: &[TruthRow]) -> Result<(), IoError> {
    let mut out = AtomicFile::create(path)?;
    let mut b = Vec::with_capacity(1 << 16);
    // A 3-D scene's table has z after y.
    let three_d = rows.iter().any(|r| r.z_nm.is_some());
    b.extend_from_slice(if three_d { TRUTH_HEADER_3D } else { TRUTH_HEADER }.as_bytes());
    b.push(b'\n');
    for r in rows {
        put_uint(&mut b, r.frame as u64 + 1);
        let z = r.z_nm.unwrap_or(f64::NAN);
        for (v, on) in [
            (r.x_nm, true),
            (r.y_nm, true),
            (z, three_d),
            (r.photons, true),
            (r.background, true),
        ] {
            if on {
                b.push(b',');
                put_fixed(&mut b, v, NM_DECIMALS);
            }
        }
        b.push(b'\n');
        if b.len() >= 1 << 16 {
            out.write_all(&b).map_err(|e| out.write_err(e))?;
            b.clear();
        }
    }
    out.write_all(&b).map_err(|e| out.write_err(e))?;
    out.commit()
}

/// Splits one CSV record into field ranges of `line`, without the quotes
/// around quoted fields (a doubled quote inside stays doubled).
fn split_fields(line: &str, out: &mut Vec<(usize, usize)>) {
    out.clear();
    let bytes = line.as_bytes();
    let mut i = 0;
    loop {
        // Skip leading blanks.
        while matches!(bytes.get(i), Some(b' ' | b'\t')) {
            i += 1;
        }
        if bytes.get(i) == Some(&b'"') {
            let start = i + 1;
            let mut j = start;
            loop {
                match bytes.get(j) {
                    None => break,
                    Some(b'"') if bytes.get(j + 1) == Some(&b'"') => j += 2,
                    Some(b'"') => break,
                    Some(_) => j += 1,
                }
            }
            out.push((start, j.min(bytes.len())));
            // Skip to the next comma.
            while let Some(&c) = bytes.get(j) {
                if c == b',' {
                    break;
                }
                j += 1;
            }
            i = j;
        } else {
            let start = i;
            while let Some(&c) = bytes.get(i) {
                if c == b',' {
                    break;
                }
                i += 1;
            }
            let mut end = i;
            while end > start && matches!(bytes.get(end - 1), Some(b' ' | b'\t')) {
                end -= 1;
            }
            out.push((start, end));
        }
        if bytes.get(i) == Some(&b',') {
            i += 1;
        } else {
            break;
        }
    }
}

/// A line-by-line CSV reader that keeps line numbers for errors.
struct CsvReader {
    path: PathBuf,
    input: BufReader<File>,
    line: String,
    lineno: usize,
    fields: Vec<(usize, usize)>,
}

impl CsvReader {
    fn open(path: &Path) -> Result<Self, IoError> {
        let f = File::open(path).map_err(|err| IoError::Open {
            what: "table",
            path: path.to_path_buf(),
            err,
        })?;
        Ok(CsvReader {
            path: path.to_path_buf(),
            input: BufReader::with_capacity(1 << 16, f),
            line: String::new(),
            lineno: 0,
            fields: Vec::new(),
        })
    }

    fn err(&self, detail: String) -> IoError {
        IoError::Csv {
            path: self.path.clone(),
            line: self.lineno,
            detail,
        }
    }

    /// Reads the next non-blank record into `self.fields`; false at the end.
    fn next_record(&mut self) -> Result<bool, IoError> {
        loop {
            self.line.clear();
            let n = self.input.read_line(&mut self.line).map_err(|err| {
                if err.kind() == std::io::ErrorKind::InvalidData {
                    IoError::Csv {
                        path: self.path.clone(),
                        line: self.lineno + 1,
                        detail: "the line is not valid UTF-8".into(),
                    }
                } else {
                    IoError::Read {
                        path: self.path.clone(),
                        err,
                    }
                }
            })?;
            if n == 0 {
                return Ok(false);
            }
            self.lineno += 1;
            let text = self.line.trim_end_matches(['\n', '\r']);
            let text = if self.lineno == 1 {
                text.strip_prefix('\u{feff}').unwrap_or(text)
            } else {
                text
            };
            if text.trim().is_empty() {
                continue;
            }
            // Offsets are into `self.line`: account for a stripped BOM.
            let shift = text.as_ptr() as usize - self.line.as_ptr() as usize;
            split_fields(text, &mut self.fields);
            for f in &mut self.fields {
                f.0 += shift;
                f.1 += shift;
            }
            return Ok(true);
        }
    }

    fn field(&self, i: usize) -> &str {
        self.fields.get(i).and_then(|&(a, b)| self.line.get(a..b)).unwrap_or("")
    }

    /// Reads the header; returns the column names.
    fn header(&mut self) -> Result<Vec<String>, IoError> {
        if !self.next_record()? {
            return Err(IoError::Csv {
                path: self.path.clone(),
                line: 1,
                detail: "the file is empty (expected a header line)".into(),
            });
        }
        Ok((0..self.fields.len())
            .map(|i| self.field(i).trim().replace("\"\"", "\""))
            .collect())
    }
}

/// Column indices of a table, looked up by header name.
struct Columns<'a> {
    names: &'a [String],
}

impl Columns<'_> {
    fn find(&self, names: &[&str]) -> Option<usize> {
        names.iter().find_map(|n| self.names.iter().position(|h| h == n))
    }
}

/// Parses a float field; NaN/Infinity spellings are accepted.
fn parse_f64(r: &CsvReader, col: Option<usize>, name: &str) -> Result<f64, IoError> {
    let Some(i) = col else {
        return Ok(f64::NAN);
    };
    let s = r.field(i).trim();
    if i >= r.fields.len() {
        return Err(r.err(format!(
            "the row has {} fields, too few for column \"{name}\"",
            r.fields.len()
        )));
    }
    s.parse::<f64>()
        .map_err(|_| r.err(format!("column \"{name}\": cannot read \"{s}\" as a number")))
}

/// Parses a whole number ≥ `min` (written as "12" or "12.0").
fn parse_count(r: &CsvReader, i: usize, name: &str, min: f64) -> Result<u64, IoError> {
    let v = parse_f64(r, Some(i), name)?;
    if !(v.is_finite() && v.fract() == 0.0 && v >= min && v < 9.0e15) {
        return Err(r.err(format!(
            "column \"{name}\": expected a whole number ≥ {min}, got \"{}\"",
            r.field(i).trim()
        )));
    }
    Ok(v as u64)
}

fn required(r: &CsvReader, cols: &Columns<'_>, name: &str) -> Result<usize, IoError> {
    cols.find(&[name]).ok_or_else(|| IoError::Csv {
        path: r.path.clone(),
        line: 1,
        detail: format!(
            "the header has no \"{name}\" column (it has {})",
            cols.names
                .iter()
                .map(|n| format!("\"{n}\""))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    })
}

/// Reads a localization table written by [`CsvLocWriter`] or by
/// ThunderSTORM. Columns are found by name, in any order; `frame`, `x [nm]`
/// and `y [nm]` are required. Absent float columns read as NaN (an absent
/// `uncertainty_x/_y [nm]` falls back to `uncertainty_xy [nm]`, or an older
/// ThunderSTORM's `uncertainty [nm]`), absent `dof`
/// `iterations` and `saturated_px` as 0, absent `group_size` as 1, absent `status` as ok (a table of
/// an earlier release: its `converged` column 0 reads as the iteration cap).
pub fn read_locs_csv(path: &Path) -> Result<Vec<Localization>, IoError> {
    let mut r = CsvReader::open(path)?;
    let names = r.header()?;
    let c = Columns { names: &names };
    let frame = required(&r, &c, "frame")?;
    let x = required(&r, &c, "x [nm]")?;
    let y = required(&r, &c, "y [nm]")?;
    let sigma = c.find(&["sigma [nm]"]);
    let photons = c.find(&["intensity [photon]"]);
    let offset = c.find(&["offset [photon]"]);
    let bkgstd = c.find(&["bkgstd [photon]"]);
    let unc = c.find(&["uncertainty_xy [nm]", "uncertainty [nm]"]);
    let unc_x = c.find(&["uncertainty_x [nm]"]);
    let unc_y = c.find(&["uncertainty_y [nm]"]);
    let crlb_x = c.find(&["crlb_x [nm]"]);
    let crlb_y = c.find(&["crlb_y [nm]"]);
    let z = c.find(&["z [nm]"]);
    let unc_z = c.find(&["uncertainty_z [nm]"]);
    let crlb_z = c.find(&["crlb_z [nm]"]);
    let unc_n = c.find(&["intensity_err [photon]"]);
    let snr = c.find(&["snr"]);
    let chi2 = c.find(&["chi2"]);
    let dof = c.find(&["dof"]);
    let iterations = c.find(&["iterations"]);
    let status = c.find(&["status"]);
    let saturated = c.find(&["saturated_px"]);
    let converged = c.find(&["converged"]);
    let group = c.find(&["group_size"]);

    let mut locs = Vec::new();
    while r.next_record()? {
        let u = parse_f64(&r, unc, "uncertainty_xy [nm]")?;
        let mut loc = Localization {
            frame: parse_count(&r, frame, "frame", 1.0)? as usize - 1,
            x_nm: parse_f64(&r, Some(x), "x [nm]")?,
            y_nm: parse_f64(&r, Some(y), "y [nm]")?,
            sigma_nm: parse_f64(&r, sigma, "sigma [nm]")?,
            photons: parse_f64(&r, photons, "intensity [photon]")?,
            background: parse_f64(&r, offset, "offset [photon]")?,
            bkgstd: parse_f64(&r, bkgstd, "bkgstd [photon]")?,
            unc_x_nm: u,
            unc_y_nm: u,
            crlb_x_nm: parse_f64(&r, crlb_x, "crlb_x [nm]")?,
            crlb_y_nm: parse_f64(&r, crlb_y, "crlb_y [nm]")?,
            z_nm: parse_f64(&r, z, "z [nm]")?,
            unc_z_nm: parse_f64(&r, unc_z, "uncertainty_z [nm]")?,
            crlb_z_nm: parse_f64(&r, crlb_z, "crlb_z [nm]")?,
            unc_photons: parse_f64(&r, unc_n, "intensity_err [photon]")?,
            chi2: parse_f64(&r, chi2, "chi2")?,
            dof: 0,
            iterations: 0,
            status: LocStatus::Ok,
            saturated_px: 0,
            snr: parse_f64(&r, snr, "snr")?,
            group_size: 1,
        };
        if unc_x.is_some() {
            loc.unc_x_nm = parse_f64(&r, unc_x, "uncertainty_x [nm]")?;
        }
        if unc_y.is_some() {
            loc.unc_y_nm = parse_f64(&r, unc_y, "uncertainty_y [nm]")?;
        }
        if let Some(i) = dof {
            loc.dof = parse_count(&r, i, "dof", 0.0)? as usize;
        }
        if let Some(i) = iterations {
            let n = parse_count(&r, i, "iterations", 0.0)?;
            loc.iterations = u32::try_from(n).map_err(|_| r.err(format!("column \"iterations\": {n} is too large")))?;
        }
        if let Some(i) = saturated {
            let n = parse_count(&r, i, "saturated_px", 0.0)?;
            loc.saturated_px =
                u32::try_from(n).map_err(|_| r.err(format!("column \"saturated_px\": {n} is too large")))?;
        }
        if let Some(i) = group {
            let n = parse_count(&r, i, "group_size", 1.0)?;
            loc.group_size = u32::try_from(n).map_err(|_| r.err(format!("column \"group_size\": {n} is too large")))?;
        }
        if let Some(i) = status {
            let n = parse_count(&r, i, "status", 0.0)?;
            loc.status = u8::try_from(n).ok().and_then(LocStatus::from_code).ok_or_else(|| {
                r.err(format!(
                    "column \"status\": expected a code from 0 to {}, got {n}",
                    LocStatus::ALL.len() - 1
                ))
            })?;
        } else if let Some(i) = converged {
            loc.status = match r.field(i).trim() {
                "1" | "1.0" | "true" | "True" | "TRUE" => LocStatus::Ok,
                "0" | "0.0" | "false" | "False" | "FALSE" => LocStatus::MaxIterations,
                s => return Err(r.err(format!("column \"converged\": expected 1 or 0, got \"{s}\""))),
            };
        }
        locs.push(loc);
    }
    Ok(locs)
}

/// Reads a ground-truth table (columns by name; `frame`, `x [nm]`, `y [nm]`
/// required, absent `photons`/`background` read as NaN).
pub fn read_truth_csv(path: &Path) -> Result<Vec<TruthRow>, IoError> {
    let mut r = CsvReader::open(path)?;
    let names = r.header()?;
    let c = Columns { names: &names };
    let frame = required(&r, &c, "frame")?;
    let x = required(&r, &c, "x [nm]")?;
    let y = required(&r, &c, "y [nm]")?;
    let photons = c.find(&["photons"]);
    let background = c.find(&["background"]);
    let z = c.find(&["z [nm]"]);
    let mut rows = Vec::new();
    while r.next_record()? {
        rows.push(TruthRow {
            frame: parse_count(&r, frame, "frame", 1.0)? as usize - 1,
            x_nm: parse_f64(&r, Some(x), "x [nm]")?,
            y_nm: parse_f64(&r, Some(y), "y [nm]")?,
            photons: parse_f64(&r, photons, "photons")?,
            background: parse_f64(&r, background, "background")?,
            z_nm: match z {
                Some(_) => Some(parse_f64(&r, z, "z [nm]")?).filter(|v| v.is_finite()),
                None => None,
            },
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixed(v: f64, d: usize) -> String {
        let mut b = Vec::new();
        put_fixed(&mut b, v, d);
        String::from_utf8(b).unwrap_or_default()
    }

    #[test]
    fn fixed_point_formatting_matches_std() {
        for &v in &[
            0.0, 1.0, -1.0, 0.5, 123.4567, -0.0004, -0.0006, 1e-9, 98765.4321, 1e12, 3.0e17, -2.5e16,
        ] {
            for d in [0, 3, 4] {
                let ours: f64 = fixed(v, d).parse().unwrap_or(f64::NAN);
                let std: f64 = format!("{v:.d$}").parse().unwrap_or(f64::NAN);
                assert!(
                    (ours - std).abs() <= 0.5 * 10f64.powi(-(d as i32)) * 1.0001 + std.abs() * 1e-15,
                    "{v} {d}: {ours} vs {std}"
                );
            }
        }
        assert_eq!(fixed(0.05, 3), "0.050");
        assert_eq!(fixed(-0.0001, 3), "0.000");
        assert_eq!(fixed(-12.3456, 3), "-12.346");
        assert_eq!(fixed(f64::NAN, 3), "NaN");
        assert_eq!(fixed(f64::INFINITY, 3), "Infinity");
        assert_eq!(fixed(7.0, 0), "7");
    }

    #[test]
    fn quoted_and_plain_fields_split() {
        let mut f = Vec::new();
        let line = r#""a b", c ,"x ""q""",,3.5"#;
        split_fields(line, &mut f);
        let got: Vec<&str> = f.iter().map(|&(a, b)| &line[a..b]).collect();
        assert_eq!(got, vec!["a b", "c", r#"x ""q"""#, "", "3.5"]);
    }
}
