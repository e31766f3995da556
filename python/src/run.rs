//! `localize`, `simulate`, `crlb`, `read_movie`: keyword options become
//! the run layer's specs by name (`threshold=4` is `smlm localize
//! --threshold 4`), so Python gets every option of the `smlm` command with
//! the same parsers and checks; the work runs in the same library calls,
//! with the GIL released.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use numpy::{IntoPyArray, PyArray3};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use smlm_core::{FrameError, FrameSource, LocStatus, Localization};
use smlm_io::{PicassoMeta, TableColumns};
use smlm_run::crlb::CrlbSpec;
use smlm_run::frames::{Held, Part};
use smlm_run::options::Opt;
use smlm_run::simulate::SimSpec;
use smlm_run::RunSpec;

use crate::camera::Camera;
use crate::errors::{from_anyhow, from_err, value};
use crate::movie::Movie;
use crate::table::Table;

/// How often a progress callback is called, at most.
const PROGRESS_EVERY: Duration = Duration::from_millis(200);

/// Keyword options as named options: True/False a flag, None left out, a
/// tuple or list joined with commas (`roi_origin=(3, 4)` is `"3,4"`),
/// anything else as its `str()`.
fn named_options(options: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<(String, Opt)>> {
    let mut out = Vec::new();
    let Some(options) = options else { return Ok(out) };
    for (k, v) in options.iter() {
        let k: String = k.extract()?;
        if v.is_none() {
            continue;
        }
        if let Ok(b) = v.cast::<pyo3::types::PyBool>() {
            out.push((k, Opt::Flag(b.is_true())));
            continue;
        }
        let text = if v.is_instance_of::<PyTuple>() || v.is_instance_of::<PyList>() {
            let parts: Vec<String> = v
                .try_iter()?
                .map(|x| x.and_then(|x| Ok(x.str()?.to_string())))
                .collect::<PyResult<_>>()?;
            parts.join(",")
        } else {
            v.str()?.to_string()
        };
        out.push((k, Opt::Text(text)));
    }
    Ok(out)
}

/// A camera argument: an `smlm.Camera` or a camera directory's path.
fn camera_of(obj: &Bound<'_, PyAny>) -> PyResult<Camera> {
    if let Ok(c) = obj.cast::<Camera>() {
        return Ok(c.get().clone());
    }
    let p: PathBuf = obj
        .py()
        .import("os")?
        .getattr("fspath")?
        .call1((obj,))
        .and_then(|p| p.extract())
        .map_err(|_| {
            value(format!(
                "camera must be an smlm.Camera or a camera directory's path, got {}",
                crate::source::type_name(obj)
            ))
        })?;
    let cam = smlm_io::load_camera(&p, None).map_err(from_err)?;
    let meta = smlm_io::read_camera_toml(&p).map_err(from_err)?;
    Ok(Camera { cam, meta })
}

/// Whether `obj` names a file (str or os.PathLike).
fn is_path(obj: &Bound<'_, PyAny>) -> PyResult<Option<PathBuf>> {
    if obj.is_instance_of::<pyo3::types::PyString>() || obj.hasattr("__fspath__")? {
        let p: PathBuf = obj.py().import("os")?.getattr("fspath")?.call1((obj,))?.extract()?;
        return Ok(Some(p));
    }
    Ok(None)
}

/// The run's spec, pixel size (nm) and movie path from `localize`'s
/// arguments, the options checked.
fn setup(
    movie: &Bound<'_, PyAny>,
    pixel_size: Option<f64>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<(RunSpec, f64, Option<PathBuf>)> {
    let path = is_path(movie)?;
    let movie_arg = path.as_ref().map_or("<array>".into(), |p| p.clone());
    let mut named = named_options(options)?;
    if let Some(p) = pixel_size {
        named.insert(0, ("pixel_size".into(), Opt::Text(p.to_string())));
    }
    let a = RunSpec::from_options(movie_arg, "<camera>", "<table>.csv", &named)
        .map_err(|e| value(format!("localize: {e}")))?;
    if a.resume || a.follow {
        return Err(value(
            "resume= and follow= are options of the smlm command, which writes its table to a file; smlm.localize returns the table in memory",
        ));
    }
    let ps = match (a.pixel_size, &path) {
        (Some(p), _) => p,
        (None, Some(_)) => {
            smlm_run::movie::pixel_size(&a, &mut smlm_run::Stderr)
                .map_err(from_anyhow)?
                .0
        }
        (None, None) => {
            return Err(value(
                "pixel_size (nm) is required for a movie given as an array or frames",
            ))
        }
    };
    // The options' checks, before any frame is read.
    smlm_run::config::localize_config(&a, ps).map_err(from_anyhow)?;
    Ok((a, ps, path))
}

/// A run's events for Python: progress to the callback at most every
/// [`PROGRESS_EVERY`] (Ctrl-C, or an exception in the callback, becomes a
/// stop request), warnings kept to be raised as `UserWarning`s once the
/// run is back under the GIL; other lines go nowhere (`smlm.localize`
/// prints nothing).
struct Progress {
    cb: Option<Py<PyAny>>,
    last: Instant,
    err: Mutex<Option<PyErr>>,
    warnings: Vec<String>,
}

impl Progress {
    fn new(cb: Option<Py<PyAny>>) -> Self {
        Progress {
            cb,
            last: Instant::now(),
            err: Mutex::new(None),
            warnings: Vec::new(),
        }
    }

    fn tick(&mut self, frames: usize, total: usize, locs: usize, last: bool) {
        if !last && self.last.elapsed() < PROGRESS_EVERY {
            return;
        }
        self.last = Instant::now();
        Python::attach(|py| {
            let r = py.check_signals().and_then(|_| match &self.cb {
                Some(cb) => cb.call1(py, (frames, total, locs)).map(|_| ()),
                None => Ok(()),
            });
            if let Err(e) = r {
                if let Ok(mut g) = self.err.lock() {
                    g.get_or_insert(e);
                }
                smlm_core::cancel::request();
            }
        });
    }

    /// The callback's exception (or Ctrl-C), if the run stopped for it.
    fn take(&self) -> Option<PyErr> {
        self.err.lock().ok().and_then(|mut g| g.take())
    }

    /// Raises each warning as a Python `UserWarning`.
    fn tell(&self, py: Python<'_>) -> PyResult<()> {
        warn_all(py, &self.warnings)
    }
}

impl smlm_run::Events for Progress {
    fn warning(&mut self, msg: &str) {
        self.warnings.push(msg.to_string());
    }
    fn note(&mut self, _msg: &str) {}
    fn say(&mut self, _line: &str) {}
    fn frames(&mut self, done: usize, total: usize, localizations: usize) {
        self.tick(done, total, localizations, done == total);
    }
}

/// Raises each of `msgs` as a Python `UserWarning`.
fn warn_all(py: Python<'_>, msgs: &[String]) -> PyResult<()> {
    for msg in msgs {
        PyErr::warn(
            py,
            &py.get_type::<pyo3::exceptions::PyUserWarning>(),
            &std::ffi::CString::new(msg.as_str()).unwrap_or_default(),
            1,
        )?;
    }
    Ok(())
}

/// Localizes `movie` (numpy array frames × rows × columns of any integer or
/// float dtype, an iterable of 2-D frames, or a TIFF path) with `camera`
/// (an `smlm.Camera` or a camera directory) at `pixel_size` nm, with the
/// options of `smlm localize` as keywords.
#[pyfunction]
#[pyo3(signature = (movie, camera, pixel_size=None, progress=None, _frame_offset=0, _edge_sigma=None, _edge_sigma_free=false, _psf_sigma_px=None, **options))]
#[allow(clippy::too_many_arguments)]
pub fn localize(
    py: Python<'_>,
    movie: &Bound<'_, PyAny>,
    camera: &Bound<'_, PyAny>,
    pixel_size: Option<f64>,
    progress: Option<Py<PyAny>>,
    _frame_offset: usize,
    _edge_sigma: Option<f64>,
    _edge_sigma_free: bool,
    _psf_sigma_px: Option<f64>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<Table> {
    let (a, ps, path) = setup(movie, pixel_size, options)?;
    // A chunk of smlm.dask gets the widths measured once for the movie.
    let part = if _edge_sigma.is_some() || _edge_sigma_free {
        Part::Chunk {
            psf_sigma_px: _psf_sigma_px,
            edge_sigma_px: _edge_sigma.filter(|_| !_edge_sigma_free),
        }
    } else {
        Part::Whole
    };
    let cam = camera_of(camera)?;
    if a.split.is_some() {
        let Some(path) = path else {
            return Err(value(
                "split-view localization (split=…) needs the movie as a TIFF path",
            ));
        };
        return localize_split(py, a, &cam, path);
    }
    let m = Movie::from_py(movie, Some(&a))?;
    // A TIFF's metadata may give the camera ROI's origin, as for the CLI.
    let file_origin = path.as_deref().and_then(smlm_run::movie::file_origin);
    let mut ev = Progress::new(progress);
    let mut locs: Vec<Localization> = Vec::new();
    let run = m.run(py, &mut |src, sat, _float| {
        let held = Held {
            camera: &cam.cam,
            toml: &cam.meta,
            saturation_adu: sat,
            file_origin,
        };
        smlm_run::frames::localize_frames(&a, src, held, ps, part, &mut locs, &mut ev).map_err(|e| format!("{e:#}"))
    });
    if let Some(e) = ev.take() {
        smlm_core::cancel::reset();
        return Err(e);
    }
    ev.tell(py)?;
    let r = run?;
    let (s, cfg) = (&r.summary, &r.cfg);
    let (w, h, n) = r.size;
    for l in &mut locs {
        l.frame += _frame_offset;
    }
    let mut summary = vec![
        ("frames".to_string(), s.frames as f64),
        ("localizations".to_string(), s.localizations as f64),
        ("converged".to_string(), s.converged as f64),
        ("written".to_string(), s.written as f64),
        ("seconds".to_string(), s.seconds),
        ("loc_per_s".to_string(), s.localizations as f64 / s.seconds.max(1e-9)),
        ("edge_sigma_px".to_string(), s.edge_sigma_px.unwrap_or(f64::NAN)),
        (
            "psf_fwhm_nm".to_string(),
            cfg.psf_sigma_nm * smlm_pipeline::psf_width::FWHM_PER_SIGMA,
        ),
        (
            "psf_fwhm_measured_nm".to_string(),
            r.width
                .as_ref()
                .and_then(|r| r.measured)
                .map_or(f64::NAN, |m| m.sigma_px * ps * smlm_pipeline::psf_width::FWHM_PER_SIGMA),
        ),
        (
            "psf_fwhm_measured_on_spots".to_string(),
            r.width
                .as_ref()
                .and_then(|r| r.measured)
                .map_or(0.0, |m| m.spots as f64),
        ),
    ];
    for st in LocStatus::ALL {
        summary.push((format!("status_{}", st.name()), s.by_status[st.code() as usize] as f64));
    }
    if let Some(c) = &r.checks {
        summary.extend(c.figures().into_iter().map(|(k, v)| (k.to_string(), v)));
    }
    Ok(Table {
        locs,
        cols: TableColumns {
            three_d: cfg.psf3d.is_some(),
            group_size: cfg.multi.is_some(),
            merged: false,
        },
        meta: Some(PicassoMeta {
            width_px: w as u64,
            height_px: h as u64,
            frames: n as u64,
            pixel_size_nm: ps,
        }),
        summary: Some(summary),
    })
}

/// A split view runs through the run layer ([`smlm_run::localize`]): the
/// camera saved to a temporary directory, the table written to a temporary
/// file and read back.
fn localize_split(py: Python<'_>, mut a: RunSpec, cam: &Camera, movie: PathBuf) -> PyResult<Table> {
    let dir = tempdir()?;
    let camdir = dir.join("camera");
    std::fs::create_dir_all(&camdir).map_err(|e| value(e.to_string()))?;
    smlm_io::write_camera(&camdir, &cam.cam, &cam.meta).map_err(from_err)?;
    a.movie = movie;
    a.camera = camdir;
    a.out = dir.join("table.csv");
    let out = a.out.clone();
    let mut ev = Progress::new(None);
    let r = py.detach(|| smlm_run::localize(&a, "smlm.localize (Python)", &mut ev));
    ev.tell(py)?;
    let t = r.map_err(from_anyhow).and_then(|_| crate::table::read_table(py, out));
    let _ = std::fs::remove_dir_all(&dir);
    t
}

fn tempdir() -> PyResult<PathBuf> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let d = std::env::temp_dir().join(format!(
        "smlm-py-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).map_err(|e| value(format!("cannot create {}: {e}", d.display())))?;
    Ok(d)
}

/// The frame indices the PSF width for edge fits is measured on, in a
/// movie of `n` frames.
#[pyfunction]
pub fn _edge_sigma_frames(n: usize) -> Vec<usize> {
    smlm_pipeline::edge_sigma_frames(n).collect()
}

/// The PSF's width of a movie of `n_frames` frames, from its frames
/// `_edge_sigma_frames(n_frames)` (`sample`, in that order), as a
/// whole-movie run measures it: (σ px of edge fits or None, σ px of the
/// run's PSF when measured or None, warnings).
#[pyfunction]
#[pyo3(signature = (sample, n_frames, camera, pixel_size, **options))]
pub fn _psf_width(
    py: Python<'_>,
    sample: &Bound<'_, PyAny>,
    n_frames: usize,
    camera: &Bound<'_, PyAny>,
    pixel_size: f64,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<(Option<f64>, Option<f64>, Vec<String>)> {
    let (a, _, _) = setup(sample, Some(pixel_size), options)?;
    let cam = camera_of(camera)?;
    let m = Movie::from_py(sample, Some(&a))?;
    let mut ev = Progress::new(None);
    let (edge, sigma) = m.run(py, &mut |src, sat, _| {
        let held = Held {
            camera: &cam.cam,
            toml: &cam.meta,
            saturation_adu: sat,
            file_origin: None,
        };
        smlm_run::frames::measure_width(&a, src, n_frames, held, pixel_size, &mut ev).map_err(|e| format!("{e:#}"))
    })?;
    Ok((edge, sigma, ev.warnings))
}

/// Simulates an sCMOS movie with `smlm simulate`'s options into the
/// directory `out` (movie.tif, camera/, truth.csv); returns their paths.
#[pyfunction]
#[pyo3(signature = (out, **options))]
pub fn simulate<'py>(
    py: Python<'py>,
    out: PathBuf,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut spec = SimSpec::new(&out);
    for (k, v) in named_options(options)? {
        spec.set(&k, &v).map_err(|e| value(format!("simulate: {e}")))?;
    }
    let mut ev = Progress::new(None);
    let r = py.detach(|| smlm_run::simulate::simulate(&spec, "smlm.simulate (Python)", &mut ev));
    ev.tell(py)?;
    r.map_err(from_anyhow)?;
    let d = PyDict::new(py);
    let pathlib = py.import("pathlib")?.getattr("Path")?;
    for (k, f) in [("movie", "movie.tif"), ("camera", "camera"), ("truth", "truth.csv")] {
        d.set_item(k, pathlib.call1((out.join(f),))?)?;
    }
    for (k, f) in [("dark", "dark.tif"), ("flat", "flat.tif")] {
        if out.join(f).exists() {
            d.set_item(k, pathlib.call1((out.join(f),))?)?;
        }
    }
    Ok(d)
}

/// The Cramér–Rao bound of the 2-D model (`smlm crlb`'s options as
/// keywords: psf_fwhm, sigma, read_noise, roi_half_size): a dict of
/// "x [nm]", "y [nm]", "photons", "background", "sigma [nm]" (standard
/// deviations).
#[pyfunction]
#[pyo3(signature = (photons, background, pixel_size, **options))]
pub fn crlb<'py>(
    py: Python<'py>,
    photons: f64,
    background: f64,
    pixel_size: f64,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut a = CrlbSpec::new(photons, background, pixel_size);
    for (k, v) in named_options(options)? {
        a.set(&k, &v).map_err(|e| value(format!("crlb: {e}")))?;
    }
    if a.psf.is_some() {
        return Err(value(
            "crlb: the 3-D bound (psf=…) is `smlm crlb --psf` on the command line",
        ));
    }
    let v = a.crlb_2d().map_err(from_anyhow)?;
    let p = a.pixel_size;
    let d = PyDict::new(py);
    d.set_item("x [nm]", v[0].sqrt() * p)?;
    d.set_item("y [nm]", v[1].sqrt() * p)?;
    d.set_item("photons", v[2].sqrt())?;
    d.set_item("background", v[3].sqrt())?;
    d.set_item("sigma [nm]", v[4].sqrt() * p)?;
    Ok(d)
}

/// A TIFF movie's frames `start..stop` (0-based; default all) as a numpy
/// array (frames × rows × columns): uint16 for a uint16 movie, else
/// float32 (ADU).
#[pyfunction]
#[pyo3(signature = (path, start=0, stop=None))]
pub fn read_movie<'py>(
    py: Python<'py>,
    path: PathBuf,
    start: usize,
    stop: Option<usize>,
) -> PyResult<Bound<'py, PyAny>> {
    if !Path::new(&path).exists() {
        return Err(crate::errors::raise(
            crate::errors::Kind::NotFound,
            format!("no movie {}", path.display()),
        ));
    }
    let mut src = smlm_io::TiffSource::open(&path).map_err(from_err)?;
    let (w, h, len) = (src.width(), src.height(), src.len());
    let stop = stop.unwrap_or(len);
    if start > stop || stop > len {
        return Err(value(format!(
            "frames {start}..{stop} of {}: it has {len} frames",
            path.display()
        )));
    }
    let n = stop - start;
    let u16s = py.detach(|| -> Result<Option<Vec<u16>>, FrameError> {
        let mut v = vec![0u16; w * h * n];
        for i in 0..n {
            if !src.read_u16(start + i, &mut v[i * w * h..(i + 1) * w * h])? {
                return Ok(None);
            }
        }
        Ok(Some(v))
    });
    let shape = (n, h, w);
    let bad = |e: String| value(format!("{}: {e}", path.display()));
    if let Some(v) = u16s.map_err(|e| bad(e.to_string()))? {
        let a = numpy::ndarray::Array3::from_shape_vec(shape, v).map_err(|e| bad(e.to_string()))?;
        return Ok(a.into_pyarray(py).into_any());
    }
    let v = py.detach(|| -> Result<Vec<f32>, FrameError> {
        let mut v = vec![0f32; w * h * n];
        for i in 0..n {
            src.read(start + i, &mut v[i * w * h..(i + 1) * w * h])?;
        }
        Ok(v)
    });
    let a = numpy::ndarray::Array3::from_shape_vec(shape, v.map_err(|e| bad(e.to_string()))?)
        .map_err(|e| bad(e.to_string()))?;
    let a: Bound<'py, PyArray3<f32>> = a.into_pyarray(py);
    Ok(a.into_any())
}

/// A TIFF movie's frames, rows, columns and the numpy dtype `read_movie`
/// gives ("uint16" or "float32").
#[pyfunction]
pub fn _movie_info(path: PathBuf) -> PyResult<(usize, usize, usize, &'static str)> {
    let src = smlm_io::TiffSource::open(&path).map_err(from_err)?;
    let dtype = if src.sample_max_adu() == Some(u16::MAX as f32) && !src.is_float() {
        "uint16"
    } else {
        "float32"
    };
    Ok((src.len(), src.height(), src.width(), dtype))
}

/// Runs a localization again from its run record (the .yaml beside its
/// table), as `smlm rerun` does: the same table, written at `out` (None:
/// where the record says) with its record; returns it. Refused if the
/// movie, camera maps, PSF file or registration changed since.
#[pyfunction]
#[pyo3(signature = (record, out=None))]
pub fn rerun(py: Python<'_>, record: PathBuf, out: Option<PathBuf>) -> PyResult<Table> {
    let spec = smlm_run::rerun::spec_of(&record, out.as_deref()).map_err(from_anyhow)?;
    let table = spec.out.clone();
    let command = format!("smlm.rerun({:?}) (Python)", record.display().to_string());
    let mut ev = Progress::new(None);
    let r = py.detach(|| smlm_run::localize(&spec, &command, &mut ev));
    ev.tell(py)?;
    r.map_err(from_anyhow)?;
    crate::table::read_table(py, table)
}
