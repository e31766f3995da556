//! A simulation study's results: its tables, plots and pass/fail checks
//! (what [`crate::figures`] and [`crate::density`] produce and
//! [`crate::report`] writes).

use smlm_plot::{Heatmap, LinePlot};

/// How much to simulate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// About a minute on 2 cores: fewer grid points and frames (CI).
    Quick,
    /// The paper's grids with enough frames for ~1 % standard errors.
    Full,
}

/// One pass/fail statement about a table. An informational check reports a
/// paper claim that this run does not assert (with the numbers), so a known
/// deviation is shown, not hidden, and does not fail the run.
#[derive(Debug, Clone)]
pub struct Check {
    pub name: String,
    pub passed: bool,
    pub detail: String,
    pub informational: bool,
}

impl Check {
    /// A failed assertion (informational checks never fail a run).
    pub fn failed(&self) -> bool {
        !self.passed && !self.informational
    }
}

/// A CSV table: column names with units, then rows of numbers.
#[derive(Debug, Clone, Default)]
pub struct Table {
    pub file: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

/// A plot to draw.
#[derive(Debug, Clone)]
pub enum Plot {
    Line(String, LinePlot),
    Heat(String, Heatmap),
}

/// One figure's results.
#[derive(Debug, Clone)]
pub struct Figure {
    pub id: &'static str,
    pub title: String,
    /// What the paper states, to set beside our numbers.
    pub paper: String,
    pub tables: Vec<Table>,
    pub plots: Vec<Plot>,
    pub checks: Vec<Check>,
    pub seconds: f64,
}

pub(crate) fn check(name: impl Into<String>, passed: bool, detail: impl Into<String>) -> Check {
    Check {
        name: name.into(),
        passed,
        detail: detail.into(),
        informational: false,
    }
}

pub(crate) fn info(name: impl Into<String>, passed: bool, detail: impl Into<String>) -> Check {
    Check {
        informational: true,
        ..check(name, passed, detail)
    }
}
