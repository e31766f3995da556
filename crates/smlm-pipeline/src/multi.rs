//! Multi-emitter fitting (`--multi-emitter`): candidates closer than
//! [`LINK_SIGMA`]·σ whose fit ROIs overlap are fitted jointly, k integrated
//! Gaussians of the run's measured σ on one constant background
//! ([`MultiGauss2d`]), on the bounding box of their ROIs (pixels of the box
//! outside every member's ROI are censored: they carry no weight, as
//! blemishes). Then, as 3D-DAOSTORM's iterative peak finding (Babcock et
//! al., Opt. Nanoscopy 2012) and PYME's multi-emitter fit do, emitters are
//! added where the residual d − μ has a peak that the detector itself finds
//! significant (the same DoG, per-pixel noise ε² and SNR threshold as on
//! the frame), and an emitter whose neighbourhood still fits badly is tried
//! as two (a split along the residual's long axis: a pair closer than ~2σ
//! leaves no residual peak of its own), up to `max_emitters`.
//!
//! Once every fit of a frame is done, each group, each single fit whose ROI
//! overlaps another's and each poor single fit is fitted again with the
//! light of all other fits held fixed in its box ([`REFIT_PASSES`] passes,
//! as 3D-DAOSTORM iterates over all peaks): without that, a group cut from
//! a dense cluster pulls its emitters toward neighbours it does not model.
//! After the first pass the whole frame less every fit is searched by the
//! detector again (3D-DAOSTORM's residual loop): a dim spot beside bright
//! ones, whose DoG response the outer Gaussian took down, or an emitter a
//! unit lost becomes a candidate of its own unit, kept only if it lowers
//! the cost of the background alone by the emitter test's threshold.
//!
//! Model selection is a likelihood-ratio test: an emitter stays only if
//! taking it out raises the fit's cost (the weighted χ² for WLS, the
//! deviance for the MLE, both −2 ln L up to a constant) by at least
//! `keep_delta_cost`. Under "no emitter there" the rise is χ²-distributed
//! with 3 degrees of freedom (its x, y, N), so the default 16.27 is the
//! 99.9 % quantile: one spurious emitter in a thousand tested. Added and
//! split emitters pass the same test before they are accepted, and the
//! weakest emitter of the final fit is tested (and removed, and the next
//! weakest tested) until one pays for itself.
//!
//! A candidate whose ROI overlaps no other and whose single fit is good is
//! fitted exactly as without `--multi-emitter` (the batched path), so
//! isolated emitters keep their results and speed. A group larger than
//! `max_emitters` or than MAX_SIDE px is split greedily: the strongest
//! candidate left and its linked candidates, nearest first.

use crate::roi_store::{localization, RoiMeta, RoiStore};
use smlm_core::{LocStatus, Localization};
use smlm_detect::{Candidate, DetectConfig, DetectInput, Detector};
use smlm_fit::gauss2d::{MAX_SIDE, MIN_PHOTONS};
use smlm_fit::multi::{start_values, MAX_EMITTERS};
use smlm_fit::{fit_within, Estimator, FitOutput, FitStatus, LmConfig, MultiGauss2d, PositionBox, Roi};

/// The χ² distribution's 99.9 % quantile at 3 degrees of freedom.
pub const CHI2_3DOF_999: f64 = 16.266;

/// How many times every group is fitted again with its neighbours' light
/// held fixed (see `refit_groups` in the localizer).
pub const REFIT_PASSES: usize = 3;

/// The most passes: after [`REFIT_PASSES`], passes go on while the last
/// one resolved duplicates (their survivors refitted with the light the
/// losers held).
pub const MAX_REFIT_PASSES: usize = REFIT_PASSES + 3;

/// How far (px) beyond a group box's sides inside the frame an emitter of
/// a joint fit may lie (the model allows 1 px). With the frame's residual
/// searched too (16 movies of 64×64 px × 24 frames at 2/µm², seeds 42–57,
/// mean rms pull against each true emitter's bound given its neighbours):
/// 0.4 px 1.116, 0 px 1.143; on seeds 42–49 only, 0.8 px 1.145 and
/// −0.5 px (inside the box) 1.360.
pub const OUTSIDE_BOX_PX: f64 = 0.4;

/// The most candidates a group starts with: fewer than `max_emitters`, so
/// that emitters found in the residual can still be added; the rest of a
/// cluster goes to other groups, which see each other as fixed neighbours.
/// At 2/µm² (5 emitters a fit) 3 gave RMSE/CRLB 1.50, 4 1.51, 5 1.52, 2 1.78 (measured with
/// the other settings here).
pub const GROUP_CANDIDATES: usize = 3;

/// Emitters of one fit closer than this many σ are one too many (see
/// `bad_emitter`).
pub const MIN_SEPARATION_SIGMA: f64 = 0.5;

/// An emitter's neighbourhood is tried as two emitters when its cost
/// exceeds its pixel count by this many standard deviations (the
/// likelihood-ratio test then decides). At 2/µm²: 3 SD gave RMSE/CRLB
/// 1.27, 2 SD 1.23, 1.5 SD 1.19, 1 SD 1.18, any emitter (no threshold) 1.20.
pub const SPLIT_EXCESS_SD: f64 = 1.0;

/// How many of a fit's worst-fitting emitters are tried as two, worst first.
const SPLIT_TRIES: usize = 1;

/// Candidates closer than this many σ are fitted in one group; farther
/// ones whose ROIs overlap are each other's fixed neighbours (see
/// `refit_jointly` in the localizer). At 2 emitters/µm² (100 nm pixels,
/// σ = 0.98 px) 5σ gave RMSE/CRLB 1.78, against 3.0 for every overlapping
/// ROI in one group (groups then fill up and cannot add emitters).
pub const LINK_SIGMA: f64 = 5.0;

/// A single fit is fitted again with a residual search when its cost
/// (χ² or deviance, ≈ χ²(dof) for a good fit) exceeds dof by more than this
/// many standard deviations √(2·dof).
pub const SINGLE_COST_SD: f64 = 2.0;

/// Whether a single-emitter fit's row suggests a second emitter in its ROI
/// (see [`SINGLE_COST_SD`]): a poor fit, or one that failed to converge
/// inside its ROI or ended on a bound.
pub(crate) fn worth_a_second_look(l: &Localization) -> bool {
    match l.status {
        LocStatus::Ok | LocStatus::Saturated => {
            let dof = l.dof as f64;
            l.chi2 > dof + SINGLE_COST_SD * (2.0 * dof).sqrt()
        }
        LocStatus::AtBound | LocStatus::MaxIterations | LocStatus::LeftRoi => true,
        _ => false,
    }
}

/// Multi-emitter settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiEmitter {
    /// Most emitters in one joint fit (1 to [`MAX_EMITTERS`]). Default 8:
    /// at 2/µm² groups of 5 fill up (RMSE/CRLB 1.43 against 1.23 with 8).
    pub max_emitters: usize,
    /// An emitter is kept only if removing it raises the cost (χ² or
    /// deviance) by at least this much (see the module docs).
    pub keep_delta_cost: f64,
    /// An added emitter must also lower the cost by `keep_delta_cost` below
    /// that of the emitters it joins with their width free: set where the
    /// run's σ is not confirmed by the movie's measured width
    /// ([`crate::psf_width::confirm_width`]), as a PSF wider than σ looks
    /// like a ring of extra emitters (pairs 4 px apart at σ 16 % narrow: 1.10
    /// rows per emitter with the test, 2.6 without). Off where σ is the
    /// measured one: at the right width it merges some close pairs (RMSE
    /// +10 % at 2/µm²).
    pub test_width_error: bool,
}

impl Default for MultiEmitter {
    fn default() -> Self {
        MultiEmitter {
            max_emitters: 8,
            keep_delta_cost: CHI2_3DOF_999,
            test_width_error: false,
        }
    }
}

impl MultiEmitter {
    /// The largest fit ROI half size (px) whose greedy groups stay within
    /// MAX_SIDE: a seed's ROI and its neighbours' span 3(2h + 1) − 2 px.
    pub const MAX_ROI_HALF: usize = (MAX_SIDE - 1) / 6;

    pub fn validate(&self) -> Result<(), String> {
        if !(1..=MAX_EMITTERS).contains(&self.max_emitters) {
            return Err(format!(
                "the most emitters per fit must be 1 to {MAX_EMITTERS}, got {}",
                self.max_emitters
            ));
        }
        if !(self.keep_delta_cost >= 0.0 && self.keep_delta_cost.is_finite()) {
            return Err(format!(
                "the emitter test's threshold must be a finite cost ≥ 0, got {}",
                self.keep_delta_cost
            ));
        }
        Ok(())
    }
}

/// Where an emitter of a joint fit came from.
#[derive(Debug, Clone, Copy)]
enum Origin {
    /// Candidate `k` of the frame.
    Cand(usize),
    /// A peak of the residual (box coordinates in its candidate).
    Added(Candidate),
}

/// One joint fit's result, any k (θ: 3k emitter parameters, then b).
#[derive(Debug, Clone, Copy)]
struct Joint {
    k: usize,
    theta: [f64; 3 * MAX_EMITTERS + 1],
    var: [f64; 3 * MAX_EMITTERS + 1],
    crlb: [f64; 3 * MAX_EMITTERS + 1],
    cost: f64,
    dof: usize,
    iterations: u32,
    status: FitStatus,
}

/// `$body` with the const `$p` = 3k + 1 for k = `$k` in 1..=MAX_EMITTERS.
macro_rules! with_p {
    ($k:expr, $p:ident => $body:expr) => {
        match $k {
            1 => {
                const $p: usize = 4;
                $body
            }
            2 => {
                const $p: usize = 7;
                $body
            }
            3 => {
                const $p: usize = 10;
                $body
            }
            4 => {
                const $p: usize = 13;
                $body
            }
            5 => {
                const $p: usize = 16;
                $body
            }
            6 => {
                const $p: usize = 19;
                $body
            }
            7 => {
                const $p: usize = 22;
                $body
            }
            8 => {
                const $p: usize = 25;
                $body
            }
            k => unreachable!("{k} emitters in one fit"),
        }
    };
}

fn joint_fit<E: Estimator, const P: usize>(
    sigma: f64,
    roi: &Roi,
    start: &[f64],
    lm: &LmConfig,
    b: PositionBox,
) -> Joint {
    let mut m = MultiGauss2d::<P>::new(sigma);
    let mut s = [0.0; P];
    s.copy_from_slice(&start[..P]);
    let o: FitOutput<P> = fit_within::<_, E, P>(&mut m, roi, s, lm, b);
    let mut j = Joint {
        k: (P - 1) / 3,
        theta: [0.0; 3 * MAX_EMITTERS + 1],
        var: [f64::NAN; 3 * MAX_EMITTERS + 1],
        crlb: [f64::NAN; 3 * MAX_EMITTERS + 1],
        cost: o.cost,
        dof: o.dof,
        iterations: o.iterations,
        status: o.status,
    };
    j.theta[..P].copy_from_slice(&o.theta);
    j.var[..P].copy_from_slice(&o.var);
    j.crlb[..P].copy_from_slice(&o.crlb_var);
    j
}

fn render<const P: usize>(sigma: f64, theta: &[f64], w: usize, h: usize, out: &mut [f64]) {
    let mut m = MultiGauss2d::<P>::new(sigma);
    let mut t = [0.0; P];
    t.copy_from_slice(&theta[..P]);
    m.render(&t, w, h, out);
}

/// A worker's multi-emitter state: the PSF width, a detector for
/// residuals, and the buffers of one group's box (reused).
#[derive(Debug)]
pub(crate) struct MultiFitter {
    cfg: MultiEmitter,
    sigma_px: f64,
    detector: Detector,
    /// The box's data (e⁻), weights 1/ε² and σ²_RN (e⁻²); covered pixels.
    d: Vec<f32>,
    w: Vec<f32>,
    rn: Vec<f32>,
    covered: Vec<bool>,
    mu: Vec<f64>,
    resid: Vec<f32>,
    noise: Vec<f32>,
    peaks: Vec<Candidate>,
    /// The expected e⁻ of the neighbours in the box, and one neighbour's.
    others: Vec<f64>,
    one: Vec<f64>,
    /// The current box.
    bx: Bounds,
    /// What the neighbours' light added to the last box's cost (Σ o²/ε²).
    neighbour_chi2: f64,
}

/// The box of a group: origin and size (px, frame coordinates).
#[derive(Debug, Clone, Copy, Default)]
struct Bounds {
    c0: usize,
    r0: usize,
    w: usize,
    h: usize,
}

fn overlap(a: &RoiMeta, b: &RoiMeta) -> bool {
    a.c0 < b.c0 + b.w && b.c0 < a.c0 + a.w && a.r0 < b.r0 + b.h && b.r0 < a.r0 + a.h
}

fn bounds_of(metas: &[RoiMeta], members: &[usize]) -> Bounds {
    let c0 = members.iter().map(|&k| metas[k].c0).min().unwrap_or(0);
    let r0 = members.iter().map(|&k| metas[k].r0).min().unwrap_or(0);
    let c1 = members.iter().map(|&k| metas[k].c0 + metas[k].w).max().unwrap_or(0);
    let r1 = members.iter().map(|&k| metas[k].r0 + metas[k].h).max().unwrap_or(0);
    Bounds {
        c0,
        r0,
        w: c1 - c0,
        h: r1 - r0,
    }
}

/// The groups (two or more candidates each) of a frame's candidates linked
/// by overlapping ROIs and a distance under `link_px`, each at most `max` candidates in a box of at most
/// MAX_SIDE px a side (see the module docs); candidates in none are fitted alone.
pub(crate) fn groups(metas: &[RoiMeta], cands: &[Candidate], max: usize, link_px: f64) -> Vec<Vec<usize>> {
    let near = |i: usize, j: usize| {
        overlap(&metas[i], &metas[j]) && (cands[i].x_px - cands[j].x_px).hypot(cands[i].y_px - cands[j].y_px) < link_px
    };
    let n = metas.len();
    // Union–find over the overlap graph, pairs found by a sweep in rows.
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    overlapping_pairs(metas, |i, j| {
        if near(i, j) {
            let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
            parent[ri.max(rj)] = ri.min(rj);
        }
    });
    let mut comps: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for k in 0..n {
        let r = root(&mut parent, k);
        comps.entry(r).or_default().push(k);
    }
    let mut out = Vec::new();
    for (_, comp) in comps {
        if comp.len() < 2 || max < 2 {
            continue;
        }
        let b = bounds_of(metas, &comp);
        if comp.len() <= max && b.w <= MAX_SIDE && b.h <= MAX_SIDE {
            out.push(comp);
            continue;
        }
        // Greedy split: strongest seed first, its overlapping neighbours nearest first.
        let mut left = comp;
        left.sort_by(|&a, &b| cands[b].snr.total_cmp(&cands[a].snr).then(a.cmp(&b)));
        while let Some(&seed) = left.first() {
            let c = cands[seed];
            let mut near: Vec<usize> = left[1..].iter().copied().filter(|&j| near(seed, j)).collect();
            let d2 = |j: usize| (cands[j].x_px - c.x_px).powi(2) + (cands[j].y_px - c.y_px).powi(2);
            near.sort_by(|&a, &b| d2(a).total_cmp(&d2(b)).then(a.cmp(&b)));
            near.truncate(max - 1);
            let mut g = vec![seed];
            g.extend_from_slice(&near);
            left.retain(|k| !g.contains(k));
            if g.len() >= 2 {
                g.sort_unstable();
                out.push(g);
            }
        }
    }
    out
}

/// An emitter fitted outside a group: x, y (px, frame coordinates) and N (e⁻).
pub(crate) type Neighbour = (f64, f64, f64);

/// How far (px, in units of σ) from a box a neighbour's light is still
/// subtracted: beyond 4σ it is < 10⁻⁴ of its photons a pixel.
pub(crate) const NEIGHBOUR_REACH_SIGMA: f64 = 4.0;

/// A single fit whose ROI overlaps another's is refitted only if its
/// neighbours' light adds at least this much to its cost (Σ o²/ε²; under
/// 1 the fit moves by well under its error).
pub const NEIGHBOUR_MIN_CHI2: f64 = 1.0;

/// A refitted unit whose emitters moved less than this (px; photons by
/// this fraction) has not changed: its neighbours are not refitted for it.
pub const UNCHANGED_PX: f64 = 0.01;

/// The box (px: c0, r0, c1, r1) of a group's ROIs.
pub(crate) fn unit_box(metas: &[RoiMeta], members: &[usize]) -> [f64; 4] {
    let b = bounds_of(metas, members);
    [b.c0 as f64, b.r0 as f64, (b.c0 + b.w) as f64, (b.r0 + b.h) as f64]
}

/// Calls `f(i, j)` for every pair of ROIs that overlap (a sweep in rows).
fn overlapping_pairs(metas: &[RoiMeta], mut f: impl FnMut(usize, usize)) {
    let mut order: Vec<usize> = (0..metas.len()).collect();
    order.sort_by_key(|&k| metas[k].r0);
    for (a, &i) in order.iter().enumerate() {
        for &j in &order[a + 1..] {
            if metas[j].r0 >= metas[i].r0 + metas[i].h {
                break;
            }
            if overlap(&metas[i], &metas[j]) {
                f(i, j);
            }
        }
    }
}

/// Which candidates' ROIs overlap another candidate's ROI.
pub(crate) fn crowded(metas: &[RoiMeta]) -> Vec<bool> {
    let mut out = vec![false; metas.len()];
    overlapping_pairs(metas, |i, j| (out[i], out[j]) = (true, true));
    out
}

/// The fit ROI around (x, y) (px) of a `width`×`height` frame, for the
/// Fisher information: its origin (c0, r0) and an ROI of no data whose σ²_RN
/// (e⁻²) are `rn_at(i)` of frame pixel i (held in `rn`; `zero` holds zeros).
#[allow(clippy::too_many_arguments)]
pub(crate) fn noise_roi<'a>(
    width: usize,
    height: usize,
    rn_at: impl Fn(usize) -> f32,
    x: f64,
    y: f64,
    roi_half: usize,
    rn: &'a mut Vec<f32>,
    zero: &'a mut Vec<f32>,
) -> (usize, usize, Roi<'a>) {
    let (c, r) = (
        (x.floor().max(0.0) as usize).min(width - 1),
        (y.floor().max(0.0) as usize).min(height - 1),
    );
    let (c0, r0, c1, r1) = smlm_core::clipped_window(c, r, roi_half, width, height);
    rn.clear();
    for row in r0..r1 {
        rn.extend((row * width + c0..row * width + c1).map(&rn_at));
    }
    zero.clear();
    zero.resize(rn.len(), 0.0);
    let roi = Roi {
        width: c1 - c0,
        height: r1 - r0,
        data: zero,
        weight: zero,
        rn_var_e2: rn,
    };
    (c0, r0, roi)
}

/// Puts the bound of the emitters around it into the CRLB of every trusted
/// row of a frame with a trusted neighbour whose centre is within its ROI's
/// half size + 3σ: a unit fitted with its neighbours' light held fixed
/// reports the bound as if those were known, too small where their light
/// overlaps. Each such row gets the joint CRLB of it and those neighbours
/// (the [`MAX_EMITTERS`] nearest; σ the run's) at the fitted values over the
/// ROI around it, `rn_at(i)` the σ²_RN (e⁻², 10⁸ where censored) of frame
/// pixel i (with `bg_in_rn` it holds the known background too, and the
/// fitted constant is taken as 0 on top of it), as `eval::scene_crlb`
/// bounds it at the truth, where that is larger than the fit's own; its
/// uncertainty is scaled by the same factor. Rows without such a neighbour
/// are left as fitted (isolated emitters keep the single-emitter fit's
/// numbers).
#[allow(clippy::too_many_arguments)]
pub(crate) fn joint_bounds(
    locs: &mut [Localization],
    width: usize,
    height: usize,
    rn_at: impl Fn(usize) -> f32,
    bg_in_rn: bool,
    sigma_px: f64,
    roi_half: usize,
    pixel_size_nm: f64,
) {
    let p = pixel_size_nm;
    let reach = roi_half as f64 + 3.0 * sigma_px;
    let ems: Vec<(usize, f64, f64, f64)> = locs
        .iter()
        .enumerate()
        .filter(|(_, l)| l.status.trusted() && l.photons.is_finite() && l.x_nm.is_finite() && l.y_nm.is_finite())
        .map(|(i, l)| (i, l.x_nm / p, l.y_nm / p, l.photons))
        .collect();
    let (mut rn, mut zero, mut near) = (Vec::new(), Vec::new(), Vec::new());
    for &(i, x, y, _) in &ems {
        near.clear();
        near.extend(
            ems.iter()
                .filter(|e| e.0 != i && (e.1 - x).abs() <= reach && (e.2 - y).abs() <= reach)
                .map(|e| ((e.1 - x).hypot(e.2 - y), e.1, e.2, e.3)),
        );
        if near.is_empty() {
            continue;
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(MAX_EMITTERS - 1);
        let (c0, r0, roi) = noise_roi(width, height, &rn_at, x, y, roi_half, &mut rn, &mut zero);
        let l = &locs[i];
        let mut th = [0.0; 3 * MAX_EMITTERS + 1];
        (th[0], th[1], th[2]) = (x - c0 as f64, y - r0 as f64, l.photons);
        for (k, e) in near.iter().enumerate() {
            let j = 3 * (k + 1);
            (th[j], th[j + 1], th[j + 2]) = (e.1 - c0 as f64, e.2 - r0 as f64, e.3);
        }
        let k = near.len() + 1;
        th[3 * k] = if bg_in_rn { 0.0 } else { l.background.max(0.0) };
        let v = smlm_fit::multi::first_emitter_crlb(k, sigma_px, &roi, &th);
        let (cx, cy) = (v[0].sqrt() * p, v[1].sqrt() * p);
        if !(cx.is_finite() && cy.is_finite()) {
            continue;
        }
        // The fit's own bound assumed the neighbours known (and may have had
        // σ free); this one, σ known: the bound with both unknown is at
        // least either, so the larger is kept.
        let l = &mut locs[i];
        let raise = |unc: &mut f64, crlb: &mut f64, new: f64| {
            if !(new <= *crlb) {
                if *crlb > 0.0 && crlb.is_finite() {
                    *unc *= new / *crlb;
                }
                *crlb = new;
            }
        };
        raise(&mut l.unc_x_nm, &mut l.crlb_x_nm, cx);
        raise(&mut l.unc_y_nm, &mut l.crlb_y_nm, cy);
    }
}

/// A group's rows: its candidates' (by index) and the emitters added to it.
pub(crate) type GroupRows = (Vec<(usize, Localization)>, Vec<Localization>);

/// One emitter of a joint fit: x, y (px, box coordinates) and N (e⁻).
type Emitter = (f64, f64, f64);

/// A joint fit's emitters and their origins.
type Emitters = Vec<(Emitter, Origin)>;

impl MultiFitter {
    pub(crate) fn new(cfg: MultiEmitter, sigma_px: f64, threshold_snr: f64, psf_sigma_px: f64) -> Self {
        MultiFitter {
            cfg,
            sigma_px,
            detector: Detector::new(DetectConfig {
                psf_sigma_px,
                threshold_snr,
                min_distance_px: 1,
                ..DetectConfig::default()
            }),
            d: Vec::new(),
            w: Vec::new(),
            rn: Vec::new(),
            covered: Vec::new(),
            mu: Vec::new(),
            resid: Vec::new(),
            noise: Vec::new(),
            peaks: Vec::new(),
            others: Vec::new(),
            one: Vec::new(),
            bx: Bounds::default(),
            neighbour_chi2: 0.0,
        }
    }

    /// What the neighbours' light added to the cost of the last group
    /// fitted (Σ o²/ε² over its box).
    pub(crate) fn neighbour_chi2(&self) -> f64 {
        self.neighbour_chi2
    }

    /// The PSF width (px) the joint model fixes.
    pub(crate) fn sigma_px(&self) -> f64 {
        self.sigma_px
    }

    /// Sets the PSF width (px) the joint model fixes.
    pub(crate) fn set_sigma_px(&mut self, sigma_px: f64) {
        self.sigma_px = sigma_px;
    }

    fn roi(&self) -> Roi<'_> {
        Roi {
            width: self.bx.w,
            height: self.bx.h,
            data: &self.d,
            weight: &self.w,
            rn_var_e2: &self.rn,
        }
    }

    /// θ of `ems` on background `b`: x, y, N per emitter, then b (3k + 1 used).
    fn theta_of(ems: &Emitters, b: f64) -> [f64; 3 * MAX_EMITTERS + 1] {
        let mut s = [0.0; 3 * MAX_EMITTERS + 1];
        for (j, &((x, y, n), _)) in ems.iter().enumerate() {
            (s[3 * j], s[3 * j + 1], s[3 * j + 2]) = (x, y, n);
        }
        s[3 * ems.len()] = b;
        s
    }

    fn fit<E: Estimator>(&self, ems: &Emitters, b: f64, lm: &LmConfig, pb: PositionBox) -> Joint {
        let s = Self::theta_of(ems, b);
        with_p!(ems.len(), P => joint_fit::<E, P>(self.sigma_px, &self.roi(), &s, lm, pb))
    }

    /// The cost of `ems` with their width free: what an added emitter must
    /// beat as well as the fixed-width fit, so that it explains light and
    /// not a width error (a PSF wider than the run's σ looks like a ring of
    /// extra emitters). None if that fit fails (the fixed-width test alone
    /// then decides).
    fn free_width_cost<E: Estimator>(&self, ems: &Emitters, b: f64, lm: &LmConfig, pb: PositionBox) -> Option<f64> {
        let s = Self::theta_of(ems, b);
        smlm_fit::fit_free_width::<E>(&self.roi(), &s[..3 * ems.len() + 1], self.sigma_px, lm, pb)
            .filter(|f| matches!(f.status, FitStatus::Converged | FitStatus::AtBound))
            .map(|f| f.cost)
    }

    /// The emitter of `f` that makes it untrustworthy: photons at their
    /// floor, a position outside the box `pb`, or closer than
    /// [`MIN_SEPARATION_SIGMA`]·σ to a brighter emitter (two stacked
    /// emitters share their photons in any ratio: their positions are not
    /// determined, and their CRLB runs to 10⁵ nm); None if there is none.
    fn bad_emitter(sigma_px: f64, covered: &[bool], bx: Bounds, f: &Joint, pb: &PositionBox) -> Option<usize> {
        let at = |j: usize| (f.theta[3 * j], f.theta[3 * j + 1], f.theta[3 * j + 2]);
        let min_d = MIN_SEPARATION_SIGMA * sigma_px;
        // The box pixel under (x, y) (the nearest one outside the box).
        let seen = |x: f64, y: f64| {
            let col = (x.max(0.0) as usize).min(bx.w - 1);
            let row = (y.max(0.0) as usize).min(bx.h - 1);
            covered[row * bx.w + col]
        };
        (0..f.k).find(|&j| {
            let (x, y, n) = at(j);
            let stacked = (0..f.k).any(|i| {
                let (xi, yi, ni) = at(i);
                i != j && (ni > n || (ni == n && i < j)) && (x - xi).hypot(y - yi) < min_d
            });
            stacked
                || n <= MIN_PHOTONS * (1.0 + 1e-9)
                || !(x >= pb.x0 && x <= pb.x1 && y >= pb.y0 && y <= pb.y1)
                || !seen(x, y)
        })
    }

    /// `ems` at the parameters of fit `f` (same order).
    fn update(ems: &mut Emitters, f: &Joint) {
        for (j, e) in ems.iter_mut().enumerate() {
            e.0 = (f.theta[3 * j], f.theta[3 * j + 1], f.theta[3 * j + 2]);
        }
    }

    /// Fits `ems` from their current values, dropping emitters that end
    /// on a bound or outside the box (and, while more than one is left,
    /// the weakest of a fit that failed) and refitting.
    fn fit_clean<E: Estimator>(&self, ems: &mut Emitters, b: f64, lm: &LmConfig, pb: PositionBox) -> Joint {
        loop {
            let f = self.fit::<E>(ems, b, lm, pb);
            if ems.len() == 1 {
                return f;
            }
            let drop = match f.status {
                FitStatus::Converged | FitStatus::AtBound | FitStatus::LeftRoi => {
                    Self::bad_emitter(self.sigma_px, &self.covered, self.bx, &f, &pb)
                }
                _ => (0..f.k).min_by(|&a, &c| ems[a].0 .2.total_cmp(&ems[c].0 .2)),
            };
            match drop {
                Some(j) => {
                    if f.status == FitStatus::Converged
                        || f.status == FitStatus::AtBound
                        || f.status == FitStatus::LeftRoi
                    {
                        Self::update(ems, &f);
                    }
                    ems.remove(j);
                }
                None => return f,
            }
        }
    }

    /// The most significant peak of the residual d − μ of fit `f` at least
    /// 1 px from every emitter: (x, y) px in the box and its SNR.
    fn residual_peak(&mut self, f: &Joint) -> Option<Candidate> {
        let (w, h) = (self.bx.w, self.bx.h);
        self.mu.resize(w * h, 0.0);
        with_p!(f.k, P => render::<P>(self.sigma_px, &f.theta, w, h, &mut self.mu));
        self.resid.clear();
        self.noise.clear();
        let mut fill = Vec::with_capacity(w * h);
        for i in 0..w * h {
            if self.covered[i] {
                fill.push(1.0 / self.w[i]);
            }
        }
        if fill.is_empty() {
            return None;
        }
        let m = fill.len() / 2;
        let fill_e2 = *fill.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1;
        let mut min_e2 = f32::INFINITY;
        for i in 0..w * h {
            let (r, e2) = if self.covered[i] {
                ((self.d[i] as f64 - self.mu[i]) as f32, 1.0 / self.w[i])
            } else {
                (0.0, fill_e2)
            };
            min_e2 = min_e2.min(e2);
            self.resid.push(r);
            self.noise.push(e2);
        }
        self.peaks.clear();
        let input = DetectInput::without_blemishes(w, h, &self.resid, &self.noise, fill_e2, min_e2);
        self.detector.detect(&input, &mut self.peaks);
        let far = |c: &Candidate| (0..f.k).all(|j| (c.x_px - f.theta[3 * j]).hypot(c.y_px - f.theta[3 * j + 1]) >= 1.0);
        self.peaks
            .iter()
            .filter(|c| self.covered[c.row * w + c.col] && far(c))
            .max_by(|a, b| a.snr.total_cmp(&b.snr))
            .copied()
    }

    /// The emitter of fit `f` whose neighbourhood (pixels within 3σ) fits
    /// worst, if its cost exceeds the pixel count by more than
    /// [`SPLIT_EXCESS_SD`] standard deviations √(2n): the one that may be
    /// two emitters fitted as one. Returns it and the start of its split:
    /// two emitters of half its photons at ±a along the axis where the
    /// residual's second moment is largest. A pair s apart along u fitted
    /// by one PSF of fixed σ leaves N·s²/4 of second moment along u (the
    /// data's N(σ² + s²/4) less the model's Nσ²), so a = s/2 =
    /// √((λ_max − λ_min)/N), kept within [0.3σ, 1.5σ].
    fn split_starts<E: Estimator>(&mut self, f: &Joint) -> Vec<(usize, [Emitter; 2])> {
        let (w, h) = (self.bx.w, self.bx.h);
        self.mu.resize(w * h, 0.0);
        with_p!(f.k, P => render::<P>(self.sigma_px, &f.theta, w, h, &mut self.mu));
        let mut bad: Vec<(f64, usize)> = Vec::new();
        for j in 0..f.k {
            let (x, y) = (f.theta[3 * j], f.theta[3 * j + 1]);
            let (mut cost, mut n) = (0.0, 0usize);
            self.near_pixels(x, y, |i, _, _| {
                let px = E::pixel(self.d[i] as f64, self.mu[i], self.w[i] as f64, self.rn[i] as f64);
                cost += px.map_or(0.0, |p| p.0);
                n += 1;
            });
            if n == 0 {
                continue;
            }
            let z = (cost - n as f64) / (2.0 * n as f64).sqrt();
            if z > SPLIT_EXCESS_SD {
                bad.push((z, j));
            }
        }
        bad.sort_by(|a, b| b.0.total_cmp(&a.0));
        bad.truncate(SPLIT_TRIES);
        let mut out = Vec::new();
        for &(_, j) in &bad {
            let [a, b] = self.split_of(f, j);
            out.push((j, [a, b]));
        }
        out
    }

    /// Calls `f(i, dx, dy)` for every covered box pixel within 3σ of (x, y)
    /// (px, box coordinates): its index and offset from (x, y).
    fn near_pixels(&self, x: f64, y: f64, mut f: impl FnMut(usize, f64, f64)) {
        let (w, h) = (self.bx.w, self.bx.h);
        let r = 3.0 * self.sigma_px;
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                let (dx, dy) = (col as f64 + 0.5 - x, row as f64 + 0.5 - y);
                if self.covered[i] && dx * dx + dy * dy <= r * r {
                    f(i, dx, dy);
                }
            }
        }
    }

    /// The split start of emitter `j` of `f` (see [`Self::split_starts`]); `mu` is `f` rendered.
    fn split_of(&self, f: &Joint, j: usize) -> [Emitter; 2] {
        let (x, y, n) = (f.theta[3 * j], f.theta[3 * j + 1], f.theta[3 * j + 2]);
        let (mut mxx, mut mxy, mut myy) = (0.0, 0.0, 0.0);
        self.near_pixels(x, y, |i, dx, dy| {
            let res = self.d[i] as f64 - self.mu[i];
            (mxx, mxy, myy) = (mxx + res * dx * dx, mxy + res * dx * dy, myy + res * dy * dy);
        });
        // The symmetric 2×2 moment's eigen-decomposition.
        let (tr, det) = (mxx + myy, mxx * myy - mxy * mxy);
        let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
        let (l1, l2) = (tr / 2.0 + disc, tr / 2.0 - disc);
        let angle = 0.5 * (2.0 * mxy).atan2(mxx - myy);
        let a = ((l1 - l2).max(0.0) / n.max(1.0))
            .sqrt()
            .clamp(0.3 * self.sigma_px, 1.5 * self.sigma_px);
        let (ux, uy) = (a * angle.cos(), a * angle.sin());
        [(x + ux, y + uy, n / 2.0), (x - ux, y - uy, n / 2.0)]
    }

    /// Takes the light of emitters fitted outside the group out of the box
    /// (they are held fixed, as 3D-DAOSTORM holds every peak's neighbours):
    /// with their expected e⁻ o, the data become d − o and the read-noise
    /// variance σ²_RN + o, so that the WLS residual is d − o − μ and the
    /// MLE's shifted Poisson compares d + σ²_RN with μ + o + σ²_RN, exactly
    /// the model with the neighbours in it; the weights 1/ε² stay those of
    /// the data (eq. 9), and the CRLB counts the neighbours' photons as
    /// noise.
    ///
    /// Returns Σ o²/ε² over the box: how much the neighbours would add to
    /// the cost if they were ignored.
    fn subtract(&mut self, neighbours: &[Neighbour]) -> f64 {
        let (w, h) = (self.bx.w, self.bx.h);
        let reach = NEIGHBOUR_REACH_SIGMA * self.sigma_px + 1.0;
        let (c0, r0) = (self.bx.c0 as f64, self.bx.r0 as f64);
        self.others.clear();
        self.others.resize(w * h, 0.0);
        self.one.resize(w * h, 0.0);
        let mut any = false;
        for &(x, y, n) in neighbours {
            let (x, y) = (x - c0, y - r0);
            let near = x > -reach && x < w as f64 + reach && y > -reach && y < h as f64 + reach;
            if !(near && n > 0.0 && n.is_finite()) {
                continue;
            }
            render::<4>(self.sigma_px, &[x, y, n, 0.0], w, h, &mut self.one);
            for (o, v) in self.others.iter_mut().zip(&self.one) {
                *o += v;
            }
            any = true;
        }
        if !any {
            return 0.0;
        }
        let mut chi2 = 0.0;
        for i in 0..w * h {
            if self.covered[i] {
                let o = self.others[i];
                chi2 += o * o * self.w[i] as f64;
                self.d[i] -= o as f32;
                self.rn[i] += o as f32;
            }
        }
        chi2
    }

    /// The frame's residual: `d` (e⁻, `w`×`h` px) less the expected e⁻ of
    /// every emitter in `ems` (x, y px in the frame, N e⁻), each rendered
    /// within [`NEIGHBOUR_REACH_SIGMA`]·σ of its centre, into `out`.
    pub(crate) fn residual_of(&mut self, w: usize, h: usize, d: &[f32], ems: &[Neighbour], out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(&d[..w * h]);
        let reach = (NEIGHBOUR_REACH_SIGMA * self.sigma_px).ceil() as isize + 1;
        for &(x, y, n) in ems {
            if !(x.is_finite() && y.is_finite() && n.is_finite() && n > 0.0) {
                continue;
            }
            let (cx, cy) = (x.floor() as isize, y.floor() as isize);
            let c0 = (cx - reach).clamp(0, w as isize) as usize;
            let c1 = (cx + reach + 1).clamp(0, w as isize) as usize;
            let r0 = (cy - reach).clamp(0, h as isize) as usize;
            let r1 = (cy + reach + 1).clamp(0, h as isize) as usize;
            if c1 <= c0 || r1 <= r0 {
                continue;
            }
            let (ww, hh) = (c1 - c0, r1 - r0);
            self.one.resize(ww * hh, 0.0);
            render::<4>(
                self.sigma_px,
                &[x - c0 as f64, y - r0 as f64, n, 0.0],
                ww,
                hh,
                &mut self.one,
            );
            for r in 0..hh {
                let row = &mut out[(r0 + r) * w + c0..(r0 + r) * w + c1];
                for (o, v) in row.iter_mut().zip(&self.one[r * ww..(r + 1) * ww]) {
                    *o -= *v as f32;
                }
            }
        }
    }

    /// The cost (χ² or deviance) of the current box with no emitter: a
    /// constant background b alone, at its best value (a golden-section
    /// search over the data's range).
    fn background_cost<E: Estimator>(&self) -> f64 {
        let cost = |b: f64| -> f64 {
            let mut c = 0.0;
            for i in 0..self.d.len() {
                if self.covered[i] {
                    let px = E::pixel(self.d[i] as f64, b, self.w[i] as f64, self.rn[i] as f64);
                    c += px.map_or(f64::INFINITY, |p| p.0);
                }
            }
            c
        };
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..self.d.len() {
            if self.covered[i] {
                lo = lo.min(self.d[i] as f64);
                hi = hi.max(self.d[i] as f64);
            }
        }
        if !(lo <= hi) {
            return f64::INFINITY;
        }
        let (mut a, mut b) = (lo.max(1e-3), hi.max(1e-3) + 1.0);
        let g = (5f64.sqrt() - 1.0) / 2.0;
        let (mut x1, mut x2) = (b - g * (b - a), a + g * (b - a));
        let (mut f1, mut f2) = (cost(x1), cost(x2));
        for _ in 0..60 {
            if f1 <= f2 {
                (b, x2, f2) = (x2, x1, f1);
                x1 = b - g * (b - a);
                f1 = cost(x1);
            } else {
                (a, x1, f1) = (x1, x2, f2);
                x2 = a + g * (b - a);
                f2 = cost(x2);
            }
        }
        f1.min(f2)
    }

    /// Fits one group of candidates (indices into `cands`, ROIs in `store`)
    /// jointly (see the module docs), with the light of `neighbours` (fits
    /// outside the group) taken out of its box. Returns the rows of its candidates
    /// (by index; a candidate whose emitter did not pay for itself gets
    /// status 7 duplicate) and the rows of emitters added from the residual
    /// (`starts`: rows of emitters added to it before, fitted from there);
    /// None, without fitting, if the neighbours' light adds less than
    /// `min_neighbour_chi2` to the box's cost (Σ o²/ε²). With
    /// `alone_must_pay` a lone emitter, too, must lower the cost of the
    /// background alone by `keep_delta_cost` (a candidate from the frame's
    /// residual rather than the detector).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn fit_group<E: Estimator>(
        &mut self,
        frame: usize,
        group: &[usize],
        cands: &[Candidate],
        store: &RoiStore,
        neighbours: &[Neighbour],
        starts: &[Localization],
        min_neighbour_chi2: f64,
        alone_must_pay: bool,
        lm: &LmConfig,
        pixel_size_nm: f64,
    ) -> Option<GroupRows> {
        let bx = bounds_of(&store.meta, group);
        self.bx = bx;
        let n = bx.w * bx.h;
        let censored = 1.0 / smlm_core::BLEMISH_VARIANCE_E2;
        self.d.clear();
        self.d.resize(n, 0.0);
        self.w.clear();
        self.w.resize(n, censored);
        self.rn.clear();
        self.rn.resize(n, smlm_core::BLEMISH_VARIANCE_E2);
        self.covered.clear();
        self.covered.resize(n, false);
        let mut meta = RoiMeta {
            c0: bx.c0,
            r0: bx.r0,
            w: bx.w,
            h: bx.h,
            ..RoiMeta::default()
        };
        let (mut rn_sum, mut rn_w) = (0.0, 0.0);
        for &k in group {
            let m = store.meta[k];
            let roi = store.roi(k);
            for r in 0..m.h {
                for c in 0..m.w {
                    let (i, j) = ((m.r0 + r - bx.r0) * bx.w + m.c0 + c - bx.c0, r * m.w + c);
                    self.d[i] = roi.data[j];
                    self.w[i] = roi.weight[j];
                    self.rn[i] = roi.rn_var_e2[j];
                    self.covered[i] = true;
                }
            }
            for s in 0..4 {
                meta.clipped[s] |= m.clipped[s];
            }
            meta.saturated = meta.saturated.max(m.saturated);
            let a = (m.w * m.h) as f64;
            rn_sum += m.rn_mean * a;
            rn_w += a;
        }
        meta.rn_mean = if rn_w > 0.0 { rn_sum / rn_w } else { 0.0 };
        self.neighbour_chi2 = self.subtract(neighbours);
        if self.neighbour_chi2 < min_neighbour_chi2 {
            return None;
        }
        // Emitters may sit up to OUTSIDE_BOX_PX beyond the box's inner
        // sides: one just outside it (not detected, its light in the box's
        // edge pixels) is found from the residual and fitted from the
        // pixels there are, its CRLB from those pixels.
        let pb = {
            let mut b = meta.bounds();
            let e = |clipped: bool| if clipped { 0.0 } else { OUTSIDE_BOX_PX };
            b.x0 -= e(meta.clipped[0]);
            b.x1 += e(meta.clipped[1]);
            b.y0 -= e(meta.clipped[2]);
            b.y1 += e(meta.clipped[3]);
            b
        };
        // The candidates, then the emitters an earlier pass added here
        // (brightest first, as many as fit).
        let mut pos: Vec<(f64, f64)> = group
            .iter()
            .map(|&k| (cands[k].x_px - bx.c0 as f64, cands[k].y_px - bx.r0 as f64))
            .collect();
        let mut prior: Vec<&Localization> = starts.iter().collect();
        prior.sort_by(|a, b| b.photons.total_cmp(&a.photons));
        prior.truncate(self.cfg.max_emitters.saturating_sub(group.len()));
        let (c0, r0) = (bx.c0 as f64, bx.r0 as f64);
        pos.extend(
            prior
                .iter()
                .map(|l| (l.x_nm / pixel_size_nm - c0, l.y_nm / pixel_size_nm - r0)),
        );
        let mut s = [0.0; 3 * MAX_EMITTERS + 1];
        start_values(&self.roi(), self.sigma_px, &pos, &mut s);
        let mut ems: Emitters = group
            .iter()
            .enumerate()
            .map(|(j, &k)| ((s[3 * j], s[3 * j + 1], s[3 * j + 2]), Origin::Cand(k)))
            .collect();
        for (i, l) in prior.iter().enumerate() {
            let j = group.len() + i;
            let (x, y) = (s[3 * j], s[3 * j + 1]);
            let c = Candidate {
                row: (y.max(0.0) as usize).min(bx.h - 1),
                col: (x.max(0.0) as usize).min(bx.w - 1),
                x_px: x,
                y_px: y,
                snr: l.snr,
            };
            ems.push(((x, y, s[3 * j + 2]), Origin::Added(c)));
        }
        let b0 = s[3 * pos.len()];
        let (sigma, covered, bx) = (self.sigma_px, self.covered.clone(), self.bx);
        let usable =
            |f: &Joint| f.status == FitStatus::Converged && Self::bad_emitter(sigma, &covered, bx, f, &pb).is_none();
        let mut cur = self.fit_clean::<E>(&mut ems, b0, lm, pb);
        Self::update(&mut ems, &cur);
        let thr = self.cfg.keep_delta_cost;
        // Where the run's σ is not confirmed, an added emitter must lower
        // the cost by `thr` below the current emitters' with their width
        // free, too.
        let beats_free_width = |me: &Self, ems: &Emitters, cur: &Joint, cost: f64| {
            !me.cfg.test_width_error
                || me
                    .free_width_cost::<E>(ems, cur.theta[3 * cur.k], lm, pb)
                    .is_none_or(|free| free - cost >= thr)
        };
        // Emitters added where the residual has a significant peak.
        while usable(&cur) && ems.len() < self.cfg.max_emitters {
            let Some(peak) = self.residual_peak(&cur) else { break };
            let n0 =
                (self.resid[peak.row * bx.w + peak.col] as f64 * 2.0 * std::f64::consts::PI * self.sigma_px.powi(2))
                    .max(10.0);
            let mut trial = ems.clone();
            trial.push(((peak.x_px, peak.y_px, n0), Origin::Added(peak)));
            let f = self.fit::<E>(&trial, cur.theta[3 * cur.k], lm, pb);
            if usable(&f) && cur.cost - f.cost >= thr && beats_free_width(self, &ems, &cur, f.cost) {
                Self::update(&mut trial, &f);
                (ems, cur) = (trial, f);
            } else {
                break;
            }
        }
        // An emitter whose neighbourhood fits badly may be two: split it.
        'split: while usable(&cur) && ems.len() < self.cfg.max_emitters {
            for (j, [a, b2]) in self.split_starts::<E>(&cur) {
                let snr = match ems[j].1 {
                    Origin::Cand(i) => cands[i].snr,
                    Origin::Added(p) => p.snr,
                };
                let mut trial = ems.clone();
                trial[j].0 = a;
                let (col, row) = (
                    (b2.0.max(0.0) as usize).min(bx.w - 1),
                    (b2.1.max(0.0) as usize).min(bx.h - 1),
                );
                let c = Candidate {
                    row,
                    col,
                    x_px: b2.0,
                    y_px: b2.1,
                    snr,
                };
                trial.push((b2, Origin::Added(c)));
                let f = self.fit::<E>(&trial, cur.theta[3 * cur.k], lm, pb);
                if usable(&f) && cur.cost - f.cost >= thr && beats_free_width(self, &ems, &cur, f.cost) {
                    Self::update(&mut trial, &f);
                    (ems, cur) = (trial, f);
                    continue 'split;
                }
            }
            break;
        }
        // The weakest emitter must pay for itself (the likelihood-ratio test).
        while usable(&cur) && ems.len() > 1 {
            let j = (0..ems.len())
                .min_by(|&a, &c| ems[a].0 .2.total_cmp(&ems[c].0 .2))
                .unwrap_or(0);
            let mut trial = ems.clone();
            trial.remove(j);
            let f = self.fit::<E>(&trial, cur.theta[3 * cur.k], lm, pb);
            if usable(&f) && f.cost - cur.cost < self.cfg.keep_delta_cost {
                Self::update(&mut trial, &f);
                (ems, cur) = (trial, f);
            } else {
                break;
            }
        }
        if alone_must_pay
            && ems.len() == 1
            && !(usable(&cur) && self.background_cost::<E>() - cur.cost >= self.cfg.keep_delta_cost)
        {
            ems.clear();
        }
        // Rows: one per emitter, from the joint model; left-out candidates duplicates.
        let k = cur.k as u32;
        let b = cur.theta[3 * cur.k];
        let (vb, cb) = (cur.var[3 * cur.k], cur.crlb[3 * cur.k]);
        let (mut rows, mut extra) = (Vec::new(), Vec::new());
        for (j, &(_, origin)) in ems.iter().enumerate() {
            let e = |v: &[f64]| [v[3 * j], v[3 * j + 1], v[3 * j + 2]];
            let (t, v, c) = (e(&cur.theta), e(&cur.var), e(&cur.crlb));
            let o = FitOutput::<5> {
                theta: [t[0], t[1], t[2], b, self.sigma_px],
                var: [v[0], v[1], v[2], vb, 0.0],
                crlb_var: [c[0], c[1], c[2], cb, 0.0],
                cost: cur.cost,
                dof: cur.dof,
                iterations: cur.iterations,
                status: cur.status,
            };
            let cand = match origin {
                Origin::Cand(i) => cands[i],
                Origin::Added(p) => Candidate {
                    row: p.row + bx.r0,
                    col: p.col + bx.c0,
                    x_px: p.x_px + bx.c0 as f64,
                    y_px: p.y_px + bx.r0 as f64,
                    snr: p.snr,
                },
            };
            let mut l = localization(pixel_size_nm, frame, &cand, &meta, &o, b);
            l.group_size = k;
            match origin {
                Origin::Cand(i) => rows.push((i, l)),
                Origin::Added(_) => extra.push(l),
            }
        }
        for &i in group {
            if !rows.iter().any(|r| r.0 == i) {
                let c = cands[i];
                let nan = f64::NAN;
                rows.push((
                    i,
                    Localization {
                        frame,
                        x_nm: c.x_px * pixel_size_nm,
                        y_nm: c.y_px * pixel_size_nm,
                        z_nm: nan,
                        unc_z_nm: nan,
                        crlb_z_nm: nan,
                        sigma_nm: self.sigma_px * pixel_size_nm,
                        photons: nan,
                        background: b,
                        bkgstd: nan,
                        unc_x_nm: nan,
                        unc_y_nm: nan,
                        crlb_x_nm: nan,
                        crlb_y_nm: nan,
                        unc_photons: nan,
                        chi2: cur.cost,
                        dof: cur.dof,
                        iterations: cur.iterations,
                        status: LocStatus::Duplicate,
                        saturated_px: meta.saturated,
                        snr: c.snr,
                        group_size: k,
                    },
                ));
            }
        }
        Some((rows, extra))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(x_px: f64, y_px: f64, photons: f64, crlb_nm: f64) -> Localization {
        Localization {
            x_nm: x_px * 100.0,
            y_nm: y_px * 100.0,
            photons,
            background: 10.0,
            crlb_x_nm: crlb_nm,
            crlb_y_nm: crlb_nm,
            unc_x_nm: 2.0 * crlb_nm,
            unc_y_nm: 2.0 * crlb_nm,
            status: LocStatus::Ok,
            ..Localization::default()
        }
    }

    #[test]
    fn a_neighbours_light_raises_the_bound_and_an_isolated_row_keeps_its_own() {
        let (w, h, s, half) = (40, 40, 1.0, 3);
        let rn = |_: usize| 2.0f32;
        // A pair 1.5σ apart whose fits reported tiny bounds, and a far one.
        let mut locs = vec![
            row(10.3, 10.4, 2000.0, 0.1),
            row(11.8, 10.4, 2000.0, 0.1),
            row(30.5, 30.5, 2000.0, 0.1),
        ];
        joint_bounds(&mut locs, w, h, rn, false, s, half, 100.0);
        // The bound of the first given the second, over the first's ROI.
        let (c0, r0) = (7.0, 7.0);
        let (zero, rnv) = (vec![0.0f32; 49], vec![2.0f32; 49]);
        let roi = Roi {
            width: 7,
            height: 7,
            data: &zero,
            weight: &zero,
            rn_var_e2: &rnv,
        };
        let th = [10.3 - c0, 10.4 - r0, 2000.0, 11.8 - c0, 10.4 - r0, 2000.0, 10.0];
        let v = smlm_fit::multi::first_emitter_crlb(2, s, &roi, &th);
        let want = v[0].sqrt() * 100.0;
        assert!(
            (locs[0].crlb_x_nm - want).abs() < 1e-9 * want,
            "{} vs {want}",
            locs[0].crlb_x_nm
        );
        // The uncertainty scaled with it; the pair's bound exceeds one alone.
        assert!((locs[0].unc_x_nm - 2.0 * want).abs() < 1e-9 * want);
        let alone = smlm_fit::multi::first_emitter_crlb(1, s, &roi, &[th[0], th[1], 2000.0, 10.0]);
        assert!(v[0] > alone[0]);
        assert_eq!(locs[2].crlb_x_nm, 0.1);
        // A bound the fit reported above the joint one stays.
        let mut big = vec![row(10.3, 10.4, 2000.0, 1e3), row(11.8, 10.4, 2000.0, 1e3)];
        joint_bounds(&mut big, w, h, rn, false, s, half, 100.0);
        assert_eq!(big[0].crlb_x_nm, 1e3);
    }
}
