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
fn diag() {
    let seeds: Vec<u64> = std::env::var("SEEDS").unwrap_or("42,43,44,45,46,47,48,49".into()).split(',').map(|v| v.parse().unwrap()).collect();
    let show: u64 = std::env::var("SHOW").ok().and_then(|v| v.parse().ok()).unwrap_or(999);
    let dens: f64 = std::env::var("DENS").ok().and_then(|v| v.parse().ok()).unwrap_or(2.0);
    let (mut sum_fit, mut sum_scene) = (0.0, 0.0);
    for &seed in &seeds {
        let (mut src, truth, cam) = movie(Layout::Random { per_frame: per_frame(dens), min_distance_px: 0.0 }, 24, seed);
        let mut all = config(Some(MultiEmitter::default()));
        all.keep_failed = true;
        let (multi_all, _) = run(&mut src, &cam, &all);
        let multi: Vec<Localization> = multi_all.iter().filter(|l| l.status.trusted()).cloned().collect();
        let b = score(&truth, &multi);
        let (pairs, _) = smlm_pipeline::eval::match_locs(&truth, &multi, TOLERANCE_NM);
        let roi = cam.measured().for_roi(0, 0, SIDE_PX, SIDE_PX).unwrap();
        let s = 230.0 / 2.354_820_045 / PIXEL_NM;
        let sc = smlm_pipeline::eval::scene_crlb(&truth, &roi, PIXEL_NM, s, LocalizeConfig::auto_roi_half_size(s));
        let (mut zs, mut nz) = (0.0, 0.0);
        let mut zl = Vec::new();
        for &(i, j) in &pairs {
            let (t, l) = (&truth[i], &multi[j]);
            let (ex, ey) = (l.x_nm - t.x_nm, l.y_nm - t.y_nm);
            let a = ex * ex / sc[i].0 + ey * ey / sc[i].1;
            if a.is_finite() { zs += a; nz += 2.0; zl.push(a / 2.0); }
            if seed == show && a / 2.0 > 20.0 {
                let around: Vec<String> = multi_all.iter().filter(|m| m.frame == t.frame && (m.x_nm - t.x_nm).hypot(m.y_nm - t.y_nm) < 400.0).map(|m| format!("({:.0},{:.0} N{:.0} g{} {} chi2/dof {:.2})", m.x_nm - t.x_nm, m.y_nm - t.y_nm, m.photons, m.group_size, m.status.name(), m.chi2 / m.dof as f64)).collect();
                let tr: Vec<String> = truth.iter().filter(|u| u.frame == t.frame && (u.x_nm - t.x_nm).hypot(u.y_nm - t.y_nm) < 500.0).map(|u| format!("({:.0},{:.0} N{:.0})", u.x_nm - t.x_nm, u.y_nm - t.y_nm, u.photons)).collect();
                println!("   pull² {:.0} frame {} at ({:.0},{:.0}) scene {:.1} fit {:.1}: fits {around:?} truths {tr:?}", a / 2.0, t.frame, t.x_nm, t.y_nm, ((sc[i].0 + sc[i].1) / 2.0).sqrt(), l.crlb_x_nm);
            }
        }
        zl.sort_by(|a, b| a.total_cmp(b));
        let n = zl.len();
        let scene = (zs / nz).sqrt();
        sum_fit += b.rmse_over_crlb; sum_scene += scene;
        println!("seed {seed}: J {:.1} fit-ratio {:.3} scene-pull {:.3} 99% {:.1} max {:.0} trimmed {:.3}", b.jaccard_pct, b.rmse_over_crlb, scene, zl[n * 99 / 100], zl[n - 1], (zl[..n * 99 / 100].iter().sum::<f64>() / (n * 99 / 100) as f64).sqrt());
    }
    println!("mean fit-ratio {:.3} scene-pull {:.3}", sum_fit / seeds.len() as f64, sum_scene / seeds.len() as f64);
}
