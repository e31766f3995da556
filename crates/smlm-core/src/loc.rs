//! Localizations in physical units, and the sink trait that table writers implement.

/// One fitted candidate, in the movie's coordinates (top-left corner (0,0)).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Localization {
    /// 0-based frame index.
    pub frame: usize,
    pub x_nm: f64,
    pub y_nm: f64,
    /// PSF σ (nm).
    pub sigma_nm: f64,
    /// Emitter photons N (e⁻).
    pub photons: f64,
    /// Background b (e⁻ per pixel).
    pub background: f64,
    /// Background noise: sqrt(b + mean σ²_RN over the ROI) (e⁻).
    pub bkgstd: f64,
    /// Uncertainty in x and y from the covariance at convergence (nm).
    pub unc_x_nm: f64,
    pub unc_y_nm: f64,
    /// Cramér–Rao bounds of x and y at the fitted parameters (nm).
    pub crlb_x_nm: f64,
    pub crlb_y_nm: f64,
    /// Uncertainty of the photon count from the covariance (e⁻).
    pub unc_photons: f64,
    /// Final cost: χ² for WLS (eq. 10), deviance for MLE.
    pub chi2: f64,
    /// Degrees of freedom (pixels − parameters).
    pub dof: usize,
    pub iterations: u32,
    pub converged: bool,
    /// Detection SNR of the candidate.
    pub snr: f64,
}

impl Localization {
    /// The ThunderSTORM "uncertainty [nm]": the mean of the x and y errors.
    pub fn uncertainty_nm(&self) -> f64 {
        0.5 * (self.unc_x_nm + self.unc_y_nm)
    }
}

/// A consumer of localizations (CSV writer, in-memory table, …), like
/// ripgrep's `Sink`: the pipeline pushes, the sink decides what to do.
pub trait LocSink {
    type Error;
    /// Called once per localization, in frame order.
    fn push(&mut self, loc: &Localization) -> Result<(), Self::Error>;
    /// Called once at the end; a file sink makes its output visible here.
    fn finish(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

impl LocSink for Vec<Localization> {
    type Error = std::convert::Infallible;
    fn push(&mut self, loc: &Localization) -> Result<(), Self::Error> {
        Vec::push(self, *loc);
        Ok(())
    }
}

/// One simulated emitter in one frame (the simulator's ground truth).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TruthRow {
    /// 0-based frame index (1-based in truth.csv).
    pub frame: usize,
    pub x_nm: f64,
    pub y_nm: f64,
    /// Photons N (e⁻) emitted into the frame.
    pub photons: f64,
    /// Background (e⁻ per pixel).
    pub background: f64,
}
