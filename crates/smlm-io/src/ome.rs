//! Acquisition metadata of a movie, in real units: the sample pixel size,
//! the exposure and the camera ROI's origin on the sensor, from whichever of
//! these page 0 carries:
//!
//! - OME-XML in the ImageDescription (OME-TIFF): the first `Pixels`
//!   element's `PhysicalSizeX`/`PhysicalSizeY` (unit attribute
//!   `PhysicalSizeXUnit`, default µm as in the OME schema), `SizeC`,
//!   `SizeZ`, `SizeT`, `DimensionOrder`, and the first `Plane`'s
//!   `ExposureTime` (unit `ExposureTimeUnit`, default s);
//! - Micro-Manager's per-image JSON in the private TIFF tag 51123
//!   (MicroManagerMetadata): `"ROI": "x-y-w-h"` (or `[x, y, w, h]`),
//!   `"ROI-X-start"`/`"ROI-Y-start"` (MMCore), `"PixelSizeUm"` (0 means
//!   uncalibrated) and `"Exposure-ms"`;
//! - an ImageJ header (`ImageJ=…`) with `unit=micron|um|µm|nm`: the pixel
//!   size is 1/XResolution in that unit. A plain TIFF's XResolution is a
//!   print resolution (dots per inch), not a sample pixel size, and is ignored.
//!
//! The scanners are deliberately small and tolerant (no XML or JSON
//! library): malformed text gives absent fields, never an error.

/// What the movie's own metadata say; `None` where they say nothing usable.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MovieMetadata {
    /// Sample pixel size along x (nm), and where it came from
    /// ("OME-XML", "Micro-Manager metadata", "ImageJ header").
    pub pixel_size_nm: Option<f64>,
    /// Sample pixel size along y (nm), when given separately.
    pub pixel_size_y_nm: Option<f64>,
    pub pixel_size_from: Option<&'static str>,
    /// Exposure time of one frame (s).
    pub exposure_s: Option<f64>,
    /// The camera ROI's top-left pixel on the sensor (column, row; px),
    /// and where it came from.
    pub roi_origin_px: Option<(usize, usize)>,
    pub roi_origin_from: Option<&'static str>,
    /// OME `SizeC`, `SizeZ`, `SizeT` and `DimensionOrder` (e.g. "XYCZT").
    pub size_c: Option<usize>,
    pub size_z: Option<usize>,
    pub size_t: Option<usize>,
    pub dimension_order: Option<String>,
}

impl MovieMetadata {
    /// Whether nothing was found.
    pub fn is_empty(&self) -> bool {
        *self == MovieMetadata::default()
    }
}

/// Length (nm) of one `unit` (OME unit symbols and ImageJ's spellings);
/// None for non-physical units ("pixel", "reference frame") or unknown ones.
pub fn length_unit_nm(unit: &str) -> Option<f64> {
    Some(match unit.trim() {
        "m" => 1e9,
        "cm" => 1e7,
        "mm" => 1e6,
        // U+00B5 micro sign, U+03BC Greek mu, ASCII and ImageJ's spellings
        // (ImageJ escapes µ as \u00B5 in its header).
        "µm" | "μm" | "um" | "micron" | "microns" | "\\u00B5m" | "\\u00b5m" => 1e3,
        "nm" => 1.0,
        "Å" | "angstrom" => 0.1,
        "pm" => 1e-3,
        _ => return None,
    })
}

/// Duration (s) of one `unit` (OME time unit symbols).
pub fn time_unit_s(unit: &str) -> Option<f64> {
    Some(match unit.trim() {
        "s" => 1.0,
        "ms" => 1e-3,
        "µs" | "μs" | "us" => 1e-6,
        "ns" => 1e-9,
        "min" => 60.0,
        "h" => 3600.0,
        _ => return None,
    })
}

/// A positive finite number, or None.
fn positive(v: f64) -> Option<f64> {
    (v.is_finite() && v > 0.0).then_some(v)
}

/// The attributes of the first start tag named `name` (any namespace
/// prefix: `<Pixels …>` or `<ome:Pixels …>`), as (name, value) pairs with
/// the five XML entities decoded. None if there is no such tag.
fn first_element<'a>(xml: &'a str, name: &str) -> Option<Vec<(&'a str, String)>> {
    let mut rest = xml;
    while let Some(i) = rest.find('<') {
        rest = &rest[i + 1..];
        let end = rest
            .find(|c: char| c.is_whitespace() || c == '>' || c == '/')
            .unwrap_or(rest.len());
        let tag = &rest[..end];
        let local = tag.rsplit(':').next().unwrap_or(tag);
        if local == name {
            let body = &rest[end..];
            let close = body.find('>').unwrap_or(body.len());
            return Some(attributes(&body[..close]));
        }
    }
    None
}

/// `a="1" b='2'` pairs of a start tag's body; stops at the first thing
/// that is not an attribute.
fn attributes(mut s: &str) -> Vec<(&str, String)> {
    let mut out = Vec::new();
    loop {
        s = s.trim_start();
        let Some(eq) = s.find('=') else { break };
        let key = s[..eq].trim();
        if key.is_empty() || key.contains(|c: char| c.is_whitespace() || c == '<' || c == '>') {
            break;
        }
        let v = s[eq + 1..].trim_start();
        let Some(q) = v.chars().next().filter(|&c| c == '"' || c == '\'') else {
            break;
        };
        let Some(close) = v[1..].find(q) else { break };
        out.push((key, unescape(&v[1..1 + close])));
        s = &v[close + 2..];
    }
    out
}

fn unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_string();
    }
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

fn attr<'b>(a: &'b [(&str, String)], key: &str) -> Option<&'b str> {
    a.iter().find(|(k, _)| *k == key).map(|(_, v)| v.as_str())
}

/// Reads OME-XML (the ImageDescription of an OME-TIFF's first page) into `m`.
/// Returns whether the text is OME-XML at all.
pub fn read_ome_xml(xml: &str, m: &mut MovieMetadata) -> bool {
    if !xml.trim_start().starts_with('<') || !xml.contains("OME") {
        return false;
    }
    let Some(px) = first_element(xml, "Pixels") else {
        return true;
    };
    let length = |v: &str, u: &str| -> Option<f64> {
        let value: f64 = attr(&px, v)?.trim().parse().ok()?;
        let unit = attr(&px, u).unwrap_or("µm");
        positive(value * length_unit_nm(unit)?)
    };
    if let Some(x) = length("PhysicalSizeX", "PhysicalSizeXUnit") {
        m.pixel_size_nm = Some(x);
        m.pixel_size_y_nm = length("PhysicalSizeY", "PhysicalSizeYUnit");
        m.pixel_size_from = Some("OME-XML");
    }
    let count = |k: &str| {
        attr(&px, k)
            .and_then(|v| v.trim().parse::<usize>().ok())
            .filter(|&v| v > 0)
    };
    m.size_c = count("SizeC");
    m.size_z = count("SizeZ");
    m.size_t = count("SizeT");
    m.dimension_order = attr(&px, "DimensionOrder").map(|s| s.trim().to_string());
    if let Some(plane) = first_element(xml, "Plane") {
        let t = attr(&plane, "ExposureTime").and_then(|v| v.trim().parse::<f64>().ok());
        let unit = attr(&plane, "ExposureTimeUnit").unwrap_or("s");
        if let (Some(t), Some(u)) = (t, time_unit_s(unit)) {
            m.exposure_s = positive(t * u);
        }
    }
    true
}

/// The raw value after `"key":` in JSON text (a string's contents, or a
/// number / array up to the next `,` `}` or `]`), for the first occurrence
/// of the key. Tolerant: any malformation gives None.
fn json_value<'a>(json: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("\"{key}\"");
    let mut from = 0;
    while let Some(i) = json.get(from..)?.find(&pat) {
        let after = json.get(from + i + pat.len()..)?.trim_start();
        from += i + pat.len();
        let Some(v) = after.strip_prefix(':') else { continue };
        let v = v.trim_start();
        if let Some(s) = v.strip_prefix('"') {
            return s.find('"').map(|e| &s[..e]);
        }
        if let Some(s) = v.strip_prefix('[') {
            return s.find(']').map(|e| &s[..e]);
        }
        let e = v.find([',', '}', ']', '\n']).unwrap_or(v.len());
        return Some(v[..e].trim());
    }
    None
}

/// Reads Micro-Manager's per-image JSON (TIFF tag 51123) into `m`; fields
/// already set (from OME-XML) are kept.
pub fn read_micromanager_json(json: &str, m: &mut MovieMetadata) {
    let num = |k: &str| json_value(json, k).and_then(|v| v.trim().parse::<f64>().ok());
    if m.roi_origin_px.is_none() {
        // "ROI": "x-y-w-h" (or an array [x, y, w, h]), else MMCore's keys.
        let roi = json_value(json, "ROI").and_then(|v| {
            let parts: Vec<usize> = v
                .split(['-', ','])
                .map(|p| p.trim().parse::<usize>())
                .collect::<Result<_, _>>()
                .ok()?;
            (parts.len() == 4).then(|| (parts[0], parts[1]))
        });
        let start = || {
            let x = num("ROI-X-start")?;
            let y = num("ROI-Y-start")?;
            (x >= 0.0 && y >= 0.0 && x.fract() == 0.0 && y.fract() == 0.0 && x < 1e7 && y < 1e7)
                .then_some((x as usize, y as usize))
        };
        if let Some(o) = roi.or_else(start) {
            m.roi_origin_px = Some(o);
            m.roi_origin_from = Some("Micro-Manager metadata");
        }
    }
    if m.pixel_size_nm.is_none() {
        if let Some(um) = num("PixelSizeUm").and_then(positive) {
            m.pixel_size_nm = Some(um * 1e3);
            m.pixel_size_from = Some("Micro-Manager metadata");
        }
    }
    if m.exposure_s.is_none() {
        m.exposure_s = num("Exposure-ms").and_then(positive).map(|ms| ms * 1e-3);
    }
}

/// Reads an ImageJ header's `unit=` with the page's XResolution and
/// YResolution (pixels per unit) into `m`, when no pixel size is known yet.
pub fn read_imagej(desc: &str, x_resolution: Option<f64>, y_resolution: Option<f64>, m: &mut MovieMetadata) {
    if m.pixel_size_nm.is_some() || !desc.starts_with("ImageJ=") {
        return;
    }
    let Some(unit) = desc.lines().find_map(|l| l.trim().strip_prefix("unit=")) else {
        return;
    };
    let Some(u) = length_unit_nm(unit) else { return };
    let size = |r: Option<f64>| r.and_then(positive).and_then(|r| positive(u / r));
    if let Some(x) = size(x_resolution) {
        m.pixel_size_nm = Some(x);
        m.pixel_size_y_nm = size(y_resolution);
        m.pixel_size_from = Some("ImageJ header");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ome_units_and_prefixes() {
        let xml = r#"<?xml version="1.0"?><ome:OME xmlns:ome="x"><ome:Image ID="Image:0"><ome:Pixels DimensionOrder="XYCZT" PhysicalSizeX="0.108" PhysicalSizeY = '0.108' SizeC="1" SizeT="500" SizeZ="1"><ome:Plane TheT="0" ExposureTime="30" ExposureTimeUnit="ms"/></ome:Pixels></ome:Image></ome:OME>"#;
        let mut m = MovieMetadata::default();
        assert!(read_ome_xml(xml, &mut m));
        assert!((m.pixel_size_nm.unwrap() - 108.0).abs() < 1e-9);
        assert!((m.pixel_size_y_nm.unwrap() - 108.0).abs() < 1e-9);
        assert_eq!((m.size_c, m.size_z, m.size_t), (Some(1), Some(1), Some(500)));
        assert_eq!(m.dimension_order.as_deref(), Some("XYCZT"));
        assert!((m.exposure_s.unwrap() - 0.03).abs() < 1e-12);
        for (v, u, nm) in [
            ("65", "nm", 65.0),
            ("6.5e-8", "m", 65.0),
            ("0.000065", "mm", 65.0),
            ("0.065", "um", 65.0),
        ] {
            let xml = format!(r#"<OME><Image><Pixels PhysicalSizeX="{v}" PhysicalSizeXUnit="{u}"/></Image></OME>"#);
            let mut m = MovieMetadata::default();
            read_ome_xml(&xml, &mut m);
            assert!((m.pixel_size_nm.unwrap() - nm).abs() < 1e-6, "{u}");
        }
        let mut m = MovieMetadata::default();
        read_ome_xml(
            r#"<OME><Pixels PhysicalSizeX="1" PhysicalSizeXUnit="pixel"/></OME>"#,
            &mut m,
        );
        assert_eq!(m.pixel_size_nm, None);
    }

    #[test]
    fn malformed_text_gives_nothing() {
        for bad in [
            "<OME><Pixels PhysicalSizeX=",
            "<OME><Pixels PhysicalSizeX=\"abc\"",
            "<OME><Pixels PhysicalSizeX=\"0.1",
            "<OME><",
            "<OME><Pixels PhysicalSizeX=\"-3\"/>",
            "<OME><Pixels PhysicalSizeX=\"NaN\"/>",
            "<OME><Pixels \u{1F600}=\"1\" PhysicalSizeX=\"0.1\"/>",
        ] {
            let mut m = MovieMetadata::default();
            read_ome_xml(bad, &mut m);
            assert!(m.pixel_size_nm.is_none() || bad.contains("\u{1F600}"), "{bad}: {m:?}");
            let mut m = MovieMetadata::default();
            read_micromanager_json(bad, &mut m);
            assert!(m.is_empty(), "{bad}");
        }
    }

    #[test]
    fn micromanager_keys() {
        let mut m = MovieMetadata::default();
        read_micromanager_json(
            r#"{"Camera":"HamamatsuHam_DCAM","ROI":"256-128-512-512","PixelSizeUm":0.065,"Exposure-ms":20.0}"#,
            &mut m,
        );
        assert_eq!(m.roi_origin_px, Some((256, 128)));
        assert!((m.pixel_size_nm.unwrap() - 65.0).abs() < 1e-9);
        assert!((m.exposure_s.unwrap() - 0.02).abs() < 1e-12);
        let mut m = MovieMetadata::default();
        read_micromanager_json(
            r#"{"ROI-X-start": "12", "ROI-Y-start": "34", "PixelSizeUm": "0"}"#,
            &mut m,
        );
        assert_eq!(m.roi_origin_px, Some((12, 34)));
        assert_eq!(m.pixel_size_nm, None);
        let mut m = MovieMetadata::default();
        read_micromanager_json(r#"{"ROI": [8, 16, 64, 64]}"#, &mut m);
        assert_eq!(m.roi_origin_px, Some((8, 16)));
    }

    #[test]
    fn imagej_units() {
        let mut m = MovieMetadata::default();
        read_imagej("ImageJ=1.54f\nimages=3\nunit=micron\n", Some(1.0 / 0.1), None, &mut m);
        assert!((m.pixel_size_nm.unwrap() - 100.0).abs() < 1e-9);
        let mut m = MovieMetadata::default();
        read_imagej("ImageJ=1.54f\nunit=\\u00B5m\n", Some(10.0), None, &mut m);
        assert!((m.pixel_size_nm.unwrap() - 100.0).abs() < 1e-9);
        let mut m = MovieMetadata::default();
        read_imagej("ImageJ=1.54f\nunit=nm\n", Some(1.0 / 65.0), None, &mut m);
        assert!((m.pixel_size_nm.unwrap() - 65.0).abs() < 1e-9);
        // No unit, or a plain TIFF: the resolution is a print resolution.
        let mut m = MovieMetadata::default();
        read_imagej("ImageJ=1.54f\nimages=3\n", Some(72.0), None, &mut m);
        read_imagej("some camera", Some(72.0), None, &mut m);
        assert!(m.is_empty());
    }
}
