//! Scoring localizations against ground truth: detection recall and
//! precision, localization bias, precision and RMSE, and the CRLB of the
//! true emitters.

use smlm_core::{CameraRoi, Localization, TruthRow};
use smlm_fit::{crlb, Gauss2d, Roi};
use std::collections::HashMap;

/// Detection counts.
#[derive(Debug, Clone, Copy, Default)]
pub struct DetectionScore {
    pub truths: usize,
    pub locs: usize,
    pub matched: usize,
}

impl DetectionScore {
    /// Matched truths / all truths.
    pub fn recall(&self) -> f64 {
        self.matched as f64 / self.truths.max(1) as f64
    }
    /// Matched localizations / all localizations.
    pub fn precision(&self) -> f64 {
        self.matched as f64 / self.locs.max(1) as f64
    }
}

/// Pairs (truth index, loc index) matched one-to-one per frame, nearest
/// first, within `radius_nm`.
pub fn match_locs(truth: &[TruthRow], locs: &[Localization], radius_nm: f64) -> (Vec<(usize, usize)>, DetectionScore) {
    let mut by_frame: HashMap<usize, (Vec<usize>, Vec<usize>)> = HashMap::new();
    for (i, t) in truth.iter().enumerate() {
        by_frame.entry(t.frame).or_default().0.push(i);
    }
    for (j, l) in locs.iter().enumerate() {
        by_frame.entry(l.frame).or_default().1.push(j);
    }
    let r2 = radius_nm * radius_nm;
    let mut pairs = Vec::new();
    for (ti, li) in by_frame.values() {
        let mut cand: Vec<(f64, usize, usize)> = Vec::new();
        for &i in ti {
            for &j in li {
                let dx = locs[j].x_nm - truth[i].x_nm;
                let dy = locs[j].y_nm - truth[i].y_nm;
                let d2 = dx * dx + dy * dy;
                if d2 <= r2 {
                    cand.push((d2, i, j));
                }
            }
        }
        cand.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut used_t = std::collections::HashSet::new();
        let mut used_l = std::collections::HashSet::new();
        for (_, i, j) in cand {
            if used_t.contains(&i) || used_l.contains(&j) {
                continue;
            }
            used_t.insert(i);
            used_l.insert(j);
            pairs.push((i, j));
        }
    }
    pairs.sort_unstable();
    let score = DetectionScore {
        truths: truth.len(),
        locs: locs.len(),
        matched: pairs.len(),
    };
    (pairs, score)
}

/// Localization errors of matched pairs.
#[derive(Debug, Clone, Copy, Default)]
pub struct ErrorStats {
    pub n: usize,
    /// Mean error (nm).
    pub bias_x_nm: f64,
    pub bias_y_nm: f64,
    /// Precision: the sd of errors about each emitter's own mean, pooled (nm).
    pub sd_x_nm: f64,
    pub sd_y_nm: f64,
    /// Root-mean-square error (nm).
    pub rmse_x_nm: f64,
    pub rmse_y_nm: f64,
    /// √(mean CRLB variance) of the matched true emitters (nm), if computed.
    pub crlb_x_nm: f64,
    pub crlb_y_nm: f64,
    /// Median reported uncertainty (nm).
    pub median_unc_x_nm: f64,
}

/// Errors of the matched pairs; emitters are grouped by their true position
/// (grid scenes) for the pooled precision. `crlb_var` gives (x, y) CRLB
/// variances (nm²) per truth row.
pub fn error_stats(
    truth: &[TruthRow],
    locs: &[Localization],
    pairs: &[(usize, usize)],
    crlb_var: Option<&[(f64, f64)]>,
) -> ErrorStats {
    let n = pairs.len();
    if n == 0 {
        return ErrorStats::default();
    }
    let mut groups: HashMap<(i64, i64), Vec<(f64, f64)>> = HashMap::new();
    let (mut sx, mut sy, mut sxx, mut syy, mut cx, mut cy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut unc = Vec::with_capacity(n);
    for &(i, j) in pairs {
        let t = &truth[i];
        let ex = locs[j].x_nm - t.x_nm;
        let ey = locs[j].y_nm - t.y_nm;
        sx += ex;
        sy += ey;
        sxx += ex * ex;
        syy += ey * ey;
        unc.push(locs[j].unc_x_nm);
        if let Some(c) = crlb_var {
            cx += c[i].0;
            cy += c[i].1;
        }
        let key = ((t.x_nm * 1e3).round() as i64, (t.y_nm * 1e3).round() as i64);
        groups.entry(key).or_default().push((ex, ey));
    }
    let k = n as f64;
    let (mut ssx, mut ssy) = (0.0, 0.0);
    for g in groups.values() {
        let m = g.len() as f64;
        let mx = g.iter().map(|e| e.0).sum::<f64>() / m;
        let my = g.iter().map(|e| e.1).sum::<f64>() / m;
        ssx += g.iter().map(|e| (e.0 - mx).powi(2)).sum::<f64>();
        ssy += g.iter().map(|e| (e.1 - my).powi(2)).sum::<f64>();
    }
    let dof = (n - groups.len()).max(1) as f64;
    unc.sort_by(|a, b| a.total_cmp(b));
    ErrorStats {
        n,
        bias_x_nm: sx / k,
        bias_y_nm: sy / k,
        sd_x_nm: (ssx / dof).sqrt(),
        sd_y_nm: (ssy / dof).sqrt(),
        rmse_x_nm: (sxx / k).sqrt(),
        rmse_y_nm: (syy / k).sqrt(),
        crlb_x_nm: if crlb_var.is_some() { (cx / k).sqrt() } else { f64::NAN },
        crlb_y_nm: if crlb_var.is_some() { (cy / k).sqrt() } else { f64::NAN },
        median_unc_x_nm: unc[n / 2],
    }
}

/// CRLB variances (nm²) of x and y for each true emitter, for the fitted
/// model (integrated Gaussian, 5 free parameters) on the ROI the localizer
/// would use, with the sensor's true read noise `cam.var_e2`.
pub fn truth_crlb(
    truth: &[TruthRow],
    cam: &CameraRoi,
    pixel_size_nm: f64,
    psf_sigma_px: f64,
    roi_half: usize,
) -> Vec<(f64, f64)> {
    let mut m = Gauss2d::new(psf_sigma_px);
    let (w, h) = (cam.width, cam.height);
    let mut rn = Vec::new();
    let mut zero = Vec::new();
    truth
        .iter()
        .map(|t| {
            let x = t.x_nm / pixel_size_nm;
            let y = t.y_nm / pixel_size_nm;
            let (c, r) = ((x.floor() as usize).min(w - 1), (y.floor() as usize).min(h - 1));
            let (c0, r0, c1, r1) = smlm_core::clipped_window(c, r, roi_half, w, h);
            rn.clear();
            for rr in r0..r1 {
                rn.extend_from_slice(&cam.var_e2[rr * w + c0..rr * w + c1]);
            }
            zero.resize(rn.len(), 0.0);
            let roi = Roi {
                width: c1 - c0,
                height: r1 - r0,
                data: &zero,
                weight: &zero,
                rn_var_e2: &rn,
            };
            let th = [x - c0 as f64, y - r0 as f64, t.photons, t.background, psf_sigma_px];
            let v = crlb(&mut m, &roi, &th);
            (
                v[0] * pixel_size_nm * pixel_size_nm,
                v[1] * pixel_size_nm * pixel_size_nm,
            )
        })
        .collect()
}

/// Detection and accuracy at high density, as the SMLM challenge scores
/// them (Sage et al., Nat. Methods 2019).
#[derive(Debug, Clone, Copy, Default)]
pub struct DensityScore {
    /// Jaccard index TP/(TP + FP + FN) (%), matches within the tolerance.
    pub jaccard_pct: f64,
    /// Lateral RMSE of the matched pairs, √(mean dx² + dy²) (nm).
    pub rmse_nm: f64,
    /// That RMSE over the rms CRLB the fits report for the same coordinates.
    pub rmse_over_crlb: f64,
    /// Lateral efficiency E = 100 − √((100 − J)² + α²·RMSE²), α = 1 %/nm.
    pub efficiency: f64,
    pub recall: f64,
    pub precision: f64,
}

/// [`DensityScore`] of `locs` against `truth`, one-to-one matches within
/// `radius_nm` (250 nm in the SMLM challenge).
pub fn density_score(truth: &[TruthRow], locs: &[Localization], radius_nm: f64) -> DensityScore {
    let (pairs, det) = match_locs(truth, locs, radius_nm);
    let tp = det.matched as f64;
    let (fp, fn_) = ((det.locs - det.matched) as f64, (det.truths - det.matched) as f64);
    let jaccard_pct = 100.0 * tp / (tp + fp + fn_).max(1.0);
    let (mut se, mut cr) = (0.0, 0.0);
    for &(i, j) in &pairs {
        let (t, l) = (&truth[i], &locs[j]);
        se += (l.x_nm - t.x_nm).powi(2) + (l.y_nm - t.y_nm).powi(2);
        cr += l.crlb_x_nm.powi(2) + l.crlb_y_nm.powi(2);
    }
    let rmse_nm = (se / tp).sqrt();
    DensityScore {
        jaccard_pct,
        rmse_nm,
        rmse_over_crlb: (se / cr).sqrt(),
        efficiency: 100.0 - ((100.0 - jaccard_pct).powi(2) + rmse_nm.powi(2)).sqrt(),
        recall: det.recall(),
        precision: det.precision(),
    }
}
