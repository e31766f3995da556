//! `smlm crlb`: the Cramér–Rao bound at given photons, background, pixel
//! size and PSF.

use crate::args::*;
use crate::terminal::outln;
use anyhow::{bail, Context, Result};
use smlm_fit::{Gauss2d, Roi};
use smlm_run::config::psf3d_model;
use std::path::Path;

/// `smlm crlb`'s common checks; the ROI's side (px).
fn crlb_roi_side(a: &CrlbArgs) -> Result<usize> {
    check_numbers(
        &[
            ("--photons", a.photons, f64::MIN_POSITIVE),
            ("--pixel-size", a.pixel_size, f64::MIN_POSITIVE),
            ("--psf-fwhm", a.psf_fwhm, f64::MIN_POSITIVE),
            ("--background", a.background, 0.0),
            ("--read-noise", a.read_noise, 0.0),
        ],
        1e9,
    )?;
    let max = smlm_fit::gauss2d::MAX_SIDE / 2 - 1;
    if a.roi_half_size < 1 || a.roi_half_size > max {
        bail!("--roi-half-size must be 1 to {max} px, got {}", a.roi_half_size);
    }
    let side = 2 * a.roi_half_size + 1;
    Ok(side)
}

/// The CRLB variances of `smlm crlb`'s 2-D model (x, y px², photons e⁻²,
/// background (e⁻/px)², σ px²), its options checked.
pub fn crlb_2d(a: &CrlbArgs) -> Result<[f64; 5]> {
    let side = crlb_roi_side(a)?;
    let sigma_nm = match a.sigma {
        Some(s) => {
            check_numbers(&[("--sigma", s, f64::MIN_POSITIVE)], 1e9)?;
            s
        }
        None => a.psf_fwhm / 2.354_820_045,
    };
    let s_px = sigma_nm / a.pixel_size;
    if !(0.25..=12.0).contains(&s_px) {
        bail!(
            "the PSF σ is {s_px:.3} px (σ = FWHM/2.355 over --pixel-size); expected 0.25–12 px{}",
            if a.pixel_size < 1.0 {
                ": --pixel-size is in nm (0.07 µm is 70)"
            } else {
                ""
            }
        );
    }
    Ok(crlb_at_centre(&mut Gauss2d::new(s_px), a, side, s_px))
}

pub fn crlb(a: CrlbArgs) -> Result<()> {
    if let Some(path) = &a.psf {
        let side = crlb_roi_side(&a)?;
        return crlb_3d(&a, path, side);
    }
    let v = crlb_2d(&a)?;
    let side = 2 * a.roi_half_size + 1;
    let p = a.pixel_size;
    outln!(
        "CRLB of the pixel-integrated Gaussian (x, y, photons, background, σ free; {side}×{side} px ROI, emitter at the centre of the central pixel; Poisson + {} e⁻ read noise):",
        a.read_noise
    );
    outln!("  x, y:        {:.3} nm", v[0].sqrt() * p);
    outln!("  photons:     {:.2} e⁻", v[2].sqrt());
    outln!("  background:  {:.3} e⁻/px", v[3].sqrt());
    outln!("  σ:           {:.3} nm", v[4].sqrt() * p);
    Ok(())
}

/// Cramér–Rao variances of a 5-parameter model [x, y, N, b, `last`] (σ or
/// z) for an emitter at the centre of the central pixel of a `side`² ROI,
/// every pixel with read noise `--read-noise`.
fn crlb_at_centre<M: smlm_fit::PsfModel<5>>(m: &mut M, a: &CrlbArgs, side: usize, last: f64) -> [f64; 5] {
    let rn = vec![(a.read_noise * a.read_noise).max(1e-12) as f32; side * side];
    let zero = vec![0.0f32; side * side];
    let roi = Roi {
        width: side,
        height: side,
        data: &zero,
        weight: &zero,
        rn_var_e2: &rn,
    };
    let c = a.roi_half_size as f64 + 0.5;
    smlm_fit::crlb(m, &roi, &[c, c, a.photons, a.background, last])
}

/// `smlm crlb --psf FILE --z NM`: the 3-D bound of the astigmatic model.
fn crlb_3d(a: &CrlbArgs, path: &Path, side: usize) -> Result<()> {
    use smlm_pipeline::psf3d::Psf3d;
    let model = psf3d_model(path, a.pixel_size, a.model.map(Into::into))?;
    let z =
        a.z.context("--psf needs --z NM (the emitter's z on the calibration's axis)")?;
    let (z0, z1) = model.z_range_nm();
    if !(z >= z0 && z <= z1) {
        bail!(
            "--z {z} nm is outside the calibrated range {z0} to {z1} nm of {}",
            path.display()
        );
    }
    let v = match &model {
        Psf3d::Astig(c) => crlb_at_centre(&mut smlm_fit::Astig3d::from_calibration(c), a, side, z),
        Psf3d::Spline(s) => crlb_at_centre(&mut smlm_fit::Spline3d::new(s.clone()), a, side, z),
    };
    let (sx, sy) = model.widths_px(z);
    let p = a.pixel_size;
    outln!(
        "CRLB of the {} model at z = {z} nm (σx {:.1} nm, σy {:.1} nm; x, y, z, photons, background free; {side}×{side} px ROI, emitter at the centre of the central pixel; Poisson + {} e⁻ read noise):",
        model.name(),
        sx * p,
        sy * p,
        a.read_noise
    );
    outln!("  x:           {:.3} nm", v[0].sqrt() * p);
    outln!("  y:           {:.3} nm", v[1].sqrt() * p);
    outln!("  z:           {:.3} nm", v[4].sqrt());
    outln!("  photons:     {:.2} e⁻", v[2].sqrt());
    outln!("  background:  {:.3} e⁻/px", v[3].sqrt());
    Ok(())
}
