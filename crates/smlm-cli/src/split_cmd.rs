//! The split-view (ratiometric multi-colour) subcommands: `calibrate split`,
//! `localize --split`, `simulate --split`.

use super::{
    bar, camera_region, check_output, command_line, create_parent, file_origin, movie_pixel_size, open_movie,
    pixel_size,
};
use crate::args::*;
use anyhow::{bail, Context, Result};
use smlm_core::{Affine, FrameSource, SplitLayout};
use smlm_fit::{EstimatorKind, LmConfig};
use smlm_io::{SplitFile, StackWriter};
use smlm_pipeline::split::{SplitCamera, SplitConfig};
use smlm_pipeline::LocalizeConfig;
use std::io::Write as _;

/// The split cameras of a movie (maps per channel; medians with `uncorrected`).
fn split_camera(
    camera: &std::path::Path,
    src: &smlm_io::TiffSource,
    origin: Option<(usize, usize)>,
    uncorrected: bool,
    layout: SplitLayout,
) -> Result<(SplitCamera, &'static str)> {
    let (w, h) = (src.width(), src.height());
    let file = file_origin(src.path());
    let (cam, roi, origin) = camera_region(
        camera,
        (w, h),
        (origin, file),
        uncorrected,
        src.sample_max_adu(),
        "movie",
    )?;
    let sc = SplitCamera::new(&cam, origin.px, layout, (w, h), roi.saturation_adu)?;
    let mode = if uncorrected {
        "uncorrected"
    } else if cam.uniform {
        "uniform camera"
    } else {
        "sCMOS maps"
    };
    Ok((sc, mode))
}

pub(super) fn calibrate_split(a: SplitCalArgs) -> Result<()> {
    let pixel_size = movie_pixel_size(a.pixel_size, &a.beads, "bead movie")?.0;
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
    let (sc, mode) = split_camera(&a.camera, &src, a.roi_origin, false, layout)?;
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
    super::report_width(&width);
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

/// The PSF σ (nm) of a split view: the given FWHM, or measured on channel
/// 1's isolated spots (`auto`), as `localize` measures a whole frame, and
/// the measurement (to tell the user: a given width far from the measured
/// one is warned about).
fn split_width(
    src: &mut smlm_io::TiffSource,
    sc: &SplitCamera,
    pixel_size_nm: f64,
    fwhm: Fwhm,
    roi_half_size: Option<usize>,
    threshold_snr: f64,
) -> Result<(f64, smlm_pipeline::ResolvedWidth)> {
    use smlm_pipeline::psf_width::{ChannelSource, WidthRule, DEFAULT_FWHM_NM, FWHM_PER_SIGMA};
    let start = fwhm.given_nm().unwrap_or(DEFAULT_FWHM_NM) / FWHM_PER_SIGMA;
    let mut one = LocalizeConfig {
        pixel_size_nm,
        psf_sigma_nm: start,
        roi_half_size: roi_half_size.unwrap_or_else(|| LocalizeConfig::auto_roi_half_size(start / pixel_size_nm)),
        threshold_snr,
        threads: 1,
        ..LocalizeConfig::default()
    };
    one.validate()?;
    one.estimator = EstimatorKind::Wls;
    let rule = WidthRule {
        given_fwhm_nm: fwhm.given_nm(),
        roi_given: roi_half_size.is_some(),
        edge_given: None,
    };
    let mut ch1 = ChannelSource::new(src, sc.view, 0);
    let r = rule.resolve(&mut ch1, &sc.cams[0], &one)?;
    Ok((r.cfg.psf_sigma_nm, r))
}

/// The split view's settings from the options, at PSF σ `sigma_nm`.
fn split_config(a: &LocalizeArgs, pixel_size_nm: f64, sigma_nm: f64) -> Result<SplitConfig> {
    Ok(SplitConfig {
        pixel_size_nm,
        psf_sigma_nm: sigma_nm,
        roi_half_size: a
            .roi_half_size
            .unwrap_or_else(|| LocalizeConfig::auto_roi_half_size(sigma_nm / pixel_size_nm)),
        threshold_snr: a.threshold,
        min_distance_px: a.min_distance.unwrap_or(3),
        estimator: a.estimator.into(),
        lm: LmConfig {
            max_iter: a.max_iterations,
            ..LmConfig::default()
        },
        dyes: a.dyes.clone(),
        keep_failed: a.keep_failed,
        threads: super::threads(a.threads)?,
    })
}

pub(super) fn localize_split(a: LocalizeArgs) -> Result<()> {
    let (Some(split), Some(reg_path)) = (a.split, a.registration.as_ref()) else {
        bail!("--split needs --registration FILE (from `smlm calibrate split`)");
    };
    if a.channel.is_some() || a.slice.is_some() {
        bail!("--split reads the movie as it is; --channel/--slice are not supported with it");
    }
    check_output(&a.out, &a.movie, &a.camera)?;
    let (pixel_size_nm, pixel_size_from) = pixel_size(&a)?;
    let reg = smlm_io::read_split(reg_path)?;
    let layout = split.layout();
    if reg.layout != layout {
        bail!(
            "{} registers a {} split, but --split is {}",
            reg_path.display(),
            reg.layout.name(),
            layout.name()
        );
    }
    if (reg.pixel_size_nm - pixel_size_nm).abs() > 1e-6 * pixel_size_nm {
        bail!(
            "{} was measured at {} nm pixels, the movie has {} nm",
            reg_path.display(),
            reg.pixel_size_nm,
            pixel_size_nm
        );
    }
    let mut src = open_movie(&a.movie)?;
    if (src.width(), src.height()) != reg.frame_px {
        bail!(
            "the movie is {}×{} px but {} was measured on {}×{} px frames",
            src.width(),
            src.height(),
            reg_path.display(),
            reg.frame_px.0,
            reg.frame_px.1
        );
    }
    let (sc, mode) = split_camera(&a.camera, &src, a.roi_origin, a.uncorrected, layout)?;
    // The options checked before the width is measured (at the given or
    // default width), then again at the width the run uses.
    let mut sigma_nm = a
        .psf_fwhm
        .given_nm()
        .unwrap_or(smlm_pipeline::psf_width::DEFAULT_FWHM_NM)
        / smlm_pipeline::psf_width::FWHM_PER_SIGMA;
    split_config(&a, pixel_size_nm, sigma_nm)?.validate()?;
    let width;
    (sigma_nm, width) = split_width(&mut src, &sc, pixel_size_nm, a.psf_fwhm, a.roi_half_size, a.threshold)?;
    super::report_width(&width);
    let noise = {
        use smlm_pipeline::psf_width::ChannelSource;
        let mut one = |k: usize| {
            let mut ch = ChannelSource::new(&mut src, sc.view, k);
            smlm_pipeline::noise_ratio(&mut ch, &sc.cams[k], sigma_nm / pixel_size_nm, a.threshold)
        };
        let (n1, n2) = (one(0)?, one(1)?);
        smlm_pipeline::NoiseCheck::pooled(n1, n2)
    };
    let early = smlm_pipeline::RunChecks {
        noise,
        ..Default::default()
    };
    if let Some(w) = early.noise_warning() {
        eprintln!("warning: {w}");
    }
    let cfg = split_config(&a, pixel_size_nm, sigma_nm)?;
    cfg.validate()?;
    create_parent(&a.out)?;
    let n = src.len();
    let pb = bar(n, "frames");
    let t0 = std::time::Instant::now();
    let mut rows = Vec::new();
    let s = smlm_pipeline::split::localize_split(
        &mut src,
        &sc,
        &reg.to_ch1,
        &cfg,
        |l| {
            rows.push(*l);
            Ok(())
        },
        |f, _| pb.set_position(f as u64),
    )?;
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    let checks = smlm_pipeline::RunChecks::new(&s.chi2_per_dof, noise, cfg.estimator == EstimatorKind::Mle);
    smlm_io::write_split_csv(&a.out, &rows)?;
    let png = smlm_validate::split_plots::write(&a.out, &rows, &cfg.dyes)?;
    let record_path = smlm_io::record::sidecar_path(&a.out);
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("command", command_line())
        .set("movie", a.movie.display().to_string())
        .set("registration", reg_path.display().to_string())
        .set("split", layout.name())
        .set("Pixelsize", pixel_size_nm)
        .set("pixel_size_from", pixel_size_from.as_str())
        .set("mode", mode)
        .set("estimator", cfg.estimator.name())
        .set("threads", cfg.threads)
        .set(
            "dyes",
            cfg.dyes.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(","),
        )
        .set("Frames", s.frames)
        .set("localizations", s.localizations)
        .set("written", s.written)
        .set("edge_skipped", s.edge_skipped)
        .set(
            "checks",
            smlm_io::record::Value::Map(
                checks
                    .figures()
                    .into_iter()
                    .map(|(k, v)| (k.to_string(), super::figure(k, v)))
                    .collect(),
            ),
        )
        .set("seconds", secs);
    for (k, c) in s.by_dye.iter().enumerate() {
        rec.set(&format!("dye_{k}"), *c);
    }
    rec.write(&record_path)?;
    let dyes = if cfg.dyes.is_empty() {
        String::new()
    } else {
        let parts: Vec<String> = s
            .by_dye
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, c)| format!("dye {k} ({}): {c}", cfg.dyes[k - 1]))
            .collect();
        format!("; {}, unassigned {}", parts.join(", "), s.by_dye[0])
    };
    eprintln!(
        "localized {} candidates in {} frames ({}, {mode}, {}, joint two-channel fits, {} threads): wrote {}{dyes}; {} near a channel edge not fitted; {}; {:.1} s, {:.0} loc/s; wrote {}, {} and {}",
        s.localizations,
        s.frames,
        layout.name(),
        cfg.estimator.name(),
        cfg.threads,
        s.written,
        s.edge_skipped,
        checks.line(),
        secs,
        s.localizations as f64 / secs.max(1e-9),
        a.out.display(),
        png.display(),
        record_path.display()
    );
    if let Some(w) = checks.cost_warning() {
        eprintln!("warning: {w}");
    }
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
