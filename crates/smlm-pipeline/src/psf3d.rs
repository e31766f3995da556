//! The 3-D PSF model a run fits — the astigmatic Gaussian or the cubic
//! spline of a calibration — and the widths that size detection and ROIs.

use std::sync::Arc;

use smlm_fit::{AstigCalibration, PsfVolume, SplinePsf};

/// A 3-D model: parameters [x, y, N, b, z] either way.
#[derive(Debug, Clone)]
pub enum Psf3d {
    /// The astigmatic Gaussian's defocus curves.
    Astig(AstigCalibration),
    /// The cubic spline (shared by every worker's model).
    Spline(Arc<SplinePsf>),
}

impl Psf3d {
    /// The spline model of sampled PSF (see [`PsfVolume`]).
    pub fn spline(v: &PsfVolume) -> Result<Psf3d, String> {
        Ok(Psf3d::Spline(Arc::new(SplinePsf::from_volume(v)?)))
    }

    pub fn name(&self) -> &'static str {
        match self {
            Psf3d::Astig(_) => "astigmatic",
            Psf3d::Spline(_) => "spline",
        }
    }

    /// The z range (nm) fits are bounded to.
    pub fn z_range_nm(&self) -> (f64, f64) {
        match self {
            Psf3d::Astig(c) => c.z_range_nm,
            Psf3d::Spline(s) => s.z_range_nm(),
        }
    }

    /// σx, σy (px) at z (nm).
    pub fn widths_px(&self, z_nm: f64) -> (f64, f64) {
        match self {
            Psf3d::Astig(c) => (c.x.sigma(z_nm).0, c.y.sigma(z_nm).0),
            Psf3d::Spline(s) => s.widths_px(z_nm),
        }
    }

    /// The widest σ (px) of either axis over the range, scanned in 5 nm steps.
    pub fn max_sigma_px(&self) -> f64 {
        let (z0, z1) = self.z_range_nm();
        let steps = ((z1 - z0) / 5.0).ceil().max(1.0) as usize;
        (0..=steps)
            .map(|k| (z0 + k as f64 * 5.0).min(z1))
            .map(|z| {
                let (a, b) = self.widths_px(z);
                a.max(b)
            })
            .fold(0.0, f64::max)
    }

    /// The narrowest spot's width (px) over the range: the least geometric
    /// mean √(σx·σy), scanned in 5 nm steps (the in-focus spot's width).
    pub fn narrowest_sigma_px(&self) -> f64 {
        let (z0, z1) = self.z_range_nm();
        let steps = ((z1 - z0) / 5.0).ceil().max(1.0) as usize;
        (0..=steps)
            .map(|k| (z0 + k as f64 * 5.0).min(z1))
            .map(|z| {
                let (a, b) = self.widths_px(z);
                (a * b).sqrt()
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The spline's lateral half-extent (px): ROIs beyond it see only 0.
    pub fn half_extent_px(&self) -> Option<usize> {
        match self {
            Psf3d::Astig(_) => None,
            Psf3d::Spline(s) => Some((s.size().0.min(s.size().1) - 1) / 2),
        }
    }
}
