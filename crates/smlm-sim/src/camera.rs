//! Simulated sCMOS sensors.

use rand::RngExt;
use rand_distr::{Distribution, Normal, Poisson};
use smlm_core::Camera;

/// How to draw a sensor. Defaults follow the paper's Andor Zyla 4.2 (Fig. 1):
/// offset ≈ 100 ADU (sd 1.76), read-noise variance long-tailed with a mean of
/// ~4 e⁻² and a few pixels up to ~30 e⁻, sensitivity variation 0.4 %, and
/// < 0.01 % hot pixels.
#[derive(Debug, Clone)]
pub struct CameraSpec {
    pub width: usize,
    pub height: usize,
    /// Average gain g (e⁻ per ADU).
    pub gain_e_per_adu: f64,
    pub offset_mean_adu: f64,
    pub offset_sd_adu: f64,
    /// Median read noise (e⁻ rms) and the log-normal spread of the variance.
    pub read_noise_median_e: f64,
    pub read_noise_log_sd: f64,
    /// Fraction of pixels in the Pareto tail of the variance, its index α,
    /// and the largest read noise (e⁻ rms).
    pub noisy_fraction: f64,
    pub noisy_pareto_alpha: f64,
    pub read_noise_max_e: f64,
    /// Sensitivity variation: sd of the per-pixel sensitivity around 1.
    pub flat_sd: f64,
    /// Fraction of hot pixels and the mean of their excess offset (ADU; exponential above 50 ADU).
    pub hot_fraction: f64,
    pub hot_excess_mean_adu: f64,
    /// Fraction of dead pixels: no response and no noise, stuck at 0 ADU,
    /// at 65535 ADU or at their offset (each equally likely; see
    /// [`SimCamera::make_dead`]). Drawn from their own random stream, so 0
    /// (the default) leaves every other pixel and frame as it was.
    pub dead_fraction: f64,
    /// A uniform sensor: every pixel at the median values, no tail, no hot pixels, flat = 1.
    pub uniform: bool,
    pub seed: u64,
}

impl Default for CameraSpec {
    fn default() -> Self {
        CameraSpec {
            width: 256,
            height: 256,
            gain_e_per_adu: 0.5,
            offset_mean_adu: 100.0,
            offset_sd_adu: 1.76,
            read_noise_median_e: 1.5,
            read_noise_log_sd: 0.4,
            noisy_fraction: 0.01,
            noisy_pareto_alpha: 1.2,
            read_noise_max_e: 30.0,
            flat_sd: 0.004,
            hot_fraction: 1e-4,
            hot_excess_mean_adu: 150.0,
            dead_fraction: 0.0,
            uniform: false,
            seed: 1,
        }
    }
}

/// A simulated sensor: the true per-pixel properties.
#[derive(Debug, Clone)]
pub struct SimCamera {
    pub width: usize,
    pub height: usize,
    pub gain_e_per_adu: f64,
    /// Offset without dark signal (ADU).
    pub base_offset_adu: Vec<f32>,
    /// Read-noise variance (e⁻²), without dark-current noise.
    pub read_var_e2: Vec<f32>,
    /// Dark signal per frame (e⁻), Poisson: hot pixels.
    pub dark_e: Vec<f32>,
    /// Sensitivity s (relative response); the flat field is f = 1/s.
    /// 0 for a dead pixel (which also has no read noise nor dark signal).
    pub sensitivity: Vec<f32>,
}

/// The raw value a dead pixel is stuck at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stuck {
    /// 0 ADU (an open pixel).
    Zero,
    /// 65535 ADU, the uint16 maximum (a shorted pixel).
    Max,
    /// Its own offset, rounded (a pixel that reads but never changes).
    Offset,
}

impl SimCamera {
    pub fn new(spec: &CameraSpec) -> SimCamera {
        let n = spec.width * spec.height;
        let mut rng = crate::stream(spec.seed, 1, 0);
        let med_var = spec.read_noise_median_e * spec.read_noise_median_e;
        let mut cam = SimCamera {
            width: spec.width,
            height: spec.height,
            gain_e_per_adu: spec.gain_e_per_adu,
            base_offset_adu: vec![spec.offset_mean_adu as f32; n],
            read_var_e2: vec![med_var as f32; n],
            dark_e: vec![0.0; n],
            sensitivity: vec![1.0; n],
        };
        if spec.uniform {
            return cam;
        }
        let normal = Normal::new(0.0, 1.0).expect("unit normal");
        let max_var = spec.read_noise_max_e * spec.read_noise_max_e;
        for i in 0..n {
            let z: f64 = normal.sample(&mut rng);
            cam.base_offset_adu[i] = (spec.offset_mean_adu + spec.offset_sd_adu * z) as f32;
            let z: f64 = normal.sample(&mut rng);
            let mut v = med_var * (spec.read_noise_log_sd * z).exp();
            if rng.random::<f64>() < spec.noisy_fraction {
                let u: f64 = rng.random::<f64>().max(1e-12);
                v = 3.0 * med_var * u.powf(-1.0 / spec.noisy_pareto_alpha);
            }
            cam.read_var_e2[i] = v.min(max_var) as f32;
            let z: f64 = normal.sample(&mut rng);
            cam.sensitivity[i] = (1.0 + spec.flat_sd * z).max(0.05) as f32;
            if rng.random::<f64>() < spec.hot_fraction {
                let u: f64 = rng.random::<f64>().max(1e-12);
                let excess_adu = 50.0 - spec.hot_excess_mean_adu * u.ln();
                cam.dark_e[i] = (excess_adu * spec.gain_e_per_adu) as f32;
            }
        }
        if spec.dead_fraction > 0.0 {
            let mut rng = crate::stream(spec.seed, 6, 0);
            for i in 0..n {
                if rng.random::<f64>() < spec.dead_fraction {
                    let kind = [Stuck::Zero, Stuck::Max, Stuck::Offset][rng.random_range(0..3usize)];
                    cam.make_dead(i, kind);
                }
            }
        }
        cam
    }

    /// Makes pixel `i` dead: no response to light (sensitivity 0), no read
    /// noise nor dark signal, and a raw value stuck at `stuck` in every
    /// frame, dark or lit.
    pub fn make_dead(&mut self, i: usize, stuck: Stuck) {
        self.sensitivity[i] = 0.0;
        self.read_var_e2[i] = 0.0;
        self.dark_e[i] = 0.0;
        self.base_offset_adu[i] = match stuck {
            Stuck::Zero => 0.0,
            Stuck::Max => 65535.0,
            Stuck::Offset => self.base_offset_adu[i].round(),
        };
    }

    /// The camera as a user would measure it from a long dark series and a
    /// perfect flat: offset = base + dark/g (ADU), variance = σ²_RN + dark (e⁻²),
    /// flat f = 1/s (1 where s = 0, as a flat calibration sets pixels
    /// without signal). No blemish mask: a dead pixel's variance of 0 is
    /// what a dark series measures (`Camera::from_maps` then flags it).
    pub fn measured(&self) -> Camera {
        let g = self.gain_e_per_adu as f32;
        let offset = self
            .base_offset_adu
            .iter()
            .zip(&self.dark_e)
            .map(|(o, d)| o + d / g)
            .collect();
        let var = self.read_var_e2.iter().zip(&self.dark_e).map(|(v, d)| v + d).collect();
        let flat = self
            .sensitivity
            .iter()
            .map(|&s| if s > 0.0 { 1.0 / s } else { 1.0 })
            .collect();
        Camera::from_maps(
            self.width,
            self.height,
            self.gain_e_per_adu,
            offset,
            var,
            Some(flat),
            None,
        )
        .expect("simulated maps are valid")
    }

    /// Converts expected photo-electrons per pixel (before sensitivity) into a
    /// noisy uint16 frame (ADU): Poisson(s·μ) + Poisson(dark) + N(0, σ²_RN).
    pub fn expose(&self, mu_e: &[f64], rng: &mut impl rand::Rng, out: &mut [u16]) {
        let normal = Normal::new(0.0, 1.0).expect("unit normal");
        let g = self.gain_e_per_adu;
        for i in 0..self.width * self.height {
            let lam = self.sensitivity[i] as f64 * mu_e[i].max(0.0) + self.dark_e[i] as f64;
            let e = poisson(lam, rng);
            let z: f64 = normal.sample(rng);
            let adu = self.base_offset_adu[i] as f64 + (e + (self.read_var_e2[i] as f64).sqrt() * z) / g;
            out[i] = adu.round().clamp(0.0, 65535.0) as u16;
        }
    }
}

/// A Poisson draw (0 for λ ≤ 0).
pub fn poisson(lam: f64, rng: &mut impl rand::Rng) -> f64 {
    if lam > 0.0 {
        Poisson::new(lam).map(|p| p.sample(rng)).unwrap_or(lam)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dead pixels read their stuck value in every frame, dark or lit, and
    /// come in the asked fraction (within 4 binomial standard errors); the
    /// other pixels are the sensor without dead pixels.
    #[test]
    fn dead_pixels_are_stuck_and_seeded() {
        let spec = CameraSpec {
            width: 64,
            height: 64,
            dead_fraction: 0.02,
            ..CameraSpec::default()
        };
        let cam = SimCamera::new(&spec);
        let clean = SimCamera::new(&CameraSpec {
            dead_fraction: 0.0,
            ..spec.clone()
        });
        let n = 64 * 64;
        let dead: Vec<usize> = (0..n).filter(|&i| cam.sensitivity[i] == 0.0).collect();
        let p = spec.dead_fraction;
        let se = (n as f64 * p * (1.0 - p)).sqrt();
        assert!(
            (dead.len() as f64 - n as f64 * p).abs() < 4.0 * se,
            "{} dead",
            dead.len()
        );
        let levels = |i: usize| cam.base_offset_adu[i];
        assert!(dead.iter().any(|&i| levels(i) == 0.0));
        assert!(dead.iter().any(|&i| levels(i) == 65535.0));
        assert!(dead.iter().any(|&i| levels(i) > 50.0 && levels(i) < 150.0));
        for i in (0..n).filter(|i| !dead.contains(i)) {
            assert_eq!(
                (
                    cam.base_offset_adu[i],
                    cam.read_var_e2[i],
                    cam.dark_e[i],
                    cam.sensitivity[i]
                ),
                (
                    clean.base_offset_adu[i],
                    clean.read_var_e2[i],
                    clean.dark_e[i],
                    clean.sensitivity[i]
                )
            );
        }
        let mut rng = crate::stream(3, 9, 0);
        let (mut a, mut b) = (vec![0u16; n], vec![0u16; n]);
        cam.expose(&vec![0.0; n], &mut rng, &mut a);
        cam.expose(&vec![500.0; n], &mut rng, &mut b);
        for &i in &dead {
            let v = levels(i) as u16;
            assert_eq!((a[i], b[i]), (v, v), "pixel {i}");
        }
        // The maps a user measures: offset at the stuck value, variance 0 (a blemish), flat 1.
        let m = cam.measured();
        assert!(dead
            .iter()
            .all(|&i| m.variance_e2[i] == 0.0 && m.flat[i] == 1.0 && m.blemish[i]));
        assert_eq!(m.unusable_px, dead.len());
    }
}
