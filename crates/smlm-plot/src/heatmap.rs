//! Heatmaps over two categorical axes, with a colour bar.

use plotters::prelude::*;

use crate::canvas::{Area, Scale};
use crate::color::{text_on, ColorMap, MISSING};
use crate::line::{draw_title, AxisMap, Metrics, FRAME, TEXT};
use crate::text::{self, Align};
use crate::ticks::{self, Tick};
use crate::{Heatmap, RenderError};

fn ipt(p: (f64, f64)) -> (i32, i32) {
    (p.0.round() as i32, p.1.round() as i32)
}

fn fill(area: &Area<'_>, x0: f64, y0: f64, x1: f64, y1: f64, c: RGBColor) -> Result<(), RenderError> {
    // The bitmap backend fills [x0, x1) × [y0, y1).
    let (a, b) = (ipt((x0, y0)), ipt((x1, y1)));
    if b.0 > a.0 && b.1 > a.1 {
        area.draw(&Rectangle::new([a, b], c.filled()))?;
    }
    Ok(())
}

fn frame(area: &Area<'_>, x0: f64, y0: f64, x1: f64, y1: f64, w: f64) -> Result<(), RenderError> {
    area.draw(&Rectangle::new(
        [ipt((x0, y0)), ipt((x1, y1))],
        FRAME.stroke_width(w.round().max(1.0) as u32),
    ))?;
    Ok(())
}

fn line(area: &Area<'_>, a: (f64, f64), b: (f64, f64), w: f64) -> Result<(), RenderError> {
    area.draw(&PathElement::new(
        vec![ipt(a), ipt(b)],
        FRAME.stroke_width(w.round().max(1.0) as u32),
    ))?;
    Ok(())
}

/// Text for a cell value with `decimals` decimals (or powers of ten).
fn cell_text(v: f64, decimals: Option<usize>) -> String {
    if v.is_nan() {
        return "NaN".into();
    }
    if v.is_infinite() {
        return if v > 0.0 { "∞".into() } else { "−∞".into() };
    }
    match decimals {
        Some(d) => ticks::fixed(v, d),
        None => ticks::sci(v, 2),
    }
}

/// Every how many labels to print so that none overlap.
fn stride(cell: f64, need: f64) -> usize {
    if cell <= 0.0 {
        return usize::MAX;
    }
    ((need / cell).ceil() as usize).max(1)
}

pub(crate) fn draw(hm: &Heatmap, area: &Area<'_>, sc: &Scale) -> Result<(), RenderError> {
    let (nx, ny) = (hm.x_values.len(), hm.y_values.len());
    if nx == 0 || ny == 0 {
        return Err(RenderError::Data(format!(
            "heatmap has no cells ({nx} x values, {ny} y values)"
        )));
    }
    if hm.z.len() != nx * ny {
        return Err(RenderError::Data(format!(
            "heatmap has {} z values but {nx} x values × {ny} y values need {}",
            hm.z.len(),
            nx * ny
        )));
    }
    let m = Metrics::new(sc);
    let (w, h) = (sc.width, sc.height);

    // Colour scale.
    let finite: Vec<f64> = hm.z.iter().copied().filter(|v| v.is_finite()).collect();
    let has_missing = finite.len() < hm.z.len();
    let (zmin, zmax) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let (cmap, z_lo, z_hi) = if finite.is_empty() {
        (ColorMap::Viridis, 0.0, 1.0)
    } else if zmin < 0.0 && zmax > 0.0 {
        let a = zmin.abs().max(zmax.abs());
        (ColorMap::BlueRed, -a, a)
    } else if zmax > zmin {
        (ColorMap::Viridis, zmin, zmax)
    } else {
        let d = if zmin != 0.0 { zmin.abs() * 0.1 } else { 0.5 };
        (ColorMap::Viridis, zmin - d, zmax + d)
    };
    let color_of = |v: f64| {
        if v.is_finite() {
            cmap.at((v - z_lo) / (z_hi - z_lo))
        } else {
            MISSING
        }
    };

    // Vertical layout.
    let title_h = if hm.title.is_empty() {
        0.0
    } else {
        m.title + m.gap * 1.5
    };
    let top = (m.pad + title_h).max(m.pad + m.tick * 0.6);
    let x_label_h = if hm.x_label.is_empty() { 0.0 } else { m.label + m.gap };
    let bottom = (h - m.pad - x_label_h - m.tick - m.gap - m.tick_len).max(top + 1.0);

    // Colour bar (right).
    let swatch = sc.px(14.0);
    let cb_top = top;
    let cb_bottom = if has_missing {
        bottom - swatch - m.tick * 1.3
    } else {
        bottom
    }
    .max(cb_top + 1.0);
    let cb_map = AxisMap {
        log: false,
        lo: z_lo,
        hi: z_hi,
        p0: cb_bottom,
        p1: cb_top,
    };
    let cb_ticks = ticks::linear(z_lo, z_hi, &|t: &[Tick]| {
        t.len() <= 8
            && t.windows(2)
                .all(|p| (cb_map.px(p[0].value) - cb_map.px(p[1].value)).abs() >= m.tick * 1.8)
    });
    let mut cb_label_w = cb_ticks
        .major
        .iter()
        .map(|t| text::width(area, &t.label, m.tick))
        .fold(0.0, f64::max);
    if has_missing {
        cb_label_w = cb_label_w.max(text::width(area, "NaN", m.tick));
    }
    let cb_w = sc.px(16.0);
    let z_label_w = if hm.z_label.is_empty() { 0.0 } else { m.label + m.gap };
    let cb_x1 = w - m.pad - z_label_w - cb_label_w - m.gap * 0.8 - m.tick_len;
    let cb_x0 = cb_x1 - cb_w;
    let right = (cb_x0 - sc.px(18.0)).max(1.0);

    // Category labels and the grid's horizontal extent.
    let x_text: Vec<String> = hm.x_values.iter().map(|&v| ticks::category(v)).collect();
    let y_text: Vec<String> = hm.y_values.iter().map(|&v| ticks::category(v)).collect();
    let y_text_w = y_text.iter().map(|t| text::width(area, t, m.tick)).fold(0.0, f64::max);
    let y_label_w = if hm.y_label.is_empty() { 0.0 } else { m.label + m.gap };
    let left = (m.pad + y_label_w + y_text_w + m.gap + m.tick_len).min(right - 1.0);
    let cw = (right - left) / nx as f64;
    let ch = (bottom - top) / ny as f64;
    let x_text_w = x_text.iter().map(|t| text::width(area, t, m.tick)).fold(0.0, f64::max);
    let x_stride = stride(cw, x_text_w + m.tick * 0.8);
    let y_stride = stride(ch, m.tick * 1.3);

    // Cells.
    let sep = if cw > sc.px(6.0) && ch > sc.px(6.0) {
        sc.px(1.0)
    } else {
        0.0
    };
    for iy in 0..ny {
        for ix in 0..nx {
            let v = hm.z[iy * nx + ix];
            let x0 = left + ix as f64 * cw;
            let y1 = bottom - iy as f64 * ch;
            fill(
                area,
                x0 + sep / 2.0,
                y1 - ch + sep / 2.0,
                x0 + cw - sep / 2.0,
                y1 - sep / 2.0,
                color_of(v),
            )?;
        }
    }

    // Values in the cells.
    if hm.annotate {
        let amax = finite.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let decimals = if amax >= 1e5 {
            None
        } else if amax == 0.0 {
            Some(0)
        } else {
            Some((2 - amax.log10().floor() as i32).clamp(0, 3) as usize)
        };
        let labels: Vec<String> = hm.z.iter().map(|&v| cell_text(v, decimals)).collect();
        let mut size = m.tick.min(ch * 0.45);
        let widest = labels.iter().map(|t| text::width(area, t, size)).fold(0.0, f64::max);
        if widest > cw * 0.86 {
            size *= cw * 0.86 / widest;
        }
        if size >= sc.px(7.0) {
            for iy in 0..ny {
                for ix in 0..nx {
                    let v = hm.z[iy * nx + ix];
                    let cx = left + (ix as f64 + 0.5) * cw;
                    let cy = bottom - (iy as f64 + 0.5) * ch;
                    text::draw(
                        area,
                        &labels[iy * nx + ix],
                        size,
                        text_on(color_of(v)),
                        cx,
                        cy - size / 2.0,
                        Align::Center,
                    )?;
                }
            }
        }
    }

    // Frame, category ticks and labels.
    frame(area, left, top, right, bottom, m.line)?;
    for (ix, t) in x_text.iter().enumerate() {
        let x = left + (ix as f64 + 0.5) * cw;
        line(area, (x, bottom), (x, bottom + m.tick_len), m.line)?;
        if ix % x_stride == 0 {
            text::draw(
                area,
                t,
                m.tick,
                TEXT,
                x,
                bottom + m.tick_len + m.gap * 0.6,
                Align::Center,
            )?;
        }
    }
    for (iy, t) in y_text.iter().enumerate() {
        let y = bottom - (iy as f64 + 0.5) * ch;
        line(area, (left - m.tick_len, y), (left, y), m.line)?;
        if iy % y_stride == 0 {
            text::draw(
                area,
                t,
                m.tick,
                TEXT,
                left - m.tick_len - m.gap * 0.8,
                y - m.tick / 2.0,
                Align::Right,
            )?;
        }
    }

    // Colour bar: one canvas row per colour.
    let rows = (cb_bottom - cb_top).round().max(1.0) as usize;
    for r in 0..rows {
        let y0 = cb_top + r as f64;
        let t = 1.0 - (r as f64 + 0.5) / rows as f64;
        fill(area, cb_x0, y0, cb_x1, y0 + 1.0, cmap.at(t))?;
    }
    frame(area, cb_x0, cb_top, cb_x1, cb_bottom, m.line)?;
    for t in &cb_ticks.major {
        let y = cb_map.px(t.value);
        line(area, (cb_x1, y), (cb_x1 + m.tick_len, y), m.line)?;
        text::draw(
            area,
            &t.label,
            m.tick,
            TEXT,
            cb_x1 + m.tick_len + m.gap * 0.8,
            y - m.tick / 2.0,
            Align::Left,
        )?;
    }
    if has_missing {
        let (y0, y1) = (bottom - swatch, bottom);
        fill(area, cb_x0, y0, cb_x1, y1, MISSING)?;
        frame(area, cb_x0, y0, cb_x1, y1, m.line)?;
        text::draw(
            area,
            "NaN",
            m.tick,
            TEXT,
            cb_x1 + m.tick_len + m.gap * 0.8,
            (y0 + y1) / 2.0 - m.tick / 2.0,
            Align::Left,
        )?;
    }

    // Axis labels, colour bar label and title.
    if !hm.x_label.is_empty() {
        let size = text::fit(area, &hm.x_label, m.label, m.label * 0.6, w - 2.0 * m.pad);
        let tw = text::width(area, &hm.x_label, size);
        let cx = ((left + right) / 2.0).clamp(m.pad + tw / 2.0, (w - m.pad - tw / 2.0).max(m.pad));
        text::draw(area, &hm.x_label, size, TEXT, cx, h - m.pad - m.label, Align::Center)?;
    }
    if !hm.y_label.is_empty() {
        let size = text::fit(area, &hm.y_label, m.label, m.label * 0.6, h - 2.0 * m.pad);
        let tw = text::width(area, &hm.y_label, size);
        let cy = ((top + bottom) / 2.0).clamp(m.pad + tw / 2.0, (h - m.pad - tw / 2.0).max(m.pad));
        text::draw_vertical(area, &hm.y_label, size, TEXT, m.pad, cy)?;
    }
    if !hm.z_label.is_empty() {
        let size = text::fit(area, &hm.z_label, m.label, m.label * 0.6, h - 2.0 * m.pad);
        let tw = text::width(area, &hm.z_label, size);
        let cy = ((cb_top + cb_bottom) / 2.0).clamp(m.pad + tw / 2.0, (h - m.pad - tw / 2.0).max(m.pad));
        text::draw_vertical(area, &hm.z_label, size, TEXT, w - m.pad - m.label, cy)?;
    }
    if !hm.title.is_empty() {
        draw_title(area, &hm.title, &m, (left + cb_x1) / 2.0, w)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_texts() {
        assert_eq!(cell_text(f64::NAN, Some(1)), "NaN");
        assert_eq!(cell_text(-0.25, Some(2)), "−0.25");
        assert_eq!(cell_text(123456.0, None), "1.23×10⁵");
        assert_eq!(stride(10.0, 25.0), 3);
        assert_eq!(stride(30.0, 25.0), 1);
    }
}
