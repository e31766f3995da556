//! Helpers shared by the tests that drive the real `smlm` binary.
#![allow(dead_code)] // each test file uses its own subset

use std::path::Path;
use std::process::{Command, Output};

/// Runs the binary as a user would (with RUST_BACKTRACE=1, as on the
/// development machine: error output must stay one line anyway).
pub fn smlm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smlm"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .expect("run smlm")
}

/// Runs smlm, asserts success, returns stdout followed by stderr.
pub fn ok(args: &[&str]) -> String {
    let o = smlm(args);
    assert!(
        o.status.success(),
        "smlm {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
}

/// Asserts a clean failure: non-zero exit, exactly one stderr line
/// `error: …` containing `expect` (case-insensitive), no panic or
/// backtrace; returns that line.
pub fn fails(args: &[&str], expect: &str) -> String {
    let o = smlm(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "smlm {args:?} should fail");
    assert_eq!(err.lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked") && !err.contains("backtrace"), "{err}");
    assert!(
        err.to_lowercase().contains(&expect.to_lowercase()),
        "expected '{expect}' in: {err}"
    );
    err
}

/// A path as a command-line argument.
pub fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `smlm simulate --out DIR [extra]`, asserting success.
pub fn simulate(dir: &Path, extra: &[&str]) {
    let mut args = vec!["simulate", "--out", p(dir)];
    args.extend_from_slice(extra);
    ok(&args);
}
