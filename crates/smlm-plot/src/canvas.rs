//! The supersampled in-memory canvas, PNG encoding and the atomic write.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{text, PlotError, RenderError};

/// The drawing surface every figure is drawn on (canvas pixels).
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// The largest side accepted, in output pixels.
const MAX_SIDE: u32 = 16_384;

/// Converts design sizes to canvas pixels. A design unit is one output
/// pixel of a 640 px wide figure; larger figures scale their text and lines
/// with their size (clamped), and everything is multiplied by the
/// supersampling factor.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scale {
    /// Canvas pixels per design unit.
    pub unit: f64,
    /// Canvas size in pixels.
    pub width: f64,
    pub height: f64,
}

impl Scale {
    fn new(width: u32, height: u32, ss: u32) -> Self {
        // A 640×480 figure has factor 1; a 1200×800 one about 1.6.
        let f = (f64::from(width).min(f64::from(height) * 4.0 / 3.0) / 640.0).clamp(0.8, 3.0);
        Scale {
            unit: f * f64::from(ss),
            width: f64::from(width * ss),
            height: f64::from(height * ss),
        }
    }

    /// `v` design units in canvas pixels.
    pub fn px(&self, v: f64) -> f64 {
        v * self.unit
    }
}

/// Renders with `draw` onto a white canvas and writes the PNG atomically.
pub(crate) fn render_to_file<F>(path: &Path, width: u32, height: u32, draw: F) -> Result<(), PlotError>
where
    F: FnOnce(&Area<'_>, &Scale) -> Result<(), RenderError>,
{
    if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(PlotError::InvalidSize {
            path: path.to_path_buf(),
            width,
            height,
        });
    }
    let dir = parent_dir(path);
    if !dir.is_dir() {
        return Err(PlotError::MissingDirectory {
            path: path.to_path_buf(),
            dir,
        });
    }
    text::ensure_font().map_err(|e| e.at(path))?;

    // Supersample 2× unless the canvas would get huge.
    let ss: u32 = if u64::from(width) * u64::from(height) <= 4096 * 4096 {
        2
    } else {
        1
    };
    let (cw, ch) = (width * ss, height * ss);
    let mut buf = vec![255u8; cw as usize * ch as usize * 3];
    {
        let area = BitMapBackend::with_buffer(&mut buf, (cw, ch)).into_drawing_area();
        let scale = Scale::new(width, height, ss);
        area.fill(&WHITE)
            .map_err(RenderError::from)
            .and_then(|_| draw(&area, &scale))
            .and_then(|_| area.present().map_err(RenderError::from))
            .map_err(|e| e.at(path))?;
    }
    let rgb = downsample(&buf, cw as usize, ch as usize, ss as usize);
    let png = encode_png(&rgb, width, height).map_err(|detail| PlotError::Encode {
        path: path.to_path_buf(),
        detail,
    })?;
    write_atomic(path, &dir, &png)
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Averages `ss`×`ss` blocks of an RGB image.
fn downsample(buf: &[u8], cw: usize, ch: usize, ss: usize) -> Vec<u8> {
    if ss == 1 {
        return buf.to_vec();
    }
    let (w, h) = (cw / ss, ch / ss);
    let n = (ss * ss) as u32;
    let mut out = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            for dy in 0..ss {
                let row = (y * ss + dy) * cw;
                for dx in 0..ss {
                    let i = (row + x * ss + dx) * 3;
                    acc[0] += u32::from(buf[i]);
                    acc[1] += u32::from(buf[i + 1]);
                    acc[2] += u32::from(buf[i + 2]);
                }
            }
            let o = (y * w + x) * 3;
            for c in 0..3 {
                out[o + c] = ((acc[c] + n / 2) / n) as u8;
            }
        }
    }
    out
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| e.to_string())?;
    writer.write_image_data(rgb).map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

/// Removes the temporary file unless disarmed.
struct TempGuard {
    tmp: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `data` to `.<name>.tmp-<pid>-<n>` in `dir`, then renames it onto `path`.
fn write_atomic(path: &Path, dir: &Path, data: &[u8]) -> Result<(), PlotError> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let werr = |err| PlotError::Write {
        path: path.to_path_buf(),
        err,
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plot.png".to_string());
    let tmp = dir.join(format!(
        ".{name}.tmp-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let mut guard = TempGuard { tmp, armed: true };
    let mut file = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&guard.tmp)
        .map_err(werr)?;
    file.write_all(data).map_err(werr)?;
    file.sync_all().map_err(werr)?;
    drop(file);
    fs::rename(&guard.tmp, path).map_err(werr)?;
    guard.armed = false;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_averages_blocks() {
        // 2×2 canvas, one output pixel: black, white, white, white.
        let buf = [0, 0, 0, 255, 255, 255, 255, 255, 255, 255, 255, 255];
        assert_eq!(downsample(&buf, 2, 2, 2), vec![191, 191, 191]);
    }
}
