//! The difference-of-Gaussians filter, fused: both Gaussians share one
//! padded copy of each row (each shifted load feeds both kernels), and the
//! vertical pass writes D = G₁∗d − G₂∗d directly for several output rows at
//! once, so each row of the horizontal results is loaded once per group of
//! rows instead of once per output row. The filter is bound by loads, not
//! multiply-adds; these two changes cut the loads per pixel from ~68 to ~25.
//! x86-64 gets AVX-512 or AVX2+FMA kernels (checked at run time); elsewhere
//! a portable version computes the same sums.

use smlm_core::filter::reflect;

/// Lanes per horizontal block (a multiple of every vertical block width).
const L: usize = 64;

/// Values per 64 bytes (cache line, AVX-512 vector).
const ALIGN: usize = 16;

/// Index of the first 64-byte-aligned value of `v`.
fn aligned_offset(v: &[f32]) -> usize {
    v.as_ptr().align_offset(64).min(ALIGN - 1)
}

/// Reusable buffers of the fused DoG.
#[derive(Debug, Clone, Default)]
pub struct DogFilter {
    k1: Vec<f32>,
    k2: Vec<f32>,
    /// k₁ and −k₂ zero-padded for the vertical kernels' row group.
    k1v: Vec<f32>,
    k2v: Vec<f32>,
    padded: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    /// Offsets of the first 64-byte-aligned value of h1 and h2.
    h_off: (usize, usize),
    rows1: Vec<usize>,
    rows2: Vec<usize>,
    /// Where a streamed application stands (see [`DogFilter::begin`]).
    st: Option<Stream>,
    /// The padded row's border slots and the row values they reflect.
    border: Vec<(usize, usize)>,
    /// Blocks (in values, multiples of L) whose horizontal pass reads the
    /// source row in place: every tap they read lies inside the row.
    direct: (usize, usize),
    /// Ring offsets of the horizontal rows that frame rows −r … h + r + rows
    /// reflect to (index y + r), for the groups at the top and bottom; made
    /// once per geometry (h, ring, wb, r, rows): a reflection and a modulo
    /// per row cost two divisions each.
    edge_slots: Vec<usize>,
    edge_key: (usize, usize, usize, usize, usize),
}

/// The state of one streamed application: frame size, block and ring
/// geometry, horizontal rows made, and the next group's first output row.
#[derive(Clone, Copy)]
struct Stream {
    w: usize,
    h: usize,
    r: usize,
    r1: usize,
    r2: usize,
    wb: usize,
    ring: usize,
    made: usize,
    y0: usize,
    kern: Kernels,
}

impl std::fmt::Debug for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Stream({}×{}, next row {})", self.w, self.h, self.y0)
    }
}

/// The row kernels of one instruction set.
#[derive(Clone, Copy)]
struct Kernels {
    /// Horizontal pass of the narrow kernel `kn` and the wide kernel `kw`
    /// (both odd, `kn` no longer than `kw`) over one padded row `p`
    /// (`(kw.len()−1)/2` reflected values each side): writes `wb` values to each output.
    hrow: unsafe fn(p: *const f32, kn: &[f32], kw: &[f32], wb: usize, on: *mut f32, ow: *mut f32),
    /// Vertical pass for a group of `rows` output rows, of which the first
    /// `nr` are stored: `dst` row q (stride `w`) = Σᵢ k[i−q]·a[ra[i]..] + (same
    /// for b), with the kernels given zero-padded by `rows − 1` taps each side
    /// and `ra.len() = rows + k.len() − 1` for the unpadded k.
    #[allow(clippy::type_complexity)]
    vrows: unsafe fn(
        a: *const f32,
        ka: &[f32],
        ra: &[usize],
        b: *const f32,
        kb: &[f32],
        rb: &[usize],
        nr: usize,
        w: usize,
        dst: *mut f32,
    ),
    /// Output rows per vertical group.
    rows: usize,
    /// Lanes per vertical block: the last block of a row reads up to this
    /// many values past the row (into the next row or the buffer's slack).
    vblock: usize,
}

/// Stamps out the row kernels for one x86-64 instruction set.
macro_rules! simd_kernels {
    ($m:ident, $feat:literal, $reg:ident, $lanes:expr, $nh:expr, $rows:expr, $nv:expr,
     $zero:ident, $set1:ident, $loadu:ident, $storeu:ident, $fmadd:ident) => {
        #[cfg(target_arch = "x86_64")]
        mod $m {
            use std::arch::x86_64::*;
            /// Output rows per vertical group (accumulators: ROWS·NV registers).
            pub const ROWS: usize = $rows;
            pub const VBLOCK: usize = NV * W;
            const W: usize = $lanes;
            /// Vectors per horizontal block (2·NH accumulators).
            const NH: usize = $nh;
            /// Vectors per vertical block.
            const NV: usize = $nv;

            /// # Safety
            /// The CPU supports the feature; `p` has `wb + kw.len() − 1` values,
            /// `on`/`ow` have room for `wb` values, `wb` is a multiple of NH·W.
            #[target_feature(enable = $feat)]
            pub unsafe fn hrow(p: *const f32, kn: &[f32], kw: &[f32], wb: usize, on: *mut f32, ow: *mut f32) {
                let off = (kw.len() - kn.len()) / 2;
                let mut xb = 0;
                while xb < wb {
                    let mut an = [$zero(); NH];
                    let mut aw = [$zero(); NH];
                    let q = p.add(xb);
                    for (j, &k) in kw.iter().enumerate() {
                        let kv = $set1(k);
                        let mut v = [$zero(); NH];
                        for i in 0..NH {
                            v[i] = $loadu(q.add(j + i * W));
                            // Keep the loaded vector in a register: otherwise
                            // LLVM folds the load into both multiply-adds and
                            // the (load-bound) pass loads it twice.
                            std::arch::asm!("/* {0} */", inout($reg) v[i], options(pure, nomem, nostack, preserves_flags));
                            aw[i] = $fmadd(kv, v[i], aw[i]);
                        }
                        if j >= off && j < off + kn.len() {
                            let kv = $set1(*kn.get_unchecked(j - off));
                            for i in 0..NH {
                                an[i] = $fmadd(kv, v[i], an[i]);
                            }
                        }
                    }
                    for i in 0..NH {
                        $storeu(on.add(xb + i * W), an[i]);
                        $storeu(ow.add(xb + i * W), aw[i]);
                    }
                    xb += NH * W;
                }
            }

            /// # Safety
            /// The CPU supports the feature; every `ra`/`rb` offset plus the
            /// row width rounded up to NV·W lanes stays inside `a`/`b`; `dst`
            /// has `nr ≤ ROWS` rows of `w` values; `ka` is padded by ROWS − 1
            /// zeros each side and `ra.len() = ka.len() − (ROWS − 1)` (same for b).
            #[allow(clippy::too_many_arguments)]
            #[target_feature(enable = $feat)]
            pub unsafe fn vrows(
                a: *const f32,
                ka: &[f32],
                ra: &[usize],
                b: *const f32,
                kb: &[f32],
                rb: &[usize],
                nr: usize,
                w: usize,
                dst: *mut f32,
            ) {
                let bw = NV * W;
                let mut xb = 0;
                while xb < w {
                    let mut acc = [[$zero(); NV]; ROWS];
                    for (src, k, rows) in [(a, ka, ra), (b, kb, rb)] {
                        // k is zero-padded by ROWS − 1 taps each side and rows
                        // has ROWS − 1 + len entries: input row i feeds output
                        // row q through padded tap i − q + ROWS − 1, with no
                        // branch in the loop (the zero taps cost fewer cycles
                        // than the branches would).
                        for (i, &ro) in rows.iter().enumerate() {
                            let s = src.add(ro + xb);
                            let mut v = [$zero(); NV];
                            for u in 0..NV {
                                v[u] = $loadu(s.add(u * W));
                            }
                            let kq = k.as_ptr().add(i);
                            for q in 0..ROWS {
                                let kv = $set1(*kq.add(ROWS - 1 - q));
                                for u in 0..NV {
                                    acc[q][u] = $fmadd(kv, v[u], acc[q][u]);
                                }
                            }
                        }
                    }
                    let n = (w - xb).min(bw);
                    let mut tmp = [0.0f32; NV * W];
                    for q in 0..nr.min(ROWS) {
                        let d = dst.add(q * w + xb);
                        if n == bw {
                            for u in 0..NV {
                                $storeu(d.add(u * W), acc[q][u]);
                            }
                        } else {
                            for u in 0..NV {
                                $storeu(tmp.as_mut_ptr().add(u * W), acc[q][u]);
                            }
                            std::ptr::copy_nonoverlapping(tmp.as_ptr(), d, n);
                        }
                    }
                    xb += bw;
                }
            }
        }
    };
}

// AVX-512: 16 registers hold 4 rows × 4 vectors of accumulators (per input
// row: 4 loads and 4 broadcasts feed 16 multiply-adds). Blocks of 64 lanes
// tile every row exactly (the rows hold a multiple of 64 values): 6 vectors
// per row did more work on 512-wide frames (576 lanes for 512) and were 18 %
// slower on them in isolation.
simd_kernels!(
    avx512,
    "avx512f",
    zmm_reg,
    16,
    4,
    4,
    4,
    _mm512_setzero_ps,
    _mm512_set1_ps,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_fmadd_ps
);
// AVX2: 16 registers hold 4 rows × 2 vectors.
simd_kernels!(
    avx2,
    "avx2,fma",
    ymm_reg,
    8,
    4,
    4,
    2,
    _mm256_setzero_ps,
    _mm256_set1_ps,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_fmadd_ps
);

/// Portable row kernels: the same sums, one output row at a time.
mod portable {
    pub const ROWS: usize = 1;
    pub const VBLOCK: usize = 1;

    /// # Safety
    /// As the SIMD `hrow` (no CPU requirement).
    pub unsafe fn hrow(p: *const f32, kn: &[f32], kw: &[f32], wb: usize, on: *mut f32, ow: *mut f32) {
        let off = (kw.len() - kn.len()) / 2;
        // SAFETY: the caller guarantees the lengths.
        let (p, on, ow) = unsafe {
            (
                std::slice::from_raw_parts(p, wb + kw.len() - 1),
                std::slice::from_raw_parts_mut(on, wb),
                std::slice::from_raw_parts_mut(ow, wb),
            )
        };
        on.fill(0.0);
        ow.fill(0.0);
        for (j, &k) in kw.iter().enumerate() {
            for (o, &v) in ow.iter_mut().zip(&p[j..j + wb]) {
                *o += k * v;
            }
        }
        for (j, &k) in kn.iter().enumerate() {
            for (o, &v) in on.iter_mut().zip(&p[off + j..off + j + wb]) {
                *o += k * v;
            }
        }
    }

    /// # Safety
    /// As the SIMD `vrows` with ROWS = 1 (no padding).
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn vrows(
        a: *const f32,
        ka: &[f32],
        ra: &[usize],
        b: *const f32,
        kb: &[f32],
        rb: &[usize],
        nr: usize,
        w: usize,
        dst: *mut f32,
    ) {
        debug_assert_eq!(nr, 1);
        // SAFETY: the caller guarantees the lengths.
        let out = unsafe { std::slice::from_raw_parts_mut(dst, w) };
        out.fill(0.0);
        for (src, k, rows) in [(a, ka, ra), (b, kb, rb)] {
            for (&kv, &ro) in k.iter().zip(rows) {
                // SAFETY: as above.
                let s = unsafe { std::slice::from_raw_parts(src.add(ro), w) };
                for (o, &v) in out.iter_mut().zip(s) {
                    *o += kv * v;
                }
            }
        }
    }
}

impl Kernels {
    fn portable() -> Self {
        Kernels {
            hrow: portable::hrow,
            vrows: portable::vrows,
            rows: portable::ROWS,
            vblock: portable::VBLOCK,
        }
    }

    /// The fastest kernels this CPU runs.
    fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return Kernels {
                    hrow: avx512::hrow,
                    vrows: avx512::vrows,
                    rows: avx512::ROWS,
                    vblock: avx512::VBLOCK,
                };
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Kernels {
                    hrow: avx2::hrow,
                    vrows: avx2::vrows,
                    rows: avx2::ROWS,
                    vblock: avx2::VBLOCK,
                };
            }
        }
        Self::portable()
    }

    /// Every kernel set this CPU runs (for tests).
    #[cfg(test)]
    fn all() -> Vec<(&'static str, Self)> {
        let mut v = vec![("portable", Self::portable())];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                v.push((
                    "avx2",
                    Kernels {
                        hrow: avx2::hrow,
                        vrows: avx2::vrows,
                        rows: avx2::ROWS,
                        vblock: avx2::VBLOCK,
                    },
                ));
            }
            if std::is_x86_feature_detected!("avx512f") {
                v.push((
                    "avx512",
                    Kernels {
                        hrow: avx512::hrow,
                        vrows: avx512::vrows,
                        rows: avx512::ROWS,
                        vblock: avx512::VBLOCK,
                    },
                ));
            }
        }
        v
    }
}

impl DogFilter {
    /// `k1`, `k2`: odd-length normalized 1-D kernels (inner, outer).
    pub fn new(k1: Vec<f32>, k2: Vec<f32>) -> Self {
        assert!(
            k1.len() % 2 == 1 && k2.len() % 2 == 1,
            "DoG kernels must have odd length"
        );
        DogFilter {
            k1,
            k2,
            ..Default::default()
        }
    }

    /// D = G₁∗src − G₂∗src with a reflecting border; `dst` has w·h values.
    pub fn apply(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
        self.run(src, w, h, dst, &Kernels::best());
    }

    fn run(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32], kern: &Kernels) {
        assert!(
            src.len() >= w * h && dst.len() >= w * h,
            "DoG buffers are smaller than the frame"
        );
        self.begin_with(w, h, *kern);
        let src = crate::Rows::new(src, w, h);
        while !self.done() {
            self.step(src, dst, h.max(1));
        }
    }

    /// Starts a streamed application to a w×h frame: call [`step`](Self::step)
    /// until [`done`](Self::done), each time with the source rows below
    /// [`rows_needed`](Self::rows_needed) final. Lets a caller produce the
    /// source a few rows ahead of the filter, and use each output row while
    /// it is still in cache. The output equals [`apply`](Self::apply)'s.
    pub fn begin(&mut self, w: usize, h: usize) {
        self.begin_with(w, h, Kernels::best());
    }

    fn begin_with(&mut self, w: usize, h: usize, kern: Kernels) {
        let (r1, r2) = (self.k1.len() / 2, self.k2.len() / 2);
        let r = r1.max(r2);
        let wb = w.div_ceil(L) * L;
        // Padded row: r reflected values each side, then zeros to the block size.
        self.padded.clear();
        self.padded.resize(wb + 2 * r, 0.0);
        self.border.clear();
        // Block xb reads row values xb − r .. xb + L + r: inside the row for
        // the middle blocks, which are filtered in place (no copy); the edge
        // blocks read the padded copy, of which only their slots are filled.
        let d0 = r.div_ceil(L) * L;
        let d1 = if w >= d0 + L + r { (w - r - L) / L * L + L } else { d0 };
        self.direct = (d0, d1.max(d0));
        if w > 0 {
            self.border.extend(
                (0..r)
                    .chain(r + w..w + 2 * r)
                    .map(|i| (i, reflect(i as isize - r as isize, w))),
            );
        }
        // The horizontal results live in a ring of rows: a group reads rows
        // from at most y0 − r − rows (reflected at the bottom) to the newest
        // made, y0 + rows − 1 + r, so 2r + 2·rows + 2 slots are never
        // overwritten while needed, and stay in cache for any frame width.
        let ring = (2 * r + 2 * kern.rows + 2).min(h).max(1);
        // Rows start on 64-byte boundaries (wb is a multiple of 16 values):
        // a vector load that straddles two cache lines costs two.
        self.h1.resize(wb * ring + kern.vblock + ALIGN, 0.0);
        self.h2.resize(wb * ring + kern.vblock + ALIGN, 0.0);
        self.h_off = (aligned_offset(&self.h1), aligned_offset(&self.h2));
        let pad = kern.rows - 1;
        let padded = |k: &[f32], sign: f32, out: &mut Vec<f32>| {
            out.clear();
            out.resize(pad, 0.0);
            out.extend(k.iter().map(|v| sign * v));
            out.resize(k.len() + 2 * pad, 0.0);
        };
        padded(&self.k1, 1.0, &mut self.k1v);
        padded(&self.k2, -1.0, &mut self.k2v);
        let key = (h, ring, wb, r, kern.rows);
        if self.edge_key != key || self.edge_slots.is_empty() {
            self.edge_slots.clear();
            if h > 0 {
                self.edge_slots
                    .extend((-(r as isize)..(h + r + kern.rows) as isize).map(|y| (reflect(y, h) % ring) * wb));
            }
            self.edge_key = key;
        }
        self.st = Some(Stream {
            w,
            h,
            r,
            r1,
            r2,
            wb,
            ring,
            made: 0,
            y0: 0,
            kern,
        });
    }

    /// True when every output row is made (or nothing was begun).
    pub fn done(&self) -> bool {
        self.st.is_none_or(|s| s.w == 0 || s.y0 >= s.h)
    }

    /// Source rows (from the top) the next [`step`](Self::step) reads.
    pub fn rows_needed(&self) -> usize {
        match self.st {
            Some(s) if !self.done() => (s.y0 + s.kern.rows - 1 + s.r).min(s.h - 1) + 1,
            _ => 0,
        }
    }

    /// Output rows one [`step`](Self::step) makes (a ring of output rows
    /// must hold a multiple of it).
    pub fn rows_per_step(&self) -> usize {
        self.st.map_or(Kernels::best().rows, |s| s.kern.rows)
    }

    /// Makes the next group of output rows into `dst`, a ring of `dst_rows`
    /// rows (a multiple of [`rows_per_step`](Self::rows_per_step), or the
    /// frame height), from the first [`rows_needed`](Self::rows_needed) rows
    /// of `src`; returns how many output rows, from the top, are complete.
    pub fn step(&mut self, src: crate::Rows, dst: &mut [f32], dst_rows: usize) -> usize {
        let Some(mut st) = self.st else { return 0 };
        if self.done() {
            return st.h;
        }
        let (w, h, r, wb, ring, kern) = (st.w, st.h, st.r, st.wb, st.ring, st.kern);
        assert!(
            dst.len() >= w * dst_rows && (dst_rows.is_multiple_of(kern.rows) || dst_rows >= h),
            "DoG output ring is too small"
        );
        let y0 = st.y0;
        let nr = kern.rows.min(h - y0);
        // Horizontal rows are made just ahead of their use, so the rows a
        // group reads are still in cache.
        while st.made <= (y0 + kern.rows - 1 + r).min(h - 1) {
            self.hrow(src, st.made, (st.made % ring) * wb, wb, r, &kern);
            st.made += 1;
        }
        let edge_slots = &self.edge_slots;
        let rows = |rk: usize, out: &mut Vec<usize>| {
            out.clear();
            let n = kern.rows + 2 * rk;
            if y0 >= rk && y0 + n - rk <= h {
                // Away from the top and bottom: consecutive rows, consecutive
                // slots (no reflection and one modulo, not one per row).
                let mut slot = (y0 - rk) % ring;
                for _ in 0..n {
                    out.push(slot * wb);
                    slot = if slot + 1 == ring { 0 } else { slot + 1 };
                }
            } else {
                // Frame row y0 + i − rk is at index y0 + i − rk + r.
                let from = y0 + st.r - rk;
                out.extend_from_slice(&edge_slots[from..from + n]);
            }
        };
        rows(st.r1, &mut self.rows1);
        rows(st.r2, &mut self.rows2);
        // SAFETY: the kernels were chosen for this CPU; every row offset is
        // < wb·ring, each row holds wb ≥ w values and the buffers have
        // vblock values of slack past the last row;
        // dst has nr rows of w values from slot y0 mod dst_rows (groups start
        // at multiples of rows, which dst_rows is, so they do not wrap);
        // rowsₖ has rows + 2rₖ entries and the kernels are padded by rows − 1.
        unsafe {
            (kern.vrows)(
                self.h1[self.h_off.0..].as_ptr(),
                &self.k1v,
                &self.rows1,
                self.h2[self.h_off.1..].as_ptr(),
                &self.k2v,
                &self.rows2,
                nr,
                w,
                dst[(y0 % dst_rows) * w..].as_mut_ptr(),
            );
        }
        st.y0 = y0 + nr;
        self.st = Some(st);
        st.y0
    }

    /// Horizontal pass of both kernels for source row `y`.
    /// Writes to the ring slot starting at `slot` (values).
    fn hrow(&mut self, src: crate::Rows, y: usize, slot: usize, wb: usize, r: usize, kern: &Kernels) {
        let row = src.row(y);
        // The edge blocks read the padded copy (row values −r .. d0 + r and
        // d1 − r .. w + r; only the 2r border values need the reflection,
        // index pairs made once per frame size), the middle blocks the row.
        let (d0, d1) = self.direct;
        let w = row.len();
        let (left, right) = ((d0 + r).min(w), (d1 - r).min(w));
        self.padded[r..r + left].copy_from_slice(&row[..left]);
        self.padded[r + right..r + w].copy_from_slice(&row[right..]);
        for &(i, j) in &self.border {
            self.padded[i] = row[j];
        }
        let (narrow_is_1, kn, kw) = if self.k1.len() <= self.k2.len() {
            (true, &self.k1, &self.k2)
        } else {
            (false, &self.k2, &self.k1)
        };
        debug_assert_eq!(kw.len() / 2, r);
        let (o1, o2) = (
            self.h1[self.h_off.0 + slot..].as_mut_ptr(),
            self.h2[self.h_off.1 + slot..].as_mut_ptr(),
        );
        let (on, ow) = if narrow_is_1 { (o1, o2) } else { (o2, o1) };
        debug_assert!(self.padded.len() >= wb + 2 * r && d1 <= wb);
        // SAFETY: the CPU supports the kernels; the padded row holds wb + 2r
        // values and the row w; a middle block xb reads row values
        // xb − r .. xb + L + r, inside the row by the choice of d0 and d1;
        // h1/h2 rows hold wb values; every range is a multiple of L.
        unsafe {
            let p = self.padded.as_ptr();
            (kern.hrow)(p, kn, kw, d0, on, ow);
            if d1 > d0 {
                (kern.hrow)(row.as_ptr().add(d0 - r), kn, kw, d1 - d0, on.add(d0), ow.add(d0));
            }
            (kern.hrow)(p.add(d1), kn, kw, wb - d1, on.add(d1), ow.add(d1));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use smlm_core::filter::{gaussian_kernel, SeparableFilter};

    #[test]
    fn fused_dog_equals_two_separable_filters() {
        for (w, h) in [
            (37, 23),
            (64, 64),
            (5, 9),
            (100, 3),
            (130, 17),
            (1, 1),
            (3, 40),
            (20, 151),
            // Rows wide enough for blocks read in place, with edge blocks
            // of every kind (partial, full, beside the last middle one).
            (203, 13),
            (267, 6),
            (531, 9),
        ] {
            let src: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 101) as f32).collect();
            for (s1, s2) in [(1.3, 3.2), (1.4, 3.5), (3.0, 1.2)] {
                let (k1, k2) = (gaussian_kernel(s1, 3.0), gaussian_kernel(s2, 3.0));
                let mut a = vec![0.0; w * h];
                let mut b = vec![0.0; w * h];
                SeparableFilter::new(k1.clone()).apply(&src, w, h, &mut a);
                SeparableFilter::new(k2.clone()).apply(&src, w, h, &mut b);
                let mut f = DogFilter::new(k1.clone(), k2.clone());
                for (name, kern) in Kernels::all() {
                    let mut d = vec![f32::NAN; w * h];
                    f.run(&src, w, h, &mut d, &kern);
                    for i in 0..w * h {
                        assert!(
                            (d[i] - (a[i] - b[i])).abs() < 1e-3,
                            "{name} {w}x{h} σ {s1}/{s2} at {i}: {} vs {}",
                            d[i],
                            a[i] - b[i]
                        );
                    }
                }
            }
        }
    }
}
