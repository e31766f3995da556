//! Simulated bead z-stacks for PSF calibration: point-like fluorescent
//! beads on a coverslip, the stage stepped through focus, one frame per
//! step, imaged with a [`PupilPsf`] and exposed through a [`SimCamera`].
//!
//! **z convention:** frame k images every bead at defocus
//! z_k + (the bead's own offset), z_k = `z_start_nm` + k·`z_step_nm`, with
//! z as in [`crate::pupil`] (z > 0: the bead farther from the objective
//! than the focal plane). With `z_step_nm` > 0, z increases with frame
//! order, and a bead with offset o is in focus at z_k = −o.
//!
//! Each bead sits a little above or below the others (`axial_jitter_nm`),
//! as beads on a real coverslip do, so a calibration must align the beads
//! in z before averaging them; and some beads have a close neighbour
//! (`n_pairs`), whose overlapping images a calibration must reject.
//! Beads are point sources: a 100–200 nm bead's own size is not modelled.
//! Nothing is written to disk.

use crate::camera::SimCamera;
use crate::pupil::PupilPsf;
use rand::RngExt;

/// What to simulate. Pixel coordinates: pixel (r, c) covers
/// [c, c+1) × [r, r+1) px, as in [`PupilPsf::render_add`].
#[derive(Debug, Clone, PartialEq)]
pub struct BeadStackSpec {
    /// Frame size (px); must equal the camera's.
    pub width: usize,
    pub height: usize,
    /// Isolated beads: at least `min_separation_px` from every other bead.
    pub n_beads: usize,
    /// Close pairs, two beads each (in addition to `n_beads`), their
    /// members `pair_distance_px` apart and `min_separation_px` from all
    /// other beads.
    pub n_pairs: usize,
    /// Range (px) of a pair's separation, drawn uniformly.
    pub pair_distance_px: (f64, f64),
    /// Photons (photo-electrons, e⁻) per bead per frame reaching the whole
    /// image plane; each bead is rendered in a `window_px` square around
    /// it and its light beyond is dropped (≈ 5 % in focus at 41 px, the
    /// faint wings of the aplanatic pupil's diffraction).
    pub photons: f64,
    /// The last `dim_beads` isolated beads get `dim_fraction`·`photons`:
    /// beads of one sample differ in brightness (size, dye load), and a
    /// calibration must use a dim one by its SNR, not cut it.
    pub dim_beads: usize,
    pub dim_fraction: f64,
    /// Background (e⁻ per pixel per frame), uniform.
    pub background_e: f64,
    /// Stage defocus of the first frame (nm) and its step per frame (nm).
    pub z_start_nm: f64,
    pub z_step_nm: f64,
    pub n_frames: usize,
    /// Smallest distance (px) between beads that are not a pair.
    pub min_separation_px: f64,
    /// Each bead's own height offset (nm), uniform in ±`axial_jitter_nm`.
    pub axial_jitter_nm: f64,
    /// Beads stay this far (px) from the frame's edges.
    pub margin_px: f64,
    /// Side (px) of the square each bead is rendered in (≤ the PSF's
    /// [`PupilPsf::max_window_px`]).
    pub window_px: usize,
    pub seed: u64,
}

impl Default for BeadStackSpec {
    /// 256 × 256 px, 20 isolated beads and 2 pairs (2–3 px), 10⁴ photons
    /// per bead per frame on 20 e⁻ background, z from −1 µm to +1 µm in
    /// 20 nm steps (101 frames), beads ≥ 20 px apart and ±50 nm in height,
    /// 12 px from the edges, rendered in 41 px squares.
    fn default() -> Self {
        BeadStackSpec {
            width: 256,
            height: 256,
            n_beads: 20,
            n_pairs: 2,
            pair_distance_px: (2.0, 3.0),
            photons: 10_000.0,
            dim_beads: 0,
            dim_fraction: 1.0,
            background_e: 20.0,
            z_start_nm: -1000.0,
            z_step_nm: 20.0,
            n_frames: 101,
            min_separation_px: 20.0,
            axial_jitter_nm: 50.0,
            margin_px: 12.0,
            window_px: 41,
            seed: 1,
        }
    }
}

/// One bead's truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeadTruth {
    /// Position (px, frame coordinates).
    pub x_px: f64,
    pub y_px: f64,
    /// Height offset (nm): its defocus in frame k is z_k + `z_offset_nm`.
    pub z_offset_nm: f64,
    /// Index of its close neighbour, if it is one of a pair.
    pub partner: Option<usize>,
}

impl BeadTruth {
    pub fn is_paired(&self) -> bool {
        self.partner.is_some()
    }
}

/// A placed bead sample: the spec and every bead's truth. Frames are made
/// on demand, each from its own random stream, so any frame can be made
/// alone and in any order.
#[derive(Debug, Clone)]
pub struct BeadStack {
    pub spec: BeadStackSpec,
    /// Pairs first (members adjacent), then the isolated beads.
    pub beads: Vec<BeadTruth>,
}

/// Random streams of this module (see [`crate::stream`]).
const STREAM_PLACE: u64 = 20;
const STREAM_FRAME: u64 = 21;

impl BeadStack {
    /// Checks the spec and places the beads. Errors describe impossible
    /// requests (e.g. more beads than fit `min_separation_px` apart).
    pub fn new(spec: BeadStackSpec) -> Result<BeadStack, String> {
        let s = &spec;
        let fin = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!("{name} must be finite, got {v}"))
            }
        };
        for (name, v) in [
            ("z start (nm)", s.z_start_nm),
            ("z step (nm)", s.z_step_nm),
            ("photons", s.photons),
            ("dim fraction", s.dim_fraction),
            ("background (e⁻)", s.background_e),
            ("axial jitter (nm)", s.axial_jitter_nm),
            ("margin (px)", s.margin_px),
        ] {
            fin(name, v)?;
        }
        if s.width == 0 || s.height == 0 || s.n_frames == 0 {
            return Err("width, height and the number of frames must be at least 1".into());
        }
        if s.n_beads + s.n_pairs == 0 {
            return Err("a bead stack needs at least one bead".into());
        }
        if s.dim_beads > s.n_beads || s.dim_fraction < 0.0 {
            return Err(format!(
                "{} dim beads of {} isolated ones, at {} of the photons: at most all, at a fraction ≥ 0",
                s.dim_beads, s.n_beads, s.dim_fraction
            ));
        }
        if s.photons < 0.0 || s.background_e < 0.0 || s.axial_jitter_nm < 0.0 || s.margin_px < 0.0 {
            return Err("photons, background, axial jitter and margin must be ≥ 0".into());
        }
        if s.window_px == 0 {
            return Err("the render window must be at least 1 px".into());
        }
        let (dlo, dhi) = s.pair_distance_px;
        if s.n_pairs > 0 && !(dlo > 0.0 && dhi >= dlo && dhi < s.min_separation_px) {
            return Err(format!(
                "pair distances ({dlo}–{dhi} px) must be positive, ordered and below the minimum separation ({} px)",
                s.min_separation_px
            ));
        }
        if !(s.min_separation_px >= 0.0 && s.min_separation_px.is_finite()) {
            return Err(format!(
                "minimum separation must be ≥ 0 px, got {}",
                s.min_separation_px
            ));
        }
        let (w, h, m) = (s.width as f64, s.height as f64, s.margin_px);
        if !(w - 2.0 * m > 0.0 && h - 2.0 * m > 0.0) {
            return Err(format!("a {m} px margin leaves no room in a {w}×{h} px frame"));
        }
        // Random sequential packing fills at most ~half the area with
        // discs of diameter min_separation; a pair takes about one disc.
        let discs = (s.n_beads + s.n_pairs) as f64;
        let area = (w - 2.0 * m) * (h - 2.0 * m);
        let disc = std::f64::consts::FRAC_PI_4 * s.min_separation_px.powi(2);
        if discs * disc > 0.5 * area {
            return Err(format!(
                "{} beads and {} pairs do not fit {} px apart in {w}×{h} px with a {m} px margin (at most ~{:.0})",
                s.n_beads,
                s.n_pairs,
                s.min_separation_px,
                0.5 * area / disc
            ));
        }

        let mut rng = crate::stream(s.seed, STREAM_PLACE, 0);
        let mut beads: Vec<BeadTruth> = Vec::new();
        let inside = |x: f64, y: f64| x >= m && x <= w - m && y >= m && y <= h - m;
        let sep2 = s.min_separation_px * s.min_separation_px;
        let free = |beads: &[BeadTruth], x: f64, y: f64| {
            beads
                .iter()
                .all(|b| (b.x_px - x).powi(2) + (b.y_px - y).powi(2) >= sep2)
        };
        let tries_max = 10_000 * (s.n_beads + s.n_pairs);
        let mut tries = 0;
        let jitter = |rng: &mut rand_xoshiro::Xoshiro256PlusPlus| s.axial_jitter_nm * (2.0 * rng.random::<f64>() - 1.0);
        while beads.len() < 2 * s.n_pairs {
            tries += 1;
            if tries > tries_max {
                return Err(format!("could not place {} bead pairs; lower the density", s.n_pairs));
            }
            let x = m + (w - 2.0 * m) * rng.random::<f64>();
            let y = m + (h - 2.0 * m) * rng.random::<f64>();
            let d = dlo + (dhi - dlo) * rng.random::<f64>();
            let phi = 2.0 * std::f64::consts::PI * rng.random::<f64>();
            let (x2, y2) = (x + d * phi.cos(), y + d * phi.sin());
            if !inside(x2, y2) || !free(&beads, x, y) || !free(&beads, x2, y2) {
                continue;
            }
            let i = beads.len();
            let (z1, z2) = (jitter(&mut rng), jitter(&mut rng));
            beads.push(BeadTruth {
                x_px: x,
                y_px: y,
                z_offset_nm: z1,
                partner: Some(i + 1),
            });
            beads.push(BeadTruth {
                x_px: x2,
                y_px: y2,
                z_offset_nm: z2,
                partner: Some(i),
            });
        }
        while beads.len() < 2 * s.n_pairs + s.n_beads {
            tries += 1;
            if tries > tries_max {
                return Err(format!(
                    "could not place {} beads {} px apart; lower the density",
                    s.n_beads, s.min_separation_px
                ));
            }
            let x = m + (w - 2.0 * m) * rng.random::<f64>();
            let y = m + (h - 2.0 * m) * rng.random::<f64>();
            if !free(&beads, x, y) {
                continue;
            }
            let z = jitter(&mut rng);
            beads.push(BeadTruth {
                x_px: x,
                y_px: y,
                z_offset_nm: z,
                partner: None,
            });
        }
        Ok(BeadStack { spec, beads })
    }

    /// The stage defocus of frame k (nm): `z_start_nm` + k·`z_step_nm`.
    pub fn frame_z_nm(&self, k: usize) -> f64 {
        self.spec.z_start_nm + k as f64 * self.spec.z_step_nm
    }

    /// Bead `i`'s photons per frame (e⁻): `photons`, or `dim_fraction` of
    /// it for the last `dim_beads` beads.
    pub fn photons_of(&self, i: usize) -> f64 {
        let s = &self.spec;
        if i + s.dim_beads >= self.beads.len() {
            s.photons * s.dim_fraction
        } else {
            s.photons
        }
    }

    /// Bead `i`'s defocus in frame k (nm).
    pub fn defocus_nm(&self, i: usize, k: usize) -> f64 {
        self.frame_z_nm(k) + self.beads[i].z_offset_nm
    }

    /// The (fractional) frame index at which bead `i` is in focus, where
    /// its defocus is 0 (`None` for a zero z step).
    pub fn focus_frame(&self, i: usize) -> Option<f64> {
        let s = &self.spec;
        (s.z_step_nm != 0.0).then(|| (-self.beads[i].z_offset_nm - s.z_start_nm) / s.z_step_nm)
    }

    fn check(&self, psf: &PupilPsf, k: usize, len: usize) -> Result<(), String> {
        let s = &self.spec;
        if k >= s.n_frames {
            return Err(format!("frame {k} is beyond the stack's {} frames", s.n_frames));
        }
        if len != s.width * s.height {
            return Err(format!(
                "the output has {len} pixels for a {}×{} px frame",
                s.width, s.height
            ));
        }
        if s.window_px > psf.max_window_px() {
            return Err(format!(
                "a {} px window exceeds the PSF's alias period ({} px); lower window_px or raise pupil_samples",
                s.window_px,
                psf.max_window_px()
            ));
        }
        Ok(())
    }

    /// Frame k without noise: expected photo-electrons per pixel (e⁻,
    /// before the camera's sensitivity), background included; `out` has
    /// width·height values, row-major.
    pub fn expected_frame(&self, psf: &PupilPsf, k: usize, out: &mut [f64]) -> Result<(), String> {
        self.check(psf, k, out.len())?;
        let s = &self.spec;
        let (fw, fh) = (s.width as i64, s.height as i64);
        out.iter_mut().for_each(|v| *v = s.background_e);
        let half = (s.window_px / 2) as i64;
        let mut win = Vec::new();
        for (i, b) in self.beads.iter().enumerate() {
            // The window around the bead's pixel, clipped to the frame:
            // light falling off the sensor is lost.
            let c0 = (b.x_px.floor() as i64 - half).max(0);
            let r0 = (b.y_px.floor() as i64 - half).max(0);
            let c1 = (b.x_px.floor() as i64 - half + s.window_px as i64).min(fw);
            let r1 = (b.y_px.floor() as i64 - half + s.window_px as i64).min(fh);
            if c1 <= c0 || r1 <= r0 {
                continue;
            }
            let (ww, hh) = ((c1 - c0) as usize, (r1 - r0) as usize);
            win.clear();
            win.resize(ww * hh, 0.0);
            psf.render_add(
                b.x_px - c0 as f64,
                b.y_px - r0 as f64,
                self.defocus_nm(i, k),
                self.photons_of(i),
                ww,
                hh,
                &mut win,
            )?;
            for r in 0..hh {
                let row = (r0 as usize + r) * s.width + c0 as usize;
                for (o, v) in out[row..row + ww].iter_mut().zip(&win[r * ww..(r + 1) * ww]) {
                    *o += v;
                }
            }
        }
        Ok(())
    }

    /// Frame k as the camera reads it: raw uint16 ADU with the camera's
    /// per-pixel offset, gain, sensitivity, dark signal and read noise
    /// ([`SimCamera::expose`]). Deterministic from (seed, k).
    pub fn render_frame(&self, psf: &PupilPsf, cam: &SimCamera, k: usize, out: &mut [u16]) -> Result<(), String> {
        let s = &self.spec;
        if cam.width != s.width || cam.height != s.height {
            return Err(format!(
                "the camera is {}×{} px, the bead stack {}×{} px",
                cam.width, cam.height, s.width, s.height
            ));
        }
        let mut mu = vec![0.0; s.width * s.height];
        self.check(psf, k, out.len())?;
        self.expected_frame(psf, k, &mut mu)?;
        let mut rng = crate::stream(s.seed, STREAM_FRAME, k as u64);
        cam.expose(&mu, &mut rng, out);
        Ok(())
    }

    /// All frames, in order (frame k at index k).
    pub fn render(&self, psf: &PupilPsf, cam: &SimCamera) -> Result<Vec<Vec<u16>>, String> {
        (0..self.spec.n_frames)
            .map(|k| {
                let mut f = vec![0u16; self.spec.width * self.spec.height];
                self.render_frame(psf, cam, k, &mut f).map(|_| f)
            })
            .collect()
    }
}
