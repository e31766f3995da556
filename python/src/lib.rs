//! `smlm._smlm`, the Rust half of the `smlm` Python package: a thin layer
//! over the smlm crates (the `smlm` package in `python/smlm` re-exports it
//! and adds Dask). Movies are read in place from numpy, the GIL is
//! released while Rust works, and errors are Python exceptions with the
//! CLI's one-line messages.

mod camera;
mod errors;
mod movie;
mod run;
mod source;
mod table;

use pyo3::prelude::*;

#[pymodule]
fn _smlm(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<camera::Camera>()?;
    m.add_class::<table::Table>()?;
    m.add_function(wrap_pyfunction!(run::localize, m)?)?;
    m.add_function(wrap_pyfunction!(run::rerun, m)?)?;
    m.add_function(wrap_pyfunction!(run::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(run::crlb, m)?)?;
    m.add_function(wrap_pyfunction!(run::read_movie, m)?)?;
    m.add_function(wrap_pyfunction!(run::_psf_width, m)?)?;
    m.add_function(wrap_pyfunction!(run::_edge_sigma_frames, m)?)?;
    m.add_function(wrap_pyfunction!(run::_movie_info, m)?)?;
    m.add_function(wrap_pyfunction!(table::read_table, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
