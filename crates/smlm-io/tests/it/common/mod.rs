//! Test helpers: a hand-rolled TIFF builder (either byte order, classic or
//! BigTIFF, arbitrary tags) for files the `tiff` encoder cannot make, and
//! writers that go through the `tiff` encoder.
#![allow(dead_code)]

use std::io::Cursor;
use std::path::Path;

use tiff::encoder::{colortype, Compression, TiffEncoder};

/// Pixel values of frame `k` at pixel `i` (distinct per frame and pixel).
pub fn value(k: usize, i: usize) -> f64 {
    (k * 1000 + i * 7 % 997) as f64
}

/// One page for [`build`].
#[derive(Clone)]
pub struct Page {
    pub width: u64,
    pub height: u64,
    pub bits: u16,
    pub format: u16,
    pub spp: u16,
    pub photometric: Option<u16>,
    pub rows_per_strip: u64,
    /// Pixel bytes in file order (already in the file's byte order).
    pub data: Vec<u8>,
    pub subfile: Option<u32>,
    pub description: Option<String>,
    /// Store the strips in reverse order in the file (non-contiguous).
    pub reverse_strips: bool,
    /// Override the byte counts (e.g. wrong ones).
    pub byte_counts: Option<Vec<u64>>,
    /// Bytes written right after the strips (ImageJ big-stack frames).
    pub after_data: Vec<u8>,
}

impl Page {
    pub fn gray(width: u64, height: u64, bits: u16, format: u16, data: Vec<u8>) -> Page {
        Page {
            width,
            height,
            bits,
            format,
            spp: 1,
            photometric: Some(1),
            rows_per_strip: height,
            data,
            subfile: None,
            description: None,
            reverse_strips: false,
            byte_counts: None,
            after_data: Vec::new(),
        }
    }
}

/// Builds a TIFF file in memory. `big_endian` picks "MM", `big` BigTIFF.
pub fn build(big_endian: bool, big: bool, pages: &[Page]) -> Vec<u8> {
    let u16b = |v: u16| {
        if big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    };
    let u32b = |v: u32| {
        if big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    };
    let u64b = |v: u64| {
        if big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    };
    let mut f: Vec<u8> = Vec::new();
    f.extend_from_slice(if big_endian { b"MM" } else { b"II" });
    let first_ptr_at;
    if big {
        f.extend_from_slice(&u16b(43));
        f.extend_from_slice(&u16b(8));
        f.extend_from_slice(&u16b(0));
        first_ptr_at = f.len();
        f.extend_from_slice(&u64b(0));
    } else {
        f.extend_from_slice(&u16b(42));
        first_ptr_at = f.len();
        f.extend_from_slice(&u32b(0));
    }
    let mut ptr_at = first_ptr_at;
    let patch = |f: &mut Vec<u8>, at: usize, v: u64| {
        if big {
            f[at..at + 8].copy_from_slice(&u64b(v));
        } else {
            f[at..at + 4].copy_from_slice(&u32b(v as u32));
        }
    };
    for p in pages {
        // Strips.
        let bytes_per_row = (p.width * u64::from(p.bits) * u64::from(p.spp)).div_ceil(8);
        let strip_bytes = (bytes_per_row * p.rows_per_strip) as usize;
        let chunks: Vec<&[u8]> = p.data.chunks(strip_bytes.max(1)).collect();
        let mut offsets = vec![0u64; chunks.len()];
        let order: Vec<usize> = if p.reverse_strips {
            (0..chunks.len()).rev().collect()
        } else {
            (0..chunks.len()).collect()
        };
        for k in order {
            if f.len() % 2 == 1 {
                f.push(0);
            }
            offsets[k] = f.len() as u64;
            f.extend_from_slice(chunks[k]);
            // A gap so that reversed strips are really not contiguous.
            if p.reverse_strips {
                f.extend_from_slice(&[0xAB; 6]);
            }
        }
        f.extend_from_slice(&p.after_data);
        let counts = p
            .byte_counts
            .clone()
            .unwrap_or_else(|| chunks.iter().map(|c| c.len() as u64).collect());
        // Tags: (tag, type, values as u64 or raw bytes).
        enum V {
            Ints(u16, Vec<u64>),
            Ascii(Vec<u8>),
        }
        let off_type = if big { 16 } else { 4 };
        let mut tags: Vec<(u16, V)> = vec![
            (256, V::Ints(4, vec![p.width])),
            (257, V::Ints(4, vec![p.height])),
            (258, V::Ints(3, vec![u64::from(p.bits); p.spp as usize])),
            (259, V::Ints(3, vec![1])),
            (273, V::Ints(off_type, offsets.clone())),
            (277, V::Ints(3, vec![u64::from(p.spp)])),
            (278, V::Ints(4, vec![p.rows_per_strip])),
            (279, V::Ints(off_type, counts)),
            (339, V::Ints(3, vec![u64::from(p.format); p.spp as usize])),
        ];
        if let Some(ph) = p.photometric {
            tags.push((262, V::Ints(3, vec![u64::from(ph)])));
        }
        if let Some(s) = p.subfile {
            tags.push((254, V::Ints(4, vec![u64::from(s)])));
        }
        if let Some(d) = &p.description {
            let mut b = d.as_bytes().to_vec();
            b.push(0);
            tags.push((270, V::Ascii(b)));
        }
        tags.sort_by_key(|t| t.0);
        // Out-of-line values first.
        let inline = if big { 8 } else { 4 };
        let mut encoded: Vec<(u16, u16, u64, Vec<u8>)> = Vec::new();
        for (tag, v) in &tags {
            let (typ, count, bytes) = match v {
                V::Ints(typ, vals) => {
                    let mut b = Vec::new();
                    for &x in vals {
                        match typ {
                            3 => b.extend_from_slice(&u16b(x as u16)),
                            4 => b.extend_from_slice(&u32b(x as u32)),
                            _ => b.extend_from_slice(&u64b(x)),
                        }
                    }
                    (*typ, vals.len() as u64, b)
                }
                V::Ascii(b) => (2, b.len() as u64, b.clone()),
            };
            let field = if bytes.len() > inline {
                if f.len() % 2 == 1 {
                    f.push(0);
                }
                let at = f.len() as u64;
                f.extend_from_slice(&bytes);
                if big {
                    u64b(at).to_vec()
                } else {
                    u32b(at as u32).to_vec()
                }
            } else {
                let mut b = bytes.clone();
                b.resize(inline, 0);
                b
            };
            encoded.push((*tag, typ, count, field));
        }
        if f.len() % 2 == 1 {
            f.push(0);
        }
        let ifd_at = f.len() as u64;
        patch(&mut f, ptr_at, ifd_at);
        if big {
            f.extend_from_slice(&u64b(encoded.len() as u64));
        } else {
            f.extend_from_slice(&u16b(encoded.len() as u16));
        }
        for (tag, typ, count, field) in &encoded {
            f.extend_from_slice(&u16b(*tag));
            f.extend_from_slice(&u16b(*typ));
            if big {
                f.extend_from_slice(&u64b(*count));
            } else {
                f.extend_from_slice(&u32b(*count as u32));
            }
            f.extend_from_slice(field);
        }
        ptr_at = f.len();
        if big {
            f.extend_from_slice(&u64b(0));
        } else {
            f.extend_from_slice(&u32b(0));
        }
    }
    f
}

/// u16 samples as bytes in the chosen order.
pub fn u16_bytes(v: &[u16], big_endian: bool) -> Vec<u8> {
    v.iter()
        .flat_map(|x| if big_endian { x.to_be_bytes() } else { x.to_le_bytes() })
        .collect()
}

/// `n` u16 frames of `w`×`h` px with [`value`]s.
pub fn u16_frames(n: usize, w: usize, h: usize) -> Vec<Vec<u16>> {
    (0..n)
        .map(|k| (0..w * h).map(|i| value(k, i) as u16).collect())
        .collect()
}

/// Writes frames with the `tiff` encoder (classic or BigTIFF, compressed or not).
pub fn encode_u16(path: &Path, w: u32, h: u32, frames: &[Vec<u16>], big: bool, comp: Compression) {
    let mut buf = Cursor::new(Vec::new());
    if big {
        let mut enc = TiffEncoder::new_big(&mut buf).unwrap().with_compression(comp);
        for fr in frames {
            enc.write_image::<colortype::Gray16>(w, h, fr).unwrap();
        }
    } else {
        let mut enc = TiffEncoder::new(&mut buf).unwrap().with_compression(comp);
        for fr in frames {
            enc.write_image::<colortype::Gray16>(w, h, fr).unwrap();
        }
    }
    std::fs::write(path, buf.into_inner()).unwrap();
}

/// Writes frames of any gray colour type with the `tiff` encoder.
pub fn encode<C: colortype::ColorType>(path: &Path, w: u32, h: u32, frames: &[Vec<C::Inner>], comp: Compression)
where
    [C::Inner]: tiff::encoder::TiffValue,
{
    let mut buf = Cursor::new(Vec::new());
    {
        let mut enc = TiffEncoder::new(&mut buf).unwrap().with_compression(comp);
        for fr in frames {
            enc.write_image::<C>(w, h, fr).unwrap();
        }
    }
    std::fs::write(path, buf.into_inner()).unwrap();
}

/// Reads all frames of a source.
pub fn read_all(src: &mut dyn smlm_core::FrameSource) -> Vec<Vec<f32>> {
    let n = src.width() * src.height();
    (0..src.len())
        .map(|k| {
            let mut out = vec![0f32; n];
            src.read(k, &mut out).unwrap();
            out
        })
        .collect()
}
