//! The run layer: one localization run, described by a [`RunSpec`], from
//! its files to its table and run record ([`localize`]), telling an
//! [`Events`] receiver what it does. The CLI and the Python package build
//! a spec and call this; neither orchestrates a run itself.
//!
//! | module | job |
//! |---|---|
//! | [`spec`] | the run's options, typed |
//! | [`options`] | options by name (Python's keywords), their rules |
//! | [`events`] | warnings, notes, lines and progress, to the caller |
//! | [`frames`] | a run over frames the caller holds, rows handed back (`smlm.localize`) |
//! | [`movie`] | the movie: opened, pixel size, sensor origin, hyperstack pages |
//! | [`camera`] | the camera maps for the movie's region, their hash |
//! | [`outputs`] | output paths checked before any work |
//! | [`crlb`] | the Cramér–Rao bound of a PSF model at given photons |
//! | [`config`] | the pipeline's settings; a PSF file's 3-D model |
//! | [`checks`] | the camera-noise check and the PSF width, told |
//! | [`partial`] | checkpoints, `--resume`, `--follow` |
//! | [`record`] | the run record |
//! | [`inputs`] | what a run read, fingerprinted for its record |
//! | [`rerun`] | a run replayed from its record |
//! | [`localize`](mod@localize) | a whole run |
//! | [`split`] | a split-view run |
//! | [`sim_spec`] | what a simulation is asked to make, typed |
//! | [`simulate`] | an sCMOS movie with its truth and camera (`smlm simulate`) |
//! | [`simulate_split`] | a split-view simulation |

pub mod camera;
pub mod checks;
pub mod config;
pub mod crlb;
pub mod events;
pub mod frames;
pub mod inputs;
pub mod localize;
pub mod movie;
pub mod options;
pub mod outputs;
pub mod partial;
pub mod record;
pub mod rerun;
pub mod sim_spec;
pub mod simulate;
pub mod simulate_split;
pub mod spec;
pub mod split;

pub use events::{Events, Stderr};
pub use localize::localize;
pub use rerun::rerun;
pub use spec::{Fwhm, Model3d, RunSpec};
