//! Ratiometric multi-colour scenes on a split view: each dye sends a fixed
//! fraction r (its split ratio) of an emitter's photons to channel 2 and
//! 1 − r to channel 1; channel 2 sees the sample through a known affine map
//! (`to_ch1`: channel-2 → channel-1 coordinates, as a registration finds
//! it). Also bead frames (every bead in both channels) for the registration.

use rand::RngExt;
use smlm_core::{Affine, SplitView};
use smlm_fit::Gauss2d;

use crate::camera::SimCamera;

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SplitSpec {
    pub view: SplitView,
    /// Channel-2 → channel-1 map (px): p₁ = A·p₂ + t.
    pub to_ch1: Affine,
    pub pixel_size_nm: f64,
    /// PSF σ (nm) in channel 1; channel 2's is scaled by the map.
    pub sigma_nm: f64,
    /// Split ratio N₂/(N₁ + N₂) of each dye.
    pub dyes: Vec<f64>,
    /// Photons per emitter per frame (e⁻, both channels): fixed if lo == hi, else log-uniform.
    pub photons: (f64, f64),
    /// Background (e⁻ per pixel) in each channel.
    pub background_e: [f64; 2],
    /// Grid spacing (px) of the emitters, in channel 1.
    pub spacing_px: f64,
    /// Emitters stay this far (px) from both channels' edges.
    pub margin_px: f64,
    pub on_probability: f64,
    pub seed: u64,
}

/// One emitter in one frame: position in channel 1 (nm), photons (both
/// channels, e⁻) and dye (1-based).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitTruth {
    pub frame: usize,
    pub x_nm: f64,
    pub y_nm: f64,
    pub photons: f64,
    pub dye: usize,
}

/// A ready split scene: fixed emitters (channel-1 px) and their dyes.
#[derive(Debug, Clone)]
pub struct SplitScene {
    pub spec: SplitSpec,
    /// (x, y, dye index 0-based), channel-1 px.
    pub emitters: Vec<(f64, f64, usize)>,
    to_ch2: Affine,
}

impl SplitScene {
    /// Places a grid of emitters where both channels see them at least
    /// `margin_px` from their edges; dyes drawn at random per emitter.
    pub fn new(spec: SplitSpec) -> Result<SplitScene, String> {
        if spec.dyes.is_empty() || spec.dyes.iter().any(|r| !(0.0..=1.0).contains(r)) {
            return Err("every dye's split ratio must be between 0 and 1".into());
        }
        if !(spec.pixel_size_nm > 0.0 && spec.sigma_nm > 0.0 && spec.spacing_px >= 1.0) {
            return Err("pixel size and PSF width must be positive, the spacing ≥ 1 px".into());
        }
        let (plo, phi) = spec.photons;
        if !(plo > 0.0 && phi >= plo) || spec.background_e.iter().any(|b| !(*b >= 0.0)) {
            return Err("photons must be > 0 (lo ≤ hi) and backgrounds ≥ 0".into());
        }
        let to_ch2 = spec.to_ch1.inverse().ok_or("the channel transform is singular")?;
        let (w, h, m) = (spec.view.width as f64, spec.view.height as f64, spec.margin_px);
        let inside = |x: f64, y: f64| x >= m && y >= m && x <= w - m && y <= h - m;
        let mut rng = crate::stream(spec.seed, 20, 0);
        let mut emitters = Vec::new();
        let mut y = m;
        while y + 1.0 <= h - m {
            let mut x = m;
            while x + 1.0 <= w - m {
                let (px, py) = (x.floor() + rng.random::<f64>(), y.floor() + rng.random::<f64>());
                let dye = rng.random_range(0..spec.dyes.len());
                let (x2, y2) = to_ch2.apply(px, py);
                if inside(px, py) && inside(x2, y2) {
                    emitters.push((px, py, dye));
                }
                x += spec.spacing_px;
            }
            y += spec.spacing_px;
        }
        if emitters.is_empty() {
            return Err("no emitter fits in both channels".into());
        }
        Ok(SplitScene { spec, emitters, to_ch2 })
    }

    /// Frame `index` (ADU) of the movie, appending its truth.
    pub fn render(&self, cam: &SimCamera, index: usize, out: &mut [u16], truth: &mut Vec<SplitTruth>) {
        let mut rng = crate::stream(self.spec.seed, 21, index as u64);
        let (plo, phi) = self.spec.photons;
        let mut spots = Vec::new();
        for &(x, y, dye) in &self.emitters {
            if self.spec.on_probability < 1.0 && rng.random::<f64>() >= self.spec.on_probability {
                continue;
            }
            let n = if phi > plo {
                (plo.ln() + (phi.ln() - plo.ln()) * rng.random::<f64>()).exp()
            } else {
                plo
            };
            spots.push((x, y, n, self.spec.dyes[dye]));
            truth.push(SplitTruth {
                frame: index,
                x_nm: x * self.spec.pixel_size_nm,
                y_nm: y * self.spec.pixel_size_nm,
                photons: n,
                dye: dye + 1,
            });
        }
        self.expose(cam, &spots, &mut rng, out);
    }

    /// A bead frame (ADU): every emitter position a bead of `photons` e⁻
    /// split evenly (multicolour beads), fresh noise per `index`.
    pub fn render_beads(&self, cam: &SimCamera, photons: f64, index: usize, out: &mut [u16]) {
        let mut rng = crate::stream(self.spec.seed, 22, index as u64);
        let spots: Vec<_> = self.emitters.iter().map(|&(x, y, _)| (x, y, photons, 0.5)).collect();
        self.expose(cam, &spots, &mut rng, out);
    }

    /// Renders spots (x, y channel-1 px, photons, ratio) into both channels
    /// on their backgrounds and exposes the frame.
    fn expose(&self, cam: &SimCamera, spots: &[(f64, f64, f64, f64)], rng: &mut impl rand::Rng, out: &mut [u16]) {
        let (fw, fh) = (cam.width, cam.height);
        let v = &self.spec.view;
        let mut mu = vec![0.0; fw * fh];
        for k in 0..2 {
            let (c0, r0) = v.origin[k];
            for r in 0..v.height {
                for c in 0..v.width {
                    mu[(r0 + r) * fw + c0 + c] = self.spec.background_e[k];
                }
            }
        }
        let s1 = self.spec.sigma_nm / self.spec.pixel_size_nm;
        let s2 = s1 * self.to_ch2.det().abs().sqrt();
        let mut g = Gauss2d::exact(s1);
        let mut win = Vec::new();
        for &(x, y, n, ratio) in spots {
            let (x2, y2) = self.to_ch2.apply(x, y);
            for (k, (px, py, nk, s)) in [(x, y, n * (1.0 - ratio), s1), (x2, y2, n * ratio, s2)]
                .into_iter()
                .enumerate()
            {
                let half = ((4.0 * s).ceil() as usize + 1).min(smlm_fit::gauss2d::MAX_SIDE / 2 - 1);
                let (cx, cy) = (px.floor() as isize, py.floor() as isize);
                let c0 = (cx - half as isize).max(0) as usize;
                let r0 = (cy - half as isize).max(0) as usize;
                let c1 = ((cx + half as isize + 1).max(0) as usize).min(v.width);
                let r1 = ((cy + half as isize + 1).max(0) as usize).min(v.height);
                if c1 <= c0 || r1 <= r0 {
                    continue;
                }
                let (ww, hh) = (c1 - c0, r1 - r0);
                win.clear();
                win.resize(ww * hh, 0.0);
                g.render(&[px - c0 as f64, py - r0 as f64, nk, 0.0, s], ww, hh, &mut win);
                let (o0, o1) = v.origin[k];
                for r in 0..hh {
                    for c in 0..ww {
                        mu[(o1 + r0 + r) * fw + o0 + c0 + c] += win[r * ww + c];
                    }
                }
            }
        }
        cam.expose(&mu, rng, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraSpec;
    use smlm_core::SplitLayout;

    #[test]
    fn photons_split_by_the_dye_ratio() {
        let view = SplitLayout::LeftRight.view(128, 64).unwrap();
        let spec = SplitSpec {
            view,
            to_ch1: Affine::similarity(1.0, 0.01, [1.5, -2.0]),
            pixel_size_nm: 100.0,
            sigma_nm: 130.0,
            dyes: vec![0.3, 0.7],
            photons: (5000.0, 5000.0),
            background_e: [0.0, 0.0],
            spacing_px: 12.0,
            margin_px: 6.0,
            on_probability: 1.0,
            seed: 4,
        };
        let cam = SimCamera::new(&CameraSpec {
            width: 128,
            height: 64,
            uniform: true,
            gain_e_per_adu: 1.0,
            read_noise_median_e: 0.0,
            ..CameraSpec::default()
        });
        let sc = SplitScene::new(spec).unwrap();
        assert!(sc.emitters.len() > 10);
        assert!(sc.emitters.iter().any(|e| e.2 == 0) && sc.emitters.iter().any(|e| e.2 == 1));
        let mut out = vec![0u16; 128 * 64];
        let mut truth = Vec::new();
        sc.render(&cam, 0, &mut out, &mut truth);
        assert_eq!(truth.len(), sc.emitters.len());
        // Photons above the offset in each half vs the truth's split (Poisson noise).
        let off = cam.base_offset_adu[0] as f64;
        let sum = |c0: usize| -> f64 {
            (0..64)
                .flat_map(|r| (c0..c0 + 64).map(move |c| r * 128 + c))
                .map(|i| out[i] as f64 - off)
                .sum()
        };
        let n2: f64 = truth.iter().map(|t| 5000.0 * [0.3, 0.7][t.dye - 1]).sum();
        let n1 = 5000.0 * truth.len() as f64 - n2;
        let (s1, s2) = (sum(0), sum(64));
        // 4 Poisson standard errors plus the rounding to ADU (≤ 0.5 per pixel in sd ~ 0.29).
        let tol = |n: f64| 4.0 * (n + 64.0 * 64.0 / 12.0).sqrt();
        assert!((s1 - n1).abs() < tol(n1), "{s1} vs {n1}");
        assert!((s2 - n2).abs() < tol(n2), "{s2} vs {n2}");
    }
}
