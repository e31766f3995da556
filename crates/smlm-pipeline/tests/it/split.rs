//! Ratiometric two-colour localization on a split view, end to end on
//! simulated data: registration from bead frames, joint fits, dye
//! assignment and precision against the joint model's CRLB (fixed seeds;
//! tolerances from standard errors).

use smlm_core::{Affine, MemorySource, SplitLayout, SplitLoc};
use smlm_fit::{EstimatorKind, LmConfig};
use smlm_pipeline::split::{localize_split, register, SplitCamera, SplitConfig};
use smlm_sim::{CameraSpec, SimCamera, SplitScene, SplitSpec, SplitTruth};

const W: usize = 192;
const H: usize = 96;

fn source(n: usize, mut f: impl FnMut(usize, &mut [u16])) -> MemorySource {
    let mut raw = vec![0u16; W * H];
    MemorySource {
        width: W,
        height: H,
        frames: (0..n)
            .map(|i| {
                f(i, &mut raw);
                raw.iter().map(|&v| v as f32).collect()
            })
            .collect(),
    }
}

struct Run {
    rms_nm: f64,
    map_err_px: f64,
    found: usize,
    truths: usize,
    correct: usize,
    rmse: f64,
    crlb: f64,
    n: usize,
}

fn run(uncorrected: bool, estimator: EstimatorKind, seed: u64) -> Run {
    let sensor = SimCamera::new(&CameraSpec {
        width: W,
        height: H,
        seed,
        ..CameraSpec::default()
    });
    let view = SplitLayout::LeftRight.view(W, H).unwrap();
    let to_ch1 = Affine::similarity(1.004, 0.006, [2.7, -1.6]);
    let spec = SplitSpec {
        view,
        to_ch1,
        pixel_size_nm: 100.0,
        sigma_nm: 130.0,
        dyes: vec![0.3, 0.7],
        photons: (1000.0, 3000.0),
        background_e: [10.0, 12.0],
        spacing_px: 10.0,
        margin_px: 7.0,
        on_probability: 1.0,
        seed: seed + 1,
    };
    let scene = SplitScene::new(spec).unwrap();
    let cam = if uncorrected {
        sensor.measured().medians()
    } else {
        sensor.measured()
    };
    let sc = SplitCamera::new(&cam, (0, 0), SplitLayout::LeftRight, (W, H), f32::INFINITY).unwrap();
    let cfg = SplitConfig {
        pixel_size_nm: 100.0,
        psf_sigma_nm: 130.0,
        roi_half_size: 4,
        threshold_snr: 5.0,
        min_distance_px: 3,
        estimator,
        lm: LmConfig::default(),
        dyes: vec![0.3, 0.7],
        keep_failed: false,
        threads: 2,
    };
    let mut beads = source(10, |i, out| scene.render_beads(&sensor, 20000.0, i, out));
    let reg = register(&mut beads, &sc, &cfg).unwrap();
    // The map's error at the channel's corners (px).
    let map_err_px = [(0.0, 0.0), (96.0, 0.0), (0.0, 96.0), (96.0, 96.0)]
        .iter()
        .map(|&(x, y)| {
            let (a, b) = (reg.to_ch1.apply(x, y), to_ch1.apply(x, y));
            ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    let mut truth: Vec<SplitTruth> = Vec::new();
    let mut movie = source(40, |i, out| scene.render(&sensor, i, out, &mut truth));
    let mut locs: Vec<SplitLoc> = Vec::new();
    localize_split(
        &mut movie,
        &sc,
        &reg.to_ch1,
        &cfg,
        |s| {
            locs.push(*s);
            Ok(())
        },
        |_, _| {},
    )
    .unwrap();
    // Each truth's nearest localization in its frame, within 2 px.
    let (mut found, mut correct, mut se, mut cr, mut n) = (0, 0, 0.0, 0.0, 0);
    for t in &truth {
        let best = locs
            .iter()
            .filter(|l| l.loc.frame == t.frame)
            .map(|l| (l, (l.loc.x_nm - t.x_nm).powi(2) + (l.loc.y_nm - t.y_nm).powi(2)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((l, d2)) = best {
            if d2 < 200.0 * 200.0 {
                found += 1;
                correct += (l.dye == t.dye) as usize;
                se += (l.loc.x_nm - t.x_nm).powi(2) + (l.loc.y_nm - t.y_nm).powi(2);
                cr += l.loc.crlb_x_nm.powi(2) + l.loc.crlb_y_nm.powi(2);
                n += 1;
            }
        }
    }
    Run {
        rms_nm: reg.residual_rms_nm,
        map_err_px,
        found,
        truths: truth.len(),
        correct,
        rmse: (se / n as f64).sqrt(),
        crlb: (cr / n as f64).sqrt(),
        n,
    }
}

fn check(name: &str, r: &Run) {
    eprintln!(
        "{name}: registration {:.2} nm (map error ≤ {:.4} px), found {}/{}, dye correct {:.4}, rmse {:.2} nm vs crlb {:.2} nm ({:.3})",
        r.rms_nm,
        r.map_err_px,
        r.found,
        r.truths,
        r.correct as f64 / r.found as f64,
        r.rmse,
        r.crlb,
        r.rmse / r.crlb
    );
    assert!(r.rms_nm < 10.0, "{name}: registration residual {} nm", r.rms_nm);
    // The map itself within 0.05 px (5 nm) over the field.
    assert!(r.map_err_px < 0.05, "{name}: map error {} px", r.map_err_px);
    assert!(
        r.found as f64 >= 0.99 * r.truths as f64,
        "{name}: found {}/{}",
        r.found,
        r.truths
    );
    assert!(
        r.correct as f64 >= 0.95 * r.found as f64,
        "{name}: dyes {}/{}",
        r.correct,
        r.found
    );
    // Within 10 % of the CRLB (3 standard errors of the RMSE, 2 axes pooled).
    let se = 1.0 / (4.0 * r.n as f64).sqrt();
    assert!(
        r.rmse / r.crlb < 1.10 + 3.0 * se,
        "{name}: rmse {} crlb {}",
        r.rmse,
        r.crlb
    );
    assert!(
        r.rmse / r.crlb > 1.0 - 3.0 * se,
        "{name}: rmse {} below crlb {}",
        r.rmse,
        r.crlb
    );
}

#[test]
fn two_dyes_with_camera_maps() {
    check("maps, mle", &run(false, EstimatorKind::Mle, 31));
    check("maps, wls", &run(false, EstimatorKind::Wls, 41));
}

#[test]
fn two_dyes_uncorrected() {
    check("uncorrected, mle", &run(true, EstimatorKind::Mle, 51));
}

#[test]
fn output_does_not_depend_on_the_threads() {
    let sensor = SimCamera::new(&CameraSpec {
        width: W,
        height: H,
        seed: 3,
        ..CameraSpec::default()
    });
    let view = SplitLayout::LeftRight.view(W, H).unwrap();
    let to_ch1 = Affine::similarity(1.0, 0.004, [1.2, 0.7]);
    let scene = SplitScene::new(SplitSpec {
        view,
        to_ch1,
        pixel_size_nm: 100.0,
        sigma_nm: 130.0,
        dyes: vec![0.2, 0.8],
        photons: (300.0, 3000.0),
        background_e: [10.0, 10.0],
        spacing_px: 9.0,
        margin_px: 6.0,
        on_probability: 0.7,
        seed: 4,
    })
    .unwrap();
    let sc = SplitCamera::new(
        &sensor.measured(),
        (0, 0),
        SplitLayout::LeftRight,
        (W, H),
        f32::INFINITY,
    )
    .unwrap();
    let mut truth = Vec::new();
    let movie = source(12, |i, out| scene.render(&sensor, i, out, &mut truth));
    let rows = |threads: usize| {
        let cfg = SplitConfig {
            pixel_size_nm: 100.0,
            psf_sigma_nm: 130.0,
            roi_half_size: 4,
            threshold_snr: 5.0,
            min_distance_px: 3,
            estimator: EstimatorKind::Mle,
            lm: LmConfig::default(),
            dyes: vec![0.2, 0.8],
            keep_failed: true,
            threads,
        };
        let mut m = MemorySource {
            width: W,
            height: H,
            frames: movie.frames.clone(),
        };
        let mut out = Vec::new();
        let s = localize_split(
            &mut m,
            &sc,
            &to_ch1,
            &cfg,
            |l| {
                out.push(*l);
                Ok(())
            },
            |_, _| {},
        )
        .unwrap();
        assert_eq!(s.frames, 12);
        assert_eq!(s.written, out.len());
        out
    };
    let one = rows(1);
    assert!(one.len() > 200, "{} rows", one.len());
    assert!(one.windows(2).all(|w| w[0].loc.frame <= w[1].loc.frame));
    // Bit for bit (compared as text: z and failed fits' errors are NaN).
    let text = |r: &[SplitLoc]| format!("{r:?}");
    let three = rows(3);
    assert_eq!(one.len(), three.len());
    assert!(text(&one) == text(&three), "the rows differ with 3 threads");
    // A sink that fails stops the run with its error.
    let cfg = SplitConfig {
        pixel_size_nm: 100.0,
        psf_sigma_nm: 130.0,
        roi_half_size: 4,
        threshold_snr: 5.0,
        min_distance_px: 3,
        estimator: EstimatorKind::Wls,
        lm: LmConfig::default(),
        dyes: vec![],
        keep_failed: false,
        threads: 2,
    };
    let mut m = MemorySource {
        width: W,
        height: H,
        frames: movie.frames.clone(),
    };
    let e = localize_split(&mut m, &sc, &to_ch1, &cfg, |_| Err("disk full".into()), |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("disk full"), "{e}");
}
