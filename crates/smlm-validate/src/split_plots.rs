//! The ratio histogram of a ratiometric run (`smlm localize --split`),
//! written beside its table so the user can see how well the dyes separate.

use std::path::{Path, PathBuf};

use smlm_core::SplitLoc;
use smlm_plot::{LinePlot, PlotError, Series, Style};

/// Bins of the ratio N₂/(N₁ + N₂) over [0, 1].
const BINS: usize = 100;

/// Counts of `rows` per ratio bin, for the rows `keep` selects.
fn histogram(rows: &[SplitLoc], keep: impl Fn(&SplitLoc) -> bool) -> Vec<(f64, f64)> {
    let mut n = [0usize; BINS];
    for r in rows.iter().filter(|r| keep(r) && r.ratio.is_finite()) {
        let b = (r.ratio.clamp(0.0, 1.0) * BINS as f64) as usize;
        n[b.min(BINS - 1)] += 1;
    }
    n.iter()
        .enumerate()
        .map(|(i, &c)| ((i as f64 + 0.5) / BINS as f64, c as f64))
        .collect()
}

/// `<table stem>.ratio.png`: the ratio histogram per assigned dye and of
/// the unassigned rows; returns its path.
pub fn write(table: &Path, rows: &[SplitLoc], dyes: &[f64]) -> Result<PathBuf, PlotError> {
    let path = PathBuf::from(format!("{}.ratio.png", table.with_extension("").display()));
    let mut series: Vec<Series> = dyes
        .iter()
        .enumerate()
        .map(|(k, r)| {
            Series::new(
                format!("dye {} ({r})", k + 1),
                histogram(rows, |s| s.dye == k + 1),
                Style::Line,
            )
            .with_color(k)
        })
        .collect();
    series.push(Series::new(
        if dyes.is_empty() { "all" } else { "unassigned" },
        histogram(rows, |s| s.dye == 0),
        Style::Dashed,
    ));
    LinePlot {
        title: format!("Split ratio N₂/(N₁+N₂), {} localizations", rows.len()),
        x_label: "ratio".into(),
        y_label: "localizations per 0.01".into(),
        series,
        x_range: Some((0.0, 1.0)),
        ..Default::default()
    }
    .render_png(&path, 900, 600)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_land_in_their_bins() {
        let row = |ratio, dye| SplitLoc {
            ratio,
            dye,
            ..Default::default()
        };
        let rows = [row(0.305, 1), row(0.301, 1), row(0.7, 2), row(0.5, 0), row(f64::NAN, 0)];
        let h = histogram(&rows, |s| s.dye == 1);
        assert_eq!(h.len(), BINS);
        assert_eq!(h[30].1, 2.0);
        assert_eq!(h.iter().map(|p| p.1).sum::<f64>(), 2.0);
        assert_eq!(histogram(&rows, |s| s.dye == 0).iter().map(|p| p.1).sum::<f64>(), 1.0);
        let dir = std::env::temp_dir().join(format!("smlm-ratio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = write(&dir.join("locs.csv"), &rows, &[0.3, 0.7]).unwrap();
        assert!(p.ends_with("locs.ratio.png") && std::fs::metadata(&p).unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
