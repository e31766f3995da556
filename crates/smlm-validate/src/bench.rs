//! `smlm bench`: a realistic movie, localized end to end with 1 and N
//! threads, reporting speed per stage, peak memory, detection and
//! RMSE/CRLB, so that speed never hides a loss of precision.

use smlm_core::FrameSource;
use smlm_io::{CameraToml, CsvLocWriter, StackWriter, TiffSource};
use smlm_pipeline::eval::{error_stats, match_locs, truth_crlb, DetectionScore};
use smlm_pipeline::{localize, LocalizeConfig, Summary};
use smlm_sim::{CameraSpec, Layout, Psf, Scene, SceneSpec, SimCamera};
use std::fmt;
use std::path::PathBuf;

/// What to simulate and run.
#[derive(Debug, Clone)]
pub struct BenchSpec {
    pub dir: PathBuf,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// Emitters per frame (random positions, ≥ 8 px apart).
    pub per_frame: f64,
    pub threads: usize,
    pub seed: u64,
    /// Also time multi-emitter fitting against single-emitter fitting on
    /// dense movies (the density study's, [`crate::density`]).
    pub multi_emitter: bool,
}

/// One timed localization run.
#[derive(Debug, Clone, Copy)]
pub struct BenchRun {
    pub threads: usize,
    pub summary: Summary,
}

/// The benchmark's results.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub spec: BenchSpec,
    pub sim_seconds: f64,
    pub movie_bytes: u64,
    pub runs: Vec<BenchRun>,
    pub detection: DetectionScore,
    pub rmse_x_nm: f64,
    pub crlb_x_nm: f64,
    pub peak_rss_mb: Option<f64>,
    /// With `multi_emitter`: the dense movies' runs, single and multi.
    pub dense: Vec<crate::density::DensityRow>,
}

/// Peak resident memory of this process (MB), from /proc/self/status.
pub fn peak_rss_mb() -> Option<f64> {
    proc_status_mb("VmHWM:")
}

/// Resident memory of this process now (MB), from /proc/self/status.
pub fn rss_mb() -> Option<f64> {
    proc_status_mb("VmRSS:")
}

/// A memory field of /proc/self/status (given in kB) in MB; None off Linux.
fn proc_status_mb(field: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(field))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn loc_s(s: &Summary) -> f64 {
    s.localizations as f64 / s.seconds
}

/// Simulates the movie into `spec.dir` and runs the localizer on it.
pub fn run_bench(spec: &BenchSpec, progress: &mut dyn FnMut(&str)) -> Result<BenchReport, String> {
    let t0 = std::time::Instant::now();
    let cam_spec = CameraSpec {
        width: spec.width,
        height: spec.height,
        seed: spec.seed,
        ..CameraSpec::default()
    };
    let mut sensor = SimCamera::new(&cam_spec);
    let scene_spec = SceneSpec {
        frames: spec.frames,
        pixel_size_nm: 70.0,
        layout: Layout::Random {
            per_frame: spec.per_frame,
            min_distance_px: 8.0,
        },
        psf: Psf::from_fwhm_nm(230.0),
        photons: (500.0, 5000.0),
        background: (10.0, 100.0),
        on_probability: 1.0,
        margin_px: 6.0,
        bad_pixel: None,
        seed: spec.seed + 1,
    };
    let scene = Scene::new(scene_spec, &mut sensor)?;
    std::fs::create_dir_all(&spec.dir).map_err(|e| format!("cannot create {}: {e}", spec.dir.display()))?;
    let movie = spec.dir.join("movie.tif");
    let (w, h) = (spec.width, spec.height);
    let mut writer = StackWriter::create(&movie, w, h, spec.frames).map_err(|e| e.to_string())?;
    let mut truth = Vec::new();
    // Frames are independent: render batches in parallel, write in order.
    // About 64 MB of frames in flight, so the simulation does not dominate the peak RSS.
    let batch = (64 << 20) / (w * h * 2).max(1);
    let batch = batch.clamp(spec.threads.max(1), 32 * spec.threads.max(1));
    let mut start = 0;
    while start < spec.frames {
        if smlm_core::cancel::requested() {
            return Err("interrupted".into());
        }
        let idx: Vec<usize> = (start..(start + batch).min(spec.frames)).collect();
        let rendered = crate::experiment::par_map(&idx, spec.threads, |&i| {
            let mut s = scene.scratch();
            let mut raw = vec![0u16; w * h];
            let mut t = Vec::new();
            scene.render(&sensor, i, &mut s, &mut raw, &mut t);
            (raw, t)
        });
        for (raw, t) in rendered {
            writer.push_u16(&raw).map_err(|e| e.to_string())?;
            truth.extend(t);
        }
        start += batch;
        progress(&format!("simulated {}/{} frames", start.min(spec.frames), spec.frames));
    }
    writer.finish().map_err(|e| e.to_string())?;
    let measured = sensor.measured();
    smlm_io::write_camera(
        &spec.dir.join("camera"),
        &measured,
        &CameraToml {
            gain: cam_spec.gain_e_per_adu,
            ..CameraToml::default()
        },
    )
    .map_err(|e| e.to_string())?;
    smlm_io::write_truth_csv(&spec.dir.join("truth.csv"), &truth).map_err(|e| e.to_string())?;
    // The movie's record: `smlm localize` takes its pixel size from it.
    let mut rec = smlm_io::Record::new();
    rec.set("smlm", env!("CARGO_PKG_VERSION"))
        .set("simulated", true)
        .set("source", "smlm bench")
        .set("Pixelsize", LocalizeConfig::default().pixel_size_nm)
        .set("Width", w)
        .set("Height", h)
        .set("Frames", spec.frames)
        .set("seed", spec.seed);
    for f in [movie.clone(), spec.dir.join("truth.csv")] {
        rec.write(&smlm_io::record::sidecar_path(&f))
            .map_err(|e| e.to_string())?;
    }
    let sim_seconds = t0.elapsed().as_secs_f64();
    let movie_bytes = std::fs::metadata(&movie).map(|m| m.len()).unwrap_or(0);
    let roi = measured.for_roi(0, 0, w, h).map_err(|e| e.to_string())?;
    let mut threads: Vec<usize> = vec![1, spec.threads.max(1)];
    threads.dedup();
    let mut runs = Vec::new();
    let out = spec.dir.join("locs.csv");
    for &t in &threads {
        let cfg = LocalizeConfig {
            threads: t,
            ..LocalizeConfig::default()
        };
        let mut src = TiffSource::open(&movie).map_err(|e| e.to_string())?;
        let mut sink = CsvLocWriter::create(&out).map_err(|e| e.to_string())?;
        let s = localize(&mut src, &roi, &cfg, &mut sink, |_, _| {}).map_err(|e| e.to_string())?;
        progress(&format!(
            "localized with {t} thread(s): {:.0} loc/s",
            s.localizations as f64 / s.seconds
        ));
        let mut rec = smlm_io::Record::new();
        rec.set("smlm", env!("CARGO_PKG_VERSION"))
            .set("source", "smlm bench")
            .set("movie", movie.display().to_string())
            .set("Pixelsize", cfg.pixel_size_nm)
            .set("estimator", cfg.estimator.name())
            .set("threads", t)
            .set("Frames", s.frames)
            .set("candidates", s.localizations)
            .set("localizations_written", s.written)
            .set("seconds", s.seconds);
        rec.write(&smlm_io::record::sidecar_path(&out))
            .map_err(|e| e.to_string())?;
        runs.push(BenchRun { threads: t, summary: s });
        let _ = src.len();
    }
    let locs = smlm_io::read_locs_csv(&out).map_err(|e| e.to_string())?;
    let cfg = LocalizeConfig::default();
    let (pairs, detection) = match_locs(&truth, &locs, cfg.pixel_size_nm);
    let crlb = truth_crlb(&truth, &roi, cfg.pixel_size_nm, cfg.psf_sigma_px(), cfg.roi_half_size);
    let e = error_stats(&truth, &locs, &pairs, Some(&crlb));
    let mut dense = Vec::new();
    if spec.multi_emitter {
        for (d, frames) in [(0.5, 400usize), (2.0, 100)] {
            let row = crate::density::run_density(d, frames, spec.seed + 100, spec.threads)?;
            progress(&format!(
                "multi-emitter at {d} emitters/µm²: {:.0} vs {:.0} loc/s",
                loc_s(&row.multi_run),
                loc_s(&row.single_run)
            ));
            dense.push(row);
        }
    }
    Ok(BenchReport {
        dense,
        spec: spec.clone(),
        sim_seconds,
        movie_bytes,
        runs,
        detection,
        rmse_x_nm: e.rmse_x_nm,
        crlb_x_nm: e.crlb_x_nm,
        peak_rss_mb: peak_rss_mb(),
    })
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.spec;
        writeln!(f, "movie: {} frames of {}×{} px ({:.2} GB), ~{} emitters per frame, 500–5000 photons, background 10–100 e⁻, sCMOS maps with hot and noisy pixels; simulated in {:.1} s", s.frames, s.width, s.height, self.movie_bytes as f64 / 1e9, s.per_frame, self.sim_seconds)?;
        writeln!(
            f,
            "| threads | wall s | frames/s | loc/s | read s | correct s | detect s | fit s | write s |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|---|---|")?;
        for r in &self.runs {
            let m = &r.summary;
            let st = &m.stages;
            writeln!(
                f,
                "| {} | {:.2} | {:.0} | {:.0} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
                r.threads,
                m.seconds,
                m.frames as f64 / m.seconds,
                m.localizations as f64 / m.seconds,
                st.read,
                st.correct,
                st.detect,
                st.fit,
                st.write
            )?;
        }
        if self.runs.len() == 2 {
            writeln!(
                f,
                "speed-up 1 → {} threads: {:.2}×",
                self.runs[1].threads,
                self.runs[0].summary.seconds / self.runs[1].summary.seconds
            )?;
        }
        writeln!(
            f,
            "(stage times are CPU seconds summed over threads; frames lent from the memory map are read while they are corrected, so their reading counts as correction)"
        )?;
        writeln!(
            f,
            "detection: recall {:.4}, precision {:.4} ({} true emitters, {} localizations, match radius 1 px)",
            self.detection.recall(),
            self.detection.precision(),
            self.detection.truths,
            self.detection.locs
        )?;
        writeln!(
            f,
            "accuracy: RMSE x {:.2} nm, CRLB x {:.2} nm, RMSE/CRLB {:.3}",
            self.rmse_x_nm,
            self.crlb_x_nm,
            self.rmse_x_nm / self.crlb_x_nm
        )?;
        if !self.dense.is_empty() {
            writeln!(f, "multi-emitter fitting, random positions (no minimum distance), 96×96 px of 100 nm, 1000–5000 photons, {} threads:", s.threads)?;
            writeln!(f, "| emitters/µm² | frames | single: loc/s | Jaccard % | multi: loc/s | Jaccard % | RMSE/CRLB | time per localization, multi / single |")?;
            writeln!(f, "|---|---|---|---|---|---|---|---|")?;
            for r in &self.dense {
                let (a, b) = (loc_s(&r.single_run), loc_s(&r.multi_run));
                writeln!(
                    f,
                    "| {} | {} | {a:.0} | {:.1} | {b:.0} | {:.1} | {:.2} | {:.1}× |",
                    r.density_um2,
                    r.single_run.frames,
                    r.single.jaccard_pct,
                    r.multi.jaccard_pct,
                    r.multi.rmse_over_crlb,
                    a / b
                )?;
            }
        }
        match self.peak_rss_mb {
            Some(m) => write!(f, "peak RSS of this process (simulation and localization): {m:.0} MB"),
            None => write!(f, "peak RSS: not available on this system"),
        }
    }
}
