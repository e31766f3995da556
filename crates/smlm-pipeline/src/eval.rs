//! Scoring localizations against ground truth: detection recall and
//! precision, localization bias, precision and RMSE, and the CRLB of the
//! true emitters.

use smlm_core::{CameraRoi, Localization, TruthRow};
use smlm_fit::multi::{first_emitter_crlb, MAX_EMITTERS};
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
    let (mut rn, mut zero) = (Vec::new(), Vec::new());
    truth
        .iter()
        .map(|t| {
            let (x, y) = (t.x_nm / pixel_size_nm, t.y_nm / pixel_size_nm);
            let (c0, r0, roi) = noise_roi(cam, x, y, roi_half, &mut rn, &mut zero);
            let th = [x - c0 as f64, y - r0 as f64, t.photons, t.background, psf_sigma_px];
            let v = crlb(&mut m, &roi, &th);
            (
                v[0] * pixel_size_nm * pixel_size_nm,
                v[1] * pixel_size_nm * pixel_size_nm,
            )
        })
        .collect()
}

/// The fit ROI the localizer would use around (x, y) (px) for the Fisher
/// information, the sensor's read noise there: see [`crate::multi::noise_roi`].
fn noise_roi<'a>(
    cam: &CameraRoi,
    x: f64,
    y: f64,
    roi_half: usize,
    rn: &'a mut Vec<f32>,
    zero: &'a mut Vec<f32>,
) -> (usize, usize, Roi<'a>) {
    crate::multi::noise_roi(cam.width, cam.height, |i| cam.var_e2[i], x, y, roi_half, rn, zero)
}

/// CRLB variances (nm²) of x and y for each true emitter given the true
/// emitters around it: the joint Fisher information of it and of the true
/// emitters of its frame whose light reaches its fit ROI (centres within
/// the ROI's half size + 3σ; the [`MAX_EMITTERS`] nearest, itself
/// included), k integrated Gaussians of width `psf_sigma_px` on its true
/// background, over the ROI the localizer would use, with the sensor's
/// true read noise. This is the bound for any unbiased estimate of its
/// position from those pixels: for an isolated emitter the one-emitter
/// model's (σ known), and larger the closer its neighbours, as the
/// information about which photon came from which emitter falls.
pub fn scene_crlb(
    truth: &[TruthRow],
    cam: &CameraRoi,
    pixel_size_nm: f64,
    psf_sigma_px: f64,
    roi_half: usize,
) -> Vec<(f64, f64)> {
    let mut by_frame: HashMap<usize, Vec<usize>> = HashMap::new();
    for (i, t) in truth.iter().enumerate() {
        by_frame.entry(t.frame).or_default().push(i);
    }
    let (mut rn, mut zero) = (Vec::new(), Vec::new());
    let reach = roi_half as f64 + 3.0 * psf_sigma_px;
    truth
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let (x, y) = (t.x_nm / pixel_size_nm, t.y_nm / pixel_size_nm);
            let (c0, r0, roi) = noise_roi(cam, x, y, roi_half, &mut rn, &mut zero);
            // Itself first, then its neighbours, nearest first.
            let mut near: Vec<(f64, usize)> = by_frame[&t.frame]
                .iter()
                .filter_map(|&j| {
                    let u = &truth[j];
                    let (dx, dy) = (u.x_nm / pixel_size_nm - x, u.y_nm / pixel_size_nm - y);
                    (dx.abs() <= reach && dy.abs() <= reach).then_some((if j == i { -1.0 } else { dx.hypot(dy) }, j))
                })
                .collect();
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            near.truncate(MAX_EMITTERS);
            let mut th = [0.0; 3 * MAX_EMITTERS + 1];
            for (k, &(_, j)) in near.iter().enumerate() {
                let u = &truth[j];
                th[3 * k] = u.x_nm / pixel_size_nm - c0 as f64;
                th[3 * k + 1] = u.y_nm / pixel_size_nm - r0 as f64;
                th[3 * k + 2] = u.photons;
            }
            th[3 * near.len()] = t.background;
            let v = first_emitter_crlb(near.len(), psf_sigma_px, &roi, &th);
            (
                v[0] * pixel_size_nm * pixel_size_nm,
                v[1] * pixel_size_nm * pixel_size_nm,
            )
        })
        .collect()
}

/// Errors of matched fits in units of each emitter's own bound: the pull
/// z² = (dx²/CRLBₓ + dy²/CRLB_y)/2 of every pair whose z² is defined (a
/// singular Fisher matrix gives a NaN bound: that pair is left out)
/// (an efficient unbiased fit has E z² = 1, whatever its photons and
/// neighbours, which a ratio of summed errors to summed bounds is not: a
/// few emitters with large bounds or large errors move that).
#[derive(Debug, Clone, Copy, Default)]
pub struct Pulls {
    /// Pairs whose z² is defined.
    pub n: usize,
    /// √(mean z²): 1 at the bound.
    pub rms: f64,
    /// √(mean z²) without the 1 % largest z².
    pub rms_trimmed_1pct: f64,
    /// Share of pairs with z² > 16 (errors over 4 × their bound).
    pub gross_share: f64,
}

/// [`Pulls`] of the matched `pairs` (truth, loc) against the bound
/// variances `var_nm2` (x, y) of each true emitter (e.g. [`scene_crlb`]).
pub fn pulls(truth: &[TruthRow], locs: &[Localization], pairs: &[(usize, usize)], var_nm2: &[(f64, f64)]) -> Pulls {
    let mut z: Vec<f64> = pairs
        .iter()
        .map(|&(i, j)| {
            let (t, l, v) = (&truth[i], &locs[j], var_nm2[i]);
            ((l.x_nm - t.x_nm).powi(2) / v.0 + (l.y_nm - t.y_nm).powi(2) / v.1) / 2.0
        })
        .filter(|z| z.is_finite())
        .collect();
    let n = z.len();
    if n == 0 {
        return Pulls::default();
    }
    z.sort_by(|a, b| a.total_cmp(b));
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let keep = n - n / 100;
    Pulls {
        n,
        rms: mean(&z).sqrt(),
        rms_trimmed_1pct: mean(&z[..keep]).sqrt(),
        gross_share: z.iter().filter(|&&v| v > 16.0).count() as f64 / n as f64,
    }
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
    score_matches(truth, locs, &pairs, det)
}

/// [`DensityScore`] of matches made already ([`match_locs`]).
pub fn score_matches(
    truth: &[TruthRow],
    locs: &[Localization],
    pairs: &[(usize, usize)],
    det: DetectionScore,
) -> DensityScore {
    let tp = det.matched as f64;
    let (fp, fn_) = ((det.locs - det.matched) as f64, (det.truths - det.matched) as f64);
    let jaccard_pct = 100.0 * tp / (tp + fp + fn_).max(1.0);
    let (mut se, mut cr) = (0.0, 0.0);
    for &(i, j) in pairs {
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

#[cfg(test)]
mod tests {
    use super::*;
    use smlm_core::Camera;
    use smlm_fit::Gauss2dFixedSigma;

    fn at(frame: usize, x_nm: f64, y_nm: f64) -> TruthRow {
        TruthRow {
            frame,
            x_nm,
            y_nm,
            photons: 2000.0,
            background: 10.0,
            z_nm: None,
        }
    }

    #[test]
    fn scene_crlb_is_the_one_emitter_bound_alone_and_grows_with_a_close_neighbour() {
        let cam = Camera::uniform(32, 32, 1.0, 100.0, 1.5).unwrap();
        let roi = cam.for_roi(0, 0, 32, 32).unwrap();
        let (p, s, half) = (100.0, 1.0, 3usize);
        // Alone: the known-σ one-emitter bound on the same ROI.
        let alone = scene_crlb(&[at(0, 1550.0, 1620.0)], &roi, p, s, half)[0];
        let (c0, r0) = (15 - half, 16 - half);
        let (rn, zero) = (vec![2.25f32; 49], vec![0.0f32; 49]);
        let r = Roi {
            width: 7,
            height: 7,
            data: &zero,
            weight: &zero,
            rn_var_e2: &rn,
        };
        let th = [15.5 - c0 as f64, 16.2 - r0 as f64, 2000.0, 10.0];
        let v = crlb(&mut Gauss2dFixedSigma::new(s), &r, &th);
        assert!((alone.0 / (v[0] * p * p) - 1.0).abs() < 1e-9, "{alone:?} {v:?}");
        assert!((alone.1 / (v[1] * p * p) - 1.0).abs() < 1e-9);
        // A neighbour 60 nm away along x: x is far less certain; one in
        // another frame, or beyond the ROI's reach, changes nothing.
        let pair = scene_crlb(&[at(0, 1550.0, 1620.0), at(0, 1610.0, 1620.0)], &roi, p, s, half)[0];
        assert!(pair.0 > 4.0 * alone.0 && pair.1 > alone.1, "{pair:?} {alone:?}");
        let apart = scene_crlb(
            &[at(0, 1550.0, 1620.0), at(1, 1610.0, 1620.0), at(0, 2500.0, 1620.0)],
            &roi,
            p,
            s,
            half,
        );
        assert_eq!(apart[0], alone);
    }
    #[test]
    fn pulls_weigh_each_error_by_its_own_bound() {
        // Errors of 1, 2 and 3 nm against bounds of 1, 2 and 3 nm: all at
        // the bound (z² = 1); then one gross error among 100 pairs.
        let truth: Vec<TruthRow> = (0..100).map(|k| at(k, 0.0, 0.0)).collect();
        let loc = |frame: usize, d: f64| Localization {
            frame,
            x_nm: d,
            y_nm: d,
            ..Localization::default()
        };
        let e = |k: usize| 1.0 + (k % 3) as f64;
        let locs: Vec<Localization> = (0..100).map(|k| loc(k, e(k))).collect();
        let var: Vec<(f64, f64)> = (0..100).map(|k| (e(k).powi(2), e(k).powi(2))).collect();
        let pairs: Vec<(usize, usize)> = (0..100).map(|k| (k, k)).collect();
        let p = pulls(&truth, &locs, &pairs, &var);
        assert_eq!(p.n, 100);
        assert!((p.rms - 1.0).abs() < 1e-12 && (p.rms_trimmed_1pct - 1.0).abs() < 1e-12);
        assert_eq!(p.gross_share, 0.0);
        let mut bad = locs.clone();
        bad[0] = loc(0, 10.0); // z² = 100 at a bound of 1 nm
        let p = pulls(&truth, &bad, &pairs, &var);
        assert!((p.rms - 1.99f64.sqrt()).abs() < 1e-12, "{p:?}");
        assert!((p.rms_trimmed_1pct - 1.0).abs() < 1e-12 && (p.gross_share - 0.01).abs() < 1e-12);
        // A NaN bound (a singular Fisher matrix) leaves its pair out.
        let mut nan = var;
        nan[2] = (f64::NAN, 1.0);
        assert_eq!(pulls(&truth, &locs, &pairs, &nan).n, 99);
    }
}
