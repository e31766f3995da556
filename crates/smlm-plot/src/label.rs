//! Text drawn onto an RGB image that the caller owns (the labels of a
//! colour bar beside a rendered picture), in the embedded font.

use plotters::prelude::*;

use crate::text::{self, Align};

/// Horizontal alignment of a line of text relative to its x position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextAlign {
    Left,
    Center,
    Right,
}

fn align(a: TextAlign) -> Align {
    match a {
        TextAlign::Left => Align::Left,
        TextAlign::Center => Align::Center,
        TextAlign::Right => Align::Right,
    }
}

/// Width (px) of `text` drawn `size` px tall.
pub fn text_width(text: &str, size: f64) -> f64 {
    if text::ensure_font().is_err() {
        return 0.6 * size * text.chars().count() as f64;
    }
    let mut buf = [0u8; 3];
    let area = BitMapBackend::with_buffer(&mut buf, (1, 1)).into_drawing_area();
    text::width(&area, text, size)
}

/// Draws one line of `text`, `size` px tall with its line box's top at
/// `top` and aligned at `x` (px), anti-aliased over the `width` × `height`
/// RGB8 image `rgb` (row-major); what falls outside is cut off. The error
/// is one line.
#[allow(clippy::too_many_arguments)]
pub fn draw_text(
    rgb: &mut [u8],
    width: u32,
    height: u32,
    text: &str,
    size: f64,
    colour: (u8, u8, u8),
    x: f64,
    top: f64,
    how: TextAlign,
) -> Result<(), String> {
    if width == 0 || height == 0 || rgb.len() != width as usize * height as usize * 3 {
        return Err(format!(
            "text on a {width}×{height} px image needs {} bytes, got {}",
            width as usize * height as usize * 3,
            rgb.len()
        ));
    }
    let fail = |e: crate::RenderError| match e {
        crate::RenderError::Draw(d) | crate::RenderError::Data(d) => d,
        crate::RenderError::Range { reason, .. } => reason.to_string(),
    };
    text::ensure_font().map_err(fail)?;
    let area = BitMapBackend::with_buffer(rgb, (width, height)).into_drawing_area();
    let (r, g, b) = colour;
    text::draw(&area, text, size, RGBColor(r, g, b), x, top, align(how)).map_err(fail)?;
    area.present().map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_lands_where_it_is_put() {
        let (w, h) = (120u32, 40u32);
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        draw_text(
            &mut rgb,
            w,
            h,
            "−200 nm",
            16.0,
            (255, 255, 255),
            60.0,
            10.0,
            TextAlign::Center,
        )
        .unwrap();
        let lit: Vec<(u32, u32)> = (0..w * h)
            .filter(|&i| rgb[i as usize * 3] > 128)
            .map(|i| (i % w, i / w))
            .collect();
        assert!(!lit.is_empty());
        let (x0, x1) = (
            lit.iter().map(|p| p.0).min().unwrap(),
            lit.iter().map(|p| p.0).max().unwrap(),
        );
        let (y0, y1) = (
            lit.iter().map(|p| p.1).min().unwrap(),
            lit.iter().map(|p| p.1).max().unwrap(),
        );
        let tw = text_width("−200 nm", 16.0);
        assert!(tw > 30.0 && tw < 100.0, "{tw}");
        assert!(((x0 + x1) as f64 / 2.0 - 60.0).abs() < 4.0, "{x0}..{x1}");
        assert!(y0 >= 10 && y1 <= 26, "{y0}..{y1}");
        assert!(draw_text(&mut rgb, w, h + 1, "x", 10.0, (0, 0, 0), 0.0, 0.0, TextAlign::Left).is_err());
    }
}
