//! A seeded sCMOS simulator (paper §4).
//!
//! Camera: per-pixel offset (ADU), read noise with a long tail like the
//! paper's Fig. 1b, sensitivity (flat field), and hot pixels whose dark
//! current adds to the offset with noise variance equal to the dark signal.
//! Frames: Poisson shot noise of sensitivity × (PSF + background) plus the
//! dark signal, plus Gaussian read noise, converted to ADU by the gain and
//! rounded to uint16. Every frame has its own random stream derived from
//! (seed, frame), so any frame can be made on its own, in any order.
//!
//! PSFs: the pixel-integrated Gaussian, the in-focus high-NA scalar PSF
//! ([`ScalarPsf`]), the astigmatic Gaussian of a calibration, and a scalar
//! pupil-function PSF with exact defocus, astigmatism and spherical
//! aberration ([`PupilPsf`]), a 3-D ground truth that is neither a
//! Gaussian nor a spline; with it, simulated bead z-stacks for PSF
//! calibration ([`BeadStack`]). Structures: DNA-PAINT movies of fixed
//! binding sites with binding kinetics and stage drift ([`PaintMovie`],
//! e.g. [`nanorulers`]). A scene as a movie that is rendered as it is read
//! ([`SimSource`]: any length, no file).

// Index loops mirror the maths; `!(a > b)` comparisons deliberately catch NaN.
#![allow(
    clippy::needless_range_loop,
    clippy::neg_cmp_op_on_partial_ord,
    clippy::nonminimal_bool
)]

pub mod beads;
pub mod camera;
pub mod paint;
pub mod pupil;
pub mod scalar;
pub mod scene;
pub mod source;
pub mod split;

pub use beads::{BeadStack, BeadStackSpec, BeadTruth};
pub use camera::{CameraSpec, SimCamera};
pub use paint::{nanorulers, OnEvent, PaintMovie, PaintSpec, Ruler, RulerSpec};
pub use pupil::{PupilPsf, PupilSpec};
pub use scalar::ScalarPsf;
pub use scene::{BadPixel, Layout, Psf, Scene, SceneSpec};
pub use source::SimSource;
pub use split::{SplitScene, SplitSpec, SplitTruth};

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

/// The random stream of one (seed, stream, index): independent of threads and order.
pub fn stream(seed: u64, stream: u64, index: u64) -> Xoshiro256PlusPlus {
    // SplitMix64-style mixing of the three numbers into one seed.
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    Xoshiro256PlusPlus::seed_from_u64(z ^ (z >> 31))
}
