//! `smlm localize` as a library call: one run of a [`RunSpec`] from its
//! files to its table and record.

use crate::camera::{camera_maps_hash, camera_region};
use crate::checks::{check_noise, report_width};
use crate::config::localize_config;
use crate::movie::{check_offset_level, file_origin, open_movie, pixel_size, select_pages};
use crate::outputs::{check_output, create_parent};
use crate::partial::{self, Checkpointer, Live};
use crate::record::run_record;
use crate::{Events, RunSpec};
use anyhow::{bail, Context, Result};
use smlm_core::FrameSource;
use smlm_fit::EstimatorKind;
use smlm_io::{Checkpoint, PartialPaths, PartialTable, PicassoMeta, TableColumns, TableWriter};

/// Runs `a` (the whole of `smlm localize`): checks its inputs and output,
/// resolves the pixel size, the camera region and the PSF width, resumes
/// or starts the partial table, localizes (live with `follow`), writes the
/// table and its record (`command`: the command line it records), and
/// tells `ev` what it does.
pub fn localize(a: &RunSpec, command: &str, ev: &mut dyn Events) -> Result<()> {
    if a.split.is_some() {
        return crate::split::localize_split(a, command, ev);
    }
    check_output(&a.out, &a.movie, &a.camera)?;
    if a.follow && !(a.idle > 0.0 && a.idle.is_finite()) {
        bail!("--idle must be a positive number of seconds, got {}", a.idle);
    }
    let paths = PartialPaths::of(&a.out);
    if let (Some(p), false) = (PartialPaths::existing(&a.out), a.resume) {
        bail!(
            "{} is left from an interrupted run of --out {}: continue it with --resume (and the same options), or delete {} and {} to start again",
            p.display(),
            a.out.display(),
            paths.table.display(),
            paths.sidecar.display()
        );
    }
    // A live movie may not exist yet: wait for its first frame.
    let live_tiff = if a.follow {
        Some(partial::open_growing(&a.movie, a.idle)?)
    } else {
        None
    };
    let (pixel_size_nm, pixel_size_from) = pixel_size(a, ev)?;
    let cfg = localize_config(a, pixel_size_nm)?;
    let tiff = match live_tiff {
        Some(t) => t,
        None => open_movie(&a.movie)?,
    };
    let saturation_default = tiff.sample_max_adu();
    let is_float = tiff.is_float();
    let m = tiff.metadata();
    let (c, z) = (m.size_c.unwrap_or(1), m.size_z.unwrap_or(1));
    if tiff.hyperstack().is_none() && c * z > 1 {
        ev.warning(&format!(
            "the OME-XML of {} announces {c} channels × {z} planes ({}): smlm reads its {} pages as frames in file order; save one channel and plane on its own first",
            a.movie.display(),
            m.dimension_order.as_deref().unwrap_or("order not given"),
            tiff.len()
        ));
    }
    let (mut src, live) = if a.follow {
        if tiff.hyperstack().is_some() || a.channel.is_some() || a.slice.is_some() {
            bail!("--follow reads a movie of one channel and slice (no --channel/--slice, not an ImageJ hyperstack)");
        }
        let Some(view) = tiff.fork() else {
            bail!("cannot open {} again to read it", a.movie.display());
        };
        (view, Some(tiff))
    } else {
        (select_pages(tiff, a)?, None)
    };
    let (w, h, n) = (src.width(), src.height(), src.len());
    if n == 0 {
        bail!("{} has no frames in the chosen channel/slice", a.movie.display());
    }
    // The maps are read once, here: the record names the maps the run used
    // (their hash as read), even if the files are replaced during the run.
    let maps_hash = camera_maps_hash(&a.camera)?;
    // What the run reads, for its record (a rerun checks against it).
    let mut inputs = crate::inputs::fingerprint(a, &maps_hash)?;
    let (cam, roi, origin) = camera_region(
        &a.camera,
        (w, h),
        (a.roi_origin, file_origin(&a.movie)),
        a.uncorrected,
        saturation_default,
        "movie",
        ev,
    )?;
    if camera_maps_hash(&a.camera)? != maps_hash {
        bail!(
            "the camera maps in {} changed while they were read; run again once they are complete",
            a.camera.display()
        );
    }
    if is_float {
        check_offset_level(&mut *src, &roi, &a.movie, ev)?;
    }
    // Create the output first: an unwritable path fails before any work.
    create_parent(&a.out)?;
    let cols = TableColumns {
        three_d: cfg.psf3d.is_some(),
        group_size: cfg.multi.is_some(),
        merged: false,
    };
    // The output's format can be written (e.g. Parquet needs the feature):
    // found out now, not after the run.
    drop(TableWriter::create(
        &a.out,
        cols,
        Some(PicassoMeta {
            width_px: w as u64,
            height_px: h as u64,
            frames: n as u64,
            pixel_size_nm,
        }),
    )?);
    let identity = partial::identity(
        a,
        &cfg,
        &roi,
        origin.px,
        &maps_hash,
        &partial::frame_hash(&mut *src, 0)?,
    )?;
    // The partial run to go on with, checked against this one.
    let resumed = match (a.resume, paths.sidecar.exists()) {
        (true, true) => {
            let c = Checkpoint::read(&paths.sidecar)?;
            if let Some((what, was, now)) = c.differs(&identity) {
                bail!(
                    "--resume: {what} is {was} in the partial run of {} but {now} now: give the same options, or delete {} and {} to start again",
                    a.out.display(),
                    paths.table.display(),
                    paths.sidecar.display()
                );
            }
            // (A growing file only gains frames: one with fewer than were
            // localized, live or not, was cut or replaced.)
            if c.frames_done as usize > n {
                bail!(
                    "--resume: the partial run of {} has {} frames complete but {} has {n}: not the same movie",
                    a.out.display(),
                    c.frames_done,
                    a.movie.display()
                );
            }
            Some(c)
        }
        (true, false) => {
            ev.note(&format!(
                "--resume: no checkpoint of a partial run of {} ({} is missing): starting from frame 1",
                a.out.display(),
                paths.sidecar.display()
            ));
            None
        }
        (false, _) => None,
    };
    let before = match &resumed {
        Some(c) => partial::summary_of(c, &paths.sidecar)?,
        None => smlm_pipeline::Summary::default(),
    };
    // The PSF's width (2-D) and the edge fits' σ: from the partial run, or
    // measured on isolated spots of every 4th of the first 256 frames (a
    // live run: once they are in), the width unless --psf-fwhm gives it,
    // edge σ unless --edge-sigma does.
    // Options that cannot run on this movie fail before any work.
    if !a.follow {
        smlm_pipeline::check_movie(&cfg, &roi, w, h, n)?;
    }
    let edge_applies = cfg.fixes_edge_sigma();
    let rule = crate::frames::width_rule(a);
    let mut cfg = cfg;
    let mut width: Option<smlm_pipeline::ResolvedWidth> = None;
    let edge: Option<Option<f64>> = match &resumed {
        Some(c) => {
            if let Some(s) = c.psf_sigma_px() {
                cfg = smlm_pipeline::psf_width::at_sigma(&cfg, s, rule.roi_given);
            }
            smlm_pipeline::psf_width::confirm_width(&mut cfg, partial::measurement_of(c));
            // The record of a resumed run says what the partial run measured.
            width = partial::measurement_of(c).map(|m| smlm_pipeline::ResolvedWidth {
                cfg: cfg.clone(),
                measured: Some(m),
                from_measurement: rule.given_fwhm_nm.is_none(),
                edge_sigma_px: c.edge_sigma_px(),
                warnings: Vec::new(),
                notes: Vec::new(),
            });
            Some(c.edge_sigma_px())
        }
        None if cfg.psf3d.is_some() => Some(None),
        None if a.follow => None,
        None => {
            let r = rule.resolve(&mut *src, &roi, &cfg)?;
            report_width(&r, ev);
            cfg = r.cfg.clone();
            let e = rule.edge(&r, edge_applies);
            width = Some(r);
            Some(e)
        }
    };
    // The camera model against the movie's background noise (a live run:
    // once its first frames are in).
    let mut noise = if a.follow {
        None
    } else {
        check_noise(&mut *src, &roi, &cfg, ev)?
    };
    let mut sink = match &resumed {
        Some(c) => PartialTable::resume(&a.out, cols, c)?,
        None => PartialTable::create(&a.out, cols)?,
    };
    let mut ck = Checkpointer::new(paths.sidecar.clone(), identity, edge.flatten(), before);
    ck.psf_sigma = match (&resumed, &width) {
        (Some(c), _) => c.psf_sigma_px(),
        (None, w) => w.as_ref().and_then(|w| w.measured_sigma_px()),
    };
    ck.measured = width.as_ref().and_then(|w| w.measured);
    if edge.is_some() {
        ck.save(&mut sink, &before)?;
    }
    if let Some(c) = &resumed {
        ev.say(&format!(
            "resuming {} at frame {} ({} rows kept)",
            a.out.display(),
            c.frames_done + 1,
            c.rows
        ));
    }
    ev.begin(n, before.frames);
    let t0 = std::time::Instant::now();
    let run = match live {
        Some(tiff) => {
            let mut l = Live {
                tiff,
                roi: &roi,
                cfg: cfg.clone(),
                rule,
                width: None,
                edge,
                edge_applies,
                noise: None,
                idle_s: a.idle,
            };
            let r = partial::follow(&mut l, before, &mut sink, &mut ck, ev);
            cfg = l.cfg;
            noise = l.noise.flatten();
            if l.width.is_some() {
                width = l.width;
            }
            r
        }
        None => {
            let span = smlm_pipeline::Span {
                before,
                end: n,
                edge_sigma: edge,
            };
            smlm_pipeline::localize_span(
                &mut src,
                &roi,
                &cfg,
                span,
                &mut sink,
                |f, l| ev.frames(f, n, l),
                |k, s| ck.on_frame(k, s),
            )
            .map(|s| (s, n, 0.0))
            .map_err(anyhow::Error::from)
        }
    };
    ev.end();
    let (mut s, n, lag_s) = match run {
        Ok(r) => r,
        Err(e) => return Err(partial::stopped(e, &mut ck, &mut sink, &a.out)),
    };
    s.seconds = t0.elapsed().as_secs_f64();
    s.edge_sigma_px = ck.edge;
    // The final table from the partial one, then the checkpoint goes.
    let meta = PicassoMeta {
        width_px: w as u64,
        height_px: h as u64,
        frames: n as u64,
        pixel_size_nm,
    };
    sink.complete(&a.out, Some(meta))?;
    std::fs::remove_file(&paths.sidecar).with_context(|| format!("cannot remove {}", paths.sidecar.display()))?;
    let mode = if a.uncorrected {
        "uncorrected"
    } else if cam.uniform {
        "uniform camera"
    } else {
        "sCMOS maps"
    };
    let record_path = smlm_io::record::sidecar_path(&a.out);
    let checks = smlm_pipeline::RunChecks::new(&s.chi2_per_dof, noise, cfg.estimator == EstimatorKind::Mle);
    let mut record = run_record(
        a,
        command,
        &cfg,
        (
            width.as_ref(),
            resumed.as_ref().and_then(|c| c.psf_sigma_px()).is_some(),
        ),
        (&pixel_size_from, &origin),
        (mode, cam.unusable_px, &maps_hash),
        &roi,
        (w, h, n),
        (&s, &checks),
    )?;
    if let Some(c) = &resumed {
        record.set("resumed_at_frame", c.frames_done + 1);
    }
    if a.follow {
        record.set("live_end_s_after_last_frame_seen", lag_s);
    }
    if a.follow {
        crate::inputs::movie_now(&mut inputs, &a.movie);
    }
    record.set("run", a.absolute().to_value()).set("inputs", inputs);
    record.write(&record_path)?;
    let dropped = s.localizations - s.converged;
    let done_here = s.frames - before.frames;
    ev.say(&format!(
        "localized {} candidates in {} frames ({mode}, {}, {} background, {} threads): wrote {} fits{}{}; {}; {:.1} s, {:.0} frames/s, {:.0} loc/s{}; wrote {} and {}",
        s.localizations,
        s.frames,
        cfg.estimator.name(),
        cfg.background.name(),
        cfg.threads,
        s.written,
        match s.count(smlm_core::LocStatus::Saturated) {
            0 => String::new(),
            k => format!(" ({k} with saturated pixels, censored)"),
        },
        match (dropped, cfg.keep_failed) {
            (0, _) => String::new(),
            (_, false) => format!(", left out {dropped} untrusted ({}; --keep-failed writes them)", s.dropped_by_reason()),
            (_, true) => format!(", {dropped} of them flagged ({})", s.dropped_by_reason()),
        },
        checks.line(),
        s.seconds,
        done_here as f64 / s.seconds.max(1e-9),
        (s.localizations - before.localizations) as f64 / s.seconds.max(1e-9),
        match (&resumed, a.follow) {
            (Some(c), _) => format!(" (resumed at frame {})", c.frames_done + 1),
            (None, true) => format!(" (live: ended {lag_s:.2} s after the last frame came in)"),
            (None, false) => String::new(),
        },
        a.out.display(),
        record_path.display()
    ));
    if let Some(w) = checks.cost_warning() {
        ev.warning(&w);
    }
    Ok(())
}
