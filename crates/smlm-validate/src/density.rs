//! Multi-emitter fitting at high density (beyond the paper; issue 12 §2):
//! simulated sCMOS movies of emitters at random positions (no minimum
//! distance) at 0.5, 1, 2 and 5 emitters/µm² per frame, 100 nm pixels,
//! 1000–5000 photons on 10 e⁻/px, localized one emitter per ROI and with
//! `--multi-emitter`, scored as the SMLM challenge does (Sage et al., Nat.
//! Methods 2019): Jaccard index with a 250 nm tolerance, lateral RMSE and
//! efficiency.

use crate::figure::{Check, Figure, Plot, Scale, Table};
use smlm_core::{Localization, MemorySource};
use smlm_pipeline::eval::{match_locs, pulls, scene_crlb, score_matches, DensityScore, Pulls};
use smlm_pipeline::{LocalizeConfig, MultiEmitter};
use smlm_plot::{LinePlot, Series, Style};
use smlm_sim::{CameraSpec, Layout, Psf, Scene, SceneSpec, SimCamera};

const PIXEL_NM: f64 = 100.0;
const SIDE_PX: usize = 96;
const MARGIN_PX: f64 = 4.0;
/// The SMLM challenge's matching tolerance (nm).
pub const TOLERANCE_NM: f64 = 250.0;
/// The densities (emitters/µm² per frame).
pub const DENSITIES: [f64; 4] = [0.5, 1.0, 2.0, 5.0];

/// One density's scores, single- and multi-emitter, and the true emitters.
#[derive(Debug, Clone, Copy)]
pub struct DensityRow {
    pub density_um2: f64,
    pub emitters: usize,
    pub single: DensityScore,
    pub multi: DensityScore,
    /// The multi-emitter fits' errors in units of each true emitter's CRLB
    /// given its true neighbours ([`scene_crlb`]).
    pub multi_pulls: Pulls,
    /// Each run's localizer summary (candidates, rows written, seconds).
    pub single_run: smlm_pipeline::Summary,
    pub multi_run: smlm_pipeline::Summary,
}

/// Simulates and scores one density over `frames` frames.
pub fn run_density(density_um2: f64, frames: usize, seed: u64, threads: usize) -> Result<DensityRow, String> {
    let mut cam = SimCamera::new(&CameraSpec {
        width: SIDE_PX,
        height: SIDE_PX,
        seed,
        ..CameraSpec::default()
    });
    let side_um = (SIDE_PX as f64 - 2.0 * MARGIN_PX) * PIXEL_NM / 1000.0;
    let scene = Scene::new(
        SceneSpec {
            frames,
            pixel_size_nm: PIXEL_NM,
            layout: Layout::Random {
                per_frame: density_um2 * side_um * side_um,
                min_distance_px: 0.0,
            },
            psf: Psf::from_fwhm_nm(230.0),
            photons: (1000.0, 5000.0),
            background: (10.0, 10.0),
            on_probability: 1.0,
            margin_px: MARGIN_PX,
            bad_pixel: None,
            seed: seed + 1,
        },
        &mut cam,
    )?;
    let mut s = scene.scratch();
    let (mut raw, mut truth, mut movie) = (vec![0u16; SIDE_PX * SIDE_PX], Vec::new(), Vec::new());
    for f in 0..frames {
        scene.render(&cam, f, &mut s, &mut raw, &mut truth);
        movie.push(raw.iter().map(|&v| v as f32).collect());
    }
    let mut src = MemorySource {
        width: SIDE_PX,
        height: SIDE_PX,
        frames: movie,
    };
    let roi = cam
        .measured()
        .for_roi(0, 0, SIDE_PX, SIDE_PX)
        .map_err(|e| e.to_string())?;
    let sigma_px = 230.0 / 2.354_820_045 / PIXEL_NM;
    let half = LocalizeConfig::auto_roi_half_size(sigma_px);
    let bound = scene_crlb(&truth, &roi, PIXEL_NM, sigma_px, half);
    type Scored = (DensityScore, Pulls, smlm_pipeline::Summary);
    let mut run = |multi: Option<MultiEmitter>| -> Result<Scored, String> {
        let cfg = LocalizeConfig {
            pixel_size_nm: PIXEL_NM,
            roi_half_size: half,
            threads,
            // As `smlm localize --multi-emitter`: 1 px, else 3.
            min_distance_px: if multi.is_some() { 1 } else { 3 },
            multi,
            ..LocalizeConfig::default()
        };
        let mut locs: Vec<Localization> = Vec::new();
        let s = smlm_pipeline::localize(&mut src, &roi, &cfg, &mut locs, |_, _| {}).map_err(|e| e.to_string())?;
        let (pairs, det) = match_locs(&truth, &locs, TOLERANCE_NM);
        let pulled = multi.is_some().then(|| pulls(&truth, &locs, &pairs, &bound));
        Ok((score_matches(&truth, &locs, &pairs, det), pulled.unwrap_or_default(), s))
    };
    let (single, _, single_run) = run(None)?;
    let (multi, multi_pulls, multi_run) = run(Some(MultiEmitter::default()))?;
    Ok(DensityRow {
        density_um2,
        emitters: truth.len(),
        single,
        multi,
        multi_pulls,
        single_run,
        multi_run,
    })
}

/// The study as a report figure: a table, Jaccard and efficiency against
/// density, and the checks at 2 emitters/µm².
pub fn fig_multi(scale: Scale, threads: usize) -> Figure {
    let frames = match scale {
        Scale::Quick => 6,
        Scale::Full => 40,
    };
    let mut rows = Vec::new();
    let mut checks = Vec::new();
    for (i, &d) in DENSITIES.iter().enumerate() {
        match run_density(d, frames, 80 + i as u64, threads) {
            Ok(r) => rows.push(r),
            Err(e) => checks.push(Check {
                name: format!("{d} emitters/µm² simulated and localized"),
                passed: false,
                detail: e,
                informational: false,
            }),
        }
    }
    let mut table = Table {
        file: "multi_emitter_density.csv".into(),
        columns: [
            "density [1/um2]",
            "emitters",
            "single jaccard [%]",
            "single rmse [nm]",
            "single rmse/crlb",
            "single efficiency",
            "multi jaccard [%]",
            "multi rmse [nm]",
            "multi rmse/crlb",
            "multi efficiency",
            "multi pull rms",
            "multi pull rms 1% trimmed",
            "multi gross [%]",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        rows: Vec::new(),
    };
    for r in &rows {
        let (a, b) = (r.single, r.multi);
        table.rows.push(vec![
            r.density_um2,
            r.emitters as f64,
            a.jaccard_pct,
            a.rmse_nm,
            a.rmse_over_crlb,
            a.efficiency,
            b.jaccard_pct,
            b.rmse_nm,
            b.rmse_over_crlb,
            b.efficiency,
            r.multi_pulls.rms,
            r.multi_pulls.rms_trimmed_1pct,
            100.0 * r.multi_pulls.gross_share,
        ]);
        if r.density_um2 == 2.0 {
            checks.push(Check {
                name: "multi-emitter fitting raises the Jaccard index by ≥ 10 points at 2 emitters/µm²".into(),
                passed: b.jaccard_pct >= a.jaccard_pct + 10.0,
                detail: format!("{:.1} → {:.1} %", a.jaccard_pct, b.jaccard_pct),
                informational: false,
            });
            checks.push(Check {
                name: "lateral RMSE ≤ 1.2 × the CRLB at 2 emitters/µm² (each fit against the bound of its true emitter given its true neighbours)".into(),
                passed: r.multi_pulls.rms <= 1.2,
                detail: format!(
                    "rms {:.2}, {:.2} without the worst 1 %; {:.1} % of the fits more than 4 × their bound off (close pairs fitted as one, clusters shared unevenly)",
                    r.multi_pulls.rms,
                    r.multi_pulls.rms_trimmed_1pct,
                    100.0 * r.multi_pulls.gross_share
                ),
                informational: false,
            });
            checks.push(Check {
                name: "lateral RMSE ≤ 1.2 × the rms CRLB the fits report at 2 emitters/µm² (a ratio of sums, as the SMLM challenge scores it)".into(),
                passed: b.rmse_over_crlb <= 1.2,
                detail: format!("RMSE/CRLB = {:.2} ({:.1} nm)", b.rmse_over_crlb, b.rmse_nm),
                informational: false,
            });
        }
    }
    let pts = |f: &dyn Fn(&DensityRow) -> f64| rows.iter().map(|r| (r.density_um2, f(r))).collect::<Vec<_>>();
    let series = vec![
        Series::new("Jaccard, single", pts(&|r| r.single.jaccard_pct), Style::Dashed).with_color(0),
        Series::new("Jaccard, multi", pts(&|r| r.multi.jaccard_pct), Style::LinePoints).with_color(0),
        Series::new("efficiency, single", pts(&|r| r.single.efficiency), Style::Dashed).with_color(1),
        Series::new("efficiency, multi", pts(&|r| r.multi.efficiency), Style::LinePoints).with_color(1),
    ];
    Figure {
        id: "multi",
        title: "Multi-emitter fitting at high density (single vs --multi-emitter)".into(),
        paper: "The WLS approach \"is compatible with 2D, 3D and multi-emitter localization\" (not evaluated in the paper); scores of the SMLM challenge 2016 (Sage et al. 2019).".into(),
        tables: vec![table],
        plots: vec![Plot::Line(
            "multi_emitter_density.png".into(),
            LinePlot {
                title: "Jaccard (250 nm) and lateral efficiency vs density (dashed: single-emitter)".into(),
                x_label: "emitters per µm² per frame".into(),
                y_label: "%".into(),
                log_x: true,
                series,
                ..Default::default()
            },
        )],
        checks,
        seconds: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quick_figure_has_every_density_and_passes_its_checks() {
        let f = fig_multi(Scale::Quick, 2);
        assert_eq!(f.tables[0].rows.len(), DENSITIES.len());
        assert!(f.checks.iter().any(|c| !c.informational));
        for c in &f.checks {
            assert!(!c.failed(), "{}: {}", c.name, c.detail);
        }
        // Multi-emitter fitting finds more at every density.
        assert!(f.tables[0].rows.iter().all(|r| r[6] > r[2]), "{:?}", f.tables[0].rows);
    }
}
