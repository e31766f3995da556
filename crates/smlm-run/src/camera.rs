//! The camera of a run: its maps for the movie's region of the sensor (or
//! their medians, the paper's fallback), where that region lies, and a hash
//! of the maps the run read.

use crate::movie::FileOrigin;
use crate::Events;
use anyhow::{bail, Result};
use smlm_core::Camera;
use smlm_io::CameraToml;
use std::path::Path;

/// Where the movie's top-left pixel lies on the sensor (column, row; px)
/// and where that came from.
#[derive(Debug, Clone)]
pub struct Origin {
    pub px: (usize, usize),
    pub from: String,
}

/// The camera maps for a movie (or stack) of `w`×`h` px at `origin` on the
/// sensor (required when the movie is smaller than the maps; else the
/// file's metadata's ROI origin `file`, if any), as medians with
/// `uncorrected`, with the saturation level of camera.toml or else the
/// sample type's maximum. A metadata origin is only used where it is
/// needed: maps of the movie's own size were taken on the same ROI.
pub fn camera_region(
    camera: &Path,
    (w, h): (usize, usize),
    origins: (Option<(usize, usize)>, Option<FileOrigin>),
    uncorrected: bool,
    saturation_default: Option<f32>,
    what: &str,
    ev: &mut dyn Events,
) -> Result<(Camera, smlm_core::CameraRoi, Origin)> {
    let toml = smlm_io::read_camera_toml(camera)?;
    let cam = smlm_io::load_camera(camera, Some((w, h)))?;
    note_unusable(&cam, ev);
    camera_roi(cam, &toml, (w, h), origins, uncorrected, saturation_default, what, ev)
}

/// [`camera_region`] for a camera already loaded with its camera.toml
/// (the Python package's `smlm.Camera`). A uniform camera whose
/// camera.toml gives no sensor size grows to cover the region.
#[allow(clippy::too_many_arguments)]
pub fn camera_roi(
    mut cam: Camera,
    toml: &CameraToml,
    (w, h): (usize, usize),
    (origin, file): (Option<(usize, usize)>, Option<FileOrigin>),
    uncorrected: bool,
    saturation_default: Option<f32>,
    what: &str,
    ev: &mut dyn Events,
) -> Result<(Camera, smlm_core::CameraRoi, Origin)> {
    let larger = !cam.uniform && w <= cam.width && h <= cam.height && (cam.width, cam.height) != (w, h);
    if let (Some(o), Some((fo, from))) = (origin, &file) {
        if o != *fo {
            ev.warning(&format!(
                "--roi-origin {},{} differs from the {what}'s {from} ({},{}): using --roi-origin",
                o.0, o.1, fo.0, fo.1
            ));
        }
    }
    let chosen = match (origin, file) {
        (Some(o), _) => Some(Origin {
            px: o,
            from: "--roi-origin".into(),
        }),
        (None, Some((fo, from))) if larger => Some(Origin {
            px: fo,
            from: format!("the {what}'s {from}"),
        }),
        (None, _) if larger => bail!(
            "the {what} is {w}×{h} px but the camera maps are {}×{} px: give the {what}'s top-left pixel on the sensor with --roi-origin X,Y (column,row)",
            cam.width,
            cam.height
        ),
        (None, _) => None,
    };
    let (x0, y0) = chosen.as_ref().map_or((0, 0), |o| o.px);
    let (sw, sh) = (x0 + w, y0 + h);
    let sized = toml.width.is_some() && toml.height.is_some();
    if cam.uniform && !sized && (cam.width, cam.height) != (sw, sh) {
        let rn = cam.variance_e2.first().map_or(0.0, |v| v.max(0.0).sqrt());
        let o = cam.offset_adu.first().copied().unwrap_or(0.0);
        cam = Camera::uniform(sw, sh, cam.gain_e_per_adu, o, rn)?;
    }
    if uncorrected {
        cam = cam.medians();
    }
    let mut roi = cam.for_roi(x0, y0, w, h)?;
    roi.saturation_adu = toml
        .saturation
        .map(|s| s as f32)
        .or(saturation_default)
        .unwrap_or(f32::INFINITY);
    let origin = chosen.unwrap_or(Origin {
        px: (0, 0),
        from: "default".into(),
    });
    Ok((cam, roi, origin))
}

/// Tells how many pixels of the maps were unusable (variance 0, or a
/// non-finite value) and are treated as blemishes.
pub fn note_unusable(cam: &Camera, ev: &mut dyn Events) {
    if cam.unusable_px > 0 {
        ev.note(&format!(
            "{} pixel{} of the camera maps {} variance 0 or a non-finite value (dead, stuck or unmeasured): treated as blemish{} (no weight in any fit)",
            cam.unusable_px,
            if cam.unusable_px == 1 { "" } else { "s" },
            if cam.unusable_px == 1 { "has" } else { "have" },
            if cam.unusable_px == 1 { "" } else { "es" },
        ));
    }
}

/// A hash of the camera directory's files (camera.toml and the maps).
pub fn camera_maps_hash(camera: &Path) -> Result<String> {
    let files: Vec<_> = smlm_io::camera_dir::FILES.iter().map(|f| camera.join(f)).collect();
    Ok(smlm_io::record::hash_files(&files)?)
}
