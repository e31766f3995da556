//! The PSF's width where spots are not isolated: each trusted spot with
//! neighbours near enough for their light to reach its ROI is fitted again
//! together with them, k Gaussians sharing one free σ
//! ([`MultiGauss2dSigma`]), so the width is the PSF's own and not the
//! PSF's plus its neighbours' light (issue 22 §2: single fits of pairs 4 px
//! apart measured σ 16 % narrow, of 2 emitters/µm² 12 % wide). Neighbours
//! that were never detected (two emitters closer than ~2σ seen as one)
//! still widen some fits; the caller takes the peak of the widths, not
//! their mean, as it does for isolated spots.

use smlm_core::{CameraRoi, LocStatus, Localization};
use smlm_fit::multi::start_values;
use smlm_fit::{fit_free_width, FitStatus, LmConfig, PositionBox, Roi, Wls};

use crate::LocalizeConfig;

/// The most emitters one width fit holds: a spot with more neighbours in
/// its window is left out (its fit would be slow and its σ the least sure).
pub const MAX_EMITTERS: usize = 8;

/// A neighbour is modelled when it lies within this many σ of the window:
/// its light then reaches the window (e^{-1.5²/2} = 32 % of its peak at the
/// window's edge); beyond, less than 1 %, ignored.
const NEIGHBOUR_REACH_SIGMA: f64 = 2.0;

/// One frame, corrected (eq. 3) with its noise (eq. 9).
pub struct CorrectedFrame<'a> {
    pub width: usize,
    pub height: usize,
    /// d (e⁻).
    pub data_e: &'a [f32],
    /// ε² (e⁻²).
    pub noise_e2: &'a [f32],
    pub cam: &'a CameraRoi,
}

/// One spot's width fit: σ (px), reduced χ² and its degrees of freedom
/// (what [`smlm_core::stats::noise_scale`] reads).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WidthSample {
    pub sigma_px: f64,
    pub red_chi2: f64,
    pub dof: usize,
}

/// Scratch for the windows of one measurement (allocated once).
#[derive(Default)]
pub struct Windows {
    d: Vec<f32>,
    wt: Vec<f32>,
    rn: Vec<f32>,
}

/// σ (px) of the joint fits of the spots in `locs` (one frame's rows) that
/// have neighbours (`is_isolated` says which do not: they are measured
/// alone), each window the spot's ROI (`c.roi_half_size` around its pixel,
/// inside the frame), reduced χ² within 3 robust deviations of the frame's
/// median (a fit missing an emitter fits worse than its peers).
pub fn joint_sigmas(
    locs: &[Localization],
    is_isolated: impl Fn(&Localization) -> bool,
    frame: &CorrectedFrame,
    c: &LocalizeConfig,
    scratch: &mut Windows,
) -> Vec<WidthSample> {
    let p = c.pixel_size_nm;
    let s0 = c.psf_sigma_px();
    let half = c.roi_half_size as isize;
    let (w, h) = (frame.width as isize, frame.height as isize);
    let pts: Vec<(f64, f64)> = locs
        .iter()
        .filter(|l| l.status != LocStatus::Duplicate && l.x_nm.is_finite() && l.y_nm.is_finite())
        .map(|l| (l.x_nm / p, l.y_nm / p))
        .collect();
    let reach = half as f64 + 0.5 + NEIGHBOUR_REACH_SIGMA * s0;
    let mut fits: Vec<WidthSample> = Vec::new();
    for l in locs.iter().filter(|l| l.status == LocStatus::Ok) {
        let (x, y) = (l.x_nm / p, l.y_nm / p);
        let (cx, cy) = (x.floor() as isize, y.floor() as isize);
        if cx - half < 0 || cy - half < 0 || cx + half >= w || cy + half >= h || is_isolated(l) {
            continue;
        }
        // The spot first, then its neighbours nearest first (Chebyshev
        // distance from the window's centre pixel).
        let (mx, my) = (cx as f64 + 0.5, cy as f64 + 0.5);
        let mut near: Vec<(f64, (f64, f64))> = pts
            .iter()
            .filter(|&&(px, py)| (px - x).hypot(py - y) > 1e-9)
            .map(|&(px, py)| ((px - mx).abs().max((py - my).abs()), (px, py)))
            .filter(|&(d, _)| d < reach)
            .collect();
        if near.is_empty() || near.len() >= MAX_EMITTERS {
            continue;
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (x0, y0) = ((cx - half) as usize, (cy - half) as usize);
        let side = (2 * half + 1) as usize;
        let mut pos = vec![(x - x0 as f64, y - y0 as f64)];
        pos.extend(near.iter().map(|&(_, (px, py))| (px - x0 as f64, py - y0 as f64)));
        let roi = window(frame, x0, y0, side, scratch);
        if let Some(fit) = fit_window(&roi, &pos, s0) {
            fits.push(fit);
        }
    }
    if fits.is_empty() {
        return Vec::new();
    }
    let red: Vec<f64> = fits.iter().map(|f| f.red_chi2).collect();
    let cut = smlm_core::stats::poor_fit_cut(&red);
    fits.retain(|f| f.red_chi2 <= cut);
    fits
}

/// The window's corrected data, weights 1/ε² and read-noise variance.
fn window<'a>(f: &CorrectedFrame, x0: usize, y0: usize, side: usize, s: &'a mut Windows) -> Roi<'a> {
    s.d.clear();
    s.wt.clear();
    s.rn.clear();
    for r in y0..y0 + side {
        let row = r * f.width;
        for i in row + x0..row + x0 + side {
            s.d.push(f.data_e[i]);
            s.wt.push(1.0 / f.noise_e2[i]);
            s.rn.push(f.cam.var_e2[i]);
        }
    }
    Roi {
        width: side,
        height: side,
        data: &s.d,
        weight: &s.wt,
        rn_var_e2: &s.rn,
    }
}

/// The width sample of one window's joint fit (the spot at `pos[0]`,
/// which must converge inside the window's centre pixel ± 1 px), None if it
/// does not converge there or a parameter ends on its bound.
fn fit_window(roi: &Roi, pos: &[(f64, f64)], s0: f64) -> Option<WidthSample> {
    let mut start = [0.0; 3 * smlm_fit::multi::MAX_EMITTERS + 1];
    let start = &mut start[..3 * pos.len() + 1];
    start_values(roi, s0, pos, start);
    let c = (roi.width / 2) as f64;
    let bounds = PositionBox {
        x0: c - 1.0,
        x1: c + 2.0,
        y0: c - 1.0,
        y1: c + 2.0,
    };
    let f = fit_free_width::<Wls>(roi, start, s0, &LmConfig::default(), bounds)?;
    (f.status == FitStatus::Converged && f.dof > 0).then(|| WidthSample {
        sigma_px: f.sigma_px,
        red_chi2: f.cost / f.dof as f64,
        dof: f.dof,
    })
}
