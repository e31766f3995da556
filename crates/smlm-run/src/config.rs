//! The pipeline's settings of a run, and the 3-D PSF model of a PSF file.

use crate::{Model3d, RunSpec};
use anyhow::{bail, Result};
use smlm_fit::LmConfig;
use smlm_pipeline::LocalizeConfig;
use std::path::Path;

/// The pipeline's settings from `smlm localize`'s options at a pixel size
/// (nm), checked (the Python package builds its runs with this too).
pub fn localize_config(a: &RunSpec, pixel_size_nm: f64) -> Result<LocalizeConfig> {
    if let Some(s) = a.edge_sigma {
        if !(0.3..=12.0).contains(&s) {
            bail!("--edge-sigma must be a PSF σ of 0.3 to 12 px, got {s}");
        }
    }
    // A 3-D calibration gives the PSF's width: detection and start at the
    // middle of its range, ROIs for its widest spot (and, for a spline,
    // within its extent: beyond, it is 0).
    let psf3d = match &a.psf {
        Some(f) => Some(psf3d_model(f, pixel_size_nm, a.model)?),
        None => None,
    };
    let (psf_sigma_nm, widest_px) = match &psf3d {
        Some(m) => {
            let (z0, z1) = m.z_range_nm();
            let (sx, sy) = m.widths_px(0.5 * (z0 + z1));
            ((sx * sy).sqrt() * pixel_size_nm, m.max_sigma_px())
        }
        None => {
            // `auto` starts from the paper's width and measures the movie's.
            let fwhm = a
                .psf_fwhm
                .given_nm()
                .unwrap_or(smlm_pipeline::psf_width::DEFAULT_FWHM_NM);
            let s = fwhm / smlm_pipeline::psf_width::FWHM_PER_SIGMA;
            (s, s / pixel_size_nm)
        }
    };
    let cfg = LocalizeConfig {
        pixel_size_nm,
        psf_sigma_nm,
        roi_half_size: a.roi_half_size.unwrap_or_else(|| match &psf3d {
            Some(m) => LocalizeConfig::auto_roi_half_size_3d(m).0,
            None => LocalizeConfig::auto_roi_half_size(widest_px),
        }),
        threshold_snr: a.threshold,
        min_distance_px: a.min_distance.unwrap_or(if a.multi_emitter { 1 } else { 3 }),
        estimator: a.estimator,
        lm: LmConfig {
            max_iter: a.max_iterations,
            ..LmConfig::default()
        },
        threads: threads(a.threads)?,
        keep_failed: a.keep_failed,
        background: a.background,
        psf3d,
        multi: a.multi_emitter.then_some(smlm_pipeline::MultiEmitter {
            max_emitters: a.max_emitters,
            keep_delta_cost: a.emitter_threshold,
            // Set once the width is resolved (psf_width::confirm_width).
            test_width_error: false,
        }),
    };
    cfg.validate()?;
    Ok(cfg)
}

/// The 3-D model (`model`, else the file's default) of a PSF calibration
/// file at pixel size `pixel_size_nm` (the file's own; a different one is
/// an error).
pub fn psf3d_model(path: &Path, pixel_size_nm: f64, model: Option<Model3d>) -> Result<smlm_pipeline::psf3d::Psf3d> {
    use smlm_pipeline::psf3d::Psf3d;
    let psf = smlm_io::read_psf(path)?;
    if (psf.pixel_size_nm - pixel_size_nm).abs() > 1e-6 * pixel_size_nm {
        bail!(
            "{} was calibrated at {} nm pixels but --pixel-size is {pixel_size_nm} nm",
            path.display(),
            psf.pixel_size_nm
        );
    }
    let name = model.map_or(psf.model.as_str(), |m| m.file_name());
    let holds = || psf.models().join(" and ");
    match name {
        "spline" => {
            let Some(s) = &psf.spline else {
                bail!(
                    "{} holds no spline model (it holds {}): use --model astig",
                    path.display(),
                    holds()
                );
            };
            let v = smlm_fit::PsfVolume {
                nx: s.nx,
                ny: s.ny,
                nz: s.nz,
                z0_nm: s.z0_nm,
                z_step_nm: s.z_step_nm,
                data: s.samples.clone(),
            };
            Psf3d::spline(&v).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
        }
        _ => {
            let Some(c) = psf.astigmatic else {
                bail!(
                    "{} holds no astigmatic model (it holds {}): use --model spline",
                    path.display(),
                    holds()
                );
            };
            let curve = |k: smlm_io::psf_file::AxisCurve| smlm_fit::DefocusCurve {
                sigma0_px: k.sigma0_px,
                c_nm: k.c_nm,
                d_nm: k.d_nm,
                a: k.a,
                b: k.b,
            };
            Ok(Psf3d::Astig(smlm_fit::AstigCalibration {
                x: curve(c.x),
                y: curve(c.y),
                z_range_nm: (psf.z_range_nm[0], psf.z_range_nm[1]),
            }))
        }
    }
}

/// The astigmatic model of a PSF calibration file (see [`psf3d_model`]).
pub fn astig_model(path: &Path, pixel_size_nm: f64) -> Result<smlm_fit::Astig3d> {
    match psf3d_model(path, pixel_size_nm, Some(Model3d::Astig))? {
        smlm_pipeline::psf3d::Psf3d::Astig(c) => Ok(smlm_fit::Astig3d::from_calibration(&c)),
        _ => unreachable!("asked for the astigmatic model"),
    }
}

/// Worker threads: `t`, else all cores; 0 and more than
/// [`smlm_pipeline::config::MAX_THREADS`] are refused.
pub fn threads(t: Option<usize>) -> Result<usize> {
    let max = smlm_pipeline::config::MAX_THREADS;
    match t {
        Some(n) if n == 0 || n > max => bail!("--threads must be 1 to {max}, got {n}"),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}
