//! Emitters, PSF and frames.

use crate::camera::SimCamera;
use rand::RngExt;
use smlm_core::TruthRow;
use smlm_fit::Gauss2d;

/// Where emitters are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Layout {
    /// Fixed emitters on a square grid (px spacing), each at a random
    /// sub-pixel position drawn once; they blink but do not move.
    Grid { spacing_px: f64 },
    /// Fresh random positions every frame: Poisson(`per_frame`) emitters at
    /// least `min_distance_px` apart.
    Random { per_frame: f64, min_distance_px: f64 },
}

/// The true PSF.
#[derive(Debug, Clone)]
pub enum Psf {
    /// Pixel-integrated isotropic Gaussian of standard deviation σ (nm).
    Gaussian { sigma_nm: f64 },
    /// High-NA scalar PSF in focus (a model mismatch for Gaussian fits).
    Scalar(std::sync::Arc<crate::ScalarPsf>),
    /// The astigmatic 3-D Gaussian of a calibration, emitters at z drawn
    /// uniformly in `z_nm` (nm) every time they are on; `pixel_size_nm`
    /// is the calibration's (its widths are in px).
    Astigmatic {
        cal: smlm_fit::AstigCalibration,
        z_nm: (f64, f64),
        pixel_size_nm: f64,
    },
    /// The scalar pupil-function PSF with defocus and astigmatism
    /// ([`crate::PupilPsf`], neither a Gaussian nor a spline: real data's
    /// model mismatch), emitters at z drawn uniformly in `z_nm` (nm).
    Pupil {
        psf: std::sync::Arc<crate::PupilPsf>,
        z_nm: (f64, f64),
    },
    /// A cubic-spline PSF (a calibration's), emitters at z drawn uniformly
    /// in `z_nm` (nm); `widest_px` sizes the render window.
    Spline {
        psf: std::sync::Arc<smlm_fit::SplinePsf>,
        z_nm: (f64, f64),
        pixel_size_nm: f64,
        widest_px: f64,
    },
}

impl Psf {
    /// σ (nm) of the Gaussian of the same FWHM.
    pub fn sigma_nm(&self) -> f64 {
        match self {
            Psf::Gaussian { sigma_nm } => *sigma_nm,
            Psf::Scalar(p) => p.equivalent_sigma_nm(),
            // The round width (geometric mean) in the middle of the z range.
            Psf::Astigmatic {
                cal,
                z_nm,
                pixel_size_nm,
            } => {
                let z = 0.5 * (z_nm.0 + z_nm.1);
                (cal.x.sigma(z).0 * cal.y.sigma(z).0).sqrt() * pixel_size_nm
            }
            Psf::Pupil { psf, z_nm } => {
                let (sx, sy) = psf.widths_px(0.5 * (z_nm.0 + z_nm.1)).unwrap_or((1.0, 1.0));
                (sx * sy).sqrt() * psf.spec().pixel_nm
            }
            Psf::Spline {
                widest_px,
                pixel_size_nm,
                ..
            } => widest_px * pixel_size_nm,
        }
    }

    /// σ of the PSF (nm): FWHM = 2√(2 ln 2)·σ.
    pub fn from_fwhm_nm(fwhm_nm: f64) -> Psf {
        Psf::Gaussian {
            sigma_nm: fwhm_nm / (2.0 * (2.0f64 * std::f64::consts::LN_2).sqrt()),
        }
    }
}

/// A special pixel placed at (dx, dy) px from each grid emitter's pixel
/// (paper Figs 3 and 5).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BadPixel {
    pub dx: i64,
    pub dy: i64,
    /// Read noise of the pixel (e⁻ rms).
    pub read_noise_e: Option<f64>,
    /// Excess offset from dark current (ADU); its noise variance equals the dark signal.
    pub excess_offset_adu: Option<f64>,
}

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SceneSpec {
    pub frames: usize,
    pub pixel_size_nm: f64,
    pub layout: Layout,
    pub psf: Psf,
    /// Photons per emitter per frame (e⁻): fixed if lo == hi, else log-uniform.
    pub photons: (f64, f64),
    /// Background (e⁻ per pixel per frame): fixed if lo == hi, else uniform per frame.
    pub background: (f64, f64),
    /// Probability that an emitter is on in a frame (blinking).
    pub on_probability: f64,
    /// Emitters stay this far from the edge (px).
    pub margin_px: f64,
    pub bad_pixel: Option<BadPixel>,
    pub seed: u64,
}

impl Default for SceneSpec {
    fn default() -> Self {
        SceneSpec {
            frames: 100,
            pixel_size_nm: 70.0,
            layout: Layout::Grid { spacing_px: 16.0 },
            psf: Psf::from_fwhm_nm(230.0),
            photons: (1000.0, 1000.0),
            background: (20.0, 20.0),
            on_probability: 1.0,
            margin_px: 8.0,
            bad_pixel: None,
            seed: 1,
        }
    }
}

/// A ready scene: fixed emitter positions (grid) and the spec.
#[derive(Debug, Clone)]
pub struct Scene {
    pub spec: SceneSpec,
    /// Grid emitters (px, frame coordinates); empty for random layouts.
    pub emitters: Vec<(f64, f64)>,
}

/// Reusable per-thread buffers for [`Scene::render`].
#[derive(Debug, Clone)]
pub struct Scratch {
    mu: Vec<f64>,
    win: Vec<f64>,
    model: Gauss2d,
}

impl Scene {
    /// Places the emitters and, if asked, a bad pixel next to each (which
    /// changes `cam`). Errors describe impossible requests.
    pub fn new(spec: SceneSpec, cam: &mut SimCamera) -> Result<Scene, String> {
        let (w, h) = (cam.width as f64, cam.height as f64);
        if spec.frames == 0 {
            return Err("the number of frames must be at least 1".into());
        }
        if !(spec.pixel_size_nm > 0.0) {
            return Err(format!("pixel size must be positive, got {} nm", spec.pixel_size_nm));
        }
        let (plo, phi) = spec.photons;
        if !(plo > 0.0 && phi >= plo) || !(spec.background.0 >= 0.0 && spec.background.1 >= spec.background.0) {
            return Err("photons must be > 0 and background ≥ 0, with lo ≤ hi".into());
        }
        if 2.0 * spec.margin_px >= w.min(h) {
            return Err(format!(
                "the frame ({w}×{h} px) is too small for a {} px margin",
                spec.margin_px
            ));
        }
        if let Psf::Pupil { psf, z_nm } = &spec.psf {
            if (psf.spec().pixel_nm - spec.pixel_size_nm).abs() > 1e-9 * spec.pixel_size_nm {
                return Err(format!(
                    "the pupil PSF is sampled at {} nm pixels but the scene's are {} nm",
                    psf.spec().pixel_nm,
                    spec.pixel_size_nm
                ));
            }
            if !(z_nm.0 <= z_nm.1 && z_nm.0.is_finite() && z_nm.1.is_finite()) {
                return Err(format!(
                    "the z range must be LO:HI with LO ≤ HI, got {}:{}",
                    z_nm.0, z_nm.1
                ));
            }
            if psf.max_window_px() < smlm_fit::gauss2d::MAX_SIDE {
                return Err(format!(
                    "the pupil PSF repeats every {:.0} px: sample the pupil more finely",
                    psf.alias_period_px()
                ));
            }
        }
        let mut emitters = Vec::new();
        let mut rng = crate::stream(spec.seed, 2, 0);
        match spec.layout {
            Layout::Grid { spacing_px } => {
                if !(spacing_px >= 1.0) {
                    return Err(format!("grid spacing must be ≥ 1 px, got {spacing_px}"));
                }
                let mut y = spec.margin_px;
                while y + 1.0 <= h - spec.margin_px {
                    let mut x = spec.margin_px;
                    while x + 1.0 <= w - spec.margin_px {
                        let jx: f64 = rng.random();
                        let jy: f64 = rng.random();
                        emitters.push((x.floor() + jx, y.floor() + jy));
                        x += spacing_px;
                    }
                    y += spacing_px;
                }
                if emitters.is_empty() {
                    return Err("no grid emitter fits in the frame".into());
                }
            }
            Layout::Random {
                per_frame,
                min_distance_px,
            } => {
                if !(per_frame > 0.0 && per_frame.is_finite()) {
                    return Err("emitters per frame must be positive".into());
                }
                // Random sequential packing fills at most ~half the area with discs.
                let area = (w - 2.0 * spec.margin_px) * (h - 2.0 * spec.margin_px);
                let most = 0.5 * area / (std::f64::consts::FRAC_PI_4 * min_distance_px.max(0.5).powi(2));
                if per_frame > most {
                    return Err(format!(
                        "{per_frame} emitters per frame do not fit {min_distance_px} px apart in this frame (at most ~{most:.0})"
                    ));
                }
                if spec.bad_pixel.is_some() {
                    return Err(
                        "a bad pixel next to each emitter needs the grid layout (emitters that stay put)".into(),
                    );
                }
            }
        }
        if let Some(bp) = spec.bad_pixel {
            let ok = |v: Option<f64>| v.is_none_or(|v| v.is_finite() && v >= 0.0);
            if !ok(bp.read_noise_e) || !ok(bp.excess_offset_adu) {
                return Err("the bad pixel's read noise and excess offset must be finite and ≥ 0".into());
            }
            for &(x, y) in &emitters {
                let c = x.floor() as i64 + bp.dx;
                let r = y.floor() as i64 + bp.dy;
                if c < 0 || r < 0 || c >= cam.width as i64 || r >= cam.height as i64 {
                    continue;
                }
                let i = r as usize * cam.width + c as usize;
                if let Some(rn) = bp.read_noise_e {
                    cam.read_var_e2[i] = (rn * rn) as f32;
                }
                if let Some(ex) = bp.excess_offset_adu {
                    cam.dark_e[i] = (ex * cam.gain_e_per_adu) as f32;
                }
            }
        }
        Ok(Scene { spec, emitters })
    }

    pub fn scratch(&self) -> Scratch {
        Scratch {
            mu: Vec::new(),
            win: Vec::new(),
            model: Gauss2d::exact(1.0),
        }
    }

    fn sigma_px(&self) -> f64 {
        self.spec.psf.sigma_nm() / self.spec.pixel_size_nm
    }

    /// Makes frame `index` (0-based): appends its truth and writes uint16 ADU.
    pub fn render(&self, cam: &SimCamera, index: usize, s: &mut Scratch, out: &mut [u16], truth: &mut Vec<TruthRow>) {
        let (w, h) = (cam.width, cam.height);
        let mut rng = crate::stream(self.spec.seed, 3, index as u64);
        let (blo, bhi) = self.spec.background;
        let bg = if bhi > blo {
            blo + (bhi - blo) * rng.random::<f64>()
        } else {
            blo
        };
        s.mu.clear();
        s.mu.resize(w * h, bg);
        let (plo, phi) = self.spec.photons;
        let draw_photons = |rng: &mut rand_xoshiro::Xoshiro256PlusPlus| {
            if phi > plo {
                (plo.ln() + (phi.ln() - plo.ln()) * rng.random::<f64>()).exp()
            } else {
                plo
            }
        };
        let mut on: Vec<(f64, f64, f64)> = Vec::new();
        let mut zs: Vec<Option<f64>> = Vec::new();
        match self.spec.layout {
            Layout::Grid { .. } => {
                for &(x, y) in &self.emitters {
                    if self.spec.on_probability >= 1.0 || rng.random::<f64>() < self.spec.on_probability {
                        on.push((x, y, draw_photons(&mut rng)));
                    }
                }
            }
            Layout::Random {
                per_frame,
                min_distance_px,
            } => {
                let count = crate::camera::poisson(per_frame, &mut rng) as usize;
                let m = self.spec.margin_px;
                let md2 = min_distance_px * min_distance_px;
                let mut tries = 0;
                while on.len() < count && tries < 100 * count.max(1) {
                    tries += 1;
                    let x = m + (w as f64 - 2.0 * m) * rng.random::<f64>();
                    let y = m + (h as f64 - 2.0 * m) * rng.random::<f64>();
                    if on.iter().all(|&(a, b, _)| (a - x).powi(2) + (b - y).powi(2) >= md2) {
                        on.push((x, y, draw_photons(&mut rng)));
                    }
                }
            }
        }
        // 3-D emitters' z, drawn after their positions (2-D scenes draw the
        // same numbers as before).
        for _ in &on {
            zs.push(match &self.spec.psf {
                Psf::Astigmatic { z_nm: (lo, hi), .. }
                | Psf::Pupil { z_nm: (lo, hi), .. }
                | Psf::Spline { z_nm: (lo, hi), .. } => Some(lo + (hi - lo) * rng.random::<f64>()),
                _ => None,
            });
        }
        let sigma = match &self.spec.psf {
            Psf::Astigmatic { cal, .. } => cal.max_sigma_px(),
            // The widest spot over the range (the wings carry on beyond).
            Psf::Pupil { psf, z_nm } => {
                let w = |z: f64| psf.widths_px(z).map(|(a, b)| a.max(b)).unwrap_or(2.0);
                w(z_nm.0).max(w(z_nm.1)).max(w(0.5 * (z_nm.0 + z_nm.1)))
            }
            Psf::Spline { widest_px, .. } => *widest_px,
            _ => self.sigma_px(),
        };
        // The scalar PSF has rings: render it over a wider window.
        let reach = if matches!(self.spec.psf, Psf::Scalar(_)) {
            8.0
        } else {
            4.0
        };
        let half = ((reach * sigma).ceil() as usize + 1).min(smlm_fit::gauss2d::MAX_SIDE / 2 - 1);
        for (&(x, y, n), &z) in on.iter().zip(&zs) {
            let c0 = (x.floor() as isize - half as isize).max(0) as usize;
            let r0 = (y.floor() as isize - half as isize).max(0) as usize;
            let c1 = ((x.floor() as usize) + half + 1).min(w);
            let r1 = ((y.floor() as usize) + half + 1).min(h);
            let (ww, hh) = (c1 - c0, r1 - r0);
            s.win.clear();
            s.win.resize(ww * hh, 0.0);
            match &self.spec.psf {
                Psf::Gaussian { .. } => {
                    s.model
                        .render(&[x - c0 as f64, y - r0 as f64, n, 0.0, sigma], ww, hh, &mut s.win)
                }
                Psf::Scalar(p) => p.render_add(
                    x - c0 as f64,
                    y - r0 as f64,
                    n,
                    self.spec.pixel_size_nm,
                    ww,
                    hh,
                    &mut s.win,
                ),
                Psf::Pupil { psf, .. } => {
                    // The window lies inside the PSF's alias period (checked in Scene::new).
                    let _ = psf.render_add(x - c0 as f64, y - r0 as f64, z.unwrap_or(0.0), n, ww, hh, &mut s.win);
                }
                Psf::Spline { psf, .. } => smlm_fit::Spline3d::new(psf.clone()).render(
                    &[x - c0 as f64, y - r0 as f64, n, 0.0, z.unwrap_or(0.0)],
                    ww,
                    hh,
                    &mut s.win,
                ),
                Psf::Astigmatic { cal, .. } => {
                    let z = z.unwrap_or(0.0);
                    smlm_fit::Astig3d::exact(cal.x, cal.y, cal.z_range_nm).render(
                        &[x - c0 as f64, y - r0 as f64, n, 0.0, z],
                        ww,
                        hh,
                        &mut s.win,
                    )
                }
            }
            for r in 0..hh {
                for c in 0..ww {
                    s.mu[(r0 + r) * w + c0 + c] += s.win[r * ww + c];
                }
            }
            truth.push(TruthRow {
                frame: index,
                x_nm: x * self.spec.pixel_size_nm,
                y_nm: y * self.spec.pixel_size_nm,
                photons: n,
                background: bg,
                z_nm: z,
            });
        }
        cam.expose(&s.mu, &mut rng, out);
    }
}

impl SimCamera {
    /// A dark frame (no light): offset, dark current and read noise only.
    pub fn dark_frame(&self, seed: u64, index: usize, out: &mut [u16]) {
        let mut rng = crate::stream(seed, 4, index as u64);
        let mu = vec![0.0; self.width * self.height];
        self.expose(&mu, &mut rng, out);
    }

    /// A frame of smooth illumination (`level_e` e⁻ at the centre, falling
    /// to 70 % at the corners), as from a strongly defocused sample.
    pub fn flat_frame(&self, seed: u64, index: usize, level_e: f64, out: &mut [u16]) {
        let mut rng = crate::stream(seed, 5, index as u64);
        let (w, h) = (self.width as f64, self.height as f64);
        let r2max = (w * w + h * h) / 4.0;
        let mut mu = Vec::with_capacity(self.width * self.height);
        for r in 0..self.height {
            for c in 0..self.width {
                let dx = c as f64 + 0.5 - w / 2.0;
                let dy = r as f64 + 0.5 - h / 2.0;
                mu.push(level_e * (1.0 - 0.3 * (dx * dx + dy * dy) / r2max));
            }
        }
        self.expose(&mu, &mut rng, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraSpec;

    #[test]
    fn frames_are_reproducible_and_independent_of_order() {
        let mut cam = SimCamera::new(&CameraSpec {
            width: 64,
            height: 48,
            ..Default::default()
        });
        let scene = Scene::new(
            SceneSpec {
                frames: 3,
                ..Default::default()
            },
            &mut cam,
        )
        .unwrap();
        let mut s = scene.scratch();
        let (mut a, mut b) = (vec![0u16; 64 * 48], vec![0u16; 64 * 48]);
        let mut t = Vec::new();
        scene.render(&cam, 2, &mut s, &mut a, &mut t);
        scene.render(&cam, 0, &mut s, &mut b, &mut t);
        scene.render(&cam, 2, &mut s, &mut b, &mut t);
        assert_eq!(a, b);
        assert_eq!(t.len(), 3 * scene.emitters.len());
    }

    #[test]
    fn mean_signal_matches_photons_background_and_gain() {
        let mut cam = SimCamera::new(&CameraSpec {
            width: 48,
            height: 48,
            uniform: true,
            ..Default::default()
        });
        let spec = SceneSpec {
            frames: 200,
            layout: Layout::Grid { spacing_px: 100.0 },
            margin_px: 20.0,
            photons: (2000.0, 2000.0),
            background: (10.0, 10.0),
            ..Default::default()
        };
        let scene = Scene::new(spec, &mut cam).unwrap();
        assert_eq!(scene.emitters.len(), 1);
        let mut s = scene.scratch();
        let mut f = vec![0u16; 48 * 48];
        let mut t = Vec::new();
        let mut total = 0.0;
        for i in 0..200 {
            scene.render(&cam, i, &mut s, &mut f, &mut t);
            total += f.iter().map(|&v| (v as f64 - 100.0) * 0.5).sum::<f64>();
        }
        let mean = total / 200.0;
        let expect = 2000.0 + 10.0 * 48.0 * 48.0;
        // Shot noise sd of the mean ≈ √(expect/200) ≈ 12 e⁻; rounding adds no bias.
        assert!((mean - expect).abs() < 60.0, "mean {mean} expect {expect}");
    }

    #[test]
    fn bad_pixel_lands_left_of_each_emitter() {
        let mut cam = SimCamera::new(&CameraSpec {
            width: 64,
            height: 64,
            uniform: true,
            ..Default::default()
        });
        let bp = BadPixel {
            dx: -2,
            dy: 0,
            read_noise_e: Some(20.0),
            excess_offset_adu: None,
        };
        let scene = Scene::new(
            SceneSpec {
                bad_pixel: Some(bp),
                ..Default::default()
            },
            &mut cam,
        )
        .unwrap();
        for &(x, y) in &scene.emitters {
            let i = y.floor() as usize * 64 + x.floor() as usize - 2;
            assert_eq!(cam.read_var_e2[i], 400.0);
        }
    }
}
