//! The 3-D PSF model a run fits — the astigmatic Gaussian or the cubic
//! spline of a calibration — and the widths that size detection and ROIs.

use std::sync::Arc;

use smlm_fit::{AstigCalibration, PsfVolume, SplinePsf};

/// A 3-D model: parameters [x, y, N, b, z] either way.
#[derive(Debug, Clone)]
pub enum Psf3d {
    /// The astigmatic Gaussian's defocus curves.
    Astig(AstigCalibration),
    /// The cubic spline, with its widths per plane.
    Spline(Arc<SplineModel>),
}

/// A spline and the second-moment widths of its planes (px), which the
/// table's `sigma [nm]` column and the ROI size use.
#[derive(Debug)]
pub struct SplineModel {
    pub psf: Arc<SplinePsf>,
    /// (σx, σy) of each plane (px).
    widths_px: Vec<(f64, f64)>,
}

impl SplineModel {
    pub fn new(psf: Arc<SplinePsf>) -> Self {
        let (nx, ny, nz) = psf.size();
        let (z0, _) = psf.z_range_nm();
        let step = psf.z_step_nm();
        let (hx, hy) = (((nx - 1) / 2) as isize, ((ny - 1) / 2) as isize);
        // Gaussian-weighted second moments, the weight's width iterated
        // to the measured width: exact for a Gaussian, and the core's width
        // for a real PSF, whose faint wings would swamp plain moments.
        let widths_px = (0..nz)
            .map(|k| {
                let z = z0 + k as f64 * step;
                let mut vals = Vec::with_capacity(nx * ny);
                for j in -hy..=hy {
                    for i in -hx..=hx {
                        vals.push((i as f64, j as f64, psf.value(i as f64, j as f64, z).max(0.0)));
                    }
                }
                let (mut sx, mut sy) = (1.5f64, 1.5f64);
                for _ in 0..30 {
                    let (mut m0, mut mx, mut my) = (0.0, 0.0, 0.0);
                    for &(i, j, v) in &vals {
                        let g = v * (-(i * i) / (2.0 * sx * sx) - (j * j) / (2.0 * sy * sy)).exp();
                        m0 += g;
                        mx += g * i * i;
                        my += g * j * j;
                    }
                    // Weighted moment m of a Gaussian σ under a weight of width s:
                    // m = σ²s²/(σ² + s²), so σ² = m·s²/(s² − m).
                    let solve = |m: f64, s: f64| {
                        let m = (m / m0.max(1e-300)).max(1e-6);
                        if m < 0.95 * s * s {
                            (m * s * s / (s * s - m)).sqrt()
                        } else {
                            2.0 * s
                        }
                    };
                    let (nx_, ny_) = (solve(mx, sx).clamp(0.3, 20.0), solve(my, sy).clamp(0.3, 20.0));
                    let done = (nx_ - sx).abs() < 1e-4 && (ny_ - sy).abs() < 1e-4;
                    (sx, sy) = (nx_, ny_);
                    if done {
                        break;
                    }
                }
                (sx, sy)
            })
            .collect();
        SplineModel { psf, widths_px }
    }

    /// σx, σy (px) at z (nm), linear between the planes.
    pub fn widths_px(&self, z_nm: f64) -> (f64, f64) {
        let (z0, z1) = self.psf.z_range_nm();
        let t = ((z_nm.clamp(z0, z1) - z0) / self.psf.z_step_nm()).max(0.0);
        let k = (t.floor() as usize).min(self.widths_px.len() - 1);
        let k1 = (k + 1).min(self.widths_px.len() - 1);
        let f = t - k as f64;
        let (a, b) = (self.widths_px[k], self.widths_px[k1]);
        (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
    }
}

impl Psf3d {
    /// The spline model of sampled PSF (see [`PsfVolume`]).
    pub fn spline(v: &PsfVolume) -> Result<Psf3d, String> {
        let psf = SplinePsf::from_volume(v)?;
        Ok(Psf3d::Spline(Arc::new(SplineModel::new(Arc::new(psf)))))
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
            Psf3d::Spline(s) => s.psf.z_range_nm(),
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

    /// The spline's lateral half-extent (px): ROIs beyond it see only 0.
    pub fn half_extent_px(&self) -> Option<usize> {
        match self {
            Psf3d::Astig(_) => None,
            Psf3d::Spline(s) => Some((s.psf.size().0.min(s.psf.size().1) - 1) / 2),
        }
    }
}
