//! What `smlm simulate` is asked to make ([`SimSpec`]): the CLI builds one
//! from its flags, the Python package from its keywords
//! ([`SimSpec::set`]); [`crate::simulate`] makes it.

use crate::options::{parse_offset, parse_range, parse_shift, parse_size, Opt};
use smlm_core::SplitLayout;
use std::path::PathBuf;

/// The true PSF of a simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimPsf {
    /// Pixel-integrated Gaussian (the fitted model).
    Gaussian,
    /// High-NA scalar PSF (Debye integral): a model mismatch, as in real data.
    Scalar,
    /// Astigmatic 3-D Gaussian of a calibration.
    Astigmatic,
    /// Scalar pupil-function PSF with exact defocus and astigmatism.
    Pupil,
    /// The cubic-spline PSF of a calibration.
    Spline,
}

impl SimPsf {
    /// Every PSF, by its `--psf` name.
    pub const ALL: [(SimPsf, &'static str); 5] = [
        (SimPsf::Gaussian, "gaussian"),
        (SimPsf::Scalar, "scalar"),
        (SimPsf::Astigmatic, "astigmatic"),
        (SimPsf::Pupil, "pupil"),
        (SimPsf::Spline, "spline"),
    ];

    /// From its `--psf` name.
    pub fn parse(s: &str) -> Option<SimPsf> {
        SimPsf::ALL.iter().find(|(_, n)| *n == s).map(|(p, _)| *p)
    }
}

/// Where a simulation's emitters are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimLayout {
    /// Fixed emitters on a grid that blink.
    Grid,
    /// New random positions every frame.
    Random,
}

/// One `smlm simulate` run (the fields are its options, by their long names).
#[derive(Debug, Clone, PartialEq)]
pub struct SimSpec {
    /// Output directory: movie.tif, camera/, truth.csv (and dark.tif, flat.tif if asked).
    pub out: PathBuf,
    /// Frame width and height (px), WxH.
    pub size: (usize, usize),
    /// Number of frames of the movie.
    pub frames: usize,
    /// Pixel size in the sample (nm).
    pub pixel_size: f64,
    /// PSF full width at half maximum (nm) of the Gaussian PSF.
    pub psf_fwhm: f64,
    /// True PSF: a pixel-integrated Gaussian, or the high-NA scalar PSF in focus
    /// (NA and wavelength below; its width follows from them, not --psf-fwhm).
    pub psf: SimPsf,
    /// PSF calibration for --psf astigmatic (smlm-psf TOML); default: a
    /// typical one (σ₀ 1.2 px, foci at ∓200 nm, depth 400 nm), written as
    /// OUT/psf.toml either way. Required for --psf spline.
    pub psf_file: Option<PathBuf>,
    /// z range (nm) of the emitters for --psf astigmatic, LO:HI.
    pub z_range: (f64, f64),
    /// Astigmatism of the pupil PSF: the Zernike Z₂² coefficient as an RMS
    /// wavefront error (nm); 80 puts the x and y foci ≈ ±230 nm apart.
    pub astigmatism: f64,
    /// Also write a bead z-stack (beads.tif, beads.csv) for `calibrate psf`,
    /// with this many isolated beads (and --bead-pairs close pairs), imaged
    /// with --psf pupil's optics on the same camera; 0: none.
    pub beads: usize,
    /// Close bead pairs (2–3 px apart) among the beads, which a calibration must reject.
    pub bead_pairs: usize,
    /// z of the bead stack's planes (nm), LO:HI, one frame per --bead-z-step.
    pub bead_z_range: (f64, f64),
    /// Distance between the bead stack's planes (nm).
    pub bead_z_step: f64,
    /// Photons per bead per plane (e⁻).
    pub bead_photons: f64,
    /// This many of the isolated beads (the last placed) are dim: they get
    /// --dim-fraction of --bead-photons (beads differ in brightness).
    pub dim_beads: usize,
    /// The dim beads' photons as a fraction of --bead-photons.
    pub dim_fraction: f64,
    /// Numerical aperture of the scalar PSF (oil immersion, n = 1.518).
    pub na: f64,
    /// Emission wavelength of the scalar PSF (nm).
    pub wavelength: f64,
    /// Photons per emitter per frame (e⁻): N, or LO:HI for log-uniform.
    pub photons: (f64, f64),
    /// Background (e⁻ per pixel): B, or LO:HI for uniform per frame.
    pub background: (f64, f64),
    /// Where emitters are: a fixed blinking grid, or random positions each frame.
    pub layout: SimLayout,
    /// Grid spacing (px).
    pub spacing: f64,
    /// Emitters per frame (random layout).
    pub density: f64,
    /// Minimum distance between random emitters (px).
    pub min_distance: f64,
    /// Probability that an emitter is on in a frame.
    pub on_probability: f64,
    /// Emitters stay this far from the edge (px).
    pub margin: f64,
    /// Camera gain (e⁻ per ADU).
    pub gain: f64,
    /// Median read noise (e⁻ rms).
    pub read_noise: f64,
    /// Fraction of pixels in the read-noise tail.
    pub noisy_fraction: f64,
    /// Sensitivity variation (sd of the flat field).
    pub flat_sd: f64,
    /// Fraction of hot pixels.
    pub hot_fraction: f64,
    /// A uniform sensor (median properties everywhere).
    pub uniform: bool,
    /// Read noise (e⁻ rms) of a pixel placed next to each grid emitter.
    pub bad_pixel_read_noise: Option<f64>,
    /// Excess offset (ADU) of a hot pixel placed next to each grid emitter.
    pub bad_pixel_offset: Option<f64>,
    /// Where that pixel is, relative to the emitter's pixel: dx,dy (px).
    pub bad_pixel_at: (i64, i64),
    /// Also write a dark series of this many frames (dark.tif).
    pub dark_frames: usize,
    /// Also write a smooth illumination series of this many frames (flat.tif).
    pub flat_frames: usize,
    /// Signal of the flat series at its centre (e⁻ per pixel).
    pub flat_level: f64,
    /// Random seed: the same seed gives the same sensor, emitters and noise.
    pub seed: u64,
    /// A split view (ratiometric multi-colour, Gaussian PSF, grid layout):
    /// each dye's photons split by its ratio between the halves, channel 2
    /// through the channel transform; also beads.tif for `calibrate split`.
    pub split: Option<SplitLayout>,
    /// Split ratios N₂/(N₁+N₂) of the simulated dyes (--split).
    pub dyes: Vec<f64>,
    /// Channel transform (--split): channel 2 → 1 shift (px).
    pub channel_shift: (f64, f64),
    /// Channel transform: rotation of channel 2 → 1 (degrees).
    pub channel_rotation: f64,
    /// Channel transform: scale of channel 2 → 1.
    pub channel_scale: f64,
    /// Bead frames for the registration (--split; beads at every emitter position).
    pub bead_frames: usize,
}

impl SimSpec {
    /// A simulation into the directory `out` with every other option at
    /// `smlm simulate`'s default.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        SimSpec {
            out: out.into(),
            size: (256, 256),
            frames: 200,
            pixel_size: 70.0,
            psf_fwhm: 230.0,
            psf: SimPsf::Gaussian,
            psf_file: None,
            z_range: (-400.0, 400.0),
            astigmatism: 80.0,
            beads: 0,
            bead_pairs: 2,
            bead_z_range: (-1000.0, 1000.0),
            bead_z_step: 20.0,
            bead_photons: 10000.0,
            dim_beads: 0,
            dim_fraction: 0.05,
            na: 1.47,
            wavelength: 700.0,
            photons: (1000.0, 1000.0),
            background: (20.0, 20.0),
            layout: SimLayout::Grid,
            spacing: 16.0,
            density: 20.0,
            min_distance: 8.0,
            on_probability: 1.0,
            margin: 8.0,
            gain: 0.5,
            read_noise: 1.5,
            noisy_fraction: 0.01,
            flat_sd: 0.004,
            hot_fraction: 1e-4,
            uniform: false,
            bad_pixel_read_noise: None,
            bad_pixel_offset: None,
            bad_pixel_at: (-2, 0),
            dark_frames: 0,
            flat_frames: 0,
            flat_level: 5000.0,
            seed: 1,
            split: None,
            dyes: vec![0.3, 0.7],
            channel_shift: (2.7, -1.6),
            channel_rotation: 0.3,
            channel_scale: 1.004,
            bead_frames: 10,
        }
    }

    /// The first lines of a simulated movie's record (`localize` takes
    /// its pixel size from it): who made it, how, and its size.
    pub fn movie_record(&self, command: &str) -> smlm_io::Record {
        let mut rec = smlm_io::Record::new();
        rec.set("smlm", env!("CARGO_PKG_VERSION"))
            .set("command", command)
            .set("simulated", true)
            .set("Pixelsize", self.pixel_size)
            .set("Width", self.size.0)
            .set("Height", self.size.1)
            .set("Frames", self.frames);
        rec
    }

    /// Sets the option `name` (its long name with `_`). Err: an unknown
    /// name, or a value it cannot take.
    pub fn set(&mut self, name: &str, v: &Opt) -> Result<(), String> {
        let n = name;
        match n {
            "out" => return Err("'out' is not an option here (it is an argument of the call itself)".into()),
            "size" => self.size = v.with(n, parse_size)?,
            "frames" => self.frames = v.whole(n)?,
            "pixel_size" => self.pixel_size = v.number(n)?,
            "psf_fwhm" => self.psf_fwhm = v.number(n)?,
            "psf" => {
                self.psf = v.with(n, |t| {
                    SimPsf::parse(t).ok_or_else(|| "expected gaussian, scalar, astigmatic, pupil or spline".into())
                })?
            }
            "psf_file" => self.psf_file = Some(v.text(n)?.into()),
            "z_range" => self.z_range = v.with(n, parse_range)?,
            "astigmatism" => self.astigmatism = v.number(n)?,
            "beads" => self.beads = v.whole(n)?,
            "bead_pairs" => self.bead_pairs = v.whole(n)?,
            "bead_z_range" => self.bead_z_range = v.with(n, parse_range)?,
            "bead_z_step" => self.bead_z_step = v.number(n)?,
            "bead_photons" => self.bead_photons = v.number(n)?,
            "dim_beads" => self.dim_beads = v.whole(n)?,
            "dim_fraction" => self.dim_fraction = v.number(n)?,
            "na" => self.na = v.number(n)?,
            "wavelength" => self.wavelength = v.number(n)?,
            "photons" => self.photons = v.with(n, parse_range)?,
            "background" => self.background = v.with(n, parse_range)?,
            "layout" => {
                self.layout = v.with(n, |t| match t {
                    "grid" => Ok(SimLayout::Grid),
                    "random" => Ok(SimLayout::Random),
                    _ => Err("expected grid or random".into()),
                })?
            }
            "spacing" => self.spacing = v.number(n)?,
            "density" => self.density = v.number(n)?,
            "min_distance" => self.min_distance = v.number(n)?,
            "on_probability" => self.on_probability = v.number(n)?,
            "margin" => self.margin = v.number(n)?,
            "gain" => self.gain = v.number(n)?,
            "read_noise" => self.read_noise = v.number(n)?,
            "noisy_fraction" => self.noisy_fraction = v.number(n)?,
            "flat_sd" => self.flat_sd = v.number(n)?,
            "hot_fraction" => self.hot_fraction = v.number(n)?,
            "uniform" => self.uniform = v.flag(n)?,
            "bad_pixel_read_noise" => self.bad_pixel_read_noise = Some(v.number(n)?),
            "bad_pixel_offset" => self.bad_pixel_offset = Some(v.number(n)?),
            "bad_pixel_at" => self.bad_pixel_at = v.with(n, parse_offset)?,
            "dark_frames" => self.dark_frames = v.whole(n)?,
            "flat_frames" => self.flat_frames = v.whole(n)?,
            "flat_level" => self.flat_level = v.number(n)?,
            "seed" => self.seed = v.whole(n)?,
            "split" => self.split = Some(v.with(n, crate::spec::parse_split)?),
            "dyes" => self.dyes = v.numbers(n)?,
            "channel_shift" => self.channel_shift = v.with(n, parse_shift)?,
            "channel_rotation" => self.channel_rotation = v.number(n)?,
            "channel_scale" => self.channel_scale = v.number(n)?,
            "bead_frames" => self.bead_frames = v.whole(n)?,
            _ => {
                return Err(format!(
                    "unexpected option '{n}' (the options are those of `smlm simulate --help`)"
                ))
            }
        }
        Ok(())
    }
}
