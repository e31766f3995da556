//! `localize` through a resumable partial table: what a resumed run must
//! match, checkpoints (rows flushed, the sidecar rewritten) every block of
//! frames, `--resume`, and `--follow` (a movie still being written,
//! localized piece by piece as its frames come in).

use crate::{Events, RunSpec};
use anyhow::{bail, Result};
use smlm_core::{CameraRoi, FrameError, FrameSource};
use smlm_io::{Checkpoint, PartialPaths, PartialTable, TiffSource};
use smlm_pipeline::{LocalizeConfig, Span, Summary};
use std::path::Path;
use std::time::{Duration, Instant};

/// A checkpoint is written once this many frames are complete since the last one,
const CHECKPOINT_FRAMES: usize = 256;
/// or this long after it (s).
const CHECKPOINT_SECONDS: f64 = 1.0;
/// How often `--follow` looks for new frames when it has caught up.
const FOLLOW_POLL: Duration = Duration::from_millis(20);
/// `--follow` waits for this many new frames before a piece, unless this long passed (s).
const FOLLOW_MIN_FRAMES: usize = 8;
const FOLLOW_MIN_WAIT_S: f64 = 0.1;

/// What a resumed run must match, as (what, value): this build, the movie
/// (its path and first frame), the camera maps and region, the pixel size
/// and saturation level the run resolved, the PSF file's contents, and
/// every option of the spec ([`RunSpec::to_value`], named by its flag)
/// except those that do not change the table (--threads, --resume,
/// --follow, --idle; --out is where the partial run is).
pub fn identity(
    a: &RunSpec,
    cfg: &LocalizeConfig,
    roi: &CameraRoi,
    origin: (usize, usize),
    maps_hash: &str,
    first_frame: &str,
) -> Result<Vec<(String, String)>> {
    use smlm_io::record::Value;
    let canonical = |p: &Path| {
        std::fs::canonicalize(p)
            .unwrap_or_else(|_| p.to_path_buf())
            .display()
            .to_string()
    };
    let mut v = vec![
        // Another release may fit differently: its rows are not mixed in.
        ("smlm's version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ("the movie".to_string(), canonical(&a.movie)),
        ("the movie's first frame".into(), first_frame.to_string()),
        ("the camera maps".into(), maps_hash.to_string()),
        ("--camera".into(), canonical(&a.camera)),
        // As resolved: given, or from the movie's metadata or record.
        ("--roi-origin".into(), format!("{},{}", origin.0, origin.1)),
        ("--pixel-size".into(), format!("{:?}", cfg.pixel_size_nm)),
        (
            "the --psf file".into(),
            match &a.psf {
                Some(f) => smlm_io::record::hash_files(std::slice::from_ref(f))?,
                None => "(none)".into(),
            },
        ),
        ("the saturation level (ADU)".into(), format!("{:?}", roi.saturation_adu)),
    ];
    let Value::Map(options) = a.to_value() else {
        unreachable!("a spec is a map")
    };
    const NOT_THE_TABLE: [&str; 9] = [
        "movie",
        "camera",
        "out",
        "pixel_size_nm",
        "roi_origin_px",
        "threads",
        "resume",
        "follow",
        "idle_s",
    ];
    for (key, value) in options {
        if NOT_THE_TABLE.contains(&key.as_str()) {
            continue;
        }
        let text = match value {
            Value::Str(t) => t,
            Value::Num(x) => format!("{x:?}"),
            Value::Int(i) => i.to_string(),
            Value::Bool(b) => b.to_string(),
            Value::Map(_) => unreachable!("a spec's options are scalars"),
        };
        v.push((crate::spec::flag_of(&key), text));
    }
    v.shrink_to_fit();
    Ok(v)
}

/// A 64-bit FNV-1a hash (hex) of frame `i`'s values: tells one movie from another.
pub fn frame_hash(src: &mut dyn FrameSource, i: usize) -> Result<String> {
    let mut f = vec![0.0f32; src.width() * src.height()];
    src.read(i, &mut f)?;
    let mut h = smlm_io::record::Fnv1a::new();
    for v in &f {
        h.eat(&v.to_bits().to_le_bytes());
    }
    Ok(h.finish())
}

/// The run so far, as its checkpoint says.
/// The PSF width measurement a partial run made.
pub fn measurement_of(c: &Checkpoint) -> Option<smlm_pipeline::WidthMeasurement> {
    c.psf_measurement
        .map(|(s, spots, frames, rounds)| smlm_pipeline::WidthMeasurement {
            sigma_px: f64::from_bits(s),
            spots: spots as usize,
            frames: frames as usize,
            rounds: rounds as usize,
        })
}

pub fn summary_of(c: &Checkpoint, sidecar: &Path) -> Result<Summary> {
    let mut s = Summary {
        frames: c.frames_done as usize,
        localizations: c.localizations as usize,
        converged: c.converged as usize,
        written: c.written as usize,
        edge_sigma_px: c.edge_sigma_px(),
        chi2_per_dof: smlm_core::stats::LogHistogram::from_sparse(&c.chi2_per_dof),
        ..Summary::default()
    };
    if c.by_status.len() != s.by_status.len() {
        bail!(
            "{}: {} fit status counts, expected {} (a sidecar of another smlm version?)",
            sidecar.display(),
            c.by_status.len(),
            s.by_status.len()
        );
    }
    for (a, &b) in s.by_status.iter_mut().zip(&c.by_status) {
        *a = b as usize;
    }
    Ok(s)
}

/// Writes checkpoints: the partial table flushed and synced, then the
/// sidecar rewritten atomically, at most every [`CHECKPOINT_FRAMES`]
/// frames or [`CHECKPOINT_SECONDS`].
pub struct Checkpointer {
    pub sidecar: std::path::PathBuf,
    pub identity: Vec<(String, String)>,
    /// σ of the edge fits (None: free; the outer None of a live run: not measured yet).
    pub edge: Option<f64>,
    /// The PSF σ (px) measured for the run (None: the given width).
    pub psf_sigma: Option<f64>,
    /// The PSF width measurement (None: none made, or it failed).
    pub measured: Option<smlm_pipeline::WidthMeasurement>,
    /// The frames of the last checkpoint written, and when.
    pub saved_frames: usize,
    saved_at: Instant,
    /// The run as of the last complete frame.
    pub latest: Summary,
}

impl Checkpointer {
    pub fn new(sidecar: std::path::PathBuf, identity: Vec<(String, String)>, edge: Option<f64>, at: Summary) -> Self {
        Checkpointer {
            sidecar,
            identity,
            edge,
            psf_sigma: None,
            measured: None,
            saved_frames: at.frames,
            saved_at: Instant::now(),
            latest: at,
        }
    }

    /// After each complete frame (the pipeline's `after_frame`).
    pub fn on_frame(&mut self, sink: &mut PartialTable, s: &Summary) -> Result<(), String> {
        self.latest = *s;
        if s.frames >= self.saved_frames + CHECKPOINT_FRAMES
            || self.saved_at.elapsed().as_secs_f64() >= CHECKPOINT_SECONDS
        {
            self.save(sink, s).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// Writes a checkpoint at `s` now.
    pub fn save(&mut self, sink: &mut PartialTable, s: &Summary) -> Result<(), smlm_io::IoError> {
        let (table_bytes, rows) = sink.flush()?;
        Checkpoint {
            smlm_partial: smlm_io::partial::PARTIAL_VERSION,
            frames_done: s.frames as u64,
            table_bytes,
            rows,
            edge_sigma_bits: self.edge.map(f64::to_bits),
            psf_sigma_bits: self.psf_sigma.map(f64::to_bits),
            psf_measurement: self
                .measured
                .map(|m| (m.sigma_px.to_bits(), m.spots as u64, m.frames as u64, m.rounds as u64)),
            localizations: s.localizations as u64,
            converged: s.converged as u64,
            written: s.written as u64,
            by_status: s.by_status.iter().map(|&c| c as u64).collect(),
            chi2_per_dof: s.chi2_per_dof.sparse(),
            identity: self.identity.clone(),
        }
        .write(&self.sidecar)?;
        self.saved_frames = s.frames;
        self.saved_at = Instant::now();
        Ok(())
    }
}

/// The message of a run that stopped (`e`) with frames complete: the
/// partial table is kept at the last complete frame, and the user is told
/// how to go on; with none complete, the partial files are removed.
pub fn stopped(e: anyhow::Error, ck: &mut Checkpointer, sink: &mut PartialTable, out: &Path) -> anyhow::Error {
    let latest = ck.latest;
    let kept = if ck.save(sink, &latest).is_ok() {
        latest.frames
    } else {
        ck.saved_frames
    };
    if kept == 0 || !ck.sidecar.exists() {
        PartialPaths::remove_all(out);
        return e;
    }
    anyhow::anyhow!(
        "{e:#}: the partial table {} keeps frames 1–{kept} (see {}); run the same command with --resume to go on from frame {}",
        sink.path().display(),
        ck.sidecar.display(),
        kept + 1
    )
}

/// Opens a movie still being written, waiting up to `idle_s` seconds for
/// it to exist and hold a complete first page.
pub fn open_growing(path: &Path, idle_s: f64) -> Result<TiffSource> {
    use smlm_io::IoError;
    let t0 = Instant::now();
    loop {
        match TiffSource::open_growing(path) {
            Ok(t) => return Ok(t),
            Err(e) => {
                let not_yet = match &e {
                    IoError::Open { err, .. } => err.kind() == std::io::ErrorKind::NotFound,
                    // (A first page begun but not complete reads as corrupt:
                    // tifffile writes its directory after its pixels.)
                    IoError::Empty { .. }
                    | IoError::NoPages { .. }
                    | IoError::Truncated { .. }
                    | IoError::Corrupt { .. } => true,
                    IoError::NotTiff { .. } => std::fs::metadata(path).is_ok_and(|m| m.len() < 16),
                    _ => false,
                };
                if !not_yet || t0.elapsed().as_secs_f64() >= idle_s {
                    return Err(e.into());
                }
                if smlm_core::cancel::requested() {
                    bail!("interrupted");
                }
                std::thread::sleep(FOLLOW_POLL);
            }
        }
    }
}

/// The first `n` frames of a source (a live run measures the edge fits' σ
/// on the first frames in, the frames a run on the finished file reads).
struct Prefix {
    inner: Box<dyn FrameSource>,
    n: usize,
}

impl FrameSource for Prefix {
    fn len(&self) -> usize {
        self.n.min(self.inner.len())
    }
    fn width(&self) -> usize {
        self.inner.width()
    }
    fn height(&self) -> usize {
        self.inner.height()
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        if index >= self.len() {
            return Err(FrameError::OutOfRange { index, len: self.len() });
        }
        self.inner.read(index, out)
    }
}

/// The frames of a growing movie as they are now.
fn snapshot(tiff: &TiffSource) -> Result<Box<dyn FrameSource>> {
    match tiff.fork() {
        Some(f) => Ok(f),
        None => bail!("cannot open {} again to read it", tiff.path().display()),
    }
}

/// The state of a `--follow` run handed to [`follow`].
pub struct Live<'a> {
    pub tiff: TiffSource,
    pub roi: &'a CameraRoi,
    /// The run's settings; at the measured PSF width once it is known.
    pub cfg: LocalizeConfig,
    pub rule: smlm_pipeline::psf_width::WidthRule,
    /// The width measured on the first frames (None: not yet, or resumed).
    pub width: Option<smlm_pipeline::ResolvedWidth>,
    /// σ of the edge fits, when known (resumed), and whether edge fits
    /// take one at all.
    pub edge: Option<Option<f64>>,
    pub edge_applies: bool,
    /// The background-noise check (None: not made yet; Some(None): too
    /// few background pixels for it).
    pub noise: Option<Option<smlm_pipeline::NoiseCheck>>,
    pub idle_s: f64,
}

/// `--follow`: localizes the movie's frames as they come in, piece by
/// piece (each piece a [`smlm_pipeline::localize_span`] over the frames in
/// so far), checkpointing after each, until the writer closes the file or
/// no frame has come in for `idle_s`. Returns the run's summary, the final
/// frame count and the seconds from the last new frame to the end.
pub fn follow(
    live: &mut Live<'_>,
    before: Summary,
    sink: &mut PartialTable,
    ck: &mut Checkpointer,
    ev: &mut dyn Events,
) -> Result<(Summary, usize, f64)> {
    let mut s = before;
    let mut known = live.tiff.len();
    let mut last_new = Instant::now();
    let mut last_piece = Instant::now();
    let temporal_half = match live.cfg.background {
        smlm_pipeline::BackgroundMode::Temporal { half_window } => half_window,
        _ => 0,
    };
    loop {
        if smlm_core::cancel::requested() {
            return Err(smlm_pipeline::PipelineError::Interrupted.into());
        }
        let g = live.tiff.grow()?;
        if g.frames > known {
            known = g.frames;
            last_new = Instant::now();
        }
        let finished = g.closed || last_new.elapsed().as_secs_f64() >= live.idle_s;
        if live.edge.is_none() && (known >= smlm_pipeline::EDGE_SIGMA_SPAN || finished) {
            // The PSF's width and edge σ on the frames a run on the
            // finished file measures them on.
            let sigma = if live.cfg.psf3d.is_none() {
                let mut first = Prefix {
                    inner: snapshot(&live.tiff)?,
                    n: smlm_pipeline::EDGE_SIGMA_SPAN,
                };
                let r = live.rule.resolve(&mut first, live.roi, &live.cfg)?;
                crate::checks::report_width(&r, ev);
                live.cfg = r.cfg.clone();
                ck.psf_sigma = r.measured_sigma_px();
                ck.measured = r.measured;
                let e = live.rule.edge(&r, live.edge_applies);
                live.width = Some(r);
                e
            } else {
                None
            };
            live.edge = Some(sigma);
            ck.edge = sigma;
            ck.save(sink, &s)?;
        }
        if live.noise.is_none() && (known >= smlm_pipeline::EDGE_SIGMA_SPAN || finished) {
            // On the frames a run on the finished file checks.
            let mut first = Prefix {
                inner: snapshot(&live.tiff)?,
                n: smlm_pipeline::EDGE_SIGMA_SPAN,
            };
            live.noise = Some(crate::checks::check_noise(&mut first, live.roi, &live.cfg, ev)?);
        }
        // With a temporal background a frame waits for the frames after it
        // in its window (the last ones: for the end of the movie).
        // A window needs 2F + 1 frames in the movie: until then, wait (a
        // piece over fewer would be refused as too short a movie).
        let end = if finished {
            known
        } else if temporal_half > 0 && known < 2 * temporal_half + 1 {
            s.frames
        } else {
            known.saturating_sub(temporal_half)
        };
        let due = end >= s.frames + FOLLOW_MIN_FRAMES
            || (end > s.frames && (finished || last_piece.elapsed().as_secs_f64() >= FOLLOW_MIN_WAIT_S));
        if let (Some(edge), true) = (live.edge, due) {
            let mut view = snapshot(&live.tiff)?;
            let span = Span {
                before: s,
                end,
                edge_sigma: Some(edge),
            };
            s = smlm_pipeline::localize_span(
                &mut view,
                live.roi,
                &live.cfg,
                span,
                sink,
                |f, l| ev.frames(f, known, l),
                |k, x| ck.on_frame(k, x),
            )?;
            // Rows of this piece flushed: readable in the partial table.
            ck.save(sink, &s)?;
            last_piece = Instant::now();
            continue;
        }
        if finished && end <= s.frames {
            if let Some(e) = live.tiff.unparsable_end() {
                return Err(e.into());
            }
            return Ok((s, known, last_new.elapsed().as_secs_f64()));
        }
        std::thread::sleep(FOLLOW_POLL);
    }
}
