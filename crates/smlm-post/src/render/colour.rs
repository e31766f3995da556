//! z-coloured pictures of 3-D tables: each pixel's hue from the mean z of
//! its localizations ([`super::render_z`]), its brightness from the
//! density with the same percentile contrast as the density PNG, and a
//! colour bar with z ticks (nm) under the image.
//!
//! The hue map is Turbo (Mikhailov, Google 2019; its polynomial form by
//! R. Du, Apache-2.0) between 0.1 and 0.85, ends of equal lightness: a
//! rainbow without jet's false bands, cut where it turns dark, so that
//! brightness says density. Pixels whose localizations have no z are grey.

use std::path::Path;

use smlm_core::Localization;

use super::{draw_scale_bar, levels, write_rgb_png, Contrast, Image};
use crate::PostError;

/// Turbo at `t` in [0, 1] (linear RGB-ish in [0, 1], as the map's sRGB).
fn turbo(t: f64) -> [f64; 3] {
    const R: [f64; 6] = [
        0.13572138,
        4.61539260,
        -42.66032258,
        132.13108234,
        -152.94239396,
        59.28637943,
    ];
    const G: [f64; 6] = [0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604];
    const B: [f64; 6] = [
        0.10667330,
        12.64194608,
        -60.58204836,
        110.36276771,
        -89.90310912,
        27.34824973,
    ];
    let poly = |c: &[f64; 6]| c.iter().rev().fold(0.0, |acc, &k| acc * t + k).clamp(0.0, 1.0);
    [poly(&R), poly(&G), poly(&B)]
}

/// The colour (sRGB) of z at the fraction `t` of the z range (clamped to
/// [0, 1]; NaN gives the middle): blue (low) → green → yellow → red (high).
pub fn z_colour(t: f64) -> [u8; 3] {
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.5 };
    turbo(0.1 + 0.75 * t).map(|c| (255.0 * c).round() as u8)
}

/// The colour of a pixel whose localizations have no z.
const NO_Z: [u8; 3] = [180, 180, 180];

/// The default z range (nm) of a picture: the 1st and 99th percentiles of
/// the finite z of the localizations inside the image (so that a few
/// outliers do not wash out the rest), widened to 1 nm at least; None if
/// none has a z.
pub fn z_range(locs: &[Localization], img: &Image) -> Option<(f64, f64)> {
    let (x0, y0) = img.origin_nm;
    let (x1, y1) = (
        x0 + img.width as f64 * img.pixel_nm,
        y0 + img.height as f64 * img.pixel_nm,
    );
    let mut z: Vec<f64> = locs
        .iter()
        .filter(|l| l.z_nm.is_finite() && l.x_nm >= x0 && l.x_nm < x1 && l.y_nm >= y0 && l.y_nm < y1)
        .map(|l| l.z_nm)
        .collect();
    if z.is_empty() {
        return None;
    }
    let mut at = |p: f64| {
        let k = (p * (z.len() - 1) as f64).round() as usize;
        *z.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1
    };
    let (lo, hi) = (at(0.01), at(0.99));
    let mid = 0.5 * (lo + hi);
    Some(if hi - lo < 1.0 {
        (mid - 0.5, mid + 0.5)
    } else {
        (lo, hi)
    })
}

/// Whether a table has z: any localization with a finite z.
pub fn has_z(locs: &[Localization]) -> bool {
    locs.iter().any(|l| l.z_nm.is_finite())
}

/// A z-coloured picture: the image at the top left, a band with the
/// colour bar under it (the picture is at least [`MIN_WIDTH`] px wide, so
/// that the bar's labels fit; black beside a narrower image).
#[derive(Debug, Clone, PartialEq)]
pub struct ZPicture {
    pub rgb: Vec<u8>,
    pub width: usize,
    pub height: usize,
    /// The scale bar's length (nm).
    pub scale_bar_nm: f64,
    /// The z range (nm) across the colour bar.
    pub z_range_nm: (f64, f64),
    /// The colour bar: columns x0..x1, rows y0..y1 (px); column x shows
    /// z0 + (x + ½ − x0)/(x1 − x0) · (z1 − z0).
    pub bar: [usize; 4],
    /// The z (nm) of the labelled ticks.
    pub ticks_nm: Vec<f64>,
}

/// The narrowest z-coloured picture (px).
pub const MIN_WIDTH: usize = 240;

/// Ticks at 1, 2 or 5 × 10ᵏ nm inside [z0, z1], at most `max_n`.
fn ticks(z0: f64, z1: f64, max_n: usize) -> Vec<f64> {
    let max_n = max_n.max(2);
    let mut e = 10f64.powf(((z1 - z0) / max_n as f64).max(1e-6).log10().floor() - 1.0);
    loop {
        for m in [1.0, 2.0, 5.0] {
            let step = m * e;
            let (a, b) = ((z0 / step - 1e-9).ceil() as i64, (z1 / step + 1e-9).floor() as i64);
            if b - a < max_n as i64 {
                return (a..=b)
                    .map(|k| k as f64 * step)
                    .filter(|&t| t >= z0 - 1e-9 * step && t <= z1 + 1e-9 * step)
                    .collect();
            }
        }
        e *= 10.0;
    }
}

/// A tick label: as many decimals as the step needs, a true minus sign.
fn label(z: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10()).ceil() as usize
    };
    let s = format!("{:.*}", decimals, z);
    let s = if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_string()
    } else {
        s
    };
    s.replacen('-', "\u{2212}", 1)
}

/// The z-coloured picture of `img` with its per-pixel mean z (`z_mean`,
/// nm, NaN for none) over `z_range` (nm, z0 < z1).
pub fn to_rgb_z(img: &Image, z_mean: &[f32], contrast: &Contrast, z_range: (f64, f64)) -> Result<ZPicture, PostError> {
    let (z0, z1) = z_range;
    if !(z0.is_finite() && z1.is_finite() && z0 < z1) {
        return Err(PostError::Invalid(format!(
            "--z-range must be Z0:Z1 in nm with Z0 < Z1, got {z0}:{z1}"
        )));
    }
    if z_mean.len() != img.data.len() {
        return Err(PostError::Invalid(format!(
            "z image of {} pixels for an image of {}",
            z_mean.len(),
            img.data.len()
        )));
    }
    let (lo, hi) = levels(img, contrast)?;
    let mut top = Vec::with_capacity(img.data.len() * 3);
    for (&d, &z) in img.data.iter().zip(z_mean) {
        let b = ((d as f64 - lo) / (hi - lo)).clamp(0.0, 1.0);
        let c = if d <= 0.0 {
            [0; 3]
        } else if z.is_finite() {
            z_colour((z as f64 - z0) / (z1 - z0))
        } else {
            NO_Z
        };
        top.extend(c.map(|v| (v as f64 * b).round() as u8));
    }
    let scale_bar_nm = draw_scale_bar(&mut top, img);

    // The band: text `s` px tall, the bar 0.8 s thick, ticks and labels.
    let width = img.width.max(MIN_WIDTH);
    let s = (width as f64 / 40.0).clamp(11.0, 40.0).round();
    let band = (3.4 * s).round() as usize;
    let height = img.height + band;
    let mut rgb = vec![0u8; width * height * 3];
    for r in 0..img.height {
        rgb[r * width * 3..][..img.width * 3].copy_from_slice(&top[r * img.width * 3..][..img.width * 3]);
    }
    drop(top);
    let name = "z (nm)";
    let fit = |n: usize| {
        let t = ticks(z0, z1, n);
        let step = if t.len() > 1 { t[1] - t[0] } else { (z1 - z0).max(1e-6) };
        let labels: Vec<String> = t.iter().map(|&z| label(z, step)).collect();
        (t, labels)
    };
    let widest = |labels: &[String]| labels.iter().map(|l| smlm_plot::text_width(l, s)).fold(0.0, f64::max);
    let (_, l0) = fit(2);
    // (Labels so long that no bar would be left, say of a --z-range of
    // 10³⁰⁰ nm, get the middle half of the width and overlap the edges.)
    let bx0 = ((0.8 * s + smlm_plot::text_width(name, s) + 0.6 * s).round() as usize).min(width / 4);
    let right = (0.5 * s + (0.5 * widest(&l0)).max(s)).round() as usize;
    let bx1 = width.saturating_sub(right).max(bx0 + width / 2);
    let (by0, by1) = (
        img.height + (0.5 * s).round() as usize,
        img.height + (1.3 * s).round() as usize,
    );
    let mut n = 10;
    let (tk, labels) = loop {
        let (t, l) = fit(n);
        if n <= 2 || (t.len().max(2) - 1) as f64 * (widest(&l) + s) <= (bx1 - bx0) as f64 {
            break (t, l);
        }
        n -= 1;
    };
    for x in bx0..bx1 {
        let c = z_colour((x as f64 + 0.5 - bx0 as f64) / (bx1 - bx0) as f64);
        for y in by0..by1 {
            rgb[(y * width + x) * 3..][..3].copy_from_slice(&c);
        }
    }
    let thick = ((s / 12.0).round() as usize).max(1);
    let white = (255, 255, 255);
    let text = |rgb: &mut Vec<u8>, t: &str, x: f64, top: f64, how| {
        smlm_plot::draw_text(rgb, width as u32, height as u32, t, s, white, x, top, how)
            .map_err(|e| PostError::Invalid(format!("cannot draw the colour bar: {e}")))
    };
    for (&z, l) in tk.iter().zip(&labels) {
        let x = bx0 as f64 + (z - z0) / (z1 - z0) * (bx1 - bx0) as f64;
        let xs = ((x - 0.5 * thick as f64).round().max(0.0) as usize).min(width - 1);
        for y in by1..by1 + (0.3 * s).round() as usize {
            for c in xs..xs.saturating_add(thick).min(width) {
                rgb[(y * width + c) * 3..][..3].copy_from_slice(&[255; 3]);
            }
        }
        text(&mut rgb, l, x, by1 as f64 + 0.4 * s, smlm_plot::TextAlign::Center)?;
    }
    let mid = 0.5 * (by0 + by1) as f64;
    text(&mut rgb, name, 0.8 * s, mid - 0.5 * s, smlm_plot::TextAlign::Left)?;
    Ok(ZPicture {
        rgb,
        width,
        height,
        scale_bar_nm,
        z_range_nm: (z0, z1),
        bar: [bx0, bx1, by0, by1],
        ticks_nm: tk,
    })
}

/// Writes the z-coloured picture as an 8-bit RGB PNG (atomically, with the
/// image's pixel size); returns it (without writing anything on error).
pub fn write_png_z(
    path: &Path,
    img: &Image,
    z_mean: &[f32],
    contrast: &Contrast,
    z_range: (f64, f64),
) -> Result<ZPicture, PostError> {
    let pic = to_rgb_z(img, z_mean, contrast, z_range)?;
    write_rgb_png(path, &pic.rgb, pic.width, pic.height, img.pixel_nm)?;
    Ok(pic)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_few() {
        assert_eq!(ticks(-400.0, 400.0, 5), vec![-400.0, -200.0, 0.0, 200.0, 400.0]);
        assert_eq!(ticks(-380.0, 390.0, 5), vec![-200.0, 0.0, 200.0]);
        assert_eq!(ticks(20.0, 90.0, 4), vec![20.0, 40.0, 60.0, 80.0]);
        assert_eq!(label(-200.0, 200.0), "\u{2212}200");
        assert_eq!(label(-0.0, 0.2), "0.0");
        assert_eq!(label(0.4, 0.2), "0.4");
    }

    #[test]
    fn extreme_z_ranges_still_draw() {
        let img = Image {
            width: 30,
            height: 20,
            pixel_nm: 10.0,
            origin_nm: (0.0, 0.0),
            data: vec![1.0; 600],
        };
        let z = vec![0.0f32; 600];
        for r in [
            (-1e300, 1e300),
            (1e300, 1e300 * (1.0 + 1e-15)),
            (0.0, 1e-300),
            (-1e-3, 1e-3),
        ] {
            let pic = to_rgb_z(&img, &z, &Contrast::default(), r).unwrap();
            assert!(pic.bar[1] > pic.bar[0] && pic.bar[1] <= pic.width, "{r:?}");
            assert!(
                pic.ticks_nm.iter().all(|&t| t >= r.0 && t <= r.1),
                "{r:?}: {:?}",
                pic.ticks_nm
            );
        }
    }

    #[test]
    fn the_colour_map_runs_blue_to_red() {
        let (lo, mid, hi) = (z_colour(0.0), z_colour(0.5), z_colour(1.0));
        assert!(lo[2] > lo[0] && lo[2] > lo[1], "{lo:?}");
        assert!(mid[1] > mid[2], "{mid:?}");
        assert!(hi[0] > hi[1] && hi[0] > hi[2], "{hi:?}");
        // Bright enough at both ends for brightness to mean density.
        assert!(lo.iter().map(|&c| c as u32).sum::<u32>() > 250, "{lo:?}");
        assert!(hi.iter().map(|&c| c as u32).sum::<u32>() > 250, "{hi:?}");
    }
}
