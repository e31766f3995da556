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
    println!(
        "density/µm² | single: J %, RMSE nm, RMSE/CRLB, E | multi: J %, RMSE nm, RMSE/CRLB, E | loc/s single, multi"
    );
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
        println!(
            "{density:>4} | {:5.1} {:5.1} {:5.2} {:5.1} | {:5.1} {:5.1} {:5.2} {:5.1}",
            a.jaccard_pct,
            a.rmse_nm,
            a.rmse_over_crlb,
            a.efficiency,
            b.jaccard_pct,
            b.rmse_nm,
            b.rmse_over_crlb,
            b.efficiency,
        );
        assert!(multi.iter().all(|l| l.status.trusted() && l.group_size >= 1));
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
        if density == 0.5 {
            // Few unresolvable pairs: the errors are those the joint model
            // predicts (RMSE over n matches scatters by ~1/√(2n)).
            assert!(b.rmse_over_crlb <= 1.2, "RMSE/CRLB {}", b.rmse_over_crlb);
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
