//! The whole path on a simulated DNA-PAINT nanoruler movie (issue 13's
//! acceptance case): 49 rulers of three spots 40 nm apart, imagers binding
//! for 3 frames on average, 2000 photons on 30–50 e⁻/px, an sCMOS camera
//! with its maps, and a stage drift of 250 nm in x and 150 nm in y over the
//! movie. Localized, drift-corrected by RCC, merged and rendered: the drift
//! is recovered within 5 nm rms, each on-event becomes one localization
//! (count within 15 %) of precision single-frame/√frames, and the rendered
//! rulers show three resolved spots. Run with --release.

use smlm_core::{Localization, MemorySource};
use smlm_pipeline::LocalizeConfig;
use smlm_post::drift::{estimate, DriftSpec};
use smlm_post::merge::{merge, MergeSpec};
use smlm_post::render::{render, Method, RenderSpec};
use smlm_sim::{nanorulers, CameraSpec, PaintMovie, PaintSpec, RulerSpec, SimCamera};

const PIXEL_NM: f64 = 100.0;
const SIDE_PX: usize = 64;
const FRAMES: usize = 8000;
const SPACING_NM: f64 = 40.0;

/// The imposed drift (nm) at frame f: zero at the first frame.
fn drift_nm(f: usize) -> (f64, f64) {
    let t = f as f64 / FRAMES as f64;
    (250.0 * t + 20.0 * (3.0 * std::f64::consts::PI * t).sin(), 150.0 * t * t)
}

#[test]
fn nanorulers_are_resolved_after_drift_correction_and_merging() {
    let cam = SimCamera::new(&CameraSpec {
        width: SIDE_PX,
        height: SIDE_PX,
        seed: 31,
        ..CameraSpec::default()
    });
    let (sites, rulers) = nanorulers(&RulerSpec {
        width: SIDE_PX,
        height: SIDE_PX,
        pitch_px: 8.0,
        margin_px: 8.0,
        spots: 3,
        spacing_nm: SPACING_NM,
        pixel_size_nm: PIXEL_NM,
        seed: 32,
    });
    let movie = PaintMovie::new(PaintSpec {
        sites_px: sites.clone(),
        frames: FRAMES,
        mean_on_frames: 3.0,
        mean_off_frames: 600.0,
        photons: (2000.0, 2000.0),
        background: (30.0, 50.0),
        sigma_px: 230.0 / 2.354_820_045 / PIXEL_NM,
        drift_px: (0..FRAMES)
            .map(|f| {
                let (x, y) = drift_nm(f);
                (x / PIXEL_NM, y / PIXEL_NM)
            })
            .collect(),
        seed: 33,
    })
    .unwrap();
    let (mut raw, mut truth, mut frames) = (vec![0u16; SIDE_PX * SIDE_PX], Vec::new(), Vec::new());
    for f in 0..FRAMES {
        movie.render(&cam, f, PIXEL_NM, &mut raw, &mut truth);
        frames.push(raw.iter().map(|&v| v as f32).collect::<Vec<f32>>());
    }
    let mut src = MemorySource {
        width: SIDE_PX,
        height: SIDE_PX,
        frames,
    };
    let roi = cam.measured().for_roi(0, 0, SIDE_PX, SIDE_PX).unwrap();
    let cfg = LocalizeConfig {
        pixel_size_nm: PIXEL_NM,
        threads: 2,
        ..LocalizeConfig::default()
    };
    let mut locs: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut src, &roi, &cfg, &mut locs, |_, _| {}).unwrap();
    let locs: Vec<Localization> = locs.into_iter().filter(|l| l.status.trusted()).collect();
    println!("{} true emitter-frames, {} localizations", truth.len(), locs.len());
    assert!(locs.len() as f64 > 0.9 * truth.len() as f64);

    // Drift: recovered within 5 nm rms over every frame.
    let d = estimate(
        &locs,
        &DriftSpec {
            segments: 12,
            bin_nm: 10.0,
            max_drift_nm: 600.0,
            threads: 2,
        },
    )
    .unwrap();
    let mut se = 0.0;
    for f in 0..FRAMES {
        let (ex, ey) = d.at(f);
        let (tx, ty) = drift_nm(f);
        se += (ex - tx).powi(2) + (ey - ty).powi(2);
    }
    let drift_rms = (se / FRAMES as f64).sqrt();
    println!(
        "drift: rms error {drift_rms:.2} nm over {FRAMES} frames (residual {:.2} nm)",
        d.residual_rms_nm
    );
    assert!(drift_rms < 5.0, "{drift_rms}");
    let fixed = d.apply(&locs);

    // Merging: one localization per on-event (those seen at all).
    let (events, _) = merge(&fixed, &MergeSpec::default()).unwrap();
    let seen = movie
        .events
        .iter()
        .filter(|e| {
            locs.iter()
                .any(|l| l.frame >= e.first && l.frame <= e.last && near_site(l, &sites, e.site, &movie))
        })
        .count();
    let ratio = events.len() as f64 / seen as f64;
    println!(
        "merge: {} localizations → {} events; {} true on-events seen ({} in all), ratio {ratio:.3}",
        fixed.len(),
        events.len(),
        seen,
        movie.events.len()
    );
    assert!((ratio - 1.0).abs() <= 0.15, "{ratio}");
    // Precision: single-frame errors against the sites, and merged events
    // of n frames against single-frame / √n — on the table corrected by the
    // true drift, since an event's frames share the residual drift error
    // (here ~3 nm), which merging cannot average away.
    let exact: Vec<Localization> = locs
        .iter()
        .map(|l| {
            let (dx, dy) = drift_nm(l.frame);
            Localization {
                x_nm: l.x_nm - dx,
                y_nm: l.y_nm - dy,
                ..*l
            }
        })
        .collect();
    let (exact_events, _) = merge(&exact, &MergeSpec::default()).unwrap();
    let site_nm: Vec<(f64, f64)> = sites.iter().map(|&(x, y)| (x * PIXEL_NM, y * PIXEL_NM)).collect();
    let err2 = |x: f64, y: f64| {
        site_nm
            .iter()
            .map(|&(sx, sy)| (x - sx).powi(2) + (y - sy).powi(2))
            .fold(f64::INFINITY, f64::min)
    };
    // Medians, not RMS: a few events have two spots of a ruler bound at
    // once, fitted as one emitter between them (~20 nm off), and one such
    // error moves an RMS over a few hundred events by 10 %. The 2-D error of
    // a Gaussian position has a Rayleigh distribution, whose median is
    // 1.177 σ and scatters by 0.72/√m of itself over m samples.
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let single = median(exact.iter().map(|l| err2(l.x_nm, l.y_nm).sqrt()).collect());
    println!(
        "single-frame median error {single:.2} nm over {} localizations",
        exact.len()
    );
    for n in [2u32, 3, 4] {
        let e: Vec<f64> = exact_events
            .iter()
            .filter(|e| e.detections == n)
            .map(|e| err2(e.loc.x_nm, e.loc.y_nm).sqrt())
            .collect();
        let m = e.len();
        let (got, want) = (median(e), single / f64::from(n).sqrt());
        println!("events of {n} frames: {m}, median error {got:.2} nm, single/√n {want:.2} nm");
        assert!(m > 30);
        assert!(
            (got / want - 1.0).abs() < 3.0 * 0.72 / (m as f64).sqrt(),
            "{n}: {got} vs {want}"
        );
    }

    // Render at 2 nm and read each ruler's profile along its axis: three
    // maxima 40 nm apart, each above the dips between them.
    let img = render(
        &fixed,
        &RenderSpec {
            pixel_nm: 2.0,
            region_nm: Some([0.0, 0.0, SIDE_PX as f64 * PIXEL_NM, SIDE_PX as f64 * PIXEL_NM]),
            method: Method::Gaussian { sigma_nm: None },
            threads: 2,
        },
    )
    .unwrap();
    let at = |x: f64, y: f64| {
        let c = ((x - img.origin_nm.0) / img.pixel_nm) as usize;
        let r = ((y - img.origin_nm.1) / img.pixel_nm) as usize;
        img.data.get(r * img.width + c).copied().unwrap_or(0.0) as f64
    };
    let mut profile = vec![0.0; 61];
    for &((cx, cy), (ux, uy)) in &rulers {
        let (cx, cy) = (cx * PIXEL_NM, cy * PIXEL_NM);
        for (k, p) in profile.iter_mut().enumerate() {
            let t = (k as f64 - 30.0) * 2.0;
            // Average across the ruler too (±6 nm), so the profile is smooth.
            for s in [-6.0, -3.0, 0.0, 3.0, 6.0] {
                *p += at(cx + t * ux - s * uy, cy + t * uy + s * ux);
            }
        }
    }
    let v = |t: f64| profile[(t / 2.0 + 30.0).round() as usize];
    println!(
        "profile along the rulers (nm: value): {}",
        (0..61)
            .step_by(5)
            .map(|k| format!("{}: {:.0}", (k as f64 - 30.0) * 2.0, profile[k]))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let peak = v(-40.0).min(v(0.0)).min(v(40.0));
    assert!(
        v(-20.0) < 0.7 * peak && v(20.0) < 0.7 * peak,
        "dips {} {} vs peaks {} {} {}",
        v(-20.0),
        v(20.0),
        v(-40.0),
        v(0.0),
        v(40.0)
    );
    assert!(v(-60.0) < 0.3 * peak && v(60.0) < 0.3 * peak);
}

/// Whether `l` lies within 150 nm of `site` at its frame's drift.
fn near_site(l: &Localization, sites: &[(f64, f64)], site: usize, movie: &PaintMovie) -> bool {
    let (dx, dy) = movie.drift_px(l.frame);
    let (x, y) = ((sites[site].0 + dx) * PIXEL_NM, (sites[site].1 + dy) * PIXEL_NM);
    (l.x_nm - x).hypot(l.y_nm - y) < 150.0
}
