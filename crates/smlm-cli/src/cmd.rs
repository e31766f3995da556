//! One function per subcommand: open inputs, call the library, write outputs.

use crate::args::*;
use crate::terminal::bar;
use anyhow::{bail, Context, Result};
use smlm_core::calibrate::BlemishRule;
use smlm_core::{Camera, FrameSource};
use smlm_fit::{EstimatorKind, Gauss2d, Roi};
use smlm_io::{CameraToml, PicassoMeta, StackWriter, TableColumns, TableFormat, TableWriter};
use smlm_pipeline::demo::{demo_cases, format_table, run_arms, Arm};
use smlm_pipeline::LocalizeConfig;
use smlm_run::camera::camera_region;
use smlm_run::config::{astig_model, psf3d_model, threads};
use smlm_run::movie::{file_origin, movie_pixel_size, open_movie};
use smlm_run::outputs::{check_output, check_table_output, create_parent, same_file};
use smlm_run::Stderr;
use std::path::Path;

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

#[path = "soak_cmd.rs"]
mod soak_cmd;
#[path = "split_cmd.rs"]
mod split_cmd;

pub fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Command::Calibrate(Calibrate::Dark(a)) => calibrate_dark(a),
        Command::Calibrate(Calibrate::Flat(a)) => calibrate_flat(a),
        Command::Calibrate(Calibrate::Psf(a)) => calibrate_psf(a),
        Command::Calibrate(Calibrate::Split(a)) => split_cmd::calibrate_split(a),
        Command::Localize(a) => {
            smlm_run::localize(&a.spec(), &command_line(), &mut crate::terminal::Terminal::default())
        }
        Command::Rerun(a) => smlm_run::rerun(
            &a.record,
            a.out.as_deref(),
            &command_line(),
            &mut crate::terminal::Terminal::default(),
        ),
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

fn calibrate_dark(a: DarkArgs) -> Result<()> {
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

fn calibrate_flat(a: FlatArgs) -> Result<()> {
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

fn calibrate_psf(a: PsfCalArgs) -> Result<()> {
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

/// The command line as typed, one string (for the run record).
fn command_line() -> String {
    std::env::args()
        .map(|a| {
            if a.is_empty() || a.contains(|c: char| c.is_whitespace() || c == '"' || c == '\'') {
                format!("'{}'", a.replace('\'', "'\\''"))
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The calibration of a 3-D simulation, written into OUT/psf.toml: the
/// user's (--psf-file) or a typical cylindrical-lens one at --pixel-size.
fn sim_psf_file(a: &SimulateArgs) -> Result<std::path::PathBuf> {
    use smlm_io::psf_file::{Astigmatic, AxisCurve};
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let out = a.out.join("psf.toml");
    let psf = match &a.psf_file {
        Some(f) => smlm_io::read_psf(f)?,
        None => {
            // σ₀ of 84 nm (1.2 px at 70 nm), foci 400 nm apart, depth 400 nm.
            let c = |c_nm| AxisCurve {
                sigma0_px: 84.0 / a.pixel_size,
                c_nm,
                d_nm: 400.0,
                a: 0.0,
                b: 0.0,
            };
            let mut p = smlm_io::PsfFile::astigmatic(
                a.pixel_size,
                [-600.0, 600.0],
                Astigmatic {
                    x: c(-200.0),
                    y: c(200.0),
                },
            );
            p.notes = Some("a typical astigmatic calibration, written by smlm simulate".into());
            p
        }
    };
    smlm_io::write_psf(&out, &psf)?;
    Ok(out)
}

/// The pupil-function PSF of --na, --wavelength and --astigmatism at --pixel-size.
fn pupil_psf(a: &SimulateArgs) -> Result<smlm_sim::PupilPsf> {
    if !(a.astigmatism.is_finite() && a.astigmatism.abs() <= 1000.0) {
        bail!(
            "--astigmatism must be between -1000 and 1000 nm rms, got {}",
            a.astigmatism
        );
    }
    smlm_sim::PupilPsf::new(&smlm_sim::PupilSpec {
        na: a.na,
        wavelength_nm: a.wavelength,
        n_immersion: 1.518,
        pixel_nm: a.pixel_size,
        astig_rms_nm: a.astigmatism,
        ..smlm_sim::PupilSpec::default()
    })
    .map_err(anyhow::Error::msg)
}

/// OUT/beads.tif (a bead z-stack on the simulated camera, the pupil PSF)
/// and OUT/beads.csv (each bead's position and height); returns the planes.
fn write_bead_stack(a: &SimulateArgs, sensor: &smlm_sim::SimCamera) -> Result<usize> {
    let (lo, hi) = a.bead_z_range;
    if !(a.bead_z_step > 0.0 && a.bead_z_step.is_finite() && hi > lo) {
        bail!(
            "--bead-z-step must be positive and --bead-z-range LO:HI with LO < HI, got {} and {lo}:{hi}",
            a.bead_z_step
        );
    }
    let planes = ((hi - lo) / a.bead_z_step + 1e-9).floor() as usize + 1;
    if planes > 10_000 {
        bail!("the bead stack would have {planes} planes; use a larger --bead-z-step");
    }
    let psf = pupil_psf(a)?;
    let (w, h) = a.size;
    let stack = smlm_sim::BeadStack::new(smlm_sim::BeadStackSpec {
        width: w,
        height: h,
        n_beads: a.beads,
        n_pairs: a.bead_pairs,
        photons: a.bead_photons,
        dim_beads: a.dim_beads,
        dim_fraction: a.dim_fraction,
        background_e: a.background.0,
        z_start_nm: lo,
        z_step_nm: a.bead_z_step,
        n_frames: planes,
        seed: a.seed.wrapping_add(7),
        ..smlm_sim::BeadStackSpec::default()
    })
    .map_err(anyhow::Error::msg)?;
    let path = a.out.join("beads.tif");
    let mut wr = StackWriter::create(&path, w, h, planes)?;
    let mut buf = vec![0u16; w * h];
    let pb = bar(planes, "bead planes");
    for k in 0..planes {
        if smlm_core::cancel::requested() {
            bail!("interrupted");
        }
        stack
            .render_frame(&psf, sensor, k, &mut buf)
            .map_err(anyhow::Error::msg)?;
        wr.push_u16(&buf)?;
        pb.set_position(k as u64 + 1);
    }
    wr.finish()?;
    pb.finish_and_clear();
    let mut csv = String::from("\"x [nm]\",\"y [nm]\",\"z_offset [nm]\",paired,\"photons [e-]\"\n");
    for (i, b) in stack.beads.iter().enumerate() {
        csv += &format!(
            "{},{},{},{},{}\n",
            b.x_px * a.pixel_size,
            b.y_px * a.pixel_size,
            b.z_offset_nm,
            u8::from(b.is_paired()),
            stack.photons_of(i)
        );
    }
    let mut f = smlm_io::AtomicFile::create(&a.out.join("beads.csv"))?;
    use std::io::Write;
    f.write_all(csv.as_bytes()).map_err(|e| f.write_err(e))?;
    f.commit()?;
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("command", command_line())
        .set("simulated", true)
        .set("Pixelsize", a.pixel_size)
        .set("z_step_nm", a.bead_z_step)
        .set("z_first_nm", lo)
        .set(
            "psf",
            format!(
                "pupil, NA {}, wavelength {} nm, astigmatism {} nm rms",
                a.na, a.wavelength, a.astigmatism
            ),
        );
    rec.write(&smlm_io::record::sidecar_path(&path))?;
    Ok(planes)
}

fn render(a: RenderArgs) -> Result<()> {
    use smlm_post::render::colour::{has_z, write_png_z, z_range};
    use smlm_post::render::{render, render_z, write_png, write_tiff, Contrast, Method, RenderSpec};
    let ext = a.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let png = match ext.as_deref() {
        Some("png") => true,
        Some("tif" | "tiff") => false,
        _ => bail!("--out {} must end in .tif, .tiff or .png", a.out.display()),
    };
    let locs = smlm_io::read_table(&a.locs)?;
    let by_z = png
        && match a.colour_by {
            ColourByArg::Density => false,
            ColourByArg::Auto => has_z(&locs),
            ColourByArg::Z => {
                if !has_z(&locs) {
                    bail!(
                        "--colour-by z: {} has no z values (a 2-D table); use --colour-by density",
                        a.locs.display()
                    );
                }
                true
            }
        };
    create_parent(&a.out)?;
    let t0 = std::time::Instant::now();
    let spec = RenderSpec {
        pixel_nm: a.pixel_size,
        region_nm: a.region,
        method: match a.method {
            RenderMethodArg::Histogram => Method::Histogram,
            RenderMethodArg::Gaussian => Method::Gaussian { sigma_nm: a.sigma },
            RenderMethodArg::Triangulation => Method::Triangulation {
                sigma_nm: a.sigma,
                copies: a.jitter,
                seed: a.seed,
            },
        },
        threads: threads(a.threads)?,
    };
    let (img, z_mean) = if by_z {
        let (img, z) = render_z(&locs, &spec)?;
        (img, Some(z))
    } else {
        (render(&locs, &spec)?, None)
    };
    let secs = t0.elapsed().as_secs_f64();
    let inside: f64 = img.data.iter().map(|&v| v as f64).sum();
    let c = Contrast {
        low_percentile: a.contrast.0,
        high_percentile: a.contrast.1,
    };
    let extra = match (png, &z_mean) {
        (true, Some(z)) => {
            let range = match a.z_range {
                Some(r) => r,
                None => z_range(&locs, &img).context(
                    "--colour-by z: no localization with a z value inside the image; use --colour-by density",
                )?,
            };
            let pic = write_png_z(&a.out, &img, z, &c, range)?;
            format!(
                " (scale bar {} nm; colour by z from {:.0} to {:.0} nm)",
                pic.scale_bar_nm, range.0, range.1
            )
        }
        (true, None) => format!(" (scale bar {} nm)", write_png(&a.out, &img, &c)?),
        (false, _) => {
            write_tiff(&a.out, &img)?;
            String::new()
        }
    };
    outln!(
        "rendered {} localizations ({:.0} inside the image) as {}×{} px of {} nm in {secs:.2} s; wrote {}{extra}",
        locs.len(),
        inside,
        img.width,
        img.height,
        img.pixel_nm,
        a.out.display(),
    );
    Ok(())
}

/// A table read for a table-to-table command, with what an HDF5 output
/// needs to know (the pixel size, image size and frames).
struct InputTable {
    locs: Vec<smlm_core::Localization>,
    meta: Option<PicassoMeta>,
}

/// Reads the input table (CSV, Picasso HDF5 or Parquet) of `filter`, `drift`,
/// `merge`; refuses an output that would replace the input or, for an HDF5
/// output, the input's .yaml.
fn read_input_table(input: &Path, out: &Path) -> Result<InputTable> {
    check_table_output(out, input)?;
    if TableFormat::of(out) == TableFormat::PicassoHdf5 {
        let (side_in, side_out) = (smlm_io::record::sidecar_path(input), smlm_io::record::sidecar_path(out));
        if side_out == side_in || same_file(&side_out, &side_in) || same_file(&side_out, input) {
            bail!(
                "--out {}: its Picasso metadata file {} would replace the input's; choose another name",
                out.display(),
                side_out.display()
            );
        }
    }
    let (locs, meta) = smlm_io::read_table_meta(input)?;
    Ok(InputTable { locs, meta })
}

/// The metadata of an HDF5 output table made from `input` (None for CSV;
/// for Parquet the input's own, if any):
/// --pixel-size, else the input's (an HDF5 table's .yaml, a CSV table's run
/// record), enlarged to hold every output row.
fn output_meta(
    out: &Path,
    input: &Path,
    t: &InputTable,
    pixel_size: Option<f64>,
    rows: &[smlm_core::Localization],
) -> Result<Option<PicassoMeta>> {
    match TableFormat::of(out) {
        TableFormat::PicassoHdf5 => {}
        // A Parquet table keeps what the input knew (in its schema metadata).
        TableFormat::Parquet => return Ok(t.meta.map(|m| m.covering(rows))),
        TableFormat::Csv => return Ok(None),
    }
    let record = smlm_io::record::sidecar_path(input);
    let known = match t.meta {
        Some(m) => Some(m),
        None => smlm_io::read_sidecar(&record)?,
    };
    let meta = match (pixel_size, known) {
        (Some(p), _) if !(p.is_finite() && p > 0.0) => bail!("--pixel-size must be a positive number of nm, got {p}"),
        (Some(p), Some(k)) => PicassoMeta { pixel_size_nm: p, ..k },
        (Some(p), None) => PicassoMeta::from_extent(rows, p),
        (None, Some(k)) => k,
        (None, None) => bail!(
            "--out {} is a Picasso HDF5 table (x, y in camera pixels): give the camera pixel size with --pixel-size NM ({} has no Pixelsize{})",
            out.display(),
            input.display(),
            if record.exists() { format!(", nor has {}", record.display()) } else { String::new() }
        ),
    };
    Ok(Some(meta.covering(rows)))
}

fn drift(a: DriftArgs) -> Result<()> {
    use smlm_post::drift::{estimate, write_trace, DriftSpec};
    let input = read_input_table(&a.locs, &a.out)?;
    let locs = &input.locs;
    let t0 = std::time::Instant::now();
    let stem = a.out.with_extension("");
    let beside = |ext: &str| std::path::PathBuf::from(format!("{}.{ext}", stem.display()));
    let (d, fid) = if a.fiducials {
        use smlm_post::fiducial::{estimate_fiducials, FiducialSpec};
        let r = estimate_fiducials(
            locs,
            &FiducialSpec {
                min_presence: a.min_presence,
                link_radius_nm: a.link_radius,
                smooth_frames: a.smooth,
                max_gap: a.max_gap,
            },
        )?;
        (r.drift.clone(), Some(r))
    } else {
        let d = estimate(
            locs,
            &DriftSpec {
                segments: a.segments,
                bin_nm: a.bin,
                max_drift_nm: a.max_drift,
                threads: threads(a.threads)?,
            },
        )?;
        (d, None)
    };
    let secs = t0.elapsed().as_secs_f64();
    create_parent(&a.out)?;
    let mut fixed = d.apply(locs);
    if let (Some(r), true) = (&fid, a.remove_fiducials) {
        let mut drop = vec![false; fixed.len()];
        for &i in &r.fiducial_rows {
            drop[i] = true;
        }
        let mut k = 0;
        fixed.retain(|_| {
            k += 1;
            !drop[k - 1]
        });
    }
    let meta = output_meta(&a.out, &a.locs, &input, a.pixel_size, &fixed)?;
    smlm_io::write_table(&a.out, &fixed, meta)?;
    let (csv, png) = (beside("drift.csv"), beside("drift.png"));
    write_trace(&csv, &png, &d)?;
    let (mut mx, mut my) = (0.0f64, 0.0f64);
    for &(dx, dy) in &d.per_frame {
        (mx, my) = (mx.max(dx.abs()), my.max(dy.abs()));
    }
    match &fid {
        None => outln!(
            "drift over {} frames: up to {mx:.1} nm in x, {my:.1} nm in y; {} segments, {} of {} pairs used, residual {:.2} nm rms; {secs:.2} s",
            d.per_frame.len(),
            d.segments.len(),
            d.pairs_used,
            d.pairs,
            d.residual_rms_nm
        ),
        Some(r) => {
            let list = beside("fiducials.csv");
            write_fiducials(&list, r)?;
            outln!(
                "drift over {} frames from {} of {} fiducials (link radius {:.0} nm, {}-frame window): up to {mx:.1} nm in x, {my:.1} nm in y; their scatter about it {:.2} nm rms; {secs:.2} s",
                d.per_frame.len(),
                d.pairs_used,
                d.pairs,
                r.link_radius_nm,
                a.smooth,
                d.residual_rms_nm
            );
            for (k, f) in r.fiducials.iter().enumerate() {
                outln!(
                    "  fiducial {} at ({:.0}, {:.0}) nm: in {:.1} % of the frames, precision {:.2} nm, departs from the median fiducial by {:.2} nm rms{}",
                    k + 1,
                    f.x_nm,
                    f.y_nm,
                    100.0 * f.presence,
                    f.precision_nm,
                    f.departure_nm,
                    if f.used { "" } else { ": rejected" }
                );
            }
            if a.remove_fiducials {
                outln!("left out the {} localizations of the used fiducials", r.fiducial_rows.len());
            }
            outln!("wrote {}", list.display());
        }
    }
    outln!("wrote {}, {} and {}", a.out.display(), csv.display(), png.display());
    Ok(())
}

/// The fiducials of a drift estimate as CSV: id, mean x, y (nm), frames,
/// presence, precision (nm), departure from the median fiducial (nm), used.
fn write_fiducials(path: &Path, r: &smlm_post::fiducial::FiducialDrift) -> Result<()> {
    use std::io::Write;
    let mut text = String::from(
        "\"id\",\"x [nm]\",\"y [nm]\",\"frames\",\"presence\",\"precision [nm]\",\"departure [nm]\",\"used\"\n",
    );
    for (k, f) in r.fiducials.iter().enumerate() {
        text += &format!(
            "{},{:.2},{:.2},{},{:.4},{:.3},{:.3},{}\n",
            k + 1,
            f.x_nm,
            f.y_nm,
            f.frames,
            f.presence,
            f.precision_nm,
            f.departure_nm,
            u8::from(f.used)
        );
    }
    let mut out = smlm_io::AtomicFile::create(path)?;
    out.writer().write_all(text.as_bytes()).map_err(|e| out.write_err(e))?;
    out.commit()?;
    Ok(())
}

fn merge(a: MergeArgs) -> Result<()> {
    use smlm_post::merge::{merge, MergeSpec};
    let input = read_input_table(&a.locs, &a.out)?;
    let locs = &input.locs;
    let t0 = std::time::Instant::now();
    let spec = MergeSpec {
        radius_nm: a.radius,
        sigmas: a.sigmas,
        gap_frames: a.gap,
    };
    let (events, s) = merge(locs, &spec)?;
    let secs = t0.elapsed().as_secs_f64();
    create_parent(&a.out)?;
    let rows: Vec<_> = events.iter().map(|e| e.loc).collect();
    let meta = output_meta(&a.out, &a.locs, &input, a.pixel_size, &rows)?;
    let cols = TableColumns {
        three_d: locs.iter().any(|l| l.z_nm.is_finite()),
        group_size: false,
        merged: true,
    };
    let mut w = TableWriter::create(&a.out, cols, meta)?;
    for e in &events {
        w.push_merged(&e.loc, e.detections, e.last_frame)?;
    }
    smlm_core::LocSink::finish(&mut w)?;
    let radius = match a.radius {
        Some(r) => format!("radius {r} nm"),
        None => format!(
            "radius {} × the combined uncertainty, at most {:.1} nm",
            a.sigmas, s.radius_cap_nm
        ),
    };
    outln!(
        "merged {} localizations into {} events ({} of more than one frame; {} untrusted rows passed through unlinked); {radius}, gaps up to {} frames; {secs:.2} s",
        s.rows,
        s.events,
        s.linked_events,
        s.untrusted,
        a.gap
    );
    outln!("wrote {}", a.out.display());
    Ok(())
}

fn frc(a: FrcArgs) -> Result<()> {
    use smlm_post::frc::{frc, write_curve, FrcSpec, Split};
    let locs = smlm_io::read_table(&a.locs)?;
    let spec = FrcSpec {
        pixel_nm: a.pixel_size,
        split: a.block_frames.map_or(Split::Random, Split::FrameBlocks),
        repeats: a.repeats,
        seed: a.seed,
    };
    let t0 = std::time::Instant::now();
    let r = frc(&locs, &spec)?;
    let (m, sd) = r.resolution_nm();
    let how = match spec.split {
        Split::Random => format!("{} random splits", spec.repeats.max(1)),
        Split::FrameBlocks(n) => format!("blocks of {n} frames"),
    };
    if m.is_finite() {
        outln!(
            "FRC resolution {m:.1} ± {sd:.1} nm ({how}, {} localizations, {} nm pixels; {:.1} s)",
            locs.len(),
            a.pixel_size,
            t0.elapsed().as_secs_f64()
        );
    } else {
        outln!("the FRC never fell below 1/7: the resolution is finer than 2 pixels of {} nm, or the halves do not correlate ({how})", a.pixel_size);
    }
    if let Some(out) = &a.out {
        create_parent(out)?;
        let png = out.with_extension("png");
        write_curve(out, &png, &r)?;
        outln!("wrote {} and {}", out.display(), png.display());
    }
    Ok(())
}

fn filter(a: FilterArgs) -> Result<()> {
    let expr = smlm_post::filter::parse(&a.expr)?;
    let input = read_input_table(&a.locs, &a.out)?;
    let locs = &input.locs;
    let (kept, removed) = smlm_post::filter::apply(locs, &expr);
    create_parent(&a.out)?;
    let meta = output_meta(&a.out, &a.locs, &input, a.pixel_size, &kept)?;
    smlm_io::write_table(&a.out, &kept, meta)?;
    let conds = expr.conjuncts();
    if conds.len() > 1 {
        for (k, n) in removed.iter().enumerate() {
            outln!("  condition {}: removed {n}", k + 1);
        }
    }
    outln!(
        "kept {} of {} rows ({} removed); wrote {}",
        kept.len(),
        locs.len(),
        locs.len() - kept.len(),
        a.out.display()
    );
    Ok(())
}

fn simulate(a: SimulateArgs) -> Result<()> {
    use smlm_sim::{BadPixel, CameraSpec, Layout, Psf, Scene, SceneSpec, SimCamera};
    if !(a.gain > 0.0 && a.gain.is_finite()) {
        bail!("--gain must be a positive number of e⁻ per ADU, got {}", a.gain);
    }
    if !(a.psf_fwhm > 0.0) {
        bail!("--psf-fwhm must be positive, got {}", a.psf_fwhm);
    }
    let checks: [(&str, f64, f64, f64); 7] = [
        ("--read-noise", a.read_noise, 0.0, 1e3),
        ("--flat-sd", a.flat_sd, 0.0, 0.5),
        ("--noisy-fraction", a.noisy_fraction, 0.0, 1.0),
        ("--hot-fraction", a.hot_fraction, 0.0, 1.0),
        ("--flat-level", a.flat_level, 1e-9, 1e6),
        ("--pixel-size", a.pixel_size, 1e-3, 1e5),
        ("--spacing", a.spacing, 1.0, 1e6),
    ];
    for (name, v, lo, hi) in checks {
        if !(v >= lo && v <= hi) {
            bail!("{name} must be between {lo} and {hi}, got {v}");
        }
    }
    for (name, (lo, hi), max) in [("--photons", a.photons, 1e9), ("--background", a.background, 1e6)] {
        if !(lo >= 0.0 && hi >= lo && hi <= max) {
            bail!("{name} must be a number or LO:HI with 0 ≤ LO ≤ HI ≤ {max}, got {lo}:{hi}");
        }
    }
    if !(0.0..=1.0).contains(&a.on_probability) {
        bail!("--on-probability must be between 0 and 1, got {}", a.on_probability);
    }
    let (w, h) = a.size;
    let cam_spec = CameraSpec {
        width: w,
        height: h,
        gain_e_per_adu: a.gain,
        read_noise_median_e: a.read_noise,
        noisy_fraction: a.noisy_fraction,
        flat_sd: a.flat_sd,
        hot_fraction: a.hot_fraction,
        uniform: a.uniform,
        seed: a.seed,
        ..CameraSpec::default()
    };
    if let Some(split) = a.split {
        return split_cmd::simulate_split(&a, split, &cam_spec);
    }
    let bad_pixel = (a.bad_pixel_read_noise.is_some() || a.bad_pixel_offset.is_some()).then_some(BadPixel {
        dx: a.bad_pixel_at.0,
        dy: a.bad_pixel_at.1,
        read_noise_e: a.bad_pixel_read_noise,
        excess_offset_adu: a.bad_pixel_offset,
    });
    let spec = SceneSpec {
        frames: a.frames,
        pixel_size_nm: a.pixel_size,
        layout: match a.layout {
            LayoutArg::Grid => Layout::Grid { spacing_px: a.spacing },
            LayoutArg::Random => Layout::Random {
                per_frame: a.density,
                min_distance_px: a.min_distance,
            },
        },
        psf: match a.psf {
            PsfArg::Gaussian => Psf::from_fwhm_nm(a.psf_fwhm),
            PsfArg::Scalar => {
                if !(a.na > 0.0 && a.na < 1.518 && a.wavelength > 0.0 && a.wavelength.is_finite()) {
                    bail!(
                        "--na must be in (0, 1.518) and --wavelength positive, got {} and {}",
                        a.na,
                        a.wavelength
                    );
                }
                Psf::Scalar(std::sync::Arc::new(smlm_sim::ScalarPsf::new(a.na, a.wavelength, 1.518)))
            }
            PsfArg::Astigmatic => {
                let m = astig_model(&sim_psf_file(&a)?, a.pixel_size)?;
                let (lo, hi) = a.z_range;
                if !(lo <= hi && lo >= m.z_range_nm.0 && hi <= m.z_range_nm.1) {
                    bail!(
                        "--z-range {lo}:{hi} must lie in the calibrated range {}:{} nm",
                        m.z_range_nm.0,
                        m.z_range_nm.1
                    );
                }
                Psf::Astigmatic {
                    cal: smlm_fit::AstigCalibration {
                        x: m.x_curve,
                        y: m.y_curve,
                        z_range_nm: m.z_range_nm,
                    },
                    z_nm: a.z_range,
                    pixel_size_nm: a.pixel_size,
                }
            }
            PsfArg::Pupil => Psf::Pupil {
                psf: std::sync::Arc::new(pupil_psf(&a)?),
                z_nm: a.z_range,
            },
            PsfArg::Spline => {
                let Some(f) = &a.psf_file else {
                    bail!(
                        "--psf spline needs --psf-file FILE (a calibration with a spline, from `smlm calibrate psf`)"
                    );
                };
                let model = psf3d_model(f, a.pixel_size, Some(smlm_run::Model3d::Spline))?;
                let smlm_pipeline::psf3d::Psf3d::Spline(sp) = &model else {
                    unreachable!("asked for the spline")
                };
                let (lo, hi) = a.z_range;
                let (z0, z1) = model.z_range_nm();
                if !(lo <= hi && lo >= z0 && hi <= z1) {
                    bail!("--z-range {lo}:{hi} must lie in the calibrated range {z0}:{z1} nm");
                }
                // The calibration travels with the movie, as for --psf astigmatic.
                std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
                smlm_io::write_psf(&a.out.join("psf.toml"), &smlm_io::read_psf(f)?)?;
                Psf::Spline {
                    psf: sp.clone(),
                    z_nm: a.z_range,
                    pixel_size_nm: a.pixel_size,
                    widest_px: model.max_sigma_px(),
                }
            }
        },
        photons: a.photons,
        background: a.background,
        on_probability: a.on_probability,
        margin_px: a.margin,
        bad_pixel,
        seed: a.seed.wrapping_add(1),
    };
    let mut sensor = SimCamera::new(&cam_spec);
    let scene = Scene::new(spec, &mut sensor).map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut raw = vec![0u16; w * h];
    let write_series = |name: &str, frames: usize, f: &dyn Fn(usize, &mut [u16])| -> Result<()> {
        let path = a.out.join(name);
        let mut wr = StackWriter::create(&path, w, h, frames)?;
        let mut buf = vec![0u16; w * h];
        for i in 0..frames {
            f(i, &mut buf);
            wr.push_u16(&buf)?;
        }
        wr.finish()?;
        Ok(())
    };
    let pb = bar(a.frames, "frames");
    let mut truth = Vec::new();
    let mut scratch = scene.scratch();
    let movie = a.out.join("movie.tif");
    let mut wr = StackWriter::create(&movie, w, h, a.frames)?;
    for i in 0..a.frames {
        if smlm_core::cancel::requested() {
            bail!("interrupted");
        }
        scene.render(&sensor, i, &mut scratch, &mut raw, &mut truth);
        wr.push_u16(&raw)?;
        pb.set_position(i as u64 + 1);
    }
    wr.finish()?;
    pb.finish_and_clear();
    smlm_io::write_truth_csv(&a.out.join("truth.csv"), &truth)?;
    // The movie's record: localize takes its pixel size from it.
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("command", command_line())
        .set("simulated", true)
        .set("Pixelsize", a.pixel_size)
        .set("Width", w)
        .set("Height", h)
        .set("Frames", a.frames)
        .set(
            "psf",
            match a.psf {
                PsfArg::Gaussian => format!("gaussian, FWHM {} nm", a.psf_fwhm),
                PsfArg::Scalar => format!("scalar, NA {}, wavelength {} nm", a.na, a.wavelength),
                PsfArg::Astigmatic => format!(
                    "astigmatic, {} (z {}:{} nm)",
                    a.out.join("psf.toml").display(),
                    a.z_range.0,
                    a.z_range.1
                ),
                PsfArg::Pupil => format!(
                    "pupil, NA {}, wavelength {} nm, astigmatism {} nm rms (z {}:{} nm)",
                    a.na, a.wavelength, a.astigmatism, a.z_range.0, a.z_range.1
                ),
                PsfArg::Spline => format!(
                    "spline, {} (z {}:{} nm)",
                    a.out.join("psf.toml").display(),
                    a.z_range.0,
                    a.z_range.1
                ),
            },
        )
        .set("photons", format!("{}:{}", a.photons.0, a.photons.1))
        .set("background_e_per_px", format!("{}:{}", a.background.0, a.background.1))
        .set("gain_e_per_adu", a.gain)
        .set("read_noise_median_e", a.read_noise)
        .set("seed", a.seed);
    // The same record beside the movie and beside its truth table.
    rec.write(&smlm_io::record::sidecar_path(&movie))?;
    rec.write(&smlm_io::record::sidecar_path(&a.out.join("truth.csv")))?;
    let measured = sensor.measured();
    let meta = CameraToml {
        gain: a.gain,
        serial: Some(format!("smlm-sim-{}", a.seed)),
        notes: Some("simulated sCMOS sensor: the maps a long dark series and a perfect flat would give".into()),
        ..CameraToml::default()
    };
    smlm_io::write_camera(&a.out.join("camera"), &measured, &meta)?;
    if a.dark_frames > 0 {
        write_series("dark.tif", a.dark_frames, &|i, b| sensor.dark_frame(a.seed, i, b))?;
    }
    if a.flat_frames > 0 {
        write_series("flat.tif", a.flat_frames, &|i, b| {
            sensor.flat_frame(a.seed, i, a.flat_level, b)
        })?;
    }
    if a.beads > 0 {
        let n = write_bead_stack(&a, &sensor)?;
        outln!(
            "bead stack: {n} planes of {} beads ({} in close pairs), z {}:{} nm in {} nm steps; wrote beads.tif, beads.csv",
            a.beads + 2 * a.bead_pairs,
            2 * a.bead_pairs,
            a.bead_z_range.0,
            a.bead_z_range.1,
            a.bead_z_step
        );
    }
    outln!(
        "simulated {} frames of {}×{} px, {} emitters on, {} nm pixels; wrote {} (movie.tif, truth.csv, camera/{}{}{})",
        a.frames,
        w,
        h,
        truth.len(),
        a.pixel_size,
        a.out.display(),
        if a.dark_frames > 0 { ", dark.tif" } else { "" },
        if a.flat_frames > 0 { ", flat.tif" } else { "" },
        if matches!(a.psf, PsfArg::Astigmatic | PsfArg::Spline) {
            ", psf.toml"
        } else {
            ""
        }
    );
    Ok(())
}

/// Each (option, value, minimum) must be finite, ≥ its minimum and ≤ `max`.
fn check_numbers(items: &[(&str, f64, f64)], max: f64) -> Result<()> {
    for &(name, v, min) in items {
        if !(v.is_finite() && v >= min && v <= max) {
            let kind = if min > 0.0 { "positive" } else { "non-negative" };
            let limit = if max.is_finite() {
                format!(" up to {max:e}")
            } else {
                String::new()
            };
            bail!("{name} must be a {kind} number{limit}, got {v}");
        }
    }
    Ok(())
}

/// `smlm crlb`'s common checks; the ROI's side (px).
fn crlb_roi_side(a: &CrlbArgs) -> Result<usize> {
    check_numbers(
        &[
            ("--photons", a.photons, f64::MIN_POSITIVE),
            ("--pixel-size", a.pixel_size, f64::MIN_POSITIVE),
            ("--psf-fwhm", a.psf_fwhm, f64::MIN_POSITIVE),
            ("--background", a.background, 0.0),
            ("--read-noise", a.read_noise, 0.0),
        ],
        1e9,
    )?;
    let max = smlm_fit::gauss2d::MAX_SIDE / 2 - 1;
    if a.roi_half_size < 1 || a.roi_half_size > max {
        bail!("--roi-half-size must be 1 to {max} px, got {}", a.roi_half_size);
    }
    let side = 2 * a.roi_half_size + 1;
    Ok(side)
}

/// The CRLB variances of `smlm crlb`'s 2-D model (x, y px², photons e⁻²,
/// background (e⁻/px)², σ px²), its options checked.
pub fn crlb_2d(a: &CrlbArgs) -> Result<[f64; 5]> {
    let side = crlb_roi_side(a)?;
    let sigma_nm = match a.sigma {
        Some(s) => {
            check_numbers(&[("--sigma", s, f64::MIN_POSITIVE)], 1e9)?;
            s
        }
        None => a.psf_fwhm / 2.354_820_045,
    };
    let s_px = sigma_nm / a.pixel_size;
    if !(0.25..=12.0).contains(&s_px) {
        bail!(
            "the PSF σ is {s_px:.3} px (σ = FWHM/2.355 over --pixel-size); expected 0.25–12 px{}",
            if a.pixel_size < 1.0 {
                ": --pixel-size is in nm (0.07 µm is 70)"
            } else {
                ""
            }
        );
    }
    Ok(crlb_at_centre(&mut Gauss2d::new(s_px), a, side, s_px))
}

fn crlb(a: CrlbArgs) -> Result<()> {
    if let Some(path) = &a.psf {
        let side = crlb_roi_side(&a)?;
        return crlb_3d(&a, path, side);
    }
    let v = crlb_2d(&a)?;
    let side = 2 * a.roi_half_size + 1;
    let p = a.pixel_size;
    outln!(
        "CRLB of the pixel-integrated Gaussian (x, y, photons, background, σ free; {side}×{side} px ROI, emitter at the centre of the central pixel; Poisson + {} e⁻ read noise):",
        a.read_noise
    );
    outln!("  x, y:        {:.3} nm", v[0].sqrt() * p);
    outln!("  photons:     {:.2} e⁻", v[2].sqrt());
    outln!("  background:  {:.3} e⁻/px", v[3].sqrt());
    outln!("  σ:           {:.3} nm", v[4].sqrt() * p);
    Ok(())
}

/// Cramér–Rao variances of a 5-parameter model [x, y, N, b, `last`] (σ or
/// z) for an emitter at the centre of the central pixel of a `side`² ROI,
/// every pixel with read noise `--read-noise`.
fn crlb_at_centre<M: smlm_fit::PsfModel<5>>(m: &mut M, a: &CrlbArgs, side: usize, last: f64) -> [f64; 5] {
    let rn = vec![(a.read_noise * a.read_noise).max(1e-12) as f32; side * side];
    let zero = vec![0.0f32; side * side];
    let roi = Roi {
        width: side,
        height: side,
        data: &zero,
        weight: &zero,
        rn_var_e2: &rn,
    };
    let c = a.roi_half_size as f64 + 0.5;
    smlm_fit::crlb(m, &roi, &[c, c, a.photons, a.background, last])
}

/// `smlm crlb --psf FILE --z NM`: the 3-D bound of the astigmatic model.
fn crlb_3d(a: &CrlbArgs, path: &Path, side: usize) -> Result<()> {
    use smlm_pipeline::psf3d::Psf3d;
    let model = psf3d_model(path, a.pixel_size, a.model.map(Into::into))?;
    let z =
        a.z.context("--psf needs --z NM (the emitter's z on the calibration's axis)")?;
    let (z0, z1) = model.z_range_nm();
    if !(z >= z0 && z <= z1) {
        bail!(
            "--z {z} nm is outside the calibrated range {z0} to {z1} nm of {}",
            path.display()
        );
    }
    let v = match &model {
        Psf3d::Astig(c) => crlb_at_centre(&mut smlm_fit::Astig3d::from_calibration(c), a, side, z),
        Psf3d::Spline(s) => crlb_at_centre(&mut smlm_fit::Spline3d::new(s.clone()), a, side, z),
    };
    let (sx, sy) = model.widths_px(z);
    let p = a.pixel_size;
    outln!(
        "CRLB of the {} model at z = {z} nm (σx {:.1} nm, σy {:.1} nm; x, y, z, photons, background free; {side}×{side} px ROI, emitter at the centre of the central pixel; Poisson + {} e⁻ read noise):",
        model.name(),
        sx * p,
        sy * p,
        a.read_noise
    );
    outln!("  x:           {:.3} nm", v[0].sqrt() * p);
    outln!("  y:           {:.3} nm", v[1].sqrt() * p);
    outln!("  z:           {:.3} nm", v[4].sqrt());
    outln!("  photons:     {:.2} e⁻", v[2].sqrt());
    outln!("  background:  {:.3} e⁻/px", v[3].sqrt());
    Ok(())
}

fn demo(a: DemoArgs) -> Result<()> {
    if !(10..=100_000).contains(&a.frames) {
        bail!("--frames must be 10 to 100000, got {}", a.frames);
    }
    let t0 = std::time::Instant::now();
    // The paper's estimator (eq. 10), as in its §4; `localize` defaults to the MLE.
    let cfg = LocalizeConfig {
        estimator: EstimatorKind::Wls,
        ..LocalizeConfig::default()
    };
    outln!(
        "smlm demo: simulated sCMOS movies (128×128 px, 70 nm pixels, PSF FWHM 230 nm, 49 emitters × {} frames per case),\n\
         localized by weighted least squares (the paper's eq. 10) on the sCMOS maps (corrected) and with the median camera values (uncorrected).\n\
         σ = precision (sd of each emitter's localizations), bias = mean error, CRLB = Cramér–Rao bound of x.\n",
        a.frames
    );
    for (i, (title, cam, scene)) in demo_cases(a.frames, a.seed).into_iter().enumerate() {
        let arms: &[Arm] = if i == 0 {
            &[Arm::Corrected]
        } else {
            &[Arm::Uniform, Arm::Corrected, Arm::Uncorrected]
        };
        let r = run_arms(&cam, &scene, &cfg, arms).map_err(anyhow::Error::msg)?;
        outln!("{}", format_table(&title, &r));
    }
    outln!(
        "What to read: with the maps, precision and bias match the uniform sensor and the CRLB. Without them, a noisy pixel\n\
         broadens the localizations along x (σx/σy > 1) at low background, and a hot pixel pulls them ~20 nm towards itself.\n\
         ({:.1} s)",
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn validate(a: ValidateArgs) -> Result<()> {
    use smlm_validate::Scale;
    let t0 = std::time::Instant::now();
    let scale = if a.quick { Scale::Quick } else { Scale::Full };
    let th = threads(a.threads)?;
    // Fail early on an unwritable output.
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let figs = smlm_validate::run_all(scale, th, &mut |m| eprintln!("{m}"));
    let secs = t0.elapsed().as_secs_f64();
    let header = format!(
        "Run: `smlm validate{} --out {}` ({} threads), {:.0} s on this machine. Single emitters in small simulated ROIs, \
         70 nm pixels and a pixel-integrated Gaussian PSF of FWHM 230 nm unless stated; fitted where the emitter is, so the \
         estimator (not the detector) is measured. Precision = sd of x errors; CRLB at the true parameters; 3 SE margins \
         from the number of fits.",
        if a.quick { " --quick" } else { "" },
        a.out.display(),
        th,
        secs
    );
    smlm_validate::report::write(&a.out, &figs, &header)?;
    let mut failed = 0;
    for f in &figs {
        for c in &f.checks {
            if c.failed() {
                failed += 1;
            }
            let r = match (c.informational, c.passed) {
                (false, true) => "ok",
                (false, false) => "FAIL",
                (true, true) => "info",
                (true, false) => "info: not reproduced;",
            };
            outln!("{} {r} {} — {}", f.id, c.name, c.detail);
        }
    }
    outln!("wrote {} ({:.0} s)", a.out.join("index.md").display(), secs);
    if failed > 0 {
        bail!(
            "{failed} validation checks failed (see {})",
            a.out.join("index.md").display()
        );
    }
    Ok(())
}

fn advise(a: AdviseArgs) -> Result<()> {
    check_numbers(
        &[
            ("--photons", a.photons, f64::MIN_POSITIVE),
            ("--pixel-size", a.pixel_size, f64::MIN_POSITIVE),
            ("--psf-fwhm", a.psf_fwhm, f64::MIN_POSITIVE),
            ("--background", a.background, 0.0),
        ],
        f64::INFINITY,
    )?;
    let cam = smlm_io::load_camera(&a.camera, None)?;
    let cond = smlm_validate::advise::Conditions {
        photons: a.photons,
        background: a.background,
        pixel_size_nm: a.pixel_size,
        psf_sigma_nm: a.psf_fwhm / 2.354_820_045,
    };
    let advice = smlm_validate::advise::advise(&cam, cond, threads(a.threads)?);
    outln!("{advice}");
    Ok(())
}

fn bench(a: BenchArgs) -> Result<()> {
    if let Some(BenchCommand::Soak(s)) = a.command {
        return soak_cmd::soak(s);
    }
    if a.frames == 0 || !(a.density > 0.0) {
        bail!("--frames and --density must be positive");
    }
    let spec = smlm_validate::bench::BenchSpec {
        dir: a.dir,
        frames: a.frames,
        width: a.size.0,
        height: a.size.1,
        per_frame: a.density,
        threads: threads(a.threads)?,
        seed: a.seed,
        multi_emitter: a.multi_emitter,
    };
    let report = smlm_validate::bench::run_bench(&spec, &mut |m| eprintln!("{m}")).map_err(anyhow::Error::msg)?;
    outln!("{report}");
    Ok(())
}
