//! The plots of a PSF calibration (`smlm calibrate psf`), written beside
//! its file so the user can judge it by eye.

use std::path::{Path, PathBuf};

use smlm_pipeline::psf_calibrate::{BeadCalibration, WidthPoint};
use smlm_plot::{Heatmap, LinePlot, PlotError, Series, Style};

/// PNGs beside a PSF file: the beads' widths and the fitted curves, and the
/// spline's x-z, y-z and x-y (z = 0) slices through its centre.
pub fn write(out: &Path, cal: &BeadCalibration, pixel_nm: f64) -> Result<Vec<PathBuf>, PlotError> {
    let stem = out.with_extension("");
    let path = |s: &str| PathBuf::from(format!("{}.{s}.png", stem.display()));
    let (z0, z1) = cal.astig.z_range_nm;
    let zs: Vec<f64> = (0..=200).map(|k| z0 + (z1 - z0) * k as f64 / 200.0).collect();
    let pts = |f: &dyn Fn(&WidthPoint) -> f64| -> Vec<(f64, f64)> {
        cal.widths
            .iter()
            .filter(|p| p.z_nm >= z0 && p.z_nm <= z1)
            .map(|p| (p.z_nm, f(p) * pixel_nm))
            .collect()
    };
    let curves = LinePlot {
        title: format!("Bead widths and defocus curves ({} beads)", cal.used()),
        x_label: "z (nm)".into(),
        y_label: "σ (nm)".into(),
        series: vec![
            Series::new("σx, beads", pts(&|p| p.sigma_x_px), Style::Points).with_color(0),
            Series::new("σy, beads", pts(&|p| p.sigma_y_px), Style::Points).with_color(1),
            Series::new(
                "σx(z) fitted",
                zs.iter().map(|&z| (z, cal.astig.x.sigma(z).0 * pixel_nm)).collect(),
                Style::Line,
            )
            .with_color(0),
            Series::new(
                "σy(z) fitted",
                zs.iter().map(|&z| (z, cal.astig.y.sigma(z).0 * pixel_nm)).collect(),
                Style::Line,
            )
            .with_color(1),
        ],
        ..LinePlot::default()
    };
    let mut written = vec![path("curves")];
    curves.render_png(&written[0], 900, 600)?;
    let e = &cal.z_errors;
    let zerr = LinePlot {
        title: "Each model refitted to the beads' planes (MLE): mean z error".into(),
        x_label: "z (nm)".into(),
        y_label: "z error (nm)".into(),
        series: vec![
            Series::new(
                format!("astigmatic Gaussian ({:.1} nm rms)", e.astig_rms_nm),
                e.z_nm.iter().copied().zip(e.astig_bias_nm.iter().copied()).collect(),
                Style::LinePoints,
            )
            .with_color(0),
            Series::new(
                format!("cubic spline ({:.1} nm rms)", e.spline_rms_nm),
                e.z_nm.iter().copied().zip(e.spline_bias_nm.iter().copied()).collect(),
                Style::LinePoints,
            )
            .with_color(1),
        ],
        ..LinePlot::default()
    };
    written.push(path("zerror"));
    zerr.render_png(&written[1], 900, 600)?;
    let sp = &cal.spline;
    let (nx, ny, nz) = (sp.nx, sp.ny, sp.nz);
    let at = |i: usize, j: usize, k: usize| sp.data[(k * ny + j) * nx + i] as f64;
    let offs = |n: usize| -> Vec<f64> { (0..n).map(|i| i as f64 - ((n - 1) / 2) as f64).collect() };
    let planes: Vec<f64> = (0..nz).map(|k| sp.z0_nm + k as f64 * sp.z_step_nm).collect();
    let (ci, cj) = ((nx - 1) / 2, (ny - 1) / 2);
    let k0 = (0..nz)
        .min_by(|&a, &b| planes[a].abs().total_cmp(&planes[b].abs()))
        .unwrap_or(0);
    let slices = [
        (
            "xz",
            "x-z slice through the spline PSF",
            "x offset (px)",
            "z (nm)",
            offs(nx),
            planes.clone(),
            (0..nz)
                .flat_map(|k| (0..nx).map(move |i| (i, cj, k)))
                .collect::<Vec<_>>(),
        ),
        (
            "yz",
            "y-z slice through the spline PSF",
            "y offset (px)",
            "z (nm)",
            offs(ny),
            planes.clone(),
            (0..nz).flat_map(|k| (0..ny).map(move |j| (ci, j, k))).collect(),
        ),
        (
            "xy",
            "x-y slice at z = 0",
            "x offset (px)",
            "y offset (px)",
            offs(nx),
            offs(ny),
            (0..ny).flat_map(|j| (0..nx).map(move |i| (i, j, k0))).collect(),
        ),
    ];
    for (name, title, xl, yl, xv, yv, cells) in slices {
        let hm = Heatmap {
            title: title.into(),
            x_label: xl.into(),
            y_label: yl.into(),
            x_values: xv,
            y_values: yv,
            // Noise leaves a few samples of the tails just below 0: shown as 0.
            z: cells.iter().map(|&(i, j, k)| at(i, j, k).max(0.0)).collect(),
            z_label: "fraction of the photons".into(),
            annotate: false,
        };
        let p = path(name);
        hm.render_png(&p, 700, 700)?;
        written.push(p);
    }
    Ok(written)
}
