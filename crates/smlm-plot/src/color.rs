//! Colours: the series palette and the heatmap colour maps.

use plotters::style::RGBColor;

/// The series colours, in order of use: the Okabe–Ito palette, which stays
/// distinguishable under the common colour-vision deficiencies. Yellow, the
/// hardest to see on white, comes last.
///
/// 0 blue, 1 vermillion, 2 bluish green, 3 reddish purple, 4 orange,
/// 5 sky blue, 6 black, 7 yellow.
pub const PALETTE: [(u8, u8, u8); 8] = [
    (0x00, 0x72, 0xB2),
    (0xD5, 0x5E, 0x00),
    (0x00, 0x9E, 0x73),
    (0xCC, 0x79, 0xA7),
    (0xE6, 0x9F, 0x00),
    (0x56, 0xB4, 0xE9),
    (0x00, 0x00, 0x00),
    (0xF0, 0xE4, 0x42),
];

pub(crate) fn palette(index: usize) -> RGBColor {
    let (r, g, b) = PALETTE[index % PALETTE.len()];
    RGBColor(r, g, b)
}

/// matplotlib's viridis at 0, 1/8, …, 1.
const VIRIDIS: [(u8, u8, u8); 9] = [
    (0x44, 0x01, 0x54),
    (0x47, 0x2D, 0x7B),
    (0x3B, 0x52, 0x8B),
    (0x2C, 0x72, 0x8E),
    (0x21, 0x91, 0x8C),
    (0x28, 0xAE, 0x80),
    (0x5E, 0xC9, 0x62),
    (0xAD, 0xDC, 0x30),
    (0xFD, 0xE7, 0x25),
];

/// ColorBrewer RdBu (11 classes), from blue (low) to red (high).
const BLUE_RED: [(u8, u8, u8); 11] = [
    (0x05, 0x30, 0x61),
    (0x21, 0x66, 0xAC),
    (0x43, 0x93, 0xC3),
    (0x92, 0xC5, 0xDE),
    (0xD1, 0xE5, 0xF0),
    (0xF7, 0xF7, 0xF7),
    (0xFD, 0xDB, 0xC7),
    (0xF4, 0xA5, 0x82),
    (0xD6, 0x60, 0x4D),
    (0xB2, 0x18, 0x2B),
    (0x67, 0x00, 0x1F),
];

/// Grey for missing cells.
pub(crate) const MISSING: RGBColor = RGBColor(0xBD, 0xBD, 0xBD);

/// A heatmap colour map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ColorMap {
    Viridis,
    BlueRed,
}

impl ColorMap {
    /// The colour at `t` in [0, 1] (clamped).
    pub(crate) fn at(self, t: f64) -> RGBColor {
        let stops: &[(u8, u8, u8)] = match self {
            ColorMap::Viridis => &VIRIDIS,
            ColorMap::BlueRed => &BLUE_RED,
        };
        let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
        let pos = t * (stops.len() - 1) as f64;
        let i = (pos.floor() as usize).min(stops.len() - 2);
        let f = pos - i as f64;
        let lerp = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * f).round() as u8;
        let (a, b) = (stops[i], stops[i + 1]);
        RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
    }
}

/// WCAG relative luminance of an sRGB colour, 0 (black) to 1 (white).
pub(crate) fn luminance(c: RGBColor) -> f64 {
    let lin = |v: u8| {
        let v = f64::from(v) / 255.0;
        if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        }
    };
    0.2126 * lin(c.0) + 0.7152 * lin(c.1) + 0.0722 * lin(c.2)
}

/// Black or white, whichever contrasts more with `background`.
pub(crate) fn text_on(background: RGBColor) -> RGBColor {
    // Contrast ratios (L + 0.05) / 0.05 against black and 1.05 / (L + 0.05)
    // against white are equal at L ≈ 0.179.
    if luminance(background) > 0.179 {
        RGBColor(0, 0, 0)
    } else {
        RGBColor(255, 255, 255)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_ends_and_middle() {
        assert_eq!(ColorMap::Viridis.at(0.0), RGBColor(0x44, 0x01, 0x54));
        assert_eq!(ColorMap::Viridis.at(1.0), RGBColor(0xFD, 0xE7, 0x25));
        assert_eq!(ColorMap::BlueRed.at(0.5), RGBColor(0xF7, 0xF7, 0xF7));
        assert_eq!(ColorMap::Viridis.at(f64::NAN), ColorMap::Viridis.at(0.0));
    }

    #[test]
    fn contrasting_text() {
        assert_eq!(text_on(ColorMap::Viridis.at(0.0)), RGBColor(255, 255, 255));
        assert_eq!(text_on(ColorMap::Viridis.at(1.0)), RGBColor(0, 0, 0));
        assert_eq!(text_on(MISSING), RGBColor(0, 0, 0));
    }
}
