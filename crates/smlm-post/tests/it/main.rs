//! smlm-post's integration tests, one binary: each module was a
//! test file of its own (one link instead of one per file).

mod drift;
mod fiducial;
mod frc;
mod nanoruler;
mod render;
mod render_colour;
mod render_triangulation;
