//! The 2-D pipeline in the paper's conditions (70 nm pixels, PSF FWHM 230 nm),
//! on simulated data with fixed seeds.

use smlm_pipeline::demo::{demo_cases, format_table, run_arms, Arm};
use smlm_pipeline::LocalizeConfig;

/// The paper's estimator (WLS, eq. 10): its §4 numbers are for it.
fn cfg() -> LocalizeConfig {
    LocalizeConfig {
        threads: 2,
        estimator: smlm_fit::EstimatorKind::Wls,
        ..LocalizeConfig::default()
    }
}

#[test]
fn typical_maps_detect_all_and_reach_the_crlb() {
    let (title, cam, scene) = demo_cases(200, 11).remove(0);
    let r = run_arms(&cam, &scene, &cfg(), &[Arm::Corrected]).unwrap();
    eprintln!("{}", format_table(&title, &r));
    let a = &r[0];
    assert!(a.detection.recall() >= 0.99, "recall {}", a.detection.recall());
    assert!(a.detection.precision() >= 0.99, "precision {}", a.detection.precision());
    let e = &a.errors;
    assert!(
        e.rmse_x_nm <= 1.10 * e.crlb_x_nm,
        "rmse {} crlb {}",
        e.rmse_x_nm,
        e.crlb_x_nm
    );
    // SE of the mean is ~0.05 nm here; 0.5 nm is the bound.
    assert!(
        e.bias_x_nm.abs() < 0.5 && e.bias_y_nm.abs() < 0.5,
        "bias {} {}",
        e.bias_x_nm,
        e.bias_y_nm
    );
}

#[test]
fn noisy_pixel_broadens_only_uncorrected_fits() {
    let (title, cam, scene) = demo_cases(200, 21).remove(1);
    let r = run_arms(&cam, &scene, &cfg(), &[Arm::Uniform, Arm::Corrected, Arm::Uncorrected]).unwrap();
    eprintln!("{}", format_table(&title, &r));
    let (u, c, x) = (&r[0].errors, &r[1].errors, &r[2].errors);
    assert!(
        c.sd_x_nm <= 1.10 * u.sd_x_nm,
        "corrected {} uniform {}",
        c.sd_x_nm,
        u.sd_x_nm
    );
    assert!(
        x.sd_x_nm / x.sd_y_nm >= 1.3,
        "uncorrected σx/σy {}",
        x.sd_x_nm / x.sd_y_nm
    );
}

#[test]
fn hot_pixel_biases_only_uncorrected_fits() {
    let (title, cam, scene) = demo_cases(200, 31).remove(2);
    let r = run_arms(&cam, &scene, &cfg(), &[Arm::Uniform, Arm::Corrected, Arm::Uncorrected]).unwrap();
    eprintln!("{}", format_table(&title, &r));
    let (c, x) = (&r[1].errors, &r[2].errors);
    assert!(c.bias_x_nm.abs() < 1.0, "corrected bias {}", c.bias_x_nm);
    // The paper reports ~18 nm towards the hot pixel (Fig. 5c); the SE of the
    // mean here is ~0.1 nm, so ±5 nm allows for the camera-model details.
    assert!(
        x.bias_x_nm < -13.0 && x.bias_x_nm > -23.0,
        "uncorrected bias {}",
        x.bias_x_nm
    );
}

/// A sink that fails after a few rows: the pipeline must stop with the
/// error, not hang or drop it.
#[test]
fn a_failing_sink_stops_the_run_with_its_error() {
    use smlm_core::{LocSink, Localization};
    struct Failing(usize);
    impl LocSink for Failing {
        type Error = String;
        fn push(&mut self, _: &Localization) -> Result<(), String> {
            self.0 += 1;
            if self.0 > 5 {
                Err("disk full".into())
            } else {
                Ok(())
            }
        }
    }
    let (_, cam, scene) = demo_cases(40, 3).remove(0);
    let mut movie = smlm_pipeline::demo::simulate(&cam, &scene).unwrap();
    let c = movie.sensor.measured().for_roi(0, 0, 128, 128).unwrap();
    let e = smlm_pipeline::localize(&mut movie.source, &c, &cfg(), &mut Failing(0), |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("disk full"), "{e}");
}

/// NaN pixels in a frame (a float movie with dropped pixels) are blemishes
/// of that frame: no panic, no lost emitter, finite fits that give them no
/// weight, so a spot next to one lands where it lands without it.
#[test]
fn nan_pixels_are_frame_blemishes() {
    for est in [smlm_fit::EstimatorKind::Wls, smlm_fit::EstimatorKind::Mle] {
        nan_pixels_with(LocalizeConfig {
            estimator: est,
            ..cfg()
        });
    }
}

fn nan_pixels_with(cfg: LocalizeConfig) {
    use smlm_core::Localization;
    let (_, cam, scene) = demo_cases(40, 5).remove(0);
    let movie = smlm_pipeline::demo::simulate(&cam, &scene).unwrap();
    let c = movie.sensor.measured().for_roi(0, 0, 128, 128).unwrap();
    let mut clean: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut movie.source.clone(), &c, &cfg, &mut clean, |_, _| {}).unwrap();
    assert!(clean.len() > 100, "{} localizations", clean.len());
    // A NaN two pixels right of every 5th spot, in its frame.
    let mut src = movie.source.clone();
    let p = cfg.pixel_size_nm;
    let mut hit = Vec::new();
    for l in clean.iter().step_by(5) {
        let (x, y) = ((l.x_nm / p) as usize + 2, (l.y_nm / p) as usize);
        if x < 128 && y < 128 {
            src.frames[l.frame][y * 128 + x] = f32::NAN;
            hit.push(*l);
        }
    }
    let mut got: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut src, &c, &cfg, &mut got, |_, _| {}).unwrap();
    assert_eq!(got.len(), clean.len());
    assert!(got.iter().all(|l| l.x_nm.is_finite() && l.unc_x_nm.is_finite()));
    // Moves in units of the fit's own error. Losing one pixel two pixels
    // from the centre drops its share of the x information (~8 %), which
    // moves a fit by ~0.3 σ rms; a NaN that kept any weight (as 0 e⁻, say)
    // would pull its fit by several σ.
    let ratios: Vec<f64> = hit
        .iter()
        .map(|l| {
            let m = got
                .iter()
                .filter(|g| g.frame == l.frame)
                .map(|g| ((g.x_nm - l.x_nm).powi(2) + (g.y_nm - l.y_nm).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            m / l.unc_x_nm.max(l.unc_y_nm)
        })
        .collect();
    let rms = (ratios.iter().map(|r| r * r).sum::<f64>() / ratios.len() as f64).sqrt();
    let max = ratios.iter().copied().fold(0.0, f64::max);
    assert!(
        ratios.len() > 50 && rms < 0.5 && max < 2.5,
        "{:?}: {} spots: rms {rms:.3} σ, max {max:.3} σ",
        cfg.estimator,
        ratios.len()
    );
}

/// Workers read through forks of the source where it gives them (their own
/// decoders: compressed frames decode in parallel), and the table is the
/// same with or without forks, with one thread or two.
#[test]
fn workers_read_through_their_own_forks_with_the_same_result() {
    use smlm_core::{FrameError, FrameSource, Localization, MemorySource};
    use std::sync::{Arc, Condvar, Mutex};
    /// Counts each reader's reads once the workers read (from the first
    /// fork on: the run first measures the PSF's width on a few frames);
    /// each reader's first counted read waits (up to 20 s) until every
    /// reader has started, so a fork left unused fails.
    #[derive(Clone)]
    struct Forking {
        inner: MemorySource,
        id: usize,
        forks: bool,
        reads: Arc<(Mutex<Vec<usize>>, Condvar)>,
        armed: Arc<std::sync::atomic::AtomicBool>,
    }
    impl FrameSource for Forking {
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
            if self.forks && !self.armed.load(std::sync::atomic::Ordering::SeqCst) {
                return self.inner.read(index, out);
            }
            let (m, cv) = &*self.reads;
            let mut r = m.lock().unwrap();
            r[self.id] += 1;
            cv.notify_all();
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
            while self.forks && r[self.id] == 1 && r.contains(&0) && std::time::Instant::now() < deadline {
                r = cv.wait_timeout(r, std::time::Duration::from_millis(50)).unwrap().0;
            }
            drop(r);
            self.inner.read(index, out)
        }
        fn fork(&self) -> Option<Box<dyn FrameSource>> {
            self.armed.store(true, std::sync::atomic::Ordering::SeqCst);
            self.forks
                .then(|| Box::new(Forking { id: 1, ..self.clone() }) as Box<dyn FrameSource>)
        }
    }
    let (_, cam, scene) = demo_cases(40, 9).remove(0);
    let movie = smlm_pipeline::demo::simulate(&cam, &scene).unwrap();
    let c = movie.sensor.measured().for_roi(0, 0, 128, 128).unwrap();
    let run = |threads: usize, forks: bool| {
        let mut src = Forking {
            inner: movie.source.clone(),
            id: 0,
            forks,
            reads: Arc::new((Mutex::new(vec![0, 0]), Condvar::new())),
            armed: Arc::new(std::sync::atomic::AtomicBool::new(false)),
        };
        let cfg = LocalizeConfig { threads, ..cfg() };
        let mut out: Vec<Localization> = Vec::new();
        smlm_pipeline::localize(&mut src, &c, &cfg, &mut out, |_, _| {}).unwrap();
        let reads = src.reads.0.lock().unwrap().clone();
        (out, reads)
    };
    let (one, _) = run(1, false);
    let (shared, _) = run(2, false);
    let (forked, reads) = run(2, true);
    assert!(one.len() > 100, "{} localizations", one.len());
    assert_eq!(bits(&shared), bits(&one));
    assert_eq!(bits(&forked), bits(&one));
    assert_eq!(reads.iter().sum::<usize>(), 40, "{reads:?}");
    assert!(reads.iter().all(|&k| k > 0), "both readers read frames: {reads:?}");
}

/// A worker fed a stream of frames hands over every frame's table exactly
/// once, at most one frame late (its last batched fits finish beside the
/// next frame's), and each table equals the one of that frame on its own.
#[test]
fn streamed_worker_tables_equal_per_frame_tables() {
    use smlm_core::{FrameSource, Localization};
    use smlm_pipeline::FrameWorker;
    let (_, cam, scene) = demo_cases(30, 13).remove(0);
    let mut movie = smlm_pipeline::demo::simulate(&cam, &scene).unwrap();
    let c = movie.sensor.measured().for_roi(0, 0, 128, 128).unwrap();
    let cfg = cfg();
    let n = movie.source.len();
    let frames: Vec<Vec<f32>> = (0..n)
        .map(|i| {
            let mut f = vec![0.0; 128 * 128];
            movie.source.read(i, &mut f).unwrap();
            f
        })
        .collect();
    let mut single = FrameWorker::new(&c, cfg.clone());
    let alone: Vec<Vec<Localization>> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut out = Vec::new();
            single.process(i, f, &mut out);
            out
        })
        .collect();
    let mut w = FrameWorker::new(&c, cfg);
    let mut got: Vec<(usize, usize, Vec<Localization>)> = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        w.feed(i, f, &mut |k, locs| got.push((i, k, locs)));
    }
    w.finish(&mut |k, locs| got.push((n, k, locs)));
    let order: Vec<usize> = got.iter().map(|g| g.1).collect();
    assert_eq!(order, (0..n).collect::<Vec<_>>(), "each frame once, in order");
    assert!(
        got.iter().all(|g| g.0 == g.1 || g.0 == g.1 + 1),
        "at most one frame late"
    );
    if smlm_fit::FitBatch::available() {
        assert!(got.iter().any(|g| g.0 > g.1), "fits carried over to the next frame");
    }
    let total: usize = alone.iter().map(|t| t.len()).sum();
    assert!(total > 100, "{total} localizations");
    for (_, k, locs) in &got {
        assert_eq!(bits(locs), bits(&alone[*k]), "frame {k}");
    }
}

/// A table as text that is equal exactly when every value is equal bit for
/// bit (Debug prints each f64 so that it reads back the same; NaN, the
/// z of 2-D rows, equals itself here).
fn bits(locs: &[smlm_core::Localization]) -> Vec<String> {
    locs.iter().map(|l| format!("{l:?}")).collect()
}
