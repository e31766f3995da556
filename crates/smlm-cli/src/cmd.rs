//! The subcommands dispatched: each one's module opens its inputs, calls
//! the library and writes its outputs; `localize` and `rerun` are the run
//! layer's ([`smlm_run`]).

use crate::args::*;
use crate::calibrate_cmd::{calibrate_dark, calibrate_flat, calibrate_psf};
use crate::crlb_cmd::crlb;
use crate::post_cmd::{drift, filter, frc, merge, render};
use crate::simulate_cmd::simulate;
use crate::terminal::Terminal;
use crate::tools_cmd::{advise, bench, demo, validate};
use anyhow::Result;

/// Runs one parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Command::Calibrate(Calibrate::Dark(a)) => calibrate_dark(a),
        Command::Calibrate(Calibrate::Flat(a)) => calibrate_flat(a),
        Command::Calibrate(Calibrate::Psf(a)) => calibrate_psf(a),
        Command::Calibrate(Calibrate::Split(a)) => crate::split_cmd::calibrate_split(a),
        Command::Localize(a) => smlm_run::localize(&a.spec(), &command_line(), &mut Terminal::default()),
        Command::Rerun(a) => smlm_run::rerun(&a.record, a.out.as_deref(), &command_line(), &mut Terminal::default()),
        Command::Simulate(a) => simulate(a),
        Command::Crlb(a) => crlb(a),
        Command::Render(a) => render(a),
        Command::Filter(a) => filter(a),
        Command::Drift(a) => drift(a),
        Command::Frc(a) => frc(a),
        Command::Merge(a) => merge(a),
        Command::Demo(a) => demo(a),
        Command::Validate(a) => validate(a),
        Command::Advise(a) => advise(a),
        Command::Bench(a) => bench(a),
    }
}
