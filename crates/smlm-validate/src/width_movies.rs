//! The movies of the PSF-width studies (issue 22 §1–2): simulated sCMOS
//! frames whose PSF the localizer is not told, with their ground truth.
//! `examples/psf_width_study.rs` and `examples/multi_width_study.rs` run
//! them at full size; `tests/it/psf_width.rs` at a small one.

use rand::{RngExt, SeedableRng};
use smlm_core::{CameraRoi, MemorySource, TruthRow};
use smlm_sim::{CameraSpec, Layout, Psf, Scene, SceneSpec, SimCamera};

/// A simulated movie, its camera's measured maps and its emitters.
pub struct WidthMovie {
    pub source: MemorySource,
    pub cam: CameraRoi,
    pub truth: Vec<TruthRow>,
    /// The true PSF σ (nm).
    pub sigma_nm: f64,
    pub pixel_size_nm: f64,
}

/// Emitters in pairs 4 px apart on a diagonal (both diagonals in turn):
/// 4 pairs 28 px apart in each 64×64 px frame (the simulator's Gaussian
/// renders at most 64 px a side), a Gaussian PSF of `sigma_nm`, 2 000
/// photons on 20 e⁻/px, 100 nm pixels; every emitter has a neighbour.
pub fn diagonal_pairs(frames: usize, sigma_nm: f64, seed: u64) -> WidthMovie {
    let (w, h, pixel) = (64usize, 64usize, 100.0);
    let s_px = sigma_nm / pixel;
    let cam = SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        seed,
        ..CameraSpec::default()
    });
    let roi = cam.measured().for_roi(0, 0, w, h).expect("maps of the movie's size");
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed + 1);
    let mut model = smlm_fit::Gauss2d::exact(s_px);
    let d = 4.0 / std::f64::consts::SQRT_2;
    let (mut mu, mut spot, mut raw) = (vec![0.0f64; w * h], vec![0.0f64; w * h], vec![0u16; w * h]);
    let (mut movie, mut truth) = (Vec::new(), Vec::new());
    for f in 0..frames {
        mu.iter_mut().for_each(|v| *v = 20.0);
        for k in 0..4 {
            let (x0, y0) = (12.0 + 28.0 * (k % 2) as f64, 12.0 + 28.0 * (k / 2) as f64);
            let (x, y) = (x0 + rng.random::<f64>(), y0 + rng.random::<f64>());
            let sy = if k % 2 == 0 { d } else { -d };
            for (ex, ey) in [(x, y), (x + d, y + sy)] {
                model.render(&[ex, ey, 2000.0, 0.0, s_px], w, h, &mut spot);
                mu.iter_mut().zip(&spot).for_each(|(m, s)| *m += s);
                truth.push(TruthRow {
                    frame: f,
                    x_nm: ex * pixel,
                    y_nm: ey * pixel,
                    photons: 2000.0,
                    background: 20.0,
                    z_nm: None,
                });
            }
        }
        cam.expose(&mu, &mut rng, &mut raw);
        movie.push(raw.iter().map(|&v| v as f32).collect());
    }
    WidthMovie {
        source: MemorySource {
            width: w,
            height: h,
            frames: movie,
        },
        cam: roi,
        truth,
        sigma_nm,
        pixel_size_nm: pixel,
    }
}

/// Settings of [`random_movie`].
#[derive(Debug, Clone, Copy)]
pub struct RandomMovie {
    /// Frame side (px), frames.
    pub side_px: usize,
    pub frames: usize,
    pub pixel_size_nm: f64,
    pub fwhm_nm: f64,
    /// Emitters per µm² per frame at random positions (no minimum distance);
    /// None: isolated, on a grid 6 FWHM apart.
    pub density_um2: Option<f64>,
    /// Photons per emitter (log-uniform) and background (e⁻/px, uniform per frame).
    pub photons: (f64, f64),
    pub background: (f64, f64),
    pub seed: u64,
}

/// A movie of a Gaussian PSF (see [`RandomMovie`]) on a simulated sCMOS camera.
pub fn random_movie(m: &RandomMovie) -> Result<WidthMovie, String> {
    let (side, pixel) = (m.side_px, m.pixel_size_nm);
    let sigma_nm = m.fwhm_nm / smlm_pipeline::psf_width::FWHM_PER_SIGMA;
    let margin = (3.0 * sigma_nm / pixel).max(4.0);
    let layout = match m.density_um2 {
        Some(d) => Layout::Random {
            per_frame: d * ((side as f64 - 2.0 * margin) * pixel / 1000.0).powi(2),
            min_distance_px: 0.0,
        },
        None => Layout::Grid {
            spacing_px: 6.0 * m.fwhm_nm / pixel,
        },
    };
    let mut cam = SimCamera::new(&CameraSpec {
        width: side,
        height: side,
        seed: m.seed,
        ..CameraSpec::default()
    });
    let scene = Scene::new(
        SceneSpec {
            frames: m.frames,
            pixel_size_nm: pixel,
            layout,
            psf: Psf::Gaussian { sigma_nm },
            photons: m.photons,
            background: m.background,
            on_probability: 1.0,
            margin_px: margin,
            bad_pixel: None,
            seed: m.seed + 1,
        },
        &mut cam,
    )?;
    let mut s = scene.scratch();
    let (mut raw, mut truth, mut movie) = (vec![0u16; side * side], Vec::new(), Vec::new());
    for f in 0..m.frames {
        scene.render(&cam, f, &mut s, &mut raw, &mut truth);
        movie.push(raw.iter().map(|&v| v as f32).collect());
    }
    let roi = cam.measured().for_roi(0, 0, side, side).map_err(|e| e.to_string())?;
    Ok(WidthMovie {
        source: MemorySource {
            width: side,
            height: side,
            frames: movie,
        },
        cam: roi,
        truth,
        sigma_nm,
        pixel_size_nm: pixel,
    })
}
