//! Camera calibration arithmetic (paper §2): per-pixel offset and variance of
//! a dark series, streamed one frame at a time (Welford, f64), and the local
//! flat field of eq. 1–2.

use crate::filter::SeparableFilter;
use crate::stats::percentile_f32;

/// Streaming per-pixel mean and variance (Welford's algorithm, f64).
#[derive(Debug, Clone)]
pub struct PixelStats {
    pub width: usize,
    pub height: usize,
    n: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl PixelStats {
    pub fn new(width: usize, height: usize) -> Self {
        PixelStats {
            width,
            height,
            n: 0,
            mean: vec![0.0; width * height],
            m2: vec![0.0; width * height],
        }
    }

    /// Adds one frame (ADU).
    pub fn push(&mut self, frame: &[f32]) {
        self.n += 1;
        let n = self.n as f64;
        for ((m, s), &x) in self.mean.iter_mut().zip(self.m2.iter_mut()).zip(frame) {
            let x = x as f64;
            let d = x - *m;
            *m += d / n;
            *s += d * (x - *m);
        }
    }

    pub fn count(&self) -> u64 {
        self.n
    }

    /// Per-pixel mean (ADU).
    pub fn mean(&self) -> Vec<f32> {
        self.mean.iter().map(|&m| m as f32).collect()
    }

    /// Per-pixel unbiased variance (ADU²); 0 with fewer than two frames.
    pub fn variance(&self) -> Vec<f32> {
        let d = (self.n.max(2) - 1) as f64;
        self.m2.iter().map(|&s| (s / d) as f32).collect()
    }
}

/// Thresholds that mark blemish pixels in a dark calibration.
#[derive(Debug, Clone, Copy, Default)]
pub struct BlemishRule {
    /// Flag pixels whose offset exceeds the median offset by more than this (ADU).
    pub max_excess_offset_adu: Option<f64>,
    /// Flag pixels whose read noise exceeds this (e⁻ rms).
    pub max_read_noise_e: Option<f64>,
}

/// Dark series shorter than this give maps too noisy to trust: the variance
/// of each pixel is uncertain by √(2/(n−1)) > 14 % and, with quantized data,
/// many good pixels read the same value in every frame (variance 0).
pub const MIN_DARK_FRAMES: u64 = 100;

/// Chance per good pixel of being flagged dead or stuck: 10⁻⁹, so fewer
/// than 0.005 false flags are expected on a 2048×2048 sensor.
pub const DEAD_FALSE_FLAG_P: f64 = 1e-9;

/// A working pixel's true dark variance is at least this fraction of the
/// median: read-noise variance spreads log-normally with a log-sd ≈ 0.4
/// (the simulator's model of the paper's Fig. 1b), so 1/10 of the median
/// is ln 10 / 0.4 ≈ 5.8 sd below it (a chance of 4·10⁻⁹).
pub const DEAD_MEDIAN_FRACTION: f64 = 0.1;

/// The largest r with P(χ²_k ≤ k·r) ≤ p, by the Chernoff bound
/// P(χ²_k ≤ k·r) ≤ (r·e^(1−r))^(k/2) for r < 1: a sample variance of k
/// degrees of freedom falls below r times its true value with probability
/// at most p. 0 for k = 0 (no variance was measured).
pub fn chi2_lower_ratio(k: u64, p: f64) -> f64 {
    if k == 0 || !(p > 0.0 && p < 1.0) {
        return 0.0;
    }
    // Solve ln r + 1 − r = 2·ln(p)/k for u = ln r < 0 (increasing in u).
    let target = 2.0 * p.ln() / k as f64;
    let f = |u: f64| u + 1.0 - u.exp();
    let (mut lo, mut hi) = (target - 1.0, 0.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) <= target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo.exp()
}

/// The maps from a dark series.
#[derive(Debug, Clone)]
pub struct DarkCalibration {
    pub width: usize,
    pub height: usize,
    pub frames: u64,
    /// The gain the variances were converted with (e⁻ per ADU).
    pub gain_e_per_adu: f64,
    pub offset_adu: Vec<f32>,
    /// Temporal variance × g² (e⁻²).
    pub variance_e2: Vec<f32>,
    /// Blemish mask: dead/stuck pixels and those of the [`BlemishRule`].
    pub blemish: Vec<bool>,
    /// Variance below which a pixel is dead or stuck (e⁻², see [`dead_threshold_e2`]).
    pub dead_threshold_e2: f64,
    /// Pixels flagged dead or stuck (variance below the threshold).
    pub dead_px: usize,
    /// Pixels flagged by the [`BlemishRule`] (some may also be dead).
    pub rule_px: usize,
}

/// The variance (e⁻²) below which a pixel of an n-frame dark series is dead
/// or stuck (raw value constant, or nearly): r·max(g²/12, median/10), with
/// r = [`chi2_lower_ratio`]`(n − 1, 10⁻⁹)`. A working pixel's true variance
/// is at least the quantization floor g²/12 (1/12 ADU²: a pixel with noise
/// spreads over several ADU levels) and at least 1/10 of the median
/// ([`DEAD_MEDIAN_FRACTION`]), and its sample variance of n − 1 degrees of
/// freedom falls below r times that with probability ≤ 10⁻⁹. Dead pixels
/// (variance 0) are flagged at any n; r ≈ 0.34 at 100 frames, 0.74 at 1000,
/// but 4·10⁻¹⁹ at 2 frames, where a good pixel may well read one value twice.
pub fn dead_threshold_e2(frames: u64, gain_e_per_adu: f64, median_var_e2: f64) -> f64 {
    let r = chi2_lower_ratio(frames.saturating_sub(1), DEAD_FALSE_FLAG_P);
    let floor = gain_e_per_adu * gain_e_per_adu / 12.0;
    r * floor.max(DEAD_MEDIAN_FRACTION * median_var_e2.max(0.0))
}

/// Dead or stuck: a variance (e⁻²) below the threshold, or exactly 0 even
/// when the threshold underflows; never with fewer than 2 frames (no
/// variance was measured).
fn is_dead(frames: u64, var_e2: f32, threshold_e2: f64) -> bool {
    frames >= 2 && ((var_e2 as f64) < threshold_e2 || var_e2 <= 0.0)
}

impl DarkCalibration {
    pub fn from_stats(stats: &PixelStats, gain_e_per_adu: f64, rule: BlemishRule) -> Self {
        let offset_adu = stats.mean();
        let g2 = (gain_e_per_adu * gain_e_per_adu) as f32;
        let variance_e2: Vec<f32> = stats.variance().iter().map(|v| v * g2).collect();
        let med_off = percentile_f32(&offset_adu, 50.0) as f64;
        let med_var = percentile_f32(&variance_e2, 50.0) as f64;
        let dead_t = dead_threshold_e2(stats.count(), gain_e_per_adu, med_var);
        let (mut dead_px, mut rule_px) = (0, 0);
        let blemish = offset_adu
            .iter()
            .zip(&variance_e2)
            .map(|(&o, &v)| {
                let dead = is_dead(stats.count(), v, dead_t);
                let ruled = rule.max_excess_offset_adu.is_some_and(|t| o as f64 - med_off > t)
                    || rule.max_read_noise_e.is_some_and(|t| (v as f64).sqrt() > t);
                dead_px += dead as usize;
                rule_px += ruled as usize;
                dead || ruled
            })
            .collect();
        DarkCalibration {
            width: stats.width,
            height: stats.height,
            frames: stats.count(),
            gain_e_per_adu,
            offset_adu,
            variance_e2,
            blemish,
            dead_threshold_e2: dead_t,
            dead_px,
            rule_px,
        }
    }

    /// Standard errors of the maps from the series' length: offset σ/√n
    /// (ADU, at the median σ) and the relative error of a variance, √(2/(n−1)).
    pub fn statistical_errors(&self) -> (f64, f64) {
        let n = self.frames.max(1) as f64;
        let sigma_adu = (percentile_f32(&self.variance_e2, 50.0).max(0.0) as f64).sqrt() / self.gain_e_per_adu;
        let rel_var = (2.0 / (n - 1.0).max(1.0)).sqrt();
        (sigma_adu / n.sqrt(), rel_var)
    }

    /// One-line warnings (without the `warning:` prefix) about a series too
    /// short to trust, or one where many pixels have no noise at all.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.frames < MIN_DARK_FRAMES {
            out.push(format!(
                "the dark series has only {} frames (at least {MIN_DARK_FRAMES} recommended): each pixel's variance is uncertain by ±{:.0} %, and good pixels that happen to read one value in every frame are flagged as dead ({} here)",
                self.frames,
                100.0 * (2.0 / (self.frames.max(2) - 1) as f64).sqrt(),
                self.dead_px
            ));
        }
        let n = self.blemish.len().max(1);
        // (A short series explains many noiseless pixels by itself.)
        if self.frames >= MIN_DARK_FRAMES && self.dead_px * 100 > n {
            out.push(format!(
                "{} of {n} pixels ({:.1} %) have no noise (dead or stuck) and are flagged as blemishes; is this a camera's dark series?",
                self.dead_px,
                100.0 * self.dead_px as f64 / n as f64
            ));
        }
        out
    }

    /// A human summary: the paper's Fig. 1 as numbers, the maps' statistical
    /// errors and the blemish counts (dead/stuck pixels apart).
    pub fn summary(&self) -> String {
        let rn: Vec<f32> = self.variance_e2.iter().map(|v| v.sqrt()).collect();
        let o = &self.offset_adu;
        let med = percentile_f32(o, 50.0);
        // Pixels stuck at the ADC maximum are dead, not hot.
        let hot = o
            .iter()
            .zip(&self.variance_e2)
            .filter(|&(&v, &var)| v > med + 50.0 && !is_dead(self.frames, var, self.dead_threshold_e2))
            .count();
        let nb = self.blemish.iter().filter(|&&b| b).count();
        let (se_off, se_var) = self.statistical_errors();
        // Tiny with very short series (only exact zeros are dead there).
        let t = self.dead_threshold_e2;
        let threshold = if t >= 1e-3 {
            format!("{t:.3}")
        } else {
            format!("{t:.1e}")
        };
        format!(
            "{} dark frames, {}×{} px\n\
             offset (ADU):        median {:.2}, 1% {:.2}, 99% {:.2}, max {:.1}\n\
             read noise (e⁻ rms): median {:.2}, 1% {:.2}, 99% {:.2}, 99.9% {:.2}, max {:.1}\n\
             statistical error of the maps: offset ±{:.3} ADU (median σ/√n), variance ±{:.1} % (√(2/(n−1)))\n\
             dead/stuck pixels (variance < {} e⁻²): {}\n\
             hot pixels (offset > median + 50 ADU): {}; flagged by the offset/read-noise rules: {}; blemish pixels flagged: {}",
            self.frames,
            self.width,
            self.height,
            med,
            percentile_f32(o, 1.0),
            percentile_f32(o, 99.0),
            percentile_f32(o, 100.0),
            percentile_f32(&rn, 50.0),
            percentile_f32(&rn, 1.0),
            percentile_f32(&rn, 99.0),
            percentile_f32(&rn, 99.9),
            percentile_f32(&rn, 100.0),
            se_off,
            100.0 * se_var,
            threshold,
            self.dead_px,
            hot,
            self.rule_px,
            nb
        )
    }
}

/// Gaussian σ of the local flat field filter (px), eq. 2.
pub const FLAT_FILTER_SIGMA_PX: f64 = 9.0;

/// Eq. 1–2: I_raw = mean − o; f = gaussian_filter(I_raw, σ = 9 px) / I_raw.
/// Pixels where I_raw ≤ 0 (no signal) get f = 1; their count is returned.
pub fn local_flat_field(mean_adu: &[f32], offset_adu: &[f32], w: usize, h: usize) -> (Vec<f32>, usize) {
    let raw: Vec<f32> = mean_adu.iter().zip(offset_adu).map(|(m, o)| m - o).collect();
    let mut filtered = vec![0.0; w * h];
    // A point-symmetric border keeps the illumination's gradient at the
    // edges (a mirror would flatten it and bias f there).
    SeparableFilter::gaussian(FLAT_FILTER_SIGMA_PX).apply_linear_border(&raw, w, h, &mut filtered);
    let mut bad = 0;
    let f = raw
        .iter()
        .zip(&filtered)
        .map(|(&r, &s)| {
            if r > 0.0 && s > 0.0 {
                s / r
            } else {
                bad += 1;
                1.0
            }
        })
        .collect();
    (f, bad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welford_matches_two_pass() {
        let frames = [[1.0f32, 100.0], [2.0, 101.0], [4.0, 99.0], [7.0, 104.0]];
        let mut s = PixelStats::new(2, 1);
        for f in &frames {
            s.push(f);
        }
        let m = s.mean();
        let v = s.variance();
        assert!((m[0] - 3.5).abs() < 1e-6);
        // two-pass variance of 1,2,4,7: mean 3.5, ss = 6.25+2.25+0.25+12.25 = 21, /3 = 7
        assert!((v[0] - 7.0).abs() < 1e-5);
        assert!((m[1] - 101.0).abs() < 1e-6);
    }

    #[test]
    fn welford_is_stable_at_large_offsets() {
        let mut s = PixelStats::new(1, 1);
        for i in 0..1000 {
            s.push(&[1.0e4 + (i % 2) as f32]);
        }
        assert!((s.variance()[0] - 0.25025).abs() < 1e-3);
    }

    #[test]
    fn blemish_rule_flags_hot_and_noisy() {
        let mut s = PixelStats::new(3, 1);
        s.push(&[100.0, 500.0, 90.0]);
        s.push(&[101.0, 501.0, 110.0]);
        let c = DarkCalibration::from_stats(
            &s,
            1.0,
            BlemishRule {
                max_excess_offset_adu: Some(100.0),
                max_read_noise_e: Some(10.0),
            },
        );
        assert_eq!(c.blemish, vec![false, true, true]);
        assert_eq!((c.dead_px, c.rule_px), (0, 2));
    }

    #[test]
    fn chi2_lower_ratio_meets_its_bound() {
        let mut last = 0.0;
        for k in [1u64, 2, 9, 49, 99, 999, 99_999] {
            let r = chi2_lower_ratio(k, DEAD_FALSE_FLAG_P);
            // The Chernoff bound at r equals p (to the bisection's precision).
            let ln_bound = 0.5 * k as f64 * (r.ln() + 1.0 - r);
            assert!((ln_bound / DEAD_FALSE_FLAG_P.ln() - 1.0).abs() < 1e-9, "k {k}: r {r}");
            assert!(r > last && r < 1.0, "k {k}: r {r} not increasing");
            last = r;
            // A bound, so below the Wilson–Hilferty quantile (accurate at large k; z(10⁻⁹) = −5.998).
            if k >= 99 {
                let a = 2.0 / (9.0 * k as f64);
                let wh = (1.0 - a - 5.998 * a.sqrt()).powi(3);
                assert!(r < wh && r > 0.8 * wh, "k {k}: {r} vs {wh}");
            }
        }
        assert!((chi2_lower_ratio(99, DEAD_FALSE_FLAG_P) - 0.34).abs() < 0.01);
        assert_eq!(chi2_lower_ratio(0, DEAD_FALSE_FLAG_P), 0.0);
    }

    /// Pixels whose raw value never changes (at 0, at the ADC maximum, or
    /// at the offset) are flagged dead, and so is one with a twentieth of
    /// the median variance (implausibly quiet); noisy ones are not.
    #[test]
    fn dead_and_stuck_pixels_are_flagged() {
        let n = 400;
        let mut s = PixelStats::new(10, 1);
        let mut x = 1u64;
        let mut u = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..n {
            // Uniform noise of width 12 ADU: variance 12 ADU², rounded.
            let mut f = [0.0f32; 10];
            for v in f.iter_mut() {
                *v = (100.0 + 12.0 * (u() - 0.5)).round() as f32;
            }
            f[1] = 0.0;
            f[2] = 65535.0;
            f[3] = 100.0;
            // 12/20 ADU² (uniform of width √12·√(12/20) ≈ 2.7 ADU).
            f[5] = (100.0 + 2.68 * (u() - 0.5)) as f32;
            s.push(&f);
        }
        let c = DarkCalibration::from_stats(&s, 0.5, BlemishRule::default());
        let want = [false, true, true, true, false, true, false, false, false, false];
        assert_eq!(c.blemish, want, "{:?}", c.variance_e2);
        assert_eq!((c.dead_px, c.rule_px), (4, 0));
        assert!(
            c.summary().contains("dead/stuck pixels (variance < "),
            "{}",
            c.summary()
        );
        assert!(c.warnings().iter().any(|w| w.contains("no noise")));
        let (se_off, se_var) = c.statistical_errors();
        assert!((se_var - (2.0f64 / 399.0).sqrt()).abs() < 1e-12);
        assert!((se_off - (12.0f64 + 1.0 / 12.0).sqrt() / 20.0).abs() < 0.02, "{se_off}");
    }
}
