//! Drift from fiducial markers: bright beads that are on in (almost) every
//! frame and move only with the stage.
//!
//! 1. Tracking: localizations are linked frame to frame to the nearest
//!    track within the link radius of its current position (an exponential
//!    average of its last positions, so it follows the drift); a track ends
//!    after `max_gap` frames without a localization.
//! 2. Fiducials: tracks present in at least `min_presence` of the table's
//!    frames.
//! 3. Each fiducial's trajectory relative to its own offset; the offsets
//!    and the combined drift are solved alternately (fiducials need not be
//!    present in the same frames). Per frame the fiducials are combined by
//!    inverse-variance weights (1/uncertainty², or the fiducial's own
//!    frame-to-frame scatter where the table has no uncertainties).
//! 4. Outliers (≥ 3 fiducials): one whose smoothed trajectory departs from
//!    the median of all by more than 3× the median departure and 6× its own
//!    noise is dropped (a loose bead, or two spots linked as one).
//! 5. Smoothing: a weighted local linear fit over a window of `smooth`
//!    frames centred on each frame (unbiased for a linear drift, also at
//!    the ends); frames with no fiducial in their window are interpolated
//!    linearly, and held constant beyond the first and last.
//!
//! The result is zero at the table's first frame, as RCC's.

use smlm_core::stats::median_in_place;
use smlm_core::Localization;

use crate::drift::Drift;
use crate::PostError;

/// How to find and use the fiducials.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiducialSpec {
    /// Fraction of the table's frames a fiducial must be localized in (0–1].
    pub min_presence: f64,
    /// Largest distance (nm) from a track's position to its next
    /// localization; None: 4× the median xy uncertainty, within 20–200 nm
    /// (50 nm without uncertainties).
    pub link_radius_nm: Option<f64>,
    /// Smoothing window (frames, ≥ 1): the drift of a frame is fitted to
    /// the fiducials' positions in the `smooth` frames around it.
    pub smooth_frames: usize,
    /// Frames a track may miss before it ends (≥ 1).
    pub max_gap: usize,
}

impl Default for FiducialSpec {
    fn default() -> Self {
        FiducialSpec {
            min_presence: 0.8,
            link_radius_nm: None,
            smooth_frames: 100,
            max_gap: 20,
        }
    }
}

/// One fiducial found.
#[derive(Debug, Clone, PartialEq)]
pub struct Fiducial {
    /// Mean position (nm, drift included).
    pub x_nm: f64,
    pub y_nm: f64,
    /// Frames it was localized in, and their fraction of the table's frames.
    pub frames: usize,
    pub presence: f64,
    /// Its localization precision (nm): the scatter of its positions about
    /// the combined drift, per axis (quadratic mean of x and y).
    pub precision_nm: f64,
    /// RMS departure (nm) of its smoothed trajectory from the median one.
    pub departure_nm: f64,
    /// Whether it went into the drift (false: rejected as an outlier).
    pub used: bool,
}

/// The drift and the fiducials it came from.
#[derive(Debug, Clone)]
pub struct FiducialDrift {
    pub drift: Drift,
    pub fiducials: Vec<Fiducial>,
    /// Indices into the input table of the used fiducials' localizations.
    pub fiducial_rows: Vec<usize>,
    /// The link radius used (nm).
    pub link_radius_nm: f64,
}

/// A track being built: its current position (exponential average) and rows.
struct Track {
    x: f64,
    y: f64,
    last: usize,
    rows: Vec<usize>,
}

/// Weight of a new position in a track's running position.
const FOLLOW: f64 = 0.3;

/// Estimates the drift of `locs` from its fiducials.
pub fn estimate_fiducials(locs: &[Localization], spec: &FiducialSpec) -> Result<FiducialDrift, PostError> {
    let bad = |m: String| Err(PostError::Invalid(m));
    if !(spec.min_presence > 0.0 && spec.min_presence <= 1.0) {
        return bad(format!("--min-presence must be in (0, 1], got {}", spec.min_presence));
    }
    if spec.smooth_frames == 0 || spec.max_gap == 0 {
        return bad("--smooth must be at least 1 frame".into());
    }
    if let Some(r) = spec.link_radius_nm {
        if !(r.is_finite() && r > 0.0) {
            return bad(format!("--link-radius must be a positive number of nm, got {r}"));
        }
    }
    let mut rows: Vec<usize> = (0..locs.len())
        .filter(|&i| locs[i].x_nm.is_finite() && locs[i].y_nm.is_finite())
        .collect();
    if rows.is_empty() {
        return bad("the table has no localizations with finite positions".into());
    }
    rows.sort_by_key(|&i| locs[i].frame);
    let f0 = locs[rows[0]].frame;
    let f1 = locs[rows[rows.len() - 1]].frame;
    let frames = f1 - f0 + 1;
    let radius = spec.link_radius_nm.unwrap_or_else(|| {
        let mut u: Vec<f64> = rows
            .iter()
            .map(|&i| 0.5 * (locs[i].unc_x_nm + locs[i].unc_y_nm))
            .filter(|u| u.is_finite() && *u > 0.0)
            .collect();
        if u.is_empty() {
            return 50.0;
        }
        let k = u.len() / 2;
        let med = *u.select_nth_unstable_by(k, f64::total_cmp).1;
        (4.0 * med).clamp(20.0, 200.0)
    });

    // 1. Tracking, with a grid of cells one radius wide over the live tracks.
    let need = ((spec.min_presence * frames as f64).ceil() as usize).max(2);
    let cell = |x: f64, y: f64| ((x / radius).floor() as i64, (y / radius).floor() as i64);
    let mut live: Vec<Track> = Vec::new();
    let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> = Default::default();
    let mut done: Vec<Vec<usize>> = Vec::new();
    let mut longest = 0usize;
    let mut start = 0;
    while start < rows.len() {
        let f = locs[rows[start]].frame;
        let end = start + rows[start..].iter().take_while(|&&i| locs[i].frame == f).count();
        // Retire tracks past their gap (and rebuild the grid).
        let (keep, gone): (Vec<Track>, Vec<Track>) = live.into_iter().partition(|t| f - t.last <= spec.max_gap);
        for t in gone {
            longest = longest.max(t.rows.len());
            if t.rows.len() >= need {
                done.push(t.rows);
            }
        }
        live = keep;
        grid.clear();
        for (k, t) in live.iter().enumerate() {
            grid.entry(cell(t.x, t.y)).or_default().push(k);
        }
        // Candidate pairs (distance, track, row), nearest first; each track
        // and each localization is used once.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for &i in &rows[start..end] {
            let l = &locs[i];
            let (cx, cy) = cell(l.x_nm, l.y_nm);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for &k in grid.get(&(cx + dx, cy + dy)).map_or(&[][..], |v| v.as_slice()) {
                        let d = (live[k].x - l.x_nm).hypot(live[k].y - l.y_nm);
                        if d <= radius {
                            pairs.push((d, k, i));
                        }
                    }
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut track_taken = vec![false; live.len()];
        let mut row_taken: std::collections::HashSet<usize> = Default::default();
        for (_, k, i) in pairs {
            if track_taken[k] || row_taken.contains(&i) {
                continue;
            }
            track_taken[k] = true;
            row_taken.insert(i);
            let t = &mut live[k];
            t.x += FOLLOW * (locs[i].x_nm - t.x);
            t.y += FOLLOW * (locs[i].y_nm - t.y);
            t.last = f;
            t.rows.push(i);
        }
        for &i in &rows[start..end] {
            if !row_taken.contains(&i) {
                live.push(Track {
                    x: locs[i].x_nm,
                    y: locs[i].y_nm,
                    last: f,
                    rows: vec![i],
                });
            }
        }
        start = end;
    }
    for t in live {
        longest = longest.max(t.rows.len());
        if t.rows.len() >= need {
            done.push(t.rows);
        }
    }
    if done.is_empty() {
        return bad(format!(
            "no fiducial found: no localizations linked frame to frame within {radius:.0} nm are present in {:.0} % of the {frames} frames (the longest track is in {:.1} %); lower --min-presence or raise --link-radius",
            100.0 * spec.min_presence,
            100.0 * longest as f64 / frames as f64
        ));
    }

    // 2.–3. Per fiducial: (frame index, x, y, weight) and the combination.
    let n_fid = done.len();
    let series: Vec<Vec<(usize, f64, f64)>> = done
        .iter()
        .map(|r| {
            r.iter()
                .map(|&i| (locs[i].frame - f0, locs[i].x_nm, locs[i].y_nm))
                .collect()
        })
        .collect();
    let weights: Vec<Vec<f64>> = done
        .iter()
        .zip(&series)
        .map(|(r, s)| {
            let jitter = jitter_nm(s).max(1e-3);
            r.iter()
                .map(|&i| {
                    let u = 0.5 * (locs[i].unc_x_nm + locs[i].unc_y_nm);
                    let u = if u.is_finite() && u > 0.0 { u } else { jitter };
                    1.0 / (u * u)
                })
                .collect()
        })
        .collect();
    let mut used = vec![true; n_fid];
    let w = spec.smooth_frames;
    let combine = |used: &[bool]| -> (Vec<[f64; 2]>, Vec<(f64, f64)>) {
        let mut off = vec![[0.0f64; 2]; n_fid];
        for (k, s) in series.iter().enumerate() {
            let n = s.len() as f64;
            off[k] = [
                s.iter().map(|p| p.1).sum::<f64>() / n,
                s.iter().map(|p| p.2).sum::<f64>() / n,
            ];
        }
        let mut raw = vec![(0.0, 0.0, 0.0); frames];
        for _ in 0..4 {
            raw.iter_mut().for_each(|r| *r = (0.0, 0.0, 0.0));
            for k in (0..n_fid).filter(|&k| used[k]) {
                for (p, &wt) in series[k].iter().zip(&weights[k]) {
                    let r = &mut raw[p.0];
                    r.0 += wt * (p.1 - off[k][0]);
                    r.1 += wt * (p.2 - off[k][1]);
                    r.2 += wt;
                }
            }
            // New offsets: each fiducial's mean position less the drift.
            for k in 0..n_fid {
                let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
                for p in &series[k] {
                    let r = raw[p.0];
                    if r.2 > 0.0 {
                        sx += p.1 - r.0 / r.2;
                        sy += p.2 - r.1 / r.2;
                        n += 1.0;
                    }
                }
                if n > 0.0 {
                    off[k] = [sx / n, sy / n];
                }
            }
        }
        (off, smooth(&raw, w))
    };
    let (mut off, mut drift) = combine(&used);

    // 4. Outliers: each fiducial's own smoothed trajectory against the median.
    let own: Vec<Vec<(f64, f64)>> = (0..n_fid)
        .map(|k| {
            let mut raw = vec![(0.0, 0.0, 0.0); frames];
            for (p, &wt) in series[k].iter().zip(&weights[k]) {
                raw[p.0] = (wt * (p.1 - off[k][0]), wt * (p.2 - off[k][1]), wt);
            }
            smooth(&raw, w)
        })
        .collect();
    let mut departure = vec![0.0; n_fid];
    let mut noise = vec![0.0; n_fid];
    if n_fid >= 2 {
        let mut med = vec![(0.0, 0.0); frames];
        for (f, m) in med.iter_mut().enumerate() {
            let mut xs: Vec<f64> = own.iter().map(|o| o[f].0).collect();
            let mut ys: Vec<f64> = own.iter().map(|o| o[f].1).collect();
            *m = (median_in_place(&mut xs), median_in_place(&mut ys));
        }
        for k in 0..n_fid {
            let ss: f64 = (0..frames)
                .map(|f| (own[k][f].0 - med[f].0).powi(2) + (own[k][f].1 - med[f].1).powi(2))
                .sum();
            departure[k] = (ss / (2.0 * frames as f64)).sqrt();
            noise[k] = jitter_nm(&series[k]) / (w as f64).sqrt();
        }
    }
    if n_fid >= 3 {
        let mut d = departure.clone();
        let typical = median_in_place(&mut d);
        for k in 0..n_fid {
            used[k] = departure[k] <= (3.0 * typical).max(6.0 * noise[k]);
        }
        if used.iter().any(|u| !u) {
            (off, drift) = combine(&used);
        }
    }

    // Zero at the first frame; per-fiducial precision about the drift.
    let zero = drift[0];
    let per_frame: Vec<(f64, f64)> = drift.iter().map(|d| (d.0 - zero.0, d.1 - zero.1)).collect();
    let fiducials: Vec<Fiducial> = (0..n_fid)
        .map(|k| {
            let s = &series[k];
            let ss: f64 = s
                .iter()
                .map(|p| (p.1 - off[k][0] - drift[p.0].0).powi(2) + (p.2 - off[k][1] - drift[p.0].1).powi(2))
                .sum();
            let n = s.len() as f64;
            Fiducial {
                x_nm: s.iter().map(|p| p.1).sum::<f64>() / n,
                y_nm: s.iter().map(|p| p.2).sum::<f64>() / n,
                frames: s.len(),
                presence: n / frames as f64,
                precision_nm: (ss / (2.0 * n)).sqrt(),
                departure_nm: departure[k],
                used: used[k],
            }
        })
        .collect();
    // Points of the trace plot: the combined raw drift, binned by window.
    let mut bins = Vec::new();
    for b in (0..frames).step_by(w.max(frames / 200).max(1)) {
        let (mut sx, mut sy, mut sw, mut sf) = (0.0, 0.0, 0.0, 0.0);
        for k in (0..n_fid).filter(|&k| used[k]) {
            for (p, &wt) in series[k].iter().zip(&weights[k]) {
                if p.0 >= b && p.0 < b + w.max(frames / 200).max(1) {
                    sx += wt * (p.1 - off[k][0]);
                    sy += wt * (p.2 - off[k][1]);
                    sw += wt;
                    sf += wt * p.0 as f64;
                }
            }
        }
        if sw > 0.0 {
            bins.push(((f0 as f64) + sf / sw, sx / sw - zero.0, sy / sw - zero.1));
        }
    }
    let used_n = used.iter().filter(|&&u| u).count();
    let rms = {
        let (mut ss, mut n) = (0.0, 0.0);
        for f in fiducials.iter().filter(|f| f.used) {
            ss += f.precision_nm.powi(2) * f.frames as f64;
            n += f.frames as f64;
        }
        (ss / n.max(1.0)).sqrt()
    };
    let fiducial_rows = done
        .iter()
        .zip(&used)
        .filter(|(_, &u)| u)
        .flat_map(|(r, _)| r.iter().copied())
        .collect();
    Ok(FiducialDrift {
        drift: Drift {
            first_frame: f0,
            per_frame,
            segments: bins,
            residual_rms_nm: rms,
            pairs_used: used_n,
            pairs: n_fid,
            method: format!(
                "{used_n} fiducial{} of {n_fid}, {w}-frame window, scatter {rms:.1} nm",
                if used_n == 1 { "" } else { "s" }
            ),
        },
        fiducials,
        fiducial_rows,
        link_radius_nm: radius,
    })
}

/// A track's localization scatter (nm per axis) from its successive
/// differences (insensitive to a slow drift): MAD-based, robust to a few
/// wrong links.
fn jitter_nm(s: &[(usize, f64, f64)]) -> f64 {
    let mut d: Vec<f64> = s
        .windows(2)
        .flat_map(|p| [p[1].1 - p[0].1, p[1].2 - p[0].2])
        .map(f64::abs)
        .collect();
    if d.is_empty() {
        return f64::NAN;
    }
    // MAD of a difference of two N(0, σ²): 0.6745·√2·σ.
    median_in_place(&mut d) / (0.674_5 * std::f64::consts::SQRT_2)
}

/// Per frame (Σw·dx, Σw·dy, Σw) → the drift of every frame: a weighted
/// local linear fit over the `w` frames centred on it; frames whose window
/// holds no data are interpolated linearly between the nearest fitted
/// frames (held constant beyond the ends).
fn smooth(raw: &[(f64, f64, f64)], w: usize) -> Vec<(f64, f64)> {
    let n = raw.len();
    let half = (w / 2) as isize;
    let mut out: Vec<Option<(f64, f64)>> = vec![None; n];
    for (f, o) in out.iter_mut().enumerate() {
        let (a, b) = (
            (f as isize - half).max(0) as usize,
            ((f as isize + half) as usize).min(n - 1),
        );
        // Sums of w, w·t, w·t², w·d, w·t·d with t = g − f, per axis.
        let (mut s0, mut s1, mut s2, mut dx, mut dy, mut tx, mut ty) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for (g, r) in raw.iter().enumerate().take(b + 1).skip(a) {
            if r.2 <= 0.0 {
                continue;
            }
            let t = g as f64 - f as f64;
            s0 += r.2;
            s1 += r.2 * t;
            s2 += r.2 * t * t;
            dx += r.0;
            dy += r.1;
            tx += t * r.0;
            ty += t * r.1;
        }
        if s0 <= 0.0 {
            continue;
        }
        let det = s0 * s2 - s1 * s1;
        *o = Some(if det > 1e-9 * s0 * s2.max(1.0) {
            ((s2 * dx - s1 * tx) / det, (s2 * dy - s1 * ty) / det)
        } else {
            (dx / s0, dy / s0)
        });
    }
    // Interpolate the frames with nothing in their window.
    let known: Vec<usize> = (0..n).filter(|&f| out[f].is_some()).collect();
    let mut res = vec![(0.0, 0.0); n];
    let mut j = 0;
    for (f, r) in res.iter_mut().enumerate() {
        while j + 1 < known.len() && known[j + 1] <= f {
            j += 1;
        }
        let Some(&k0) = known.get(j) else { break };
        let v0 = out[k0].unwrap_or_default();
        *r = match known.get(j + 1) {
            _ if f <= k0 => v0,
            Some(&k1) => {
                let v1 = out[k1].unwrap_or_default();
                let t = (f - k0) as f64 / (k1 - k0) as f64;
                (v0.0 + t * (v1.0 - v0.0), v0.1 + t * (v1.1 - v0.1))
            }
            None => v0,
        };
    }
    res
}
