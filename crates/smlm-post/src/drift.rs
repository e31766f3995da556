//! Drift correction by redundant cross-correlation (RCC; Wang et al., Opt.
//! Express 22:15982, 2014).
//!
//! The movie's frames are cut into N time segments; each segment's
//! localizations are rendered (a Gaussian of σ = one bin per localization);
//! every pair of segments is cross-correlated by FFT and the sub-bin peak
//! gives their relative shift r_j − r_i. The N(N − 1)/2 shifts overdetermine
//! the N segment drifts: they are solved by least squares (segment 0 at 0),
//! pairs whose residual is far beyond the others' are dropped and the
//! system solved again, and the drift of every frame is interpolated
//! linearly between the segments' centre frames (and extended linearly
//! beyond the first and last), zero at the first frame. Positions are corrected as x − dx(frame), y − dy(frame), so
//! the first frames stay where they were.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;
use smlm_core::Localization;

use crate::fourier::fft2;
use crate::render::{render, Method, RenderSpec};
use crate::PostError;

/// How to estimate the drift.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftSpec {
    /// Number of time segments (≥ 3).
    pub segments: usize,
    /// Bin of the rendered segment images (nm).
    pub bin_nm: f64,
    /// The largest drift searched for between two segments (nm).
    pub max_drift_nm: f64,
    pub threads: usize,
}

impl Default for DriftSpec {
    fn default() -> Self {
        DriftSpec {
            segments: 10,
            bin_nm: 20.0,
            max_drift_nm: 1000.0,
            threads: 2,
        }
    }
}

/// An estimated drift.
#[derive(Debug, Clone, PartialEq)]
pub struct Drift {
    /// First frame (0-based) of `per_frame`.
    pub first_frame: usize,
    /// (dx, dy) (nm) of every frame from `first_frame` on.
    pub per_frame: Vec<(f64, f64)>,
    /// Each segment's centre frame and drift (nm); for fiducials, the raw
    /// combined drift averaged over blocks of frames (the trace's points).
    pub segments: Vec<(f64, f64, f64)>,
    /// RMS of the pair shifts about the solution (nm), and the pairs used
    /// of all; for fiducials, their scatter about the drift (nm) and the
    /// fiducials used of those found.
    pub residual_rms_nm: f64,
    pub pairs_used: usize,
    pub pairs: usize,
    /// How it was estimated, for the trace's title ("RCC, 10 segments, …").
    pub method: String,
}

impl Drift {
    /// The drift (nm) at `frame`.
    pub fn at(&self, frame: usize) -> (f64, f64) {
        let i = frame
            .saturating_sub(self.first_frame)
            .min(self.per_frame.len().saturating_sub(1));
        self.per_frame.get(i).copied().unwrap_or((0.0, 0.0))
    }

    /// The table with the drift removed.
    pub fn apply(&self, locs: &[Localization]) -> Vec<Localization> {
        locs.iter()
            .map(|l| {
                let (dx, dy) = self.at(l.frame);
                Localization {
                    x_nm: l.x_nm - dx,
                    y_nm: l.y_nm - dy,
                    ..*l
                }
            })
            .collect()
    }
}

/// Estimates the drift of `locs` by RCC.
pub fn estimate(locs: &[Localization], spec: &DriftSpec) -> Result<Drift, PostError> {
    let bad = |m: String| Err(PostError::Invalid(m));
    let n = spec.segments;
    if !(3..=200).contains(&n) {
        return bad(format!("--segments must be 3 to 200, got {n}"));
    }
    if !(spec.bin_nm.is_finite() && spec.bin_nm > 0.0 && spec.max_drift_nm.is_finite() && spec.max_drift_nm > 0.0) {
        return bad(format!(
            "--bin and --max-drift must be positive numbers of nm, got {} and {}",
            spec.bin_nm, spec.max_drift_nm
        ));
    }
    let pts: Vec<&Localization> = locs
        .iter()
        .filter(|l| l.x_nm.is_finite() && l.y_nm.is_finite())
        .collect();
    if pts.len() < 10 * n {
        return bad(format!(
            "{} localizations are too few for {n} segments (at least {} needed)",
            pts.len(),
            10 * n
        ));
    }
    let f0 = pts.iter().map(|l| l.frame).min().unwrap_or(0);
    let f1 = pts.iter().map(|l| l.frame).max().unwrap_or(0);
    let frames = f1 - f0 + 1;
    if frames < n {
        return bad(format!("the table spans {frames} frames, fewer than the {n} segments"));
    }
    // A common square region with room for the drift, a power-of-two grid.
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for l in &pts {
        (x0, y0, x1, y1) = (x0.min(l.x_nm), y0.min(l.y_nm), x1.max(l.x_nm), y1.max(l.y_nm));
    }
    let side_nm = (x1 - x0).max(y1 - y0) + 2.0 * spec.max_drift_nm;
    let mut bin = spec.bin_nm;
    let mut size = ((side_nm / bin).ceil() as usize).next_power_of_two().max(16);
    while size > 2048 {
        bin *= 2.0;
        size = ((side_nm / bin).ceil() as usize).next_power_of_two().max(16);
    }
    let (ox, oy) = (x0 - spec.max_drift_nm, y0 - spec.max_drift_nm);
    let region = [ox, oy, ox + size as f64 * bin, oy + size as f64 * bin];
    // Segments: equal frame ranges.
    let seg_of = |f: usize| ((f - f0) * n / frames).min(n - 1);
    let mut parts: Vec<Vec<Localization>> = vec![Vec::new(); n];
    for l in &pts {
        parts[seg_of(l.frame)].push(**l);
    }
    let centres: Vec<f64> = (0..n)
        .map(|k| {
            let (a, b) = (f0 + (k * frames).div_ceil(n), f0 + ((k + 1) * frames).div_ceil(n) - 1);
            0.5 * (a + b) as f64
        })
        .collect();
    let mut planner = FftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(size);
    let ifft = planner.plan_fft_inverse(size);
    let spectra: Vec<Vec<Complex<f64>>> = parts
        .iter()
        .map(|p| {
            let img = render(
                p,
                &RenderSpec {
                    pixel_nm: bin,
                    region_nm: Some(region),
                    method: Method::Gaussian { sigma_nm: Some(bin) },
                    threads: spec.threads,
                },
            )?;
            let mut c: Vec<Complex<f64>> = img.data.iter().map(|&v| Complex::new(v as f64, 0.0)).collect();
            fft2(&mut c, size, &*fft);
            Ok(c)
        })
        .collect::<Result<_, PostError>>()?;
    // Pair shifts r_j − r_i from the cross-correlation peaks.
    let reach = (spec.max_drift_nm / bin).ceil() as isize;
    let mut pairs = Vec::new();
    let mut prod = vec![Complex::new(0.0, 0.0); size * size];
    for i in 0..n {
        for j in i + 1..n {
            for ((p, a), b) in prod.iter_mut().zip(&spectra[i]).zip(&spectra[j]) {
                *p = a.conj() * b;
            }
            fft2(&mut prod, size, &*ifft);
            if let Some((dx, dy)) = peak(&prod, size, reach) {
                pairs.push((i, j, dx * bin, dy * bin));
            }
        }
    }
    let total = n * (n - 1) / 2;
    // Least squares with outlier rejection (Wang et al.: pairs whose
    // residual exceeds a threshold are dropped; here 3× the median residual
    // and at least one bin).
    let mut used: Vec<bool> = vec![true; pairs.len()];
    let mut sol =
        solve(&pairs, &used, n).ok_or_else(|| PostError::Invalid("the segments' shifts could not be solved".into()))?;
    for _ in 0..3 {
        let res: Vec<f64> = pairs
            .iter()
            .map(|&(i, j, dx, dy)| ((sol[j].0 - sol[i].0) - dx).hypot((sol[j].1 - sol[i].1) - dy))
            .collect();
        let mut sorted: Vec<f64> = res.iter().zip(&used).filter(|(_, &u)| u).map(|(r, _)| *r).collect();
        sorted.sort_by(f64::total_cmp);
        let med = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
        let thr = (3.0 * med).max(bin);
        let next: Vec<bool> = res.iter().map(|&r| r <= thr).collect();
        if next == used {
            break;
        }
        match solve(&pairs, &next, n) {
            Some(s) => {
                sol = s;
                used = next;
            }
            None => break,
        }
    }
    let res2: Vec<f64> = pairs
        .iter()
        .zip(&used)
        .filter(|(_, &u)| u)
        .map(|(&(i, j, dx, dy), _)| ((sol[j].0 - sol[i].0) - dx).powi(2) + ((sol[j].1 - sol[i].1) - dy).powi(2))
        .collect();
    let rms = (res2.iter().sum::<f64>() / res2.len().max(1) as f64).sqrt();
    // Per frame, linear between the centres and extended linearly beyond
    // the first and last (the drift goes on); then zero at the first frame.
    let at = |f: f64| -> (f64, f64) {
        let k = if f <= centres[1] {
            0
        } else if f >= centres[n - 2] {
            n - 2
        } else {
            centres.windows(2).position(|w| f <= w[1]).unwrap_or(n - 2)
        };
        let t = (f - centres[k]) / (centres[k + 1] - centres[k]);
        (
            sol[k].0 + t * (sol[k + 1].0 - sol[k].0),
            sol[k].1 + t * (sol[k + 1].1 - sol[k].1),
        )
    };
    let zero = at(f0 as f64);
    let per_frame: Vec<(f64, f64)> = (f0..=f1)
        .map(|f| {
            let (a, b) = at(f as f64);
            (a - zero.0, b - zero.1)
        })
        .collect();
    Ok(Drift {
        first_frame: f0,
        per_frame,
        segments: (0..n)
            .map(|k| (centres[k], sol[k].0 - zero.0, sol[k].1 - zero.1))
            .collect(),
        residual_rms_nm: rms,
        pairs_used: used.iter().filter(|&&u| u).count(),
        pairs: total,
        method: format!("RCC, {n} segments, pair residual {rms:.1} nm rms"),
    })
}

/// The correlation's peak within ±`reach` bins of zero shift, refined by a
/// parabola through its neighbours along each axis (bins; wrap-around).
fn peak(corr: &[Complex<f64>], size: usize, reach: isize) -> Option<(f64, f64)> {
    let at = |dx: isize, dy: isize| -> f64 {
        let (c, r) = (
            dx.rem_euclid(size as isize) as usize,
            dy.rem_euclid(size as isize) as usize,
        );
        corr[r * size + c].re
    };
    let reach = reach.min(size as isize / 2 - 2);
    let mut best = (f64::MIN, 0isize, 0isize);
    for dy in -reach..=reach {
        for dx in -reach..=reach {
            let v = at(dx, dy);
            if v > best.0 {
                best = (v, dx, dy);
            }
        }
    }
    if !(best.0 > 0.0) {
        return None;
    }
    let (_, bx, by) = best;
    let sub = |m: f64, c: f64, p: f64| {
        let den = m - 2.0 * c + p;
        if den < 0.0 {
            (0.5 * (m - p) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let c = at(bx, by);
    Some((
        bx as f64 + sub(at(bx - 1, by), c, at(bx + 1, by)),
        by as f64 + sub(at(bx, by - 1), c, at(bx, by + 1)),
    ))
}

/// The segment drifts r (nm) with r_0 = 0 that fit the used pair shifts
/// r_j − r_i best (least squares, each axis alone); None if the used pairs
/// do not connect every segment.
fn solve(pairs: &[(usize, usize, f64, f64)], used: &[bool], n: usize) -> Option<Vec<(f64, f64)>> {
    let m = n - 1;
    let mut a = vec![0.0; m * m];
    let (mut bx, mut by) = (vec![0.0; m], vec![0.0; m]);
    for (&(i, j, dx, dy), _) in pairs.iter().zip(used).filter(|(_, &u)| u) {
        // Unknowns r_1..r_{n−1}; r_0 = 0.
        for (k, s) in [(j, 1.0), (i, -1.0)] {
            if k == 0 {
                continue;
            }
            for (l, t) in [(j, 1.0), (i, -1.0)] {
                if l > 0 {
                    a[(k - 1) * m + l - 1] += s * t;
                }
            }
            bx[k - 1] += s * dx;
            by[k - 1] += s * dy;
        }
    }
    let x = gauss_solve(a.clone(), bx, m)?;
    let y = gauss_solve(a, by, m)?;
    let mut out = vec![(0.0, 0.0)];
    out.extend(x.into_iter().zip(y));
    Some(out)
}

/// Solves A·x = b (m×m) by Gaussian elimination with partial pivoting.
fn gauss_solve(mut a: Vec<f64>, mut b: Vec<f64>, m: usize) -> Option<Vec<f64>> {
    for c in 0..m {
        let p = (c..m).max_by(|&i, &j| a[i * m + c].abs().total_cmp(&a[j * m + c].abs()))?;
        if a[p * m + c].abs() < 1e-9 {
            return None;
        }
        if p != c {
            for k in 0..m {
                a.swap(p * m + k, c * m + k);
            }
            b.swap(p, c);
        }
        for r in c + 1..m {
            let f = a[r * m + c] / a[c * m + c];
            for k in c..m {
                a[r * m + k] -= f * a[c * m + k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; m];
    for r in (0..m).rev() {
        let s: f64 = (r + 1..m).map(|k| a[r * m + k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r * m + r];
    }
    Some(x)
}

/// Writes the drift trace: a CSV of frame (1-based), dx, dy (nm) and a PNG
/// of both against frame with the segments' estimates as points.
pub fn write_trace(csv: &std::path::Path, png: &std::path::Path, d: &Drift) -> Result<(), PostError> {
    use smlm_plot::{LinePlot, Series, Style};
    let mut text = String::from("\"frame\",\"dx [nm]\",\"dy [nm]\"\n");
    for (k, (dx, dy)) in d.per_frame.iter().enumerate() {
        text += &format!("{},{dx:.3},{dy:.3}\n", d.first_frame + k + 1);
    }
    let mut f = smlm_io::AtomicFile::create(csv)?;
    use std::io::Write;
    f.writer()
        .write_all(text.as_bytes())
        .map_err(|e| PostError::Invalid(format!("cannot write {}: {e}", csv.display())))?;
    f.commit()?;
    let frames = |k: usize| (d.first_frame + k + 1) as f64;
    let every = (d.per_frame.len() / 2000).max(1);
    let line = |axis: usize| -> Vec<(f64, f64)> {
        d.per_frame
            .iter()
            .enumerate()
            .step_by(every)
            .map(|(k, v)| (frames(k), if axis == 0 { v.0 } else { v.1 }))
            .collect()
    };
    let seg = |axis: usize| -> Vec<(f64, f64)> {
        d.segments
            .iter()
            .map(|s| (s.0 + 1.0, if axis == 0 { s.1 } else { s.2 }))
            .collect()
    };
    let plot = LinePlot {
        title: format!("Drift ({})", d.method),
        x_label: "frame".into(),
        y_label: "drift (nm)".into(),
        series: vec![
            Series::new("x", line(0), Style::Line).with_color(0),
            Series::new("y", line(1), Style::Line).with_color(1),
            Series::new("", seg(0), Style::Points).with_color(0),
            Series::new("", seg(1), Style::Points).with_color(1),
        ],
        ..LinePlot::default()
    };
    plot.render_png(png, 900, 500)
        .map_err(|e| PostError::Invalid(e.to_string()))
}
