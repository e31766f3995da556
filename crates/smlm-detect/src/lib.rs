//! Candidate detection by difference of Gaussians (DoG), thresholded at a
//! constant signal-to-noise ratio computed from the per-pixel noise.
//!
//! The DoG response at pixel p is D(p) = Σ_q k(p−q)·d(q) with
//! k = G(σ₁) − G(σ₂); its noise variance is Var D(p) = Σ_q k(p−q)²·ε²(q), with
//! ε² the per-pixel noise of eq. 9. A candidate is a local maximum of D over a
//! (2r+1)² window with D(p)/√Var D(p) ≥ threshold: a noisy sCMOS pixel raises
//! its own noise estimate instead of triggering detections. Blemish pixels are
//! replaced by the mean of their good neighbours (with median noise) for
//! detection only, so a dead or hot pixel next to an emitter does not hide it.

use smlm_core::filter::{reflect, SeparableFilter};

/// Detector settings.
#[derive(Debug, Clone, Copy)]
pub struct DetectConfig {
    /// PSF σ (px): the DoG's inner σ₁; the outer is `outer_ratio`·σ₁.
    pub psf_sigma_px: f64,
    pub outer_ratio: f64,
    /// SNR threshold of the DoG response.
    pub threshold_snr: f64,
    /// Minimum separation r (px): a candidate is the maximum of its (2r+1)² window.
    pub min_distance_px: usize,
}

impl Default for DetectConfig {
    fn default() -> Self {
        DetectConfig {
            psf_sigma_px: 1.4,
            outer_ratio: 2.5,
            threshold_snr: 6.0,
            min_distance_px: 3,
        }
    }
}

/// A detected candidate, in frame pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Pixel of the DoG maximum.
    pub row: usize,
    pub col: usize,
    /// Sub-pixel position estimate (px; pixel centres at c + 0.5).
    pub x_px: f64,
    pub y_px: f64,
    /// DoG signal-to-noise ratio.
    pub snr: f64,
}

/// A reusable detector: filters and buffers are allocated once per size.
#[derive(Debug, Clone)]
pub struct Detector {
    cfg: DetectConfig,
    g1: SeparableFilter,
    g2: SeparableFilter,
    /// The 2-D DoG kernel (offsets within ±radius) and its squared weights.
    k: Vec<f64>,
    k2: Vec<f32>,
    /// Scratch for the variance of border pixels.
    local: Vec<(usize, f64)>,
    radius: usize,
    sum_k2: f64,
    work: Vec<f32>,
    noise: Vec<f32>,
    f1: Vec<f32>,
    f2: Vec<f32>,
}

impl Detector {
    pub fn new(cfg: DetectConfig) -> Self {
        let s1 = cfg.psf_sigma_px.max(0.3);
        let s2 = s1 * cfg.outer_ratio.max(1.1);
        let k1 = smlm_core::filter::gaussian_kernel(s1, 4.0);
        let k2 = smlm_core::filter::gaussian_kernel(s2, 4.0);
        let r1 = k1.len() / 2;
        let r2 = k2.len() / 2;
        let radius = r2.max(r1);
        let side = 2 * radius + 1;
        let at = |k: &[f32], r: usize, i: isize| -> f64 {
            let j = i + r as isize;
            if j < 0 || j >= k.len() as isize {
                0.0
            } else {
                k[j as usize] as f64
            }
        };
        let mut kk = Vec::with_capacity(side * side);
        let mut ks = Vec::with_capacity(side * side);
        let mut sum_k2 = 0.0;
        for dy in -(radius as isize)..=radius as isize {
            for dx in -(radius as isize)..=radius as isize {
                let k = at(&k1, r1, dx) * at(&k1, r1, dy) - at(&k2, r2, dx) * at(&k2, r2, dy);
                sum_k2 += k * k;
                ks.push(k);
                kk.push((k * k) as f32);
            }
        }
        Detector {
            cfg,
            g1: SeparableFilter::new(k1),
            g2: SeparableFilter::new(k2),
            k: ks,
            k2: kk,
            local: Vec::new(),
            radius,
            sum_k2,
            work: Vec::new(),
            noise: Vec::new(),
            f1: Vec::new(),
            f2: Vec::new(),
        }
    }

    pub fn config(&self) -> &DetectConfig {
        &self.cfg
    }

    /// Finds candidates in a corrected frame `d_e` (e⁻) with per-pixel noise
    /// `noise_e2` (ε², eq. 9) and a blemish mask; `fill_var_e2` is the read-noise
    /// variance used for blemish pixels. Appends to `out` in raster order.
    #[allow(clippy::too_many_arguments)]
    pub fn detect(
        &mut self,
        d_e: &[f32],
        noise_e2: &[f32],
        blemish: &[bool],
        fill_var_e2: f32,
        w: usize,
        h: usize,
        out: &mut Vec<Candidate>,
    ) {
        let n = w * h;
        self.work.clear();
        self.work.extend_from_slice(&d_e[..n]);
        self.noise.clear();
        self.noise.extend_from_slice(&noise_e2[..n]);
        if blemish.iter().any(|&b| b) {
            fill_blemishes(&mut self.work, &mut self.noise, blemish, fill_var_e2, w, h);
        }
        self.f1.resize(n, 0.0);
        self.f2.resize(n, 0.0);
        self.g1.apply(&self.work, w, h, &mut self.f1);
        self.g2.apply(&self.work, w, h, &mut self.f2);
        for (a, b) in self.f1.iter_mut().zip(&self.f2) {
            *a -= b;
        }
        let min_noise = self
            .noise
            .iter()
            .fold(f32::INFINITY, |m, &v| m.min(v))
            .max(1e-6) as f64;
        let floor = (self.cfg.threshold_snr * (self.sum_k2 * min_noise).sqrt()) as f32;
        let r = self.cfg.min_distance_px as isize;
        for y in 0..h {
            for x in 0..w {
                let v = self.f1[y * w + x];
                if v < floor || v <= 0.0 {
                    continue;
                }
                if !is_window_max(&self.f1, w, h, x, y, r) {
                    continue;
                }
                let var = self.dog_variance(w, h, x, y);
                let snr = self.f1[y * w + x] as f64 / var.sqrt();
                if snr < self.cfg.threshold_snr {
                    continue;
                }
                let (cx, cy) = centroid3(&self.f1, w, h, x, y);
                out.push(Candidate {
                    row: y,
                    col: x,
                    x_px: cx,
                    y_px: cy,
                    snr,
                });
            }
        }
    }

    /// Var D(p) = Σ k²·ε², with the same reflecting border as the filters.
    fn dog_variance(&mut self, w: usize, h: usize, x: usize, y: usize) -> f64 {
        let r = self.radius as isize;
        let side = 2 * self.radius + 1;
        let inside = x as isize >= r
            && y as isize >= r
            && x as isize + r < w as isize
            && y as isize + r < h as isize;
        let mut acc = 0.0f64;
        if inside {
            for j in 0..side {
                let row = (y + j - self.radius) * w + x - self.radius;
                let nz = &self.noise[row..row + side];
                let kz = &self.k2[j * side..(j + 1) * side];
                let mut s = 0.0f32;
                for (a, b) in nz.iter().zip(kz) {
                    s += a * b;
                }
                acc += s as f64;
            }
            acc
        } else {
            // Near the border several kernel taps read the same pixel, so the
            // exact variance needs their weights summed first.
            let local = &mut self.local;
            local.clear();
            for (j, dy) in (-r..=r).enumerate() {
                let sy = reflect(y as isize + dy, h);
                for (i, dx) in (-r..=r).enumerate() {
                    let sx = reflect(x as isize + dx, w);
                    let idx = sy * w + sx;
                    let kv = self.k[j * side + i];
                    match local.iter_mut().find(|(p, _)| *p == idx) {
                        Some(e) => e.1 += kv,
                        None => local.push((idx, kv)),
                    }
                }
            }
            local
                .iter()
                .map(|&(p, kv)| kv * kv * self.noise[p] as f64)
                .sum()
        }
    }
}

/// True if `dog[y][x]` is the maximum of its (2r+1)² window; ties go to the
/// first pixel in raster order.
#[inline]
fn is_window_max(dog: &[f32], w: usize, h: usize, x: usize, y: usize, r: isize) -> bool {
    let v = dog[y * w + x];
    let (x, y) = (x as isize, y as isize);
    for yy in (y - r).max(0)..=(y + r).min(h as isize - 1) {
        for xx in (x - r).max(0)..=(x + r).min(w as isize - 1) {
            let u = dog[yy as usize * w + xx as usize];
            let before = (yy, xx) < (y, x);
            if u > v || (before && u == v) {
                return false;
            }
        }
    }
    true
}

/// Centroid of the positive DoG response in the 3×3 window (px, centres at +0.5).
fn centroid3(dog: &[f32], w: usize, h: usize, x: usize, y: usize) -> (f64, f64) {
    let (mut s, mut sx, mut sy) = (0.0f64, 0.0, 0.0);
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
            let v = dog[yy * w + xx].max(0.0) as f64;
            s += v;
            sx += v * xx as f64;
            sy += v * yy as f64;
        }
    }
    if s > 0.0 {
        (sx / s + 0.5, sy / s + 0.5)
    } else {
        (x as f64 + 0.5, y as f64 + 0.5)
    }
}

/// Replaces blemish pixels by the mean of their good 8-neighbours (or the
/// frame median if none) and gives them the stand-in noise of eq. 9.
fn fill_blemishes(
    d: &mut [f32],
    noise: &mut [f32],
    blemish: &[bool],
    fill_var: f32,
    w: usize,
    h: usize,
) {
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !blemish[i] {
                continue;
            }
            let (mut s, mut n) = (0.0f32, 0);
            for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let j = yy * w + xx;
                    if !blemish[j] {
                        s += d[j];
                        n += 1;
                    }
                }
            }
            let v = if n > 0 { s / n as f32 } else { 0.0 };
            d[i] = v;
            noise[i] = fill_var + v.max(0.0) + 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spot(w: usize, h: usize, cx: f64, cy: f64, n: f64, s: f64, bg: f32) -> Vec<f32> {
        let mut v = vec![bg; w * h];
        for y in 0..h {
            for x in 0..w {
                let dx = x as f64 + 0.5 - cx;
                let dy = y as f64 + 0.5 - cy;
                v[y * w + x] += (n / (2.0 * std::f64::consts::PI * s * s)
                    * (-(dx * dx + dy * dy) / (2.0 * s * s)).exp())
                    as f32;
            }
        }
        v
    }

    #[test]
    fn finds_a_spot_and_its_position() {
        let (w, h) = (32, 24);
        let d = spot(w, h, 12.3, 9.8, 800.0, 1.4, 10.0);
        let noise: Vec<f32> = d.iter().map(|v| 1.0 + v + 1.0).collect();
        let mut det = Detector::new(DetectConfig::default());
        let mut c = Vec::new();
        det.detect(&d, &noise, &vec![false; w * h], 1.0, w, h, &mut c);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].col, c[0].row), (12, 9));
        assert!((c[0].x_px - 12.3).abs() < 0.3 && (c[0].y_px - 9.8).abs() < 0.3);
    }

    #[test]
    fn noisy_pixel_raises_its_noise_instead_of_detecting() {
        let (w, h) = (32, 32);
        let mut d = vec![5.0f32; w * h];
        let mut noise: Vec<f32> = d.iter().map(|v| 1.0 + v + 1.0).collect();
        // A 30 e⁻ rms pixel that happens to read +90 e⁻ (3σ of its own noise).
        d[16 * w + 16] = 95.0;
        noise[16 * w + 16] = 900.0 + 95.0 + 1.0;
        let mut det = Detector::new(DetectConfig::default());
        let mut c = Vec::new();
        det.detect(&d, &noise, &vec![false; w * h], 1.0, w, h, &mut c);
        assert!(c.is_empty(), "{c:?}");
        // With its noise ignored (uniform ε²) the same pixel is a false detection.
        let flat: Vec<f32> = vec![7.0; w * h];
        det.detect(&d, &flat, &vec![false; w * h], 1.0, w, h, &mut c);
        assert_eq!(c.len(), 1);
    }

    #[test]
    fn blemish_next_to_a_spot_does_not_hide_it() {
        let (w, h) = (32, 32);
        let mut d = spot(w, h, 16.5, 16.5, 1000.0, 1.4, 5.0);
        let mut noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
        let mut bl = vec![false; w * h];
        let i = 16 * w + 14;
        d[i] = 5000.0;
        noise[i] = 1e8;
        bl[i] = true;
        let mut det = Detector::new(DetectConfig::default());
        let mut c = Vec::new();
        det.detect(&d, &noise, &bl, 2.0, w, h, &mut c);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].col, c[0].row), (16, 16));
    }

    #[test]
    fn spot_at_the_corner_is_found() {
        let (w, h) = (20, 20);
        let d = spot(w, h, 0.7, 0.6, 1500.0, 1.4, 5.0);
        let noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
        let mut det = Detector::new(DetectConfig::default());
        let mut c = Vec::new();
        det.detect(&d, &noise, &vec![false; w * h], 2.0, w, h, &mut c);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].col, c[0].row), (0, 0));
    }
}
