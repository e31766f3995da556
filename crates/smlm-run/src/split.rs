//! A split view (two spectral channels on one chip): the channels'
//! cameras, the PSF width on channel 1, and `localize --split`, whose fits
//! take both channels of an emitter at once (ratiometric colour).

use crate::camera::camera_region;
use crate::movie::{file_origin, open_movie, pixel_size};
use crate::outputs::{check_output, create_parent};
use crate::{Events, Fwhm, RunSpec};
use anyhow::{bail, Result};
use smlm_core::{FrameSource, SplitLayout};
use smlm_fit::{EstimatorKind, LmConfig};
use smlm_pipeline::split::{SplitCamera, SplitConfig};
use smlm_pipeline::LocalizeConfig;

/// The split cameras of a movie (maps per channel; medians with `uncorrected`).
pub fn split_camera(
    camera: &std::path::Path,
    src: &smlm_io::TiffSource,
    origin: Option<(usize, usize)>,
    uncorrected: bool,
    layout: SplitLayout,
    ev: &mut dyn Events,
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
        ev,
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

/// The PSF σ (nm) of a split view: the given FWHM, or measured on channel
/// 1's isolated spots (`auto`), as `localize` measures a whole frame, and
/// the measurement (to tell the user: a given width far from the measured
/// one is warned about).
pub fn split_width(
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
fn split_config(a: &RunSpec, pixel_size_nm: f64, sigma_nm: f64) -> Result<SplitConfig> {
    Ok(SplitConfig {
        pixel_size_nm,
        psf_sigma_nm: sigma_nm,
        roi_half_size: a
            .roi_half_size
            .unwrap_or_else(|| LocalizeConfig::auto_roi_half_size(sigma_nm / pixel_size_nm)),
        threshold_snr: a.threshold,
        min_distance_px: a.min_distance.unwrap_or(3),
        estimator: a.estimator,
        lm: LmConfig {
            max_iter: a.max_iterations,
            ..LmConfig::default()
        },
        dyes: a.dyes.clone(),
        keep_failed: a.keep_failed,
        threads: crate::config::threads(a.threads)?,
    })
}

/// `localize --split`: the two channels of each emitter fitted jointly
/// (ratiometric colour), the table, its ratio plot and its record.
pub fn localize_split(a: &RunSpec, command: &str, ev: &mut dyn Events) -> Result<()> {
    let (Some(split), Some(reg_path)) = (a.split, a.registration.as_ref()) else {
        bail!("--split needs --registration FILE (from `smlm calibrate split`)");
    };
    if a.channel.is_some() || a.slice.is_some() {
        bail!("--split reads the movie as it is; --channel/--slice are not supported with it");
    }
    check_output(&a.out, &a.movie, &a.camera)?;
    let (pixel_size_nm, pixel_size_from) = pixel_size(a, ev)?;
    let reg = smlm_io::read_split(reg_path)?;
    let layout = split;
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
    // What the run reads, for its record (a rerun checks against it).
    let inputs = crate::inputs::fingerprint(a, &crate::camera::camera_maps_hash(&a.camera)?)?;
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
    let (sc, mode) = split_camera(&a.camera, &src, a.roi_origin, a.uncorrected, layout, ev)?;
    // The options checked before the width is measured (at the given or
    // default width), then again at the width the run uses.
    let mut sigma_nm = a
        .psf_fwhm
        .given_nm()
        .unwrap_or(smlm_pipeline::psf_width::DEFAULT_FWHM_NM)
        / smlm_pipeline::psf_width::FWHM_PER_SIGMA;
    split_config(a, pixel_size_nm, sigma_nm)?.validate()?;
    let width;
    (sigma_nm, width) = split_width(&mut src, &sc, pixel_size_nm, a.psf_fwhm, a.roi_half_size, a.threshold)?;
    crate::checks::report_width(&width, ev);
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
        ev.warning(&w);
    }
    let cfg = split_config(a, pixel_size_nm, sigma_nm)?;
    cfg.validate()?;
    create_parent(&a.out)?;
    let n = src.len();
    ev.begin(n, 0);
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
        |f, l| ev.frames(f, n, l),
    )?;
    ev.end();
    let secs = t0.elapsed().as_secs_f64();
    let checks = smlm_pipeline::RunChecks::new(&s.chi2_per_dof, noise, cfg.estimator == EstimatorKind::Mle);
    smlm_io::write_split_csv(&a.out, &rows)?;
    let png = smlm_validate::split_plots::write(&a.out, &rows, &cfg.dyes)?;
    let record_path = smlm_io::record::sidecar_path(&a.out);
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("command", command)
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
                    .map(|(k, v)| (k.to_string(), crate::checks::figure(k, v)))
                    .collect(),
            ),
        )
        .set("seconds", secs);
    for (k, c) in s.by_dye.iter().enumerate() {
        rec.set(&format!("dye_{k}"), *c);
    }
    rec.set("run", a.absolute().to_value()).set("inputs", inputs);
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
    ev.say(&format!(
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
    ));
    if let Some(w) = checks.cost_warning() {
        ev.warning(&w);
    }
    Ok(())
}
