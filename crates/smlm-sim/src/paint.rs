//! DNA-PAINT movies of a fixed structure: binding sites (e.g. the three
//! spots of a nanoruler) that blink as imager strands bind and unbind, on
//! a stage that drifts. Each site alternates dark and bright periods of
//! geometric lengths (means `mean_off_frames`, `mean_on_frames`), drawn
//! once for the whole movie so that frames render in any order and the true
//! on-events are known; the whole sample moves by the drift of each frame.

use crate::SimCamera;
use rand::RngExt;
use smlm_core::TruthRow;
use smlm_fit::Gauss2d;

/// A DNA-PAINT movie to simulate.
#[derive(Debug, Clone)]
pub struct PaintSpec {
    /// Binding sites (px, frame coordinates, before drift).
    pub sites_px: Vec<(f64, f64)>,
    pub frames: usize,
    /// Mean length of a bound (bright) period and of a dark one (frames).
    pub mean_on_frames: f64,
    pub mean_off_frames: f64,
    /// Photons per bound site per frame (e⁻): fixed if lo == hi, else uniform.
    pub photons: (f64, f64),
    /// Background (e⁻/px/frame): fixed if lo == hi, else uniform per frame.
    pub background: (f64, f64),
    /// PSF σ (px): a pixel-integrated Gaussian.
    pub sigma_px: f64,
    /// Stage drift (px) of every frame, added to every site; empty: none.
    pub drift_px: Vec<(f64, f64)>,
    pub seed: u64,
}

/// One bound period of a site: frames `first..=last`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OnEvent {
    pub site: usize,
    pub first: usize,
    pub last: usize,
}

/// A ready DNA-PAINT movie: the spec and every site's bound periods.
#[derive(Debug, Clone)]
pub struct PaintMovie {
    pub spec: PaintSpec,
    /// The bound periods, by site, in frame order.
    pub events: Vec<OnEvent>,
    /// For each frame, the sites bound in it.
    bound: Vec<Vec<usize>>,
}

/// A geometric length ≥ 1 with mean `mean` (frames).
fn geometric(mean: f64, rng: &mut impl rand::Rng) -> usize {
    let p = 1.0 / mean.max(1.0);
    let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    1 + (u.ln() / (1.0 - p).ln()).floor().max(0.0) as usize
}

impl PaintMovie {
    /// Draws the binding kinetics. Errors describe impossible requests.
    pub fn new(spec: PaintSpec) -> Result<PaintMovie, String> {
        if spec.frames == 0 || spec.sites_px.is_empty() {
            return Err("a DNA-PAINT movie needs at least one frame and one site".into());
        }
        if !(spec.mean_on_frames >= 1.0 && spec.mean_off_frames >= 1.0) {
            return Err("mean bound and dark times must be at least one frame".into());
        }
        if !(spec.sigma_px > 0.0) || !(spec.photons.0 > 0.0 && spec.photons.1 >= spec.photons.0) {
            return Err("σ and photons must be positive, with lo ≤ hi".into());
        }
        if !spec.drift_px.is_empty() && spec.drift_px.len() != spec.frames {
            return Err(format!(
                "the drift needs one value per frame ({}), got {}",
                spec.frames,
                spec.drift_px.len()
            ));
        }
        let mut rng = crate::stream(spec.seed, 6, 0);
        let mut events = Vec::new();
        let mut bound = vec![Vec::new(); spec.frames];
        let p_on = spec.mean_on_frames / (spec.mean_on_frames + spec.mean_off_frames);
        for site in 0..spec.sites_px.len() {
            // Start in the stationary state.
            let mut on = rng.random::<f64>() < p_on;
            let mut f = 0;
            while f < spec.frames {
                let len = geometric(if on { spec.mean_on_frames } else { spec.mean_off_frames }, &mut rng);
                let last = (f + len - 1).min(spec.frames - 1);
                if on {
                    events.push(OnEvent { site, first: f, last });
                    for b in &mut bound[f..=last] {
                        b.push(site);
                    }
                }
                f = last + 1;
                on = !on;
            }
        }
        Ok(PaintMovie { spec, events, bound })
    }

    /// The drift (px) of frame `index`.
    pub fn drift_px(&self, index: usize) -> (f64, f64) {
        self.spec.drift_px.get(index).copied().unwrap_or((0.0, 0.0))
    }

    /// Renders frame `index` through `cam` (ADU into `out`) and appends its
    /// true emitters (positions with the drift, nm at `pixel_size_nm`).
    pub fn render(
        &self,
        cam: &SimCamera,
        index: usize,
        pixel_size_nm: f64,
        out: &mut [u16],
        truth: &mut Vec<TruthRow>,
    ) {
        let (w, h) = (cam.width, cam.height);
        let mut rng = crate::stream(self.spec.seed, 7, index as u64);
        let (blo, bhi) = self.spec.background;
        let bg = blo + (bhi - blo) * rng.random::<f64>();
        let mut mu = vec![bg; w * h];
        let (dx, dy) = self.drift_px(index);
        let sigma = self.spec.sigma_px;
        let half = (4.0 * sigma).ceil() as usize + 1;
        let mut model = Gauss2d::exact(sigma);
        let mut win = Vec::new();
        for &site in self.bound.get(index).map(|b| b.as_slice()).unwrap_or(&[]) {
            let (sx, sy) = self.spec.sites_px[site];
            let (x, y) = (sx + dx, sy + dy);
            if !(x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64) {
                continue;
            }
            let (plo, phi) = self.spec.photons;
            let n = plo + (phi - plo) * rng.random::<f64>();
            let c0 = (x.floor() as usize).saturating_sub(half);
            let r0 = (y.floor() as usize).saturating_sub(half);
            let c1 = (x.floor() as usize + half + 1).min(w);
            let r1 = (y.floor() as usize + half + 1).min(h);
            let (ww, hh) = (c1 - c0, r1 - r0);
            win.clear();
            win.resize(ww * hh, 0.0);
            model.render(&[x - c0 as f64, y - r0 as f64, n, 0.0, sigma], ww, hh, &mut win);
            for r in 0..hh {
                for c in 0..ww {
                    mu[(r0 + r) * w + c0 + c] += win[r * ww + c];
                }
            }
            truth.push(TruthRow {
                frame: index,
                x_nm: x * pixel_size_nm,
                y_nm: y * pixel_size_nm,
                photons: n,
                background: bg,
                z_nm: None,
            });
        }
        cam.expose(&mu, &mut rng, out);
    }
}

/// Nanorulers laid out on a frame (see [`nanorulers`]).
#[derive(Debug, Clone, Copy)]
pub struct RulerSpec {
    /// The frame (px).
    pub width: usize,
    pub height: usize,
    /// Ruler centres on a grid this far apart (px), at least `margin_px`
    /// from the frame's edge.
    pub pitch_px: f64,
    pub margin_px: f64,
    /// Spots per ruler and their spacing (nm).
    pub spots: usize,
    pub spacing_nm: f64,
    pub pixel_size_nm: f64,
    pub seed: u64,
}

/// A ruler: its centre (px) and unit direction.
pub type Ruler = ((f64, f64), (f64, f64));

/// Nanorulers of `spots` spots `spacing_nm` apart along a line of random
/// orientation, centred on a grid: the sites (px) and the rulers.
pub fn nanorulers(spec: &RulerSpec) -> (Vec<(f64, f64)>, Vec<Ruler>) {
    let RulerSpec {
        width,
        height,
        pitch_px,
        margin_px,
        spots,
        spacing_nm,
        pixel_size_nm,
        seed,
    } = *spec;
    let mut rng = crate::stream(seed, 8, 0);
    let (mut sites, mut rulers) = (Vec::new(), Vec::new());
    let step = spacing_nm / pixel_size_nm;
    let mut y = margin_px;
    while y <= height as f64 - margin_px {
        let mut x = margin_px;
        while x <= width as f64 - margin_px {
            let a = std::f64::consts::PI * rng.random::<f64>();
            let (ux, uy) = (a.cos(), a.sin());
            let (cx, cy) = (x + rng.random::<f64>(), y + rng.random::<f64>());
            for k in 0..spots {
                let t = (k as f64 - (spots as f64 - 1.0) / 2.0) * step;
                sites.push((cx + t * ux, cy + t * uy));
            }
            rulers.push(((cx, cy), (ux, uy)));
            x += pitch_px;
        }
        y += pitch_px;
    }
    (sites, rulers)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bound_periods_have_the_kinetics_asked_for() {
        let spec = PaintSpec {
            sites_px: vec![(10.0, 10.0); 200],
            frames: 5000,
            mean_on_frames: 3.0,
            mean_off_frames: 200.0,
            photons: (2000.0, 2000.0),
            background: (30.0, 30.0),
            sigma_px: 1.0,
            drift_px: Vec::new(),
            seed: 4,
        };
        let m = PaintMovie::new(spec).unwrap();
        let inner: Vec<&OnEvent> = m.events.iter().filter(|e| e.first > 0 && e.last < 4999).collect();
        let mean = inner.iter().map(|e| (e.last - e.first + 1) as f64).sum::<f64>() / inner.len() as f64;
        // Geometric with mean 3: sd √(3·2) ≈ 2.45; 5 standard errors.
        let se = (6.0f64).sqrt() / (inner.len() as f64).sqrt();
        assert!((mean - 3.0).abs() < 5.0 * se, "{mean} over {}", inner.len());
        // Events per site ≈ frames / (on + off).
        let per_site = m.events.len() as f64 / 200.0;
        let want = 5000.0 / 203.0;
        assert!(
            (per_site - want).abs() < 5.0 * (want / 200.0).sqrt(),
            "{per_site} vs {want}"
        );
        assert!(PaintMovie::new(PaintSpec {
            drift_px: vec![(0.0, 0.0)],
            ..m.spec.clone()
        })
        .is_err());
    }
}
