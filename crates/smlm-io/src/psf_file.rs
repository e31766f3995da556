//! The PSF calibration file: one versioned TOML file for the 3-D models.
//!
//! ```toml
//! format = "smlm-psf"
//! version = 1
//! model = "astigmatic"
//! pixel_size_nm = 70.0          # the pixel size it was calibrated at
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
//! ```
//!
//! z is on the calibration stack's own axis: z increases with frame order,
//! and z = 0 is where σₓ = σ_y unless the calibration chose otherwise.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::camera_dir::toml_message;
use crate::{AtomicFile, IoError};

/// The format's name and the version this build reads and writes.
pub const PSF_FORMAT: &str = "smlm-psf";
pub const PSF_VERSION: u32 = 1;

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

/// A PSF calibration.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PsfFile {
    pub format: String,
    pub version: u32,
    /// "astigmatic" (the cubic spline is to come).
    pub model: String,
    /// Pixel size (nm) the calibration was made at.
    pub pixel_size_nm: f64,
    /// The calibrated z range (nm), low to high.
    pub z_range_nm: [f64; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub astigmatic: Option<Astigmatic>,
    /// Free text (how and when the calibration was made).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
}

impl PsfFile {
    /// An astigmatic calibration.
    pub fn astigmatic(pixel_size_nm: f64, z_range_nm: [f64; 2], curves: Astigmatic) -> PsfFile {
        PsfFile {
            format: PSF_FORMAT.into(),
            version: PSF_VERSION,
            model: "astigmatic".into(),
            pixel_size_nm,
            z_range_nm,
            astigmatic: Some(curves),
            notes: None,
        }
    }

    /// The checks beyond the TOML syntax; one line naming what is wrong.
    fn validate(&self) -> Result<(), String> {
        if self.format != PSF_FORMAT {
            return Err(format!("format must be \"{PSF_FORMAT}\", got \"{}\"", self.format));
        }
        if self.version != PSF_VERSION {
            return Err(format!(
                "version {} is not one this smlm reads (it reads version {PSF_VERSION})",
                self.version
            ));
        }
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
        match self.model.as_str() {
            "astigmatic" => {
                let a = self
                    .astigmatic
                    .ok_or("model \"astigmatic\" needs the [astigmatic.x] and [astigmatic.y] tables")?;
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
                Ok(())
            }
            m => Err(format!("model must be \"astigmatic\", got \"{m}\"")),
        }
    }
}

/// Reads and checks a PSF calibration file.
pub fn read_psf(path: &Path) -> Result<PsfFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
        path: path.to_path_buf(),
        err,
    })?;
    let p: PsfFile = toml::from_str(&text).map_err(|e| IoError::Config {
        path: path.to_path_buf(),
        detail: toml_message(&e, &text),
    })?;
    p.validate().map_err(|detail| IoError::Config {
        path: path.to_path_buf(),
        detail,
    })?;
    Ok(p)
}

/// Writes a PSF calibration file atomically (checked as [`read_psf`] checks).
pub fn write_psf(path: &Path, psf: &PsfFile) -> Result<(), IoError> {
    psf.validate().map_err(|detail| IoError::BadInput {
        path: path.to_path_buf(),
        detail,
    })?;
    let body = toml::to_string(psf).map_err(|e| IoError::BadInput {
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
            ("version = 1", "version = 7", "version 7"),
            ("model = \"astigmatic\"", "model = \"spline\"", "model must be"),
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
}
