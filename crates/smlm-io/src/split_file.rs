//! Split-view files: the channel registration (a versioned TOML file) and
//! the ratiometric localization table (CSV).
//!
//! ```toml
//! format = "smlm-split"
//! version = 1
//! layout = "left-right"          # or "top-bottom": channel 1 left (top), channel 2 right (bottom)
//! frame_px = [256, 128]          # the bead movie's width, height
//! pixel_size_nm = 100.0
//! # channel 2 → channel 1, each channel's own pixel coordinates (px):
//! # x₁ = a[0][0]·x₂ + a[0][1]·y₂ + t[0],  y₁ = a[1][0]·x₂ + a[1][1]·y₂ + t[1]
//! a = [[1.0, 0.0], [0.0, 1.0]]
//! t = [0.0, 0.0]
//! residual_rms_nm = 2.1           # bead pairs' residual after the fit
//! pairs = 48                      # bead pairs used
//! rejected = 1                    # pairs rejected as outliers
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use smlm_core::{Affine, SplitLayout, SplitLoc};

use crate::camera_dir::toml_message;
use crate::table::{put_fixed, put_uint, LOC_HEADER};
use crate::{AtomicFile, IoError};

/// A channel registration.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitFile {
    pub layout: SplitLayout,
    /// Width and height (px) of the frames it was measured on.
    pub frame_px: (usize, usize),
    pub pixel_size_nm: f64,
    /// Channel 2 → channel 1 (px).
    pub to_ch1: Affine,
    pub residual_rms_nm: f64,
    pub pairs: usize,
    pub rejected: usize,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SplitToml {
    format: String,
    version: u32,
    layout: String,
    frame_px: [usize; 2],
    pixel_size_nm: f64,
    a: [[f64; 2]; 2],
    t: [f64; 2],
    residual_rms_nm: f64,
    pairs: usize,
    rejected: usize,
}

const FORMAT: &str = "smlm-split";
const VERSION: u32 = 1;

impl SplitFile {
    fn validate(&self) -> Result<(), String> {
        let a = &self.to_ch1.a;
        let finite = a.iter().flatten().chain(&self.to_ch1.t).all(|v| v.is_finite());
        if !finite || self.to_ch1.inverse().is_none() {
            return Err("the transform a, t must be finite with an invertible a".into());
        }
        if !(self.pixel_size_nm > 0.0 && self.pixel_size_nm.is_finite()) {
            return Err(format!("pixel_size_nm must be positive, got {}", self.pixel_size_nm));
        }
        if self.pairs < 3 {
            return Err(format!("pairs must be at least 3, got {}", self.pairs));
        }
        if self.residual_rms_nm.is_nan() || self.residual_rms_nm < 0.0 {
            return Err("residual_rms_nm must be ≥ 0".into());
        }
        self.layout
            .view(self.frame_px.0, self.frame_px.1)
            .map(|_| ())
            .map_err(|e| format!("frame_px: {e}"))
    }
}

/// Reads a registration file (one-line errors naming the file).
pub fn read_split(path: &Path) -> Result<SplitFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
        path: path.to_path_buf(),
        err,
    })?;
    let bad = |detail: String| IoError::Config {
        path: path.to_path_buf(),
        detail,
    };
    let t: SplitToml = toml::from_str(&text).map_err(|e| bad(toml_message(&e, &text)))?;
    if t.format != FORMAT {
        return Err(bad(format!("format is \"{}\", expected \"{FORMAT}\"", t.format)));
    }
    if t.version != VERSION {
        return Err(bad(format!(
            "version {} is not supported (this smlm reads version {VERSION})",
            t.version
        )));
    }
    let layout = SplitLayout::parse(&t.layout)
        .ok_or_else(|| bad(format!("layout \"{}\": expected left-right or top-bottom", t.layout)))?;
    let f = SplitFile {
        layout,
        frame_px: (t.frame_px[0], t.frame_px[1]),
        pixel_size_nm: t.pixel_size_nm,
        to_ch1: Affine { a: t.a, t: t.t },
        residual_rms_nm: t.residual_rms_nm,
        pairs: t.pairs,
        rejected: t.rejected,
    };
    f.validate().map_err(bad)?;
    Ok(f)
}

/// Writes a registration file atomically (checked as [`read_split`] checks).
pub fn write_split(path: &Path, f: &SplitFile) -> Result<(), IoError> {
    let bad = |detail: String| IoError::BadInput {
        path: path.to_path_buf(),
        detail,
    };
    f.validate().map_err(bad)?;
    let t = SplitToml {
        format: FORMAT.into(),
        version: VERSION,
        layout: f.layout.name().into(),
        frame_px: [f.frame_px.0, f.frame_px.1],
        pixel_size_nm: f.pixel_size_nm,
        a: f.to_ch1.a,
        t: f.to_ch1.t,
        residual_rms_nm: f.residual_rms_nm,
        pairs: f.pairs,
        rejected: f.rejected,
    };
    let body = toml::to_string(&t).map_err(|e| bad(e.to_string()))?;
    let mut out = AtomicFile::create(path)?;
    out.write_all(
        b"# smlm split-view registration, channel 2 -> channel 1 (px): x1 = a.x2 + t; see `smlm_io::split_file`.\n",
    )
    .and_then(|_| out.write_all(body.as_bytes()))
    .map_err(|e| out.write_err(e))?;
    out.commit()
}

/// The ratiometric table's header: the 2-D table's columns, then each
/// channel's photons and background, the ratio N₂/(N₁ + N₂), its error and
/// the dye (1-based; 0: unassigned).
pub fn split_header() -> String {
    format!(
        r#"{LOC_HEADER},"intensity_1 [photon]","intensity_2 [photon]","offset_1 [photon]","offset_2 [photon]","ratio","ratio_err","dye""#
    )
}

/// Writes a ratiometric localization table (frames 1-based), atomically.
pub fn write_split_csv(path: &Path, rows: &[SplitLoc]) -> Result<(), IoError> {
    let mut out = AtomicFile::create(path)?;
    let mut b = Vec::with_capacity(512);
    b.extend_from_slice(split_header().as_bytes());
    b.push(b'\n');
    for (i, s) in rows.iter().enumerate() {
        let l = &s.loc;
        put_uint(&mut b, i as u64 + 1);
        b.push(b',');
        put_uint(&mut b, l.frame as u64 + 1);
        for (v, d) in [
            (l.x_nm, 3),
            (l.y_nm, 3),
            (l.sigma_nm, 3),
            (l.photons, 3),
            (l.background, 3),
            (l.bkgstd, 3),
            (l.uncertainty_nm(), 3),
            (l.unc_x_nm, 3),
            (l.unc_y_nm, 3),
            (l.crlb_x_nm, 3),
            (l.crlb_y_nm, 3),
            (l.unc_photons, 3),
            (l.snr, 4),
            (l.chi2, 4),
        ] {
            b.push(b',');
            put_fixed(&mut b, v, d);
        }
        for v in [
            l.dof as u64,
            u64::from(l.iterations),
            u64::from(l.status.code()),
            u64::from(l.saturated_px),
        ] {
            b.push(b',');
            put_uint(&mut b, v);
        }
        for (v, d) in [
            (s.photons[0], 3),
            (s.photons[1], 3),
            (s.background[0], 3),
            (s.background[1], 3),
            (s.ratio, 5),
            (s.ratio_err, 5),
        ] {
            b.push(b',');
            put_fixed(&mut b, v, d);
        }
        b.push(b',');
        put_uint(&mut b, s.dye as u64);
        b.push(b'\n');
        if b.len() > 1 << 16 {
            out.write_all(&b).map_err(|e| out.write_err(e))?;
            b.clear();
        }
    }
    out.write_all(&b).map_err(|e| out.write_err(e))?;
    out.commit()
}

/// A ratiometric table read back: each row's localization (the 2-D
/// columns) and its split columns.
pub fn read_split_csv(path: &Path) -> Result<Vec<SplitLoc>, IoError> {
    let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
        path: path.to_path_buf(),
        err,
    })?;
    let bad = |line: usize, detail: String| IoError::BadInput {
        path: PathBuf::from(path),
        detail: format!("line {line}: {detail}"),
    };
    let mut lines = text.lines();
    if lines.next() != Some(split_header().as_str()) {
        return Err(bad(1, "not a ratiometric table (its header differs)".into()));
    }
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate() {
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(k + 2, e.to_string()))?;
        if v.len() != 27 {
            return Err(bad(k + 2, format!("{} columns, expected 27", v.len())));
        }
        let loc = smlm_core::Localization {
            frame: (v[1] as usize).saturating_sub(1),
            x_nm: v[2],
            y_nm: v[3],
            sigma_nm: v[4],
            photons: v[5],
            background: v[6],
            bkgstd: v[7],
            unc_x_nm: v[9],
            unc_y_nm: v[10],
            crlb_x_nm: v[11],
            crlb_y_nm: v[12],
            unc_photons: v[13],
            snr: v[14],
            chi2: v[15],
            dof: v[16] as usize,
            iterations: v[17] as u32,
            status: smlm_core::LocStatus::from_code(v[18] as u8).unwrap_or_default(),
            saturated_px: v[19] as u32,
            z_nm: f64::NAN,
            unc_z_nm: f64::NAN,
            crlb_z_nm: f64::NAN,
            group_size: 1,
        };
        rows.push(SplitLoc {
            loc,
            photons: [v[20], v[21]],
            background: [v[22], v[23]],
            ratio: v[24],
            ratio_err: v[25],
            dye: v[26] as usize,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registration_and_table_round_trip() {
        let dir = std::env::temp_dir().join(format!("smlm-split-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = SplitFile {
            layout: SplitLayout::TopBottom,
            frame_px: (128, 256),
            pixel_size_nm: 100.0,
            to_ch1: Affine::similarity(1.002, 0.01, [1.25, -3.5]),
            residual_rms_nm: 2.5,
            pairs: 40,
            rejected: 2,
        };
        let p = dir.join("reg.toml");
        write_split(&p, &f).unwrap();
        assert_eq!(read_split(&p).unwrap(), f);
        // A file another program wrote, with a wrong layout: one line naming it.
        let text = std::fs::read_to_string(&p).unwrap().replace("top-bottom", "diagonal");
        std::fs::write(&p, text).unwrap();
        let e = read_split(&p).unwrap_err().to_string();
        assert!(
            e.contains("reg.toml") && e.contains("diagonal") && !e.contains('\n'),
            "{e}"
        );
        assert!(write_split(&p, &SplitFile { pairs: 2, ..f.clone() }).is_err());
        let row = SplitLoc {
            loc: smlm_core::Localization {
                frame: 3,
                x_nm: 1234.5,
                y_nm: 99.25,
                photons: 1000.0,
                ..Default::default()
            },
            photons: [300.0, 700.0],
            background: [10.0, 12.0],
            ratio: 0.7,
            ratio_err: 0.02,
            dye: 2,
        };
        let t = dir.join("locs.csv");
        write_split_csv(&t, &[row, row]).unwrap();
        let back = read_split_csv(&t).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(
            (back[1].loc.frame, back[1].dye, back[1].photons),
            (3, 2, [300.0, 700.0])
        );
        assert_eq!((back[0].loc.x_nm, back[0].ratio), (1234.5, 0.7));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
