//! Super-resolution images of localization tables.
//!
//! - **Histogram**: the number of localizations per pixel.
//! - **Gaussian**: each localization spread over the pixels as a
//!   pixel-integrated Gaussian of its own lateral uncertainty (the mean of
//!   `uncertainty_x/_y`, or a fixed σ), normalized to 1 — a picture whose
//!   blur says how well each point is known (Baddeley et al., Microsc.
//!   Microanal. 2010). Separable: ≤ 2·(6σ/pixel + 4) erf per localization.
//! - **Triangulation**: jittered triangulation ([`triangulate`]): the mean
//!   over jittered copies of the table of a Delaunay-triangle density, sharp
//!   where localizations are dense and smooth where they are sparse.
//!
//! All sum to the number of localizations inside the region (the Gaussian
//! less what falls past its edge), and run on several threads, each over
//! its share of the table (or of the triangulation's copies) into an image
//! of its own, added at the end. [`render_z`] also gives each pixel's mean
//! z, which [`colour`] turns into a z-coloured PNG with a colour bar.

pub mod colour;
mod delaunay;
pub mod triangulate;

use std::path::Path;

use smlm_core::Localization;

use crate::PostError;

/// How each localization is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    Histogram,
    /// σ (nm) fixed, or None: each localization's own uncertainty.
    Gaussian {
        sigma_nm: Option<f64>,
    },
    /// Jittered triangulation: `copies` (1–1000) copies, each localization
    /// moved by a Gaussian of σ (nm; fixed, or None: its own uncertainty),
    /// jittered reproducibly from `seed`.
    Triangulation {
        sigma_nm: Option<f64>,
        copies: usize,
        seed: u64,
    },
}

/// The most copies a triangulation averages.
pub const MAX_COPIES: usize = 1000;

/// What to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderSpec {
    /// Pixel size of the image (nm).
    pub pixel_nm: f64,
    /// [x0, y0, x1, y1] (nm); None: the table's extent.
    pub region_nm: Option<[f64; 4]>,
    pub method: Method,
    pub threads: usize,
}

/// The largest image rendered (pixels): 2¹⁶ × 2¹⁶ would be 16 GB of f32.
pub const MAX_PIXELS: usize = 1 << 28;

/// A rendered image: localizations per pixel, row-major, y down.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub pixel_nm: f64,
    /// Sample coordinates (nm) of the image's top-left corner.
    pub origin_nm: (f64, f64),
    pub data: Vec<f32>,
}

/// Smallest σ (nm) of a Gaussian, and the σ of a localization whose
/// uncertainty is unknown (NaN) — each as a fraction of the pixel size.
const MIN_SIGMA_PX: f64 = 0.1;

/// A localization's blur (px): σ (nm) if given, else the mean of its
/// uncertainties in x and y; at least [`MIN_SIGMA_PX`], which is also the
/// blur of a localization whose uncertainty is unknown.
fn sigma_px(l: &Localization, sigma_nm: Option<f64>, p: f64) -> f64 {
    let s_nm = sigma_nm.unwrap_or_else(|| l.uncertainty_nm());
    if s_nm.is_finite() { s_nm / p } else { MIN_SIGMA_PX }.max(MIN_SIGMA_PX)
}

/// What the threads draw into: localizations per pixel (`d`) and, for a
/// z image, the weight of the localizations with a finite z (`zw`) and
/// their weighted z sum (`zs`, nm); both empty otherwise.
struct Channels {
    d: Vec<f32>,
    zw: Vec<f32>,
    zs: Vec<f32>,
}

impl Channels {
    fn new(n: usize, with_z: bool) -> Self {
        let z = if with_z { n } else { 0 };
        Channels {
            d: vec![0.0; n],
            zw: vec![0.0; z],
            zs: vec![0.0; z],
        }
    }

    /// The pixelwise sum of the threads' images.
    fn sum(parts: Vec<Channels>, n: usize, with_z: bool) -> Self {
        let mut out = Channels::new(n, with_z);
        for part in parts {
            for (o, p) in [(&mut out.d, part.d), (&mut out.zw, part.zw), (&mut out.zs, part.zs)] {
                for (d, v) in o.iter_mut().zip(p) {
                    *d += v;
                }
            }
        }
        out
    }
}

/// Renders `locs` (finite positions only; NaN rows are skipped).
pub fn render(locs: &[Localization], spec: &RenderSpec) -> Result<Image, PostError> {
    render_impl(locs, spec, false).map(|(img, _)| img)
}

/// Renders `locs` as [`render`] does, and the mean z (nm) of each pixel's
/// localizations, weighted as they are drawn (NaN where none has a finite
/// z): the colour of a z-coloured picture.
pub fn render_z(locs: &[Localization], spec: &RenderSpec) -> Result<(Image, Vec<f32>), PostError> {
    let (img, ch) = render_impl(locs, spec, true)?;
    let z = ch
        .zw
        .iter()
        .zip(&ch.zs)
        .map(|(&w, &s)| if w > 0.0 { s / w } else { f32::NAN })
        .collect();
    Ok((img, z))
}

fn render_impl(locs: &[Localization], spec: &RenderSpec, with_z: bool) -> Result<(Image, Channels), PostError> {
    let bad = |m: String| Err(PostError::Invalid(m));
    if !(spec.pixel_nm.is_finite() && spec.pixel_nm > 0.0) {
        return bad(format!(
            "--pixel-size must be a positive number of nm, got {}",
            spec.pixel_nm
        ));
    }
    if let Method::Gaussian { sigma_nm: Some(s) } | Method::Triangulation { sigma_nm: Some(s), .. } = spec.method {
        if !(s.is_finite() && s > 0.0) {
            return bad(format!("--sigma must be a positive number of nm, got {s}"));
        }
    }
    if let Method::Triangulation { copies, .. } = spec.method {
        if !(1..=MAX_COPIES).contains(&copies) {
            return bad(format!("--jitter must be 1 to {MAX_COPIES} copies, got {copies}"));
        }
    }
    let mut finite: Vec<&Localization> = locs
        .iter()
        .filter(|l| l.x_nm.is_finite() && l.y_nm.is_finite())
        .collect();
    let [x0, y0, x1, y1] = match spec.region_nm {
        Some(r) => {
            if !(r.iter().all(|v| v.is_finite()) && r[2] > r[0] && r[3] > r[1]) {
                return bad(format!(
                    "--region must be X0,Y0,X1,Y1 in nm with X0 < X1 and Y0 < Y1, got {},{},{},{}",
                    r[0], r[1], r[2], r[3]
                ));
            }
            r
        }
        None => {
            if finite.is_empty() {
                return bad("the table has no localizations to render".into());
            }
            let (mut a, mut b, mut c, mut d) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for l in &finite {
                (a, b, c, d) = (a.min(l.x_nm), b.min(l.y_nm), c.max(l.x_nm), d.max(l.y_nm));
            }
            // Whole pixels around the points, one pixel of margin.
            let p = spec.pixel_nm;
            [
                (a / p).floor() * p - p,
                (b / p).floor() * p - p,
                (c / p).ceil() * p + p,
                (d / p).ceil() * p + p,
            ]
        }
    };
    let (w, h) = (
        ((x1 - x0) / spec.pixel_nm).ceil() as usize,
        ((y1 - y0) / spec.pixel_nm).ceil() as usize,
    );
    if w == 0 || h == 0 || w.saturating_mul(h) > MAX_PIXELS {
        return bad(format!(
            "the image would be {w}×{h} px at {} nm pixels (at most {MAX_PIXELS} px): use a larger --pixel-size or a --region",
            spec.pixel_nm
        ));
    }
    // Drawn tile by tile (64 px squares): neighbouring localizations touch
    // the same cache lines, instead of one random row each; each thread
    // gets a band of tiles.
    if let Method::Gaussian { .. } = spec.method {
        let tile = 64.0 * spec.pixel_nm;
        let key = |l: &Localization| {
            let (tx, ty) = (
                ((l.x_nm - x0) / tile).max(0.0) as u64,
                ((l.y_nm - y0) / tile).max(0.0) as u64,
            );
            (ty << 32) | tx.min(u32::MAX as u64)
        };
        // Keys computed once and sorted with their rows: a comparator that
        // reads each row through its pointer misses the cache on every
        // comparison (10⁷ rows: 17 s against ~1 s).
        let mut keyed: Vec<(u64, &Localization)> = finite.iter().map(|&l| (key(l), l)).collect();
        keyed.sort_unstable_by_key(|p| p.0);
        finite = keyed.into_iter().map(|p| p.1).collect();
    }
    let geom = Geom {
        x0,
        y0,
        p: spec.pixel_nm,
        w,
        h,
    };
    let ch = if let Method::Triangulation { sigma_nm, copies, seed } = spec.method {
        triangulate::draw(
            &finite,
            &geom,
            sigma_nm,
            copies,
            seed,
            spec.threads.clamp(1, 64),
            with_z,
        )
    } else {
        let threads = spec.threads.clamp(1, 64).min(finite.len().max(1));
        let chunk = finite.len().div_ceil(threads).max(1);
        let parts: Vec<Channels> = std::thread::scope(|s| {
            let handles: Vec<_> = finite
                .chunks(chunk)
                .map(|part| {
                    s.spawn(move || {
                        if with_z {
                            draw::<true>(part, &geom, spec.method)
                        } else {
                            draw::<false>(part, &geom, spec.method)
                        }
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("a render thread panicked"))
                .collect()
        });
        Channels::sum(parts, w * h, with_z)
    };
    let Channels { d, zw, zs } = ch;
    let img = Image {
        width: w,
        height: h,
        pixel_nm: spec.pixel_nm,
        origin_nm: (x0, y0),
        data: d,
    };
    Ok((img, Channels { d: Vec::new(), zw, zs }))
}

#[derive(Debug, Clone, Copy)]
struct Geom {
    x0: f64,
    y0: f64,
    p: f64,
    w: usize,
    h: usize,
}

/// One thread's share into an image of its own (and, if `Z`, its z
/// channels). Triangulation is drawn by [`triangulate`].
fn draw<const Z: bool>(locs: &[&Localization], g: &Geom, method: Method) -> Channels {
    let mut ch = Channels::new(g.w * g.h, Z);
    let (mut wx, mut wy) = (Vec::new(), Vec::new());
    for l in locs {
        let (u, v) = ((l.x_nm - g.x0) / g.p, (l.y_nm - g.y0) / g.p);
        let z = l.z_nm as f32;
        let has_z = Z && z.is_finite();
        match method {
            Method::Histogram => {
                if u >= 0.0 && v >= 0.0 && (u as usize) < g.w && (v as usize) < g.h {
                    let i = v as usize * g.w + u as usize;
                    ch.d[i] += 1.0;
                    if has_z {
                        ch.zw[i] += 1.0;
                        ch.zs[i] += z;
                    }
                }
            }
            Method::Gaussian { sigma_nm } => {
                let s = sigma_px(l, sigma_nm, g.p);
                let (cx0, nx) = weights(u, s, g.w, &mut wx);
                let (cy0, ny) = weights(v, s, g.h, &mut wy);
                for (j, &ay) in wy[..ny].iter().enumerate() {
                    let at = (cy0 + j) * g.w + cx0;
                    let row = &mut ch.d[at..at + nx];
                    for (o, &ax) in row.iter_mut().zip(&wx[..nx]) {
                        *o += (ax * ay) as f32;
                    }
                    if has_z {
                        for (k, &ax) in wx[..nx].iter().enumerate() {
                            let a = (ax * ay) as f32;
                            ch.zw[at + k] += a;
                            ch.zs[at + k] += a * z;
                        }
                    }
                }
            }
            Method::Triangulation { .. } => unreachable!("drawn by triangulate::draw"),
        }
    }
    ch
}

/// erf(u) to ~10⁻⁷ (smlm-fit's erfc with its fast exp): plenty for a picture.
#[inline]
fn erf(u: f64) -> f64 {
    smlm_fit::gauss2d::erf_with_exp(u, smlm_fit::fastmath::exp(-u * u))
}

/// The pixel-integrated 1-D Gaussian of centre `c` and width `s` (px) on
/// pixels 0..n: the first pixel and the count, weights into `out`. The
/// window reaches 3σ + 1 px each side and is normalized to 1 before the
/// image's edge clips it (what falls beyond the edge is lost, as it should).
fn weights(c: f64, s: f64, n: usize, out: &mut Vec<f64>) -> (usize, usize) {
    let r = (3.0 * s).ceil() + 1.0;
    let (a, b) = ((c - r).floor(), (c + r).ceil());
    let k = 1.0 / (std::f64::consts::SQRT_2 * s);
    let total = 0.5 * (erf((b - c) * k) - erf((a - c) * k));
    let lo = a.max(0.0) as usize;
    let hi = (b.max(0.0) as usize).min(n);
    out.clear();
    if lo >= hi {
        return (0, 0);
    }
    let mut e0 = erf((lo as f64 - c) * k);
    for i in lo..hi {
        let e1 = erf((i as f64 + 1.0 - c) * k);
        out.push(0.5 * (e1 - e0) / total);
        e0 = e1;
    }
    (lo, hi - lo)
}

/// How a PNG's grey levels are chosen: values at the `low` and `high`
/// percentiles of the non-empty pixels map to the ends of the colour map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contrast {
    pub low_percentile: f64,
    pub high_percentile: f64,
}

impl Default for Contrast {
    fn default() -> Self {
        Contrast {
            low_percentile: 0.0,
            high_percentile: 99.5,
        }
    }
}

/// The perceptual colour map (matplotlib's inferno at 0, 1/8, …, 1): dark
/// for empty, light for dense, monotonic in lightness.
const INFERNO: [(u8, u8, u8); 9] = [
    (0x00, 0x00, 0x04),
    (0x1F, 0x0C, 0x48),
    (0x55, 0x0F, 0x6D),
    (0x88, 0x22, 0x6A),
    (0xBA, 0x36, 0x55),
    (0xE3, 0x59, 0x33),
    (0xF9, 0x8C, 0x0A),
    (0xF9, 0xC9, 0x32),
    (0xFC, 0xFF, 0xA4),
];

fn inferno(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * 8.0;
    let i = (t.floor() as usize).min(7);
    let f = t - i as f64;
    let (a, b) = (INFERNO[i], INFERNO[i + 1]);
    let mix = |x: u8, y: u8| (x as f64 + f * (y as f64 - x as f64)).round() as u8;
    [mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2)]
}

/// A scale bar length (nm) of 1, 2 or 5 × 10ᵏ, about a fifth of `width_nm`.
pub fn scale_bar_nm(width_nm: f64) -> f64 {
    let target = (width_nm / 5.0).max(1e-9);
    let e = 10f64.powf(target.log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * e)
        .find(|&v| v <= target)
        .unwrap_or(e)
}

/// The image as RGB bytes: inferno between the contrast's percentiles, and
/// a white scale bar (returned, nm) in the bottom-right corner.
pub fn to_rgb(img: &Image, contrast: &Contrast) -> Result<(Vec<u8>, f64), PostError> {
    let (lo, hi) = levels(img, contrast)?;
    let mut rgb = Vec::with_capacity(img.data.len() * 3);
    for &v in &img.data {
        rgb.extend(inferno((v as f64 - lo) / (hi - lo)));
    }
    let bar_nm = draw_scale_bar(&mut rgb, img);
    Ok((rgb, bar_nm))
}

/// The values (localizations per pixel) at the ends of the colour map: the
/// contrast's percentiles of the non-empty pixels (0 for a low percentile
/// of 0).
fn levels(img: &Image, contrast: &Contrast) -> Result<(f64, f64), PostError> {
    let (lo_p, hi_p) = (contrast.low_percentile, contrast.high_percentile);
    if !(0.0..=100.0).contains(&lo_p) || !(0.0..=100.0).contains(&hi_p) || lo_p >= hi_p {
        return Err(PostError::Invalid(format!(
            "--contrast must be LOW:HIGH percentiles with 0 ≤ LOW < HIGH ≤ 100, got {lo_p}:{hi_p}"
        )));
    }
    let mut lit: Vec<f32> = img.data.iter().copied().filter(|&v| v > 0.0).collect();
    Ok(if lit.is_empty() {
        (0.0, 1.0)
    } else {
        let at = |p: f64, v: &mut Vec<f32>| -> f64 {
            let k = ((p / 100.0) * (v.len() - 1) as f64).round() as usize;
            *v.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1 as f64
        };
        let lo = if lo_p <= 0.0 { 0.0 } else { at(lo_p, &mut lit) };
        let hi = at(hi_p, &mut lit).max(lo + 1e-12);
        (lo, hi)
    })
}

/// Draws the white scale bar into the image's RGB bytes (rows of
/// `img.width` pixels): a fifth of the width rounded to 1, 2 or 5 × 10ᵏ nm
/// (returned), 1/60 of the height thick, 1/30 from the bottom-right corner.
fn draw_scale_bar(rgb: &mut [u8], img: &Image) -> f64 {
    let bar_nm = scale_bar_nm(img.width as f64 * img.pixel_nm);
    let len = (bar_nm / img.pixel_nm).round() as usize;
    let (thick, pad) = ((img.height / 60).max(1), (img.width.min(img.height) / 30).max(1));
    if len + pad < img.width && thick + pad < img.height {
        for r in img.height - pad - thick..img.height - pad {
            for c in img.width - pad - len..img.width - pad {
                rgb[(r * img.width + c) * 3..][..3].copy_from_slice(&[255, 255, 255]);
            }
        }
    }
    bar_nm
}

/// Writes the image as an 8-bit RGB PNG (atomically); returns the scale
/// bar's length (nm).
pub fn write_png(path: &Path, img: &Image, contrast: &Contrast) -> Result<f64, PostError> {
    let (rgb, bar) = to_rgb(img, contrast)?;
    write_rgb_png(path, &rgb, img.width, img.height, img.pixel_nm)?;
    Ok(bar)
}

/// Writes RGB bytes as an 8-bit PNG with its pixel size (nm) as pixels per
/// metre, so viewers know the scale; atomically.
fn write_rgb_png(path: &Path, rgb: &[u8], width: usize, height: usize, pixel_nm: f64) -> Result<(), PostError> {
    let mut f = smlm_io::AtomicFile::create(path)?;
    {
        let mut enc = png::Encoder::new(f.writer(), width as u32, height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let ppm = (1e9 / pixel_nm).round().min(u32::MAX as f64) as u32;
        enc.set_pixel_dims(Some(png::PixelDimensions {
            xppu: ppm,
            yppu: ppm,
            unit: png::Unit::Meter,
        }));
        let io = |e: png::EncodingError| PostError::Invalid(format!("cannot write {}: {e}", path.display()));
        let mut w = enc.write_header().map_err(io)?;
        w.write_image_data(rgb).map_err(io)?;
        w.finish().map_err(io)?;
    }
    f.commit()?;
    Ok(())
}

/// Reads an 8-bit RGB PNG (as [`write_png`] and
/// [`colour::write_png_z`] write them) back: width, height (px), RGB bytes.
pub fn read_png_rgb(path: &Path) -> Result<(usize, usize, Vec<u8>), PostError> {
    let bad = |e: String| PostError::Invalid(format!("cannot read {}: {e}", path.display()));
    let f = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let mut r = png::Decoder::new(std::io::BufReader::new(f))
        .read_info()
        .map_err(|e| bad(e.to_string()))?;
    let mut buf = vec![0; r.output_buffer_size().ok_or_else(|| bad("too large".into()))?];
    let info = r.next_frame(&mut buf).map_err(|e| bad(e.to_string()))?;
    if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
        return Err(bad(format!(
            "not 8-bit RGB but {:?} {:?}",
            info.color_type, info.bit_depth
        )));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width as usize, info.height as usize, buf))
}

/// The TIFF resolution (pixels per centimetre, the TIFF unit most readers
/// know) of `pixel_nm`, as the largest-denominator rational that fits.
fn pixels_per_cm(pixel_nm: f64) -> tiff::encoder::Rational {
    let r = 1e7 / pixel_nm;
    let mut d = 1_000_000u32;
    while d > 1 && r * d as f64 > u32::MAX as f64 {
        d /= 10;
    }
    tiff::encoder::Rational {
        n: (r * d as f64).round().clamp(1.0, u32::MAX as f64) as u32,
        d,
    }
}

/// Writes the image as a float32 TIFF (localizations per pixel), atomically,
/// with its pixel size: X/YResolution in pixels per centimetre
/// (ResolutionUnit 3), which GIMP, tifffile and Bio-Formats read, and an
/// ImageJ description with `unit=um`, which makes ImageJ/Fiji convert
/// those centimetres to µm (ImageJ only does so for "um").
pub fn write_tiff(path: &Path, img: &Image) -> Result<(), PostError> {
    use tiff::encoder::{colortype, TiffEncoder};
    use tiff::tags::{ResolutionUnit, Tag};
    let mut f = smlm_io::AtomicFile::create(path)?;
    let fail = |e: tiff::TiffError| PostError::Invalid(format!("cannot write {}: {e}", path.display()));
    {
        let mut enc = TiffEncoder::new(f.writer()).map_err(fail)?;
        let mut im = enc
            .new_image::<colortype::Gray32Float>(img.width as u32, img.height as u32)
            .map_err(fail)?;
        let desc = format!(
            "ImageJ=1.54f\nunit=um\nsmlm render: pixel {} nm, origin {:.3},{:.3} nm\n",
            img.pixel_nm, img.origin_nm.0, img.origin_nm.1
        );
        im.encoder()
            .write_tag(Tag::ImageDescription, desc.as_str())
            .map_err(fail)?;
        im.resolution(ResolutionUnit::Centimeter, pixels_per_cm(img.pixel_nm));
        im.write_data(&img.data).map_err(fail)?;
    }
    f.commit()?;
    Ok(())
}
