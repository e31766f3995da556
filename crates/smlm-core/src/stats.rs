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
    s.sort_by(|a, b| a.total_cmp(b));
    let pos = (p / 100.0).clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let t = (pos - lo as f64) as f32;
    s[lo] * (1.0 - t) + s[hi] * t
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
    }
}
