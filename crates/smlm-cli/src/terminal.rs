//! A run's messages on stderr and its progress as a bar (drawn only when
//! stderr is a terminal): the CLI's [`smlm_run::Events`].

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// Prints a run's messages and draws its progress.
#[derive(Default)]
pub struct Terminal {
    bar: Option<ProgressBar>,
    /// Frames already done when the run began (a resumed run's rate counts the rest).
    from: usize,
}

impl Terminal {
    fn print(&self, line: &str) {
        match &self.bar {
            Some(pb) => pb.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }
}

impl smlm_run::Events for Terminal {
    fn warning(&mut self, msg: &str) {
        self.print(&format!("warning: {msg}"));
    }
    fn note(&mut self, msg: &str) {
        self.print(&format!("note: {msg}"));
    }
    fn say(&mut self, line: &str) {
        self.print(line);
    }
    fn begin(&mut self, total: usize, from: usize) {
        self.bar = Some(bar(total, "frames"));
        self.from = from;
    }
    fn frames(&mut self, done: usize, total: usize, localizations: usize) {
        let Some(pb) = &self.bar else { return };
        pb.set_length(total as u64);
        pb.set_position(done as u64);
        if done.is_multiple_of(16) {
            let secs = pb.elapsed().as_secs_f64().max(1e-9);
            let rate = done.saturating_sub(self.from) as f64 / secs;
            // (A simulation's progress has no localizations to count.)
            pb.set_message(if localizations > 0 {
                format!("· {localizations} localizations · {rate:.0} frames/s")
            } else {
                format!("· {rate:.0} frames/s")
            });
        }
    }
    fn end(&mut self) {
        if let Some(pb) = self.bar.take() {
            pb.finish_and_clear();
        }
    }
}

/// A progress bar on stderr, drawn only when stderr is a terminal.
pub fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(
        Some(len as u64),
        if std::io::stderr().is_terminal() {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} {what} {{msg}} eta {{eta}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// `println!` that ends the program quietly when stdout is closed (e.g.
/// `smlm … | head`), instead of panicking on the broken pipe.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($t)*) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
        }
    }};
}
pub(crate) use outln;
