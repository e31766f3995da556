//! Simulated experiments: one scene localized on a uniform sensor, and on
//! an sCMOS sensor with and without the camera maps (the paper's §4).

use crate::eval::{error_stats, match_locs, truth_crlb, DetectionScore, ErrorStats};
use crate::{localize, LocalizeConfig, PipelineError};
use smlm_core::{Camera, Localization, MemorySource, TruthRow};
use smlm_sim::{BadPixel, CameraSpec, Layout, Scene, SceneSpec, SimCamera};

/// How a scene is localized.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arm {
    /// The same emitters on a sensor with the median properties everywhere.
    Uniform,
    /// sCMOS sensor, fitted with its maps (eq. 3, 9).
    Corrected,
    /// sCMOS sensor, fitted with the median offset and variance, no flat (the fallback).
    Uncorrected,
}

impl Arm {
    pub fn label(self) -> &'static str {
        match self {
            Arm::Uniform => "uniform sensor",
            Arm::Corrected => "sCMOS, corrected",
            Arm::Uncorrected => "sCMOS, uncorrected",
        }
    }
}

/// One arm's result.
#[derive(Debug, Clone)]
pub struct ArmResult {
    pub arm: Arm,
    pub detection: DetectionScore,
    pub errors: ErrorStats,
    pub converged: usize,
    pub seconds: f64,
}

/// A simulated movie in memory with its truth and its sensor.
pub struct SimMovie {
    pub source: MemorySource,
    pub truth: Vec<TruthRow>,
    pub sensor: SimCamera,
    pub scene: Scene,
}

/// Simulates `scene` on `camera` into memory.
pub fn simulate(camera: &CameraSpec, scene: &SceneSpec) -> Result<SimMovie, String> {
    let mut sensor = SimCamera::new(camera);
    let scene = Scene::new(scene.clone(), &mut sensor)?;
    let (w, h) = (camera.width, camera.height);
    let mut s = scene.scratch();
    let mut raw = vec![0u16; w * h];
    let mut truth = Vec::new();
    let mut frames = Vec::with_capacity(scene.spec.frames);
    for i in 0..scene.spec.frames {
        scene.render(&sensor, i, &mut s, &mut raw, &mut truth);
        frames.push(raw.iter().map(|&v| v as f32).collect());
    }
    Ok(SimMovie {
        source: MemorySource {
            width: w,
            height: h,
            frames,
        },
        truth,
        sensor,
        scene,
    })
}

/// Localizes a simulated movie with a given camera model and scores it.
pub fn score(
    movie: &mut SimMovie,
    fit_camera: &Camera,
    cfg: &LocalizeConfig,
    radius_nm: f64,
) -> Result<(Vec<Localization>, DetectionScore, ErrorStats, f64), PipelineError> {
    let (w, h) = (movie.source.width, movie.source.height);
    let roi = fit_camera.for_roi(0, 0, w, h)?;
    let mut locs: Vec<Localization> = Vec::new();
    let s = localize(&mut movie.source, &roi, cfg, &mut locs, |_, _| {})?;
    let true_cam = movie.sensor.measured().for_roi(0, 0, w, h)?;
    let sigma_px = movie.scene.spec.psf.sigma_nm() / cfg.pixel_size_nm;
    let crlb = truth_crlb(&movie.truth, &true_cam, cfg.pixel_size_nm, sigma_px, cfg.roi_half_size);
    let good: Vec<Localization> = locs.clone();
    let (pairs, det) = match_locs(&movie.truth, &good, radius_nm);
    let err = error_stats(&movie.truth, &good, &pairs, Some(&crlb));
    Ok((locs, det, err, s.seconds))
}

/// Runs the arms of one experiment: `camera` is the sCMOS sensor (the
/// uniform arm uses its median values), `scene` the emitters.
pub fn run_arms(
    camera: &CameraSpec,
    scene: &SceneSpec,
    cfg: &LocalizeConfig,
    arms: &[Arm],
) -> Result<Vec<ArmResult>, String> {
    let radius_nm = 2.0 * cfg.pixel_size_nm;
    let mut out = Vec::new();
    let mut scmos: Option<SimMovie> = None;
    for &arm in arms {
        let res = if arm == Arm::Uniform {
            let cam = CameraSpec {
                uniform: true,
                ..camera.clone()
            };
            let sc = SceneSpec {
                bad_pixel: None,
                ..scene.clone()
            };
            let mut m = simulate(&cam, &sc)?;
            let fit_cam = m.sensor.measured();
            score(&mut m, &fit_cam, cfg, radius_nm)
        } else {
            if scmos.is_none() {
                scmos = Some(simulate(camera, scene)?);
            }
            let m = scmos.as_mut().expect("simulated above");
            let measured = m.sensor.measured();
            let fit_cam = if arm == Arm::Corrected {
                measured
            } else {
                measured.medians()
            };
            score(m, &fit_cam, cfg, radius_nm)
        }
        .map_err(|e| e.to_string())?;
        let (locs, detection, errors, seconds) = res;
        out.push(ArmResult {
            arm,
            detection,
            errors,
            converged: locs.iter().filter(|l| l.converged()).count(),
            seconds,
        });
    }
    Ok(out)
}

/// The demo's cases: (title, camera, scene).
pub fn demo_cases(frames: usize, seed: u64) -> Vec<(String, CameraSpec, SceneSpec)> {
    let camera = CameraSpec {
        width: 128,
        height: 128,
        seed,
        ..CameraSpec::default()
    };
    let base = SceneSpec {
        frames,
        layout: Layout::Grid { spacing_px: 16.0 },
        seed: seed + 1,
        ..SceneSpec::default()
    };
    vec![
        (
            "typical sCMOS maps; 1000 photons, background 20 e⁻/px".to_string(),
            camera.clone(),
            SceneSpec {
                background: (20.0, 20.0),
                ..base.clone()
            },
        ),
        (
            "a 20 e⁻ read-noise pixel 2 px left of each emitter; 1000 photons, background 5 e⁻/px (paper Fig. 3)"
                .to_string(),
            camera.clone(),
            SceneSpec {
                background: (5.0, 5.0),
                bad_pixel: Some(BadPixel {
                    dx: -2,
                    dy: 0,
                    read_noise_e: Some(20.0),
                    excess_offset_adu: None,
                }),
                ..base.clone()
            },
        ),
        (
            "a hot pixel of +400 ADU 2 px left of each emitter; 1000 photons, background 100 e⁻/px (paper Fig. 5)"
                .to_string(),
            camera,
            SceneSpec {
                background: (100.0, 100.0),
                bad_pixel: Some(BadPixel {
                    dx: -2,
                    dy: 0,
                    read_noise_e: None,
                    excess_offset_adu: Some(400.0),
                }),
                ..base
            },
        ),
    ]
}

/// A plain-text table of arm results.
pub fn format_table(title: &str, rows: &[ArmResult]) -> String {
    let mut s = format!("{title}\n");
    s.push_str(&format!(
        "  {:<20} {:>8} {:>8} {:>6} {:>9} {:>9} {:>8} {:>10} {:>7} {:>9}\n",
        "", "σx [nm]", "σy [nm]", "σx/σy", "bias x", "bias y", "CRLB x", "RMSE/CRLB", "recall", "precision"
    ));
    for r in rows {
        let e = &r.errors;
        s.push_str(&format!(
            "  {:<20} {:>8.2} {:>8.2} {:>6.2} {:>9.2} {:>9.2} {:>8.2} {:>10.3} {:>7.3} {:>9.3}\n",
            r.arm.label(),
            e.sd_x_nm,
            e.sd_y_nm,
            e.sd_x_nm / e.sd_y_nm,
            e.bias_x_nm,
            e.bias_y_nm,
            e.crlb_x_nm,
            e.rmse_x_nm / e.crlb_x_nm,
            r.detection.recall(),
            r.detection.precision()
        ));
    }
    s
}
