//! The `smlm` command as a library: its arguments ([`args`]) and one
//! function per subcommand ([`cmd`]); `localize` is a [`smlm_run::RunSpec`]
//! built from its arguments and run by the run layer, its messages and
//! progress on the terminal ([`terminal`]). The binary (`main.rs`) parses
//! and runs them; the Python package (`python/`, crate `smlm-py`) parses
//! keyword arguments with the same structs, so both take the same options,
//! with the same checks and messages.

// `!(a > b)` comparisons deliberately reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod args;
mod calibrate_cmd;
pub mod cmd;
mod crlb_cmd;
mod post_cmd;
mod simulate_cmd;
mod soak_cmd;
mod split_cmd;
pub mod terminal;
mod tools_cmd;

pub use smlm_run::events::one_line;
