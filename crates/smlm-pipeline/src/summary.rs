//! What a run counted ([`Summary`]: frames, fits by status, the reduced χ²
//! of trusted fits) and how long its stages took ([`StageTimes`]).

use smlm_core::LocStatus;

/// CPU seconds per stage, summed over threads.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    /// Decoding frames (reader thread).
    pub read: f64,
    /// Correction (eq. 3) and noise (eq. 9).
    pub correct: f64,
    pub detect: f64,
    pub fit: f64,
    /// Pushing into the sink (writer, on the calling thread).
    pub write: f64,
}

impl Summary {
    /// Fits of status `s`.
    pub fn count(&self, s: LocStatus) -> usize {
        self.by_status[s.code() as usize]
    }

    /// The untrusted fits by reason, e.g. "12 at_bound, 3 left_roi" (empty if none).
    pub fn dropped_by_reason(&self) -> String {
        LocStatus::ALL
            .iter()
            .filter(|s| !s.trusted() && self.count(**s) > 0)
            .map(|s| format!("{} {}", self.count(*s), s.name()))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl StageTimes {
    pub(crate) fn add(&mut self, o: &StageTimes) {
        self.read += o.read;
        self.correct += o.correct;
        self.detect += o.detect;
        self.fit += o.fit;
        self.write += o.write;
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default)]
pub struct Summary {
    pub frames: usize,
    /// Candidates fitted.
    pub localizations: usize,
    /// Fits that can be trusted ([`LocStatus::trusted`]).
    pub converged: usize,
    /// Rows written to the sink (the trusted fits, or every fit with
    /// [`LocalizeConfig::keep_failed`]).
    pub written: usize,
    /// Fits by status, indexed by [`LocStatus::code`].
    pub by_status: [usize; LocStatus::ALL.len()],
    /// σ (px) that fits within [`EDGE_PX`] of the frame edge were given
    /// (None: σ was free there).
    pub edge_sigma_px: Option<f64>,
    /// Reduced cost (χ²/dof for WLS, deviance/dof for the MLE) of the
    /// trusted fits: ~1 where the camera model and the PSF describe the data.
    pub chi2_per_dof: smlm_core::stats::LogHistogram,
    /// Wall-clock seconds.
    pub seconds: f64,
    pub stages: StageTimes,
}
