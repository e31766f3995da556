//! Line and scatter plots.

use plotters::prelude::*;

use crate::canvas::{Area, Scale};
use crate::color::palette;
use crate::text::{self, Align};
use crate::ticks::{self, AxisTicks, Tick};
use crate::{LinePlot, RenderError, Style};

pub(crate) const GRID: RGBColor = RGBColor(0xE3, 0xE3, 0xE3);
pub(crate) const FRAME: RGBColor = RGBColor(0x30, 0x30, 0x30);
pub(crate) const TEXT: RGBColor = RGBColor(0x10, 0x10, 0x10);

/// Font sizes and spacings of a figure, in canvas pixels.
pub(crate) struct Metrics {
    pub tick: f64,
    pub label: f64,
    pub title: f64,
    pub legend: f64,
    pub pad: f64,
    pub gap: f64,
    pub tick_len: f64,
    pub minor_len: f64,
    pub line: f64,
}

impl Metrics {
    pub(crate) fn new(sc: &Scale) -> Self {
        Metrics {
            tick: sc.px(15.0),
            label: sc.px(16.5),
            title: sc.px(19.0),
            legend: sc.px(14.0),
            pad: sc.px(10.0),
            gap: sc.px(6.0),
            tick_len: sc.px(5.0),
            minor_len: sc.px(3.0),
            line: sc.px(1.0),
        }
    }
}

/// Data → pixel mapping of one axis (in transformed units: log10 on a log axis).
#[derive(Debug, Clone, Copy)]
pub(crate) struct AxisMap {
    pub log: bool,
    pub lo: f64,
    pub hi: f64,
    pub p0: f64,
    pub p1: f64,
}

impl AxisMap {
    pub(crate) fn t(&self, v: f64) -> f64 {
        if self.log {
            v.log10()
        } else {
            v
        }
    }

    /// Pixel position of data value `v`.
    pub(crate) fn px(&self, v: f64) -> f64 {
        self.p0 + (self.t(v) - self.lo) / (self.hi - self.lo) * (self.p1 - self.p0)
    }

    /// Data range (untransformed).
    fn data_range(&self) -> (f64, f64) {
        if self.log {
            (10f64.powf(self.lo), 10f64.powf(self.hi))
        } else {
            (self.lo, self.hi)
        }
    }
}

fn valid(v: f64, log: bool) -> bool {
    v.is_finite() && (!log || v > 0.0)
}

/// The axis range in transformed units: fixed, or fitted to `values` with padding.
fn axis_range(
    axis: &'static str,
    fixed: Option<(f64, f64)>,
    log: bool,
    values: impl Iterator<Item = f64>,
) -> Result<(f64, f64), RenderError> {
    let t = |v: f64| if log { v.log10() } else { v };
    if let Some((lo, hi)) = fixed {
        let reason = if !lo.is_finite() || !hi.is_finite() {
            Some("bounds must be finite")
        } else if lo >= hi {
            Some("the lower bound must be below the upper one")
        } else if log && lo <= 0.0 {
            Some("a log axis needs positive bounds")
        } else {
            None
        };
        return match reason {
            Some(reason) => Err(RenderError::Range { axis, lo, hi, reason }),
            None => Ok((t(lo), t(hi))),
        };
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.map(t) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        // No data: an empty frame over 0…1 (1…10 on a log axis).
        return Ok((0.0, 1.0));
    }
    let span = hi - lo;
    if span <= 0.0 || !span.is_finite() {
        let d = if log {
            0.3
        } else if lo != 0.0 {
            lo.abs() * 0.1
        } else {
            1.0
        };
        return Ok((lo - d, hi + d));
    }
    Ok((lo - 0.05 * span, hi + 0.05 * span))
}

/// A point in canvas pixels.
type Pt = (f64, f64);
/// A rectangle (left, top, right, bottom) in canvas pixels.
type Rect = (f64, f64, f64, f64);

/// Clips segment a–b to the rectangle; returns the clipped ends and
/// whether each end was moved.
fn clip_segment(a: Pt, b: Pt, r: Rect) -> Option<(Pt, Pt, bool, bool)> {
    let (x0, y0, x1, y1) = r;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - x0), (dx, x1 - a.0), (-dy, a.1 - y0), (dy, y1 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    let at = |t: f64| (a.0 + t * dx, a.1 + t * dy);
    Some((at(t0), at(t1), t0 > 0.0, t1 < 1.0))
}

/// Splits a polyline into the pieces visible inside the rectangle.
fn clip_polyline(pts: &[Pt], r: Rect) -> Vec<Vec<Pt>> {
    let inside = |p: (f64, f64)| p.0 >= r.0 && p.0 <= r.2 && p.1 >= r.1 && p.1 <= r.3;
    let mut out = Vec::new();
    if pts.len() == 1 {
        if inside(pts[0]) {
            out.push(vec![pts[0]]);
        }
        return out;
    }
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for w in pts.windows(2) {
        match clip_segment(w[0], w[1], r) {
            Some((a, b, a_moved, b_moved)) => {
                if cur.is_empty() || a_moved {
                    if !cur.is_empty() {
                        out.push(std::mem::take(&mut cur));
                    }
                    cur.push(a);
                }
                cur.push(b);
                if b_moved {
                    out.push(std::mem::take(&mut cur));
                }
            }
            None => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Cuts a polyline into dashes of length `on` separated by `off`.
fn dashes(pts: &[(f64, f64)], on: f64, off: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let mut drawing = true;
    let mut left = on;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let mut pos = 0.0;
        while pos < len {
            let step = left.min(len - pos);
            let p0 = (a.0 + (b.0 - a.0) * pos / len, a.1 + (b.1 - a.1) * pos / len);
            let p1 = (
                a.0 + (b.0 - a.0) * (pos + step) / len,
                a.1 + (b.1 - a.1) * (pos + step) / len,
            );
            if drawing {
                if cur.is_empty() {
                    cur.push(p0);
                }
                cur.push(p1);
            }
            pos += step;
            left -= step;
            if left <= 1e-9 {
                if drawing {
                    out.push(std::mem::take(&mut cur));
                }
                drawing = !drawing;
                left = if drawing { on } else { off };
            }
        }
    }
    if cur.len() >= 2 {
        out.push(cur);
    }
    out
}

fn ipt(p: (f64, f64)) -> (i32, i32) {
    (p.0.round() as i32, p.1.round() as i32)
}

/// Draws a polyline (canvas pixels) of width `w`.
fn polyline(area: &Area<'_>, pts: &[(f64, f64)], color: RGBColor, w: f64) -> Result<(), RenderError> {
    let pts: Vec<(i32, i32)> = pts.iter().map(|&p| ipt(p)).collect();
    area.draw(&PathElement::new(pts, color.stroke_width(w.round().max(1.0) as u32)))?;
    Ok(())
}

/// Draws marker `shape` (0 circle, 1 square, 2 triangle, 3 diamond,
/// 4 inverted triangle) of radius `r` at `p`.
pub(crate) fn marker(area: &Area<'_>, p: (f64, f64), shape: usize, r: f64, color: RGBColor) -> Result<(), RenderError> {
    let style = color.filled();
    let (x, y) = p;
    let poly = |v: &[(f64, f64)]| -> Vec<(i32, i32)> { v.iter().map(|&(dx, dy)| ipt((x + dx, y + dy))).collect() };
    match shape % 5 {
        0 => area.draw(&Circle::new(ipt(p), r.round() as i32, style))?,
        1 => {
            let s = r * 0.88;
            area.draw(&Rectangle::new([ipt((x - s, y - s)), ipt((x + s, y + s))], style))?
        }
        2 => {
            let s = r * 1.2;
            area.draw(&Polygon::new(
                poly(&[(0.0, -s), (s * 0.95, s * 0.7), (-s * 0.95, s * 0.7)]),
                style,
            ))?
        }
        3 => {
            let s = r * 1.2;
            area.draw(&Polygon::new(
                poly(&[(0.0, -s), (s * 0.8, 0.0), (0.0, s), (-s * 0.8, 0.0)]),
                style,
            ))?
        }
        _ => {
            let s = r * 1.2;
            area.draw(&Polygon::new(
                poly(&[(0.0, s), (s * 0.95, -s * 0.7), (-s * 0.95, -s * 0.7)]),
                style,
            ))?
        }
    }
    Ok(())
}

/// One series after filtering, in canvas pixels.
struct Drawn {
    label: String,
    style: Style,
    color: RGBColor,
    shape: usize,
    /// Visible pieces of the line (already clipped).
    lines: Vec<Vec<(f64, f64)>>,
    /// Visible markers.
    points: Vec<(f64, f64)>,
}

pub(crate) fn draw(plot: &LinePlot, area: &Area<'_>, sc: &Scale) -> Result<(), RenderError> {
    let m = Metrics::new(sc);
    let (lx, ly) = (plot.log_x, plot.log_y);

    // Ranges (transformed units).
    let (x_lo, x_hi) = axis_range(
        "x",
        plot.x_range,
        lx,
        plot.series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| valid(p.0, lx) && valid(p.1, ly))
            .map(|p| p.0),
    )?;
    let tx = |v: f64| if lx { v.log10() } else { v };
    let in_x = |v: f64| {
        let t = tx(v);
        t >= x_lo.min(x_hi) && t <= x_hi.max(x_lo)
    };
    let (y_lo, y_hi) = axis_range(
        "y",
        plot.y_range,
        ly,
        plot.series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| valid(p.0, lx) && valid(p.1, ly) && in_x(p.0))
            .map(|p| p.1),
    )?;
    let any_data = plot
        .series
        .iter()
        .flat_map(|s| s.points.iter())
        .any(|p| valid(p.0, lx) && valid(p.1, ly));

    // Vertical layout.
    let (w, h) = (sc.width, sc.height);
    let title_h = if plot.title.is_empty() {
        0.0
    } else {
        m.title + m.gap * 1.5
    };
    let top = (m.pad + title_h).max(m.pad + m.tick * 0.6);
    let x_label_h = if plot.x_label.is_empty() { 0.0 } else { m.label + m.gap };
    let bottom = h - m.pad - x_label_h - m.tick - m.gap - m.tick_len;
    let bottom = bottom.max(top + 1.0);

    // y ticks need the plot height only.
    let y_map = AxisMap {
        log: ly,
        lo: y_lo,
        hi: y_hi,
        p0: bottom,
        p1: top,
    };
    let y_ticks = axis_ticks(&y_map, &|t: &[Tick]| {
        t.len() <= 10
            && t.windows(2)
                .all(|p| (y_map.px(p[0].value) - y_map.px(p[1].value)).abs() >= m.tick * 1.8)
    });
    let y_tick_w = y_ticks
        .major
        .iter()
        .map(|t| text::width(area, &t.label, m.tick))
        .fold(0.0, f64::max);
    let y_label_w = if plot.y_label.is_empty() { 0.0 } else { m.label + m.gap };
    let left = m.pad + y_label_w + y_tick_w + m.gap + m.tick_len;

    // x ticks; shrink the plot if the last label would stick out.
    let mut right = w - m.pad * 1.5;
    let mut x_map = AxisMap {
        log: lx,
        lo: x_lo,
        hi: x_hi,
        p0: left,
        p1: right,
    };
    let mut x_ticks = AxisTicks::default();
    for _ in 0..2 {
        x_map.p1 = right.max(left + 1.0);
        let xm = x_map;
        x_ticks = axis_ticks(&xm, &|t: &[Tick]| {
            let widths: Vec<f64> = t.iter().map(|t| text::width(area, &t.label, m.tick)).collect();
            t.len() <= 10
                && t.windows(2)
                    .zip(widths.windows(2))
                    .all(|(p, wd)| xm.px(p[1].value) - xm.px(p[0].value) >= (wd[0] + wd[1]) / 2.0 + m.tick)
        });
        let overflow = x_ticks
            .major
            .iter()
            .map(|t| xm.px(t.value) + text::width(area, &t.label, m.tick) / 2.0 - (w - m.pad))
            .fold(0.0, f64::max);
        if overflow <= 0.0 {
            break;
        }
        right -= overflow;
    }
    let right = x_map.p1;
    let rect = (left, top, right, bottom);

    // Grid.
    for t in &x_ticks.major {
        let x = x_map.px(t.value);
        polyline(area, &[(x, top), (x, bottom)], GRID, m.line)?;
    }
    for t in &y_ticks.major {
        let y = y_map.px(t.value);
        polyline(area, &[(left, y), (right, y)], GRID, m.line)?;
    }

    // Series.
    let drawn: Vec<Drawn> = plot
        .series
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let ci = s.color.unwrap_or(i);
            let mut runs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for &(x, y) in &s.points {
                if valid(x, lx) && valid(y, ly) {
                    runs.last_mut().unwrap().push((x_map.px(x), y_map.px(y)));
                } else if !runs.last().unwrap().is_empty() {
                    runs.push(Vec::new());
                }
            }
            let inside =
                |p: &(f64, f64)| p.0 >= left - 0.5 && p.0 <= right + 0.5 && p.1 >= top - 0.5 && p.1 <= bottom + 0.5;
            let points: Vec<(f64, f64)> = runs.iter().flatten().copied().filter(inside).collect();
            let lines = runs
                .iter()
                .filter(|r| !r.is_empty())
                .flat_map(|r| clip_polyline(r, rect))
                .collect();
            Drawn {
                label: s.label.clone(),
                style: s.style,
                color: palette(ci),
                shape: ci,
                lines,
                points,
            }
        })
        .collect();
    let lw = sc.px(1.8);
    let mr = sc.px(3.6);
    for d in &drawn {
        draw_series(area, d, lw, mr, sc)?;
    }

    // Frame, ticks and tick labels.
    area.draw(&Rectangle::new(
        [ipt((left, top)), ipt((right, bottom))],
        FRAME.stroke_width(m.line.round().max(1.0) as u32),
    ))?;
    for t in &x_ticks.major {
        let x = x_map.px(t.value);
        polyline(area, &[(x, bottom), (x, bottom + m.tick_len)], FRAME, m.line)?;
        let tw = text::width(area, &t.label, m.tick);
        let cx = x.clamp(tw / 2.0 + 1.0, (w - tw / 2.0 - 1.0).max(tw / 2.0 + 1.0));
        text::draw(
            area,
            &t.label,
            m.tick,
            TEXT,
            cx,
            bottom + m.tick_len + m.gap * 0.6,
            Align::Center,
        )?;
    }
    for &v in &x_ticks.minor {
        let x = x_map.px(v);
        polyline(area, &[(x, bottom), (x, bottom + m.minor_len)], FRAME, m.line)?;
    }
    for t in &y_ticks.major {
        let y = y_map.px(t.value);
        polyline(area, &[(left - m.tick_len, y), (left, y)], FRAME, m.line)?;
        let ty = (y - m.tick / 2.0).clamp(1.0, (h - m.tick - 1.0).max(1.0));
        text::draw(
            area,
            &t.label,
            m.tick,
            TEXT,
            left - m.tick_len - m.gap * 0.8,
            ty,
            Align::Right,
        )?;
    }
    for &v in &y_ticks.minor {
        let y = y_map.px(v);
        polyline(area, &[(left - m.minor_len, y), (left, y)], FRAME, m.line)?;
    }

    // Axis labels and title.
    if !plot.x_label.is_empty() {
        let size = text::fit(area, &plot.x_label, m.label, m.label * 0.6, w - 2.0 * m.pad);
        let tw = text::width(area, &plot.x_label, size);
        let cx = ((left + right) / 2.0).clamp(m.pad + tw / 2.0, (w - m.pad - tw / 2.0).max(m.pad));
        text::draw(area, &plot.x_label, size, TEXT, cx, h - m.pad - m.label, Align::Center)?;
    }
    if !plot.y_label.is_empty() {
        let size = text::fit(area, &plot.y_label, m.label, m.label * 0.6, h - 2.0 * m.pad);
        let tw = text::width(area, &plot.y_label, size);
        let cy = ((top + bottom) / 2.0).clamp(m.pad + tw / 2.0, (h - m.pad - tw / 2.0).max(m.pad));
        text::draw_vertical(area, &plot.y_label, size, TEXT, m.pad, cy)?;
    }
    if !plot.title.is_empty() {
        draw_title(area, &plot.title, &m, (left + right) / 2.0, w)?;
    }

    if !any_data {
        text::draw(
            area,
            "no data",
            m.label,
            RGBColor(0x90, 0x90, 0x90),
            (left + right) / 2.0,
            (top + bottom) / 2.0 - m.label / 2.0,
            Align::Center,
        )?;
    }

    draw_legend(area, &drawn, &m, rect, lw, mr, sc)?;
    Ok(())
}

/// The title, centred on `cx` but kept inside the canvas.
pub(crate) fn draw_title(area: &Area<'_>, title: &str, m: &Metrics, cx: f64, w: f64) -> Result<(), RenderError> {
    let size = text::fit(area, title, m.title, m.title * 0.6, w - 2.0 * m.pad);
    let tw = text::width(area, title, size);
    let cx = cx.clamp(m.pad + tw / 2.0, (w - m.pad - tw / 2.0).max(m.pad));
    text::draw(area, title, size, TEXT, cx, m.pad, Align::Center)
}

fn axis_ticks(map: &AxisMap, fits: &dyn Fn(&[Tick]) -> bool) -> AxisTicks {
    let (lo, hi) = map.data_range();
    if map.log {
        ticks::log(lo, hi, fits)
    } else {
        ticks::linear(lo, hi, fits)
    }
}

fn draw_series(area: &Area<'_>, d: &Drawn, lw: f64, mr: f64, sc: &Scale) -> Result<(), RenderError> {
    match d.style {
        Style::Line | Style::LinePoints => {
            for piece in &d.lines {
                if piece.len() == 1 {
                    area.draw(&Circle::new(ipt(piece[0]), (lw * 1.1).round() as i32, d.color.filled()))?;
                } else {
                    polyline(area, piece, d.color, lw)?;
                }
            }
        }
        Style::Dashed => {
            for piece in &d.lines {
                for dash in dashes(piece, sc.px(7.0), sc.px(4.5)) {
                    polyline(area, &dash, d.color, lw)?;
                }
            }
        }
        Style::Points => {}
    }
    if matches!(d.style, Style::Points | Style::LinePoints) {
        for &p in &d.points {
            marker(area, p, d.shape, mr, d.color)?;
        }
    }
    Ok(())
}

/// Draws the legend in the corner of the plot that hides the least data.
fn draw_legend(
    area: &Area<'_>,
    drawn: &[Drawn],
    m: &Metrics,
    rect: Rect,
    lw: f64,
    mr: f64,
    sc: &Scale,
) -> Result<(), RenderError> {
    let entries: Vec<&Drawn> = drawn.iter().filter(|d| !d.label.is_empty()).collect();
    if entries.is_empty() {
        return Ok(());
    }
    let (left, top, right, bottom) = rect;
    let inset = sc.px(8.0);
    let box_pad = sc.px(7.0);
    let sample_w = sc.px(30.0);
    let max_text_w = (right - left) * 0.6 - sample_w - 2.0 * box_pad;
    let mut size = m.legend;
    for d in &entries {
        size = size.min(text::fit(area, &d.label, m.legend, m.legend * 0.6, max_text_w));
    }
    let row_h = size * 1.35;
    let text_w = entries
        .iter()
        .map(|d| text::width(area, &d.label, size))
        .fold(0.0, f64::max);
    let bw = box_pad * 2.0 + sample_w + m.gap + text_w;
    let bh = box_pad * 2.0 + row_h * entries.len() as f64 - (row_h - size);

    // Candidate corners: upper right, upper left, lower right, lower left.
    let corners = [
        (right - inset - bw, top + inset),
        (left + inset, top + inset),
        (right - inset - bw, bottom - inset - bh),
        (left + inset, bottom - inset - bh),
    ];
    let mut samples: Vec<(f64, f64)> = Vec::new();
    let step = sc.px(3.0);
    for d in drawn {
        samples.extend(&d.points);
        for piece in &d.lines {
            for w in piece.windows(2) {
                let len = ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
                let n = (len / step).ceil().max(1.0) as usize;
                for k in 0..=n {
                    let t = k as f64 / n as f64;
                    samples.push((w[0].0 + (w[1].0 - w[0].0) * t, w[0].1 + (w[1].1 - w[0].1) * t));
                }
            }
        }
    }
    let margin = mr + lw;
    let hidden = |c: &(f64, f64)| {
        samples
            .iter()
            .filter(|p| {
                p.0 >= c.0 - margin && p.0 <= c.0 + bw + margin && p.1 >= c.1 - margin && p.1 <= c.1 + bh + margin
            })
            .count()
    };
    let (bx, by) = corners.iter().min_by_key(|c| hidden(c)).copied().unwrap_or(corners[0]);

    area.draw(&Rectangle::new(
        [ipt((bx, by)), ipt((bx + bw, by + bh))],
        WHITE.mix(0.88).filled(),
    ))?;
    area.draw(&Rectangle::new(
        [ipt((bx, by)), ipt((bx + bw, by + bh))],
        RGBColor(0xB0, 0xB0, 0xB0).stroke_width(m.line.round().max(1.0) as u32),
    ))?;
    for (i, d) in entries.iter().enumerate() {
        let row_top = by + box_pad + row_h * i as f64;
        let cy = row_top + size / 2.0;
        let (x0, x1) = (bx + box_pad, bx + box_pad + sample_w);
        match d.style {
            Style::Line | Style::LinePoints => polyline(area, &[(x0, cy), (x1, cy)], d.color, lw)?,
            Style::Dashed => {
                for dash in dashes(&[(x0, cy), (x1, cy)], sc.px(7.0), sc.px(4.5)) {
                    polyline(area, &dash, d.color, lw)?;
                }
            }
            Style::Points => {}
        }
        if matches!(d.style, Style::Points | Style::LinePoints) {
            marker(area, ((x0 + x1) / 2.0, cy), d.shape, mr, d.color)?;
        }
        text::draw(area, &d.label, size, TEXT, x1 + m.gap, row_top, Align::Left)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_keeps_the_inside() {
        let r = (0.0, 0.0, 10.0, 10.0);
        let pieces = clip_polyline(&[(-5.0, 5.0), (5.0, 5.0), (15.0, 5.0)], r);
        assert_eq!(pieces, vec![vec![(0.0, 5.0), (5.0, 5.0), (10.0, 5.0)]]);
        assert!(clip_polyline(&[(-5.0, -5.0), (-1.0, 20.0)], r).is_empty());
        // Out and back in gives two pieces.
        let pieces = clip_polyline(&[(2.0, 5.0), (2.0, 20.0), (8.0, 5.0)], r);
        assert_eq!(pieces.len(), 2);
    }

    #[test]
    fn dashes_alternate() {
        let d = dashes(&[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], 4.0, 2.0);
        // 20 px of path: dashes at 0–4, 6–10, 12–16, 18–20.
        assert_eq!(d.len(), 4);
        assert_eq!(d[1], vec![(6.0, 0.0), (10.0, 0.0)]);
        assert_eq!(d[2], vec![(10.0, 2.0), (10.0, 6.0)]);
    }

    #[test]
    fn ranges() {
        let r = axis_range("x", None, true, [10.0, 1000.0].into_iter()).unwrap();
        assert!((r.0 - 0.9).abs() < 1e-12 && (r.1 - 3.1).abs() < 1e-12);
        assert_eq!(axis_range("x", None, false, std::iter::empty()).unwrap(), (0.0, 1.0));
        assert!(axis_range("x", Some((0.0, 10.0)), true, std::iter::empty()).is_err());
        assert!(axis_range("y", Some((5.0, 5.0)), false, std::iter::empty()).is_err());
    }
}
