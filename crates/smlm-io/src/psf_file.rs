//! The PSF calibration file: one versioned TOML file for the 3-D models,
//! the astigmatic Gaussian and the cubic spline (either or both).
//!
//! ```toml
//! format = "smlm-psf"
//! version = 2
//! model = "spline"              # the model `localize --psf` uses unless --model says
//! pixel_size_nm = 100.0         # the pixel size it was calibrated at
//! z_range_nm = [-600.0, 600.0]  # fits are bounded to it
//!
//! [astigmatic.x]                # σₓ(z) = σ₀·√(1 + u² + a·u³ + b·u⁴), u = (z − c)/d
//! sigma0_px = 1.2
//! c_nm = -200.0
//! d_nm = 400.0
//! a = 0.05
//! b = 0.02
//!
//! [astigmatic.y]
//! sigma0_px = 1.2
//! c_nm = 200.0
//! d_nm = 400.0
//! a = 0.05
//! b = 0.02
//!
//! [spline]                      # the PSF sampled at camera pixels in x, y
//! nx = 21                       # odd: sample i is a pixel centred i − (nx−1)/2 px from the emitter
//! ny = 21
//! nz = 49                       # plane k: the emitter at z = z0_nm + k·z_step_nm
//! z0_nm = -600.0
//! z_step_nm = 25.0
//! encoding = "f32-le-base64"    # nx·ny·nz little-endian float32, [z][y][x], base64
//! samples = "…"                 # each plane sums to 1 (fraction of the photons)
//!
//! [calibration]                 # how it was made (optional, informative)
//! beads_used = 18
//! beads_rejected = 2
//! ```
//!
//! z is on the calibration stack's own axis: z increases with frame order,
//! and z = 0 is where σₓ = σ_y unless the calibration chose otherwise.
//! The spline's coefficients (a tensor-product cubic B-spline through the
//! samples) are computed when the file is loaded. Version 1 files (the
//! astigmatic model alone) are read as they are.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::camera_dir::toml_message;
use crate::{AtomicFile, IoError};

/// The format's name and the version this build writes; it reads 1 and 2.
pub const PSF_FORMAT: &str = "smlm-psf";
pub const PSF_VERSION: u32 = 2;

/// The spline samples' encoding (the only one so far).
pub const SPLINE_ENCODING: &str = "f32-le-base64";

/// The most samples a spline may hold (64 M floats, 256 MB): a limit for
/// untrusted files.
pub const MAX_SPLINE_SAMPLES: usize = 1 << 26;

/// One axis's defocus curve σ(z) = σ₀·√(1 + u² + a·u³ + b·u⁴), u = (z − c)/d.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AxisCurve {
    /// Width at this axis's focus (px).
    pub sigma0_px: f64,
    /// This axis's focal plane (nm).
    pub c_nm: f64,
    /// Depth of focus (nm).
    pub d_nm: f64,
    #[serde(default)]
    pub a: f64,
    #[serde(default)]
    pub b: f64,
}

/// The astigmatic model's two curves.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Astigmatic {
    pub x: AxisCurve,
    pub y: AxisCurve,
}

/// The cubic-spline PSF's samples: the fraction of an emitter's photons in
/// a camera pixel centred (i − (nx−1)/2, j − (ny−1)/2) px from it, with the
/// emitter at z = `z0_nm` + k·`z_step_nm`; `samples` is [z][y][x].
#[derive(Clone, Debug, PartialEq)]
pub struct SplineSamples {
    pub nx: usize,
    pub ny: usize,
    pub nz: usize,
    /// z of plane 0 (nm).
    pub z0_nm: f64,
    /// Distance between planes (nm).
    pub z_step_nm: f64,
    pub samples: Vec<f32>,
}

impl SplineSamples {
    /// z of the last plane (nm).
    pub fn z_end_nm(&self) -> f64 {
        self.z0_nm + (self.nz.max(1) - 1) as f64 * self.z_step_nm
    }

    fn validate(&self) -> Result<(), String> {
        for (name, n) in [("nx", self.nx), ("ny", self.ny)] {
            if n < 5 || n % 2 == 0 || n > 255 {
                return Err(format!("spline.{name} must be odd and between 5 and 255, got {n}"));
            }
        }
        if self.nz < 4 || self.nz > 100_000 {
            return Err(format!("spline.nz must be between 4 and 100000, got {}", self.nz));
        }
        if !(self.z0_nm.is_finite() && self.z_step_nm.is_finite() && self.z_step_nm > 0.0) {
            return Err(format!(
                "spline.z0_nm must be finite and spline.z_step_nm positive, got {} and {}",
                self.z0_nm, self.z_step_nm
            ));
        }
        let n = self.nx * self.ny * self.nz;
        if n > MAX_SPLINE_SAMPLES {
            return Err(format!(
                "spline holds {n} samples, more than the limit of {MAX_SPLINE_SAMPLES}"
            ));
        }
        if self.samples.len() != n {
            return Err(format!(
                "spline.samples holds {} values but nx·ny·nz = {n}",
                self.samples.len()
            ));
        }
        if let Some(i) = self.samples.iter().position(|v| !v.is_finite()) {
            return Err(format!("spline.samples[{i}] is not a finite number"));
        }
        Ok(())
    }
}

/// The spline as it is stored: sizes and the base64 samples.
#[derive(Serialize, Deserialize, Clone, Debug)]
#[serde(deny_unknown_fields)]
struct SplineToml {
    nx: usize,
    ny: usize,
    nz: usize,
    z0_nm: f64,
    z_step_nm: f64,
    encoding: String,
    samples: String,
}

/// How a calibration was made (informative; not needed to use it).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct CalibrationInfo {
    /// Beads averaged into the model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beads_used: Option<u32>,
    /// Beads found but left out (neighbours, aggregates, too few planes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beads_rejected: Option<u32>,
    /// RMS of the beads' widths about the fitted defocus curves (nm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curve_residual_rms_nm: Option<f64>,
    /// RMS of the beads' aligned images about the spline, relative to its peak.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spline_residual_rms: Option<f64>,
    /// RMS z error (nm) of each model refitted to the beads' planes: the
    /// astigmatic Gaussian's systematic error on the measured PSF.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub astig_z_error_rms_nm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spline_z_error_rms_nm: Option<f64>,
    /// Distance between the stack's planes (nm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_step_nm: Option<f64>,
    /// The bead stack it was made from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// The file as TOML holds it.
#[derive(Serialize, Deserialize, Clone, Debug)]
#[serde(deny_unknown_fields)]
struct PsfToml {
    format: String,
    version: u32,
    model: String,
    pixel_size_nm: f64,
    z_range_nm: [f64; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    astigmatic: Option<Astigmatic>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    spline: Option<SplineToml>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    calibration: Option<CalibrationInfo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    notes: Option<String>,
}

/// A PSF calibration: the astigmatic model, the spline, or both.
#[derive(Clone, Debug, PartialEq)]
pub struct PsfFile {
    /// The model `localize --psf` uses when `--model` is not given:
    /// "astigmatic" or "spline".
    pub model: String,
    /// Pixel size (nm) the calibration was made at.
    pub pixel_size_nm: f64,
    /// The calibrated z range (nm), low to high.
    pub z_range_nm: [f64; 2],
    pub astigmatic: Option<Astigmatic>,
    pub spline: Option<SplineSamples>,
    pub calibration: Option<CalibrationInfo>,
    /// Free text (how and when the calibration was made).
    pub notes: Option<String>,
}

impl PsfFile {
    /// An astigmatic calibration.
    pub fn astigmatic(pixel_size_nm: f64, z_range_nm: [f64; 2], curves: Astigmatic) -> PsfFile {
        PsfFile {
            model: "astigmatic".into(),
            pixel_size_nm,
            z_range_nm,
            astigmatic: Some(curves),
            spline: None,
            calibration: None,
            notes: None,
        }
    }

    /// The models the file holds, by name.
    pub fn models(&self) -> Vec<&'static str> {
        let mut m = Vec::new();
        if self.astigmatic.is_some() {
            m.push("astigmatic");
        }
        if self.spline.is_some() {
            m.push("spline");
        }
        m
    }

    /// The checks beyond the TOML syntax; one line naming what is wrong.
    fn validate(&self) -> Result<(), String> {
        if !(self.pixel_size_nm.is_finite() && self.pixel_size_nm > 0.0) {
            return Err(format!(
                "pixel_size_nm must be a positive number of nm, got {}",
                self.pixel_size_nm
            ));
        }
        let [z0, z1] = self.z_range_nm;
        if !(z0.is_finite() && z1.is_finite() && z1 > z0) {
            return Err(format!(
                "z_range_nm must be [low, high] in nm with low < high, got [{z0}, {z1}]"
            ));
        }
        if let Some(a) = self.astigmatic {
            for (axis, c) in [("x", a.x), ("y", a.y)] {
                if !(c.sigma0_px.is_finite() && c.sigma0_px > 0.0 && c.sigma0_px < 32.0) {
                    return Err(format!(
                        "astigmatic.{axis}.sigma0_px must be between 0 and 32 px, got {}",
                        c.sigma0_px
                    ));
                }
                if !(c.d_nm.is_finite() && c.d_nm > 0.0) {
                    return Err(format!(
                        "astigmatic.{axis}.d_nm must be a positive number of nm, got {}",
                        c.d_nm
                    ));
                }
                if ![c.c_nm, c.a, c.b].iter().all(|v| v.is_finite()) {
                    return Err(format!("astigmatic.{axis}: c_nm, a and b must be finite numbers"));
                }
            }
        }
        if let Some(s) = &self.spline {
            s.validate()?;
            let tol = 1e-6 * s.z_step_nm;
            if z0 < s.z0_nm - tol || z1 > s.z_end_nm() + tol {
                return Err(format!(
                    "z_range_nm [{z0}, {z1}] reaches beyond the spline's planes ({} to {} nm)",
                    s.z0_nm,
                    s.z_end_nm()
                ));
            }
        }
        match self.model.as_str() {
            "astigmatic" if self.astigmatic.is_none() => {
                Err("model \"astigmatic\" needs the [astigmatic.x] and [astigmatic.y] tables".into())
            }
            "spline" if self.spline.is_none() => Err("model \"spline\" needs the [spline] table".into()),
            "astigmatic" | "spline" => Ok(()),
            m => Err(format!("model must be \"astigmatic\" or \"spline\", got \"{m}\"")),
        }
    }

    fn from_toml(t: PsfToml) -> Result<PsfFile, String> {
        if t.format != PSF_FORMAT {
            return Err(format!("format must be \"{PSF_FORMAT}\", got \"{}\"", t.format));
        }
        if !(1..=PSF_VERSION).contains(&t.version) {
            return Err(format!(
                "version {} is not one this smlm reads (it reads versions 1 to {PSF_VERSION})",
                t.version
            ));
        }
        if t.version == 1 && t.spline.is_some() {
            return Err("a version 1 file holds no [spline] table (the spline came with version 2)".into());
        }
        let spline = match t.spline {
            None => None,
            Some(s) => {
                if s.encoding != SPLINE_ENCODING {
                    return Err(format!(
                        "spline.encoding must be \"{SPLINE_ENCODING}\", got \"{}\"",
                        s.encoding
                    ));
                }
                let n = s.nx.saturating_mul(s.ny).saturating_mul(s.nz);
                if n > MAX_SPLINE_SAMPLES {
                    return Err(format!(
                        "spline holds {n} samples, more than the limit of {MAX_SPLINE_SAMPLES}"
                    ));
                }
                let bytes = base64_decode(&s.samples).map_err(|e| format!("spline.samples: {e}"))?;
                if bytes.len() % 4 != 0 {
                    return Err(format!(
                        "spline.samples decodes to {} bytes, not a whole number of float32",
                        bytes.len()
                    ));
                }
                let samples = bytes
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                Some(SplineSamples {
                    nx: s.nx,
                    ny: s.ny,
                    nz: s.nz,
                    z0_nm: s.z0_nm,
                    z_step_nm: s.z_step_nm,
                    samples,
                })
            }
        };
        let p = PsfFile {
            model: t.model,
            pixel_size_nm: t.pixel_size_nm,
            z_range_nm: t.z_range_nm,
            astigmatic: t.astigmatic,
            spline,
            calibration: t.calibration,
            notes: t.notes,
        };
        p.validate()?;
        Ok(p)
    }

    fn to_toml(&self) -> PsfToml {
        PsfToml {
            format: PSF_FORMAT.into(),
            version: PSF_VERSION,
            model: self.model.clone(),
            pixel_size_nm: self.pixel_size_nm,
            z_range_nm: self.z_range_nm,
            astigmatic: self.astigmatic,
            spline: self.spline.as_ref().map(|s| SplineToml {
                nx: s.nx,
                ny: s.ny,
                nz: s.nz,
                z0_nm: s.z0_nm,
                z_step_nm: s.z_step_nm,
                encoding: SPLINE_ENCODING.into(),
                samples: base64_encode(&s.samples.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()),
            }),
            calibration: self.calibration.clone(),
            notes: self.notes.clone(),
        }
    }
}

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Standard base64 (RFC 4648, with padding).
fn base64_encode(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let v = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                out.push(B64[(v >> (18 - 6 * k)) as usize & 63] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Decodes standard base64; whitespace is ignored, anything else is an error.
fn base64_decode(text: &str) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let (mut acc, mut bits, mut pad) = (0u32, 0u32, 0usize);
    for (i, ch) in text.bytes().enumerate() {
        let v = match ch {
            b'A'..=b'Z' => ch - b'A',
            b'a'..=b'z' => ch - b'a' + 26,
            b'0'..=b'9' => ch - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            b'=' => {
                pad += 1;
                continue;
            }
            b' ' | b'\n' | b'\r' | b'\t' => continue,
            _ => return Err(format!("character {i} ('{}') is not base64", ch as char)),
        };
        if pad > 0 {
            return Err("base64 data continues after its padding".into());
        }
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    if pad > 2 || bits >= 6 {
        return Err("base64 data is truncated".into());
    }
    Ok(out)
}

/// Reads and checks a PSF calibration file.
pub fn read_psf(path: &Path) -> Result<PsfFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
        path: path.to_path_buf(),
        err,
    })?;
    let t: PsfToml = toml::from_str(&text).map_err(|e| IoError::Config {
        path: path.to_path_buf(),
        detail: toml_message(&e, &text),
    })?;
    PsfFile::from_toml(t).map_err(|detail| IoError::Config {
        path: path.to_path_buf(),
        detail,
    })
}

/// Writes a PSF calibration file atomically (checked as [`read_psf`] checks).
pub fn write_psf(path: &Path, psf: &PsfFile) -> Result<(), IoError> {
    psf.validate().map_err(|detail| IoError::BadInput {
        path: path.to_path_buf(),
        detail,
    })?;
    let body = toml::to_string(&psf.to_toml()).map_err(|e| IoError::BadInput {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    let mut f = AtomicFile::create(path)?;
    use std::io::Write;
    f.write_all(b"# smlm PSF calibration: see `smlm_io::psf_file` for the format.\n")
        .and_then(|_| f.write_all(body.as_bytes()))
        .map_err(|e| f.write_err(e))?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> PsfFile {
        let c = |c_nm| AxisCurve {
            sigma0_px: 1.2,
            c_nm,
            d_nm: 400.0,
            a: 0.05,
            b: 0.02,
        };
        PsfFile::astigmatic(
            70.0,
            [-600.0, 600.0],
            Astigmatic {
                x: c(-200.0),
                y: c(200.0),
            },
        )
    }

    #[test]
    fn round_trips_and_refuses_what_it_cannot_use() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("psf.toml");
        write_psf(&p, &example()).unwrap();
        assert_eq!(read_psf(&p).unwrap(), example());
        let text = std::fs::read_to_string(&p).unwrap();
        for (from, to, expect) in [
            ("version = 2", "version = 7", "version 7"),
            (
                "model = \"astigmatic\"",
                "model = \"spline\"",
                "needs the [spline] table",
            ),
            ("model = \"astigmatic\"", "model = \"gauss\"", "model must be"),
            ("pixel_size_nm = 70.0", "pixel_size_nm = -1.0", "pixel_size_nm"),
            (
                "z_range_nm = [-600.0, 600.0]",
                "z_range_nm = [600.0, -600.0]",
                "low < high",
            ),
            ("d_nm = 400.0", "d_nm = 0.0", "d_nm"),
            ("sigma0_px = 1.2", "sigma0_px = 1.2\nwobble = 3", "unknown field"),
            ("format = \"smlm-psf\"", "format = \"other\"", "format must be"),
        ] {
            assert!(text.contains(from), "{from} not in {text}");
            std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
            let e = read_psf(&p).unwrap_err().to_string();
            assert!(e.contains(expect) && e.lines().count() == 1, "{from} → {to}: {e}");
        }
        std::fs::write(&p, "not toml [").unwrap();
        assert!(read_psf(&p).unwrap_err().to_string().contains("psf.toml"));
    }

    fn with_spline() -> PsfFile {
        let (nx, ny, nz) = (7, 5, 6);
        let samples = (0..nx * ny * nz).map(|i| (i as f32).sin() * 1e-3 + 0.02).collect();
        PsfFile {
            model: "spline".into(),
            spline: Some(SplineSamples {
                nx,
                ny,
                nz,
                z0_nm: -625.0,
                z_step_nm: 250.0,
                samples,
            }),
            calibration: Some(CalibrationInfo {
                beads_used: Some(12),
                beads_rejected: Some(1),
                ..Default::default()
            }),
            ..example()
        }
    }

    #[test]
    fn base64_round_trips_every_length_and_refuses_garbage() {
        for n in 0..20 {
            let b: Vec<u8> = (0..n).map(|i| (i * 37 + 11) as u8).collect();
            let t = base64_encode(&b);
            assert_eq!(t.len() % 4, 0);
            assert_eq!(base64_decode(&t).unwrap(), b, "{n} bytes: {t}");
        }
        // RFC 4648's test vectors.
        assert_eq!(base64_encode(b"foob"), "Zm9vYg==");
        assert_eq!(base64_encode(b"fooba"), "Zm9vYmE=");
        assert!(base64_decode("Zm9v!mE=").unwrap_err().contains("not base64"));
        assert!(base64_decode("Zm9vY").unwrap_err().contains("truncated"));
        assert!(base64_decode("Zg==Zg==").unwrap_err().contains("after its padding"));
    }

    #[test]
    fn a_spline_round_trips_and_its_faults_are_named() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("psf.toml");
        write_psf(&p, &with_spline()).unwrap();
        let back = read_psf(&p).unwrap();
        assert_eq!(back, with_spline());
        assert_eq!(back.models(), ["astigmatic", "spline"]);
        let text = std::fs::read_to_string(&p).unwrap();
        for (from, to, expect) in [
            ("nx = 7", "nx = 8", "must be odd"),
            ("nz = 6", "nz = 7", "nx·ny·nz"),
            ("encoding = \"f32-le-base64\"", "encoding = \"npy\"", "spline.encoding"),
            ("samples = \"", "samples = \"#", "not base64"),
            ("z_step_nm = 250.0", "z_step_nm = 100.0", "beyond the spline's planes"),
            ("version = 2", "version = 1", "version 1 file holds no [spline]"),
            ("beads_used = 12", "beads_used = 12\nmood = 1", "unknown field"),
            ("nx = 7\nny = 5\nnz = 6", "nx = 255\nny = 255\nnz = 100000", "limit"),
        ] {
            assert!(text.contains(from), "{from} not in {text}");
            std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
            let e = read_psf(&p).unwrap_err().to_string();
            assert!(e.contains(expect) && e.lines().count() == 1, "{from} → {to}: {e}");
        }
        // A NaN sample is refused when written, and when read.
        let mut bad = with_spline();
        bad.spline.as_mut().unwrap().samples[3] = f32::NAN;
        let e = write_psf(&p, &bad).unwrap_err().to_string();
        assert!(e.contains("samples[3]"), "{e}");
        std::fs::write(&p, toml::to_string(&bad.to_toml()).unwrap()).unwrap();
        assert!(read_psf(&p).unwrap_err().to_string().contains("samples[3]"));
    }

    #[test]
    fn version_1_files_still_read() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("psf.toml");
        write_psf(&p, &example()).unwrap();
        let text = std::fs::read_to_string(&p)
            .unwrap()
            .replacen("version = 2", "version = 1", 1);
        std::fs::write(&p, text).unwrap();
        assert_eq!(read_psf(&p).unwrap(), example());
    }
}
