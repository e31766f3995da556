//! Multi-emitter fitting on simulated sCMOS movies (fixed seeds): emitters at
//! random positions (no minimum distance) at 0.5, 1, 2 and 5 emitters/µm² per
//! frame, 100 nm pixels, single- vs multi-emitter side by side: Jaccard
//! index (250 nm matching tolerance), lateral RMSE against the fits' CRLB
//! and the efficiency of Sage et al. (Nat. Methods 2019),
//! E = 100 − √((100 − J)² + α²·RMSE²), α = 1 %/nm. Run with --release.

use smlm_core::{LocStatus, Localization, MemorySource, TruthRow};
use smlm_pipeline::eval::{density_score, DensityScore};
use smlm_pipeline::{LocalizeConfig, MultiEmitter};
use smlm_sim::scene::{Layout, Psf, Scene, SceneSpec};
use smlm_sim::{CameraSpec, SimCamera};

const PIXEL_NM: f64 = 100.0;
const SIDE_PX: usize = 64;
const MARGIN_PX: f64 = 4.0;
const TOLERANCE_NM: f64 = 250.0;

fn score(truth: &[TruthRow], locs: &[Localization]) -> DensityScore {
    density_score(truth, locs, TOLERANCE_NM)
}

/// A movie of `frames` frames at `density` emitters/µm² (random layout), or
/// on a grid `grid_px` apart; its frames (ADU), truth and camera.
fn movie(layout: Layout, frames: usize, seed: u64) -> (MemorySource, Vec<TruthRow>, SimCamera) {
    let mut cam = SimCamera::new(&CameraSpec {
        width: SIDE_PX,
        height: SIDE_PX,
        seed,
        ..CameraSpec::default()
    });
    let scene = Scene::new(
        SceneSpec {
            frames,
            pixel_size_nm: PIXEL_NM,
            layout,
            psf: Psf::from_fwhm_nm(230.0),
            photons: (1000.0, 5000.0),
            background: (10.0, 10.0),
            on_probability: 1.0,
            margin_px: MARGIN_PX,
            bad_pixel: None,
            seed: seed + 1,
        },
        &mut cam,
    )
    .unwrap();
    let mut s = scene.scratch();
    let (mut raw, mut truth, mut out) = (vec![0u16; SIDE_PX * SIDE_PX], Vec::new(), Vec::new());
    for f in 0..frames {
        scene.render(&cam, f, &mut s, &mut raw, &mut truth);
        out.push(raw.iter().map(|&v| v as f32).collect());
    }
    let src = MemorySource {
        width: SIDE_PX,
        height: SIDE_PX,
        frames: out,
    };
    (src, truth, cam)
}

fn per_frame(density_um2: f64) -> f64 {
    let side_um = (SIDE_PX as f64 - 2.0 * MARGIN_PX) * PIXEL_NM / 1000.0;
    density_um2 * side_um * side_um
}

fn config(multi: Option<MultiEmitter>) -> LocalizeConfig {
    let sigma_px = 230.0 / 2.354_820_045 / PIXEL_NM;
    LocalizeConfig {
        pixel_size_nm: PIXEL_NM,
        roi_half_size: LocalizeConfig::auto_roi_half_size(sigma_px),
        threads: 2,
        // What `smlm localize --multi-emitter` uses: close pairs both become
        // candidates.
        min_distance_px: if multi.is_some() { 1 } else { 3 },
        multi,
        ..LocalizeConfig::default()
    }
}

fn run(src: &mut MemorySource, cam: &SimCamera, cfg: &LocalizeConfig) -> (Vec<Localization>, f64) {
    let roi = cam.measured().for_roi(0, 0, SIDE_PX, SIDE_PX).unwrap();
    let mut locs: Vec<Localization> = Vec::new();
    let t = std::time::Instant::now();
    smlm_pipeline::localize(src, &roi, cfg, &mut locs, |_, _| {}).unwrap();
    let s = t.elapsed().as_secs_f64();
    (locs, s)
}

#[test]
fn high_density_table_single_vs_multi() {
    println!("density/µm² | single: J %, RMSE nm, RMSE/CRLB, E | multi: J %, RMSE nm, RMSE/CRLB, E | pull rms");
    let mut rows = Vec::new();
    for (density, frames) in [(0.5, 48usize), (1.0, 32), (2.0, 24), (5.0, 16)] {
        let (mut src, truth, cam) = movie(
            Layout::Random {
                per_frame: per_frame(density),
                min_distance_px: 0.0,
            },
            frames,
            40 + density as u64,
        );
        let (one, _) = run(&mut src, &cam, &config(None));
        let (multi, _) = run(&mut src, &cam, &config(Some(MultiEmitter::default())));
        let (a, b) = (score(&truth, &one), score(&truth, &multi));
        // Each fit against the bound of its true emitter given its true
        // neighbours: rms 1 at the bound, whatever the neighbours.
        let roi = cam.measured().for_roi(0, 0, SIDE_PX, SIDE_PX).unwrap();
        let sigma_px = 230.0 / 2.354_820_045 / PIXEL_NM;
        let half = LocalizeConfig::auto_roi_half_size(sigma_px);
        let bound = smlm_pipeline::eval::scene_crlb(&truth, &roi, PIXEL_NM, sigma_px, half);
        let (pairs, _) = smlm_pipeline::eval::match_locs(&truth, &multi, TOLERANCE_NM);
        let z = smlm_pipeline::eval::pulls(&truth, &multi, &pairs, &bound);
        println!(
            "{density:>4} | {:5.1} {:5.1} {:5.2} {:5.1} | {:5.1} {:5.1} {:5.2} {:5.1} | pull rms {:.3}",
            a.jaccard_pct,
            a.rmse_nm,
            a.rmse_over_crlb,
            a.efficiency,
            b.jaccard_pct,
            b.rmse_nm,
            b.rmse_over_crlb,
            b.efficiency,
            z.rms,
        );
        assert!(multi.iter().all(|l| l.status.trusted() && l.group_size >= 1));
        if density <= 2.0 {
            // The line: lateral errors within 1.2 × the CRLB.
            assert!(z.rms <= 1.2, "{density}/µm²: pull rms {}", z.rms);
        }
        rows.push((density, a, b));
    }
    for (density, a, b) in rows {
        // Multi-emitter fitting finds more at every density, and more accurately.
        assert!(
            b.jaccard_pct > a.jaccard_pct && b.rmse_nm < a.rmse_nm,
            "{density}: {a:?} {b:?}"
        );
        if density == 2.0 {
            assert!(
                b.jaccard_pct >= a.jaccard_pct + 10.0,
                "Jaccard {} vs {}",
                b.jaccard_pct,
                a.jaccard_pct
            );
        }
        if density <= 2.0 {
            // The errors are those the reported bounds predict, the issue's
            // line as the SMLM challenge scores it (a ratio of sums).
            assert!(b.rmse_over_crlb <= 1.2, "{density}/µm²: RMSE/CRLB {}", b.rmse_over_crlb);
        }
    }
}

#[test]
fn sparse_random_emitters_are_found() {
    for (density, seed) in [(0.1, 60u64), (0.3, 61)] {
        let (mut src, truth, cam) = movie(
            Layout::Random {
                per_frame: per_frame(density),
                min_distance_px: 0.0,
            },
            120,
            seed,
        );
        let (locs, _) = run(&mut src, &cam, &config(Some(MultiEmitter::default())));
        let s = score(&truth, &locs);
        println!(
            "sparse {density}/µm²: {} emitters, recall {:.3}, precision {:.3}, RMSE/CRLB {:.2}",
            truth.len(),
            s.recall,
            s.precision,
            s.rmse_over_crlb
        );
        assert!(s.recall >= 0.97 && s.precision >= 0.97, "{s:?}");
    }
}

#[test]
fn isolated_emitters_give_the_single_emitter_fits_bit_for_bit() {
    let (mut src, _, cam) = movie(Layout::Grid { spacing_px: 12.0 }, 10, 70);
    let (one, _) = run(&mut src, &cam, &config(None));
    let (multi, _) = run(&mut src, &cam, &config(Some(MultiEmitter::default())));
    assert!(one.len() > 100);
    assert_eq!(one.len(), multi.len());
    for (a, b) in one.iter().zip(&multi) {
        // (Debug text: the 2-D rows' z columns are NaN, and NaN ≠ NaN.)
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }
    assert!(multi.iter().all(|l| l.group_size == 1 && l.status == LocStatus::Ok));
}

/// A dim emitter ringed by three bright ones 4.6 px away: the DoG's outer
/// Gaussian takes in the bright ones' light, so the detector alone often
/// misses it; the search of the frame less every fit must find it (its
/// light is in no fit's box otherwise, and the bright ones' units would
/// fit its tail as a weak emitter at their edge).
#[test]
fn a_dim_emitter_among_bright_ones_is_found_in_the_frames_residual() {
    use rand::{RngExt, SeedableRng};
    let cam = SimCamera::new(&CameraSpec {
        width: SIDE_PX,
        height: SIDE_PX,
        seed: 90,
        ..CameraSpec::default()
    });
    let sigma_px = 230.0 / 2.354_820_045 / PIXEL_NM;
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(91);
    let (mut frames, mut dim) = (Vec::new(), Vec::new());
    let mut model = smlm_fit::MultiGauss2d::<4>::new(sigma_px);
    let mut one = vec![0.0; SIDE_PX * SIDE_PX];
    for f in 0..40 {
        let mut mu = vec![10.0; SIDE_PX * SIDE_PX];
        for (cx, cy) in [(16.0, 16.0), (48.0, 16.0), (16.0, 48.0), (48.0, 48.0)] {
            let (x, y) = (cx + rng.random::<f64>(), cy + rng.random::<f64>());
            dim.push((f, x, y));
            let turn = rng.random::<f64>() * std::f64::consts::TAU;
            let mut spots = vec![(x, y, 1200.0)];
            for k in 0..3 {
                let a = turn + k as f64 * std::f64::consts::TAU / 3.0;
                spots.push((x + 4.6 * a.cos(), y + 4.6 * a.sin(), 4500.0));
            }
            for (sx, sy, n) in spots {
                model.render(&[sx, sy, n, 0.0], SIDE_PX, SIDE_PX, &mut one);
                for (m, o) in mu.iter_mut().zip(&one) {
                    *m += o;
                }
            }
        }
        let mut raw = vec![0u16; SIDE_PX * SIDE_PX];
        cam.expose(&mu, &mut rng, &mut raw);
        frames.push(raw.iter().map(|&v| v as f32).collect());
    }
    let mut src = MemorySource {
        width: SIDE_PX,
        height: SIDE_PX,
        frames,
    };
    let found = |locs: &[Localization]| {
        dim.iter()
            .filter(|&&(f, x, y)| {
                locs.iter().any(|l| {
                    l.frame == f && l.status.trusted() && (l.x_nm - x * PIXEL_NM).hypot(l.y_nm - y * PIXEL_NM) < 100.0
                })
            })
            .count()
    };
    let (one_fit, _) = run(&mut src, &cam, &config(None));
    let (multi, _) = run(&mut src, &cam, &config(Some(MultiEmitter::default())));
    let (a, b) = (found(&one_fit), found(&multi));
    println!("dim emitters found: single {a}, multi {b} of {}", dim.len());
    // Every one of the 160 within 1 px, bar a few.
    assert!(b as f64 >= 0.97 * dim.len() as f64, "{b} of {}", dim.len());
}
