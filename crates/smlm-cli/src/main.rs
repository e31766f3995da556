//! `smlm`: a thin binary. It parses arguments, wires library stages
//! together, shows progress and turns every error into one line.

// `!(a > b)` comparisons deliberately reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use smlm_cli::{args, cmd, one_line};

use std::io::Write;
use std::process::ExitCode;

/// Large buffers (frames, camera maps, rings of rows) start on 64-byte
/// boundaries: an AVX-512 load or store that straddles two cache lines costs
/// two, and the system allocator returns large blocks 16 bytes past a page.
struct LineAligned;

// SAFETY: forwards to the system allocator with an alignment at least the
// requested one; dealloc/realloc see the same layout rule.
unsafe impl std::alloc::GlobalAlloc for LineAligned {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        unsafe { std::alloc::System.alloc(line(l)) }
    }
    unsafe fn alloc_zeroed(&self, l: std::alloc::Layout) -> *mut u8 {
        unsafe { std::alloc::System.alloc_zeroed(line(l)) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(p, line(l)) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, n: usize) -> *mut u8 {
        let old = line(l);
        let new = line(unsafe { std::alloc::Layout::from_size_align_unchecked(n, l.align()) });
        if old.align() == new.align() {
            unsafe { std::alloc::System.realloc(p, old, n) }
        } else {
            // The block crosses the size rule: move it by hand.
            let q = unsafe { std::alloc::System.alloc(new) };
            if !q.is_null() {
                unsafe {
                    std::ptr::copy_nonoverlapping(p, q, l.size().min(n));
                    std::alloc::System.dealloc(p, old);
                }
            }
            q
        }
    }
}

/// Blocks of 4 KiB and more are aligned to 64 bytes.
fn line(l: std::alloc::Layout) -> std::alloc::Layout {
    if l.size() >= 4096 && l.align() < 64 {
        // SAFETY: 64 is a power of two and the size is unchanged.
        unsafe { std::alloc::Layout::from_size_align_unchecked(l.size(), 64) }
    } else {
        l
    }
}

#[global_allocator]
static ALLOC: LineAligned = LineAligned;

fn main() -> ExitCode {
    // A bug must still end in one clean line, even with RUST_BACKTRACE=1.
    std::panic::set_hook(Box::new(|info| {
        let msg = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let _ = writeln!(
            std::io::stderr(),
            "error: internal error: {}{at} (please report this)",
            one_line(&msg)
        );
    }));
    install_fault_handlers();
    let cli = match args::parse() {
        Ok(c) => c,
        Err(code) => return code,
    };
    // Commands that stream frames stop cleanly on Ctrl-C / SIGTERM: the loops
    // poll the flag and the error path removes temporary output files.
    if matches!(
        cli.cmd,
        args::Command::Localize(_)
            | args::Command::Rerun(_)
            | args::Command::Calibrate(_)
            | args::Command::Simulate(_)
            | args::Command::Bench(_)
    ) {
        install_stop_handler();
    }
    match cmd::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {}", one_line(&format!("{e:#}")));
            if smlm_core::cancel::requested() {
                ExitCode::from(130)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// First SIGINT/SIGTERM: ask the loops to stop. Second: leave at once.
#[cfg(unix)]
fn install_stop_handler() {
    extern "C" fn on_signal(_: libc::c_int) {
        if smlm_core::cancel::requested() {
            // SAFETY: _exit is async-signal-safe.
            unsafe { libc::_exit(130) };
        }
        smlm_core::cancel::request();
    }
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only does an atomic load/store and _exit.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

#[cfg(not(unix))]
fn install_stop_handler() {}

/// A file-size limit (`ulimit -f`, RLIMIT_FSIZE) makes a write fail with
/// EFBIG instead of killing the process with SIGXFSZ, so that the output
/// error is one line and the temporary file is removed. A movie truncated
/// under its memory map while a frame is being read (the race that the
/// reader's per-frame length check leaves, see smlm-io `check_covered`)
/// raises SIGBUS: one `error:` line instead of a crash.
#[cfg(unix)]
fn install_fault_handlers() {
    extern "C" fn on_sigbus(_: libc::c_int) {
        const MSG: &[u8] = b"error: an input file was truncated while it was being read (SIGBUS on its memory map): the run stopped; no final output was written (a temporary .NAME.tmp-* file may remain beside it; localize keeps its partial table for --resume)\n";
        // SAFETY: write and _exit are async-signal-safe.
        unsafe {
            libc::write(2, MSG.as_ptr().cast(), MSG.len());
            libc::_exit(1);
        }
    }
    let handler = on_sigbus as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: ignoring a signal, and a handler that only writes and exits.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
        libc::signal(libc::SIGBUS, handler);
    }
}

#[cfg(not(unix))]
fn install_fault_handlers() {}
