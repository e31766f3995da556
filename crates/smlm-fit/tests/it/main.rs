//! smlm-fit's integration tests, one binary: each module was a
//! test file of its own (one link instead of one per file).

mod astig;
mod batch;
mod common;
mod fit_stats;
mod multi;
mod plane;
mod pull;
mod spline;
mod two_color;
