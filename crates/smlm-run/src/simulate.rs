//! `smlm simulate` as a library call: an sCMOS movie with its truth and
//! camera directory (2-D or 3-D, a bead z-stack too, or a split view) of a
//! [`SimSpec`].

use crate::config::{astig_model, psf3d_model};
use crate::events::Events;
pub use crate::sim_spec::{SimLayout, SimPsf, SimSpec};
use anyhow::{bail, Context, Result};
use smlm_io::{CameraToml, StackWriter};

/// The calibration of a 3-D simulation, written into OUT/psf.toml: the
/// user's (--psf-file) or a typical cylindrical-lens one at --pixel-size.
fn sim_psf_file(a: &SimSpec) -> Result<std::path::PathBuf> {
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
fn pupil_psf(a: &SimSpec) -> Result<smlm_sim::PupilPsf> {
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
fn write_bead_stack(
    a: &SimSpec,
    sensor: &smlm_sim::SimCamera,
    command: &str,
    events: &mut dyn Events,
) -> Result<usize> {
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
    events.begin(planes, 0);
    for k in 0..planes {
        if smlm_core::cancel::requested() {
            bail!("interrupted");
        }
        stack
            .render_frame(&psf, sensor, k, &mut buf)
            .map_err(anyhow::Error::msg)?;
        wr.push_u16(&buf)?;
        events.frames(k + 1, planes, 0);
    }
    wr.finish()?;
    events.end();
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
        .set("command", command)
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

/// Simulates `a` into its directory; `command` is recorded as what made it.
/// Returns the lines that say what was written.
pub fn simulate(a: &SimSpec, command: &str, events: &mut dyn Events) -> Result<Vec<String>> {
    use smlm_sim::{BadPixel, CameraSpec, Layout, Psf, Scene, SceneSpec, SimCamera};
    if !(a.gain > 0.0 && a.gain.is_finite()) {
        bail!("--gain must be a positive number of e⁻ per ADU, got {}", a.gain);
    }
    if a.psf_fwhm.is_nan() || a.psf_fwhm <= 0.0 {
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
        return crate::simulate_split::simulate_split(a, split, &cam_spec, command, events);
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
            SimLayout::Grid => Layout::Grid { spacing_px: a.spacing },
            SimLayout::Random => Layout::Random {
                per_frame: a.density,
                min_distance_px: a.min_distance,
            },
        },
        psf: match a.psf {
            SimPsf::Gaussian => Psf::from_fwhm_nm(a.psf_fwhm),
            SimPsf::Scalar => {
                if !(a.na > 0.0 && a.na < 1.518 && a.wavelength > 0.0 && a.wavelength.is_finite()) {
                    bail!(
                        "--na must be in (0, 1.518) and --wavelength positive, got {} and {}",
                        a.na,
                        a.wavelength
                    );
                }
                Psf::Scalar(std::sync::Arc::new(smlm_sim::ScalarPsf::new(a.na, a.wavelength, 1.518)))
            }
            SimPsf::Astigmatic => {
                let m = astig_model(&sim_psf_file(a)?, a.pixel_size)?;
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
            SimPsf::Pupil => Psf::Pupil {
                psf: std::sync::Arc::new(pupil_psf(a)?),
                z_nm: a.z_range,
            },
            SimPsf::Spline => {
                let Some(f) = &a.psf_file else {
                    bail!(
                        "--psf spline needs --psf-file FILE (a calibration with a spline, from `smlm calibrate psf`)"
                    );
                };
                let model = psf3d_model(f, a.pixel_size, Some(crate::Model3d::Spline))?;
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
    events.begin(a.frames, 0);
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
        events.frames(i + 1, a.frames, 0);
    }
    wr.finish()?;
    events.end();
    smlm_io::write_truth_csv(&a.out.join("truth.csv"), &truth)?;
    // The movie's record: localize takes its pixel size from it.
    let mut rec = a.movie_record(command);
    rec.set(
        "psf",
        match a.psf {
            SimPsf::Gaussian => format!("gaussian, FWHM {} nm", a.psf_fwhm),
            SimPsf::Scalar => format!("scalar, NA {}, wavelength {} nm", a.na, a.wavelength),
            SimPsf::Astigmatic => format!(
                "astigmatic, {} (z {}:{} nm)",
                a.out.join("psf.toml").display(),
                a.z_range.0,
                a.z_range.1
            ),
            SimPsf::Pupil => format!(
                "pupil, NA {}, wavelength {} nm, astigmatism {} nm rms (z {}:{} nm)",
                a.na, a.wavelength, a.astigmatism, a.z_range.0, a.z_range.1
            ),
            SimPsf::Spline => format!(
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
    let mut lines = Vec::new();
    if a.beads > 0 {
        let n = write_bead_stack(a, &sensor, command, events)?;
        lines.push(format!(
            "bead stack: {n} planes of {} beads ({} in close pairs), z {}:{} nm in {} nm steps; wrote beads.tif, beads.csv",
            a.beads + 2 * a.bead_pairs,
            2 * a.bead_pairs,
            a.bead_z_range.0,
            a.bead_z_range.1,
            a.bead_z_step
        ));
    }
    lines.push(format!(
        "simulated {} frames of {}×{} px, {} emitters on, {} nm pixels; wrote {} (movie.tif, truth.csv, camera/{}{}{})",
        a.frames,
        w,
        h,
        truth.len(),
        a.pixel_size,
        a.out.display(),
        if a.dark_frames > 0 { ", dark.tif" } else { "" },
        if a.flat_frames > 0 { ", flat.tif" } else { "" },
        if matches!(a.psf, SimPsf::Astigmatic | SimPsf::Spline) {
            ", psf.toml"
        } else {
            ""
        }
    ));
    Ok(lines)
}
