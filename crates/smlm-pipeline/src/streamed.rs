//! A raw frame corrected a few rows at a time for the detector (eq. 3, eq. 9)
//! into rings of rows, blemishes filled, each candidate's fit ROI copied out
//! as it is found.

use crate::roi_store::{RoiMeta, RoiStore};
use smlm_core::CameraRoi;
use smlm_detect::Candidate;

/// Where a worker's frame is: lent by the source's memory map, or read
/// into the worker's uint16 or float buffer.
pub(crate) enum Frame {
    Mapped(Box<dyn smlm_core::MappedU16>),
    U16,
    F32,
}

/// A raw frame (ADU): floats, or a uint16 movie's own counts.
#[derive(Clone, Copy)]
pub(crate) enum Raw<'a> {
    F32(&'a [f32]),
    U16(&'a [u16]),
}

/// A known background of the frame: e⁻/px and the variance of its estimate (e⁻²).
pub(crate) type Background<'a> = Option<(&'a [f32], &'a [f32])>;

/// What a frame's fits may still read of it besides the corrected rows:
/// the raw frame (for saturation), its known background and its blemishes.
#[derive(Clone, Copy)]
pub(crate) struct FrameCtx<'x> {
    pub(crate) raw: Raw<'x>,
    pub(crate) bg: Background<'x>,
    pub(crate) blemish: &'x [bool],
    pub(crate) blemish_idx: &'x [usize],
}

/// Rows the streamed source corrects beyond what the filter asks for.
pub(crate) const AHEAD_ROWS: usize = 12;

/// A raw frame corrected for the detector a few rows at a time into rings
/// of rows (see [`smlm_detect::RowSource`]), with blemish pixels filled as
/// soon as their neighbours are corrected (their own values kept in
/// `saved`), and each candidate's fit ROI copied out when it is found.
pub(crate) struct Streamed<'a, 'b> {
    pub(crate) cam: &'a CameraRoi,
    /// A known background (e⁻/px) and its variance (e⁻²), subtracted for
    /// detection and modelled in the fit ([`FrameWorker::feed_on_background`]).
    pub(crate) bg: Option<(&'b [f32], &'b [f32])>,
    pub(crate) raw: Raw<'b>,
    pub(crate) d: &'b mut [f32],
    pub(crate) noise: &'b mut [f32],
    /// The rings' rows: frame row y is slot y mod rows.
    pub(crate) ring: smlm_detect::Ring,
    /// Rows corrected so far.
    pub(crate) corrected: usize,
    pub(crate) blemish: &'b [bool],
    pub(crate) blemish_idx: &'b [usize],
    /// Index into `blemish_idx` of the next one to fill.
    pub(crate) next_blemish: usize,
    /// Own values of `blemish_idx[..next_blemish]`.
    pub(crate) saved: &'b mut Vec<(f32, f32)>,
    pub(crate) rois: &'b mut RoiStore,
    pub(crate) roi_half: usize,
    /// NaN/Inf pixels met.
    pub(crate) non_finite: usize,
    /// Time spent correcting (s).
    pub(crate) seconds: f64,
}

impl smlm_detect::RowSource for Streamed<'_, '_> {
    fn prepare(&mut self, upto: usize) {
        let (w, h) = (self.cam.width, self.cam.height);
        // One row more than asked: a blemish's fill reads the row below.
        let to = (upto + 1).min(h);
        let idx = self.blemish_idx;
        // A blemish to fill before rows `..upto` are final.
        let blemish_due = |next: usize| next < idx.len() && idx[next] < upto * w;
        if self.corrected >= to && !blemish_due(self.next_blemish) {
            return; // already made (no clock read: this is called every few rows)
        }
        let t = std::time::Instant::now();
        // Rows are corrected up to AHEAD_ROWS beyond the need, so most calls
        // find their rows made.
        let to = (to + AHEAD_ROWS).min(h);
        while self.corrected < to {
            // Rows up to the ring's wrap are contiguous slots.
            let y = self.corrected;
            let slot = y % self.ring.rows();
            let n = (to - y).min(self.ring.rows() - slot);
            let (d, e) = (
                &mut self.d[slot * w..(slot + n) * w],
                &mut self.noise[slot * w..(slot + n) * w],
            );
            let px = y * w..(y + n) * w;
            self.non_finite += match self.raw {
                Raw::F32(r) => self.cam.correct_into(r, px.clone(), d, e),
                Raw::U16(r) => self.cam.correct_into(r, px.clone(), d, e),
            };
            if let Some((bg, var)) = self.bg {
                for ((dv, ev), (b, v)) in d.iter_mut().zip(e.iter_mut()).zip(bg[px.clone()].iter().zip(&var[px])) {
                    *dv -= b;
                    *ev += v;
                }
            }
            self.corrected += n;
        }
        while blemish_due(self.next_blemish) {
            let i = idx[self.next_blemish];
            let k = ((i / w) % self.ring.rows()) * w + i % w;
            self.saved.push((self.d[k], self.noise[k]));
            // Blemishes get the median read noise for detection.
            let fill_var = self.cam.median_var_e2;
            smlm_detect::fill_blemish_ring(self.d, self.noise, self.ring.rows(), i, self.blemish, fill_var, w, h);
            self.next_blemish += 1;
        }
        self.seconds += t.elapsed().as_secs_f64();
    }

    fn d(&self) -> smlm_detect::Rows<'_> {
        smlm_detect::Rows::in_ring(self.d, self.cam.width, self.ring)
    }

    fn noise(&self) -> smlm_detect::Rows<'_> {
        smlm_detect::Rows::in_ring(self.noise, self.cam.width, self.ring)
    }

    /// Copies the candidate's ROI (clipped at the frame edges) out of the
    /// rings, with the blemish pixels' own values (the fit must see their
    /// blemish noise, not the detector's stand-ins).
    fn found(&mut self, c: &Candidate) {
        let (w, h) = (self.cam.width, self.cam.height);
        let (c0, r0, c1, r1) = smlm_core::clipped_window(c.col, c.row, self.roi_half, w, h);
        let st = &mut *self.rois;
        let at = st.d.len();
        // With a known background the fit sees d − (B − B_min): the ROI's
        // structure is taken out and its darkest level stays for b. Under the
        // MLE's shifted Poisson that is exact when B − B_min joins σ²_RN:
        // (d − S) + (σ² + S) = d + σ², so the emitter is fitted on top of B.
        let bg_min = self.bg.map(|(bg, _)| {
            (r0..r1)
                .flat_map(|r| r * w + c0..r * w + c1)
                .filter(|&i| !self.cam.blemish[i])
                .map(|i| bg[i])
                .fold(f32::INFINITY, f32::min)
        });
        let bg_min = bg_min.filter(|m| m.is_finite());
        let (mut rn_sum, mut rn_n) = (0.0f64, 0usize);
        let mut saturated = 0u32;
        let sat = self.cam.saturation_adu;
        for r in r0..r1 {
            let slot = (r % self.ring.rows()) * w;
            st.d.extend_from_slice(&self.d[slot + c0..slot + c1]);
            st.w.extend(self.noise[slot + c0..slot + c1].iter().map(|&e| 1.0 / e));
            let row = r * w;
            st.rn.extend_from_slice(&self.cam.var_e2[row + c0..row + c1]);
            if let (Some((bg, _)), Some(m)) = (self.bg, bg_min) {
                let base = at + (r - r0) * (c1 - c0);
                for (j, i) in (row + c0..row + c1).enumerate() {
                    st.d[base + j] += m;
                    st.rn[base + j] += bg[i] - m;
                }
            }
            for i in row + c0..row + c1 {
                if !self.cam.blemish[i] {
                    rn_sum += self.cam.var_e2[i] as f64;
                    rn_n += 1;
                }
            }
            // Blemishes of this row inside the ROI (all filled by now).
            let idx = &self.blemish_idx[..self.next_blemish];
            let (j0, j1) = (
                idx.partition_point(|&i| i < row + c0),
                idx.partition_point(|&i| i < row + c1),
            );
            for (&i, &(v, e)) in idx[j0..j1].iter().zip(&self.saved[j0..j1]) {
                let k = at + (r - r0) * (c1 - c0) + i - row - c0;
                st.d[k] = v;
                st.w[k] = 1.0 / e;
                // A pixel without data in this frame (NaN/Inf in a float
                // movie): the MLE must not weight it by its read noise.
                st.rn[k] = st.rn[k].max(e.min(smlm_core::BLEMISH_VARIANCE_E2));
            }
            // Saturated pixels are censored: the clipped value says only
            // that the signal was at least this high, so they get the
            // blemish noise (no weight, WLS and MLE alike). Blemishes are
            // censored already.
            if sat.is_finite() {
                let base = at + (r - r0) * (c1 - c0);
                for (j, i) in (row + c0..row + c1).enumerate() {
                    let v: f32 = match self.raw {
                        Raw::F32(raw) => raw[i],
                        Raw::U16(raw) => raw[i].into(),
                    };
                    if v >= sat && !self.cam.blemish[i] {
                        saturated += 1;
                        st.w[base + j] = 1.0 / smlm_core::BLEMISH_VARIANCE_E2;
                        st.rn[base + j] = smlm_core::BLEMISH_VARIANCE_E2;
                    }
                }
            }
        }
        st.meta.push(RoiMeta {
            c0,
            r0,
            w: c1 - c0,
            h: r1 - r0,
            rn_mean: if rn_n > 0 { rn_sum / rn_n as f64 } else { 0.0 },
            at,
            clipped: [
                c.col < self.roi_half,
                c.col + self.roi_half + 1 > w,
                c.row < self.roi_half,
                c.row + self.roi_half + 1 > h,
            ],
            saturated,
            bg_shift: match (self.bg, bg_min) {
                (Some((bg, _)), Some(m)) => (bg[c.row * w + c.col] - m) as f64,
                _ => 0.0,
            },
        });
    }
}
