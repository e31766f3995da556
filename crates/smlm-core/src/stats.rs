//! Small statistics helpers.

/// Median of the finite values (0 if none).
pub fn median_f32(v: &[f32]) -> f32 {
    percentile_f32(v, 50.0)
}

/// Percentile p ∈ [0, 100] of the finite values by linear interpolation (0 if none).
pub fn percentile_f32(v: &[f32], p: f64) -> f32 {
    let mut s: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return 0.0;
    }
    let pos = (p / 100.0).clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let t = (pos - lo as f64) as f32;
    // The two order statistics by selection, not a full sort (camera maps
    // have millions of pixels): the lo-th, then the least of those above it.
    let (_, &mut v_lo, above) = s.select_nth_unstable_by(lo, |a, b| a.total_cmp(b));
    let v_hi = if hi > lo {
        above.iter().copied().min_by(|a, b| a.total_cmp(b)).unwrap_or(v_lo)
    } else {
        v_lo
    };
    v_lo * (1.0 - t) + v_hi * t
}

/// Median of `v` by selection (the upper middle of an even count; NaN if
/// empty), reordering `v`.
pub fn median_in_place(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let k = v.len() / 2;
    *v.select_nth_unstable_by(k, f64::total_cmp).1
}

/// The reduced χ² above which a fit fits worse than its peers `red`: the
/// median plus 3 robust standard deviations (1.4826 MAD), the MAD at least
/// 5 % of the median (peers that agree too well leave room for noise).
/// NaN if `red` is empty.
pub fn poor_fit_cut(red: &[f64]) -> f64 {
    let mut v = red.to_vec();
    let med = median_in_place(&mut v);
    v.iter_mut().for_each(|r| *r = (*r - med).abs());
    let mad = median_in_place(&mut v);
    med + 3.0 * 1.4826 * mad.max(0.05 * med)
}

/// The χ² scale κ of fits the model describes, from their reduced χ²
/// `red` and degrees of freedom `dof`: such a fit has χ²/dof ≈ κ(1 +
/// √(2/dof)·Z), Z standard normal, κ the camera model's variance scale (1
/// when the model is right). κ is read off the best-fitting
/// [`NOISE_SCALE_QUANTILE`] of the fits, whose Z is −1.28 (fits with
/// unmodelled light only fit worse). NaN if `red` is empty.
pub fn noise_scale(red: &[f64], dof: &[usize]) -> f64 {
    let mut k: Vec<f64> = red
        .iter()
        .zip(dof)
        .map(|(&r, &d)| r / (1.0 - NOISE_SCALE_Z * (2.0 / d.max(1) as f64).sqrt()).max(0.1))
        .collect();
    if k.is_empty() {
        return f64::NAN;
    }
    let at = ((k.len() as f64 * NOISE_SCALE_QUANTILE) as usize).min(k.len() - 1);
    *k.select_nth_unstable_by(at, f64::total_cmp).1
}

/// The share of the best-fitting fits [`noise_scale`] reads κ from.
pub const NOISE_SCALE_QUANTILE: f64 = 0.10;
/// The standard normal's [`NOISE_SCALE_QUANTILE`] quantile, negated.
const NOISE_SCALE_Z: f64 = 1.2816;

/// Whether a fit with reduced χ² `red` on `dof` degrees of freedom fits as
/// well as noise allows at χ² scale `kappa` ([`noise_scale`]): no more
/// than 2 standard deviations (√(2/dof)) above it.
pub fn fits_to_noise(red: f64, dof: usize, kappa: f64) -> bool {
    red <= kappa * (1.0 + 2.0 * (2.0 / dof.max(1) as f64).sqrt())
}

/// Mean and sample standard deviation.
pub fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

/// Pearson correlation of two equal-length slices.
pub fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let (ma, sa) = mean_sd(a);
    let (mb, sb) = mean_sd(b);
    let n = a.len() as f64;
    let cov = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum::<f64>() / (n - 1.0);
    cov / (sa * sb)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn percentiles() {
        let v = [3.0, 1.0, 2.0, f32::NAN, 4.0];
        assert_eq!(median_f32(&v), 2.5);
        assert_eq!(percentile_f32(&v, 0.0), 1.0);
        assert_eq!(percentile_f32(&v, 100.0), 4.0);
        assert_eq!(percentile_f32(&v, 25.0), 1.75);
        // Against a full sort on a larger, shuffled set with ties.
        let w: Vec<f32> = (0..1001)
            .map(|i| ((i * 7919) % 1009) as f32 * 0.5 + (i % 3) as f32)
            .collect();
        let mut sorted = w.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        for p in [0.0, 1.0, 12.5, 50.0, 77.7, 99.9, 100.0] {
            let pos = p / 100.0 * 1000.0;
            let (lo, hi) = (f64::floor(pos) as usize, f64::ceil(pos) as usize);
            let t = (pos - lo as f64) as f32;
            assert_eq!(percentile_f32(&w, p), sorted[lo] * (1.0 - t) + sorted[hi] * t, "p {p}");
        }
    }
}

/// A fixed-size histogram of ln(v) for positive values, for the median of
/// a stream too long to hold (e.g. the reduced χ² of every fit of a run):
/// [`LogHistogram::BINS`] bins over [1/100, 100], the median interpolated
/// within its bin (error well below 1 %). Values outside the range count in
/// the end bins. Copy and mergeable, so per-thread and checkpointed copies add up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogHistogram {
    pub counts: [u64; LogHistogram::BINS],
}

impl Default for LogHistogram {
    fn default() -> Self {
        LogHistogram {
            counts: [0; LogHistogram::BINS],
        }
    }
}

impl LogHistogram {
    pub const BINS: usize = 400;
    const LN_LO: f64 = -4.605_170_185_988_091; // ln(1/100)
    const LN_HI: f64 = 4.605_170_185_988_091;

    fn bin_width() -> f64 {
        (Self::LN_HI - Self::LN_LO) / Self::BINS as f64
    }

    /// Counts `v` (ignored unless finite and > 0).
    pub fn add(&mut self, v: f64) {
        if !(v > 0.0 && v.is_finite()) {
            return;
        }
        let b = ((v.ln() - Self::LN_LO) / Self::bin_width()).floor();
        let b = b.clamp(0.0, (Self::BINS - 1) as f64) as usize;
        self.counts[b] += 1;
    }

    pub fn merge(&mut self, o: &LogHistogram) {
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
    }

    pub fn len(&self) -> u64 {
        self.counts.iter().sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The median, interpolated within its bin (None if empty).
    pub fn median(&self) -> Option<f64> {
        let n = self.len();
        if n == 0 {
            return None;
        }
        let half = n as f64 / 2.0;
        let mut below = 0.0;
        for (i, &c) in self.counts.iter().enumerate() {
            let c = c as f64;
            if below + c >= half && c > 0.0 {
                let t = (half - below) / c;
                return Some((Self::LN_LO + (i as f64 + t) * Self::bin_width()).exp());
            }
            below += c;
        }
        None
    }

    /// The counts as (bin, count) pairs of the non-empty bins (a checkpoint's form).
    pub fn sparse(&self) -> Vec<(u16, u64)> {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(i, &c)| (i as u16, c))
            .collect()
    }

    /// The inverse of [`sparse`](Self::sparse); bins out of range are ignored.
    pub fn from_sparse(pairs: &[(u16, u64)]) -> Self {
        let mut h = LogHistogram::default();
        for &(i, c) in pairs {
            if let Some(slot) = h.counts.get_mut(i as usize) {
                *slot += c;
            }
        }
        h
    }
}

#[cfg(test)]
mod log_histogram_tests {
    use super::{fits_to_noise, median_in_place, noise_scale, poor_fit_cut, LogHistogram};

    #[test]
    fn noise_scale_is_read_off_the_best_fitting_tenth() {
        // 700 fits at χ²/dof = κ(1 + √(2/dof)·z), z evenly over ±2, κ = 1.7,
        // and 300 twice as bad: the 100th best is the good ones' 100th, at
        // z = −2 + 4·100/699, and κ is that over 1 − 1.2816·√(2/dof).
        let (kappa, dof) = (1.7, 200usize);
        let sd = (2.0 / dof as f64).sqrt();
        let z = |i: usize| -2.0 + 4.0 * i as f64 / 699.0;
        let mut red: Vec<f64> = (0..700).map(|i| kappa * (1.0 + sd * z(i))).collect();
        red.extend((0..300).map(|i| 2.0 * kappa * (1.0 + sd * z(i))));
        let k = noise_scale(&red, &vec![dof; red.len()]);
        let expect = kappa * (1.0 + sd * z(100)) / (1.0 - 1.2816 * sd);
        assert!((k / expect - 1.0).abs() < 1e-12, "{k} vs {expect}");
        // The cut: 2 SD above κ.
        assert!(fits_to_noise(k * (1.0 + 1.99 * sd), dof, k) && !fits_to_noise(k * (1.0 + 2.01 * sd), dof, k));
        assert!(noise_scale(&[], &[]).is_nan());
    }

    #[test]
    fn poor_fit_cut_is_median_plus_three_robust_sd() {
        // Median 1.0, MAD 0.1: cut 1 + 3·1.4826·0.1.
        let red = [0.9, 1.0, 1.1, 0.95, 1.05, 1.0, 0.8, 1.2, 5.0];
        let mad = median_in_place(&mut red.map(|r| (r - 1.0f64).abs()));
        assert!((mad - 0.1).abs() < 1e-12);
        assert!((poor_fit_cut(&red) - (1.0 + 3.0 * 1.4826 * 0.1)).abs() < 1e-12);
        // Peers that agree exactly: the MAD floor of 5 % of the median.
        assert!((poor_fit_cut(&[2.0; 5]) - (2.0 + 3.0 * 1.4826 * 0.1)).abs() < 1e-12);
        assert!(poor_fit_cut(&[]).is_nan() && median_in_place(&mut []).is_nan());
    }

    #[test]
    fn median_within_a_fraction_of_a_bin() {
        // Values 0.5, 0.5·1.001, …: the exact median is known.
        let mut h = LogHistogram::default();
        let v: Vec<f64> = (0..10_001).map(|i| 0.5 * 1.0001f64.powi(i)).collect();
        for &x in &v {
            h.add(x);
        }
        let exact = v[5000];
        let m = h.median().unwrap();
        assert!((m / exact - 1.0).abs() < 0.005, "{m} vs {exact}");
        assert_eq!(h.len(), 10_001);
        assert_eq!(LogHistogram::from_sparse(&h.sparse()), h);
        h.add(f64::NAN);
        h.add(-1.0);
        assert_eq!(h.len(), 10_001);
        assert_eq!(LogHistogram::default().median(), None);
    }
}
