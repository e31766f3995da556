//! `smlm.Camera`: the camera maps of Lin et al. 2017 — offset (ADU),
//! read-noise variance (e⁻²), flat field, blemishes and gain (e⁻/ADU) —
//! loaded from or saved to a camera directory (camera.toml and the map
//! TIFFs, as `smlm calibrate` writes them) or measured from frames.

use std::path::PathBuf;

use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use smlm_core::calibrate::BlemishRule;

use crate::errors::{from_err, value};
use crate::movie::Movie;

/// Camera maps (full sensor) and their camera.toml.
#[pyclass(module = "smlm._smlm", name = "Camera", frozen)]
#[derive(Clone)]
pub struct Camera {
    pub cam: smlm_core::Camera,
    pub meta: smlm_io::CameraToml,
}

fn map<'py>(py: Python<'py>, cam: &smlm_core::Camera, v: Vec<f32>) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let a = numpy::ndarray::Array2::from_shape_vec((cam.height, cam.width), v).map_err(|e| value(e.to_string()))?;
    Ok(a.into_pyarray(py))
}

#[pymethods]
impl Camera {
    /// Loads a camera directory (camera.toml, offset.tif, variance.tif,
    /// flatfield.tif, blemish.tif as `smlm calibrate` writes them; a
    /// camera.toml alone is a uniform camera).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Camera> {
        if !path.exists() {
            return Err(crate::errors::raise(
                crate::errors::Kind::NotFound,
                format!("no camera directory {}", path.display()),
            ));
        }
        let meta = smlm_io::read_camera_toml(&path).map_err(from_err)?;
        let cam = smlm_io::load_camera(&path, None).map_err(from_err)?;
        Ok(Camera { cam, meta })
    }

    /// Writes the camera directory `path` (created if needed; each file
    /// written atomically).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        std::fs::create_dir_all(&path)
            .map_err(|e| value(format!("cannot create the directory {}: {e}", path.display())))?;
        smlm_io::write_camera(&path, &self.cam, &self.meta).map_err(from_err)
    }

    /// A uniform camera: one offset (ADU), read noise (e⁻ rms) and gain
    /// (e⁻/ADU) for every pixel of a `width`×`height` px sensor.
    #[staticmethod]
    #[pyo3(signature = (width, height, offset, read_noise, gain))]
    fn uniform(width: usize, height: usize, offset: f32, read_noise: f32, gain: f64) -> PyResult<Camera> {
        let cam = smlm_core::Camera::uniform(width, height, gain, offset, read_noise).map_err(from_err)?;
        let meta = smlm_io::CameraToml {
            gain,
            offset: Some(offset as f64),
            read_noise: Some(read_noise as f64),
            width: Some(width),
            height: Some(height),
            ..Default::default()
        };
        Ok(Camera { cam, meta })
    }

    /// Offset (ADU) and variance (e⁻²) maps from a dark series (`frames`:
    /// a numpy array, an iterable of 2-D frames or a TIFF path), as
    /// `smlm calibrate dark`: gain in e⁻/ADU; pixels whose offset exceeds
    /// the median by `blemish_offset` ADU or whose read noise exceeds
    /// `blemish_read_noise` e⁻ become blemishes.
    #[staticmethod]
    #[pyo3(signature = (frames, gain, blemish_offset=None, blemish_read_noise=None, serial=None))]
    fn from_dark(
        py: Python<'_>,
        frames: &Bound<'_, PyAny>,
        gain: f64,
        blemish_offset: Option<f64>,
        blemish_read_noise: Option<f64>,
        serial: Option<String>,
    ) -> PyResult<Camera> {
        for (name, v) in [
            ("blemish_offset", blemish_offset),
            ("blemish_read_noise", blemish_read_noise),
        ] {
            if let Some(v) = v {
                if !(v > 0.0 && v.is_finite()) {
                    return Err(value(format!("{name} must be a positive number, got {v}")));
                }
            }
        }
        let rule = BlemishRule {
            max_excess_offset_adu: blemish_offset,
            max_read_noise_e: blemish_read_noise,
        };
        let movie = Movie::from_py(frames, None)?;
        let (cal, w, h) = movie.run(py, &mut |src, _, _| {
            let (w, h) = (src.width(), src.height());
            smlm_pipeline::calibrate::dark_series(&mut &mut *src, gain, rule, |_| {})
                .map(|c| (c, w, h))
                .map_err(|e| e.to_string())
        })?;
        for w in cal.warnings() {
            let _ = py.import("warnings").and_then(|m| m.call_method1("warn", (w,)));
        }
        let cam = smlm_core::Camera::from_maps(
            w,
            h,
            gain,
            cal.offset_adu.clone(),
            cal.variance_e2.clone(),
            None,
            Some(cal.blemish.clone()),
        )
        .map_err(from_err)?;
        let meta = smlm_io::CameraToml {
            gain,
            serial,
            notes: Some(format!("dark calibration from Python ({} frames)", cal.frames)),
            ..Default::default()
        };
        Ok(Camera { cam, meta })
    }

    /// This camera with a local flat field (eq. 1–2, Gaussian σ = 9 px)
    /// measured from a smooth illumination series (`frames` as for
    /// `from_dark`) whose top-left pixel sits at `roi_origin` (column,
    /// row) on the sensor, as `smlm calibrate flat`.
    #[pyo3(signature = (frames, roi_origin=(0, 0)))]
    fn with_flat(&self, py: Python<'_>, frames: &Bound<'_, PyAny>, roi_origin: (usize, usize)) -> PyResult<Camera> {
        let movie = Movie::from_py(frames, None)?;
        let (x0, y0) = roi_origin;
        let cam = &self.cam;
        let (f_roi, w, h) = movie.run(py, &mut |src, _, _| {
            let (w, h) = (src.width(), src.height());
            let roi = cam.for_roi(x0, y0, w, h).map_err(|e| e.to_string())?;
            smlm_pipeline::calibrate::flat_series(&mut &mut *src, &roi.offset_adu, |_| {})
                .map(|(f, _, _)| (f, w, h))
                .map_err(|e| e.to_string())
        })?;
        let mut out = self.clone();
        if out.cam.uniform {
            out.cam.flat = vec![1.0; cam.width * cam.height];
        }
        for r in 0..h {
            for c in 0..w {
                out.cam.flat[(y0 + r) * cam.width + x0 + c] = f_roi[r * w + c];
            }
        }
        out.cam.uniform = false;
        Ok(out)
    }

    /// Sensor width (px).
    #[getter]
    fn width(&self) -> usize {
        self.cam.width
    }
    /// Sensor height (px).
    #[getter]
    fn height(&self) -> usize {
        self.cam.height
    }
    /// Average gain (e⁻ per ADU).
    #[getter]
    fn gain(&self) -> f64 {
        self.cam.gain_e_per_adu
    }
    /// Raw level (ADU) at which the camera clips, if camera.toml sets one.
    #[getter]
    fn saturation(&self) -> Option<f64> {
        self.meta.saturation
    }
    /// Offset map (ADU), rows × columns (a copy).
    #[getter]
    fn offset<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        map(py, &self.cam, self.cam.offset_adu.clone())
    }
    /// Read-noise variance map (e⁻²), rows × columns (a copy).
    #[getter]
    fn variance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        map(py, &self.cam, self.cam.variance_e2.clone())
    }
    /// Flat-field map (mean 1), rows × columns (a copy).
    #[getter]
    fn flat<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        map(py, &self.cam, self.cam.flat.clone())
    }
    /// Blemish mask (True: no weight in any fit), rows × columns (a copy).
    #[getter]
    fn blemish<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let a = numpy::ndarray::Array2::from_shape_vec((self.cam.height, self.cam.width), self.cam.blemish.clone())
            .map_err(|e| value(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!(
            "Camera({}×{} px, gain {} e⁻/ADU, {}, {} blemish pixels)",
            self.cam.width,
            self.cam.height,
            self.cam.gain_e_per_adu,
            if self.cam.uniform { "uniform" } else { "sCMOS maps" },
            self.cam.blemish.iter().filter(|b| **b).count()
        )
    }

    /// Pickling (Dask sends the camera to its workers): the maps and
    /// camera.toml as bytes.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let py = slf.py();
        let me = slf.get();
        let bytes = to_bytes(me).map_err(value)?;
        let ctor = py.import("smlm._smlm")?.getattr("Camera")?.getattr("_from_bytes")?;
        Ok((ctor, (PyBytes::new(py, &bytes),)))
    }

    #[staticmethod]
    fn _from_bytes(b: &[u8]) -> PyResult<Camera> {
        from_bytes(b).map_err(|e| value(format!("not a pickled smlm.Camera: {e}")))
    }
}

const MAGIC: &[u8; 8] = b"smlmcam1";

/// Maps as little-endian f32 (offset, variance, flat), the blemish mask as
/// bytes, then camera.toml's text.
fn to_bytes(c: &Camera) -> Result<Vec<u8>, String> {
    let toml = toml::to_string(&c.meta).map_err(|e| e.to_string())?;
    let n = c.cam.width * c.cam.height;
    let mut b = Vec::with_capacity(32 + 13 * n + toml.len());
    b.extend_from_slice(MAGIC);
    for v in [c.cam.width as u64, c.cam.height as u64] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&c.cam.gain_e_per_adu.to_le_bytes());
    b.push(c.cam.uniform as u8);
    for m in [&c.cam.offset_adu, &c.cam.variance_e2, &c.cam.flat] {
        for v in m.iter() {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b.extend(c.cam.blemish.iter().map(|&x| x as u8));
    b.extend_from_slice(toml.as_bytes());
    Ok(b)
}

fn from_bytes(b: &[u8]) -> Result<Camera, String> {
    let short = || "truncated".to_string();
    if b.len() < 33 || &b[..8] != MAGIC {
        return Err("bad header".into());
    }
    let u = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap_or([0; 8]));
    let (w, h) = (u(8) as usize, u(16) as usize);
    let gain = f64::from_le_bytes(b[24..32].try_into().map_err(|_| short())?);
    let uniform = b[32] != 0;
    let n = w.checked_mul(h).ok_or_else(short)?;
    let need = 33usize
        .checked_add(n.checked_mul(13).ok_or_else(short)?)
        .ok_or_else(short)?;
    if b.len() < need {
        return Err(short());
    }
    let f = |k: usize| -> Vec<f32> {
        let at = 33 + 4 * n * k;
        b[at..at + 4 * n]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let (offset_adu, variance_e2, flat) = (f(0), f(1), f(2));
    let blemish: Vec<bool> = b[33 + 12 * n..need].iter().map(|&x| x != 0).collect();
    let meta: smlm_io::CameraToml =
        toml::from_str(std::str::from_utf8(&b[need..]).map_err(|e| e.to_string())?).map_err(|e| e.to_string())?;
    let unusable_px = 0;
    Ok(Camera {
        cam: smlm_core::Camera {
            width: w,
            height: h,
            gain_e_per_adu: gain,
            offset_adu,
            variance_e2,
            flat,
            blemish,
            uniform,
            unusable_px,
        },
        meta,
    })
}
