//! The `smlm` command as a library: its arguments ([`args`]) and one
//! function per subcommand ([`cmd`]). The binary (`main.rs`) parses and
//! runs them; the Python package (`python/`, crate `smlm-py`) builds the
//! same argument structs from keyword arguments, so both take the same
//! options, with the same checks and messages.

// `!(a > b)` comparisons deliberately reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod args;
pub mod cmd;

/// Joins a multi-line message into one line.
pub fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}
