//! Candidate detection by difference of Gaussians (DoG), thresholded at a
//! constant signal-to-noise ratio computed from the per-pixel noise.
//!
//! The DoG response at pixel p is D(p) = Σ_q k(p−q)·d(q) with
//! k = G(σ₁) − G(σ₂); its noise variance is Var D(p) = Σ_q k(p−q)²·ε²(q), with
//! ε² the per-pixel noise of eq. 9. A candidate is a local maximum of D over
//! the disc of radius r (and its 8 neighbours) with D(p)/√Var D(p) ≥
//! threshold: a noisy sCMOS pixel raises
//! its own noise estimate instead of triggering detections. Blemish pixels are
//! replaced by the mean of their good neighbours (with median noise) for
//! detection only, so a dead or hot pixel next to an emitter does not hide it.

use smlm_core::filter::reflect;

mod blemish;
pub mod dog;
mod maxima;
mod prefilter;
mod rows;
mod variance;

pub use blemish::fill_blemish_ring;
use blemish::*;
use dog::DogFilter;
use maxima::*;
use prefilter::*;
pub use rows::{Ring, Rows};
use variance::*;

/// Detector settings.
#[derive(Debug, Clone, Copy)]
pub struct DetectConfig {
    /// PSF σ (px): the DoG's inner σ₁; the outer is `outer_ratio`·σ₁.
    pub psf_sigma_px: f64,
    pub outer_ratio: f64,
    /// SNR threshold of the DoG response.
    pub threshold_snr: f64,
    /// Minimum separation r (px): a candidate is the maximum of the pixels
    /// within Euclidean distance r of it (dx² + dy² ≤ r², plus its 8
    /// neighbours), so two spots more than r px apart in any direction are
    /// both kept (a square window would merge them up to r·√2 apart).
    pub min_distance_px: usize,
}

impl Default for DetectConfig {
    fn default() -> Self {
        DetectConfig {
            psf_sigma_px: 1.4,
            outer_ratio: 2.5,
            threshold_snr: 5.0,
            min_distance_px: 3,
        }
    }
}

/// One corrected frame and its noise, as the detector sees it.
#[derive(Debug, Clone, Copy)]
pub struct DetectInput<'a> {
    pub width: usize,
    pub height: usize,
    /// Corrected data d (e⁻), eq. 3.
    pub d_e: &'a [f32],
    /// Per-pixel noise ε² (e⁻²), eq. 9.
    pub noise_e2: &'a [f32],
    /// Blemish pixels (row-major indices) and the full mask.
    pub blemish_idx: &'a [usize],
    pub blemish: &'a [bool],
    /// Read-noise variance that blemish pixels get for detection (e⁻²).
    pub fill_var_e2: f32,
    /// A lower bound of ε² over the frame (e⁻²), e.g. min σ²_RN + 1.
    pub min_noise_e2: f32,
}

impl<'a> DetectInput<'a> {
    /// An image without blemishes (e.g. a fit's residual, e⁻) and its noise
    /// ε² (e⁻²): `fill_var_e2` for pixels without data, `min_noise_e2` a
    /// lower bound of ε².
    pub fn without_blemishes(
        width: usize,
        height: usize,
        d_e: &'a [f32],
        noise_e2: &'a [f32],
        fill_var_e2: f32,
        min_noise_e2: f32,
    ) -> Self {
        DetectInput {
            width,
            height,
            d_e,
            noise_e2,
            blemish_idx: &[],
            blemish: &[],
            fill_var_e2,
            min_noise_e2,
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

/// Kernels are truncated at 3σ; the variance uses the truncated kernels, so
/// the SNR stays exact for the filter actually applied.
const KERNEL_TRUNCATE: f64 = 3.0;

/// A reusable detector: filters and buffers are allocated once per size.
#[derive(Debug, Clone)]
pub struct Detector {
    cfg: DetectConfig,
    dog: DogFilter,
    /// Squared DoG weights of the 3×3 centre: a cheap lower bound of the variance.
    k2_centre: [f32; 9],
    /// Separable weights u₀ (centre), u₁ (off-centre) with u(i)u(j) ≤ k²(i,j)
    /// over the 3×3 centre: the prefilter's lower bound of the variance.
    u_sep: (f32, f32),
    /// Scratch row of the prefilter (vertical 3-tap sums of ε²).
    sv: Vec<f32>,
    /// The 2-D DoG kernel's squared weights.
    k2: Vec<f32>,
    /// The 1-D kernels and their folded weights, for the variance of border pixels.
    folds: BorderFolds,
    radius: usize,
    sum_k2: f64,
    /// Half-widths of the minimum-distance disc per row offset (see [`disc_half_widths`]).
    disc: Vec<usize>,
    work: Vec<f32>,
    noise: Vec<f32>,
    f1: Vec<f32>,
    flags: Vec<u8>,
}

impl Detector {
    pub fn new(cfg: DetectConfig) -> Self {
        let s1 = cfg.psf_sigma_px.max(0.3);
        let s2 = s1 * cfg.outer_ratio.max(1.1);
        let k1 = smlm_core::filter::gaussian_kernel(s1, KERNEL_TRUNCATE);
        let k2 = smlm_core::filter::gaussian_kernel(s2, KERNEL_TRUNCATE);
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
        let mut sum_k2 = 0.0;
        for dy in -(radius as isize)..=radius as isize {
            for dx in -(radius as isize)..=radius as isize {
                let k = at(&k1, r1, dx) * at(&k1, r1, dy) - at(&k2, r2, dx) * at(&k2, r2, dy);
                sum_k2 += k * k;
                kk.push((k * k) as f32);
            }
        }
        let mut k2_centre = [0.0f32; 9];
        for dy in 0..3 {
            for dx in 0..3 {
                k2_centre[dy * 3 + dx] = kk[(radius + dy - 1) * side + radius + dx - 1];
            }
        }
        Detector {
            cfg,
            dog: DogFilter::new(k1.clone(), k2.clone()),
            k2_centre,
            u_sep: separable_lower_weights(&k2_centre),
            sv: Vec::new(),

            k2: kk,
            folds: BorderFolds::new(
                (-(radius as isize)..=radius as isize).map(|i| at(&k1, r1, i)).collect(),
                (-(radius as isize)..=radius as isize).map(|i| at(&k2, r2, i)).collect(),
                radius,
            ),
            radius,
            sum_k2,
            disc: disc_half_widths(cfg.min_distance_px),
            work: Vec::new(),
            noise: Vec::new(),
            f1: Vec::new(),
            flags: Vec::new(),
        }
    }

    pub fn config(&self) -> &DetectConfig {
        &self.cfg
    }

    /// Finds candidates in one corrected frame; appends to `out` in raster order.
    pub fn detect(&mut self, f: &DetectInput, out: &mut Vec<Candidate>) {
        let (w, h) = (f.width, f.height);
        let n = w * h;
        if f.blemish_idx.is_empty() {
            let mut src = Ready(&f.d_e[..n], &f.noise_e2[..n], w, h.max(1));
            self.detect_rows(w, h, f.min_noise_e2, &mut src, out);
        } else {
            let mut work = std::mem::take(&mut self.work);
            let mut noise = std::mem::take(&mut self.noise);
            work.clear();
            work.extend_from_slice(&f.d_e[..n]);
            noise.clear();
            noise.extend_from_slice(&f.noise_e2[..n]);
            fill_blemishes(&mut work, &mut noise, f.blemish_idx, f.blemish, f.fill_var_e2, w, h);
            self.detect_rows(w, h, f.min_noise_e2, &mut Ready(&work, &noise, w, h.max(1)), out);
            (self.work, self.noise) = (work, noise);
        }
    }

    /// Detection on a frame that `src` makes ready a few rows at a time,
    /// just ahead of the filter (see [`RowSource`]): each row of the frame,
    /// its noise and its DoG response is used while it is still in cache.
    /// Finds exactly what [`detect`](Self::detect) finds on the finished frame.
    /// `min_noise_e2` is a lower bound of ε² over the frame (e⁻²).
    pub fn detect_rows<S: RowSource>(
        &mut self,
        w: usize,
        h: usize,
        min_noise_e2: f32,
        src: &mut S,
        out: &mut Vec<Candidate>,
    ) {
        let reach = self.cfg.min_distance_px.max(1);
        let mut dog = std::mem::take(&mut self.f1);
        let dog_rows = self.dog_ring_rows(h);
        let dog_ring = Ring::new(dog_rows);
        dog.resize(dog_rows * w, 0.0);
        let t2 = (self.cfg.threshold_snr * self.cfg.threshold_snr) as f32;
        let floor = (self.cfg.threshold_snr * (self.sum_k2 * min_noise_e2.max(1e-6) as f64).sqrt()) as f32;
        // Flags (0/1 bytes) padded to whole groups of four 8-byte words.
        self.flags.resize(w.div_ceil(32) * 32, 0);
        self.flags[w..].fill(0);
        self.sv.resize(w, 0.0);
        // A row is examined once the DoG rows its window reaches are made
        // (the noise rows it needs, up to the filter radius below, are made
        // before the DoG rows that need them).
        let mut ready = 0;
        let mut next = 0;
        self.dog.begin(w, h);
        while !self.dog.done() {
            let need = self.dog.rows_needed();
            if need > ready {
                src.prepare(need);
                ready = need;
            }
            let made = self.dog.step(src.d(), &mut dog, dog_rows);
            let upto = if made >= h { h } else { made.saturating_sub(reach) };
            while next < upto {
                let found = out.len();
                self.select_row(
                    Rows::in_ring(&dog, w, dog_ring),
                    src.noise(),
                    w,
                    h,
                    next,
                    (t2, floor),
                    out,
                );
                for c in &out[found..] {
                    src.found(c);
                }
                next += 1;
            }
        }
        self.f1 = dog;
    }

    /// Rows of the DoG ring: a group of output rows (written whole) must not
    /// overwrite the rows the window checks of the rows not yet examined
    /// still read (up to `min_distance` above them).
    fn dog_ring_rows(&self, h: usize) -> usize {
        let g = self.dog.rows_per_step();
        let reach = self.cfg.min_distance_px.max(1);
        (2 * reach + 2 * g + 4)
            .next_multiple_of(g)
            .min(h.next_multiple_of(g))
            .max(g)
    }

    /// Rows a [`RowSource`] must keep in its ring for [`detect_rows`](Self::detect_rows)
    /// and a fit ROI of half size `roi_half` px: from the oldest row still
    /// read (the filter radius or the ROI above the row being examined) to
    /// the newest made ahead of the filter (plus one for blemish filling).
    pub fn source_ring_rows(&self, roi_half: usize) -> usize {
        let g = self.dog.rows_per_step();
        let reach = self.cfg.min_distance_px.max(1);
        let r = self.radius;
        let span = 2 * g + r + 2 + reach + r.max(roi_half);
        (span + g).next_multiple_of(g)
    }

    /// The candidates of DoG row `y` (`tf` = (T², floor)).
    #[allow(clippy::too_many_arguments)]
    fn select_row(
        &mut self,
        dog: Rows,
        noise: Rows,
        w: usize,
        h: usize,
        y: usize,
        (t2, floor): (f32, f32),
        out: &mut Vec<Candidate>,
    ) {
        let row = dog.row(y);
        // Flag pixels that pass the floor and the centre-tap lower bound
        // of the variance (vectorized); the rest is checked per pixel.
        let any = if y > 0 && y + 1 < h {
            prefilter_interior(
                dog,
                noise,
                y,
                w,
                self.u_sep,
                (self.k2_centre[4], floor, t2),
                &mut self.sv,
                &mut self.flags[..w],
            )
        } else {
            let nrow = noise.row(y);
            let mut any = 0;
            for ((f, &v), &e) in self.flags.iter_mut().zip(row).zip(nrow) {
                *f = weak_flag(v, e, self.k2_centre[4], floor, t2);
                any |= *f;
            }
            any != 0
        };
        if !any {
            return;
        }
        for (gi, group) in self.flags.chunks_exact(32).enumerate() {
            // Visit only the set bytes of each 32-pixel group (~0.1 % of
            // pixels are flagged; a per-byte loop cost a quarter of the
            // detector's time, a per-word one still a few per cent).
            let words: [u64; 4] =
                std::array::from_fn(|k| u64::from_le_bytes(group[8 * k..8 * k + 8].try_into().expect("8 bytes")));
            if words.iter().fold(0, |a, &b| a | b) == 0 {
                continue;
            }
            for (k, &word) in words.iter().enumerate() {
                let mut bits = word;
                while bits != 0 {
                    let b = (bits.trailing_zeros() / 8) as usize;
                    bits &= !(0xFFu64 << (8 * b));
                    let x = gi * 32 + k * 8 + b;
                    if !is_max3(dog, w, h, x, y) {
                        continue;
                    }
                    let v = row[x];
                    // Var D ≥ Σ over the 3×3 centre of k²ε²: reject what cannot reach the threshold.
                    if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
                        let mut lb = 0.0f32;
                        for dy in 0..3 {
                            let nrow = noise.row(y + dy - 1);
                            for dx in 0..3 {
                                lb += self.k2_centre[dy * 3 + dx] * nrow[x + dx - 1];
                            }
                        }
                        if v * v < t2 * lb {
                            continue;
                        }
                    } else {
                        // On the frame's edge lines the same bound, with the
                        // folded weights (the prefilter only tests the centre
                        // tap there, and almost half of all exact variances
                        // were of edge pixels that then failed).
                        // A lower bound of Var D: the terms of the exact, folded
                        // sum over the 3×3 neighbourhood inside the frame.
                        let lb = self.folds.sum(noise, (w, h), (x, y), true);
                        // 10⁻⁹ below: rounding cannot lift it over the exact sum.
                        if (v as f64) * (v as f64) < t2 as f64 * lb * (1.0 - 1e-9) {
                            continue;
                        }
                    }
                    if !is_window_max(dog, w, h, x, y, &self.disc) {
                        continue;
                    }
                    let var = dog_variance(&self.k2, &mut self.folds, noise, w, h, x, y);
                    let snr = v as f64 / var.sqrt();
                    if snr < self.cfg.threshold_snr {
                        continue;
                    }
                    let (cx, cy) = centroid3(dog, w, h, x, y);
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
    }
}

/// A frame made ready for detection a few rows at a time.
pub trait RowSource {
    /// Makes rows `0..upto` of the corrected data and noise final (calls
    /// come with growing `upto`). A source that keeps a ring of rows (at
    /// least [`Detector::source_ring_rows`]) may reuse the slots of rows
    /// more than that many rows above `upto`.
    fn prepare(&mut self, upto: usize);
    /// Corrected data d (e⁻); rows below the last `upto` are final.
    fn d(&self) -> Rows<'_>;
    /// Noise ε² (e⁻²), likewise.
    fn noise(&self) -> Rows<'_>;
    /// Called with each candidate as soon as it is found, while the rows
    /// around it are still held (e.g. to copy out its fit ROI).
    fn found(&mut self, _c: &Candidate) {}
}

/// A frame that is ready as a whole.
struct Ready<'a>(&'a [f32], &'a [f32], usize, usize);

impl RowSource for Ready<'_> {
    fn prepare(&mut self, _: usize) {}
    fn d(&self) -> Rows<'_> {
        Rows::new(self.0, self.2, self.3)
    }
    fn noise(&self) -> Rows<'_> {
        Rows::new(self.1, self.2, self.3)
    }
}

#[cfg(test)]
mod tests;
