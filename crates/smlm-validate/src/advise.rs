//! `smlm advise`: what uncorrected fitting would cost on the user's own
//! camera, at the user's photon and background levels (paper §4.5), from
//! the paper's simulations run with this camera's numbers.
//!
//! Assumptions, stated in the report: an emitter is affected by a bad pixel
//! within 2 px (Chebyshev) of its pixel; the effect of a pixel is that of the
//! paper's case, the pixel 2 px from the emitter's centre; "matters" means a
//! precision loss or a bias above 10 % of the precision.

use crate::experiment::{par_map, run_condition, Condition, Correction};
use smlm_core::stats::percentile_f32;
use smlm_core::Camera;
use std::fmt;

/// The user's imaging conditions.
#[derive(Debug, Clone, Copy)]
pub struct Conditions {
    pub photons: f64,
    pub background: f64,
    pub pixel_size_nm: f64,
    pub psf_sigma_nm: f64,
}

/// One simulated level of a pixel property and its effect.
#[derive(Debug, Clone, Copy)]
pub struct Effect {
    /// Read noise (e⁻ rms) or excess offset (ADU).
    pub level: f64,
    /// Uncorrected σx / uniform σx.
    pub loss: f64,
    /// Uncorrected |bias x| / uniform σx.
    pub bias_rel: f64,
}

/// The advice, with the numbers behind it.
#[derive(Debug, Clone)]
pub struct Advice {
    pub cond: Conditions,
    pub pixels: usize,
    pub median_read_noise_e: f64,
    pub uniform_sd_nm: f64,
    pub rn_effects: Vec<Effect>,
    pub hot_effects: Vec<Effect>,
    /// Pixels whose read noise alone costs > 10 %, and the fraction of emitter positions within 2 px of one.
    pub bad_rn_pixels: usize,
    pub rn_affected_fraction: f64,
    pub hot_pixels: usize,
    pub hot_affected_fraction: f64,
    /// Worst pixels: (column, row, read noise e⁻, loss, bias/precision).
    pub worst: Vec<(usize, usize, f64, f64, f64)>,
    pub flat_sd: f64,
    pub flat_bias_rel: f64,
    pub read_noise_needed: bool,
    pub flat_needed: bool,
}

/// Fraction of the chip above which a correction is called needed.
pub const AFFECTED_LIMIT: f64 = 0.01;

fn interp(effects: &[Effect], level: f64) -> (f64, f64) {
    if effects.is_empty() || level <= effects[0].level {
        return (1.0, 0.0);
    }
    for w in effects.windows(2) {
        if level <= w[1].level {
            let t = (level - w[0].level) / (w[1].level - w[0].level);
            return (
                w[0].loss + t * (w[1].loss - w[0].loss),
                w[0].bias_rel + t * (w[1].bias_rel - w[0].bias_rel),
            );
        }
    }
    let l = effects[effects.len() - 1];
    (l.loss, l.bias_rel)
}

/// Marks every position within `r` px (Chebyshev) of a flagged pixel.
fn dilate_fraction(flag: &[bool], w: usize, h: usize, r: usize) -> f64 {
    // Separable max filter: rows then columns.
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        let mut last: Option<usize> = None;
        let row = &flag[y * w..(y + 1) * w];
        let mut next = vec![usize::MAX; w];
        let mut nxt: Option<usize> = None;
        for x in (0..w).rev() {
            if row[x] {
                nxt = Some(x);
            }
            next[x] = nxt.unwrap_or(usize::MAX);
        }
        for x in 0..w {
            if row[x] {
                last = Some(x);
            }
            let near_left = last.is_some_and(|l| x - l <= r);
            let near_right = next[x] != usize::MAX && next[x] - x <= r;
            tmp[y * w + x] = near_left || near_right;
        }
    }
    let mut count = 0usize;
    for x in 0..w {
        let mut last: Option<usize> = None;
        let mut next = vec![usize::MAX; h];
        let mut nxt: Option<usize> = None;
        for y in (0..h).rev() {
            if tmp[y * w + x] {
                nxt = Some(y);
            }
            next[y] = nxt.unwrap_or(usize::MAX);
        }
        for y in 0..h {
            if tmp[y * w + x] {
                last = Some(y);
            }
            if last.is_some_and(|l| y - l <= r) || (next[y] != usize::MAX && next[y] - y <= r) {
                count += 1;
            }
        }
    }
    count as f64 / (w * h).max(1) as f64
}

/// Simulates the effect of the camera's pixels at the user's conditions.
pub fn advise(cam: &Camera, cond: Conditions, threads: usize) -> Advice {
    let n = cam.width * cam.height;
    let rn: Vec<f32> = cam.variance_e2.iter().map(|v| v.sqrt()).collect();
    let med_rn = percentile_f32(&rn, 50.0) as f64;
    let med_off = percentile_f32(&cam.offset_adu, 50.0) as f64;
    let max_rn = rn.iter().copied().fold(0.0f32, f32::max) as f64;
    let hs = ((3.0 * cond.psf_sigma_nm / cond.pixel_size_nm).ceil() as usize).clamp(3, 30);
    let base = Condition {
        photons: cond.photons,
        background: cond.background,
        pixel_size_nm: cond.pixel_size_nm,
        psf: crate::TruePsf::Gaussian {
            sigma_nm: cond.psf_sigma_nm,
        },
        roi_half: hs,
        read_noise_e: med_rn,
        gain_e_per_adu: cam.gain_e_per_adu,
        frames: 2000,
        ..Condition::default()
    };
    let mut levels: Vec<f64> = [2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 60.0]
        .iter()
        .map(|k| if *k < 5.0 { med_rn * k } else { *k })
        .filter(|&l| l > med_rn * 1.5 && l < max_rn)
        .collect();
    levels.sort_by(|a, b| a.total_cmp(b));
    levels.dedup();
    if max_rn > levels.last().copied().unwrap_or(0.0) {
        levels.push(max_rn);
    }
    let uniform = run_condition(
        &Condition {
            seed: 901,
            ..base.clone()
        },
        Correction::Uniform,
    );
    let rn_jobs: Vec<Condition> = levels
        .iter()
        .enumerate()
        .map(|(i, &l)| Condition {
            bad_pixel: Some((-2, 0, l, 0.0)),
            seed: 910 + i as u64,
            ..base.clone()
        })
        .collect();
    let rn_res = par_map(&rn_jobs, threads, |c| run_condition(c, Correction::Medians));
    let rn_effects: Vec<Effect> = levels
        .iter()
        .zip(&rn_res)
        .map(|(&l, o)| Effect {
            level: l,
            loss: o.sd_x_nm / uniform.sd_x_nm,
            bias_rel: o.bias_x_nm.abs() / uniform.sd_x_nm,
        })
        .collect();
    // Hot pixels: excess offset over the median, uncorrected (offset not subtracted).
    let excess: Vec<f64> = cam.offset_adu.iter().map(|&o| o as f64 - med_off).collect();
    let max_ex = excess.iter().copied().fold(0.0, f64::max);
    let mut ex_levels: Vec<f64> = [10.0, 25.0, 50.0, 100.0, 200.0, 400.0, 800.0]
        .into_iter()
        .filter(|&l| l <= max_ex.max(10.0))
        .collect();
    if max_ex > *ex_levels.last().unwrap_or(&0.0) {
        ex_levels.push(max_ex);
    }
    let hot_jobs: Vec<Condition> = ex_levels
        .iter()
        .enumerate()
        .map(|(i, &l)| Condition {
            bad_pixel: Some((-2, 0, 0.0, l)),
            seed: 950 + i as u64,
            ..base.clone()
        })
        .collect();
    let hot_res = par_map(&hot_jobs, threads, |c| run_condition(c, Correction::Medians));
    let mut hot_effects: Vec<Effect> = vec![Effect {
        level: 0.0,
        loss: 1.0,
        bias_rel: 0.0,
    }];
    hot_effects.extend(ex_levels.iter().zip(&hot_res).map(|(&l, o)| Effect {
        level: l,
        loss: o.sd_x_nm / uniform.sd_x_nm,
        bias_rel: o.bias_x_nm.abs() / uniform.sd_x_nm,
    }));
    // Flag pixels.
    let matters = |(loss, bias): (f64, f64)| loss > 1.10 || bias > 0.10;
    let rn_flag: Vec<bool> = rn.iter().map(|&r| matters(interp(&rn_effects, r as f64))).collect();
    let hot_flag: Vec<bool> = excess.iter().map(|&e| matters(interp(&hot_effects, e))).collect();
    let bad_rn_pixels = rn_flag.iter().filter(|&&b| b).count();
    let hot_pixels = hot_flag.iter().filter(|&&b| b).count();
    let rn_affected_fraction = dilate_fraction(&rn_flag, cam.width, cam.height, 2);
    let hot_affected_fraction = dilate_fraction(&hot_flag, cam.width, cam.height, 2);
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&a, &b| rn[b].total_cmp(&rn[a]));
    let worst = idx
        .iter()
        .take(5)
        .map(|&i| {
            let (l, b) = interp(&rn_effects, rn[i] as f64);
            (i % cam.width, i / cam.width, rn[i] as f64, l, b)
        })
        .collect();
    // Flat field: sd of the map, and its bias at these conditions (Fig. 4 engine).
    let flat: Vec<f64> = cam.flat.iter().map(|&f| f as f64).collect();
    let (_, flat_sd) = smlm_core::stats::mean_sd(&flat);
    let flat_bias_rel = if flat_sd > 1e-6 {
        let c = Condition {
            flat_sd,
            sites: 24,
            frames: 200,
            seed: 990,
            ..base.clone()
        };
        let o = run_condition(&c, Correction::Medians);
        o.site_bias_x_nm / o.sd_x_nm
    } else {
        0.0
    };
    Advice {
        cond,
        pixels: n,
        median_read_noise_e: med_rn,
        uniform_sd_nm: uniform.sd_x_nm,
        rn_effects,
        hot_effects,
        bad_rn_pixels,
        rn_affected_fraction,
        hot_pixels,
        hot_affected_fraction,
        worst,
        flat_sd,
        flat_bias_rel,
        read_noise_needed: rn_affected_fraction > AFFECTED_LIMIT,
        flat_needed: flat_bias_rel > 0.10,
    }
}

impl fmt::Display for Advice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.cond;
        writeln!(f, "Conditions: {} photons, background {} e⁻/px, {} nm pixels, PSF σ {:.0} nm; camera of {} pixels, median read noise {:.2} e⁻.", c.photons, c.background, c.pixel_size_nm, c.psf_sigma_nm, self.pixels, self.median_read_noise_e)?;
        writeln!(
            f,
            "Precision of a uniform sensor here: σx = {:.2} nm.",
            self.uniform_sd_nm
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "Read noise of one pixel 2 px from the emitter, fitted without the maps (simulated):"
        )?;
        writeln!(f, "  read noise [e⁻]   σx / σx,uniform   |bias x| / σx,uniform")?;
        for e in &self.rn_effects {
            writeln!(f, "  {:>14.1}   {:>15.3}   {:>21.3}", e.level, e.loss, e.bias_rel)?;
        }
        writeln!(
            f,
            "  {} pixels cost more than 10 % of the precision; {:.2} % of emitter positions are within 2 px of one.",
            self.bad_rn_pixels,
            100.0 * self.rn_affected_fraction
        )?;
        if !self.worst.is_empty() {
            let w: Vec<String> = self
                .worst
                .iter()
                .map(|&(x, y, r, l, _)| format!("({x},{y}) {r:.1} e⁻ → ×{l:.2}"))
                .collect();
            writeln!(f, "  Noisiest pixels (column,row): {}", w.join("; "))?;
        }
        writeln!(f)?;
        writeln!(f, "Hot pixels (offset above the median), without offset correction:")?;
        writeln!(f, "  excess offset [ADU]   |bias x| / σx,uniform")?;
        for e in self.hot_effects.iter().skip(1) {
            writeln!(f, "  {:>19.0}   {:>21.3}", e.level, e.bias_rel)?;
        }
        writeln!(
            f,
            "  {} pixels bias nearby fits by more than 10 % of the precision ({:.2} % of positions).",
            self.hot_pixels,
            100.0 * self.hot_affected_fraction
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "Flat field: sensitivity variation {:.2} %, uncorrected bias {:.3} × precision.",
            100.0 * self.flat_sd,
            self.flat_bias_rel
        )?;
        writeln!(f)?;
        writeln!(f, "Recommendation:")?;
        writeln!(f, "  - Offset correction: always (a cheap subtraction; the paper's advice). Here {} hot pixels would otherwise bias fits.", self.hot_pixels)?;
        if self.read_noise_needed {
            writeln!(f, "  - Read-noise correction: NEEDED at these conditions: {:.2} % of the chip (> {:.0} %) loses more than 10 % precision or accuracy without the variance map.", 100.0 * self.rn_affected_fraction, 100.0 * AFFECTED_LIMIT)?;
        } else {
            writeln!(f, "  - Read-noise correction: not needed at these conditions: only {:.2} % of the chip (≤ {:.0} %) loses more than 10 %.", 100.0 * self.rn_affected_fraction, 100.0 * AFFECTED_LIMIT)?;
        }
        if self.flat_needed {
            writeln!(
                f,
                "  - Flat-field correction: needed (bias {:.2} × precision).",
                self.flat_bias_rel
            )?;
        } else {
            writeln!(
                f,
                "  - Flat-field correction: not needed (bias {:.2} × precision ≤ 0.10).",
                self.flat_bias_rel
            )?;
        }
        write!(
            f,
            "  smlm uses all maps by default at no extra cost, so the safe choice is to keep them."
        )
    }
}
