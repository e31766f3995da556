//! A movie given from Python, opened once and run with the GIL released.

use std::path::PathBuf;

use numpy::{PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use smlm_core::{FrameSource, MemorySource};
use smlm_run::RunSpec;

use crate::errors::{from_anyhow, value};
use crate::source::{gather_frames, type_name, with_array};

/// A run over a movie's frames: `f(source, saturation level its samples
/// imply (ADU), whether they are floats)`.
pub type RunFn<'a, R> = dyn FnMut(&mut dyn FrameSource, Option<f32>, bool) -> Result<R, String> + Send + 'a;

/// What a movie argument was.
pub enum Movie {
    /// A numpy array, read in place while the run holds it.
    Array(Py<PyAny>),
    /// An iterable of frames, gathered.
    Memory(MemorySource),
    /// A TIFF file (one channel / slice of a hyperstack), its sample type's
    /// maximum (ADU) and whether it holds floats.
    Tiff(Box<dyn FrameSource>, Option<f32>, bool),
}

impl Movie {
    /// A numpy array (2-D: one frame; 3-D: frames × rows × columns), a
    /// TIFF path (str or os.PathLike), or an iterable of 2-D frames.
    /// `args` choose a hyperstack's channel and slice.
    pub fn from_py(obj: &Bound<'_, PyAny>, args: Option<&RunSpec>) -> PyResult<Movie> {
        let py = obj.py();
        if let Ok(a) = obj.cast::<PyUntypedArray>() {
            let (nd, dt) = (a.ndim(), a.dtype().str().map(|s| s.to_string()).unwrap_or_default());
            let ok = with_array(obj, &mut |_, _, _| Ok(()))?.is_some();
            if !ok {
                return Err(value(format!(
                    "a movie array must be 2-D (one frame) or 3-D (frames × rows × columns) of a native-byte-order integer or float dtype, got a {nd}-D array of dtype {dt}"
                )));
            }
            return Ok(Movie::Array(obj.clone().unbind()));
        }
        let fspath = py.import("os")?.getattr("fspath")?;
        if obj.is_instance_of::<pyo3::types::PyString>() || obj.hasattr("__fspath__")? {
            let p: PathBuf = fspath.call1((obj,))?.extract()?;
            let tiff = smlm_io::TiffSource::open(&p).map_err(crate::errors::from_err)?;
            if tiff.is_empty() {
                return Err(value(format!("{} has no frames", p.display())));
            }
            let (sat, float) = (tiff.sample_max_adu(), tiff.is_float());
            // (`args.movie` is this path: localize passes it as the movie.)
            let src: Box<dyn FrameSource> = match args {
                Some(a) => smlm_run::movie::select_pages(tiff, a).map_err(from_anyhow)?,
                None => Box::new(tiff),
            };
            return Ok(Movie::Tiff(src, sat, float));
        }
        if obj.is_instance_of::<pyo3::types::PyBytes>() {
            return Err(value(format!(
                "a movie must be a numpy array, an iterable of 2-D frames or a TIFF path, got {}",
                type_name(obj)
            )));
        }
        Ok(Movie::Memory(gather_frames(obj)?))
    }

    /// Runs `f` on the movie's frames with the GIL released: `f(source,
    /// saturation level its samples imply (ADU), whether they are floats)`.
    pub fn run<R: Send>(self, py: Python<'_>, f: &mut RunFn<'_, R>) -> PyResult<R> {
        match self {
            Movie::Array(obj) => {
                let obj = obj.bind(py);
                let r = with_array(obj, &mut |src, sat, float| {
                    // (The array stays borrowed until with_array returns.)
                    Ok(py.detach(|| f(src, sat, float)))
                })?;
                match r {
                    Some(r) => r.map_err(value),
                    None => Err(value("the movie array changed its type")),
                }
            }
            Movie::Memory(mut m) => py.detach(|| f(&mut m, None, true)).map_err(value),
            Movie::Tiff(mut src, sat, float) => py.detach(|| f(&mut *src, sat, float)).map_err(value),
        }
    }
}
