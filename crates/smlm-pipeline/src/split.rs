//! Ratiometric multi-colour localization on a split view: the channel
//! registration from bead frames, and the joint two-channel fit per
//! emitter ([`smlm_fit::TwoColor`]), whole frames on worker threads.
//!
//! Registration ([`register`]): the bead frames are corrected (eq. 3) and
//! summed per channel; beads are detected (DoG at constant SNR) and fitted
//! (2-D Gaussian, WLS with the summed eq. 9 noise) in each channel; pairs
//! are found by a vote on displacements (every channel-1 bead minus every
//! channel-2 bead, in 1 px bins; the 3×3 bins with the most votes give the
//! coarse shift), then as mutual nearest neighbours within 2 px of the
//! shifted position; an affine channel 2 → channel 1 is fitted by least
//! squares, pairs re-matched through it (within 1 px) and outliers beyond
//! 3 robust standard deviations (σ = median |residual| / 1.1774, the
//! Rayleigh median; at least 0.02 px) dropped, until the set of pairs is
//! stable.
//!
//! Localization ([`localize_split`]): candidates are detected in both
//! channels and channel 2's mapped into channel 1 (a dye sends most of its
//! photons to one channel or the other, and detection in one channel alone
//! misses the other's dim emitters: dyes 0.3/0.7, 100 nm pixels, 10 e⁻/px,
//! 2880 emitters, channel 1 alone found 91.7 % at 500 photons and 47 % at
//! 300, both channels 100 % and 99.97 %; at ≥ 1000 photons both find all);
//! candidates
//! within the minimum distance of a stronger one are merged. Each is fitted
//! jointly on its channel-1 ROI and the channel-2 ROI around its mapped
//! position, both inside their channels (candidates whose ROI would leave
//! either channel are counted, not fitted).
//!
//! Dye assignment ([`assign_dye`]): the nearest dye ratio, when the ratio
//! ± 2·ratio_err lies within that dye's window (halfway to the neighbouring
//! dyes' ratios; the outer windows are open); else 0 (ambiguous).

use smlm_core::{Affine, Camera, CameraRoi, FrameSource, LocStatus, Localization, SplitLayout, SplitLoc, SplitView};
use smlm_detect::{Candidate, DetectConfig, DetectInput, Detector};
use smlm_fit::{
    fisher, fit_within, linalg::spd_inverse, EstimatorKind, FitOutput, FitStatus, Gauss2d, LmConfig, Mle, PositionBox,
    PsfModel, Roi, TwoColor, Wls,
};

use crate::PipelineError;

/// The camera terms of both channels.
#[derive(Debug, Clone)]
pub struct SplitCamera {
    pub view: SplitView,
    pub cams: [CameraRoi; 2],
}

impl SplitCamera {
    /// Each channel's maps for a movie of `w`×`h` px whose top-left pixel is
    /// at sensor column, row `origin`, split by `layout`.
    pub fn new(
        cam: &Camera,
        origin: (usize, usize),
        layout: SplitLayout,
        (w, h): (usize, usize),
        saturation_adu: f32,
    ) -> Result<SplitCamera, PipelineError> {
        let view = layout.view(w, h).map_err(PipelineError::Config)?;
        let roi = |k: usize| -> Result<CameraRoi, PipelineError> {
            let (c0, r0) = view.origin[k];
            let mut r = cam.for_roi(origin.0 + c0, origin.1 + r0, view.width, view.height)?;
            r.saturation_adu = saturation_adu;
            Ok(r)
        };
        Ok(SplitCamera {
            view,
            cams: [roi(0)?, roi(1)?],
        })
    }
}

/// One channel of a frame: corrected data (e⁻), its noise ε² (e⁻²), and
/// the raw values (ADU, for the saturation check).
#[derive(Debug, Clone, Default)]
struct Channel {
    raw: Vec<f32>,
    d: Vec<f32>,
    e2: Vec<f32>,
}

/// Reads frame `i` into both channels, corrected.
fn read_channels<S: FrameSource>(
    src: &mut S,
    i: usize,
    sc: &SplitCamera,
    frame: &mut [f32],
    ch: &mut [Channel; 2],
) -> Result<(), PipelineError> {
    src.read(i, frame)
        .map_err(|err| PipelineError::Frame { index: i, err })?;
    split_channels(sc, frame, src.width(), ch);
    Ok(())
}

/// Both channels of a frame (ADU, `frame_w` px wide), corrected.
fn split_channels(sc: &SplitCamera, frame: &[f32], frame_w: usize, ch: &mut [Channel; 2]) {
    let n = sc.view.width * sc.view.height;
    for (k, c) in ch.iter_mut().enumerate() {
        c.raw.resize(n, 0.0);
        c.d.resize(n, 0.0);
        c.e2.resize(n, 0.0);
        sc.view.extract(k, frame, frame_w, &mut c.raw);
        sc.cams[k].correct_and_noise(&c.raw, &mut c.d, &mut c.e2);
    }
}

fn detect(det: &mut Detector, d: &[f32], e2: &[f32], cam: &CameraRoi, out: &mut Vec<Candidate>) {
    det.detect(
        &DetectInput {
            width: cam.width,
            height: cam.height,
            d_e: d,
            noise_e2: e2,
            blemish_idx: &cam.blemish_idx,
            blemish: &cam.blemish,
            fill_var_e2: cam.median_var_e2,
            min_noise_e2: cam.min_var_e2 + 1.0,
        },
        out,
    );
}

/// Detection and fitting settings shared by registration and localization.
#[derive(Debug, Clone)]
pub struct SplitConfig {
    pub pixel_size_nm: f64,
    /// Expected PSF σ (nm) in channel 1.
    pub psf_sigma_nm: f64,
    /// Fit ROI half size (px): (2h+1)² per channel.
    pub roi_half_size: usize,
    pub threshold_snr: f64,
    pub min_distance_px: usize,
    pub estimator: EstimatorKind,
    pub lm: LmConfig,
    /// Split ratios N₂/(N₁ + N₂) of the dyes (empty: no assignment).
    pub dyes: Vec<f64>,
    /// Write untrusted and failed fits too.
    pub keep_failed: bool,
    /// Worker threads of [`localize_split`] (≥ 1).
    pub threads: usize,
}

impl SplitConfig {
    fn sigma_px(&self) -> f64 {
        self.psf_sigma_nm / self.pixel_size_nm
    }

    fn detector(&self) -> Detector {
        Detector::new(DetectConfig {
            psf_sigma_px: self.sigma_px(),
            threshold_snr: self.threshold_snr,
            min_distance_px: self.min_distance_px,
            ..DetectConfig::default()
        })
    }

    pub fn validate(&self) -> Result<(), PipelineError> {
        let bad = |m: String| Err(PipelineError::Config(m));
        if !(self.pixel_size_nm > 0.0 && self.pixel_size_nm.is_finite()) {
            return bad(format!(
                "pixel size must be a positive number of nm, got {}",
                self.pixel_size_nm
            ));
        }
        let s = self.sigma_px();
        if !(0.3..=12.0).contains(&s) {
            return bad(format!(
                "the PSF would be {s:.3} px wide; expected 0.3–12 px: check --pixel-size and --psf-fwhm"
            ));
        }
        let max = smlm_fit::gauss2d::MAX_SIDE / 2 - 1;
        if self.roi_half_size < 1 || self.roi_half_size > max {
            return bad(format!(
                "ROI half size must be 1 to {max} px, got {}",
                self.roi_half_size
            ));
        }
        if !(self.threshold_snr > 0.0 && self.threshold_snr.is_finite()) {
            return bad(format!(
                "the detection threshold must be positive, got {}",
                self.threshold_snr
            ));
        }
        if self.dyes.iter().any(|r| !(0.0..=1.0).contains(r)) {
            return bad("every dye ratio must be between 0 and 1".into());
        }
        let mut d = self.dyes.clone();
        d.sort_by(f64::total_cmp);
        if d.windows(2).any(|w| w[1] - w[0] < 1e-6) {
            return bad("the dye ratios must differ".into());
        }
        Ok(())
    }
}

/// A fitted registration.
#[derive(Debug, Clone)]
pub struct Registration {
    pub view: SplitView,
    /// Channel 2 → channel 1 (px).
    pub to_ch1: Affine,
    /// RMS of the pairs' residuals after the fit (nm).
    pub residual_rms_nm: f64,
    pub pairs: usize,
    pub rejected: usize,
    /// Beads found in channel 1 and channel 2.
    pub beads: [usize; 2],
}

/// Beads (px, channel coordinates) of one channel's summed frames.
fn beads(det: &mut Detector, d: &[f32], e2: &[f32], cam: &CameraRoi, cfg: &SplitConfig) -> Vec<(f64, f64)> {
    let mut cands = Vec::new();
    detect(det, d, e2, cam, &mut cands);
    let (w, h) = (cam.width, cam.height);
    let half = cfg.roi_half_size;
    let side = 2 * half + 1;
    let mut m = Gauss2d::new(cfg.sigma_px());
    let (mut rd, mut rw, mut rr) = (
        vec![0f32; side * side],
        vec![0f32; side * side],
        vec![0f32; side * side],
    );
    let mut out = Vec::new();
    for c in cands {
        if c.col < half || c.row < half || c.col + half >= w || c.row + half >= h {
            continue;
        }
        let (c0, r0) = (c.col - half, c.row - half);
        for r in 0..side {
            for k in 0..side {
                let i = (r0 + r) * w + c0 + k;
                rd[r * side + k] = d[i];
                rw[r * side + k] = 1.0 / e2[i];
                rr[r * side + k] = cam.var_e2[i];
            }
        }
        let roi = Roi {
            width: side,
            height: side,
            data: &rd,
            weight: &rw,
            rn_var_e2: &rr,
        };
        let start = m.start(&roi, c.x_px - c0 as f64, c.y_px - r0 as f64);
        let o = fit_within::<_, Wls, 5>(&mut m, &roi, start, &cfg.lm, PositionBox::roi(side, side));
        if o.converged() {
            out.push((o.theta[0] + c0 as f64, o.theta[1] + r0 as f64));
        }
    }
    out
}

/// Mutual nearest neighbours: pairs (i in `a`, j in `b`) with `map(b[j])`
/// within `tol_px` of `a[i]`, each the other's nearest.
fn mutual_pairs(
    a: &[(f64, f64)],
    b: &[(f64, f64)],
    map: impl Fn(f64, f64) -> (f64, f64),
    tol_px: f64,
) -> Vec<(usize, usize)> {
    let mb: Vec<(f64, f64)> = b.iter().map(|&(x, y)| map(x, y)).collect();
    let d2 = |p: (f64, f64), q: (f64, f64)| (p.0 - q.0).powi(2) + (p.1 - q.1).powi(2);
    let nearest = |p: (f64, f64), set: &[(f64, f64)]| {
        set.iter()
            .enumerate()
            .map(|(k, &q)| (k, d2(p, q)))
            .min_by(|x, y| x.1.total_cmp(&y.1))
    };
    let mut out = Vec::new();
    for (j, &q) in mb.iter().enumerate() {
        if let Some((i, dd)) = nearest(q, a) {
            if dd <= tol_px * tol_px && nearest(a[i], &mb).is_some_and(|(k, _)| k == j) {
                out.push((i, j));
            }
        }
    }
    out
}

/// Most beads per channel that vote (every k-th beyond it): the vote is
/// over all pairs, so its memory grows as the product.
const MAX_VOTERS: usize = 400;

/// The coarse shift channel 2 → channel 1 (px) by a vote on displacements.
fn vote_shift(a: &[(f64, f64)], b: &[(f64, f64)]) -> Option<(f64, f64)> {
    use std::collections::HashMap;
    let every = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
        v.iter().step_by(v.len().div_ceil(MAX_VOTERS).max(1)).copied().collect()
    };
    let (a, b) = (every(a), every(b));
    let mut bins: HashMap<(i64, i64), Vec<(f64, f64)>> = HashMap::new();
    for &p in &a {
        for &q in &b {
            let d = (p.0 - q.0, p.1 - q.1);
            bins.entry((d.0.floor() as i64, d.1.floor() as i64))
                .or_default()
                .push(d);
        }
    }
    let votes = |k: (i64, i64)| -> usize {
        (-1..=1)
            .flat_map(|i| (-1..=1).map(move |j| (k.0 + i, k.1 + j)))
            .map(|b| bins.get(&b).map_or(0, |v| v.len()))
            .sum()
    };
    let (&best, _) = bins.iter().max_by_key(|(k, _)| (votes(**k), std::cmp::Reverse(**k)))?;
    let ds: Vec<(f64, f64)> = (-1..=1)
        .flat_map(|i| (-1..=1).map(move |j| (best.0 + i, best.1 + j)))
        .filter_map(|k| bins.get(&k))
        .flatten()
        .copied()
        .collect();
    let n = ds.len() as f64;
    Some((
        ds.iter().map(|d| d.0).sum::<f64>() / n,
        ds.iter().map(|d| d.1).sum::<f64>() / n,
    ))
}

/// The channel registration from bead frames (see the module docs).
pub fn register<S: FrameSource>(
    src: &mut S,
    sc: &SplitCamera,
    cfg: &SplitConfig,
) -> Result<Registration, PipelineError> {
    cfg.validate()?;
    let (w, h) = (sc.view.width, sc.view.height);
    let n = w * h;
    let mut frame = vec![0f32; src.width() * src.height()];
    let mut ch: [Channel; 2] = Default::default();
    let (mut sum_d, mut sum_e2) = ([vec![0f32; n], vec![0f32; n]], [vec![0f32; n], vec![0f32; n]]);
    for i in 0..src.len() {
        if smlm_core::cancel::requested() {
            return Err(PipelineError::Interrupted);
        }
        read_channels(src, i, sc, &mut frame, &mut ch)?;
        for k in 0..2 {
            for p in 0..n {
                sum_d[k][p] += ch[k].d[p];
                sum_e2[k][p] += ch[k].e2[p];
            }
        }
    }
    let mut det = cfg.detector();
    let b1 = beads(&mut det, &sum_d[0], &sum_e2[0], &sc.cams[0], cfg);
    let b2 = beads(&mut det, &sum_d[1], &sum_e2[1], &sc.cams[1], cfg);
    let too_few = |found: usize| {
        PipelineError::Config(format!(
            "found {found} bead pairs ({} beads in channel 1, {} in channel 2); at least 3 are needed for the registration",
            b1.len(),
            b2.len()
        ))
    };
    let shift = vote_shift(&b1, &b2).ok_or_else(|| too_few(0))?;
    let mut pairs = mutual_pairs(&b1, &b2, |x, y| (x + shift.0, y + shift.1), 2.0);
    let mut map = Affine {
        a: [[1.0, 0.0], [0.0, 1.0]],
        t: [shift.0, shift.1],
    };
    let mut kept = pairs.clone();
    let mut last = Vec::new();
    for _ in 0..20 {
        if kept.len() < 3 {
            return Err(too_few(kept.len()));
        }
        let from: Vec<_> = kept.iter().map(|&(_, j)| b2[j]).collect();
        let to: Vec<_> = kept.iter().map(|&(i, _)| b1[i]).collect();
        map = Affine::fit(&from, &to).ok_or_else(|| too_few(kept.len()))?;
        pairs = mutual_pairs(&b1, &b2, |x, y| map.apply(x, y), 1.0);
        let res = |&(i, j): &(usize, usize)| {
            let (x, y) = map.apply(b2[j].0, b2[j].1);
            ((x - b1[i].0).powi(2) + (y - b1[i].1).powi(2)).sqrt()
        };
        let mut r: Vec<f64> = pairs.iter().map(res).collect();
        if r.is_empty() {
            return Err(too_few(0));
        }
        let k = r.len() / 2;
        let med = *r.select_nth_unstable_by(k, f64::total_cmp).1;
        // |residual| of a 2-D Gaussian error is Rayleigh: its median is 1.1774 σ.
        let cut = (3.0 * med / 1.1774).max(0.02);
        kept = pairs.iter().copied().filter(|p| res(p) <= cut).collect();
        if kept == last {
            break;
        }
        last = kept.clone();
    }
    if kept.len() < 3 {
        return Err(too_few(kept.len()));
    }
    let ss: f64 = kept
        .iter()
        .map(|&(i, j)| {
            let (x, y) = map.apply(b2[j].0, b2[j].1);
            (x - b1[i].0).powi(2) + (y - b1[i].1).powi(2)
        })
        .sum();
    Ok(Registration {
        view: sc.view,
        to_ch1: map,
        residual_rms_nm: (ss / kept.len() as f64).sqrt() * cfg.pixel_size_nm,
        pairs: kept.len(),
        rejected: pairs.len() - kept.len(),
        beads: [b1.len(), b2.len()],
    })
}

/// The dye (1-based) of a ratio, 0 when ambiguous (see the module docs).
pub fn assign_dye(dyes: &[f64], ratio: f64, ratio_err: f64) -> usize {
    if dyes.is_empty() || !ratio.is_finite() || !ratio_err.is_finite() {
        return 0;
    }
    let Some((k, &rk)) = dyes
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1 - ratio).abs().total_cmp(&(b.1 - ratio).abs()))
    else {
        return 0;
    };
    // The window: halfway to the nearest dye below and above (open at the ends).
    let below = dyes
        .iter()
        .filter(|&&r| r < rk)
        .fold(f64::NEG_INFINITY, |m, &r| m.max(r));
    let above = dyes.iter().filter(|&&r| r > rk).fold(f64::INFINITY, |m, &r| m.min(r));
    let (lo, hi) = (0.5 * (below + rk), 0.5 * (rk + above));
    let (lo, hi) = (
        if lo.is_nan() { f64::NEG_INFINITY } else { lo },
        if hi.is_nan() { f64::INFINITY } else { hi },
    );
    if ratio - 2.0 * ratio_err >= lo && ratio + 2.0 * ratio_err <= hi {
        k + 1
    } else {
        0
    }
}

/// What a ratiometric run did.
#[derive(Debug, Clone, Default)]
pub struct SplitSummary {
    pub frames: usize,
    /// Candidates fitted.
    pub localizations: usize,
    /// Candidates whose ROI would leave either channel (not fitted).
    pub edge_skipped: usize,
    pub written: usize,
    /// Fits by status, indexed by [`LocStatus::code`].
    pub by_status: [usize; LocStatus::ALL.len()],
    /// Written localizations by dye (index 0: unassigned).
    pub by_dye: Vec<usize>,
    /// Reduced cost of the trusted joint fits (as [`crate::Summary::chi2_per_dof`]).
    pub chi2_per_dof: smlm_core::stats::LogHistogram,
}

/// Scratch for one joint fit: the stacked ROI.
struct Joint {
    model: TwoColor,
    d: Vec<f32>,
    w: Vec<f32>,
    rn: Vec<f32>,
}

/// One frame's results.
#[derive(Debug, Default)]
struct FrameOut {
    rows: Vec<SplitLoc>,
    localizations: usize,
    edge_skipped: usize,
    by_status: [usize; LocStatus::ALL.len()],
    chi2_per_dof: smlm_core::stats::LogHistogram,
}

/// A worker's buffers: the frame, both channels, the detector, the joint fit.
struct Worker<'a> {
    sc: &'a SplitCamera,
    cfg: &'a SplitConfig,
    to_ch1: &'a Affine,
    to_ch2: Affine,
    jt: Joint,
    det: Detector,
    frame: Vec<f32>,
    ch: [Channel; 2],
    c1: Vec<Candidate>,
    c2: Vec<Candidate>,
}

impl<'a> Worker<'a> {
    fn new(sc: &'a SplitCamera, cfg: &'a SplitConfig, to_ch1: &'a Affine, to_ch2: Affine, frame_px: usize) -> Self {
        let side = 2 * cfg.roi_half_size + 1;
        let np = side * side;
        Worker {
            sc,
            cfg,
            to_ch1,
            to_ch2,
            jt: Joint {
                model: TwoColor::new(cfg.sigma_px()),
                d: vec![0.0; 2 * np],
                w: vec![0.0; 2 * np],
                rn: vec![0.0; 2 * np],
            },
            det: cfg.detector(),
            frame: vec![0f32; frame_px],
            ch: Default::default(),
            c1: Vec::new(),
            c2: Vec::new(),
        }
    }

    /// Frame `fi`, read by `read` (ADU) into the worker's buffer: detection
    /// in both channels, candidates merged, joint fits.
    fn frame(
        &mut self,
        fi: usize,
        frame_w: usize,
        read: impl FnOnce(&mut [f32]) -> Result<(), smlm_core::FrameError>,
    ) -> Result<FrameOut, PipelineError> {
        let (sc, cfg) = (self.sc, self.cfg);
        read(&mut self.frame).map_err(|err| PipelineError::Frame { index: fi, err })?;
        split_channels(sc, &self.frame, frame_w, &mut self.ch);
        let ch = &self.ch;
        self.c1.clear();
        self.c2.clear();
        detect(&mut self.det, &ch[0].d, &ch[0].e2, &sc.cams[0], &mut self.c1);
        detect(&mut self.det, &ch[1].d, &ch[1].e2, &sc.cams[1], &mut self.c2);
        // Channel 2's candidates in channel 1, merged by SNR.
        let mut cands: Vec<(f64, f64, f64)> = self.c1.iter().map(|c| (c.x_px, c.y_px, c.snr)).collect();
        cands.extend(self.c2.iter().map(|c| {
            let (x, y) = self.to_ch1.apply(c.x_px, c.y_px);
            (x, y, c.snr)
        }));
        cands.sort_by(|a, b| b.2.total_cmp(&a.2));
        let md2 = (cfg.min_distance_px as f64).powi(2);
        let mut kept: Vec<(f64, f64, f64)> = Vec::new();
        for c in cands {
            if kept.iter().all(|k| (k.0 - c.0).powi(2) + (k.1 - c.1).powi(2) > md2) {
                kept.push(c);
            }
        }
        kept.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.total_cmp(&b.0)));
        let (cw, chh) = (sc.view.width, sc.view.height);
        let half = cfg.roi_half_size;
        let side = 2 * half + 1;
        let mut out = FrameOut::default();
        for &(x, y, snr) in &kept {
            let (x2, y2) = self.to_ch2.apply(x, y);
            let win = |x: f64, y: f64| -> Option<(usize, usize)> {
                let (c, r) = (x.floor(), y.floor());
                let h = half as f64;
                (c - h >= 0.0 && r - h >= 0.0 && c + h < cw as f64 && r + h < chh as f64)
                    .then_some(((c - h) as usize, (r - h) as usize))
            };
            let (Some(o1), Some(o2)) = (win(x, y), win(x2, y2)) else {
                out.edge_skipped += 1;
                continue;
            };
            let r = fit_one(&mut self.jt, ch, sc, [o1, o2], &self.to_ch2, (x, y), side, cfg);
            let Some(mut s) = r else { continue };
            s.loc.frame = fi;
            s.loc.snr = snr;
            s.dye = assign_dye(&cfg.dyes, s.ratio, s.ratio_err);
            out.localizations += 1;
            out.by_status[s.loc.status.code() as usize] += 1;
            if s.loc.status.trusted() && s.loc.dof > 0 {
                out.chi2_per_dof.add(s.loc.chi2 / s.loc.dof as f64);
            }
            if s.loc.status.trusted() || cfg.keep_failed {
                out.rows.push(s);
            }
        }
        Ok(out)
    }
}

/// Localizes every frame of `src` with the joint two-channel fit on
/// `cfg.threads` workers (each frame on one worker, its own fork of the
/// source where the source has forks), passing each written localization
/// to `sink` in frame order: the output does not depend on the threads.
pub fn localize_split<S: FrameSource>(
    src: &mut S,
    sc: &SplitCamera,
    to_ch1: &Affine,
    cfg: &SplitConfig,
    mut sink: impl FnMut(&SplitLoc) -> Result<(), String>,
    mut progress: impl FnMut(usize, usize),
) -> Result<SplitSummary, PipelineError> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};
    use std::sync::Mutex;
    cfg.validate()?;
    let to_ch2 = to_ch1
        .inverse()
        .ok_or_else(|| PipelineError::Config("the registration's transform is singular".into()))?;
    let mut sum = SplitSummary {
        by_dye: vec![0; cfg.dyes.len() + 1],
        ..SplitSummary::default()
    };
    let total = src.len();
    let (fw, fh) = (src.width(), src.height());
    let threads = cfg.threads.clamp(1, total.max(1));
    let forks: Vec<Option<Box<dyn FrameSource>>> = (0..threads).map(|_| src.fork()).collect();
    let shared = Mutex::new(src);
    let (next, stop) = (AtomicUsize::new(0), AtomicBool::new(false));
    let (tx, rx) = crossbeam_channel::bounded::<(usize, Result<FrameOut, PipelineError>)>(4 * threads);
    let mut err: Option<PipelineError> = None;
    std::thread::scope(|s| {
        for mut fork in forks {
            let (tx, next, stop, shared, to_ch2) = (tx.clone(), &next, &stop, &shared, to_ch2);
            s.spawn(move || {
                let mut wk = Worker::new(sc, cfg, to_ch1, to_ch2, fw * fh);
                while !stop.load(Relaxed) {
                    let fi = next.fetch_add(1, Relaxed);
                    if fi >= total {
                        break;
                    }
                    let r = wk.frame(fi, fw, |buf| match fork.as_mut() {
                        Some(f) => f.read(fi, buf),
                        None => shared.lock().unwrap_or_else(|e| e.into_inner()).read(fi, buf),
                    });
                    if tx.send((fi, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Results in frame order; after an error the rest is drained, not written.
        let mut pending = std::collections::BTreeMap::new();
        let mut want = 0;
        for (fi, r) in rx.iter() {
            if err.is_none() && smlm_core::cancel::requested() {
                err = Some(PipelineError::Interrupted);
            }
            match r {
                Ok(out) => {
                    pending.insert(fi, out);
                }
                Err(e) => {
                    err.get_or_insert(e);
                }
            }
            if err.is_some() {
                stop.store(true, Relaxed);
                continue;
            }
            while let Some(out) = pending.remove(&want) {
                for row in &out.rows {
                    if let Err(e) = sink(row) {
                        err.get_or_insert(PipelineError::Sink(e));
                        stop.store(true, Relaxed);
                        break;
                    }
                    sum.written += 1;
                    if let Some(c) = sum.by_dye.get_mut(row.dye) {
                        *c += 1;
                    }
                }
                sum.localizations += out.localizations;
                sum.edge_skipped += out.edge_skipped;
                for (a, b) in sum.by_status.iter_mut().zip(out.by_status) {
                    *a += b;
                }
                sum.chi2_per_dof.merge(&out.chi2_per_dof);
                sum.frames += 1;
                want += 1;
                progress(want, total);
                if err.is_some() {
                    break;
                }
            }
        }
    });
    match err {
        Some(e) => Err(e),
        None => Ok(sum),
    }
}

/// The joint fit of one candidate at (x, y) (channel-1 px) on the ROIs at
/// `origins` (top-left pixels in channel 1 and 2).
#[allow(clippy::too_many_arguments)]
fn fit_one(
    jt: &mut Joint,
    ch: &[Channel; 2],
    sc: &SplitCamera,
    origins: [(usize, usize); 2],
    to_ch2: &Affine,
    (x, y): (f64, f64),
    side: usize,
    cfg: &SplitConfig,
) -> Option<SplitLoc> {
    let np = side * side;
    let cw = sc.view.width;
    let mut saturated = 0u32;
    let mut rn_sum = [0.0f64; 2];
    for k in 0..2 {
        let (c0, r0) = origins[k];
        let cam = &sc.cams[k];
        for r in 0..side {
            for c in 0..side {
                let i = (r0 + r) * cw + c0 + c;
                let j = k * np + r * side + c;
                jt.d[j] = ch[k].d[i];
                let sat = ch[k].raw[i] >= cam.saturation_adu;
                saturated += sat as u32;
                // Saturated pixels are censored as blemishes are (no weight).
                let var = if sat {
                    smlm_core::BLEMISH_VARIANCE_E2
                } else {
                    cam.var_e2[i]
                };
                jt.rn[j] = var;
                jt.w[j] = if sat { 1.0 / (var + 1.0) } else { 1.0 / ch[k].e2[i] };
                rn_sum[k] += var.min(1e4) as f64;
            }
        }
    }
    let (o1, o2) = (origins[0], origins[1]);
    // x₂ (channel-2 ROI) = A⁻¹·(x + c0₁, y + r0₁) + t⁻¹ − (c0₂, r0₂).
    let (ox, oy) = to_ch2.apply(o1.0 as f64, o1.1 as f64);
    jt.model.set_map(to_ch2.a, [ox - o2.0 as f64, oy - o2.1 as f64]);
    let roi = Roi {
        width: side,
        height: 2 * side,
        data: &jt.d,
        weight: &jt.w,
        rn_var_e2: &jt.rn,
    };
    let start = jt.model.start(&roi, x - o1.0 as f64, y - o1.1 as f64);
    let bx = PositionBox::roi(side, side);
    let o: FitOutput<7> = match cfg.estimator {
        EstimatorKind::Wls => fit_within::<_, Wls, 7>(&mut jt.model, &roi, start, &cfg.lm, bx),
        EstimatorKind::Mle => fit_within::<_, Mle, 7>(&mut jt.model, &roi, start, &cfg.lm, bx),
    };
    let t = o.theta;
    let status = match o.status {
        FitStatus::Converged if saturated > 0 => LocStatus::Saturated,
        FitStatus::Converged => LocStatus::Ok,
        FitStatus::AtBound => LocStatus::AtBound,
        FitStatus::MaxIterations => LocStatus::MaxIterations,
        FitStatus::Singular => LocStatus::Singular,
        FitStatus::LeftRoi => LocStatus::LeftRoi,
        FitStatus::BadStart => LocStatus::BadStart,
    };
    let failed = status >= LocStatus::MaxIterations;
    let err = |v: f64| if failed { f64::NAN } else { v };
    // The ratio's error from the (N₁, N₂) block of the covariance: the
    // Fisher information's inverse at the fit (the MLE's covariance; for
    // WLS scaled by its reduced χ² as its variances are).
    let scale = if o.var[2].is_finite() && o.crlb_var[2] > 0.0 {
        (o.var[2] / o.crlb_var[2]).max(1.0)
    } else {
        1.0
    };
    let cov = spd_inverse(&fisher(&mut jt.model, &roi, &t));
    let (v1, v2, c12) = match cov {
        Some(c) => (c[2][2] * scale, c[3][3] * scale, c[2][3] * scale),
        None => (f64::NAN, f64::NAN, f64::NAN),
    };
    let (ratio, rvar) = TwoColor::ratio(t[2], t[3], v1, v2, c12);
    let p = cfg.pixel_size_nm;
    let loc = Localization {
        frame: 0,
        x_nm: (o1.0 as f64 + t[0]) * p,
        y_nm: (o1.1 as f64 + t[1]) * p,
        z_nm: f64::NAN,
        unc_z_nm: f64::NAN,
        crlb_z_nm: f64::NAN,
        group_size: 1,
        sigma_nm: t[6] * p,
        photons: t[2] + t[3],
        background: t[4],
        bkgstd: (t[4].max(0.0) + rn_sum[0] / np as f64).sqrt(),
        unc_x_nm: err(o.var[0].sqrt() * p),
        unc_y_nm: err(o.var[1].sqrt() * p),
        crlb_x_nm: err(o.crlb_var[0].sqrt() * p),
        crlb_y_nm: err(o.crlb_var[1].sqrt() * p),
        unc_photons: err((v1 + v2 + 2.0 * c12).sqrt()),
        chi2: o.cost,
        dof: o.dof,
        iterations: o.iterations,
        status,
        saturated_px: saturated,
        snr: 0.0,
    };
    Some(SplitLoc {
        loc,
        photons: [t[2], t[3]],
        background: [t[4], t[5]],
        ratio,
        ratio_err: err(rvar.sqrt()),
        dye: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dyes_are_assigned_inside_their_windows() {
        let d = [0.3, 0.7];
        assert_eq!(assign_dye(&d, 0.31, 0.02), 1);
        assert_eq!(assign_dye(&d, 0.68, 0.02), 2);
        assert_eq!(assign_dye(&d, 0.05, 0.02), 1);
        // Near the boundary at 0.5, or too uncertain: ambiguous.
        assert_eq!(assign_dye(&d, 0.48, 0.02), 0);
        assert_eq!(assign_dye(&d, 0.3, 0.15), 0);
        assert_eq!(assign_dye(&d, f64::NAN, 0.01), 0);
        assert_eq!(assign_dye(&[], 0.3, 0.01), 0);
        assert_eq!(assign_dye(&[0.5], 0.9, 0.01), 1);
        assert_eq!(assign_dye(&[0.2, 0.5, 0.8], 0.52, 0.03), 2);
    }

    #[test]
    fn pairs_are_voted_and_matched() {
        let a: Vec<(f64, f64)> = (0..20)
            .map(|i| ((i * 7 % 19) as f64 * 6.0, (i * 11 % 17) as f64 * 7.0))
            .collect();
        let m = Affine::similarity(1.003, 0.004, [5.3, -7.8]);
        let inv = m.inverse().unwrap();
        let mut b: Vec<(f64, f64)> = a.iter().map(|&(x, y)| inv.apply(x, y)).collect();
        b.push((50.5, 50.5)); // a bead seen in channel 2 only
        let s = vote_shift(&a, &b).unwrap();
        assert!((s.0 - 5.3).abs() < 1.0 && (s.1 + 7.8).abs() < 1.0, "{s:?}");
        let p = mutual_pairs(&a, &b, |x, y| m.apply(x, y), 0.5);
        assert_eq!(p.len(), 20);
        assert!(p.iter().all(|&(i, j)| i == j));
    }
}
