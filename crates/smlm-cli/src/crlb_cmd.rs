//! `smlm crlb`: the Cramér–Rao bound at given photons, background, pixel
//! size and PSF ([`smlm_run::crlb`]), printed.

use crate::args::*;
use crate::terminal::outln;
use anyhow::Result;
use smlm_run::crlb::CrlbSpec;

impl CrlbArgs {
    /// The bound these options ask for.
    pub fn spec(&self) -> CrlbSpec {
        CrlbSpec {
            photons: self.photons,
            background: self.background,
            pixel_size: self.pixel_size,
            psf_fwhm: self.psf_fwhm,
            sigma: self.sigma,
            psf: self.psf.clone(),
            z: self.z,
            model: self.model.map(Into::into),
            read_noise: self.read_noise,
            roi_half_size: self.roi_half_size,
        }
    }
}

pub fn crlb(a: CrlbArgs) -> Result<()> {
    let s = a.spec();
    let p = s.pixel_size;
    if s.psf.is_some() {
        let b = s.crlb_3d()?;
        let (v, side) = (b.var, b.side);
        outln!(
            "CRLB of the {} model at z = {} nm (σx {:.1} nm, σy {:.1} nm; x, y, z, photons, background free; {side}×{side} px ROI, emitter at the centre of the central pixel; Poisson + {} e⁻ read noise):",
            b.model,
            s.z.unwrap_or(f64::NAN),
            b.sigma_px.0 * p,
            b.sigma_px.1 * p,
            s.read_noise
        );
        outln!("  x:           {:.3} nm", v[0].sqrt() * p);
        outln!("  y:           {:.3} nm", v[1].sqrt() * p);
        outln!("  z:           {:.3} nm", v[4].sqrt());
        outln!("  photons:     {:.2} e⁻", v[2].sqrt());
        outln!("  background:  {:.3} e⁻/px", v[3].sqrt());
        return Ok(());
    }
    let v = s.crlb_2d()?;
    let side = 2 * s.roi_half_size + 1;
    outln!(
        "CRLB of the pixel-integrated Gaussian (x, y, photons, background, σ free; {side}×{side} px ROI, emitter at the centre of the central pixel; Poisson + {} e⁻ read noise):",
        s.read_noise
    );
    outln!("  x, y:        {:.3} nm", v[0].sqrt() * p);
    outln!("  photons:     {:.2} e⁻", v[2].sqrt());
    outln!("  background:  {:.3} e⁻/px", v[3].sqrt());
    outln!("  σ:           {:.3} nm", v[4].sqrt() * p);
    Ok(())
}
