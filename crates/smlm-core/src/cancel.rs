//! Cooperative cancellation: a signal handler (in the binary) sets a flag,
//! long loops poll it and return an error, so outputs are cleaned up by the
//! normal error path (temporary files are removed, nothing half-written).

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks every long-running loop to stop (async-signal-safe: one atomic store).
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// True once a stop was requested.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// Clears a stop request, for a library caller (the Python package) that
/// stopped one run on Ctrl-C and goes on with the next.
pub fn reset() {
    REQUESTED.store(false, Ordering::SeqCst);
}
