//! What a run tells its caller while it works: warnings, notes, lines to
//! show (the PSF width used, the summary), and progress over frames. The
//! CLI prints them to stderr and draws a bar; the Python package turns
//! warnings into Python warnings and calls its progress callback.

/// The receiver of a run's messages and progress.
pub trait Events {
    /// A problem the run works around (printed `warning: …`).
    fn warning(&mut self, msg: &str);
    /// Something the user may want to know (printed `note: …`).
    fn note(&mut self, msg: &str);
    /// A line to show as it is (the PSF width used, the summary).
    fn say(&mut self, line: &str);
    /// Localization starts: `total` frames, `from` of them already done (a
    /// resumed run).
    fn begin(&mut self, _total: usize, _from: usize) {}
    /// `done` of `total` frames localized, `localizations` so far (the
    /// total may grow: a movie still being written).
    fn frames(&mut self, _done: usize, _total: usize, _localizations: usize) {}
    /// Localization ended (a progress bar is cleared before the summary).
    fn end(&mut self) {}
}

/// Messages to stderr (`warning: `, `note: ` and plain lines), no progress.
#[derive(Debug, Default, Clone, Copy)]
pub struct Stderr;

impl Events for Stderr {
    fn warning(&mut self, msg: &str) {
        eprintln!("warning: {msg}");
    }
    fn note(&mut self, msg: &str) {
        eprintln!("note: {msg}");
    }
    fn say(&mut self, line: &str) {
        eprintln!("{line}");
    }
}

/// Joins a multi-line message into one line (an `error: …` line, a
/// Python exception's text).
pub fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}
