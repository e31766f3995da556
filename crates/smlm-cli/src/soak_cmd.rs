//! `smlm bench soak`: a long simulated movie (rendered as it is read, never
//! stored) localized end to end into a real table, with resident memory
//! and throughput sampled over the run, so that a leak or a slowdown shows
//! as a slope in DIR/soak.csv and DIR/soak.png.

use crate::args::SoakArgs;
use crate::terminal::outln;
use anyhow::{bail, Context, Result};
use smlm_core::{FrameError, FrameSource};
use smlm_io::{AtomicFile, CameraToml, CsvLocWriter};
use smlm_pipeline::LocalizeConfig;
use smlm_plot::{LinePlot, Series, Style};
use smlm_sim::{CameraSpec, Layout, Psf, Scene, SceneSpec, SimCamera, SimSource};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// One sample of the run, taken when `frame` frames were written.
#[derive(Debug, Clone, Copy)]
struct Sample {
    frame: usize,
    /// Wall-clock seconds since the run started (s).
    seconds: f64,
    /// Resident memory of the process (MB).
    rss_mb: f64,
    /// CPU time of the process, user + system, all threads (s): frames per
    /// CPU second do not depend on how busy the machine's other work keeps
    /// the cores.
    cpu_s: f64,
    /// Of that, the CPU time spent rendering the frames (s): the rest is
    /// the localization's.
    render_cpu_s: f64,
    /// Frames and candidates per second since the previous sample.
    frames_per_s: f64,
    locs_per_s: f64,
    /// Candidates fitted so far.
    localizations: usize,
}

/// CPU time of this process, user + system (s).
fn cpu_s() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

/// CPU time of the calling thread (s).
fn thread_cpu_s() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime only writes the struct it is given.
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) } != 0 {
        return f64::NAN;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// A source that adds the CPU time its reads take (all forks together, ns)
/// to a shared counter: the rendering's share of the run's CPU time.
struct Timed {
    inner: Box<dyn FrameSource>,
    ns: Arc<AtomicU64>,
}

impl Timed {
    fn time<T>(&mut self, f: impl FnOnce(&mut dyn FrameSource) -> T) -> T {
        let t = thread_cpu_s();
        let r = f(&mut *self.inner);
        let ns = ((thread_cpu_s() - t) * 1e9).max(0.0) as u64;
        self.ns.fetch_add(ns, Ordering::Relaxed);
        r
    }
}

impl FrameSource for Timed {
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn width(&self) -> usize {
        self.inner.width()
    }
    fn height(&self) -> usize {
        self.inner.height()
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        self.time(|s| s.read(index, out))
    }
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        self.time(|s| s.read_u16(index, out))
    }
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        Some(Box::new(Timed {
            inner: self.inner.fork()?,
            ns: self.ns.clone(),
        }))
    }
}

/// Resident memory of this process (MB), VmRSS of /proc/self/status.
fn rss_mb() -> f64 {
    smlm_validate::bench::rss_mb().unwrap_or(f64::NAN)
}

pub(super) fn soak(a: SoakArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if a.size < 32 {
        bail!("--size must be at least 32 px, got {}", a.size);
    }
    let n = a.size;
    let density = a.density.unwrap_or(30.0 * (n * n) as f64 / 65536.0);
    if !(density > 0.0 && density.is_finite()) {
        bail!("--density must be a positive number of emitters per frame");
    }
    let every = a.every.unwrap_or((a.frames / 100).max(1));
    if every == 0 {
        bail!("--every must be at least 1 frame");
    }
    let threads = smlm_run::config::threads(a.threads)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create the directory {}", a.out.display()))?;

    // A realistic sensor (read-noise tail, hot pixels, a few dead pixels:
    // blemishes) and emitters that blink at random places every frame.
    let cam_spec = CameraSpec {
        width: n,
        height: n,
        seed: a.seed,
        dead_fraction: 1e-4,
        ..CameraSpec::default()
    };
    let mut sensor = SimCamera::new(&cam_spec);
    let cfg = LocalizeConfig {
        threads,
        ..LocalizeConfig::default()
    };
    let scene = Scene::new(
        SceneSpec {
            frames: a.frames,
            pixel_size_nm: cfg.pixel_size_nm,
            layout: Layout::Random {
                per_frame: density,
                min_distance_px: 8.0,
            },
            psf: Psf::from_fwhm_nm(230.0),
            photons: (500.0, 5000.0),
            background: (10.0, 100.0),
            on_probability: 1.0,
            margin_px: 6.0,
            bad_pixel: None,
            seed: a.seed + 1,
        },
        &mut sensor,
    )
    .map_err(anyhow::Error::msg)?;
    // The maps go through a camera directory, as a user's calibration would.
    let camera_dir = a.out.join("camera");
    smlm_io::write_camera(
        &camera_dir,
        &sensor.measured(),
        &CameraToml {
            gain: cam_spec.gain_e_per_adu,
            ..CameraToml::default()
        },
    )?;
    let cam = smlm_io::load_camera(&camera_dir, Some((n, n)))?;
    let mut roi = cam.for_roi(0, 0, n, n)?;
    roi.saturation_adu = u16::MAX as f32;
    let render_ns = Arc::new(AtomicU64::new(0));
    let mut src = Timed {
        inner: Box::new(SimSource::new(scene, sensor)),
        ns: render_ns.clone(),
    };
    let render_s = || render_ns.load(Ordering::Relaxed) as f64 * 1e-9;
    let table = a.out.join("locs.csv");
    let mut sink = CsvLocWriter::create(&table)?;

    let t0 = Instant::now();
    let mut samples = vec![Sample {
        frame: 0,
        seconds: 0.0,
        rss_mb: rss_mb(),
        cpu_s: cpu_s(),
        render_cpu_s: 0.0,
        frames_per_s: f64::NAN,
        locs_per_s: f64::NAN,
        localizations: 0,
    }];
    let report_every = (a.frames / 10).max(every);
    let s = smlm_pipeline::localize(&mut src, &roi, &cfg, &mut sink, |f, l| {
        if f % every != 0 && f != a.frames {
            return;
        }
        let t = t0.elapsed().as_secs_f64();
        let last = *samples.last().expect("the first sample");
        let dt = (t - last.seconds).max(1e-9);
        let now = Sample {
            frame: f,
            seconds: t,
            rss_mb: rss_mb(),
            cpu_s: cpu_s(),
            render_cpu_s: render_s(),
            frames_per_s: (f - last.frame) as f64 / dt,
            locs_per_s: (l - last.localizations) as f64 / dt,
            localizations: l,
        };
        samples.push(now);
        if f % report_every == 0 {
            eprintln!(
                "soak: {f}/{} frames, RSS {:.1} MB, {:.0} frames/s, {:.0} loc/s",
                a.frames, now.rss_mb, now.frames_per_s, now.locs_per_s
            );
        }
    })?;
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("source", "smlm bench soak (simulated on the fly)")
        .set("camera", camera_dir.display().to_string())
        .set("Pixelsize", cfg.pixel_size_nm)
        .set("Width", n)
        .set("Height", n)
        .set("Frames", s.frames)
        .set("seed", a.seed)
        .set("threads", threads)
        .set("candidates", s.localizations)
        .set("localizations_written", s.written)
        .set("seconds", s.seconds);
    rec.write(&smlm_io::record::sidecar_path(&table))?;

    let csv = a.out.join("soak.csv");
    write_samples(&csv, &samples)?;
    // Blocks of a tenth of the run: memory and throughput relative to the first.
    let block = (a.frames / 10).max(1);
    let at = |f: usize| samples.iter().find(|s| s.frame >= f).copied();
    let reference = at(block).expect("the last frame is sampled");
    let last = *samples.last().expect("samples");
    let max_rss = samples
        .iter()
        .filter(|s| s.frame >= reference.frame)
        .map(|s| s.rss_mb)
        .fold(f64::NAN, f64::max);
    // Throughput of each block from the samples at its ends.
    // (first frame, last frame, frames/s, loc/s, frames per CPU second,
    // frames per CPU second of localization: rendering left out)
    let mut blocks: Vec<(usize, usize, f64, f64, f64, f64)> = Vec::new();
    let mut start = samples[0];
    while start.frame < last.frame {
        let end = at(start.frame + block).unwrap_or(last);
        let dt = (end.seconds - start.seconds).max(1e-9);
        blocks.push((
            start.frame,
            end.frame,
            (end.frame - start.frame) as f64 / dt,
            (end.localizations - start.localizations) as f64 / dt,
            (end.frame - start.frame) as f64 / (end.cpu_s - start.cpu_s).max(1e-9),
            (end.frame - start.frame) as f64
                / ((end.cpu_s - end.render_cpu_s) - (start.cpu_s - start.render_cpu_s)).max(1e-9),
        ));
        start = end;
    }
    let (first_fps, first_lps) = (blocks[0].2, blocks[0].3);
    let ratios: Vec<f64> = blocks[1..].iter().map(|b| b.2 / first_fps).collect();
    let first_cpu = blocks[0].4;
    let cpu_ratios: Vec<f64> = blocks[1..].iter().map(|b| b.4 / first_cpu).collect();
    let first_loc = blocks[0].5;
    let loc_ratios: Vec<f64> = blocks[1..].iter().map(|b| b.5 / first_loc).collect();
    let png = a.out.join("soak.png");
    plot(&png, &samples, &blocks, reference.rss_mb, block)?;

    let table_bytes = std::fs::metadata(&table).map(|m| m.len()).unwrap_or(0);
    outln!(
        "soak: {} frames of {n}×{n} px simulated as they were read (~{density:.0} emitters per frame, 500–5000 photons, background 10–100 e⁻, sCMOS maps with hot, noisy and dead pixels), {threads} threads, {:.1} s",
        s.frames,
        s.seconds
    );
    let dropped = s.dropped_by_reason();
    outln!(
        "table: {} candidates fitted, {} rows written to {} ({:.2} GB){}",
        s.localizations,
        s.written,
        table.display(),
        table_bytes as f64 / 1e9,
        if dropped.is_empty() {
            String::new()
        } else {
            format!(", {} left out ({dropped})", s.localizations - s.written)
        }
    );
    let pct = |x: f64| 100.0 * (x / reference.rss_mb - 1.0);
    outln!(
        "RSS: {:.1} MB at frame {}, {:.1} MB at frame {} ({:+.1} %), max over frames {}..{}: {:.1} MB ({:+.1} %); peak {}",
        reference.rss_mb,
        reference.frame,
        last.rss_mb,
        last.frame,
        pct(last.rss_mb),
        reference.frame,
        last.frame,
        max_rss,
        pct(max_rss),
        smlm_validate::bench::peak_rss_mb().map_or("n/a".into(), |m| format!("{m:.1} MB"))
    );
    outln!(
        "throughput: frames 0..{}: {first_fps:.0} frames/s, {first_lps:.0} loc/s (includes start-up); each later block of {block} frames / the first: {}",
        blocks[0].1,
        ratios.iter().map(|r| format!("{r:.3}")).collect::<Vec<_>>().join(" ")
    );
    outln!(
        "CPU cost: frames 0..{}: {first_cpu:.1} frames per CPU second; each later block / the first: {} (wall-clock rates follow the machine's other load, CPU seconds much less)",
        blocks[0].1,
        cpu_ratios.iter().map(|r| format!("{r:.3}")).collect::<Vec<_>>().join(" ")
    );
    outln!(
        "localization alone (rendering's CPU time, {:.0} % of the run's, left out): frames 0..{}: {first_loc:.1} frames per CPU second; each later block / the first: {}",
        100.0 * last.render_cpu_s / last.cpu_s.max(1e-9),
        blocks[0].1,
        loc_ratios.iter().map(|r| format!("{r:.3}")).collect::<Vec<_>>().join(" ")
    );
    let range = |r: &[f64]| {
        r.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| (a.min(r), b.max(r)))
    };
    if !ratios.is_empty() {
        let (lo, hi) = range(&ratios);
        let (clo, chi) = range(&cpu_ratios);
        let (llo, lhi) = range(&loc_ratios);
        let rss_flat = (pct(max_rss).abs() <= 10.0)
            && samples
                .iter()
                .filter(|s| s.frame >= reference.frame)
                .all(|s| pct(s.rss_mb).abs() <= 10.0);
        outln!(
            "RSS within 10 % of frame {}'s over the rest of the run: {}; throughput ratios {lo:.3}..{hi:.3}, within 10 %: {}; per CPU second {clo:.3}..{chi:.3}, within 10 %: {}; localization alone {llo:.3}..{lhi:.3}, within 10 %: {}",
            reference.frame,
            if rss_flat { "yes" } else { "no" },
            if lo >= 0.9 && hi <= 1.1 { "yes" } else { "no" },
            if clo >= 0.9 && chi <= 1.1 { "yes" } else { "no" },
            if llo >= 0.9 && lhi <= 1.1 { "yes" } else { "no" }
        );
    }
    outln!("wrote {}, {} and {}", csv.display(), png.display(), table.display());
    Ok(())
}

/// The samples as CSV (one row per sample), written atomically.
fn write_samples(path: &Path, samples: &[Sample]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    let mut body = String::from("frame,seconds,cpu_s,render_cpu_s,rss_mb,frames_per_s,locs_per_s,localizations\n");
    for s in samples {
        body.push_str(&format!(
            "{},{:.3},{:.3},{:.3},{:.2},{:.1},{:.1},{}\n",
            s.frame, s.seconds, s.cpu_s, s.render_cpu_s, s.rss_mb, s.frames_per_s, s.locs_per_s, s.localizations
        ));
    }
    f.write_all(body.as_bytes()).map_err(|e| f.write_err(e))?;
    f.commit()?;
    Ok(())
}

/// RSS and throughput against frame, each relative to its value over the
/// first block, with the ±10 % band.
fn plot(
    path: &Path,
    samples: &[Sample],
    blocks: &[(usize, usize, f64, f64, f64, f64)],
    rss_ref: f64,
    block: usize,
) -> Result<()> {
    let first = blocks[0].2;
    let rss: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.frame > 0)
        .map(|s| (s.frame as f64, s.rss_mb / rss_ref))
        .collect();
    // Each sample's rate over the preceding block (frames arrive in batches:
    // a rate over one short interval is mostly the batching).
    let fps: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.frame > 0)
        .map(|s| {
            let from = samples
                .iter()
                .rev()
                .find(|b| b.frame + block <= s.frame)
                .unwrap_or(&samples[0]);
            let rate = (s.frame - from.frame) as f64 / (s.seconds - from.seconds).max(1e-9);
            (s.frame as f64, rate / first)
        })
        .collect();
    let per_block: Vec<(f64, f64)> = blocks.iter().map(|b| (0.5 * (b.0 + b.1) as f64, b.2 / first)).collect();
    let per_cpu: Vec<(f64, f64)> = blocks
        .iter()
        .map(|b| (0.5 * (b.0 + b.1) as f64, b.4 / blocks[0].4))
        .collect();
    let per_loc: Vec<(f64, f64)> = blocks
        .iter()
        .map(|b| (0.5 * (b.0 + b.1) as f64, b.5 / blocks[0].5))
        .collect();
    let end = samples.last().map_or(1.0, |s| s.frame as f64);
    let band = |y: f64| vec![(block as f64, y), (end, y)];
    let plot = LinePlot {
        title: "soak: resident memory and throughput over the run".into(),
        x_label: "frame".into(),
        y_label: format!("relative to frames 0..{block} (RSS: at frame {block})"),
        series: vec![
            Series::new("RSS", rss, Style::Line).with_color(0),
            Series::new("frames/s over the preceding block", fps, Style::Line).with_color(1),
            Series::new("frames/s per block", per_block, Style::Points).with_color(2),
            Series::new("frames per CPU second per block", per_cpu, Style::LinePoints).with_color(4),
            Series::new("… of localization (rendering left out)", per_loc, Style::LinePoints).with_color(5),
            Series::new("±10 %", band(1.1), Style::Dashed).with_color(3),
            Series::new("", band(0.9), Style::Dashed).with_color(3),
        ],
        ..LinePlot::default()
    };
    plot.render_png(path, 1000, 600)
        .map_err(|e| anyhow::anyhow!(e.to_string()))
}
