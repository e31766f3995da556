//! `smlm.Table`: a localization table, its columns named as in the CSV
//! table (`"x [nm]"`, …) and handed to Python as numpy arrays.

use std::path::PathBuf;

use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use smlm_core::Localization;
use smlm_io::columns::{columns, Get, Row};
use smlm_io::{PicassoMeta, TableColumns, TableWriter};

use crate::errors::from_err;

/// A localization table.
#[pyclass(module = "smlm._smlm", name = "Table", frozen)]
pub struct Table {
    pub locs: Vec<Localization>,
    pub cols: TableColumns,
    /// Movie size and pixel size (nm), when known (HDF5 tables need them).
    pub meta: Option<PicassoMeta>,
    /// The run's summary (frames, fits by status, seconds), for a table
    /// that `localize` made.
    pub summary: Option<Vec<(String, f64)>>,
}

impl Table {
    fn column<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
        let Some((_, _, get)) = columns(self.cols).into_iter().find(|c| c.0 == name) else {
            return Ok(None);
        };
        fn row(i: usize, l: &Localization) -> Row<'_> {
            Row {
                loc: l,
                id: i as u64 + 1,
                detections: 1,
                last_frame: l.frame,
            }
        }
        let it = self.locs.iter().enumerate();
        Ok(Some(match get {
            Get::F(f) => it
                .map(|(i, l)| f(&row(i, l)))
                .collect::<Vec<f64>>()
                .into_pyarray(py)
                .into_any(),
            Get::I(f) => it
                .map(|(i, l)| f(&row(i, l)))
                .collect::<Vec<i64>>()
                .into_pyarray(py)
                .into_any(),
            Get::U(f) => it
                .map(|(i, l)| f(&row(i, l)))
                .collect::<Vec<u32>>()
                .into_pyarray(py)
                .into_any(),
        }))
    }

    fn names(&self) -> Vec<&'static str> {
        columns(self.cols).into_iter().map(|c| c.0).collect()
    }
}

#[pymethods]
impl Table {
    fn __len__(&self) -> usize {
        self.locs.len()
    }

    /// The column names, as in the CSV header (units in brackets).
    fn keys(&self) -> Vec<&'static str> {
        self.names()
    }

    /// The column names (as `keys()`).
    #[getter]
    fn columns(&self) -> Vec<&'static str> {
        self.names()
    }

    /// Column `name` as a numpy array (float64; `id`, `frame`, `dof`
    /// int64, frames 1-based as in the CSV; `iterations`, `status`,
    /// `saturated_px`, `group_size` uint32). Also a column name without
    /// its unit (`table["x"]` is `table["x [nm]"]`).
    fn __getitem__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        if let Some(c) = self.column(py, name)? {
            return Ok(c);
        }
        let full = self.names().into_iter().find(|n| n.split(" [").next() == Some(name));
        if let Some(full) = full {
            if let Some(c) = self.column(py, full)? {
                return Ok(c);
            }
        }
        Err(pyo3::exceptions::PyKeyError::new_err(format!(
            "no column {name:?}; the columns are {}",
            self.names().join(", ")
        )))
    }

    fn __contains__(&self, name: &str) -> bool {
        self.names()
            .iter()
            .any(|n| *n == name || n.split(" [").next() == Some(name))
    }

    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        PyList::new(py, self.names())?.try_iter().map(|i| i.into_any())
    }

    /// Every column, name → numpy array.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for n in self.names() {
            d.set_item(n, self.column(py, n)?)?;
        }
        Ok(d)
    }

    /// The table as a pandas DataFrame (the same column names).
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pd = py.import("pandas")?;
        pd.call_method1("DataFrame", (self.to_dict(py)?,))
    }

    /// Writes the table; the extension chooses the format: .csv
    /// (ThunderSTORM columns), .hdf5/.h5 (Picasso, with its .yaml; needs
    /// the pixel size, known for tables from `localize`) or .parquet.
    /// Written atomically.
    fn write(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let (locs, cols, meta) = (&self.locs, self.cols, self.meta);
        py.detach(|| -> Result<(), smlm_io::IoError> {
            let mut w = TableWriter::create(&path, cols, meta)?;
            for l in locs {
                smlm_core::LocSink::push(&mut w, l)?;
            }
            smlm_core::LocSink::finish(&mut w)
        })
        .map_err(from_err)
    }

    /// The run's figures (frames, localizations, fits by status, seconds,
    /// loc/s) for a table `localize` made, else None.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(s) = &self.summary else { return Ok(None) };
        let d = PyDict::new(py);
        for (k, v) in s {
            d.set_item(k, v)?;
        }
        Ok(Some(d))
    }

    /// Pixel size (nm) of the movie the table came from, when known.
    #[getter]
    fn pixel_size(&self) -> Option<f64> {
        self.meta.map(|m| m.pixel_size_nm)
    }

    fn __repr__(&self) -> String {
        format!(
            "Table({} localizations, {} columns{})",
            self.locs.len(),
            self.names().len(),
            if self.cols.three_d { ", 3-D" } else { "" }
        )
    }
}

/// Reads a table (.csv as smlm or ThunderSTORM write it, Picasso
/// .hdf5/.h5, .parquet).
#[pyfunction]
pub fn read_table(py: Python<'_>, path: PathBuf) -> PyResult<Table> {
    if !path.exists() {
        return Err(crate::errors::raise(
            crate::errors::Kind::NotFound,
            format!("no table {}", path.display()),
        ));
    }
    let (locs, meta) = py.detach(|| smlm_io::read_table_meta(&path)).map_err(from_err)?;
    let three_d = locs.iter().any(|l| l.z_nm.is_finite());
    let group_size = locs.iter().any(|l| l.group_size > 1);
    Ok(Table {
        locs,
        cols: TableColumns {
            three_d,
            group_size,
            merged: false,
        },
        meta,
        summary: None,
    })
}
