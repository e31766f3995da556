//! smlm-pipeline's integration tests, one binary: each module was a
//! test file of its own (one link instead of one per file).

mod astig;
mod background;
mod dead_pixels;
mod limits;
mod multi_emitter;
mod paper_cases;
mod psf_calibrate;
mod split;
