//! Rust errors as Python exceptions: the CLI's one-line message, raised as
//! `smlm.SmlmValueError` (a `ValueError`) or `smlm.SmlmFileNotFoundError`
//! (a `FileNotFoundError`), both subclasses of `smlm.SmlmError` (defined in
//! `smlm/_errors.py`).

use pyo3::exceptions::{PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;

/// Which Python exception an error becomes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Value,
    NotFound,
}

/// A Python exception of `kind` with message `msg` (one line).
pub fn raise(kind: Kind, msg: impl Into<String>) -> PyErr {
    let msg = smlm_run::events::one_line(&msg.into());
    let class = match kind {
        Kind::Value => "SmlmValueError",
        Kind::NotFound => "SmlmFileNotFoundError",
    };
    Python::attach(|py| {
        let made = py
            .import("smlm._errors")
            .and_then(|m| m.getattr(class))
            .and_then(|c| c.call1((msg.clone(),)));
        match made {
            Ok(e) => PyErr::from_value(e),
            Err(_) => match kind {
                Kind::Value => PyValueError::new_err(msg),
                Kind::NotFound => PyFileNotFoundError::new_err(msg),
            },
        }
    })
}

/// A `ValueError` with message `msg`.
pub fn value(msg: impl Into<String>) -> PyErr {
    raise(Kind::Value, msg)
}

/// An anyhow error chain (the CLI's functions) as one line; a missing
/// file anywhere in the chain makes it a `FileNotFoundError`.
pub fn from_anyhow(e: anyhow::Error) -> PyErr {
    let missing = e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::NotFound)
            || io_not_found(c)
    });
    let kind = if missing { Kind::NotFound } else { Kind::Value };
    raise(kind, format!("{e:#}"))
}

/// Any displayable error as a `ValueError` (or `FileNotFoundError`).
pub fn from_err<E: std::error::Error + Send + Sync + 'static>(e: E) -> PyErr {
    from_anyhow(anyhow::Error::new(e))
}

/// smlm-io's errors keep the io::Error as a field, not as a source.
fn io_not_found(e: &(dyn std::error::Error + 'static)) -> bool {
    match e.downcast_ref::<smlm_io::IoError>() {
        Some(smlm_io::IoError::Open { err, .. }) | Some(smlm_io::IoError::Read { err, .. }) => {
            err.kind() == std::io::ErrorKind::NotFound
        }
        _ => false,
    }
}
