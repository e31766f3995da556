//! The camera directory: `camera.toml` plus per-pixel maps.
//!
//! ```text
//! camera.toml     gain = <e⁻ per ADU> (required, > 0); optional offset (ADU),
//!                 read_noise (e⁻ rms), width, height (px), serial, notes
//! offset.tif      float32, ADU: per-pixel dark mean
//! variance.tif    float32, e⁻²: per-pixel dark variance × gain²
//! flatfield.tif   optional float32 multiplier, mean 1 (absent = 1)
//! blemish.tif     optional; non-zero marks a bad pixel
//! ```
//! Without offset.tif and variance.tif the camera is uniform, described by
//! the `offset` and `read_noise` scalars of camera.toml.

use std::fs;
use std::io::{ErrorKind, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use smlm_core::Camera;

use crate::tiff_source::MAX_FRAME_PIXELS;
use crate::tiff_write::write_map_u8;
use crate::{read_map, write_map_f32, AtomicFile, IoError};

/// File names inside a camera directory.
pub const CAMERA_TOML: &str = "camera.toml";
pub const OFFSET_TIF: &str = "offset.tif";
pub const VARIANCE_TIF: &str = "variance.tif";
pub const FLATFIELD_TIF: &str = "flatfield.tif";
pub const BLEMISH_TIF: &str = "blemish.tif";
/// Every file a camera directory may hold (what its hash covers and an output must not replace).
pub const FILES: [&str; 5] = [CAMERA_TOML, OFFSET_TIF, VARIANCE_TIF, FLATFIELD_TIF, BLEMISH_TIF];

/// The contents of `camera.toml`.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraToml {
    /// Average gain (e⁻ per ADU), > 0.
    pub gain: f64,
    /// Uniform offset (ADU), used when there are no map files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<f64>,
    /// Uniform read noise (e⁻ rms), used when there are no map files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub read_noise: Option<f64>,
    /// Sensor width (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<usize>,
    /// Sensor height (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<usize>,
    /// Raw level (ADU) at which the camera clips; pixels at or above it are
    /// censored in fits. Absent: the movie's integer maximum (65535 for
    /// uint16), none for float movies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation: Option<f64>,
    /// Camera serial number.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<String>,
    /// Free text (how and when the calibration was made).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
}

/// Comment written at the top of camera.toml.
const TOML_HEADER: &str = "# smlm camera directory: gain in e⁻/ADU, offset in ADU, read_noise in e⁻ rms,\n# width and height in px, saturation (optional) in ADU. Maps: offset.tif (ADU), variance.tif (e⁻²),\n# flatfield.tif (multiplier, mean 1), blemish.tif (non-zero = bad pixel).\n";

fn dir_err(dir: &Path, detail: String) -> IoError {
    IoError::CameraDir {
        path: dir.to_path_buf(),
        detail,
    }
}

/// Checks that `dir` exists and is a directory.
fn check_dir(dir: &Path) -> Result<(), IoError> {
    match fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(dir_err(dir, "is not a directory".into())),
        Err(e) if e.kind() == ErrorKind::NotFound => Err(dir_err(dir, "does not exist".into())),
        Err(err) => Err(IoError::Open {
            what: "camera directory",
            path: dir.to_path_buf(),
            err,
        }),
    }
}

/// A one-line message for a toml error: "line L, column C: message".
pub(crate) fn toml_message(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().replace('\n', "; ");
    match e.span().and_then(|s| text.get(..s.start)) {
        Some(before) => {
            let line = before.matches('\n').count() + 1;
            let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!("line {line}, column {col}: {msg}")
        }
        None => msg,
    }
}

fn check_size(w: usize, h: usize) -> Result<(), String> {
    if w == 0 || h == 0 || (w as u64).saturating_mul(h as u64) > MAX_FRAME_PIXELS {
        return Err(format!("a sensor of {w}×{h} px is not plausible (need 1 to 2^28 px)"));
    }
    Ok(())
}

/// Value checks beyond the toml syntax.
fn validate(t: &CameraToml) -> Result<(), String> {
    if !(t.gain.is_finite() && t.gain > 0.0) {
        return Err(format!("gain must be a positive number of e⁻ per ADU, got {}", t.gain));
    }
    if let Some(o) = t.offset.filter(|o| !o.is_finite()) {
        return Err(format!("offset must be a finite number of ADU, got {o}"));
    }
    if let Some(r) = t.read_noise.filter(|r| !(r.is_finite() && *r >= 0.0)) {
        return Err(format!("read_noise must be a non-negative number of e⁻ rms, got {r}"));
    }
    if let Some(s) = t.saturation.filter(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(format!("saturation must be a positive number of ADU, got {s}"));
    }
    match (t.width, t.height) {
        (Some(w), Some(h)) => check_size(w, h)?,
        (Some(_), None) => return Err("width is given without height".into()),
        (None, Some(_)) => return Err("height is given without width".into()),
        (None, None) => {}
    }
    Ok(())
}

/// Reads and checks `dir/camera.toml`.
pub fn read_camera_toml(dir: &Path) -> Result<CameraToml, IoError> {
    check_dir(dir)?;
    let path = dir.join(CAMERA_TOML);
    let text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == ErrorKind::NotFound => {
            return Err(dir_err(
                dir,
                "has no camera.toml (it needs at least `gain = <e⁻ per ADU>`)".into(),
            ))
        }
        Err(err) => return Err(IoError::Read { path, err }),
    };
    let t: CameraToml = toml::from_str(&text).map_err(|e| IoError::Config {
        path: path.clone(),
        detail: toml_message(&e, &text),
    })?;
    validate(&t).map_err(|detail| IoError::Config { path, detail })?;
    Ok(t)
}

/// Writes `dir/camera.toml` atomically (fields that are `None` are left out).
pub fn write_camera_toml(dir: &Path, t: &CameraToml) -> Result<(), IoError> {
    let path = dir.join(CAMERA_TOML);
    validate(t).map_err(|detail| IoError::BadInput {
        path: path.clone(),
        detail,
    })?;
    let body = toml::to_string(t).map_err(|e| IoError::BadInput {
        path: path.clone(),
        detail: e.to_string().replace('\n', "; "),
    })?;
    let mut out = AtomicFile::create(&path)?;
    out.write_all(TOML_HEADER.as_bytes())
        .and_then(|_| out.write_all(body.as_bytes()))
        .map_err(|e| out.write_err(e))?;
    out.commit()
}

/// A map file that is present, with its size.
struct Map {
    name: &'static str,
    width: usize,
    height: usize,
    data: Vec<f32>,
}

fn exists(p: &Path) -> bool {
    fs::metadata(p).is_ok()
}

fn read_optional(dir: &Path, name: &'static str) -> Result<Option<Map>, IoError> {
    let p = dir.join(name);
    if !exists(&p) {
        // A link that leads nowhere (dangling, or a loop) is a map the
        // user meant to give, not an absent one.
        if let Ok(m) = fs::symlink_metadata(&p) {
            if m.file_type().is_symlink() {
                let why = fs::metadata(&p).err().map_or_else(String::new, |e| format!(": {e}"));
                return Err(IoError::BadInput {
                    path: p.clone(),
                    detail: format!("a symbolic link that cannot be followed{why}"),
                });
            }
        }
        return Ok(None);
    }
    let (width, height, data) = read_map(&p)?;
    Ok(Some(Map {
        name,
        width,
        height,
        data,
    }))
}

/// Loads a camera directory. With offset.tif and variance.tif the camera
/// has per-pixel maps (plus flatfield.tif and blemish.tif if present);
/// without them it is uniform, from camera.toml's `offset` and `read_noise`,
/// with the sensor size from camera.toml or else `sensor_hint` (width,
/// height in px, e.g. the movie's size). Pixels whose map values cannot be
/// used (variance 0 or non-finite, non-finite offset or flat field) become
/// blemishes rather than errors; their number is the camera's
/// `unusable_px`, for the caller to report.
pub fn load_camera(dir: &Path, sensor_hint: Option<(usize, usize)>) -> Result<Camera, IoError> {
    let t = read_camera_toml(dir)?;
    let offset = read_optional(dir, OFFSET_TIF)?;
    let variance = read_optional(dir, VARIANCE_TIF)?;
    let flat = read_optional(dir, FLATFIELD_TIF)?;
    let blemish = read_optional(dir, BLEMISH_TIF)?;

    let maps: Vec<&Map> = [&offset, &variance, &flat, &blemish].into_iter().flatten().collect();
    if let Some(first) = maps.first() {
        if let Some(m) = maps.iter().find(|m| (m.width, m.height) != (first.width, first.height)) {
            return Err(dir_err(
                dir,
                format!(
                    "{} is {}×{} px but {} is {}×{} px; all maps must have the same size",
                    first.name, first.width, first.height, m.name, m.width, m.height
                ),
            ));
        }
        if let (Some(w), Some(h)) = (t.width, t.height) {
            if (w, h) != (first.width, first.height) {
                return Err(dir_err(
                    dir,
                    format!(
                        "camera.toml gives a {w}×{h} px sensor but {} is {}×{} px",
                        first.name, first.width, first.height
                    ),
                ));
            }
        }
    }
    let map_size = maps.first().map(|m| (m.width, m.height));
    drop(maps);
    let cam_err = |err| IoError::Camera {
        path: dir.to_path_buf(),
        err,
    };
    let flat_vec = |m: Option<Map>| m.map(|m| m.data);
    let blemish_vec = |m: Option<Map>| m.map(|m| m.data.iter().map(|&v| v != 0.0).collect::<Vec<bool>>());

    match (offset, variance) {
        (Some(o), Some(v)) => Camera::from_maps(
            o.width,
            o.height,
            t.gain,
            o.data,
            v.data,
            flat_vec(flat),
            blemish_vec(blemish),
        )
        .map_err(cam_err),
        (Some(_), None) => Err(dir_err(
            dir,
            "has offset.tif but no variance.tif; give both maps, or neither and `offset`/`read_noise` in camera.toml"
                .into(),
        )),
        (None, Some(_)) => Err(dir_err(
            dir,
            "has variance.tif but no offset.tif; give both maps, or neither and `offset`/`read_noise` in camera.toml"
                .into(),
        )),
        (None, None) => {
            let (Some(o), Some(rn)) = (t.offset, t.read_noise) else {
                let missing = match (t.offset, t.read_noise) {
                    (None, None) => "`offset = <ADU>` and `read_noise = <e⁻ rms>`",
                    (None, _) => "`offset = <ADU>`",
                    _ => "`read_noise = <e⁻ rms>`",
                };
                return Err(dir_err(
                    dir,
                    format!("has no offset.tif/variance.tif maps, so camera.toml must give {missing}"),
                ));
            };
            let size = map_size.or(t.width.zip(t.height)).or(sensor_hint);
            let Some((w, h)) = size else {
                return Err(dir_err(
                    dir,
                    "a uniform camera needs the sensor size: add `width` and `height` (px) to camera.toml".into(),
                ));
            };
            check_size(w, h).map_err(|d| dir_err(dir, d))?;
            if flat.is_none() && blemish.is_none() {
                return Camera::uniform(w, h, t.gain, o as f32, rn as f32).map_err(cam_err);
            }
            // Uniform offset and read noise, with a flat field or blemish map.
            let n = w * h;
            Camera::from_maps(
                w,
                h,
                t.gain,
                vec![o as f32; n],
                vec![(rn * rn) as f32; n],
                flat_vec(flat),
                blemish_vec(blemish),
            )
            .map_err(cam_err)
        }
    }
}

/// Removes a stale optional map; a missing file is fine.
fn remove_stale(path: PathBuf) -> Result<(), IoError> {
    match fs::remove_file(&path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == ErrorKind::NotFound => Ok(()),
        Err(err) => Err(IoError::Write { path, err }),
    }
}

/// Writes a camera directory (created if needed): offset.tif, variance.tif,
/// flatfield.tif (only if some value ≠ 1), blemish.tif (uint8 0/1, only if
/// some pixel is bad) and camera.toml (`meta`, with gain and size from `cam`).
/// Each file is written atomically; camera.toml comes last.
pub fn write_camera(dir: &Path, cam: &Camera, meta: &CameraToml) -> Result<(), IoError> {
    cam.validate().map_err(|err| IoError::Camera {
        path: dir.to_path_buf(),
        err,
    })?;
    fs::create_dir_all(dir).map_err(|err| IoError::Create {
        path: dir.to_path_buf(),
        err,
    })?;
    let (w, h) = (cam.width, cam.height);
    write_map_f32(&dir.join(OFFSET_TIF), w, h, &cam.offset_adu)?;
    write_map_f32(&dir.join(VARIANCE_TIF), w, h, &cam.variance_e2)?;
    if cam.flat.iter().any(|&f| f != 1.0) {
        write_map_f32(&dir.join(FLATFIELD_TIF), w, h, &cam.flat)?;
    } else {
        remove_stale(dir.join(FLATFIELD_TIF))?;
    }
    if cam.blemish.iter().any(|&b| b) {
        let mask: Vec<u8> = cam.blemish.iter().map(|&b| u8::from(b)).collect();
        write_map_u8(&dir.join(BLEMISH_TIF), w, h, &mask)?;
    } else {
        remove_stale(dir.join(BLEMISH_TIF))?;
    }
    let mut t = meta.clone();
    t.gain = cam.gain_e_per_adu;
    t.width = Some(w);
    t.height = Some(h);
    write_camera_toml(dir, &t)
}
