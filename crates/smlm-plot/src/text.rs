//! The embedded font and text placement.
//!
//! plotters' ab_glyph renderer puts the baseline of a line of text half a
//! font size below the position it is given and reports a box that does not
//! match the glyphs, so text is placed here from the font's own metrics: a
//! line of text of size `s` occupies `s` pixels, the ascender line at the top
//! and the baseline `ASCENT · s` below it.

use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontTransform;

use crate::canvas::Area;
use crate::RenderError;

/// DejaVu Sans 2.37 (Bitstream Vera license, see assets/LICENSE-DejaVu.txt).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// The family name the font is registered under (private to this crate).
const FAMILY: &str = "smlm-plot-dejavu-sans";
/// hhea ascender / (ascender − descender) of DejaVu Sans: 1901 / 2384.
const ASCENT: f64 = 1901.0 / 2384.0;

/// Registers the embedded font with plotters, once per process.
pub(crate) fn ensure_font() -> Result<(), RenderError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(RenderError::Draw(
            "the embedded DejaVu Sans font could not be loaded".into(),
        ))
    }
}

/// Horizontal alignment of a text line relative to its x position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Align {
    Left,
    Center,
    Right,
}

fn style(size: f64, color: RGBColor, transform: FontTransform) -> TextStyle<'static> {
    TextStyle {
        font: (FAMILY, size).into_font().transform(transform),
        color: color.to_backend_color(),
        pos: Pos::new(HPos::Left, VPos::Top),
    }
}

/// Width in canvas pixels of `text` at `size`.
pub(crate) fn width(area: &Area<'_>, text: &str, size: f64) -> f64 {
    if text.is_empty() {
        return 0.0;
    }
    area.estimate_text_size(text, &style(size, BLACK, FontTransform::None))
        .map(|(w, _)| f64::from(w))
        .unwrap_or(0.6 * size * text.chars().count() as f64)
}

/// The largest size ≤ `size` (down to `min`) at which `text` is at most
/// `max_width` wide.
pub(crate) fn fit(area: &Area<'_>, text: &str, size: f64, min: f64, max_width: f64) -> f64 {
    let w = width(area, text, size);
    if w <= max_width || w <= 0.0 {
        size
    } else {
        (size * max_width / w).max(min)
    }
}

/// Draws one line of text whose line box has its top at `top` and is
/// aligned at `x`.
pub(crate) fn draw(
    area: &Area<'_>,
    text: &str,
    size: f64,
    color: RGBColor,
    x: f64,
    top: f64,
    align: Align,
) -> Result<(), RenderError> {
    if text.is_empty() {
        return Ok(());
    }
    let w = width(area, text, size);
    let left = match align {
        Align::Left => x,
        Align::Center => x - w / 2.0,
        Align::Right => x - w,
    };
    // The renderer puts the baseline at y + size / 2.
    let y = top + ASCENT * size - size / 2.0;
    area.draw_text(
        text,
        &style(size, color, FontTransform::None),
        (left.round() as i32, y.round() as i32),
    )?;
    Ok(())
}

/// Draws one line of text rotated to read bottom to top, its line box
/// spanning `left .. left + size` horizontally and centred on `center_y`.
pub(crate) fn draw_vertical(
    area: &Area<'_>,
    text: &str,
    size: f64,
    color: RGBColor,
    left: f64,
    center_y: f64,
) -> Result<(), RenderError> {
    if text.is_empty() {
        return Ok(());
    }
    let w = width(area, text, size);
    // Rotate270 maps a glyph pixel (gx, gy) to (x + gy, y − gx); the
    // ascender line is at gy = size / 2 − ASCENT · size.
    let x = left + ASCENT * size - size / 2.0;
    let y = center_y + w / 2.0;
    area.draw_text(
        text,
        &style(size, color, FontTransform::Rotate270),
        (x.round() as i32, y.round() as i32),
    )?;
    Ok(())
}
