//! The split-view (ratiometric multi-colour) subcommands: `calibrate split`,
//! `localize --split`, `simulate --split`.

use crate::args::command_line;
use crate::args::*;
use crate::terminal::{bar, outln};
use anyhow::{bail, Context, Result};
use smlm_core::{Affine, FrameSource};
use smlm_fit::{EstimatorKind, LmConfig};
use smlm_io::{SplitFile, StackWriter};
use smlm_pipeline::split::SplitConfig;
use smlm_pipeline::LocalizeConfig;
use smlm_run::movie::{movie_pixel_size, open_movie};
use smlm_run::outputs::{check_output, create_parent};
use smlm_run::split::{split_camera, split_width};
use smlm_run::Stderr;
use std::io::Write as _;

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

pub(super) fn simulate_split(a: &SimulateArgs, split: SplitArg, cam_spec: &smlm_sim::CameraSpec) -> Result<()> {
    use smlm_sim::{SimCamera, SplitScene, SplitSpec};
    if a.psf != PsfArg::Gaussian || a.layout != LayoutArg::Grid {
        bail!("--split simulates the Gaussian PSF on a grid (--psf gaussian, --layout grid)");
    }
    if a.dyes.is_empty() || a.dyes.iter().any(|r| !(0.0..=1.0).contains(r)) {
        bail!("--dyes must be split ratios between 0 and 1, e.g. 0.3,0.7");
    }
    if !(a.channel_scale > 0.5 && a.channel_scale < 2.0 && a.channel_rotation.abs() <= 45.0) {
        bail!("--channel-scale must be in (0.5, 2) and --channel-rotation within ±45°");
    }
    if a.bead_frames == 0 {
        bail!("--bead-frames must be at least 1 (beads.tif is the registration's input)");
    }
    let (w, h) = a.size;
    let layout = split.layout();
    let view = layout.view(w, h).map_err(anyhow::Error::msg)?;
    let to_ch1 = Affine::similarity(
        a.channel_scale,
        a.channel_rotation.to_radians(),
        [a.channel_shift.0, a.channel_shift.1],
    );
    let bg = a.background.0;
    let spec = SplitSpec {
        view,
        to_ch1,
        pixel_size_nm: a.pixel_size,
        sigma_nm: a.psf_fwhm / 2.354_820_045,
        dyes: a.dyes.clone(),
        photons: a.photons,
        background_e: [bg, bg],
        spacing_px: a.spacing,
        margin_px: a.margin,
        on_probability: a.on_probability,
        seed: a.seed.wrapping_add(1),
    };
    let scene = SplitScene::new(spec).map_err(anyhow::Error::msg)?;
    let sensor = SimCamera::new(cam_spec);
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut raw = vec![0u16; w * h];
    let movie = a.out.join("movie.tif");
    let mut wr = StackWriter::create(&movie, w, h, a.frames)?;
    let mut truth = Vec::new();
    let pb = bar(a.frames, "frames");
    for i in 0..a.frames {
        if smlm_core::cancel::requested() {
            bail!("interrupted");
        }
        scene.render(&sensor, i, &mut raw, &mut truth);
        wr.push_u16(&raw)?;
        pb.set_position(i as u64 + 1);
    }
    wr.finish()?;
    pb.finish_and_clear();
    let mut bw = StackWriter::create(&a.out.join("beads.tif"), w, h, a.bead_frames)?;
    for i in 0..a.bead_frames {
        scene.render_beads(&sensor, a.bead_photons, i, &mut raw);
        bw.push_u16(&raw)?;
    }
    bw.finish()?;
    // truth.csv: channel-1 positions, photons in both channels, the dye.
    let tpath = a.out.join("truth.csv");
    let mut f = smlm_io::AtomicFile::create(&tpath)?;
    let mut text = String::from("\"frame\",\"x [nm]\",\"y [nm]\",\"photons\",\"dye\"\n");
    for t in &truth {
        text.push_str(&format!(
            "{},{:.3},{:.3},{:.3},{}\n",
            t.frame + 1,
            t.x_nm,
            t.y_nm,
            t.photons,
            t.dye
        ));
    }
    f.write_all(text.as_bytes()).map_err(|e| f.write_err(e))?;
    f.commit()?;
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("command", command_line())
        .set("simulated", true)
        .set("Pixelsize", a.pixel_size)
        .set("Width", w)
        .set("Height", h)
        .set("Frames", a.frames)
        .set("split", layout.name())
        .set(
            "dyes",
            a.dyes.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(","),
        )
        .set(
            "channel_transform",
            format!(
                "channel 2 -> 1: scale {}, rotation {} deg, shift {},{} px",
                a.channel_scale, a.channel_rotation, a.channel_shift.0, a.channel_shift.1
            ),
        )
        .set("photons", format!("{}:{}", a.photons.0, a.photons.1))
        .set("background_e_per_px", bg)
        .set("seed", a.seed);
    rec.write(&smlm_io::record::sidecar_path(&movie))?;
    rec.write(&smlm_io::record::sidecar_path(&a.out.join("beads.tif")))?;
    let meta = smlm_io::CameraToml {
        gain: a.gain,
        serial: Some(format!("smlm-sim-{}", a.seed)),
        notes: Some("simulated sCMOS sensor: the maps a long dark series and a perfect flat would give".into()),
        ..smlm_io::CameraToml::default()
    };
    smlm_io::write_camera(&a.out.join("camera"), &sensor.measured(), &meta)?;
    outln!(
        "simulated {} frames of {}×{} px split {} ({} emitters on, dyes {}), {} bead frames; wrote {} (movie.tif, beads.tif, truth.csv, camera/)",
        a.frames,
        w,
        h,
        layout.name(),
        truth.len(),
        a.dyes.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(","),
        a.bead_frames,
        a.out.display()
    );
    Ok(())
}
