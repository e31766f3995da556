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
