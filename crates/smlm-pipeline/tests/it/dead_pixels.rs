//! Dead and stuck pixels (a raw value that never changes: 0 ADU, 65535 ADU
//! or the offset) measured by the real dark calibration are blemishes, so
//! emitters next to them are localized without bias at the CRLB; the same
//! maps without the flag (variance 0: WLS weight 1/(0 + 0 + 1), ~13× an
//! ordinary pixel's, on data that are always 0) bias every fit, with
//! either estimator.

use smlm_core::calibrate::BlemishRule;
use smlm_core::{Camera, MemorySource};
use smlm_fit::EstimatorKind;
use smlm_pipeline::demo::{score, SimMovie};
use smlm_pipeline::eval::ErrorStats;
use smlm_pipeline::LocalizeConfig;
use smlm_sim::camera::Stuck;
use smlm_sim::{CameraSpec, Layout, Scene, SceneSpec, SimCamera};

const SIDE: usize = 128;
const DARK_FRAMES: usize = 200;

/// |bias| bound (nm) for the flagged maps: the 1 nm.
const MAX_BIAS_NM: f64 = 1.0;

fn frames(n: usize, mut frame: impl FnMut(usize, &mut [u16])) -> MemorySource {
    let mut raw = vec![0u16; SIDE * SIDE];
    MemorySource {
        width: SIDE,
        height: SIDE,
        frames: (0..n)
            .map(|i| {
                frame(i, &mut raw);
                raw.iter().map(|&v| v as f32).collect()
            })
            .collect(),
    }
}

/// Standard errors of the mean errors in x and y (nm): rmse/√n, which also
/// counts the spread of the per-emitter biases, so it is conservative.
fn standard_errors(e: &ErrorStats) -> (f64, f64) {
    let n = (e.n as f64).sqrt();
    (e.rmse_x_nm / n, e.rmse_y_nm / n)
}

#[test]
fn dead_pixels_are_flagged_and_do_not_bias_their_neighbours() {
    // A typical sensor with 0.2 % dead pixels strewn at random…
    let cam_spec = CameraSpec {
        width: SIDE,
        height: SIDE,
        dead_fraction: 0.002,
        seed: 71,
        ..CameraSpec::default()
    };
    let mut sensor = SimCamera::new(&cam_spec);
    // …and 1000-photon emitters on a grid, background 10 e⁻, 70 nm pixels,
    // FWHM 230 nm (the defaults), 49 per frame.
    let scene_spec = SceneSpec {
        frames: 200,
        layout: Layout::Grid { spacing_px: 16.0 },
        photons: (1000.0, 1000.0),
        background: (10.0, 10.0),
        seed: 72,
        ..SceneSpec::default()
    };
    let scene = Scene::new(scene_spec, &mut sensor).unwrap();
    // A dead pixel 1.5–2.5 px from each emitter (its centre), always on the
    // +x, +y side so that a bias it causes adds up; the three kinds in turn.
    for (k, &(x, y)) in scene.emitters.iter().enumerate() {
        let near: Vec<usize> = (0..SIDE * SIDE)
            .filter(|&i| {
                let (dx, dy) = ((i % SIDE) as f64 + 0.5 - x, (i / SIDE) as f64 + 0.5 - y);
                let d = (dx * dx + dy * dy).sqrt();
                dx > 0.0 && dy > 0.0 && (1.5..=2.5).contains(&d)
            })
            .collect();
        assert!(!near.is_empty(), "no pixel 1.5–2.5 px from ({x}, {y})");
        sensor.make_dead(near[k % near.len()], [Stuck::Zero, Stuck::Max, Stuck::Offset][k % 3]);
    }
    let dead: Vec<bool> = sensor.sensitivity.iter().map(|&s| s == 0.0).collect();
    let n_dead = dead.iter().filter(|&&d| d).count();
    assert!(n_dead > scene.emitters.len(), "{n_dead} dead pixels");

    // The dark calibration of `smlm calibrate dark`, on a 200-frame series.
    let mut dark = frames(DARK_FRAMES, |i, raw| sensor.dark_frame(73, i, raw));
    let g = cam_spec.gain_e_per_adu;
    let cal = smlm_pipeline::calibrate::dark_series(&mut dark, g, BlemishRule::default(), |_| {}).unwrap();
    eprintln!("{}", cal.summary());
    let missed = (0..SIDE * SIDE).filter(|&i| dead[i] && !cal.blemish[i]).count();
    let false_flags = (0..SIDE * SIDE).filter(|&i| !dead[i] && cal.blemish[i]).count();
    assert_eq!(missed, 0, "dead pixels not flagged");
    // A good pixel is flagged with probability ≤ 10⁻⁹ (plus ~4·10⁻⁹ for a
    // variance 10× below the median): < 10⁻⁴ expected false flags here.
    assert_eq!(false_flags, 0, "good pixels flagged as dead");
    assert_eq!((cal.dead_px, cal.rule_px), (n_dead, 0));
    assert!(cal.warnings().is_empty(), "{:?}", cal.warnings());

    // The movie, on the same sensor.
    let mut truth = Vec::new();
    let mut s = scene.scratch();
    let source = frames(scene.spec.frames, |i, raw| {
        scene.render(&sensor, i, &mut s, raw, &mut truth)
    });
    let mut movie = SimMovie {
        source,
        truth,
        sensor,
        scene,
    };
    // The camera `calibrate dark` writes, and the same maps as before the
    // flag existed (variance 0, no blemish).
    let (w, h) = (SIDE, SIDE);
    let flagged = Camera::from_maps(
        w,
        h,
        g,
        cal.offset_adu.clone(),
        cal.variance_e2.clone(),
        None,
        Some(cal.blemish.clone()),
    )
    .unwrap();
    assert_eq!(flagged.unusable_px, 0, "the calibration flagged every zero variance");
    // Maps of an older `calibrate dark` (no flag), as `load_camera` builds
    // them now: every zero variance becomes a blemish.
    let loaded = Camera::from_maps(w, h, g, cal.offset_adu.clone(), cal.variance_e2.clone(), None, None).unwrap();
    assert_eq!((loaded.unusable_px, &loaded.blemish), (n_dead, &dead));
    let mut unflagged = flagged.clone();
    unflagged.blemish.fill(false);
    assert!((0..w * h).any(|i| dead[i] && unflagged.variance_e2[i] == 0.0));

    // Both estimators trust a variance of 0: WLS weighs the pixel by
    // 1/(0 + 0 + 1), the shifted-Poisson MLE by the same curvature.
    for estimator in [EstimatorKind::Wls, EstimatorKind::Mle] {
        let cfg = LocalizeConfig {
            threads: 2,
            estimator,
            ..LocalizeConfig::default()
        };
        let radius_nm = 2.0 * cfg.pixel_size_nm;
        let run = |movie: &mut SimMovie, cam: &Camera, label: &str| {
            let (_, det, e, _) = score(movie, cam, &cfg, radius_nm).unwrap();
            let (se_x, se_y) = standard_errors(&e);
            eprintln!(
                "{} {label}: {} of {} matched; bias ({:.3}, {:.3}) ± ({:.3}, {:.3}) nm; rmse/crlb ({:.3}, {:.3})",
                estimator.name(),
                det.matched,
                det.truths,
                e.bias_x_nm,
                e.bias_y_nm,
                se_x,
                se_y,
                e.rmse_x_nm / e.crlb_x_nm,
                e.rmse_y_nm / e.crlb_y_nm
            );
            let axes = [
                ("x", e.bias_x_nm, se_x, e.rmse_x_nm, e.crlb_x_nm),
                ("y", e.bias_y_nm, se_y, e.rmse_y_nm, e.crlb_y_nm),
            ];
            (det.recall(), axes)
        };
        let (recall, axes) = run(&mut movie, &flagged, "flagged");
        assert!(recall >= 0.99, "recall {recall}");
        for (axis, b, se, rmse, crlb) in axes {
            // 1 nm must be resolvable: 3 standard errors well inside it.
            assert!(3.0 * se < 0.5 * MAX_BIAS_NM, "{axis}: SE {se} nm");
            assert!(b.abs() < MAX_BIAS_NM, "{axis}: bias {b} nm");
            // The CRLB of the true sensor, whose dead pixels carry no information.
            assert!(rmse <= 1.15 * crlb, "{axis}: rmse {rmse} crlb {crlb}");
        }
        // Without the flag the same criteria fail: each fit moves away
        // from its dead pixel, by several nm in x and in y.
        for (axis, b, se, rmse, crlb) in run(&mut movie, &unflagged, "unflagged").1 {
            assert!(
                b.abs() > MAX_BIAS_NM + 3.0 * se,
                "unflagged {axis}: bias {b} ± {se} nm is within the bound"
            );
            assert!(rmse > 1.15 * crlb, "unflagged {axis}: rmse {rmse} crlb {crlb}");
        }
    }
}
