//! Fourier ring correlation (FRC) resolution (Nieuwenhuizen et al., Nat.
//! Methods 10:557, 2013).
//!
//! The localizations are split into two halves (at random, or by odd and
//! even blocks of frames), each half rendered as a histogram on the same
//! grid (under a Tukey window against edge effects), and their Fourier
//! transforms F₁, F₂ correlated over rings of spatial frequency q:
//! FRC(q) = Σ_ring F₁F₂* / √(Σ_ring |F₁|² · Σ_ring |F₂|²). The resolution is
//! 1/q where the curve, smoothed over neighbouring rings, first falls below
//! the fixed threshold 1/7. Several random splits give its mean and spread.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;
use smlm_core::Localization;

use crate::fourier::fft2;
use crate::render::{render, Method, RenderSpec};
use crate::PostError;

/// How the localizations are split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Each localization to a half at random (seeded).
    Random,
    /// Blocks of this many frames, alternately to each half.
    FrameBlocks(usize),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrcSpec {
    /// Pixel of the two images (nm).
    pub pixel_nm: f64,
    pub split: Split,
    /// Random splits averaged (random split only).
    pub repeats: usize,
    pub seed: u64,
}

impl Default for FrcSpec {
    fn default() -> Self {
        FrcSpec {
            pixel_nm: 5.0,
            split: Split::Random,
            repeats: 5,
            seed: 1,
        }
    }
}

/// An FRC result.
#[derive(Debug, Clone, PartialEq)]
pub struct Frc {
    /// Spatial frequency of each ring (1/nm) and the FRC of the first split.
    pub q_per_nm: Vec<f64>,
    pub curve: Vec<f64>,
    /// Resolution (nm) of each split (NaN where the curve never crossed).
    pub resolutions_nm: Vec<f64>,
}

impl Frc {
    /// Mean and standard deviation (nm) over the splits that crossed.
    pub fn resolution_nm(&self) -> (f64, f64) {
        let v: Vec<f64> = self.resolutions_nm.iter().copied().filter(|r| r.is_finite()).collect();
        if v.is_empty() {
            return (f64::NAN, f64::NAN);
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let sd = if v.len() > 1 {
            (v.iter().map(|r| (r - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
        } else {
            f64::NAN
        };
        (m, sd)
    }
}

/// The FRC threshold (Nieuwenhuizen et al.).
pub const THRESHOLD: f64 = 1.0 / 7.0;

/// The largest FFT grid per side.
const MAX_SIZE: usize = 4096;

/// FRC resolution of `locs`.
pub fn frc(locs: &[Localization], spec: &FrcSpec) -> Result<Frc, PostError> {
    let bad = |m: String| Err(PostError::Invalid(m));
    if !(spec.pixel_nm.is_finite() && spec.pixel_nm > 0.0) {
        return bad(format!(
            "--pixel-size must be a positive number of nm, got {}",
            spec.pixel_nm
        ));
    }
    if let Split::FrameBlocks(0) = spec.split {
        return bad("--block-frames must be at least 1".into());
    }
    let pts: Vec<&Localization> = locs
        .iter()
        .filter(|l| l.x_nm.is_finite() && l.y_nm.is_finite())
        .collect();
    if pts.len() < 100 {
        return bad(format!(
            "{} localizations are too few for an FRC (at least 100)",
            pts.len()
        ));
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for l in &pts {
        (x0, y0, x1, y1) = (x0.min(l.x_nm), y0.min(l.y_nm), x1.max(l.x_nm), y1.max(l.y_nm));
    }
    let side = (x1 - x0).max(y1 - y0) + 4.0 * spec.pixel_nm;
    let size = ((side / spec.pixel_nm).ceil() as usize).next_power_of_two().max(64);
    if size > MAX_SIZE {
        return bad(format!(
            "the field ({side:.0} nm) needs {size}² pixels of {} nm (at most {MAX_SIZE}²): use a larger --pixel-size",
            spec.pixel_nm
        ));
    }
    let (ox, oy) = (x0 - 2.0 * spec.pixel_nm, y0 - 2.0 * spec.pixel_nm);
    let region = [
        ox,
        oy,
        ox + size as f64 * spec.pixel_nm,
        oy + size as f64 * spec.pixel_nm,
    ];
    let window = tukey(size, 0.25);
    let mut planner = FftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(size);
    let rings = size / 2;
    let q: Vec<f64> = (0..rings).map(|k| k as f64 / (size as f64 * spec.pixel_nm)).collect();
    let repeats = match spec.split {
        Split::Random => spec.repeats.max(1),
        Split::FrameBlocks(_) => 1,
    };
    let mut rng = spec.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut resolutions = Vec::new();
    let mut first_curve = Vec::new();
    for _ in 0..repeats {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for l in &pts {
            let to_a = match spec.split {
                Split::Random => {
                    rng ^= rng << 13;
                    rng ^= rng >> 7;
                    rng ^= rng << 17;
                    rng & 1 == 0
                }
                Split::FrameBlocks(n) => (l.frame / n) % 2 == 0,
            };
            if to_a {
                a.push(**l);
            } else {
                b.push(**l);
            }
        }
        if a.len() < 50 || b.len() < 50 {
            return bad("one half of the split holds fewer than 50 localizations".into());
        }
        let spectrum = |half: &[Localization]| -> Result<Vec<Complex<f64>>, PostError> {
            let img = render(
                half,
                &RenderSpec {
                    pixel_nm: spec.pixel_nm,
                    region_nm: Some(region),
                    method: Method::Histogram,
                    threads: 1,
                },
            )?;
            let mut c: Vec<Complex<f64>> = img
                .data
                .iter()
                .enumerate()
                .map(|(i, &v)| Complex::new(v as f64 * window[i % size] * window[i / size], 0.0))
                .collect();
            fft2(&mut c, size, &*fft);
            Ok(c)
        };
        let (fa, fb) = (spectrum(&a)?, spectrum(&b)?);
        let (mut num, mut da, mut db) = (vec![0.0; rings], vec![0.0; rings], vec![0.0; rings]);
        for r in 0..size {
            let ky = if r < size / 2 { r as f64 } else { r as f64 - size as f64 };
            for c in 0..size {
                let kx = if c < size / 2 { c as f64 } else { c as f64 - size as f64 };
                let k = (kx * kx + ky * ky).sqrt().round() as usize;
                if k >= rings {
                    continue;
                }
                let (u, v) = (fa[r * size + c], fb[r * size + c]);
                num[k] += (u * v.conj()).re;
                da[k] += u.norm_sqr();
                db[k] += v.norm_sqr();
            }
        }
        let curve: Vec<f64> = (0..rings)
            .map(|k| {
                if da[k] > 0.0 && db[k] > 0.0 {
                    num[k] / (da[k] * db[k]).sqrt()
                } else {
                    0.0
                }
            })
            .collect();
        resolutions.push(crossing(&curve, &q));
        if first_curve.is_empty() {
            first_curve = curve;
        }
    }
    Ok(Frc {
        q_per_nm: q,
        curve: first_curve,
        resolutions_nm: resolutions,
    })
}

/// 1/q (nm) where the curve, smoothed over ±2 rings, first falls below the
/// threshold (linear between rings), past the lowest frequencies.
fn crossing(curve: &[f64], q: &[f64]) -> f64 {
    let n = curve.len();
    let s: Vec<f64> = (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(2), (k + 2).min(n - 1));
            curve[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
        })
        .collect();
    for k in 2..n {
        if s[k] < THRESHOLD && s[k - 1] >= THRESHOLD {
            let t = (s[k - 1] - THRESHOLD) / (s[k - 1] - s[k]);
            let qc = q[k - 1] + t * (q[k] - q[k - 1]);
            return 1.0 / qc;
        }
    }
    f64::NAN
}

/// The Tukey window of `n` points with a cosine taper over `alpha` of them.
fn tukey(n: usize, alpha: f64) -> Vec<f64> {
    let w = alpha * (n - 1) as f64 / 2.0;
    (0..n)
        .map(|i| {
            let x = i as f64;
            let e = (n - 1) as f64 - x;
            let d = x.min(e);
            if d >= w {
                1.0
            } else {
                0.5 * (1.0 - (std::f64::consts::PI * d / w).cos())
            }
        })
        .collect()
}

/// Writes the FRC curve of the first split: a CSV of q (1/nm) and FRC, and
/// a PNG with the 1/7 threshold and the resolution.
pub fn write_curve(csv: &std::path::Path, png: &std::path::Path, r: &Frc) -> Result<(), PostError> {
    use smlm_plot::{LinePlot, Series, Style};
    let mut text = String::from("\"q [1/nm]\",\"frc\"\n");
    for (q, c) in r.q_per_nm.iter().zip(&r.curve) {
        text += &format!("{q:.6},{c:.5}\n");
    }
    let mut f = smlm_io::AtomicFile::create(csv)?;
    use std::io::Write;
    f.writer()
        .write_all(text.as_bytes())
        .map_err(|e| PostError::Invalid(format!("cannot write {}: {e}", csv.display())))?;
    f.commit()?;
    let (m, sd) = r.resolution_nm();
    let qmax = r.q_per_nm.last().copied().unwrap_or(1.0);
    let plot = LinePlot {
        title: format!("FRC resolution {m:.1} ± {sd:.1} nm"),
        x_label: "spatial frequency (1/nm)".into(),
        y_label: "FRC".into(),
        series: vec![
            Series::new(
                "FRC",
                r.q_per_nm.iter().copied().zip(r.curve.iter().copied()).collect(),
                Style::Line,
            )
            .with_color(0),
            Series::new("1/7", vec![(0.0, THRESHOLD), (qmax, THRESHOLD)], Style::Dashed).with_color(1),
        ],
        y_range: Some((-0.2, 1.05)),
        ..LinePlot::default()
    };
    plot.render_png(png, 900, 500)
        .map_err(|e| PostError::Invalid(e.to_string()))
}
