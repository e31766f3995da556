//! `smlm calibrate split`: the split view's channel registration from a
//! bead movie (ratiometric multi-colour).

use crate::args::*;
use crate::terminal::outln;
use anyhow::{bail, Result};
use smlm_core::FrameSource;
use smlm_fit::{EstimatorKind, LmConfig};
use smlm_io::SplitFile;
use smlm_pipeline::split::SplitConfig;
use smlm_pipeline::LocalizeConfig;
use smlm_run::movie::{movie_pixel_size, open_movie};
use smlm_run::outputs::{check_output, create_parent};
use smlm_run::split::{split_camera, split_width};
use smlm_run::Stderr;

pub(super) fn calibrate_split(a: SplitCalArgs) -> Result<()> {
    let pixel_size = movie_pixel_size(a.pixel_size, &a.beads, "bead movie", &mut Stderr)?.0;
    if !(pixel_size.is_finite() && pixel_size > 0.0) {
        bail!("--pixel-size must be a positive number of nm, got {pixel_size}");
    }
    if a.out.extension().is_none_or(|e| e != "toml") {
        bail!(
            "--out {} must name a .toml file (the smlm-split format)",
            a.out.display()
        );
    }
    check_output(&a.out, &a.beads, &a.camera)?;
    let mut src = open_movie(&a.beads)?;
    let layout = a.split.layout();
    let (sc, mode) = split_camera(&a.camera, &src, a.roi_origin, false, layout, &mut Stderr)?;
    // (The width is told once the registration stands.)
    let (sigma_nm, width) = split_width(&mut src, &sc, pixel_size, a.psf_fwhm, None, a.threshold)?;
    let cfg = SplitConfig {
        pixel_size_nm: pixel_size,
        psf_sigma_nm: sigma_nm,
        roi_half_size: LocalizeConfig::auto_roi_half_size(sigma_nm / pixel_size),
        threshold_snr: a.threshold,
        min_distance_px: 3,
        estimator: EstimatorKind::Wls,
        lm: LmConfig::default(),
        dyes: Vec::new(),
        keep_failed: false,
        threads: 1,
    };
    create_parent(&a.out)?;
    let reg = smlm_pipeline::split::register(&mut src, &sc, &cfg)?;
    smlm_run::checks::report_width(&width, &mut Stderr);
    let file = SplitFile {
        layout,
        frame_px: (src.width(), src.height()),
        pixel_size_nm: pixel_size,
        to_ch1: reg.to_ch1,
        residual_rms_nm: reg.residual_rms_nm,
        pairs: reg.pairs,
        rejected: reg.rejected,
    };
    smlm_io::write_split(&a.out, &file)?;
    let m = &reg.to_ch1;
    let scale = m.det().abs().sqrt();
    let angle = (m.a[1][0] - m.a[0][1]).atan2(m.a[0][0] + m.a[1][1]).to_degrees();
    outln!(
        "registered channel 2 → 1 ({}, {mode}) on {} bead pairs of {}/{} beads ({} rejected): residual {:.2} nm RMS; shift ({:.3}, {:.3}) px, rotation {:.3}°, scale {:.5}; wrote {}",
        layout.name(),
        reg.pairs,
        reg.beads[0],
        reg.beads[1],
        reg.rejected,
        reg.residual_rms_nm,
        m.t[0],
        m.t[1],
        angle,
        scale,
        a.out.display()
    );
    outln!("  x1 = {:.6}·x2 + {:.6}·y2 + {:.4}", m.a[0][0], m.a[0][1], m.t[0]);
    outln!("  y1 = {:.6}·x2 + {:.6}·y2 + {:.4}", m.a[1][0], m.a[1][1], m.t[1]);
    Ok(())
}
