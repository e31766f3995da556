//! smlm-io's integration tests, one binary: each module was a
//! test file of its own (one link instead of one per file).

mod atomic;
mod camera_dir;
mod common;
mod fuzz_corpus;
mod growing_tiff;
mod ome;
mod perf;
mod table;
mod tiff_read;
mod tiff_write;
