//! The Cramér–Rao bound at given photons, background, pixel size and PSF
//! (`smlm crlb`, `smlm.crlb`): the 2-D Gaussian's, or a 3-D calibration's
//! at a given z.

use crate::config::psf3d_model;
use crate::options::Opt;
use crate::spec::Model3d;
use anyhow::{bail, Context, Result};
use smlm_fit::{Gauss2d, Roi};
use std::path::PathBuf;

/// What a bound is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct CrlbSpec {
    /// Emitter photons (e⁻).
    pub photons: f64,
    /// Background (e⁻ per pixel).
    pub background: f64,
    /// Pixel size (nm).
    pub pixel_size: f64,
    /// PSF FWHM (nm), unless `sigma` is given.
    pub psf_fwhm: f64,
    /// PSF σ (nm), instead of `psf_fwhm`.
    pub sigma: Option<f64>,
    /// A 3-D PSF calibration (smlm-psf TOML): the bound of x, y and z at `z`.
    pub psf: Option<PathBuf>,
    /// Emitter z (nm) for `psf`, on the calibration's axis.
    pub z: Option<f64>,
    /// Which model of the `psf` file (None: the file's own).
    pub model: Option<Model3d>,
    /// Read noise (e⁻ rms) of every pixel.
    pub read_noise: f64,
    /// ROI half size (px).
    pub roi_half_size: usize,
}

impl CrlbSpec {
    /// The bound at `photons`, `background` (e⁻/px) and `pixel_size` (nm),
    /// every other option at `smlm crlb`'s default.
    pub fn new(photons: f64, background: f64, pixel_size: f64) -> Self {
        CrlbSpec {
            photons,
            background,
            pixel_size,
            psf_fwhm: 230.0,
            sigma: None,
            psf: None,
            z: None,
            model: None,
            read_noise: 0.0,
            roi_half_size: 5,
        }
    }

    /// Sets the option `name` (its long name with `_`).
    pub fn set(&mut self, name: &str, v: &Opt) -> Result<(), String> {
        let n = name;
        match n {
            "psf_fwhm" => self.psf_fwhm = v.number(n)?,
            "sigma" => self.sigma = Some(v.number(n)?),
            "psf" => self.psf = Some(v.text(n)?.into()),
            "z" => self.z = Some(v.number(n)?),
            "model" => self.model = Some(v.with(n, crate::spec::parse_model)?),
            "read_noise" => self.read_noise = v.number(n)?,
            "roi_half_size" => self.roi_half_size = v.whole(n)?,
            "photons" | "background" | "pixel_size" => {
                return Err(format!(
                    "'{n}' is not an option here (it is an argument of the call itself)"
                ))
            }
            _ => {
                return Err(format!(
                    "unexpected option '{n}' (the options are those of `smlm crlb --help`)"
                ))
            }
        }
        Ok(())
    }

    /// The common checks; the ROI's side (px).
    fn roi_side(&self) -> Result<usize> {
        crate::options::check_numbers(
            &[
                ("--photons", self.photons, f64::MIN_POSITIVE),
                ("--pixel-size", self.pixel_size, f64::MIN_POSITIVE),
                ("--psf-fwhm", self.psf_fwhm, f64::MIN_POSITIVE),
                ("--background", self.background, 0.0),
                ("--read-noise", self.read_noise, 0.0),
            ],
            1e9,
        )?;
        let max = smlm_fit::gauss2d::MAX_SIDE / 2 - 1;
        if self.roi_half_size < 1 || self.roi_half_size > max {
            bail!("--roi-half-size must be 1 to {max} px, got {}", self.roi_half_size);
        }
        Ok(2 * self.roi_half_size + 1)
    }

    /// The CRLB variances of the 2-D model (x, y px², photons e⁻²,
    /// background (e⁻/px)², σ px²), the options checked.
    pub fn crlb_2d(&self) -> Result<[f64; 5]> {
        let side = self.roi_side()?;
        let sigma_nm = match self.sigma {
            Some(s) => {
                crate::options::check_numbers(&[("--sigma", s, f64::MIN_POSITIVE)], 1e9)?;
                s
            }
            None => self.psf_fwhm / 2.354_820_045,
        };
        let s_px = sigma_nm / self.pixel_size;
        if !(0.25..=12.0).contains(&s_px) {
            bail!(
                "the PSF σ is {s_px:.3} px (σ = FWHM/2.355 over --pixel-size); expected 0.25–12 px{}",
                if self.pixel_size < 1.0 {
                    ": --pixel-size is in nm (0.07 µm is 70)"
                } else {
                    ""
                }
            );
        }
        Ok(self.at_centre(&mut Gauss2d::new(s_px), side, s_px))
    }

    /// The 3-D bound at `z` of the `psf` file's model.
    pub fn crlb_3d(&self) -> Result<Crlb3d> {
        use smlm_pipeline::psf3d::Psf3d;
        let side = self.roi_side()?;
        let path = self.psf.as_deref().context("a 3-D bound needs --psf FILE")?;
        let model = psf3d_model(path, self.pixel_size, self.model)?;
        let z = self
            .z
            .context("--psf needs --z NM (the emitter's z on the calibration's axis)")?;
        let (z0, z1) = model.z_range_nm();
        if !(z >= z0 && z <= z1) {
            bail!(
                "--z {z} nm is outside the calibrated range {z0} to {z1} nm of {}",
                path.display()
            );
        }
        let var = match &model {
            Psf3d::Astig(c) => self.at_centre(&mut smlm_fit::Astig3d::from_calibration(c), side, z),
            Psf3d::Spline(s) => self.at_centre(&mut smlm_fit::Spline3d::new(s.clone()), side, z),
        };
        let (sx, sy) = model.widths_px(z);
        Ok(Crlb3d {
            var,
            model: model.name(),
            sigma_px: (sx, sy),
            side,
        })
    }

    /// Cramér–Rao variances of a 5-parameter model [x, y, N, b, `last`] (σ
    /// or z) for an emitter at the centre of the central pixel of a
    /// `side`² ROI, every pixel with read noise `read_noise`.
    fn at_centre<M: smlm_fit::PsfModel<5>>(&self, m: &mut M, side: usize, last: f64) -> [f64; 5] {
        let rn = vec![(self.read_noise * self.read_noise).max(1e-12) as f32; side * side];
        let zero = vec![0.0f32; side * side];
        let roi = Roi {
            width: side,
            height: side,
            data: &zero,
            weight: &zero,
            rn_var_e2: &rn,
        };
        let c = self.roi_half_size as f64 + 0.5;
        smlm_fit::crlb(m, &roi, &[c, c, self.photons, self.background, last])
    }
}

/// A 3-D model's bound at one z.
#[derive(Debug, Clone)]
pub struct Crlb3d {
    /// Variances of x, y (px²), photons (e⁻²), background ((e⁻/px)²), z (nm²).
    pub var: [f64; 5],
    /// The model's name.
    pub model: &'static str,
    /// The spot's σx, σy (px) at z.
    pub sigma_px: (f64, f64),
    /// The ROI's side (px).
    pub side: usize,
}
