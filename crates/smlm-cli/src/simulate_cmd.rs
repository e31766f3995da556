//! `smlm simulate`: an sCMOS movie with its truth and camera directory
//! ([`smlm_run::simulate`]), from the command line's flags.

use crate::args::*;
use crate::terminal::{outln, Terminal};
use anyhow::Result;
use smlm_run::simulate::{SimLayout, SimPsf, SimSpec};

impl SimulateArgs {
    /// The simulation these options ask for.
    pub fn spec(&self) -> SimSpec {
        SimSpec {
            out: self.out.clone(),
            size: self.size,
            frames: self.frames,
            pixel_size: self.pixel_size,
            psf_fwhm: self.psf_fwhm,
            psf: match self.psf {
                PsfArg::Gaussian => SimPsf::Gaussian,
                PsfArg::Scalar => SimPsf::Scalar,
                PsfArg::Astigmatic => SimPsf::Astigmatic,
                PsfArg::Pupil => SimPsf::Pupil,
                PsfArg::Spline => SimPsf::Spline,
            },
            psf_file: self.psf_file.clone(),
            z_range: self.z_range,
            astigmatism: self.astigmatism,
            beads: self.beads,
            bead_pairs: self.bead_pairs,
            bead_z_range: self.bead_z_range,
            bead_z_step: self.bead_z_step,
            bead_photons: self.bead_photons,
            dim_beads: self.dim_beads,
            dim_fraction: self.dim_fraction,
            na: self.na,
            wavelength: self.wavelength,
            photons: self.photons,
            background: self.background,
            layout: match self.layout {
                LayoutArg::Grid => SimLayout::Grid,
                LayoutArg::Random => SimLayout::Random,
            },
            spacing: self.spacing,
            density: self.density,
            min_distance: self.min_distance,
            on_probability: self.on_probability,
            margin: self.margin,
            gain: self.gain,
            read_noise: self.read_noise,
            noisy_fraction: self.noisy_fraction,
            flat_sd: self.flat_sd,
            hot_fraction: self.hot_fraction,
            uniform: self.uniform,
            bad_pixel_read_noise: self.bad_pixel_read_noise,
            bad_pixel_offset: self.bad_pixel_offset,
            bad_pixel_at: self.bad_pixel_at,
            dark_frames: self.dark_frames,
            flat_frames: self.flat_frames,
            flat_level: self.flat_level,
            seed: self.seed,
            split: self.split.map(SplitArg::layout),
            dyes: self.dyes.clone(),
            channel_shift: self.channel_shift,
            channel_rotation: self.channel_rotation,
            channel_scale: self.channel_scale,
            bead_frames: self.bead_frames,
        }
    }
}

pub fn simulate(a: SimulateArgs) -> Result<()> {
    for line in smlm_run::simulate::simulate(&a.spec(), &command_line(), &mut Terminal::default())? {
        outln!("{line}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// The flags' defaults are the library's: `smlm simulate` and
    /// `smlm.simulate` with no options simulate the same movie.
    #[test]
    fn defaults_are_the_librarys() {
        let Command::Simulate(a) = Cli::parse_from(["smlm", "simulate", "--out", "d"]).cmd else {
            panic!("not simulate")
        };
        assert_eq!(a.spec(), SimSpec::new("d"));
    }
}
