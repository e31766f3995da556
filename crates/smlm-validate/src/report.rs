//! Writing a validation run: CSV tables, PNG plots and an index page.

use crate::figure::{Figure, Plot, Table};
use smlm_io::AtomicFile;
use std::io::Write;
use std::path::Path;

/// Errors while writing the report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Io(#[from] smlm_io::IoError),
    #[error(transparent)]
    Plot(#[from] smlm_plot::PlotError),
    #[error("cannot write {path}: {err}")]
    Write { path: String, err: std::io::Error },
    #[error("cannot create {path}: {err}")]
    Dir { path: String, err: std::io::Error },
}

fn write_table(dir: &Path, t: &Table) -> Result<(), ReportError> {
    let path = dir.join(&t.file);
    let mut f = AtomicFile::create(&path)?;
    let werr = |err| ReportError::Write {
        path: path.display().to_string(),
        err,
    };
    let header: Vec<String> = t.columns.iter().map(|c| format!("\"{c}\"")).collect();
    writeln!(f.writer(), "{}", header.join(",")).map_err(werr)?;
    for r in &t.rows {
        let cells: Vec<String> = r
            .iter()
            .map(|v| if v.is_finite() { format!("{v:.4}") } else { "NaN".into() })
            .collect();
        writeln!(f.writer(), "{}", cells.join(",")).map_err(werr)?;
    }
    f.commit()?;
    Ok(())
}

/// Writes every figure's tables and plots into `dir`, and `index.md`.
pub fn write(dir: &Path, figures: &[Figure], header: &str) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|err| ReportError::Dir {
        path: dir.display().to_string(),
        err,
    })?;
    let mut md = String::new();
    md.push_str("# smlm validation: the simulations of Lin et al. 2017 (Opt. Express 25:11701)\n\n");
    md.push_str(header);
    md.push_str("\n\n");
    let total: usize = figures.iter().map(|f| f.checks.len()).sum();
    let failed: usize = figures
        .iter()
        .map(|f| f.checks.iter().filter(|c| c.failed()).count())
        .sum();
    let infos: usize = figures
        .iter()
        .map(|f| f.checks.iter().filter(|c| c.informational).count())
        .sum();
    md.push_str(&format!(
        "**{} of {} asserted checks passed**; {infos} informational rows report paper claims this run does not assert (marked *info*).\n\n",
        total - infos - failed,
        total - infos
    ));
    for fig in figures {
        for t in &fig.tables {
            write_table(dir, t)?;
        }
        md.push_str(&format!("## {}\n\n*Paper:* {}\n\n", fig.title, fig.paper));
        for p in &fig.plots {
            let name = match p {
                Plot::Line(name, lp) => {
                    lp.render_png(&dir.join(name), 900, 600)?;
                    name
                }
                Plot::Heat(name, hm) => {
                    hm.render_png(&dir.join(name), 900, 600)?;
                    name
                }
            };
            md.push_str(&format!("![{name}]({name})\n\n"));
        }
        md.push_str("| check | result | numbers |\n|---|---|---|\n");
        for c in &fig.checks {
            let r = match (c.informational, c.passed) {
                (false, true) => "pass",
                (false, false) => "**FAIL**",
                (true, true) => "*info*: holds",
                (true, false) => "*info*: not reproduced",
            };
            md.push_str(&format!("| {} | {r} | {} |\n", c.name, c.detail));
        }
        let tables: Vec<String> = fig.tables.iter().map(|t| format!("[{0}]({0})", t.file)).collect();
        md.push_str(&format!("\nTables: {} ({:.1} s)\n\n", tables.join(", "), fig.seconds));
    }
    let path = dir.join("index.md");
    let mut f = AtomicFile::create(&path)?;
    f.writer().write_all(md.as_bytes()).map_err(|err| ReportError::Write {
        path: path.display().to_string(),
        err,
    })?;
    f.commit()?;
    Ok(())
}
