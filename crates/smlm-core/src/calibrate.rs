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

/// The maps from a dark series.
#[derive(Debug, Clone)]
pub struct DarkCalibration {
    pub width: usize,
    pub height: usize,
    pub frames: u64,
    pub offset_adu: Vec<f32>,
    /// Temporal variance × g² (e⁻²).
    pub variance_e2: Vec<f32>,
    pub blemish: Vec<bool>,
}

impl DarkCalibration {
    pub fn from_stats(stats: &PixelStats, gain_e_per_adu: f64, rule: BlemishRule) -> Self {
        let offset_adu = stats.mean();
        let g2 = (gain_e_per_adu * gain_e_per_adu) as f32;
        let variance_e2: Vec<f32> = stats.variance().iter().map(|v| v * g2).collect();
        let med_off = percentile_f32(&offset_adu, 50.0) as f64;
        let blemish = offset_adu
            .iter()
            .zip(&variance_e2)
            .map(|(&o, &v)| {
                rule.max_excess_offset_adu.is_some_and(|t| o as f64 - med_off > t)
                    || rule.max_read_noise_e.is_some_and(|t| (v as f64).sqrt() > t)
            })
            .collect();
        DarkCalibration {
            width: stats.width,
            height: stats.height,
            frames: stats.count(),
            offset_adu,
            variance_e2,
            blemish,
        }
    }

    /// A human summary: the paper's Fig. 1 as numbers.
    pub fn summary(&self) -> String {
        let rn: Vec<f32> = self.variance_e2.iter().map(|v| v.sqrt()).collect();
        let o = &self.offset_adu;
        let med = percentile_f32(o, 50.0);
        let hot = o.iter().filter(|&&v| v > med + 50.0).count();
        let nb = self.blemish.iter().filter(|&&b| b).count();
        format!(
            "{} dark frames, {}×{} px\n\
             offset (ADU):        median {:.2}, 1% {:.2}, 99% {:.2}, max {:.1}\n\
             read noise (e⁻ rms): median {:.2}, 1% {:.2}, 99% {:.2}, 99.9% {:.2}, max {:.1}\n\
             hot pixels (offset > median + 50 ADU): {}; blemish pixels flagged: {}",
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
            hot,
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
        s.push(&[100.0, 500.0, 110.0]);
        let c = DarkCalibration::from_stats(
            &s,
            1.0,
            BlemishRule {
                max_excess_offset_adu: Some(100.0),
                max_read_noise_e: Some(10.0),
            },
        );
        assert_eq!(c.blemish, vec![false, true, true]);
    }
}
