//! smlm-sim's integration tests, one binary: each module was a
//! test file of its own (one link instead of one per file).

mod beads;
mod pupil;
