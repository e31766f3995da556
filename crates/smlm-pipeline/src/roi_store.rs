//! The fit ROIs of one frame's candidates, and a fit of one of them as a
//! table row: shared by single fits (`localize`) and joint fits (`multi`).

use smlm_core::{LocStatus, Localization};
use smlm_detect::Candidate;
use smlm_fit::{FitOutput, FitStatus, PositionBox, Roi};

/// Where a candidate's ROI lies and what it holds.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct RoiMeta {
    /// Origin (px) and size (px) of the ROI, clipped at the frame edges.
    pub(crate) c0: usize,
    pub(crate) r0: usize,
    pub(crate) w: usize,
    pub(crate) h: usize,
    /// Mean read-noise variance of its good pixels (e⁻²).
    pub(crate) rn_mean: f64,
    /// Offset of its pixels in the store.
    pub(crate) at: usize,
    /// Sides the frame edge clipped: left, right, top, bottom.
    pub(crate) clipped: [bool; 4],
    /// Saturated (censored) pixels in the ROI.
    pub(crate) saturated: u32,
    /// Known background (e⁻/px) taken out of the ROI's data at the
    /// candidate's pixel beyond the fitted b (which holds the ROI's darkest
    /// level): b + this is the background under the emitter (0 without one).
    pub(crate) bg_shift: f64,
}

/// How far (px) a fit's position may converge beyond a side of its ROI that
/// the frame edge clipped: an emitter just outside the frame still puts
/// photons into it (0.3 px from a corner, calling such fits failed flagged
/// 22 % of them and biased the rest inward by −7 nm).
const CLIPPED_EDGE_MARGIN_PX: f64 = 1.0;

impl RoiMeta {
    /// Where the fit's position must converge.
    pub(crate) fn bounds(&self) -> PositionBox {
        PositionBox::clipped(self.w, self.h, self.clipped, CLIPPED_EDGE_MARGIN_PX)
    }
}

/// The fit ROIs of one frame's candidates: data (e⁻), WLS weights 1/ε²
/// and σ²_RN (e⁻²), one after another.
#[derive(Debug, Default)]
pub(crate) struct RoiStore {
    pub(crate) d: Vec<f32>,
    pub(crate) w: Vec<f32>,
    pub(crate) rn: Vec<f32>,
    pub(crate) meta: Vec<RoiMeta>,
}

impl RoiStore {
    pub(crate) fn clear(&mut self) {
        self.d.clear();
        self.w.clear();
        self.rn.clear();
        self.meta.clear();
    }

    pub(crate) fn roi(&self, k: usize) -> Roi<'_> {
        let m = &self.meta[k];
        let px = m.at..m.at + m.w * m.h;
        Roi {
            width: m.w,
            height: m.h,
            data: &self.d[px.clone()],
            weight: &self.w[px.clone()],
            rn_var_e2: &self.rn[px],
        }
    }
}

/// A fit of candidate `c` in the ROI `m` as a table row (pixel size `p` nm),
/// with the background under the emitter `bg` (e⁻/px). The first five
/// parameters of every model are x, y, N, b, σ. A failed fit keeps its last
/// parameters (where it ended) but has no errors: they are NaN.
pub(crate) fn localization<const P: usize>(
    p: f64,
    frame: usize,
    c: &Candidate,
    m: &RoiMeta,
    o: &FitOutput<P>,
    bg: f64,
) -> Localization {
    let (c0, r0, rn_mean) = (m.c0, m.r0, m.rn_mean);
    let t = o.theta;
    let status = match o.status {
        FitStatus::Converged if m.saturated > 0 => LocStatus::Saturated,
        FitStatus::Converged => LocStatus::Ok,
        FitStatus::AtBound => LocStatus::AtBound,
        FitStatus::MaxIterations => LocStatus::MaxIterations,
        FitStatus::Singular => LocStatus::Singular,
        FitStatus::LeftRoi => LocStatus::LeftRoi,
        FitStatus::BadStart => LocStatus::BadStart,
    };
    let failed = status >= LocStatus::MaxIterations;
    let err = |v: f64| if failed { f64::NAN } else { v };
    Localization {
        frame,
        x_nm: (c0 as f64 + t[0]) * p,
        y_nm: (r0 as f64 + t[1]) * p,
        z_nm: f64::NAN,
        unc_z_nm: f64::NAN,
        crlb_z_nm: f64::NAN,
        sigma_nm: t[4] * p,
        photons: t[2],
        background: bg,
        bkgstd: (bg.max(0.0) + rn_mean).sqrt(),
        unc_x_nm: err(o.var[0].sqrt() * p),
        unc_y_nm: err(o.var[1].sqrt() * p),
        crlb_x_nm: err(o.crlb_var[0].sqrt() * p),
        crlb_y_nm: err(o.crlb_var[1].sqrt() * p),
        unc_photons: err(o.var[2].sqrt()),
        chi2: o.cost,
        dof: o.dof,
        iterations: o.iterations,
        status,
        saturated_px: m.saturated,
        snr: c.snr,
        group_size: 1,
    }
}
