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

pub mod dog;
use dog::DogFilter;

/// Rows of a w-wide frame held in a ring of `rows` rows: frame row y is
/// slot y mod rows (a whole frame is the ring with rows = h). Lets the
/// streamed pipeline keep only the rows in use, in cache.
#[derive(Debug, Clone, Copy)]
pub struct Rows<'a> {
    data: &'a [f32],
    w: usize,
    rows: usize,
    /// ⌊2⁶⁴/rows⌋ + 1: y mod rows by two multiplications (Lemire's fastmod)
    /// instead of a division, which cost a few per cent of the detector
    /// (every row fetched by the window checks and the variance sums).
    m: u64,
}

/// The size of a ring of rows and its fastmod constant, made once per
/// frame by the ring's owner ([`Rows::in_ring`]): the constant takes a
/// division, and views of the rings are made for every row.
#[derive(Debug, Clone, Copy)]
pub struct Ring {
    rows: usize,
    m: u64,
}

impl Ring {
    /// Rows of the ring (at least one).
    #[inline(always)]
    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn new(rows: usize) -> Self {
        let rows = rows.max(1);
        Ring {
            rows,
            m: (u64::MAX / rows as u64).wrapping_add(1),
        }
    }
}

impl<'a> Rows<'a> {
    /// A ring of `rows` rows of `w` values (`data` holds rows·w; reading a
    /// row it lacks panics).
    pub fn new(data: &'a [f32], w: usize, rows: usize) -> Self {
        Self::in_ring(data, w, Ring::new(rows))
    }

    /// [`new`](Self::new) with the ring's constant made beforehand.
    #[inline(always)]
    pub fn in_ring(data: &'a [f32], w: usize, ring: Ring) -> Self {
        Rows {
            data,
            w,
            rows: ring.rows,
            m: ring.m,
        }
    }

    /// y mod rows (exact for y, rows < 2³²; larger ones divide).
    #[inline(always)]
    fn slot(&self, y: usize) -> usize {
        if y <= u32::MAX as usize && self.rows <= u32::MAX as usize {
            ((self.m.wrapping_mul(y as u64) as u128 * self.rows as u128) >> 64) as usize
        } else {
            y % self.rows
        }
    }

    /// Frame row `y` (w values).
    #[inline(always)]
    pub fn row(&self, y: usize) -> &'a [f32] {
        let s = self.slot(y) * self.w;
        &self.data[s..s + self.w]
    }

    /// The value at frame row `y`, column `x`.
    #[inline(always)]
    pub fn at(&self, y: usize, x: usize) -> f32 {
        self.data[self.slot(y) * self.w + x]
    }
}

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

/// u₀, u₁ ≥ 0 with u(i)·u(j) ≤ k²(i,j) on the 3×3 centre of the squared DoG
/// kernel (`k2c`, row-major): u₀ = k(0), u₁ as large as the edge and corner
/// weights allow, less 10⁻⁵ so that f32 rounding cannot lift the bound above
/// the exact sum it stands for.
fn separable_lower_weights(k2c: &[f32; 9]) -> (f32, f32) {
    let centre = k2c[4] as f64;
    let edge = [k2c[1], k2c[3], k2c[5], k2c[7]]
        .into_iter()
        .fold(f32::INFINITY, f32::min) as f64;
    let corner = [k2c[0], k2c[2], k2c[6], k2c[8]]
        .into_iter()
        .fold(f32::INFINITY, f32::min) as f64;
    let u0 = centre.max(0.0).sqrt();
    let u1 = if u0 > 0.0 {
        (edge / u0).min(corner.max(0.0).sqrt())
    } else {
        0.0
    };
    let slack = 1.0 - 1e-5;
    ((u0 * slack) as f32, (u1.max(0.0) * slack) as f32)
}

/// Flags (1/0) the pixels of DoG row `y` worth a closer look: D > floor,
/// D > 0 and D² ≥ T²·k(0)²·ε²(p) (the centre tap alone is a lower bound of
/// the DoG variance: its weight only grows at a reflecting border). Used on
/// the frame's first and last rows and columns.
#[inline(always)]
fn weak_flag(v: f32, e: f32, kc0: f32, floor: f32, t2: f32) -> u8 {
    (v > floor && v > 0.0 && v * v >= t2 * kc0 * e) as u8
}

/// The vectorizable test of interior row y (0 < y < h − 1): flags the pixels
/// that are ≥ their 8 neighbours, above the floor, and whose D² reaches
/// T² times a separable lower bound of the 3×3 centre's share of Var D,
/// Σ u(i)u(j)·ε²(y+i, x+j) ≤ Σ k²(i,j)·ε². The bound is within a few per cent
/// of the full variance (k² is nearly separable near its centre), so almost
/// only true candidates are left for the scalar checks, which it never
/// pre-empts: every pixel it rejects, they would reject too.
#[allow(clippy::too_many_arguments)]
fn prefilter_interior(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw") {
            // SAFETY: the features are available (checked above).
            return unsafe { prefilter_interior_avx512(dog, noise, y, w, u, bound, sv, flags) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: as above.
            return unsafe { prefilter_interior_avx2(dog, noise, y, w, u, bound, sv, flags) };
        }
    }
    prefilter_interior_impl(dog, noise, y, w, u, bound, sv, flags)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn prefilter_interior_avx512(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    use std::arch::x86_64::*;
    if w < 18 {
        return prefilter_interior_impl(dog, noise, y, w, u, bound, sv, flags);
    }
    let (u0, u1) = u;
    let (kc0, floor, t2) = bound;
    assert!(flags.len() >= w);
    let (a, c, b) = (dog.row(y - 1).as_ptr(), dog.row(y).as_ptr(), dog.row(y + 1).as_ptr());
    let (ea, ec, eb) = (
        noise.row(y - 1).as_ptr(),
        noise.row(y).as_ptr(),
        noise.row(y + 1).as_ptr(),
    );
    let f = flags.as_mut_ptr();
    // SAFETY (all loads and stores below): x − 1 ≥ 0 and x + 16 ≤ w − 1, so
    // every access stays within the w values of rows y − 1..=y + 1 and of flags.
    let (vfloor, vzero, vt2) = (_mm512_set1_ps(floor), _mm512_setzero_ps(), _mm512_set1_ps(t2));
    let (vu0, vu1) = (_mm512_set1_ps(u0), _mm512_set1_ps(u1));
    let (vu00, vu01) = (_mm512_set1_ps(u0 * u0), _mm512_set1_ps(u0 * u1));
    let ones = _mm_set1_epi8(1);
    // A cheap bound of the 16 pixels from x (1 ≤ x, x + 16 ≤ w − 1): the
    // centre and its 4 neighbours, u₀²·ε² + u₀u₁·Σ₄ε² (a part of the
    // separable bound). ~0.1 % of noise pixels pass it (the centre alone:
    // ~1.5 %), so most runs, and most groups of four, stop here.
    let weak = |x: usize| -> u16 {
        let v = _mm512_loadu_ps(c.add(x));
        let four = _mm512_add_ps(
            _mm512_add_ps(_mm512_loadu_ps(ec.add(x - 1)), _mm512_loadu_ps(ec.add(x + 1))),
            _mm512_add_ps(_mm512_loadu_ps(ea.add(x)), _mm512_loadu_ps(eb.add(x))),
        );
        let plus = _mm512_fmadd_ps(vu00, _mm512_loadu_ps(ec.add(x)), _mm512_mul_ps(vu01, four));
        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, vfloor)
            & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, vzero)
            & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(_mm512_mul_ps(v, v), _mm512_mul_ps(vt2, plus))
    };
    // The rest of the test for the pixels of run x that passed `weak`; stores the flags.
    let full = |x: usize, weak: u16| -> u16 {
        let mut m = 0u16;
        if weak != 0 {
            let v = _mm512_loadu_ps(c.add(x));
            let v2 = _mm512_mul_ps(v, v);
            // Separable 3×3 bound: vertical sums at x − 1, x, x + 1, then horizontal.
            let sv = |o: usize| {
                let s = _mm512_add_ps(_mm512_loadu_ps(ea.add(o)), _mm512_loadu_ps(eb.add(o)));
                _mm512_fmadd_ps(vu0, _mm512_loadu_ps(ec.add(o)), _mm512_mul_ps(vu1, s))
            };
            let (sl, sc, sr) = (sv(x - 1), sv(x), sv(x + 1));
            let lb = _mm512_fmadd_ps(vu0, sc, _mm512_mul_ps(vu1, _mm512_add_ps(sl, sr)));
            m = weak & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(v2, _mm512_mul_ps(vt2, lb));
            // ≥ all 8 neighbours: `!(u > v)` (NaN neighbours do not reject).
            for (row, dx) in [(a, 0), (a, 1), (a, 2), (c, 0), (c, 2), (b, 0), (b, 1), (b, 2)] {
                let nb = _mm512_loadu_ps(row.add(x - 1 + dx));
                m &= _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(nb, v);
            }
        }
        _mm_storeu_si128(f.add(x) as *mut __m128i, _mm_maskz_mov_epi8(m, ones));
        m
    };
    let mut any: u16 = 0;
    let mut x = 1;
    // Four runs at a time: four independent bound checks, one branch.
    while x + 64 < w {
        let ws = [weak(x), weak(x + 16), weak(x + 32), weak(x + 48)];
        if ws == [0; 4] {
            _mm512_storeu_si512(f.add(x) as *mut __m512i, _mm512_setzero_si512());
        } else {
            for (k, &wk) in ws.iter().enumerate() {
                any |= full(x + 16 * k, wk);
            }
        }
        x += 64;
    }
    while x + 16 < w {
        any |= full(x, weak(x));
        x += 16;
    }
    if x < w - 1 {
        // The last interior pixels: one more run, overlapping the previous
        // one (the same flags again), ending at w − 2.
        any |= full(w - 17, weak(w - 17));
    }
    let (ecr, cr) = (noise.row(y), dog.row(y));
    flags[0] = weak_flag(cr[0], ecr[0], kc0, floor, t2);
    flags[w - 1] = weak_flag(cr[w - 1], ecr[w - 1], kc0, floor, t2);
    any != 0 || (flags[0] | flags[w - 1]) != 0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn prefilter_interior_avx2(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    prefilter_interior_impl(dog, noise, y, w, u, bound, sv, flags)
}

/// `bound` = (k(0)², floor, T²); `u` = (u₀, u₁), the separable weights.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
// `!(u > v)` on purpose: the same NaN behaviour as `is_max3`.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn prefilter_interior_impl(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    let (u0, u1) = u;
    let (kc0, floor, t2) = bound;
    let (ea, ec, eb) = (noise.row(y - 1), noise.row(y), noise.row(y + 1));
    let sv = &mut sv[..w];
    for (((s, &a), &c), &b) in sv.iter_mut().zip(ea).zip(ec).zip(eb) {
        *s = u1 * (a + b) + u0 * c;
    }
    let c = dog.row(y);
    flags[0] = weak_flag(c[0], ec[0], kc0, floor, t2);
    flags[w - 1] = weak_flag(c[w - 1], ec[w - 1], kc0, floor, t2);
    if w < 3 {
        return (flags[0] | flags[w - 1]) != 0;
    }
    let n = w - 2;
    let (a, b) = (dog.row(y - 1), dog.row(y + 1));
    let (a0, a1, a2) = (&a[..n], &a[1..n + 1], &a[2..n + 2]);
    let (b0, b1, b2) = (&b[..n], &b[1..n + 1], &b[2..n + 2]);
    let (c0, c1, c2) = (&c[..n], &c[1..n + 1], &c[2..n + 2]);
    let (s0, s1, s2) = (&sv[..n], &sv[1..n + 1], &sv[2..n + 2]);
    let mut any = flags[0] | flags[w - 1];
    let f = &mut flags[1..n + 1];
    for i in 0..n {
        let v = c1[i];
        let lb = u1 * (s0[i] + s2[i]) + u0 * s1[i];
        // `!(u > v)` as in is_max3 (NaN neighbours do not reject).
        let max3 = !(a0[i] > v)
            & !(a1[i] > v)
            & !(a2[i] > v)
            & !(c0[i] > v)
            & !(c2[i] > v)
            & !(b0[i] > v)
            & !(b1[i] > v)
            & !(b2[i] > v);
        let m = ((v > floor) & (v > 0.0) & (v * v >= t2 * lb) & max3) as u8;
        f[i] = m;
        any |= m;
    }
    any != 0
}

/// Var D(p) = Σ k²·ε² (`k2d`: the squared 2-D weights), with the same
/// reflecting border as the filters.
fn dog_variance(k2d: &[f32], folds: &mut BorderFolds, noise: Rows, w: usize, h: usize, x: usize, y: usize) -> f64 {
    let radius = folds.r;
    let r = radius as isize;
    let side = 2 * radius + 1;
    let inside = x as isize >= r && y as isize >= r && x as isize + r < w as isize && y as isize + r < h as isize;
    if inside {
        let mut acc = 0.0f64;
        for j in 0..side {
            let nz = &noise.row(y + j - radius)[x - radius..x - radius + side];
            let kz = &k2d[j * side..(j + 1) * side];
            let mut s = 0.0f32;
            for (a, b) in nz.iter().zip(kz) {
                s += a * b;
            }
            acc += s as f64;
        }
        acc
    } else {
        // Near the border several taps read the same pixel, so their weights
        // add before squaring. Reflection acts on each axis separately, so
        // fold the 1-D kernels per axis: k_eff(sx, sy) = a₁(sx)b₁(sy) − a₂(sx)b₂(sy).
        folds.sum(noise, (w, h), (x, y), false)
    }
}

/// Folded 1-D weights: (pixel index, inner weight, outer weight).
type Folded = Vec<(usize, f64, f64)>;

/// The folded 1-D weights of every border coordinate (within the filter
/// radius of an edge) of each axis, for one frame size: folding looks up
/// each tap's pixel among those already folded, too slow to repeat for each
/// border candidate (almost half of the candidates on a 512² frame).
#[derive(Debug, Clone)]
struct BorderFolds {
    /// The inner and outer 1-D kernels zero-padded to ±r.
    k1: Vec<f64>,
    k2: Vec<f64>,
    r: usize,
    /// Frame size (w, h) the folds are for.
    size: (usize, usize),
    /// Per coordinate: its folded weights, empty away from the edges.
    x: Vec<Folded>,
    y: Vec<Folded>,
    /// Scratch for the weights of a coordinate away from the edges.
    tmp: (Folded, Folded),
}

impl BorderFolds {
    fn new(k1: Vec<f64>, k2: Vec<f64>, r: usize) -> Self {
        BorderFolds {
            k1,
            k2,
            r,
            size: (0, 0),
            x: Vec::new(),
            y: Vec::new(),
            tmp: (Vec::new(), Vec::new()),
        }
    }

    fn prepare(&mut self, w: usize, h: usize) {
        if self.size == (w, h) && self.x.len() == w && self.y.len() == h {
            return;
        }
        let (k1, k2, r) = (&self.k1, &self.k2, self.r);
        let axis = |n: usize| -> Vec<Folded> {
            (0..n)
                .map(|c| {
                    let mut f = Vec::new();
                    if c < r || c + r >= n {
                        fold(k1, k2, r, c, n, &mut f);
                    }
                    f
                })
                .collect()
        };
        (self.x, self.y, self.size) = (axis(w), axis(h), (w, h));
    }

    /// Σ k_eff²·ε² around pixel (x, y) with the folded weights, over every
    /// pixel the kernel reaches, or (`near`) over its 3×3 neighbourhood only.
    fn sum(&mut self, noise: Rows, (w, h): (usize, usize), (x, y): (usize, usize), near: bool) -> f64 {
        // The folds of the border coordinates are made once per frame size.
        self.prepare(w, h);
        let BorderFolds {
            k1,
            k2,
            r,
            x: fx,
            y: fy,
            tmp: (tx, ty),
            ..
        } = self;
        let fx = axis_weights(fx, k1, k2, *r, x, tx);
        let fy = axis_weights(fy, k1, k2, *r, y, ty);
        let keep = |s: usize, c: usize| !near || (s + 1 >= c && s <= c + 1);
        let mut acc = 0.0;
        for &(sy, b1, b2) in fy.iter().filter(|e| keep(e.0, y)) {
            let nrow = noise.row(sy);
            for &(sx, a1, a2) in fx.iter().filter(|e| keep(e.0, x)) {
                let kv = a1 * b1 - a2 * b2;
                acc += kv * kv * nrow[sx] as f64;
            }
        }
        acc
    }
}

/// The 1-D weights around `c`: folded (from `cache`) near an edge, else the
/// kernels themselves (what `fold` gives there: no tap leaves the axis).
fn axis_weights<'a>(
    cache: &'a [Folded],
    k1: &[f64],
    k2: &[f64],
    r: usize,
    c: usize,
    tmp: &'a mut Folded,
) -> &'a Folded {
    if !cache[c].is_empty() {
        return &cache[c];
    }
    tmp.clear();
    tmp.extend(k1.iter().zip(k2).enumerate().map(|(j, (&a, &b))| (c + j - r, a, b)));
    tmp
}

/// Folds the two centred 1-D kernels (radius `r`, zero-padded) onto the
/// reflected pixel indices around `c` on an axis of length `n`.
fn fold(k1: &[f64], k2: &[f64], r: usize, c: usize, n: usize, out: &mut Folded) {
    out.clear();
    for (j, (&a, &b)) in k1.iter().zip(k2).enumerate() {
        let s = reflect(c as isize + j as isize - r as isize, n);
        match out.iter_mut().find(|e| e.0 == s) {
            Some(e) => {
                e.1 += a;
                e.2 += b;
            }
            None => out.push((s, a, b)),
        }
    }
}

/// True if `dog[y][x]` is ≥ its 8 neighbours (cheap first test).
#[inline(always)]
fn is_max3(dog: Rows, w: usize, h: usize, x: usize, y: usize) -> bool {
    let v = dog.at(y, x);
    let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for u in &dog.row(yy)[x0..=x1] {
            if *u > v {
                return false;
            }
        }
    }
    true
}

/// Half-widths of the minimum-distance disc of radius `r` px: row offset
/// |dy| ≤ r (index) reaches columns |dx| ≤ ⌊√(r² − dy²)⌋, i.e. the pixels
/// with dx² + dy² ≤ r². The 8 neighbours are always in reach (a candidate is
/// a peak, as [`is_max3`] requires first), which matters only for r ≤ 1.
fn disc_half_widths(r: usize) -> Vec<usize> {
    (0..=r.max(1))
        .map(|dy| {
            let left = (r * r).saturating_sub(dy * dy);
            // ⌊√left⌋, exact for any size (the f64 root is off by at most one).
            let mut hw = (left as f64).sqrt() as usize;
            while hw * hw > left {
                hw -= 1;
            }
            while (hw + 1) * (hw + 1) <= left {
                hw += 1;
            }
            if dy <= 1 {
                hw.max(1)
            } else {
                hw
            }
        })
        .collect()
}

/// True if `dog[y][x]` is the maximum of the disc `half` (row half-widths
/// by |dy|, from [`disc_half_widths`]) around it; ties go to the first pixel
/// in raster order.
#[inline]
fn is_window_max(dog: Rows, w: usize, h: usize, x: usize, y: usize, half: &[usize]) -> bool {
    let v = dog.at(y, x);
    let r = half.len() - 1;
    for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
        let hw = half[yy.abs_diff(y)];
        let x0 = x.saturating_sub(hw);
        for (xx, &u) in (x0..).zip(&dog.row(yy)[x0..=(x + hw).min(w - 1)]) {
            let before = (yy, xx) < (y, x);
            if u > v || (before && u == v) {
                return false;
            }
        }
    }
    true
}

/// Centroid of the positive DoG response in the 3×3 window (px, centres at +0.5).
fn centroid3(dog: Rows, w: usize, h: usize, x: usize, y: usize) -> (f64, f64) {
    let (mut s, mut sx, mut sy) = (0.0f64, 0.0, 0.0);
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        let x0 = x.saturating_sub(1);
        for (xx, &u) in (x0..).zip(&dog.row(yy)[x0..=(x + 1).min(w - 1)]) {
            let v = u.max(0.0) as f64;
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
/// frame median if none) and gives them the stand-in noise of eq. 9. Only
/// the mask decides who is a neighbour, so filling in place gives the same
/// values as filling a copy.
fn fill_blemishes(
    d: &mut [f32],
    noise: &mut [f32],
    idx: &[usize],
    blemish: &[bool],
    fill_var: f32,
    w: usize,
    h: usize,
) {
    for &i in idx {
        fill_blemish_ring(d, noise, h.max(1), i, blemish, fill_var, w, h);
    }
}

/// Fills blemish pixel `i` of a frame held in rings of `rows` rows (frame
/// row y in slot y mod rows; `i` and `blemish` index the whole frame): the
/// mean of its good 8-neighbours, which must be final, with noise
/// `fill_var` + max(d,0) + 1, as [`Detector::detect`] fills blemishes; for
/// callers that make a frame ready a few rows at a time.
#[allow(clippy::too_many_arguments)]
pub fn fill_blemish_ring(
    d: &mut [f32],
    noise: &mut [f32],
    rows: usize,
    i: usize,
    blemish: &[bool],
    fill_var: f32,
    w: usize,
    h: usize,
) {
    let (x, y) = (i % w, i / w);
    let (mut s, mut n) = (0.0f32, 0);
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
            if !blemish[yy * w + xx] {
                s += d[(yy % rows) * w + xx];
                n += 1;
            }
        }
    }
    let v = if n > 0 { s / n as f32 } else { 0.0 };
    let k = (y % rows) * w + x;
    d[k] = v;
    noise[k] = fill_var + v.max(0.0) + 1.0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[allow(clippy::too_many_arguments)]
    fn input<'a>(
        d: &'a [f32],
        noise: &'a [f32],
        idx: &'a [usize],
        bl: &'a [bool],
        fill: f32,
        w: usize,
        h: usize,
    ) -> DetectInput<'a> {
        let min_noise_e2 = noise.iter().copied().fold(f32::INFINITY, f32::min);
        DetectInput {
            width: w,
            height: h,
            d_e: d,
            noise_e2: noise,
            blemish_idx: idx,
            blemish: bl,
            fill_var_e2: fill,
            min_noise_e2,
        }
    }

    fn spot(w: usize, h: usize, cx: f64, cy: f64, n: f64, s: f64, bg: f32) -> Vec<f32> {
        let mut v = vec![bg; w * h];
        for y in 0..h {
            for x in 0..w {
                let dx = x as f64 + 0.5 - cx;
                let dy = y as f64 + 0.5 - cy;
                v[y * w + x] +=
                    (n / (2.0 * std::f64::consts::PI * s * s) * (-(dx * dx + dy * dy) / (2.0 * s * s)).exp()) as f32;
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
        det.detect(&input(&d, &noise, &[], &vec![false; w * h], 1.0, w, h), &mut c);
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
        det.detect(&input(&d, &noise, &[], &vec![false; w * h], 1.0, w, h), &mut c);
        assert!(c.is_empty(), "{c:?}");
        // With its noise ignored (uniform ε²) the same pixel is a false detection.
        let flat: Vec<f32> = vec![7.0; w * h];
        det.detect(&input(&d, &flat, &[], &vec![false; w * h], 1.0, w, h), &mut c);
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
        det.detect(&input(&d, &noise, &[16 * w + 14], &bl, 2.0, w, h), &mut c);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].col, c[0].row), (16, 16));
    }

    #[test]
    fn ring_slots_equal_the_remainder() {
        let data = vec![0.0f32; 1];
        for rows in (1..300).chain([511, 512, 1000, 4095, 65_537, 1 << 20, u32::MAX as usize]) {
            let r = Rows::new(&data, 0, rows);
            let ys = (0..2000).chain([rows - 1, rows, rows + 1, 3 * rows - 1, 123_456_789, u32::MAX as usize]);
            for y in ys.chain([u32::MAX as usize + 5, usize::MAX]) {
                assert_eq!(r.slot(y), y % rows, "{y} mod {rows}");
            }
        }
    }

    #[test]
    fn dog_variance_is_exact_at_borders_and_inside() {
        // Brute force: the weight of pixel q in D(p) is the DoG of an impulse at q, read at p.
        let (w, h) = (26, 24);
        let mut det = Detector::new(DetectConfig::default());
        let noise: Vec<f32> = (0..w * h).map(|i| 1.0 + (i % 7) as f32 * 3.0).collect();
        for (x, y) in [(0, 0), (2, 13), (25, 23), (12, 12), (5, 1)] {
            let mut brute = 0.0f64;
            let mut imp = vec![0.0f32; w * h];
            let mut out = vec![0.0f32; w * h];
            for q in 0..w * h {
                imp.iter_mut().for_each(|v| *v = 0.0);
                imp[q] = 1.0;
                det.dog.apply(&imp, w, h, &mut out);
                let k = out[y * w + x] as f64;
                brute += k * k * noise[q] as f64;
            }
            let v = dog_variance(&det.k2, &mut det.folds, Rows::new(&noise, w, h), w, h, x, y);
            assert!((v / brute - 1.0).abs() < 1e-4, "({x},{y}): {v} vs {brute}");
        }
    }

    /// The definition of a candidate's reach, written out by brute force:
    /// true if `dog[y][x]` is the maximum of the pixels within Euclidean
    /// distance r (and its 8 neighbours), ties to the first in raster order.
    fn is_disc_max_brute(dog: &[f32], w: usize, h: usize, x: usize, y: usize, r: usize) -> bool {
        let v = dog[y * w + x];
        (0..h).all(|yy| {
            (0..w).all(|xx| {
                let (dx, dy) = (xx.abs_diff(x), yy.abs_diff(y));
                let reach = dx * dx + dy * dy <= r * r || (dx <= 1 && dy <= 1);
                let u = dog[yy * w + xx];
                !reach || !(u > v || ((yy, xx) < (y, x) && u == v))
            })
        })
    }

    #[test]
    fn disc_half_widths_are_the_disc() {
        for r in 0..40usize {
            let half = disc_half_widths(r);
            assert_eq!(half.len(), r.max(1) + 1);
            for (dy, &hw) in half.iter().enumerate() {
                let inside = |dx: usize| dx * dx + dy * dy <= r * r || (dx <= 1 && dy <= 1);
                assert!(inside(hw) && !inside(hw + 1), "r {r}, dy {dy}: {hw}");
            }
        }
    }

    /// The prefilters only skip work: on noisy frames with spots, noisy
    /// pixels and borders, `detect` finds exactly what the definition (every
    /// pixel: maximum within the minimum distance, a disc, and exact SNR ≥
    /// threshold) finds, at several minimum distances.
    #[test]
    fn prefilters_reject_nothing_the_definition_keeps() {
        let (w, h) = (67, 53);
        let mut s = 12345u64;
        let mut u = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for trial in 0..6 {
            let bg = [0.0, 2.0, 10.0, 50.0, 100.0, 5.0][trial];
            let mut d = vec![bg as f32; w * h];
            // Random spots, and bright ones in the last interior column and
            // next to the left border (where the vector runs end).
            for k in 0..14 {
                let (cx, cy, n) = match k {
                    12 => (w as f64 - 1.5, h as f64 / 3.0, 3000.0),
                    13 => (1.5, 2.0 * h as f64 / 3.0, 3000.0),
                    _ => (u() * w as f64, u() * h as f64, 100.0 + 2000.0 * u()),
                };
                d.iter_mut()
                    .zip(spot(w, h, cx, cy, n, 1.4, 0.0))
                    .for_each(|(a, b)| *a += b);
            }
            // Per-pixel read noise, 3 % of pixels noisy (10–40 e⁻ rms).
            let rn: Vec<f32> = (0..w * h)
                .map(|_| if u() < 0.03 { (10.0 + 30.0 * u()).powi(2) } else { 1.0 + 3.0 * u() } as f32)
                .collect();
            for (v, &r) in d.iter_mut().zip(&rn) {
                let z = (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
                *v += (z * (r as f64 + v.max(0.0) as f64).sqrt()) as f32;
            }
            let noise: Vec<f32> = d.iter().zip(&rn).map(|(&v, &r)| r + v.max(0.0) + 1.0).collect();
            let cfg = DetectConfig {
                threshold_snr: [5.0, 3.0, 5.0, 8.0, 4.0, 2.0][trial],
                min_distance_px: [3, 2, 5, 3, 1, 4][trial],
                ..DetectConfig::default()
            };
            let mut det = Detector::new(cfg);
            let mut got = Vec::new();
            det.detect(&input(&d, &noise, &[], &vec![false; w * h], 1.0, w, h), &mut got);
            let mut dog = vec![0.0f32; w * h];
            det.dog.apply(&d, w, h, &mut dog);
            let r = cfg.min_distance_px;
            let mut want = Vec::new();
            for y in 0..h {
                for x in 0..w {
                    if !is_disc_max_brute(&dog, w, h, x, y, r) {
                        continue;
                    }
                    let var = dog_variance(&det.k2, &mut det.folds, Rows::new(&noise, w, h), w, h, x, y);
                    let snr = dog[y * w + x] as f64 / var.sqrt();
                    if snr >= cfg.threshold_snr {
                        let (x_px, y_px) = centroid3(Rows::new(&dog, w, h), w, h, x, y);
                        want.push(Candidate {
                            row: y,
                            col: x,
                            x_px,
                            y_px,
                            snr,
                        });
                    }
                }
            }
            assert!(
                want.len() >= 3,
                "trial {trial}: too few candidates to test ({})",
                want.len()
            );
            assert_eq!(got, want, "trial {trial}");
            // Every instruction set's prefilter (not only the one this CPU
            // picks) flags every interior candidate.
            let t2 = (cfg.threshold_snr * cfg.threshold_snr) as f32;
            let min_noise = noise.iter().copied().fold(f32::INFINITY, f32::min);
            let floor = (cfg.threshold_snr * (det.sum_k2 * min_noise as f64).sqrt()) as f32;
            let bound = (det.k2_centre[4], floor, t2);
            type Pre = fn(Rows, Rows, usize, usize, (f32, f32), (f32, f32, f32), &mut [f32], &mut [u8]) -> bool;
            let mut paths: Vec<(&str, Pre)> = vec![("portable", prefilter_interior_impl)];
            #[cfg(target_arch = "x86_64")]
            {
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the features were just checked.
                    paths.push(("avx2", |a, b, c, d, e, f, g, h| unsafe {
                        prefilter_interior_avx2(a, b, c, d, e, f, g, h)
                    }));
                }
                if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw") {
                    // SAFETY: as above.
                    paths.push(("avx512", |a, b, c, d, e, f, g, h| unsafe {
                        prefilter_interior_avx512(a, b, c, d, e, f, g, h)
                    }));
                }
            }
            for (name, pre) in paths {
                let (mut sv, mut flags) = (vec![0.0f32; w], vec![0u8; w]);
                for y in 1..h - 1 {
                    let (dr, nr) = (Rows::new(&dog, w, h), Rows::new(&noise, w, h));
                    let any = pre(dr, nr, y, w, det.u_sep, bound, &mut sv, &mut flags);
                    for c in want.iter().filter(|c| c.row == y && c.col > 0 && c.col + 1 < w) {
                        assert!(
                            any && flags[c.col] == 1,
                            "{name} misses ({}, {y}) in trial {trial}",
                            c.col
                        );
                    }
                }
            }
        }
    }

    /// Streamed detection from a source that keeps only a ring of
    /// [`Detector::source_ring_rows`] rows (unprepared rows hold NaN) finds
    /// what detection on the finished frame finds, blemish filling included,
    /// for frames shorter and taller than the ring, and reports each
    /// candidate through `found` while its ROI rows are still held.
    #[test]
    fn streamed_detection_equals_whole_frame_detection() {
        struct Lazy<'a> {
            d: Vec<f32>,
            noise: Vec<f32>,
            full: (&'a [f32], &'a [f32]),
            idx: &'a [usize],
            bl: &'a [bool],
            w: usize,
            h: usize,
            ring: usize,
            rows: usize,
            copied: usize,
            filled: usize,
            found: Vec<Candidate>,
        }
        impl RowSource for Lazy<'_> {
            fn prepare(&mut self, upto: usize) {
                assert!(upto >= self.rows, "prepare must not go back");
                let (w, ring) = (self.w, self.ring);
                for y in self.copied..(upto + 1).min(self.h) {
                    let s = (y % ring) * w;
                    self.d[s..s + w].copy_from_slice(&self.full.0[y * w..(y + 1) * w]);
                    self.noise[s..s + w].copy_from_slice(&self.full.1[y * w..(y + 1) * w]);
                }
                self.copied = self.copied.max((upto + 1).min(self.h));
                while self.filled < self.idx.len() && self.idx[self.filled] < upto * w {
                    let i = self.idx[self.filled];
                    fill_blemish_ring(&mut self.d, &mut self.noise, ring, i, self.bl, 2.0, w, self.h);
                    self.filled += 1;
                }
                self.rows = upto;
            }
            fn d(&self) -> Rows<'_> {
                Rows::new(&self.d, self.w, self.ring)
            }
            fn noise(&self) -> Rows<'_> {
                Rows::new(&self.noise, self.w, self.ring)
            }
            fn found(&mut self, c: &Candidate) {
                // The ROI rows (half size 5) are prepared and still in the ring.
                let (r0, r1) = (c.row.saturating_sub(5), (c.row + 6).min(self.h));
                assert!(
                    r1 <= self.copied && r0 + self.ring >= self.copied,
                    "ROI of {c:?} not held"
                );
                for r in r0..r1 {
                    let s = (r % self.ring) * self.w;
                    assert!(self.d[s..s + self.w].iter().all(|v| v.is_finite()));
                }
                self.found.push(*c);
            }
        }
        for (w, h) in [(45, 90), (31, 7), (64, 33), (40, 200)] {
            let mut d = vec![4.0f32; w * h];
            let spots = [
                (10.5, 3.2, 900.0),
                (30.1, h as f64 - 2.4, 1500.0),
                (20.0, h as f64 / 2.0, 700.0),
                (12.0, h as f64 * 0.8, 1200.0),
            ];
            for (cx, cy, n) in spots {
                d.iter_mut()
                    .zip(spot(w, h, cx, cy, n, 1.4, 0.0))
                    .for_each(|(a, b)| *a += b);
            }
            let mut noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
            let mut bl = vec![false; w * h];
            let idx: Vec<usize> = vec![3 * w + 11, (h / 2) * w + 19, (h - 1) * w + w - 1];
            for &i in &idx {
                d[i] = 4000.0;
                noise[i] = 1e8;
                bl[i] = true;
            }
            let mut det = Detector::new(DetectConfig::default());
            let mut want = Vec::new();
            det.detect(&input(&d, &noise, &idx, &bl, 2.0, w, h), &mut want);
            // A fresh detector: no DoG rows left over from the run above.
            let mut det = Detector::new(DetectConfig::default());
            let ring = det.source_ring_rows(5);
            let mut lazy = Lazy {
                d: vec![f32::NAN; w * ring],
                noise: vec![f32::NAN; w * ring],
                full: (&d, &noise),
                idx: &idx,
                bl: &bl,
                w,
                h,
                ring,
                rows: 0,
                copied: 0,
                filled: 0,
                found: Vec::new(),
            };
            let min_noise = noise.iter().copied().fold(f32::INFINITY, f32::min);
            let mut got = Vec::new();
            det.detect_rows(w, h, min_noise, &mut lazy, &mut got);
            assert!(want.len() >= 2, "{w}×{h}: nothing to compare");
            assert_eq!(got, want, "{w}×{h}");
            assert_eq!(lazy.found, want, "{w}×{h}: found()");
            assert_eq!(lazy.rows, h);
        }
    }

    #[test]
    fn spot_at_the_corner_is_found() {
        let (w, h) = (20, 20);
        let d = spot(w, h, 0.7, 0.6, 1500.0, 1.4, 5.0);
        let noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
        let mut det = Detector::new(DetectConfig::default());
        let mut c = Vec::new();
        det.detect(&input(&d, &noise, &[], &vec![false; w * h], 2.0, w, h), &mut c);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].col, c[0].row), (0, 0));
    }

    /// The minimum distance is Euclidean: with r = 3 px, two spots 4 px
    /// apart on a diagonal (their pixels (3, 3) apart, 4.24 px, which the
    /// old square window merged) are both found; two spots 2 px apart are
    /// one candidate; isolated spots are one candidate each, at their pixel.
    #[test]
    fn min_distance_is_a_disc() {
        // Pixel 100 nm, FWHM 230 nm: σ = 0.977 px.
        let s = 230.0 / 2.354_820_045 / 100.0;
        let (w, h) = (40, 40);
        let cfg = DetectConfig {
            psf_sigma_px: s,
            min_distance_px: 3,
            ..DetectConfig::default()
        };
        let detect = |spots: &[(f64, f64)]| {
            let mut d = vec![10.0f32; w * h];
            for &(cx, cy) in spots {
                d.iter_mut()
                    .zip(spot(w, h, cx, cy, 1000.0, s, 0.0))
                    .for_each(|(a, b)| *a += b);
            }
            let noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
            let mut det = Detector::new(cfg);
            let mut c = Vec::new();
            det.detect(&input(&d, &noise, &[], &vec![false; w * h], 2.0, w, h), &mut c);
            c
        };
        let d4 = 4.0 / std::f64::consts::SQRT_2;
        // Pixel centres: the spots sit at (3, 3) px from each other, 4.24 px apart.
        for (x0, y0) in [(15.5, 15.5), (15.5, 25.5)] {
            let (x1, y1) = (x0 + 3.0, y0 + if y0 < 20.0 { 3.0 } else { -3.0 });
            let c = detect(&[(x0, y0), (x1, y1)]);
            assert_eq!(c.len(), 2, "(3, ±3) px apart: {c:?}");
        }
        // 4 px apart on a diagonal at sub-pixel positions.
        let c = detect(&[(15.3, 15.4), (15.3 + d4, 15.4 + d4)]);
        assert_eq!(c.len(), 2, "4 px apart on a diagonal: {c:?}");
        // 2 px apart: the minimum distance keeps one.
        let c = detect(&[(15.5, 15.5), (17.5, 15.5)]);
        assert_eq!(c.len(), 1, "2 px apart: {c:?}");
        let c = detect(&[(15.5, 15.5), (16.9, 16.9)]);
        assert_eq!(c.len(), 1, "2 px apart on a diagonal: {c:?}");
        // Isolated spots: one candidate each, at their pixel.
        let c = detect(&[(12.3, 9.8), (28.6, 30.1)]);
        assert_eq!(c.len(), 2, "{c:?}");
        assert_eq!([(c[0].col, c[0].row), (c[1].col, c[1].row)], [(12, 9), (28, 30)]);
    }
}
