//! PSF calibration from a bead z-stack (issue 11 §1): sub-resolution beads
//! imaged while the stage steps in z, one frame per step, corrected with the
//! camera maps (eq. 3) and weighted by their noise (eq. 9).
//!
//! 1. Beads are found on the stack's mean image (smoothed), away from the
//!    frame edge and from each other; one is enough (a crop around it, the
//!    window shrunk to fit unless given). Each bead's SNR near focus gives
//!    its weight, SNR², in every average and fit below: a dim bead is used
//!    for what its photons carry, not cut.
//! 2. Every plane of every bead is fitted with the elliptical Gaussian
//!    ([`Gauss2dElliptic`], WLS): σₓ and σ_y against frame.
//! 3. Each bead's focus, the plane where σₓ = σ_y, aligns the beads in z
//!    (beads sit at slightly different heights); z = 0 is their mean focus
//!    unless the user gives the z of the first frame.
//! 4. The astigmatic model: the pooled widths against z, one defocus curve
//!    per axis, σ(z) = σ₀·√(1 + u² + A·u³ + B·u⁴), u = (z − c)/d (Huang et
//!    al., Science 2008), by Levenberg–Marquardt.
//! 5. The spline: each bead's background-free image stack is resampled onto
//!    a common grid — in z at the calibration's planes, laterally so that
//!    the bead sits on a pixel centre — by cubic B-spline interpolation,
//!    scaled by the bead's photons, and averaged over the beads (Li et al.,
//!    Nat. Methods 2018); beads that disagree with the average (a neighbour,
//!    an aggregate) are left out and the average made again; a Whittaker
//!    smoother along z (about 40 nm wide). Each sample is then the fraction of an
//!    emitter's photons in that pixel.
//! 6. With two beads or more, each is localized with the spline of the
//!    others (leave one out): its z RMSE beside its CRLB; with one, a
//!    warning and the z CRLB its photons support.

use smlm_core::{CameraRoi, FrameSource};
use smlm_fit::{fit, AstigCalibration, DefocusCurve, FitStatus, Gauss2dElliptic, LmConfig, PsfModel, Roi, Wls};

use crate::PipelineError;

/// Options of a bead calibration.
#[derive(Debug, Clone)]
pub struct BeadCalibConfig {
    /// Distance between the stack's planes (nm); z increases with frame order.
    pub z_step_nm: f64,
    /// z (nm) of the first frame; `None`: chosen so that z = 0 where σₓ = σ_y
    /// (the beads' mean focus).
    pub z_first_nm: Option<f64>,
    /// Only this z range (nm) is calibrated, if given (within the stack's).
    pub z_range_nm: Option<(f64, f64)>,
    /// Half side of the spline's window (px): it is (2·half + 1)² pixels.
    pub half_px: usize,
    /// `half_px` is a default, not the user's choice: it shrinks (to 3 px at
    /// least) when no bead's window fits the stack at it (a crop around one
    /// bead), with a note saying so.
    pub half_auto: bool,
    /// Smoothing of the spline along z: the width (nm) of a Whittaker
    /// smoother (0: none); the beads' photon noise in each plane would
    /// otherwise make z jitter.
    pub z_smooth_nm: f64,
}

impl Default for BeadCalibConfig {
    fn default() -> Self {
        BeadCalibConfig {
            z_step_nm: 20.0,
            z_first_nm: None,
            z_range_nm: None,
            half_px: 8,
            half_auto: true,
            z_smooth_nm: 40.0,
        }
    }
}

/// Why a bead found on the stack was left out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Its window reaches beyond the frame.
    Edge,
    /// Another bead lies within reach of its window.
    Neighbour,
    /// Too few planes gave a trustworthy fit.
    FewPlanes,
    /// σₓ − σ_y never changes sign: no astigmatic focus.
    NoFocus,
    /// Its position wanders more than a pixel from the window's centre.
    OffCentre,
    /// Much brighter or dimmer than the other beads (an aggregate, a speck).
    Brightness,
    /// Its image disagrees with the average of the beads.
    Shape,
}

impl Rejection {
    pub fn describe(self) -> &'static str {
        match self {
            Rejection::Edge => "too close to the frame edge",
            Rejection::Neighbour => "a neighbour within its window",
            Rejection::FewPlanes => "too few planes fitted",
            Rejection::NoFocus => "σx and σy never cross",
            Rejection::OffCentre => "off the window's centre",
            Rejection::Brightness => "brightness unlike the others",
            Rejection::Shape => "image unlike the average",
        }
    }
}

/// One bead: where it is and what became of it.
#[derive(Debug, Clone)]
pub struct Bead {
    /// Position in the frame (px, pixel centres at +0.5).
    pub x_px: f64,
    pub y_px: f64,
    /// Its focus (σₓ = σ_y) relative to the beads' mean focus (nm).
    pub z_offset_nm: f64,
    /// Photons per frame (e⁻) in its window near focus.
    pub photons: f64,
    /// Background (e⁻/px) around it.
    pub background_e: f64,
    /// Its signal-to-noise ratio near focus: photons / √(Σ ε²) over its
    /// window (ε² the eq. 9 noise, e⁻²). The beads are averaged with
    /// weights SNR² (inverse variance), so a dim bead is used, not cut.
    pub snr: f64,
    pub rejected: Option<Rejection>,
}

/// One used bead localized (MLE, its planes in the calibrated range) with
/// the spline made from the *other* beads: an honest check of the
/// calibration, which a bead's own spline cannot give.
#[derive(Debug, Clone, Copy)]
pub struct LeaveOneOut {
    /// Index into [`BeadCalibration::beads`].
    pub bead: usize,
    /// Planes fitted.
    pub planes: usize,
    /// z RMSE (nm) against the planes' z, the bead's mean error taken out:
    /// the check cannot know a bead's own height better than its planes
    /// say (its mean error is in `z_offset_nm`).
    pub z_rmse_nm: f64,
    /// The mean z error (nm): how far the calibration put its height.
    pub z_offset_nm: f64,
    /// RMS of the fits' z CRLB (nm): what its photons allow.
    pub z_crlb_nm: f64,
}

/// A bead plane's widths at the bead's own z (for the curves' plot).
#[derive(Debug, Clone, Copy)]
pub struct WidthPoint {
    pub bead: usize,
    /// The bead's weight in the curves' fit (its SNR²).
    pub weight: f64,
    pub z_nm: f64,
    pub sigma_x_px: f64,
    pub sigma_y_px: f64,
}

/// The PSF sampled for the spline model: sample (i, j, k) is the fraction
/// of an emitter's photons in the pixel centred (i − half, j − half) px
/// from it, the emitter at z = z0_nm + k·z_step_nm; [z][y][x].
#[derive(Debug, Clone)]
pub struct PsfSamples {
    pub nx: usize,
    pub ny: usize,
    pub nz: usize,
    pub z0_nm: f64,
    pub z_step_nm: f64,
    pub data: Vec<f32>,
}

impl PsfSamples {
    /// The samples as the fitter's interpolated PSF.
    fn spline3d(&self) -> Result<smlm_fit::Spline3d, PipelineError> {
        let vol = smlm_fit::PsfVolume {
            nx: self.nx,
            ny: self.ny,
            nz: self.nz,
            z0_nm: self.z0_nm,
            z_step_nm: self.z_step_nm,
            data: self.data.clone(),
        };
        smlm_fit::Spline3d::from_volume(&vol).map_err(PipelineError::Config)
    }
}

/// What a calibration found.
#[derive(Debug, Clone)]
pub struct BeadCalibration {
    pub astig: AstigCalibration,
    pub spline: PsfSamples,
    pub beads: Vec<Bead>,
    /// The widths of the beads used, against z.
    pub widths: Vec<WidthPoint>,
    /// z (nm) of the stack's first frame on the calibration's axis.
    pub z_first_nm: f64,
    /// RMS of the widths about the curves (nm).
    pub curve_residual_rms_nm: f64,
    /// RMS of the used beads' images about the average, relative to its peak.
    pub spline_residual_rms: f64,
    /// Each model refitted to the beads' planes: z error against z.
    pub z_errors: ModelZErrors,
    /// The spline's half side (px) used: `half_px`, or smaller to fit the stack.
    pub half_px: usize,
    /// With ≥ 2 beads used: each localized with the others' spline.
    pub leave_one_out: Vec<LeaveOneOut>,
    /// What the user should know (e.g. the window shrunk to fit).
    pub notes: Vec<String>,
    /// What limits the calibration (e.g. one bead: no cross-check).
    pub warnings: Vec<String>,
}

/// The z errors (nm) of both models refitted (MLE) to the planes of the
/// beads used, binned by the planes' z: what a localization with each model
/// gets wrong on this PSF at the beads' brightness.
#[derive(Debug, Clone, Default)]
pub struct ModelZErrors {
    /// z of each bin (nm).
    pub z_nm: Vec<f64>,
    /// Mean error of each bin (nm), astigmatic and spline.
    pub astig_bias_nm: Vec<f64>,
    pub spline_bias_nm: Vec<f64>,
    /// RMS error over all planes (nm).
    pub astig_rms_nm: f64,
    pub spline_rms_nm: f64,
    /// The z precision the beads' photons support under the spline: the
    /// RMS of the fits' z CRLB over all planes, and over the planes within
    /// half a step of z = 0 (nm).
    pub spline_crlb_rms_nm: f64,
    pub spline_crlb_focus_nm: f64,
}

impl BeadCalibration {
    pub fn used(&self) -> usize {
        self.beads.iter().filter(|b| b.rejected.is_none()).count()
    }
}

/// The most a stack may take in memory (corrected frames, 4 bytes a pixel).
const MAX_STACK_BYTES: usize = 4 << 30;

/// Calibrates both 3-D models from a bead stack `src` on the camera region
/// `cam` (its maps cropped to the stack), `pixel_nm` the pixel size (nm).
/// `progress(done, total)` counts frames read, then bead planes fitted.
pub fn calibrate_beads<S: FrameSource>(
    src: &mut S,
    cam: &CameraRoi,
    pixel_nm: f64,
    cfg: &BeadCalibConfig,
    mut progress: impl FnMut(&str, usize, usize),
) -> Result<BeadCalibration, PipelineError> {
    let bad = |m: String| PipelineError::Config(m);
    if !(cfg.z_step_nm.is_finite() && cfg.z_step_nm > 0.0) {
        return Err(bad(format!(
            "--z-step must be a positive number of nm, got {}",
            cfg.z_step_nm
        )));
    }
    if !(cfg.z_smooth_nm.is_finite() && (0.0..=500.0).contains(&cfg.z_smooth_nm)) {
        return Err(bad(format!("--z-smooth must be 0 to 500 nm, got {}", cfg.z_smooth_nm)));
    }
    if !(3..=24).contains(&cfg.half_px) {
        return Err(bad(format!("--half must be 3 to 24 px, got {}", cfg.half_px)));
    }
    let (w, h, nf) = (src.width(), src.height(), src.len());
    if (cam.width, cam.height) != (w, h) {
        return Err(bad(format!(
            "the camera region is {}×{} px but the stack's frames are {w}×{h}",
            cam.width, cam.height
        )));
    }
    if nf < 8 {
        return Err(bad(format!("a bead stack needs at least 8 planes, got {nf}")));
    }
    if nf.saturating_mul(w * h).saturating_mul(8) > MAX_STACK_BYTES {
        return Err(bad(format!(
            "the stack ({nf} frames of {w}×{h} px) is larger than the {} GB a calibration holds in memory: crop it",
            MAX_STACK_BYTES >> 30
        )));
    }
    // Corrected frames d (e⁻) and their noise ε² (e⁻²).
    let n = w * h;
    let (mut d, mut e2) = (vec![0.0f32; nf * n], vec![0.0f32; nf * n]);
    let mut raw = vec![0.0f32; n];
    for k in 0..nf {
        if smlm_core::cancel::requested() {
            return Err(PipelineError::Interrupted);
        }
        src.read(k, &mut raw)
            .map_err(|err| PipelineError::Frame { index: k, err })?;
        cam.correct_and_noise(&raw, &mut d[k * n..(k + 1) * n], &mut e2[k * n..(k + 1) * n]);
        // Saturated pixels carry no weight, as in localize.
        for (i, &r) in raw.iter().enumerate() {
            if r >= cam.saturation_adu {
                e2[k * n + i] = smlm_core::camera::BLEMISH_VARIANCE_E2;
            }
        }
        progress("reading", k + 1, nf);
    }
    let stack = Stack { w, h, nf, d, e2 };
    let mut notes = Vec::new();
    let mut warnings = Vec::new();
    let mut hs = cfg.half_px;
    let mut beads = find_beads(&stack, hs + 2);
    if beads.is_empty() {
        return Err(bad("no beads found in the stack".into()));
    }
    // A crop around one bead (the layout spline tools ship) may be too
    // small for the default window: the largest window that fits a bead.
    if cfg.half_auto && beads.iter().all(|b| b.rejected == Some(Rejection::Edge)) {
        if let Some((h2, b2)) = (3..hs)
            .rev()
            .map(|h2| (h2, find_beads(&stack, h2 + 2)))
            .find(|(_, b2)| b2.iter().any(|b| b.rejected.is_none()))
        {
            notes.push(format!(
                "--half shrunk from {hs} to {h2} px: a {s}×{s} px window (+ 2 px for the fits) is the largest that fits around a bead of this {w}×{h} px stack; give --half to choose",
                s = 2 * h2 + 1
            ));
            hs = h2;
            beads = b2;
        }
    }
    let big = hs + 2;
    let side = 2 * big + 1;
    // Per bead, per plane: the elliptical Gaussian.
    let total = beads.iter().filter(|b| b.rejected.is_none()).count() * nf;
    let mut done = 0;
    let mut fits: Vec<Vec<Option<[f64; 6]>>> = Vec::with_capacity(beads.len());
    let mut model = Gauss2dElliptic::new(1.5);
    let lm = LmConfig::default();
    let (mut dr, mut wr, mut rr) = (
        vec![0.0f32; side * side],
        vec![0.0f32; side * side],
        vec![0.0f32; side * side],
    );
    for b in &beads {
        let mut per = vec![None; nf];
        if b.rejected.is_none() {
            let (c0, r0) = (b.x_px as usize - big, b.y_px as usize - big);
            for (k, slot) in per.iter_mut().enumerate() {
                stack.window(k, c0, r0, side, cam, &mut dr, &mut wr, &mut rr);
                let roi = Roi {
                    width: side,
                    height: side,
                    data: &dr,
                    weight: &wr,
                    rn_var_e2: &rr,
                };
                let s = model.start(&roi, big as f64 + 0.5, big as f64 + 0.5);
                let out = fit::<_, Wls, 6>(&mut model, &roi, s, &lm);
                if out.status == FitStatus::Converged && !model.at_bound(&out.theta, side, side) {
                    *slot = Some(out.theta);
                }
                done += 1;
                progress("fitting", done, total);
            }
        }
        fits.push(per);
    }
    // Focus of each bead, where σₓ − σ_y changes sign nearest its brightest plane.
    let mut focus_frame = vec![f64::NAN; beads.len()];
    for (i, b) in beads.iter_mut().enumerate() {
        if b.rejected.is_some() {
            continue;
        }
        let good = fits[i].iter().filter(|f| f.is_some()).count();
        if good < nf / 2 || good < 8 {
            b.rejected = Some(Rejection::FewPlanes);
            continue;
        }
        match crossing(&fits[i]) {
            Some(f) => focus_frame[i] = f,
            None => {
                b.rejected = Some(Rejection::NoFocus);
                continue;
            }
        }
        // Position and photons from the planes within ± 3 of focus.
        let near: Vec<[f64; 6]> = fits[i]
            .iter()
            .enumerate()
            .filter(|(k, _)| (*k as f64 - focus_frame[i]).abs() <= 3.0)
            .filter_map(|(_, f)| *f)
            .collect();
        if near.len() < 3 {
            b.rejected = Some(Rejection::FewPlanes);
            continue;
        }
        let med = |p: usize| median(near.iter().map(|t| t[p]).collect());
        let (xr, yr) = (med(0), med(1));
        if (xr - (big as f64 + 0.5)).abs() > 1.2 || (yr - (big as f64 + 0.5)).abs() > 1.2 {
            b.rejected = Some(Rejection::OffCentre);
            continue;
        }
        b.x_px = b.x_px.floor() - big as f64 + xr;
        b.y_px = b.y_px.floor() - big as f64 + yr;
        // Background: the median of the window's border pixels in the
        // planes near focus, where the spot is compact (a Gaussian's fitted
        // background takes in the wings of a real PSF). Photons: the
        // window's light above it near focus — not the Gaussian's N.
        let (c0, r0) = (b.x_px.floor() as usize - big, b.y_px.floor() as usize - big);
        let near_focus = |k: usize, r: f64| (k as f64 - focus_frame[i]).abs() <= r;
        let mut border = Vec::new();
        for k in (0..nf).filter(|&k| near_focus(k, 5.0)) {
            for r in 0..side {
                for c in 0..side {
                    if r == 0 || c == 0 || r == side - 1 || c == side - 1 {
                        border.push(stack.at(k, c0 + c, r0 + r));
                    }
                }
            }
        }
        let bg = median(border);
        b.background_e = bg;
        let sums: Vec<f64> = (0..nf)
            .filter(|&k| near_focus(k, 3.0))
            .map(|k| {
                let mut sum = 0.0;
                for r in 0..side {
                    for c in 0..side {
                        sum += stack.at(k, c0 + c, r0 + r) - bg;
                    }
                }
                sum
            })
            .collect();
        b.photons = median(sums);
        // Noise of the window's sum near focus: Σ ε² (e⁻²).
        let var: Vec<f64> = (0..nf)
            .filter(|&k| near_focus(k, 3.0))
            .map(|k| {
                let mut v = 0.0;
                for r in 0..side {
                    for c in 0..side {
                        v += stack.var(k, c0 + c, r0 + r);
                    }
                }
                v
            })
            .collect();
        b.snr = b.photons / median(var).max(1e-12).sqrt();
        if !(b.snr.is_finite() && b.snr > 0.0) {
            b.rejected = Some(Rejection::FewPlanes);
        }
    }
    // Aggregates and close pairs: much brighter than the median bead (a
    // pair looks like one bead twice as bright). Dim beads stay: a bead's
    // weight is its SNR², so a dim one adds what its photons carry; a speck
    // unlike a bead is left out by its shape below.
    let used = |beads: &[Bead]| -> Vec<usize> { (0..beads.len()).filter(|&i| beads[i].rejected.is_none()).collect() };
    if used(&beads).len() >= 3 {
        let typical = median(used(&beads).iter().map(|&i| beads[i].photons).collect());
        for &i in &used(&beads) {
            if beads[i].photons > 1.6 * typical {
                beads[i].rejected = Some(Rejection::Brightness);
            }
        }
    }
    if used(&beads).is_empty() {
        let hint = if !cfg.half_auto && beads.iter().all(|b| b.rejected == Some(Rejection::Edge)) {
            format!("; --half {hs} is too large for this {w}×{h} px stack: try a smaller one")
        } else {
            String::new()
        };
        return Err(bad(format!(
            "no usable beads: {} found, 0 usable ({}){hint}",
            beads.len(),
            summary_of_rejections(&beads)
        )));
    }
    // Weights SNR², relative to the brightest bead's (1).
    let top_snr = used(&beads).iter().map(|&i| beads[i].snr).fold(0.0, f64::max);
    let weight: Vec<f64> = beads.iter().map(|b| (b.snr / top_snr).powi(2)).collect();
    let wmean = |beads: &[Bead], f: &dyn Fn(usize) -> f64| -> f64 {
        let ids = used(beads);
        let sw: f64 = ids.iter().map(|&i| weight[i]).sum();
        ids.iter().map(|&i| weight[i] * f(i)).sum::<f64>() / sw
    };
    // z: bead i's plane k is at z_first + k·step − its own offset.
    let step = cfg.z_step_nm;
    let mean_focus = wmean(&beads, &|i| focus_frame[i] * step);
    for &i in &used(&beads) {
        beads[i].z_offset_nm = focus_frame[i] * step - mean_focus;
    }
    let mut z_first = cfg.z_first_nm.unwrap_or(-mean_focus);
    // Widths against z, the curves through them, and each bead's height
    // refined against the curves (a crossing between two planes is noisy;
    // the curves use every plane), twice.
    let widths_of = |beads: &[Bead], z_first: f64| -> Vec<WidthPoint> {
        let mut v = Vec::new();
        for i in used(beads) {
            for (k, f) in fits[i].iter().enumerate() {
                if let Some(t) = f {
                    v.push(WidthPoint {
                        bead: i,
                        weight: weight[i],
                        z_nm: z_first + k as f64 * step - beads[i].z_offset_nm,
                        sigma_x_px: t[4],
                        sigma_y_px: t[5],
                    });
                }
            }
        }
        v
    };
    let no_curve = |axis: &str| {
        bad(format!(
            "the {axis} defocus curve did not converge: is the stack a bead z-stack of an astigmatic PSF?"
        ))
    };
    for _ in 0..2 {
        let wp = widths_of(&beads, z_first);
        let cx =
            fit_curve(wp.iter().map(|p| (p.z_nm, p.sigma_x_px, p.weight)).collect()).ok_or_else(|| no_curve("σx"))?;
        let cy =
            fit_curve(wp.iter().map(|p| (p.z_nm, p.sigma_y_px, p.weight)).collect()).ok_or_else(|| no_curve("σy"))?;
        for i in used(&beads) {
            beads[i].z_offset_nm = refine_offset(&fits[i], &cx, &cy, z_first, step, beads[i].z_offset_nm);
        }
        let m = wmean(&beads, &|i| beads[i].z_offset_nm);
        for i in used(&beads) {
            beads[i].z_offset_nm -= m;
        }
        if cfg.z_first_nm.is_none() {
            // z = 0 where the curves cross (σx = σy).
            z_first -= m + curves_cross(&cx, &cy, z_first, z_first + (nf - 1) as f64 * step).unwrap_or(0.0);
        }
    }
    // The spline and the curves from the beads that agree.
    let (lo, hi) = z_extent(&beads, nf, step, z_first, cfg.z_range_nm)?;
    let nz = ((hi - lo) / step + 1e-9).floor() as usize + 1;
    if nz < 4 {
        return Err(bad(format!(
            "the calibrated z range {lo:.0} to {hi:.0} nm holds fewer than 4 planes of {step} nm"
        )));
    }
    let planes: Vec<f64> = (0..nz).map(|k| lo + k as f64 * step).collect();
    let mut per_bead: Vec<Option<Vec<f64>>> = vec![None; beads.len()];
    for &i in &used(&beads) {
        per_bead[i] = Some(resample_bead(&stack, &beads[i], big, hs, &planes, z_first, step));
    }
    let mut spline_rms = 0.0;
    let mut avg = Vec::new();
    for round in 0..2 {
        let ids = used(&beads);
        avg = average(ids.iter().map(|&i| (per_bead[i].as_ref().unwrap(), weight[i])));
        let peak = avg.iter().copied().fold(0.0, f64::max).max(1e-300);
        let raw_res: Vec<f64> = ids
            .iter()
            .map(|&i| rms_diff(per_bead[i].as_ref().unwrap(), &avg) / peak)
            .collect();
        spline_rms = (raw_res.iter().map(|r| r * r).sum::<f64>() / raw_res.len() as f64).sqrt();
        // Each bead's residual against what it should be: the beads'
        // common (systematic) part, the median of r² − noise², plus its own
        // photon noise (a sample's is at most √(Σε²/n)/N of one photon;
        // resampling only smooths it) — a dim bead is not "unlike" the
        // others for being noisy.
        let npix = (side * side) as f64;
        let noise2: Vec<f64> = ids
            .iter()
            .map(|&i| (1.0 / (beads[i].snr * npix.sqrt() * peak)).powi(2))
            .collect();
        let sys2 = median(raw_res.iter().zip(&noise2).map(|(r, n)| (r * r - n).max(0.0)).collect());
        let res: Vec<f64> = raw_res
            .iter()
            .zip(&noise2)
            .map(|(r, n)| r / (sys2 + n).max(1e-300).sqrt())
            .collect();
        if round == 1 || ids.len() < 3 {
            break;
        }
        let m = median(res.clone());
        let mad = 1.4826 * median(res.iter().map(|r| (r - m).abs()).collect());
        let mut dropped = false;
        for (&i, &r) in ids.iter().zip(&res) {
            if r > m + 4.0 * mad.max(0.05 * m) && r > 1.5 * m {
                beads[i].rejected = Some(Rejection::Shape);
                dropped = true;
            }
        }
        if !dropped {
            break;
        }
    }
    let side_s = 2 * hs + 1;
    let samples = |mut v: Vec<f64>| -> PsfSamples {
        smooth_z(&mut v, side_s * side_s, nz, cfg.z_smooth_nm / step);
        PsfSamples {
            nx: side_s,
            ny: side_s,
            nz,
            z0_nm: lo,
            z_step_nm: step,
            data: v.iter().map(|&v| v as f32).collect(),
        }
    };
    let spline = samples(avg);
    // The curves from the beads used, over the calibrated range.
    let widths = widths_of(&beads, z_first);
    let (zr0, zr1) = (lo, lo + (nz - 1) as f64 * step);
    let inside: Vec<&WidthPoint> = widths.iter().filter(|p| p.z_nm >= zr0 && p.z_nm <= zr1).collect();
    let cx =
        fit_curve(inside.iter().map(|p| (p.z_nm, p.sigma_x_px, p.weight)).collect()).ok_or_else(|| no_curve("σx"))?;
    let cy =
        fit_curve(inside.iter().map(|p| (p.z_nm, p.sigma_y_px, p.weight)).collect()).ok_or_else(|| no_curve("σy"))?;
    // (Weighted as the fit: a dim bead's noisy widths do not dominate it.)
    let (mut ss, mut sw) = (0.0, 0.0);
    for p in &inside {
        ss += p.weight * ((p.sigma_x_px - cx.sigma(p.z_nm).0).powi(2) + (p.sigma_y_px - cy.sigma(p.z_nm).0).powi(2));
        sw += 2.0 * p.weight;
    }
    let curve_rms = (ss / sw.max(1e-300)).sqrt() * pixel_nm;
    let astig = AstigCalibration {
        x: cx,
        y: cy,
        z_range_nm: (zr0, zr1),
    };
    // Each model localizing the beads it was made from: z against each
    // plane's z — the astigmatic Gaussian's systematic error on this PSF.
    let z_errors = bead_z_errors(&stack, cam, &beads, hs, z_first, step, &astig, &spline, &weight)?;
    // Each bead under the others' spline (the same weights and smoothing).
    let ids = used(&beads);
    let mut leave_one_out = Vec::new();
    if ids.len() >= 2 {
        for &i in &ids {
            let others = average(
                ids.iter()
                    .filter(|&&j| j != i)
                    .map(|&j| (per_bead[j].as_ref().unwrap(), weight[j])),
            );
            let loo = localize_bead(&stack, cam, &beads[i], hs, z_first, step, &samples(others))?;
            leave_one_out.push(LeaveOneOut { bead: i, ..loo });
        }
    } else {
        warnings.push(format!(
            "one bead used: the calibration cannot be cross-checked against another bead (its z error below is on the bead it was made from); its {:.0} photons support a z precision (CRLB, spline) of {:.1} nm at z = 0 and {:.1} nm rms over {:.0} to {:.0} nm",
            beads[ids[0]].photons,
            z_errors.spline_crlb_focus_nm,
            z_errors.spline_crlb_rms_nm,
            zr0,
            zr1
        ));
    }
    Ok(BeadCalibration {
        half_px: hs,
        leave_one_out,
        notes,
        warnings,
        astig,
        spline,
        z_errors,
        beads,
        widths,
        z_first_nm: z_first,
        curve_residual_rms_nm: curve_rms,
        spline_residual_rms: spline_rms,
    })
}

/// Refits every plane of every used bead (its (2·hs + 1)² window) with
/// both models by MLE and compares z with the plane's z, in bins of 50 nm,
/// each bead weighted as in the calibration (SNR²: a dim bead's large
/// errors are its photons', not the models').
#[allow(clippy::too_many_arguments)]
fn bead_z_errors(
    s: &Stack,
    cam: &CameraRoi,
    beads: &[Bead],
    hs: usize,
    z_first: f64,
    step: f64,
    astig: &AstigCalibration,
    spline: &PsfSamples,
    weight: &[f64],
) -> Result<ModelZErrors, PipelineError> {
    use smlm_fit::{Astig3d, Mle};
    let mut sp = spline.spline3d()?;
    let mut am = Astig3d::from_calibration(astig);
    let (z0, z1) = astig.z_range_nm;
    let bin = 50.0;
    let nb = ((z1 - z0) / bin).ceil().max(1.0) as usize;
    let (mut sa, mut ss_, mut na) = (vec![0.0; nb], vec![0.0; nb], vec![0.0; nb]);
    let (mut qa, mut qs, mut n) = (0.0, 0.0, 0.0);
    let (mut qc, mut qf, mut nfoc) = (0.0, 0.0, 0.0);
    let lm = LmConfig::default();
    for (b, &wb) in beads.iter().zip(weight).filter(|(b, _)| b.rejected.is_none()) {
        s.bead_planes(cam, b, hs, (z_first, step), (z0, z1), |z, roi, (x, y)| {
            let (sa0, ss0) = (am.start(roi, x, y), sp.start(roi, x, y));
            let oa = fit::<_, Mle, 5>(&mut am, roi, sa0, &lm);
            let os = fit::<_, Mle, 5>(&mut sp, roi, ss0, &lm);
            if !(oa.converged() && os.converged()) {
                return;
            }
            let (ea, es) = (oa.theta[4] - z, os.theta[4] - z);
            let i = (((z - z0) / bin) as usize).min(nb - 1);
            sa[i] += wb * ea;
            ss_[i] += wb * es;
            na[i] += wb;
            qa += wb * ea * ea;
            qs += wb * es * es;
            qc += wb * os.crlb_var[4];
            if z.abs() <= 0.5 * step + 1e-9 {
                qf += wb * os.crlb_var[4];
                nfoc += wb;
            }
            n += wb;
        });
    }
    let keep: Vec<usize> = (0..nb).filter(|&i| na[i] > 0.0).collect();
    let nf = n.max(1e-300);
    Ok(ModelZErrors {
        z_nm: keep.iter().map(|&i| z0 + (i as f64 + 0.5) * bin).collect(),
        astig_bias_nm: keep.iter().map(|&i| sa[i] / na[i]).collect(),
        spline_bias_nm: keep.iter().map(|&i| ss_[i] / na[i]).collect(),
        astig_rms_nm: (qa / nf).sqrt(),
        spline_rms_nm: (qs / nf).sqrt(),
        spline_crlb_rms_nm: (qc / nf).sqrt(),
        spline_crlb_focus_nm: if nfoc > 0.0 { (qf / nfoc).sqrt() } else { f64::NAN },
    })
}

/// Localizes bead `b`'s planes in the spline's z range with `spline`
/// (MLE, its (2·hs + 1)² window): z RMSE and RMS z CRLB (nm).
#[allow(clippy::too_many_arguments)]
fn localize_bead(
    s: &Stack,
    cam: &CameraRoi,
    b: &Bead,
    hs: usize,
    z_first: f64,
    step: f64,
    spline: &PsfSamples,
) -> Result<LeaveOneOut, PipelineError> {
    use smlm_fit::Mle;
    let mut sp = spline.spline3d()?;
    let (z0, z1) = (spline.z0_nm, spline.z0_nm + (spline.nz - 1) as f64 * spline.z_step_nm);
    let lm = LmConfig::default();
    let (mut q, mut sum, mut qc, mut n) = (0.0, 0.0, 0.0, 0usize);
    s.bead_planes(cam, b, hs, (z_first, step), (z0, z1), |z, roi, (x, y)| {
        let st = sp.start(roi, x, y);
        let o = fit::<_, Mle, 5>(&mut sp, roi, st, &lm);
        if !o.converged() || !o.crlb_var[4].is_finite() {
            return;
        }
        q += (o.theta[4] - z).powi(2);
        sum += o.theta[4] - z;
        qc += o.crlb_var[4];
        n += 1;
    });
    let nn = n.max(1) as f64;
    let bias = sum / nn;
    Ok(LeaveOneOut {
        bead: 0,
        planes: n,
        z_rmse_nm: (q / nn - bias * bias).max(0.0).sqrt(),
        z_offset_nm: bias,
        z_crlb_nm: (qc / nn).sqrt(),
    })
}

/// "3 too close to the frame edge, 1 a neighbour within its window".
pub fn summary_of_rejections(beads: &[Bead]) -> String {
    let all = [
        Rejection::Edge,
        Rejection::Neighbour,
        Rejection::FewPlanes,
        Rejection::NoFocus,
        Rejection::OffCentre,
        Rejection::Brightness,
        Rejection::Shape,
    ];
    let parts: Vec<String> = all
        .iter()
        .filter_map(|&r| {
            let n = beads.iter().filter(|b| b.rejected == Some(r)).count();
            (n > 0).then(|| format!("{n} {}", r.describe()))
        })
        .collect();
    if parts.is_empty() {
        "none rejected".into()
    } else {
        parts.join(", ")
    }
}

/// The corrected stack in memory.
struct Stack {
    w: usize,
    h: usize,
    nf: usize,
    d: Vec<f32>,
    e2: Vec<f32>,
}

impl Stack {
    /// A side×side window of plane k at column c0, row r0: data (e⁻), WLS
    /// weights 1/ε² and read-noise variance.
    #[allow(clippy::too_many_arguments)]
    fn window(
        &self,
        k: usize,
        c0: usize,
        r0: usize,
        side: usize,
        cam: &CameraRoi,
        d: &mut [f32],
        wt: &mut [f32],
        rn: &mut [f32],
    ) {
        let n = self.w * self.h;
        for r in 0..side {
            for c in 0..side {
                let i = (r0 + r) * self.w + c0 + c;
                d[r * side + c] = self.d[k * n + i];
                wt[r * side + c] = 1.0 / self.e2[k * n + i];
                rn[r * side + c] = cam.var_e2[i];
            }
        }
    }

    /// Calls `f(z, roi, (x, y))` for each plane of bead `b` whose z (nm
    /// from the bead's focus; plane k at `z_first + k·step`) lies in
    /// [z0, z1]: its (2·hs + 1)² window, the bead at (x, y) px in it.
    fn bead_planes(
        &self,
        cam: &CameraRoi,
        b: &Bead,
        hs: usize,
        (z_first, step): (f64, f64),
        (z0, z1): (f64, f64),
        mut f: impl FnMut(f64, &Roi, (f64, f64)),
    ) {
        let side = 2 * hs + 1;
        let (mut d, mut wt, mut rn) = (
            vec![0.0f32; side * side],
            vec![0.0f32; side * side],
            vec![0.0f32; side * side],
        );
        let (c0, r0) = (b.x_px.floor() as usize - hs, b.y_px.floor() as usize - hs);
        let xy = (b.x_px - c0 as f64, b.y_px - r0 as f64);
        for k in 0..self.nf {
            let z = z_first + k as f64 * step - b.z_offset_nm;
            if z < z0 || z > z1 {
                continue;
            }
            self.window(k, c0, r0, side, cam, &mut d, &mut wt, &mut rn);
            let roi = Roi {
                width: side,
                height: side,
                data: &d,
                weight: &wt,
                rn_var_e2: &rn,
            };
            f(z, &roi, xy);
        }
    }

    fn at(&self, k: usize, col: usize, row: usize) -> f64 {
        self.d[k * self.w * self.h + row * self.w + col] as f64
    }

    /// The noise ε² (e⁻²) of a pixel of plane k.
    fn var(&self, k: usize, col: usize, row: usize) -> f64 {
        self.e2[k * self.w * self.h + row * self.w + col] as f64
    }
}

/// Candidate beads: maxima of the smoothed mean image well above its
/// background; those whose window (half side `big`) leaves the frame or
/// reaches another bead are marked rejected.
fn find_beads(s: &Stack, big: usize) -> Vec<Bead> {
    let (w, h) = (s.w, s.h);
    let n = w * h;
    let mut mean_img = vec![0.0f32; n];
    for k in 0..s.nf {
        for (m, &v) in mean_img.iter_mut().zip(&s.d[k * n..(k + 1) * n]) {
            *m += v / s.nf as f32;
        }
    }
    let mut sm = vec![0.0f32; n];
    smlm_core::filter::SeparableFilter::gaussian(1.5).apply(&mean_img, w, h, &mut sm);
    let med = smlm_core::stats::median_f32(&sm) as f64;
    let mad = 1.4826
        * smlm_core::stats::median_f32(&sm.iter().map(|&v| (v as f64 - med).abs() as f32).collect::<Vec<_>>()) as f64;
    // Any maximum 10 noise levels above the background is a candidate: a
    // dim bead far from the others is one (weighted by its SNR later).
    let thr = med + 10.0 * mad;
    let r = 3isize;
    let mut found = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let v = sm[y * w + x];
            if (v as f64) <= thr {
                continue;
            }
            let mut is_max = true;
            'n: for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x as isize + dx, y as isize + dy);
                    if (dx, dy) == (0, 0) || xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    let u = sm[yy as usize * w + xx as usize];
                    // Ties go to the first in raster order.
                    if u > v || (u == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                found.push((x, y));
            }
        }
    }
    if found.is_empty() && w.max(h) <= 64 {
        // A crop (≤ 64 px) that one bead fills: the image's spread is the bead's own,
        // not noise. Then the noise of the smoothed mean image from the
        // eq. 9 variances (the Gaussian's noise gain 1/(4πσ²) in variance),
        // above the image's least value: the brightest pixel, if clear of it.
        let mut var = vec![0.0f32; n];
        for k in 0..s.nf {
            for (v, &e) in var.iter_mut().zip(&s.e2[k * n..(k + 1) * n]) {
                *v += e / (s.nf * s.nf) as f32;
            }
        }
        let sd = (smlm_core::stats::median_f32(&var) as f64 / (4.0 * std::f64::consts::PI * 1.5 * 1.5)).sqrt();
        let low = sm.iter().copied().fold(f32::MAX, f32::min) as f64;
        if let Some((i, &v)) = sm.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
            if v as f64 > low + 10.0 * sd {
                found.push((i % w, i / w));
            }
        }
    }
    let reach = (2 * big) as f64;
    // Within a bead's reach, a maximum below 10 % of its height is the
    // bead's own image (rings, defocused lobes), not a neighbour.
    let height = |&(x, y): &(usize, usize)| sm[y * w + x] as f64 - med;
    let found: Vec<(usize, usize)> = found
        .iter()
        .filter(|&&(x, y)| {
            !found.iter().any(|&(u, v)| {
                ((u as f64 - x as f64).powi(2) + (v as f64 - y as f64).powi(2)).sqrt() < reach
                    && height(&(x, y)) < 0.1 * height(&(u, v))
            })
        })
        .copied()
        .collect();
    found
        .iter()
        .map(|&(x, y)| {
            let edge = x < big || y < big || x + big >= w || y + big >= h;
            let near = found.iter().any(|&(u, v)| {
                (u, v) != (x, y) && ((u as f64 - x as f64).powi(2) + (v as f64 - y as f64).powi(2)).sqrt() < reach
            });
            Bead {
                x_px: x as f64 + 0.5,
                y_px: y as f64 + 0.5,
                z_offset_nm: 0.0,
                photons: f64::NAN,
                background_e: f64::NAN,
                snr: f64::NAN,
                rejected: if edge {
                    Some(Rejection::Edge)
                } else if near {
                    Some(Rejection::Neighbour)
                } else {
                    None
                },
            }
        })
        .collect()
}

/// The fractional plane where σₓ − σ_y changes sign, the crossing nearest
/// the plane with the most photons (linear between the planes).
fn crossing(f: &[Option<[f64; 6]>]) -> Option<f64> {
    let brightest = f
        .iter()
        .enumerate()
        .filter_map(|(k, t)| t.map(|t| (k, t[2])))
        .max_by(|a, b| a.1.total_cmp(&b.1))?
        .0 as f64;
    let pts: Vec<(f64, f64)> = f
        .iter()
        .enumerate()
        .filter_map(|(k, t)| t.map(|t| (k as f64, t[4] - t[5])))
        .collect();
    // Widths are noisy: a crossing must hold over a few planes on each side.
    let mut best: Option<f64> = None;
    for i in 0..pts.len().saturating_sub(1) {
        let (k0, a) = pts[i];
        let (k1, b) = pts[i + 1];
        if a == 0.0 || a.signum() == b.signum() {
            continue;
        }
        let side_ok = |range: &mut dyn Iterator<Item = &(f64, f64)>, sign: f64| {
            let v: Vec<f64> = range.take(3).map(|p| p.1).collect();
            v.len() >= 2 && v.iter().filter(|x| x.signum() == sign).count() * 3 >= v.len() * 2
        };
        if !side_ok(&mut pts[..=i].iter().rev(), a.signum()) || !side_ok(&mut pts[i + 1..].iter(), b.signum()) {
            continue;
        }
        let kc = k0 + (k1 - k0) * a / (a - b);
        if best.is_none_or(|bk| (kc - brightest).abs() < (bk - brightest).abs()) {
            best = Some(kc);
        }
    }
    best
}

/// A bead's height (nm) that best fits its widths to the curves: a scan
/// over ± 2 planes around `start` in tenths of a plane, then a parabola
/// through the best three.
fn refine_offset(
    fits: &[Option<[f64; 6]>],
    cx: &DefocusCurve,
    cy: &DefocusCurve,
    z_first: f64,
    step: f64,
    start: f64,
) -> f64 {
    let cost = |off: f64| -> f64 {
        fits.iter()
            .enumerate()
            .filter_map(|(k, f)| f.map(|t| (k, t)))
            .map(|(k, t)| {
                let z = z_first + k as f64 * step - off;
                (t[4] - cx.sigma(z).0).powi(2) + (t[5] - cy.sigma(z).0).powi(2)
            })
            .sum()
    };
    let h = 0.1 * step;
    let (mut best, mut bc) = (start, f64::INFINITY);
    for j in -20..=20 {
        let off = start + j as f64 * h;
        let c = cost(off);
        if c < bc {
            (best, bc) = (off, c);
        }
    }
    let (cm, cp) = (cost(best - h), cost(best + h));
    let den = cm - 2.0 * bc + cp;
    if den > 0.0 {
        best += 0.5 * h * (cm - cp) / den;
    }
    best
}

/// The z (nm) in [lo, hi] where σₓ = σ_y nearest the middle, if the curves cross.
fn curves_cross(cx: &DefocusCurve, cy: &DefocusCurve, lo: f64, hi: f64) -> Option<f64> {
    let f = |z: f64| cx.sigma(z).0 - cy.sigma(z).0;
    let mid = 0.5 * (lo + hi);
    let n = 400;
    let mut best: Option<f64> = None;
    for k in 0..n {
        let (a, b) = (
            lo + (hi - lo) * k as f64 / n as f64,
            lo + (hi - lo) * (k + 1) as f64 / n as f64,
        );
        if f(a).signum() != f(b).signum() {
            let (mut a, mut b) = (a, b);
            for _ in 0..60 {
                let m = 0.5 * (a + b);
                if f(m).signum() == f(a).signum() {
                    a = m;
                } else {
                    b = m;
                }
            }
            let z = 0.5 * (a + b);
            if best.is_none_or(|q| (z - mid).abs() < (q - mid).abs()) {
                best = Some(z);
            }
        }
    }
    best
}

/// The z range (nm) every used bead covers, less two planes at each end
/// (the cubic interpolation's reach), within `limit` if given.
fn z_extent(
    beads: &[Bead],
    nf: usize,
    step: f64,
    z_first: f64,
    limit: Option<(f64, f64)>,
) -> Result<(f64, f64), PipelineError> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for b in beads.iter().filter(|b| b.rejected.is_none()) {
        lo = lo.max(z_first - b.z_offset_nm + 2.0 * step);
        hi = hi.min(z_first + (nf - 1) as f64 * step - b.z_offset_nm - 2.0 * step);
    }
    if let Some((a, b)) = limit {
        if !(a < b) {
            return Err(PipelineError::Config(format!(
                "--z-range must be LOW:HIGH with LOW < HIGH, got {a}:{b}"
            )));
        }
        if a < lo - 1e-9 || b > hi + 1e-9 {
            return Err(PipelineError::Config(format!(
                "--z-range {a}:{b} nm reaches beyond what every bead covers ({lo:.0} to {hi:.0} nm)"
            )));
        }
        lo = a;
        hi = b;
    } else {
        // Planes on whole multiples of the step (z = 0 among them).
        lo = (lo / step - 1e-9).ceil() * step;
        hi = (hi / step + 1e-9).floor() * step;
    }
    if !(hi > lo) {
        return Err(PipelineError::Config("the beads' z ranges do not overlap".into()));
    }
    Ok((lo, hi))
}

/// Bead i's image stack, background subtracted and scaled to one photon,
/// resampled at the `planes` (nm) and with the bead on the centre of a
/// (2·hs + 1)² window: [plane][row][col].
#[allow(clippy::too_many_arguments)]
fn resample_bead(s: &Stack, b: &Bead, big: usize, hs: usize, planes: &[f64], z_first: f64, step: f64) -> Vec<f64> {
    let side = 2 * big + 1;
    let (c0, r0) = (b.x_px.floor() as usize - big, b.y_px.floor() as usize - big);
    let bg = b.background_e;
    // z first: each window pixel's series over the planes.
    let mut zs = vec![0.0; planes.len() * side * side];
    let mut series = vec![0.0; s.nf];
    let mut coef = vec![0.0; s.nf];
    for r in 0..side {
        for c in 0..side {
            for (k, v) in series.iter_mut().enumerate() {
                *v = (s.at(k, c0 + c, r0 + r) - bg) / b.photons;
            }
            bspline_coefficients(&series, &mut coef);
            for (j, &z) in planes.iter().enumerate() {
                let t = (z + b.z_offset_nm - z_first) / step;
                zs[(j * side + r) * side + c] = bspline_at(&coef, t);
            }
        }
    }
    // Then laterally: sample (i, j) is the pixel centred (i − hs, j − hs) px
    // from the bead, at window coordinate bead − 0.5 + offset.
    let (bx, by) = (b.x_px - c0 as f64, b.y_px - r0 as f64);
    let ss = 2 * hs + 1;
    let mut out = vec![0.0; planes.len() * ss * ss];
    let mut line = vec![0.0; side];
    let mut lc = vec![0.0; side];
    let mut rows = vec![0.0; side * ss];
    for j in 0..planes.len() {
        let plane = &zs[j * side * side..(j + 1) * side * side];
        for r in 0..side {
            line.copy_from_slice(&plane[r * side..(r + 1) * side]);
            bspline_coefficients(&line, &mut lc);
            for i in 0..ss {
                rows[r * ss + i] = bspline_at(&lc, bx - 0.5 + i as f64 - hs as f64);
            }
        }
        for i in 0..ss {
            for r in 0..side {
                line[r] = rows[r * ss + i];
            }
            bspline_coefficients(&line, &mut lc);
            for jj in 0..ss {
                out[(j * ss + jj) * ss + i] = bspline_at(&lc, by - 0.5 + jj as f64 - hs as f64);
            }
        }
    }
    out
}

/// The pole of the cubic B-spline's interpolation prefilter, √3 − 2.
const POLE: f64 = -0.267_949_192_431_122_7;

/// Cubic B-spline coefficients c of samples f at 0..n (mirror boundary),
/// so that Σ c_k β³(t − k) = f at every integer t (Unser, IEEE SPM 1999).
#[allow(clippy::needless_range_loop)]
pub(crate) fn bspline_coefficients(f: &[f64], c: &mut [f64]) {
    let n = f.len();
    let z = POLE;
    let lambda = (1.0 - z) * (1.0 - 1.0 / z);
    for (ci, fi) in c.iter_mut().zip(f) {
        *ci = fi * lambda;
    }
    if n == 1 {
        c[0] = f[0];
        return;
    }
    // Causal initialization (mirror-symmetric boundary), truncated sum.
    let horizon = n.min(30);
    let (mut zn, mut sum) = (z, c[0]);
    for k in 1..horizon {
        sum += zn * c[k];
        zn *= z;
    }
    c[0] = sum;
    for k in 1..n {
        c[k] += z * c[k - 1];
    }
    c[n - 1] = (z / (z * z - 1.0)) * (z * c[n - 2] + c[n - 1]);
    for k in (0..n - 1).rev() {
        c[k] = z * (c[k + 1] - c[k]);
    }
}

/// The cubic B-spline with coefficients c at t (sample units); the
/// coefficients are mirrored beyond the ends.
pub(crate) fn bspline_at(c: &[f64], t: f64) -> f64 {
    let n = c.len() as isize;
    let i = t.floor();
    let u = t - i;
    let i = i as isize;
    let w = [
        (1.0 - u).powi(3) / 6.0,
        (4.0 - 6.0 * u * u + 3.0 * u * u * u) / 6.0,
        (1.0 + 3.0 * u + 3.0 * u * u - 3.0 * u * u * u) / 6.0,
        u * u * u / 6.0,
    ];
    let mirror = |k: isize| -> usize {
        if n == 1 {
            return 0;
        }
        let p = 2 * (n - 1);
        let mut k = k.rem_euclid(p);
        if k >= n {
            k = p - k;
        }
        k as usize
    };
    (0..4).map(|a| w[a] * c[mirror(i - 1 + a as isize)]).sum()
}

/// The weighted mean of the beads' stacks (weights: the beads' SNR²).
fn average<'a>(stacks: impl Iterator<Item = (&'a Vec<f64>, f64)>) -> Vec<f64> {
    let mut acc: Vec<f64> = Vec::new();
    let mut sw = 0.0;
    for (s, wt) in stacks {
        if acc.is_empty() {
            acc = vec![0.0; s.len()];
        }
        for (a, v) in acc.iter_mut().zip(s) {
            *a += wt * v;
        }
        sw += wt;
    }
    acc.iter_mut().for_each(|a| *a /= sw.max(1e-300));
    acc
}

fn rms_diff(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len().max(1) as f64).sqrt()
}

/// Smoothing along z of `nz` planes of `plane` samples by penalized least
/// squares (the Whittaker smoother, Eilers, Anal. Chem. 2003): each pixel's
/// profile f minimizes |y − f|² + λ|D₃f|², D₃ the third differences, with
/// λ = `width`⁶ (a smoothing width of about `width` planes). The penalty
/// leaves quadratic trends untouched, so a peak in z keeps its height and
/// curvature better than under a Gaussian blur of the same noise reduction.
fn smooth_z(v: &mut [f64], plane: usize, nz: usize, width: f64) {
    if width <= 0.0 || nz < 4 {
        return;
    }
    let lambda = width.powi(6);
    // A = I + λ·D₃ᵀD₃ (dense; nz is at most a few hundred planes).
    let mut a = vec![0.0; nz * nz];
    for i in 0..nz {
        a[i * nz + i] = 1.0;
    }
    let d = [-1.0, 3.0, -3.0, 1.0];
    for r in 0..nz - 3 {
        for (p, &dp) in d.iter().enumerate() {
            for (q, &dq) in d.iter().enumerate() {
                a[(r + p) * nz + r + q] += lambda * dp * dq;
            }
        }
    }
    // Cholesky A = L·Lᵀ, once for every pixel.
    let mut l = vec![0.0; nz * nz];
    for i in 0..nz {
        for j in 0..=i {
            let mut sum = a[i * nz + j];
            for k in 0..j {
                sum -= l[i * nz + k] * l[j * nz + k];
            }
            l[i * nz + j] = if i == j {
                sum.max(1e-300).sqrt()
            } else {
                sum / l[j * nz + j]
            };
        }
    }
    let mut y = vec![0.0; nz];
    for p in 0..plane {
        for k in 0..nz {
            y[k] = v[k * plane + p];
        }
        for i in 0..nz {
            let mut sum = y[i];
            for k in 0..i {
                sum -= l[i * nz + k] * y[k];
            }
            y[i] = sum / l[i * nz + i];
        }
        for i in (0..nz).rev() {
            let mut sum = y[i];
            for k in i + 1..nz {
                sum -= l[k * nz + i] * y[k];
            }
            y[i] = sum / l[i * nz + i];
        }
        for k in 0..nz {
            v[k * plane + p] = y[k];
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// One axis's defocus curve through (z (nm), σ (px), weight) points, by
/// weighted Levenberg–Marquardt on [σ₀, c, d, A, B] from a start at the
/// narrowest point; `None` if it does not converge to a usable curve.
#[allow(clippy::needless_range_loop)]
fn fit_curve(pts: Vec<(f64, f64, f64)>) -> Option<DefocusCurve> {
    if pts.len() < 6 {
        return None;
    }
    // The start from the narrowest point of the well-weighted beads (a dim
    // bead's noisy widths hold spuriously narrow ones).
    let wmax = pts.iter().map(|p| p.2).fold(0.0, f64::max);
    let &(zmin, smin, _) = pts
        .iter()
        .filter(|p| p.2 >= 0.25 * wmax)
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    // Depth: where σ reaches √2·σ₀ on average, from the spread of the points.
    let span = pts.iter().map(|p| (p.0 - zmin).abs()).fold(0.0, f64::max).max(1.0);
    let mut th = [smin, zmin, 0.5 * span, 0.0, 0.0];
    let curve = |t: &[f64; 5]| DefocusCurve {
        sigma0_px: t[0],
        c_nm: t[1],
        d_nm: t[2],
        a: t[3],
        b: t[4],
    };
    let cost = |t: &[f64; 5]| {
        pts.iter()
            .map(|&(z, s, wt)| wt * (s - curve(t).sigma(z).0).powi(2))
            .sum::<f64>()
    };
    let mut lambda = 1e-3;
    let mut c = cost(&th);
    for _ in 0..200 {
        let mut a = [[0.0; 5]; 5];
        let mut g = [0.0; 5];
        for &(z, s, wt) in &pts {
            let j = curve_jacobian(&th, z);
            let r = s - curve(&th).sigma(z).0;
            for p in 0..5 {
                g[p] += wt * r * j[p];
                for q in 0..5 {
                    a[p][q] += wt * j[p] * j[q];
                }
            }
        }
        let mut improved = false;
        for _ in 0..20 {
            let mut m = a;
            for p in 0..5 {
                m[p][p] *= 1.0 + lambda;
                m[p][p] += 1e-12;
            }
            let Some(ch) = smlm_fit::linalg::cholesky(&m) else {
                lambda *= 10.0;
                continue;
            };
            let dt = smlm_fit::linalg::cholesky_solve(&ch, &g);
            let mut nt = th;
            for p in 0..5 {
                nt[p] += dt[p];
            }
            nt[0] = nt[0].max(0.05);
            nt[2] = nt[2].max(10.0);
            let nc = cost(&nt);
            if nc.is_finite() && nc <= c {
                let rel = (c - nc) / c.max(1e-300);
                th = nt;
                c = nc;
                lambda = (lambda * 0.3).max(1e-9);
                improved = true;
                if rel < 1e-10 {
                    return usable(curve(&th));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    usable(curve(&th))
}

fn usable(c: DefocusCurve) -> Option<DefocusCurve> {
    [c.sigma0_px, c.c_nm, c.d_nm, c.a, c.b]
        .iter()
        .all(|v| v.is_finite())
        .then_some(c)
        .filter(|c| c.sigma0_px > 0.0 && c.sigma0_px < 32.0 && c.d_nm > 0.0)
}

/// ∂σ/∂[σ₀, c, d, A, B] at z.
fn curve_jacobian(t: &[f64; 5], z: f64) -> [f64; 5] {
    let (s0, c, d, a, b) = (t[0], t[1], t[2], t[3], t[4]);
    let u = (z - c) / d;
    let q = (1.0 + u * u * (1.0 + u * (a + u * b))).max(1e-6);
    let sq = q.sqrt();
    let dq_du = u * (2.0 + u * (3.0 * a + 4.0 * b * u));
    let ds_dq = s0 / (2.0 * sq);
    [
        sq,
        ds_dq * dq_du * (-1.0 / d),
        ds_dq * dq_du * (-u / d),
        ds_dq * u * u * u,
        ds_dq * u * u * u * u,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bspline_interpolates_its_samples_and_smooth_functions() {
        let f: Vec<f64> = (0..25)
            .map(|i| (-(i as f64 - 11.3).powi(2) / (2.0 * 1.7f64.powi(2))).exp())
            .collect();
        let mut c = vec![0.0; f.len()];
        bspline_coefficients(&f, &mut c);
        for (i, &v) in f.iter().enumerate() {
            assert!((bspline_at(&c, i as f64) - v).abs() < 1e-9, "sample {i}");
        }
        // Between the samples, a Gaussian of σ 1.7 samples within 0.5 % of its peak.
        for k in 20..200 {
            let t = k as f64 * 0.1;
            let truth = (-(t - 11.3).powi(2) / (2.0 * 1.7f64.powi(2))).exp();
            assert!((bspline_at(&c, t) - truth).abs() < 5e-3, "t {t}");
        }
    }

    #[test]
    fn curve_fit_recovers_a_defocus_curve() {
        let truth = DefocusCurve {
            sigma0_px: 1.25,
            c_nm: -230.0,
            d_nm: 380.0,
            a: 0.08,
            b: 0.03,
        };
        let pts: Vec<(f64, f64, f64)> = (0..61)
            .map(|k| -600.0 + 20.0 * k as f64)
            .map(|z| (z, truth.sigma(z).0, 1.0))
            .collect();
        let c = fit_curve(pts).unwrap();
        for z in [-600.0, -300.0, 0.0, 250.0, 600.0] {
            assert!((c.sigma(z).0 - truth.sigma(z).0).abs() < 1e-6, "z {z}: {c:?}");
        }
    }

    #[test]
    fn curve_jacobian_matches_finite_differences() {
        let t = [1.2, -150.0, 420.0, 0.1, -0.02];
        let curve = |t: &[f64; 5]| DefocusCurve {
            sigma0_px: t[0],
            c_nm: t[1],
            d_nm: t[2],
            a: t[3],
            b: t[4],
        };
        for z in [-500.0, -100.0, 300.0] {
            let j = curve_jacobian(&t, z);
            for p in 0..5 {
                let h = 1e-6 * t[p].abs().max(1.0);
                let (mut a, mut b) = (t, t);
                a[p] += h;
                b[p] -= h;
                let fd = (curve(&a).sigma(z).0 - curve(&b).sigma(z).0) / (2.0 * h);
                assert!(
                    (j[p] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "z {z} p {p}: {} vs {fd}",
                    j[p]
                );
            }
        }
    }
}
