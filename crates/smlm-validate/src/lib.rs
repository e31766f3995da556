//! The paper's simulation studies, reproducible in one command.
//!
//! Each study fits single emitters in small simulated ROIs, exactly where
//! the emitter is (as PYME's test jig does), so that the estimator — not the
//! detector — is what is measured. [`experiment`] is the engine; [`figures`]
//! defines the paper's Figs 2–6 on it; [`report`] writes CSV tables, PNG
//! plots and an index page; [`advise`] runs the same engine on a user's maps.

// `!(a > b)` comparisons deliberately reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod advise;
pub mod bench;
pub mod density;
pub mod experiment;
pub mod figure;
pub mod figures;
pub mod psf_plots;
pub mod report;
pub mod split_plots;
pub mod width_movies;

pub use experiment::{run_condition, Condition, Correction, Outcome, TruePsf};
pub use figure::{Check, Figure, Scale};
pub use figures::run_all;
