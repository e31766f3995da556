//! The difference-of-Gaussians filter, fused: both Gaussians share one
//! padded copy of each row, and the vertical pass writes D = G₁∗d − G₂∗d
//! directly. On x86-64 with AVX2 + FMA (checked at run time) the inner loops
//! use 256-bit intrinsics with eight independent accumulators (AVX-512: four
//! 16-lane ones); elsewhere a portable version computes the same sums.

use smlm_core::filter::reflect;

/// Pixels per block: eight 8-lane registers, enough independent FMA chains
/// to cover the FMA latency on two ports.
const L: usize = 64;

/// Reusable buffers of the fused DoG.
#[derive(Debug, Clone, Default)]
pub struct DogFilter {
    k1: Vec<f32>,
    k2: Vec<f32>,
    padded: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    rows1: Vec<usize>,
    rows2: Vec<usize>,
    taps: Vec<usize>,
    neg2: Vec<f32>,
}

/// acc[l] += Σⱼ ks[j] · base[offs[j] + l] for l < L: one block of one pass.
type Block = unsafe fn(ks: &[f32], offs: &[usize], base: *const f32, acc: &mut [f32; L]);

/// Portable block.
///
/// # Safety
/// `base + offs[j] + L` must stay inside one allocation for every j.
unsafe fn block_portable(ks: &[f32], offs: &[usize], base: *const f32, acc: &mut [f32; L]) {
    for (&k, &o) in ks.iter().zip(offs) {
        // SAFETY: guaranteed by the caller.
        let x = unsafe { std::slice::from_raw_parts(base.add(o), L) };
        for (a, &v) in acc.iter_mut().zip(x) {
            *a += k * v;
        }
    }
}

/// AVX2 + FMA block: eight accumulators stay in registers over all taps.
///
/// # Safety
/// As [`block_portable`], and the CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_avx2(ks: &[f32], offs: &[usize], base: *const f32, acc: &mut [f32; L]) {
    use std::arch::x86_64::*;
    let a = acc.as_mut_ptr();
    let mut r = [_mm256_setzero_ps(); 8];
    for (i, v) in r.iter_mut().enumerate() {
        *v = _mm256_loadu_ps(a.add(8 * i));
    }
    for (&k, &o) in ks.iter().zip(offs) {
        let kv = _mm256_set1_ps(k);
        let p = base.add(o);
        for (i, v) in r.iter_mut().enumerate() {
            *v = _mm256_fmadd_ps(kv, _mm256_loadu_ps(p.add(8 * i)), *v);
        }
    }
    for (i, v) in r.iter().enumerate() {
        _mm256_storeu_ps(a.add(8 * i), *v);
    }
}

/// AVX-512 block: four 16-lane accumulators.
///
/// # Safety
/// As [`block_portable`], and the CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn block_avx512(ks: &[f32], offs: &[usize], base: *const f32, acc: &mut [f32; L]) {
    use std::arch::x86_64::*;
    let a = acc.as_mut_ptr();
    let mut r = [_mm512_setzero_ps(); 4];
    for (i, v) in r.iter_mut().enumerate() {
        *v = _mm512_loadu_ps(a.add(16 * i));
    }
    for (&k, &o) in ks.iter().zip(offs) {
        let kv = _mm512_set1_ps(k);
        let p = base.add(o);
        for (i, v) in r.iter_mut().enumerate() {
            *v = _mm512_fmadd_ps(kv, _mm512_loadu_ps(p.add(16 * i)), *v);
        }
    }
    for (i, v) in r.iter().enumerate() {
        _mm512_storeu_ps(a.add(16 * i), *v);
    }
}

impl DogFilter {
    /// `k1`, `k2`: odd-length normalized 1-D kernels (inner, outer).
    pub fn new(k1: Vec<f32>, k2: Vec<f32>) -> Self {
        DogFilter {
            k1,
            k2,
            ..Default::default()
        }
    }

    /// D = G₁∗src − G₂∗src with a reflecting border; `dst` has w·h values.
    pub fn apply(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked just above).
                unsafe { self.apply_avx512(src, w, h, dst) };
                return;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                unsafe { self.apply_avx2(src, w, h, dst) };
                return;
            }
        }
        self.run(src, w, h, dst, block_portable);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn apply_avx512(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
        self.run(src, w, h, dst, block_avx512);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn apply_avx2(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
        self.run(src, w, h, dst, block_avx2);
    }

    #[inline(always)]
    fn run(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32], block: Block) {
        let (r1, r2) = (self.k1.len() / 2, self.k2.len() / 2);
        let r = r1.max(r2);
        let wb = w.div_ceil(L) * L;
        // Padded row: r reflected values each side, then zeros to the block size.
        self.padded.clear();
        self.padded.resize(wb + 2 * r + L, 0.0);
        self.h1.resize(wb * h, 0.0);
        self.h2.resize(wb * h, 0.0);
        self.taps.clear();
        self.taps.extend(0..self.k1.len().max(self.k2.len()));
        // Vertical pass of both, subtracting on the fly. Horizontal rows are
        // made just ahead of their use, so the 2r+1 rows each output row reads
        // are still in cache (the whole-frame buffers would not be).
        let mut made = 0;
        self.rows1.resize(self.k1.len(), 0);
        self.rows2.resize(self.k2.len(), 0);
        self.neg2.clear();
        self.neg2.extend(self.k2.iter().map(|k| -k));
        for y in 0..h {
            while made <= (y + r).min(h - 1) {
                self.hrow(src, w, made, wb, r, block);
                made += 1;
            }
            for (j, v) in self.rows1.iter_mut().enumerate() {
                *v = reflect(y as isize + j as isize - r1 as isize, h) * wb;
            }
            for (j, v) in self.rows2.iter_mut().enumerate() {
                *v = reflect(y as isize + j as isize - r2 as isize, h) * wb;
            }
            let out = &mut dst[y * w..(y + 1) * w];
            for xb in (0..wb).step_by(L) {
                // Accumulate straight into the output where a whole block fits
                // (a per-block copy would cost a memmove call each).
                let mut tmp = [0.0f32; L];
                let full = xb + L <= w;
                let acc: &mut [f32; L] = if full {
                    let a: &mut [f32; L] = (&mut out[xb..xb + L]).try_into().expect("block");
                    a.fill(0.0);
                    a
                } else {
                    &mut tmp
                };
                // SAFETY: every row offset is < wb·h and each row has wb ≥ xb + L values.
                unsafe {
                    block(&self.k1, &self.rows1, self.h1[xb..].as_ptr(), acc);
                    block(&self.neg2, &self.rows2, self.h2[xb..].as_ptr(), acc);
                }
                if !full {
                    let n = w - xb;
                    out[xb..].copy_from_slice(&tmp[..n]);
                }
            }
        }
    }

    /// Horizontal pass of both kernels for source row `y`.
    #[inline(always)]
    fn hrow(&mut self, src: &[f32], w: usize, y: usize, wb: usize, r: usize, block: Block) {
        let (r1, r2) = (self.k1.len() / 2, self.k2.len() / 2);
        let row = &src[y * w..(y + 1) * w];
        // Only the 2r border values need the (slow, modulo) reflection.
        self.padded[r..r + w].copy_from_slice(row);
        for i in (0..r).chain(r + w..w + 2 * r) {
            self.padded[i] = row[reflect(i as isize - r as isize, w)];
        }
        for (k, rk, out) in [(&self.k1, r1, &mut self.h1), (&self.k2, r2, &mut self.h2)] {
            let out = &mut out[y * wb..(y + 1) * wb];
            let base = &self.padded[r - rk..];
            for xb in (0..wb).step_by(L) {
                let acc: &mut [f32; L] = (&mut out[xb..xb + L]).try_into().expect("block");
                acc.fill(0.0);
                // SAFETY: base has wb + 2·rk + L values ≥ xb + (2·rk) + L.
                unsafe { block(k, &self.taps[..k.len()], base[xb..].as_ptr(), acc) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use smlm_core::filter::{gaussian_kernel, SeparableFilter};

    #[test]
    fn fused_dog_equals_two_separable_filters() {
        for (w, h) in [(37, 23), (64, 64), (5, 9), (100, 3)] {
            let src: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 101) as f32).collect();
            let (k1, k2) = (gaussian_kernel(1.3, 3.0), gaussian_kernel(3.2, 3.0));
            let mut a = vec![0.0; w * h];
            let mut b = vec![0.0; w * h];
            SeparableFilter::new(k1.clone()).apply(&src, w, h, &mut a);
            SeparableFilter::new(k2.clone()).apply(&src, w, h, &mut b);
            let mut d = vec![0.0; w * h];
            let mut f = DogFilter::new(k1.clone(), k2.clone());
            f.apply(&src, w, h, &mut d);
            let mut p = vec![0.0; w * h];
            f.run(&src, w, h, &mut p, block_portable);
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                let mut q = vec![0.0; w * h];
                // SAFETY: AVX2 and FMA are available (checked above).
                unsafe { f.apply_avx2(&src, w, h, &mut q) };
                for i in 0..w * h {
                    assert!((q[i] - d[i]).abs() < 1e-3);
                }
            }
            for i in 0..w * h {
                assert!(
                    (d[i] - (a[i] - b[i])).abs() < 1e-3,
                    "{w}x{h} at {i}: {} vs {}",
                    d[i],
                    a[i] - b[i]
                );
                assert!((p[i] - d[i]).abs() < 1e-3);
            }
        }
    }
}
