//! smlm-cli's integration tests, one binary: each module was a
//! test file of its own (one link instead of one per file).

mod cli;
mod cli_beads;
mod cli_checks;
mod cli_faults;
mod cli_meta;
mod cli_render;
mod cli_rerun;
mod cli_resume;
mod cli_soak;
mod common;
