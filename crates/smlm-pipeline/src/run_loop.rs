//! Streaming, parallel localization: `threads` workers each take the next
//! frame from the source (under a lock), decode it into their own buffer,
//! correct it (eq. 3), estimate its noise (eq. 9), detect and fit; the calling
//! thread pushes results into the sink in frame order. The result queue is
//! bounded, so memory stays flat for any movie length.

use crate::config::BackgroundMode;
use crate::config::LocalizeConfig;
use crate::edge_sigma::edge_sigma_px;
use crate::error::PipelineError;
use crate::frame_worker::FrameWorker;
use crate::streamed::Frame;
use crate::summary::StageTimes;
use crate::summary::Summary;
use crossbeam_channel::bounded;
use smlm_core::{CameraRoi, FrameError, FrameSource, LocSink, Localization};
use std::collections::BTreeMap;

/// Memory the system can give (bytes), where it says (Linux: MemAvailable).
pub(crate) fn available_memory_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// Frames a worker takes at a time with a temporal background: its window
/// slides within a block and is refilled (2F frames read again) at the next.
pub(crate) const TEMPORAL_BLOCK: usize = 256;

/// A worker's temporal background: the sliding window and the background of
/// the frame it is at.
pub(crate) struct Temporal {
    pub(crate) median: crate::background::TemporalMedian,
    pub(crate) half: usize,
    pub(crate) med: Vec<f32>,
    pub(crate) bg_e: Vec<f32>,
    pub(crate) bg_var_e2: Vec<f32>,
}

impl Temporal {
    fn new(npx: usize, half: usize) -> Self {
        Temporal {
            median: crate::background::TemporalMedian::new(npx, half),
            half,
            med: vec![0.0; npx],
            bg_e: vec![0.0; npx],
            bg_var_e2: vec![0.0; npx],
        }
    }

    /// Moves the window to frame `i` of an `n`-frame movie and computes
    /// its background; a read error names its frame.
    fn prepare<F: FrameSource + ?Sized>(
        &mut self,
        cam: &CameraRoi,
        src: &mut F,
        i: usize,
        n: usize,
    ) -> Result<(), (usize, FrameError)> {
        let (lo, hi) = (i.saturating_sub(self.half), (i + self.half + 1).min(n));
        self.median
            .move_to(lo, hi, |k, buf| src.read(k, buf).map_err(|e| (k, e)))?;
        self.median.median_into(&mut self.med);
        crate::background::background_e(cam, &self.med, self.median.len(), &mut self.bg_e, &mut self.bg_var_e2);
        Ok(())
    }
}

/// A worker sends its finished tables once it holds this many frames, or
/// this many localizations.
pub(crate) const OUTBOX_FRAMES: usize = 16;

pub(crate) const OUTBOX_LOCS: usize = 4096;

/// Gets frame `i` of `src`: uint16 movies as their own counts, lent from
/// the memory map where they lie as one run, else copied into `buf16`;
/// others as floats into `buf`.
pub(crate) fn acquire<F: FrameSource + ?Sized>(
    src: &mut F,
    i: usize,
    (w, h): (usize, usize),
    buf16: &mut Vec<u16>,
    buf: &mut Vec<f32>,
) -> Result<Frame, smlm_core::FrameError> {
    if let Some(m) = src.map_u16(i)? {
        return Ok(Frame::Mapped(m));
    }
    buf16.resize(w * h, 0);
    if src.read_u16(i, buf16)? {
        return Ok(Frame::U16);
    }
    buf.resize(w * h, 0.0);
    src.read(i, buf)?;
    Ok(Frame::F32)
}

/// Localizes every frame of `source` with the camera terms `cam` (which
/// must match the frame size) and pushes the results, in frame order, into
/// `sink`. `progress(frames_done, localizations)` is called from this thread.
pub fn localize<S, K>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    sink: &mut K,
    progress: impl FnMut(usize, usize),
) -> Result<Summary, PipelineError>
where
    S: FrameSource,
    K: LocSink,
    K::Error: std::fmt::Display,
{
    localize_with_edge_sigma(source, cam, cfg, None, sink, progress)
}

/// [`localize`] with the PSF width for edge fits given (`Some(σ px)`, or
/// `Some(None)`: σ free there) instead of measured on this source: a movie
/// localized in pieces (the Python package's Dask chunks) measures it once
/// on the whole movie ([`edge_sigma_px`]), so every piece fits its edges
/// as one run over the whole movie would.
pub fn localize_with_edge_sigma<S, K>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    edge_sigma: Option<Option<f64>>,
    sink: &mut K,
    progress: impl FnMut(usize, usize),
) -> Result<Summary, PipelineError>
where
    S: FrameSource,
    K: LocSink,
    K::Error: std::fmt::Display,
{
    let span = Span {
        end: source.len(),
        edge_sigma,
        ..Span::default()
    };
    localize_span(source, cam, cfg, span, sink, progress, |_, _| Ok(()))
}

/// Which frames a run localizes, and what an earlier part of it did: a
/// resumed run starts at `before.frames`, a live one (a movie still being
/// written) localizes the frames in so far, piece by piece.
#[derive(Debug, Clone, Copy, Default)]
pub struct Span {
    /// The run so far (its counts carry on; `frames` is where this part
    /// starts). Default: nothing done, start at frame 0.
    pub before: Summary,
    /// One past the last frame to localize (≤ the source's length; with a
    /// temporal background, frames up to `end + half_window` must be in the
    /// source, or `end` must be its length, for the window to be the
    /// finished movie's).
    pub end: usize,
    /// σ (px) for edge fits, as in [`localize_with_edge_sigma`] (None: measured here).
    pub edge_sigma: Option<Option<f64>>,
}

/// Whether `cfg` can run on a movie of `n` frames of `w`×`h` px with the
/// camera region `cam` (checked before any work, e.g. before the PSF width
/// is measured, so that a bad option is one error and nothing else).
pub fn check_movie(cfg: &LocalizeConfig, cam: &CameraRoi, w: usize, h: usize, n: usize) -> Result<(), PipelineError> {
    if cam.width != w || cam.height != h {
        return Err(PipelineError::Config(format!(
            "camera region is {}×{} px but the movie is {w}×{h} px",
            cam.width, cam.height
        )));
    }
    if let BackgroundMode::Temporal { half_window } = cfg.background {
        let window = 2 * half_window + 1;
        if n < window {
            return Err(PipelineError::Config(format!(
                "a temporal background over ±{half_window} frames needs at least {window} frames, but the movie has {n}: choose temporal:F with 2F + 1 ≤ {n}, or another background"
            )));
        }
        // Each worker holds its window's frames and their sorted values.
        let bytes = 2.0 * window as f64 * (w * h) as f64 * 4.0 * cfg.threads.max(1) as f64;
        if let Some(avail) = available_memory_bytes() {
            if bytes > 0.8 * avail {
                return Err(PipelineError::Config(format!(
                    "a temporal background over ±{half_window} frames of {w}×{h} px needs {:.1} GB with {} threads but {:.1} GB are available: use a smaller window or fewer --threads",
                    bytes / 1e9,
                    cfg.threads,
                    avail / 1e9
                )));
            }
        }
    }
    Ok(())
}

/// Localizes frames `span.before.frames..span.end` of `source` (rows carry
/// the source's own frame numbers) into `sink`, in frame order;
/// `after_frame(sink, summary)` is called after each frame's rows are in
/// the sink with the run's counts so far (a resumable run checkpoints
/// there; its error stops the run). The result is the whole run's
/// summary (`before`'s counts plus this part's). Every frame's table is
/// the one a run over the whole source gives: fits do not depend on which
/// worker, block or part a frame falls in.
pub fn localize_span<S, K>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
    span: Span,
    sink: &mut K,
    mut progress: impl FnMut(usize, usize),
    mut after_frame: impl FnMut(&mut K, &Summary) -> Result<(), String>,
) -> Result<Summary, PipelineError>
where
    S: FrameSource,
    K: LocSink,
    K::Error: std::fmt::Display,
{
    cfg.validate()?;
    let (w, h, n) = (source.width(), source.height(), source.len());
    let (start, end) = (span.before.frames, span.end);
    if start > end || end > n {
        return Err(PipelineError::Config(format!(
            "frames {}..{end} asked of a movie of {n} frames (internal error)",
            start + 1
        )));
    }
    let edge_sigma = span.edge_sigma;
    check_movie(cfg, cam, w, h, n)?;
    let t0 = std::time::Instant::now();
    // Edge fits need the PSF's width: measured first, on a few frames, for
    // the constant-background model (the others keep σ free at the edges).
    let edge_sigma = if cfg.fixes_edge_sigma() {
        match edge_sigma {
            Some(given) => given,
            None => edge_sigma_px(source, cam, cfg)?,
        }
    } else {
        None
    };
    let workers = cfg.threads.max(1);
    // Tables travel in batches of frames: one message per frame woke the
    // writer (and spun in the channel) ~10⁴ times a second on small frames.
    let (res_tx, res_rx) = bounded::<Vec<(usize, Vec<Localization>)>>(2 * workers + 2);
    // Each worker takes the next frame index and decodes that frame itself,
    // so a frame is corrected and filtered on the core that just wrote it
    // (cache-warm), and no thread sits between source and workers. Workers
    // read through their own fork of the source where it gives one (its own
    // decoder: compressed frames decode in parallel), else share it.
    let mut forks: Vec<Option<Box<dyn FrameSource>>> = (1..workers).map(|_| source.fork()).collect();
    forks.push(None); // the last worker reads the source itself
    let shared = std::sync::Mutex::new(source);
    let next_frame = std::sync::atomic::AtomicUsize::new(start);
    let temporal_half = match cfg.background {
        BackgroundMode::Temporal { half_window } => Some(half_window),
        _ => None,
    };
    let mut summary = Summary {
        seconds: 0.0,
        stages: StageTimes::default(),
        ..span.before
    };
    let mut first_error: Option<PipelineError> = None;
    std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for mut own in forks {
            let res_tx = res_tx.clone();
            let (shared, next_frame) = (&shared, &next_frame);
            let cfg = cfg.clone();
            handles.push(scope.spawn(move || -> (StageTimes, Option<PipelineError>) {
                let mut worker = FrameWorker::new(cam, cfg);
                worker.set_edge_sigma(edge_sigma);
                // Sized on first use: a memory-mapped uint16 movie needs neither.
                let mut buf = Vec::new();
                let mut buf16 = Vec::new();
                let mut read = 0.0;
                let mut failure = None;
                let (mut outbox, mut outbox_locs) = (Vec::new(), 0);
                // A temporal background slides over consecutive frames, so
                // workers take blocks of frames; otherwise one at a time.
                let mut temporal = temporal_half.map(|half| Temporal::new(w * h, half));
                let block = if temporal.is_some() { TEMPORAL_BLOCK } else { 1 };
                let (mut i, mut block_end) = (0usize, 0usize);
                loop {
                    if smlm_core::cancel::requested() {
                        failure = Some(PipelineError::Interrupted);
                        break;
                    }
                    i += 1;
                    if i >= block_end {
                        i = next_frame.fetch_add(block, std::sync::atomic::Ordering::Relaxed);
                        block_end = (i + block).min(end);
                    }
                    if i >= end {
                        break;
                    }
                    let t = std::time::Instant::now();
                    // The frame: lent or read (Some), or, with a temporal
                    // background, the window moved to it (None).
                    let got = {
                        let mut get = |src: &mut dyn FrameSource| match temporal.as_mut() {
                            Some(tb) => tb.prepare(cam, src, i, n).map(|()| None),
                            None => acquire(src, i, (w, h), &mut buf16, &mut buf)
                                .map(Some)
                                .map_err(|e| (i, e)),
                        };
                        match own.as_deref_mut() {
                            Some(src) => get(src),
                            None => match shared.lock() {
                                Ok(mut src) => get(&mut **src),
                                Err(_) => break,
                            },
                        }
                    };
                    let frame = match got {
                        Ok(v) => v,
                        Err((k, e)) => {
                            // The others stop too.
                            next_frame.store(end, std::sync::atomic::Ordering::Relaxed);
                            failure = Some(PipelineError::Frame { index: k, err: e });
                            break;
                        }
                    };
                    read += t.elapsed().as_secs_f64();
                    // Tables come out when complete: this frame's or the one before's.
                    let mut done = |k: usize, locs: Vec<Localization>| {
                        outbox_locs += locs.len();
                        outbox.push((k, locs));
                    };
                    match (&frame, temporal.as_ref()) {
                        (Some(Frame::Mapped(m)), _) => worker.feed_u16(i, m.samples(), &mut done),
                        (Some(Frame::U16), _) => worker.feed_u16(i, &buf16, &mut done),
                        (Some(Frame::F32), _) => worker.feed(i, &buf, &mut done),
                        (None, Some(tb)) => {
                            let raw = tb.median.frame(i).expect("the window holds its frame");
                            worker.feed_on_background(i, raw, &tb.bg_e, &tb.bg_var_e2, &mut done)
                        }
                        (None, None) => unreachable!("a frame is read unless the window holds it"),
                    }
                    drop(frame);
                    if outbox.len() >= OUTBOX_FRAMES || outbox_locs >= OUTBOX_LOCS {
                        outbox_locs = 0;
                        if res_tx.send(std::mem::take(&mut outbox)).is_err() {
                            break;
                        }
                    }
                }
                if failure.is_none() {
                    worker.finish(&mut |k, locs| outbox.push((k, locs)));
                    let _ = res_tx.send(outbox);
                }
                worker.times.read = read;
                (worker.times, failure)
            }));
        }
        // Only workers hold senders now: the loop below ends when they stop.
        drop(res_tx);
        // Ordered writer on this thread.
        let mut pending: BTreeMap<usize, Vec<Localization>> = BTreeMap::new();
        let mut next = start;
        for (i, locs) in res_rx.iter().flatten() {
            pending.insert(i, locs);
            while let Some(locs) = pending.remove(&next) {
                let tw = std::time::Instant::now();
                for l in &locs {
                    summary.by_status[l.status.code() as usize] += 1;
                    let trusted = l.status.trusted();
                    summary.converged += trusted as usize;
                    if trusted && l.dof > 0 {
                        summary.chi2_per_dof.add(l.chi2 / l.dof as f64);
                    }
                    if !(trusted || cfg.keep_failed) {
                        continue;
                    }
                    summary.written += 1;
                    if first_error.is_none() {
                        if let Err(e) = sink.push(l) {
                            first_error = Some(PipelineError::Sink(e.to_string()));
                        }
                    }
                }
                summary.localizations += locs.len();
                summary.stages.write += tw.elapsed().as_secs_f64();
                next += 1;
                summary.frames = next;
                if first_error.is_none() {
                    if let Err(e) = after_frame(sink, &summary) {
                        first_error = Some(PipelineError::Sink(e));
                    }
                }
                progress(next, summary.localizations);
            }
            if first_error.is_some() {
                break;
            }
        }
        drop(res_rx);
        summary.frames = next;
        for h in handles {
            match h.join() {
                Ok((t, failure)) => {
                    summary.stages.add(&t);
                    if let Some(e) = failure {
                        first_error.get_or_insert(e);
                    }
                }
                Err(_) => {
                    first_error.get_or_insert(PipelineError::Config(
                        "a localization worker stopped unexpectedly (internal error); the output is incomplete".into(),
                    ));
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    if summary.frames != end {
        return Err(PipelineError::Config(format!(
            "only {} of {end} frames were localized (internal error); the output is incomplete",
            summary.frames
        )));
    }
    sink.finish().map_err(|e| PipelineError::Sink(e.to_string()))?;
    summary.edge_sigma_px = edge_sigma;
    summary.seconds = t0.elapsed().as_secs_f64();
    Ok(summary)
}
