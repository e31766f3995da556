//! Separable Gaussian filtering with a reflecting border (used by the DoG
//! detector and by the local flat field, eq. 2).

/// A normalized 1-D Gaussian kernel of standard deviation `sigma_px`,
/// truncated at `ceil(truncate·σ)`; index `radius` is the centre.
pub fn gaussian_kernel(sigma_px: f64, truncate: f64) -> Vec<f32> {
    let radius = (truncate * sigma_px).ceil().max(1.0) as usize;
    let mut k: Vec<f64> = (0..=2 * radius)
        .map(|i| {
            let x = i as f64 - radius as f64;
            (-0.5 * x * x / (sigma_px * sigma_px)).exp()
        })
        .collect();
    let s: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k.into_iter().map(|v| v as f32).collect()
}

/// Reflect index `i` (may be negative or ≥ n) into [0, n): half-sample
/// symmetric (…, 1, 0 | 0, 1, …, n−1 | n−1, n−2, …), as scipy's "reflect".
#[inline]
pub fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let p = 2 * n;
    let mut m = i.rem_euclid(p);
    if m >= n {
        m = p - 1 - m;
    }
    m as usize
}

/// Reusable buffers for [`SeparableFilter::apply`].
#[derive(Debug, Clone)]
pub struct SeparableFilter {
    kernel: Vec<f32>,
    tmp: Vec<f32>,
    padded: Vec<f32>,
}

impl SeparableFilter {
    pub fn new(kernel: Vec<f32>) -> Self {
        SeparableFilter {
            kernel,
            tmp: Vec::new(),
            padded: Vec::new(),
        }
    }

    pub fn gaussian(sigma_px: f64) -> Self {
        Self::new(gaussian_kernel(sigma_px, 4.0))
    }

    pub fn radius(&self) -> usize {
        self.kernel.len() / 2
    }

    /// Convolves `src` (`w`×`h`, row-major) into `dst`.
    pub fn apply(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
        let r = self.radius();
        let k = &self.kernel;
        self.tmp.resize(w * h, 0.0);
        // Horizontal pass through a padded row.
        self.padded.resize(w + 2 * r, 0.0);
        for y in 0..h {
            let row = &src[y * w..(y + 1) * w];
            for (i, p) in self.padded.iter_mut().enumerate() {
                *p = row[reflect(i as isize - r as isize, w)];
            }
            let out = &mut self.tmp[y * w..(y + 1) * w];
            for (x, o) in out.iter_mut().enumerate() {
                let win = &self.padded[x..x + 2 * r + 1];
                let mut acc = 0.0f32;
                for (a, b) in win.iter().zip(k) {
                    acc += a * b;
                }
                *o = acc;
            }
        }
        // Vertical pass: row-oriented accumulation (vectorizes).
        for y in 0..h {
            let out = &mut dst[y * w..(y + 1) * w];
            out.iter_mut().for_each(|v| *v = 0.0);
            for (j, &kj) in k.iter().enumerate() {
                let sy = reflect(y as isize + j as isize - r as isize, h);
                let srow = &self.tmp[sy * w..(sy + 1) * w];
                for (o, &s) in out.iter_mut().zip(srow) {
                    *o += kj * s;
                }
            }
        }
    }
}

/// Index −k ↦ (edge, mirror) for point-symmetric extension about pixel 0
/// or n−1: v(−k) = 2·v(0) − v(k), v(n−1+k) = 2·v(n−1) − v(n−1−k).
#[inline]
fn odd_extension(i: isize, n: usize) -> (usize, usize) {
    let last = n as isize - 1;
    if i < 0 {
        (0, (-i).min(last) as usize)
    } else if i > last {
        (last as usize, (2 * last - i).max(0) as usize)
    } else {
        (i as usize, i as usize)
    }
}

impl SeparableFilter {
    /// Like [`SeparableFilter::apply`], but extends the image past its border
    /// point-symmetrically (2·edge − mirror), which preserves linear trends:
    /// a smooth illumination gradient is not flattened at the edge, so the
    /// local flat field (eq. 2) stays unbiased there.
    pub fn apply_linear_border(&mut self, src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
        let r = self.radius() as isize;
        let k = self.kernel.clone();
        self.tmp.resize(w * h, 0.0);
        let ext = |v: &dyn Fn(usize) -> f32, i: isize, n: usize| -> f32 {
            let (e, m) = odd_extension(i, n);
            if e == m {
                v(e)
            } else {
                2.0 * v(e) - v(m)
            }
        };
        for y in 0..h {
            let row = &src[y * w..(y + 1) * w];
            for x in 0..w {
                let mut acc = 0.0f32;
                for (j, &kj) in k.iter().enumerate() {
                    acc += kj * ext(&|i| row[i], x as isize + j as isize - r, w);
                }
                self.tmp[y * w + x] = acc;
            }
        }
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f32;
                for (j, &kj) in k.iter().enumerate() {
                    acc += kj * ext(&|i| self.tmp[i * w + x], y as isize + j as isize - r, h);
                }
                dst[y * w + x] = acc;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_border_keeps_a_gradient() {
        let (w, h) = (30, 20);
        let src: Vec<f32> = (0..w * h)
            .map(|i| 100.0 + 2.0 * (i % w) as f32 + 0.5 * (i / w) as f32)
            .collect();
        let mut dst = vec![0.0; w * h];
        SeparableFilter::gaussian(3.0).apply_linear_border(&src, w, h, &mut dst);
        for (a, b) in src.iter().zip(&dst) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
    }

    #[test]
    fn reflect_is_half_sample_symmetric() {
        let v: Vec<usize> = (-3..8).map(|i| reflect(i, 5)).collect();
        assert_eq!(v, vec![2, 1, 0, 0, 1, 2, 3, 4, 4, 3, 2]);
    }

    #[test]
    fn filter_preserves_constants_and_sum_of_a_centred_impulse() {
        let (w, h) = (21, 17);
        let mut f = SeparableFilter::gaussian(1.5);
        let src = vec![3.0f32; w * h];
        let mut dst = vec![0.0; w * h];
        f.apply(&src, w, h, &mut dst);
        assert!(dst.iter().all(|v| (v - 3.0).abs() < 1e-5));
        let mut imp = vec![0.0f32; w * h];
        imp[8 * w + 10] = 1.0;
        f.apply(&imp, w, h, &mut dst);
        let s: f32 = dst.iter().sum();
        assert!((s - 1.0).abs() < 1e-5);
        // Symmetric response around the impulse.
        assert!((dst[8 * w + 9] - dst[8 * w + 11]).abs() < 1e-7);
        assert!((dst[7 * w + 10] - dst[9 * w + 10]).abs() < 1e-7);
    }
}
