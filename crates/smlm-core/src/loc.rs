//! Localizations in physical units, and the sink trait that table writers implement.

/// One fitted candidate, in the movie's coordinates (top-left corner (0,0)).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Localization {
    /// 0-based frame index.
    pub frame: usize,
    pub x_nm: f64,
    pub y_nm: f64,
    /// Axial position (nm, on the PSF calibration's axis), its uncertainty
    /// and Cramér–Rao bound (nm); NaN for 2-D fits.
    pub z_nm: f64,
    pub unc_z_nm: f64,
    pub crlb_z_nm: f64,
    /// PSF σ (nm); for an astigmatic fit √(σₓσ_y) at its z.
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
    /// How the fit ended; only [`LocStatus::trusted`] rows are written by default.
    pub status: LocStatus,
    /// Pixels of the fit ROI at or above the camera's saturation level (ADU):
    /// censored, they carry no weight in the fit.
    pub saturated_px: u32,
    /// Detection SNR of the candidate.
    pub snr: f64,
    /// Emitters in the joint fit this row comes from (1: fitted alone;
    /// `--multi-emitter` writes it as the `group_size` column).
    pub group_size: u32,
}

/// How a fit ended, as written in the table's `status` column (a number, so
/// that ThunderSTORM, Picasso and pandas read the table as numbers).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum LocStatus {
    /// Converged inside its ROI, every parameter inside the model's range.
    #[default]
    Ok = 0,
    /// As `Ok`, with saturated pixels in the ROI left out of the fit (censored).
    Saturated = 1,
    /// Converged with a parameter on a bound of the model (σ at its
    /// smallest or largest value, photons at their floor).
    AtBound = 2,
    /// The Levenberg–Marquardt iteration cap was reached.
    MaxIterations = 3,
    /// The normal equations could not be solved (no curvature).
    Singular = 4,
    /// The position converged outside its ROI.
    LeftRoi = 5,
    /// The model was invalid at the start values.
    BadStart = 6,
    /// Another fit of the same frame converged to the same emitter (within
    /// 1 px): a spot detected twice (an elongated 3-D spot can show two
    /// maxima). The fit with the higher detection SNR is kept.
    Duplicate = 7,
}

impl LocStatus {
    /// Every status, in code order.
    pub const ALL: [LocStatus; 8] = [
        LocStatus::Ok,
        LocStatus::Saturated,
        LocStatus::AtBound,
        LocStatus::MaxIterations,
        LocStatus::Singular,
        LocStatus::LeftRoi,
        LocStatus::BadStart,
        LocStatus::Duplicate,
    ];

    /// The number in the table's `status` column.
    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn from_code(code: u8) -> Option<LocStatus> {
        LocStatus::ALL.get(code as usize).copied()
    }

    /// A short name for summaries and the run record.
    pub fn name(self) -> &'static str {
        match self {
            LocStatus::Ok => "ok",
            LocStatus::Saturated => "saturated",
            LocStatus::AtBound => "at_bound",
            LocStatus::MaxIterations => "iteration_cap",
            LocStatus::Singular => "singular",
            LocStatus::LeftRoi => "left_roi",
            LocStatus::BadStart => "bad_start",
            LocStatus::Duplicate => "duplicate",
        }
    }

    /// Whether the fit's values and errors can be used: converged, inside
    /// its ROI, inside the model's range (saturated pixels censored).
    pub fn trusted(self) -> bool {
        matches!(self, LocStatus::Ok | LocStatus::Saturated)
    }
}

impl Localization {
    /// Whether the fit can be trusted ([`LocStatus::trusted`]).
    pub fn converged(&self) -> bool {
        self.status.trusted()
    }

    /// The ThunderSTORM "uncertainty_xy [nm]": the mean of the x and y errors.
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
    /// Axial position (nm) of a 3-D emitter; None in 2-D scenes.
    pub z_nm: Option<f64>,
}
