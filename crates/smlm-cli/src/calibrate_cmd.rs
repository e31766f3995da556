//! `smlm calibrate dark`, `calibrate flat` and `calibrate psf`: camera maps
//! from dark and flat series, a 3-D PSF from a bead z-stack.

use crate::args::*;
use crate::terminal::bar;
use crate::terminal::outln;
use anyhow::{bail, Result};
use smlm_core::calibrate::BlemishRule;
use smlm_core::{Camera, FrameSource};
use smlm_io::CameraToml;
use smlm_run::camera::camera_region;
use smlm_run::movie::{file_origin, movie_pixel_size, open_movie};
use smlm_run::outputs::{create_parent, same_file};
use smlm_run::Stderr;

pub fn calibrate_dark(a: DarkArgs) -> Result<()> {
    if !(a.gain > 0.0 && a.gain.is_finite()) {
        bail!("--gain must be a positive number of e⁻ per ADU, got {}", a.gain);
    }
    for (name, v) in [
        ("--blemish-offset", a.blemish_offset),
        ("--blemish-read-noise", a.blemish_read_noise),
    ] {
        if let Some(v) = v {
            if !(v > 0.0 && v.is_finite()) {
                bail!("{name} must be a positive number, got {v}");
            }
        }
    }
    series_is_not_a_map(&a.dark, &a.out, "dark series")?;
    let mut src = open_movie(&a.dark)?;
    let (w, h) = (src.width(), src.height());
    let pb = bar(src.len(), "frames");
    let rule = BlemishRule {
        max_excess_offset_adu: a.blemish_offset,
        max_read_noise_e: a.blemish_read_noise,
    };
    let cal = smlm_pipeline::calibrate::dark_series(&mut src, a.gain, rule, |i| pb.set_position(i as u64))?;
    pb.finish_and_clear();
    // A series too short to trust, or one full of noiseless pixels.
    for w in cal.warnings() {
        eprintln!("warning: {w}");
    }
    let cam = Camera::from_maps(
        w,
        h,
        a.gain,
        cal.offset_adu.clone(),
        cal.variance_e2.clone(),
        None,
        Some(cal.blemish.clone()),
    )?;
    // A flat field measured earlier is independent of the dark series: keep it.
    let mut cam = cam;
    let flat_path = a.out.join("flatfield.tif");
    let mut kept_flat = false;
    if let Ok((fw, fh, f)) = smlm_io::read_map(&flat_path) {
        if (fw, fh) == (w, h) && f.iter().all(|v| v.is_finite() && *v > 0.0) {
            cam.flat = f;
            kept_flat = true;
        }
    }
    // A saturation level set by hand is a property of the camera, not of
    // the dark series: keep it.
    let saturation = smlm_io::read_camera_toml(&a.out).ok().and_then(|t| t.saturation);
    let meta = CameraToml {
        gain: a.gain,
        saturation,
        serial: a.serial,
        notes: Some(format!(
            "dark calibration from {} ({} frames)",
            a.dark.display(),
            cal.frames
        )),
        ..CameraToml::default()
    };
    smlm_io::write_camera(&a.out, &cam, &meta)?;
    outln!("{}", cal.summary());
    outln!(
        "wrote {}{}",
        a.out.display(),
        if kept_flat { " (kept its flatfield.tif)" } else { "" }
    );
    Ok(())
}

/// Refuses a calibration series that is one of the files the calibration
/// writes into the camera directory `camera` (it would be replaced by the
/// map it gives).
fn series_is_not_a_map(series: &std::path::Path, camera: &std::path::Path, what: &str) -> Result<()> {
    for name in smlm_io::camera_dir::FILES {
        if same_file(series, &camera.join(name)) {
            bail!(
                "the {what} {} is the camera's {name}: it would be replaced by the map; move the series out of {}",
                series.display(),
                camera.display()
            );
        }
    }
    Ok(())
}

pub fn calibrate_flat(a: FlatArgs) -> Result<()> {
    series_is_not_a_map(&a.flat, &a.camera, "flat series")?;
    let mut src = open_movie(&a.flat)?;
    let (w, h) = (src.width(), src.height());
    let (x0, y0) = a.roi_origin;
    let cam = smlm_io::load_camera(&a.camera, Some((x0 + w, y0 + h)))?;
    let roi = cam.for_roi(x0, y0, w, h)?;
    let pb = bar(src.len(), "frames");
    let (f_roi, bad, sd) =
        smlm_pipeline::calibrate::flat_series(&mut src, &roi.offset_adu, |i| pb.set_position(i as u64))?;
    pb.finish_and_clear();
    // Place the region's flat field into the full-sensor map (1 elsewhere).
    let mut flat = if cam.uniform {
        vec![1.0; cam.width * cam.height]
    } else {
        cam.flat.clone()
    };
    for r in 0..h {
        for c in 0..w {
            flat[(y0 + r) * cam.width + x0 + c] = f_roi[r * w + c];
        }
    }
    smlm_io::write_map_f32(&a.camera.join("flatfield.tif"), cam.width, cam.height, &flat)?;
    outln!(
        "local flat field from {} frames (Gaussian σ = 9 px): sensitivity variation (sd of f) {:.3} %{}",
        src.len(),
        100.0 * sd,
        if bad > 0 {
            format!("; {bad} pixels without signal set to 1")
        } else {
            String::new()
        }
    );
    outln!("wrote {}", a.camera.join("flatfield.tif").display());
    Ok(())
}

pub fn calibrate_psf(a: PsfCalArgs) -> Result<()> {
    use smlm_pipeline::psf_calibrate::{calibrate_beads, summary_of_rejections, BeadCalibConfig};
    let pixel_size = movie_pixel_size(a.pixel_size, &a.beads, "stack", &mut Stderr)?.0;
    if !(pixel_size.is_finite() && pixel_size > 0.0) {
        bail!("--pixel-size must be a positive number of nm, got {pixel_size}");
    }
    if a.out.extension().is_none_or(|e| e != "toml") {
        bail!("--out {} must name a .toml file (the smlm-psf format)", a.out.display());
    }
    if same_file(&a.out, &a.beads) {
        bail!("--out {} is the bead stack; choose another file", a.out.display());
    }
    let tiff = open_movie(&a.beads)?;
    let saturation_default = tiff.sample_max_adu();
    let mut src = tiff;
    let (w, h) = (src.width(), src.height());
    let (_, roi, _) = camera_region(
        &a.camera,
        (w, h),
        (a.roi_origin, file_origin(&a.beads)),
        false,
        saturation_default,
        "stack",
        &mut Stderr,
    )?;
    create_parent(&a.out)?;
    let cfg = BeadCalibConfig {
        z_step_nm: a.z_step,
        z_first_nm: a.z0,
        z_range_nm: a.z_range,
        half_px: a.half.unwrap_or(BeadCalibConfig::default().half_px),
        half_auto: a.half.is_none(),
        z_smooth_nm: a.z_smooth,
    };
    let pb = bar(src.len(), "planes");
    let cal = calibrate_beads(&mut src, &roi, pixel_size, &cfg, |what, i, n| {
        if pb.length() != Some(n as u64) {
            pb.set_length(n as u64);
            pb.set_message(what.to_string());
        }
        pb.set_position(i as u64);
    })?;
    pb.finish_and_clear();
    for n in &cal.notes {
        eprintln!("note: {n}");
    }
    for w in &cal.warnings {
        eprintln!("warning: {w}");
    }
    use smlm_io::psf_file::{Astigmatic, AxisCurve, CalibrationInfo, PsfFile, SplineSamples};
    let axis = |c: smlm_fit::DefocusCurve| AxisCurve {
        sigma0_px: c.sigma0_px,
        c_nm: c.c_nm,
        d_nm: c.d_nm,
        a: c.a,
        b: c.b,
    };
    let sp = &cal.spline;
    let used = cal.used();
    let psf = PsfFile {
        model: a.default_model.file_name().into(),
        pixel_size_nm: pixel_size,
        z_range_nm: [cal.astig.z_range_nm.0, cal.astig.z_range_nm.1],
        astigmatic: Some(Astigmatic {
            x: axis(cal.astig.x),
            y: axis(cal.astig.y),
        }),
        spline: Some(SplineSamples {
            nx: sp.nx,
            ny: sp.ny,
            nz: sp.nz,
            z0_nm: sp.z0_nm,
            z_step_nm: sp.z_step_nm,
            samples: sp.data.clone(),
        }),
        calibration: Some(CalibrationInfo {
            beads_used: Some(used as u32),
            beads_rejected: Some((cal.beads.len() - used) as u32),
            curve_residual_rms_nm: Some(cal.curve_residual_rms_nm),
            spline_residual_rms: Some(cal.spline_residual_rms),
            astig_z_error_rms_nm: Some(cal.z_errors.astig_rms_nm),
            spline_z_error_rms_nm: Some(cal.z_errors.spline_rms_nm),
            z_step_nm: Some(a.z_step),
            source: Some(a.beads.display().to_string()),
        }),
        notes: Some(format!(
            "smlm calibrate psf: z of the first frame {:.1} nm, z increasing with frame order; spline window {}×{} px{}{}",
            cal.z_first_nm,
            sp.nx,
            sp.ny,
            if cal.leave_one_out.is_empty() {
                "; one bead: not cross-checked".to_string()
            } else {
                format!("; leave-one-bead-out z RMSE/CRLB (nm): {}", loo_list(&cal))
            },
            cal.notes.iter().map(|n| format!("; {n}")).collect::<String>()
        )),
    };
    smlm_io::write_psf(&a.out, &psf)?;
    let plots = smlm_validate::psf_plots::write(&a.out, &cal, pixel_size)?;
    let (z0, z1) = cal.astig.z_range_nm;
    outln!(
        "beads: {} found, {used} used ({})",
        cal.beads.len(),
        summary_of_rejections(&cal.beads)
    );
    outln!(
        "z: {z0:.0} to {z1:.0} nm ({} planes of {} nm); the first frame is at z = {:.1} nm{}",
        sp.nz,
        sp.z_step_nm,
        cal.z_first_nm,
        if a.z0.is_some() {
            " (--z0)"
        } else {
            ", z = 0 where σx = σy"
        }
    );
    outln!(
        "astigmatic: x in focus at {:.0} nm (σ₀ {:.2} px), y at {:.0} nm (σ₀ {:.2} px); widths about the curves {:.1} nm rms",
        cal.astig.x.c_nm,
        cal.astig.x.sigma0_px,
        cal.astig.y.c_nm,
        cal.astig.y.sigma0_px,
        cal.curve_residual_rms_nm
    );
    outln!(
        "spline: {}×{} px × {} planes; the beads about their average {:.2} % of its peak (rms)",
        sp.nx,
        sp.ny,
        sp.nz,
        100.0 * cal.spline_residual_rms
    );
    let worst = |v: &[f64]| v.iter().fold(0.0f64, |m, b| m.max(b.abs()));
    for l in &cal.leave_one_out {
        let b = &cal.beads[l.bead];
        outln!(
            "bead at ({:.1}, {:.1}) px, {:.0} photons (SNR {:.0}), under the others' spline: z RMSE {:.1} nm, CRLB {:.1} nm ({:.2}×) over {} planes, its height off by {:.1} nm",
            b.x_px,
            b.y_px,
            b.photons,
            b.snr,
            l.z_rmse_nm,
            l.z_crlb_nm,
            l.z_rmse_nm / l.z_crlb_nm,
            l.planes,
            l.z_offset_nm
        );
    }
    outln!(
        "refitted to the beads' planes (MLE): z error astigmatic {:.1} nm rms (bias up to {:.0} nm), spline {:.1} nm rms (bias up to {:.0} nm)",
        cal.z_errors.astig_rms_nm,
        worst(&cal.z_errors.astig_bias_nm),
        cal.z_errors.spline_rms_nm,
        worst(&cal.z_errors.spline_bias_nm)
    );
    outln!(
        "wrote {} (default model {}) and {}",
        a.out.display(),
        a.default_model.file_name(),
        plots
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

/// "12.3/10.1, 9.8/9.5": each bead's leave-one-out z RMSE / CRLB (nm).
fn loo_list(cal: &smlm_pipeline::psf_calibrate::BeadCalibration) -> String {
    cal.leave_one_out
        .iter()
        .map(|l| format!("{:.1}/{:.1}", l.z_rmse_nm, l.z_crlb_nm))
        .collect::<Vec<_>>()
        .join(", ")
}
