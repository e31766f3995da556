use crate::common;

use common::*;
use smlm_core::FrameSource;
use smlm_io::{IoError, TiffSource};
use tiff::encoder::{colortype, Compression, DeflateLevel};

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// Frames of `n` frames of w×h as f32 expected values, via `f`.
fn expected(n: usize, w: usize, h: usize, f: impl Fn(usize, usize) -> f64) -> Vec<Vec<f32>> {
    (0..n).map(|k| (0..w * h).map(|i| f(k, i) as f32).collect()).collect()
}

/// Opens with both raw back ends and checks they give `want`, as floats
/// and, for uint16 movies, as raw counts too.
fn check_both(path: &std::path::Path, want: &[Vec<f32>]) -> String {
    let mut a = TiffSource::open(path).unwrap();
    let mut b = TiffSource::open_buffered(path).unwrap();
    assert_eq!(read_all(&mut a), want);
    assert_eq!(read_all(&mut b), want);
    // A fork (another thread's reader, with its own decoder) reads the same
    // frames, also backwards, while the source it came from reads on.
    for src in [&mut a, &mut b] {
        let mut f = src.fork().expect("a TIFF source forks");
        let n = want[0].len();
        for k in (0..want.len()).rev() {
            let (mut x, mut y) = (vec![0f32; n], vec![0f32; n]);
            f.read(k, &mut x).unwrap();
            src.read(want.len() - 1 - k, &mut y).unwrap();
            assert_eq!(x, want[k], "fork, frame {k}");
            assert_eq!(y, want[want.len() - 1 - k], "source after the fork");
        }
        assert!(f.read(want.len(), &mut vec![0f32; n]).is_err());
    }
    let is_u16 = a.describe().contains("uint16");
    for src in [&mut a, &mut b] {
        for (k, f) in want.iter().enumerate() {
            let mut u = vec![7u16; f.len()];
            assert_eq!(src.read_u16(k, &mut u).unwrap(), is_u16, "{}", src.describe());
            if is_u16 {
                let u: Vec<f32> = u.iter().map(|&v| v as f32).collect();
                assert_eq!(&u, f, "frame {k} as uint16");
            } else {
                assert!(
                    u.iter().all(|&v| v == 7),
                    "a non-uint16 read must leave the buffer alone"
                );
            }
        }
        // Lent from the map where the frame lies in one native-order run.
        let lendable = is_u16 && src.describe().contains("memory-mapped") && !src.describe().contains("big-endian");
        let mut lent = 0;
        for (k, f) in want.iter().enumerate() {
            if let Some(m) = src.map_u16(k).unwrap() {
                let u: Vec<f32> = m.samples().iter().map(|&v| v as f32).collect();
                assert_eq!(&u, f, "frame {k} lent from the map");
                lent += 1;
            }
        }
        if !lendable {
            assert_eq!(lent, 0, "{}", src.describe());
        }
        assert!(src.map_u16(want.len()).is_err());
        let mut short = vec![0u16; 3];
        if is_u16 {
            assert!(src.read_u16(0, &mut short).is_err());
            assert!(src.read_u16(want.len(), &mut vec![0u16; want[0].len()]).is_err());
        }
    }
    a.describe()
}

#[test]
fn uint16_classic_stack_is_memory_mapped_and_exact() {
    let d = tmp();
    let p = d.path().join("m.tif");
    let frames = u16_frames(12, 33, 21);
    encode_u16(&p, 33, 21, &frames, false, Compression::Uncompressed);
    let want = expected(12, 33, 21, value);
    let desc = check_both(&p, &want);
    assert_eq!(desc, "12 frames of 33×21 px, uint16, classic TIFF, memory-mapped");
    let mut src = TiffSource::open(&p).unwrap();
    assert!(
        src.map_u16(3).unwrap().is_some(),
        "a plain uint16 stack is lent from the map"
    );
    let src = TiffSource::open(&p).unwrap();
    assert_eq!((src.len(), src.width(), src.height()), (12, 33, 21));
}

#[test]
fn random_access_read_5_after_read_9() {
    let d = tmp();
    let frames = u16_frames(12, 16, 8);
    let want = expected(12, 16, 8, value);
    for (name, comp) in [
        ("raw.tif", Compression::Uncompressed),
        ("lzw.tif", Compression::Lzw),
        ("deflate.tif", Compression::Deflate(DeflateLevel::Fast)),
    ] {
        let p = d.path().join(name);
        encode_u16(&p, 16, 8, &frames, false, comp);
        let mut s = TiffSource::open(&p).unwrap();
        let mut out = vec![0f32; 16 * 8];
        for k in [9, 5, 5, 6, 0, 11, 10] {
            s.read(k, &mut out).unwrap();
            assert_eq!(out, want[k], "{name} frame {k}");
        }
    }
}

#[test]
fn bigtiff_is_read_through_both_paths() {
    let d = tmp();
    let frames = u16_frames(7, 20, 10);
    let want = expected(7, 20, 10, value);
    let p = d.path().join("big.tif");
    encode_u16(&p, 20, 10, &frames, true, Compression::Uncompressed);
    let desc = check_both(&p, &want);
    assert_eq!(desc, "7 frames of 20×10 px, uint16, BigTIFF, memory-mapped");
    let p = d.path().join("bigz.tif");
    encode_u16(&p, 20, 10, &frames, true, Compression::Deflate(DeflateLevel::Balanced));
    let mut s = TiffSource::open(&p).unwrap();
    assert_eq!(read_all(&mut s), want);
    assert!(s.describe().contains("BigTIFF, deflate-compressed"), "{}", s.describe());
}

#[test]
fn compressed_and_uncompressed_stacks_agree() {
    let d = tmp();
    // Large enough that the encoder uses several strips per frame.
    let (w, h) = (700, 800);
    let frames = u16_frames(3, w, h);
    let raw = d.path().join("raw.tif");
    let lzw = d.path().join("lzw.tif");
    let z = d.path().join("z.tif");
    encode_u16(&raw, w as u32, h as u32, &frames, false, Compression::Uncompressed);
    encode_u16(&lzw, w as u32, h as u32, &frames, false, Compression::Lzw);
    encode_u16(
        &z,
        w as u32,
        h as u32,
        &frames,
        false,
        Compression::Deflate(DeflateLevel::Fast),
    );
    let mut a = TiffSource::open(&raw).unwrap();
    let mut b = TiffSource::open(&lzw).unwrap();
    let mut c = TiffSource::open(&z).unwrap();
    assert!(a.describe().ends_with("memory-mapped"));
    assert!(b.describe().contains("LZW-compressed"), "{}", b.describe());
    let (fa, fb, fc) = (read_all(&mut a), read_all(&mut b), read_all(&mut c));
    assert_eq!(fa, expected(3, w, h, value));
    assert_eq!(fa, fb);
    assert_eq!(fa, fc);
}

#[test]
fn every_sample_type_round_trips() {
    let d = tmp();
    let (w, h, n) = (9usize, 5usize, 3usize);
    let np = w * h;
    let gen = |k: usize, i: usize| (k * 37 + i * 3) as f64;
    let p = d.path().join("u8.tif");
    let fr: Vec<Vec<u8>> = (0..n).map(|k| (0..np).map(|i| gen(k, i) as u8).collect()).collect();
    encode::<colortype::Gray8>(&p, w as u32, h as u32, &fr, Compression::Uncompressed);
    check_both(&p, &expected(n, w, h, |k, i| gen(k, i) as u8 as f64));

    let p = d.path().join("i8.tif");
    let fr: Vec<Vec<i8>> = (0..n)
        .map(|k| (0..np).map(|i| (gen(k, i) as i64 - 60) as i8).collect())
        .collect();
    encode::<colortype::GrayI8>(&p, w as u32, h as u32, &fr, Compression::Uncompressed);
    check_both(&p, &expected(n, w, h, |k, i| (gen(k, i) as i64 - 60) as i8 as f64));

    let p = d.path().join("i16.tif");
    let fr: Vec<Vec<i16>> = (0..n)
        .map(|k| (0..np).map(|i| gen(k, i) as i16 - 100).collect())
        .collect();
    encode::<colortype::GrayI16>(&p, w as u32, h as u32, &fr, Compression::Uncompressed);
    let desc = check_both(&p, &expected(n, w, h, |k, i| gen(k, i) - 100.0));
    assert!(desc.contains("int16"));

    let p = d.path().join("u32.tif");
    let fr: Vec<Vec<u32>> = (0..n)
        .map(|k| (0..np).map(|i| gen(k, i) as u32 * 1000).collect())
        .collect();
    encode::<colortype::Gray32>(&p, w as u32, h as u32, &fr, Compression::Uncompressed);
    check_both(&p, &expected(n, w, h, |k, i| gen(k, i) * 1000.0));

    let p = d.path().join("i32.tif");
    let fr: Vec<Vec<i32>> = (0..n)
        .map(|k| (0..np).map(|i| gen(k, i) as i32 - 70).collect())
        .collect();
    encode::<colortype::GrayI32>(&p, w as u32, h as u32, &fr, Compression::Uncompressed);
    check_both(&p, &expected(n, w, h, |k, i| gen(k, i) - 70.0));

    let p = d.path().join("f32.tif");
    let fr: Vec<Vec<f32>> = (0..n)
        .map(|k| (0..np).map(|i| gen(k, i) as f32 * 0.25 - 3.0).collect())
        .collect();
    encode::<colortype::Gray32Float>(&p, w as u32, h as u32, &fr, Compression::Uncompressed);
    let desc = check_both(&p, &fr);
    assert!(desc.contains("float32"));

    let p = d.path().join("f64.tif");
    let fr64: Vec<Vec<f64>> = (0..n)
        .map(|k| (0..np).map(|i| gen(k, i) * 0.5 - 1.0).collect())
        .collect();
    encode::<colortype::Gray64Float>(&p, w as u32, h as u32, &fr64, Compression::Uncompressed);
    check_both(&p, &expected(n, w, h, |k, i| gen(k, i) * 0.5 - 1.0));

    // The same through the decoder path (compressed).
    let p = d.path().join("f32z.tif");
    encode::<colortype::Gray32Float>(&p, w as u32, h as u32, &fr, Compression::Deflate(DeflateLevel::Fast));
    let mut s = TiffSource::open(&p).unwrap();
    assert_eq!(read_all(&mut s), fr);
    let p = d.path().join("i16z.tif");
    let fr: Vec<Vec<i16>> = (0..n)
        .map(|k| (0..np).map(|i| gen(k, i) as i16 - 100).collect())
        .collect();
    encode::<colortype::GrayI16>(&p, w as u32, h as u32, &fr, Compression::Lzw);
    let mut s = TiffSource::open(&p).unwrap();
    assert_eq!(read_all(&mut s), expected(n, w, h, |k, i| gen(k, i) - 100.0));
}

#[test]
fn big_endian_classic_and_bigtiff_are_read() {
    let d = tmp();
    let (w, h) = (6u64, 4u64);
    let frames = u16_frames(4, w as usize, h as usize);
    for big in [false, true] {
        let pages: Vec<Page> = frames
            .iter()
            .map(|f| Page::gray(w, h, 16, 1, u16_bytes(f, true)))
            .collect();
        let p = d.path().join(format!("be{big}.tif"));
        std::fs::write(&p, build(true, big, &pages)).unwrap();
        let desc = check_both(&p, &expected(4, w as usize, h as usize, value));
        assert!(desc.contains("big-endian"), "{desc}");
        // The tiff crate agrees.
        let mut dec = tiff::decoder::Decoder::new(std::fs::File::open(&p).unwrap()).unwrap();
        match dec.read_image().unwrap() {
            tiff::decoder::DecodingResult::U16(v) => assert_eq!(v, frames[0]),
            _ => panic!("not u16"),
        }
    }
    // Big-endian float32.
    let vals: Vec<f32> = (0..24).map(|i| i as f32 * 1.5 - 7.0).collect();
    let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
    let p = d.path().join("bef.tif");
    std::fs::write(&p, build(true, false, &[Page::gray(w, h, 32, 3, bytes)])).unwrap();
    check_both(&p, &[vals]);
}

#[test]
fn scattered_strips_and_thumbnails() {
    let d = tmp();
    let (w, h) = (5u64, 7u64);
    let frames = u16_frames(3, w as usize, h as usize);
    let mut pages = Vec::new();
    for f in &frames {
        let mut pg = Page::gray(w, h, 16, 1, u16_bytes(f, false));
        pg.rows_per_strip = 2; // 4 strips, the last one short
        pg.reverse_strips = true;
        pages.push(pg);
        // A reduced-resolution page after each frame, to be skipped.
        let mut thumb = Page::gray(2, 2, 8, 1, vec![1, 2, 3, 4]);
        thumb.subfile = Some(1);
        pages.push(thumb);
    }
    let p = d.path().join("strips.tif");
    std::fs::write(&p, build(false, false, &pages)).unwrap();
    let desc = check_both(&p, &expected(3, w as usize, h as usize, value));
    assert!(desc.starts_with("3 frames of 5×7 px"), "{desc}");
}

#[test]
fn imagej_big_stack_with_one_ifd_is_read_via_mmap() {
    let d = tmp();
    let (w, h) = (8u64, 3u64);
    let frames = u16_frames(5, w as usize, h as usize);
    let mut first = Page::gray(w, h, 16, 1, u16_bytes(&frames[0], true));
    first.description = Some("ImageJ=1.54f\nimages=5\nslices=5\nloop=false\n".into());
    first.after_data = frames[1..].iter().flat_map(|f| u16_bytes(f, true)).collect();
    let p = d.path().join("ij.tif");
    std::fs::write(&p, build(true, false, &[first.clone()])).unwrap();
    let desc = check_both(&p, &expected(5, w as usize, h as usize, value));
    assert!(desc.contains("ImageJ >4 GB layout"), "{desc}");
    assert!(
        desc.starts_with("5 frames of 8×3 px, uint16, classic TIFF, big-endian"),
        "{desc}"
    );
    // `slices=5` alone is how ImageJ saves a plain stack: frames, not a hyperstack.
    assert_eq!(smlm_io::TiffSource::open(&p).unwrap().hyperstack(), None);
    // With channels, or slices and frames, its pages interleave.
    for (desc, want) in [
        (
            "channels=2
frames=3
",
            (2, 1, 3),
        ),
        (
            "slices=2
frames=3
",
            (1, 2, 3),
        ),
    ] {
        let six = u16_frames(6, w as usize, h as usize);
        let mut page = Page::gray(w, h, 16, 1, u16_bytes(&six[0], true));
        page.description = Some(format!("ImageJ=1.54f\nimages=6\n{desc}"));
        page.after_data = six[1..].iter().flat_map(|f| u16_bytes(f, true)).collect();
        std::fs::write(&p, build(true, false, &[page])).unwrap();
        let hs = smlm_io::TiffSource::open(&p)
            .unwrap()
            .hyperstack()
            .expect("a hyperstack");
        assert_eq!((hs.channels, hs.slices, hs.frames), want);
    }

    // Fewer bytes than the announced frames need: truncated.
    first.description = Some("ImageJ=1.54f\nimages=50\n".into());
    std::fs::write(&p, build(true, false, &[first.clone()])).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Truncated { .. }), "{e}");
    assert!(e.to_string().contains("announces 50 frames"), "{e}");
    // Announced frames that would run over the directory: corrupt.
    first.description = Some("ImageJ=1.54f\nimages=6\n".into());
    std::fs::write(&p, build(true, false, &[first])).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Corrupt { .. }), "{e}");
}

// ---------------------------------------------------------------- errors

#[test]
fn missing_file_is_an_open_error() {
    let d = tmp();
    let p = d.path().join("nope.tif");
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Open { .. }));
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!("cannot open movie {}: ", p.display())),
        "{msg}"
    );
    assert!(msg.contains("os error 2"), "{msg}");
}

#[test]
fn empty_file_is_reported() {
    let d = tmp();
    let p = d.path().join("empty.tif");
    std::fs::write(&p, b"").unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Empty { .. }), "{e}");
    assert_eq!(e.to_string(), format!("{} is empty (0 bytes)", p.display()));
}

#[test]
fn non_tiff_file_is_reported() {
    let d = tmp();
    for (name, bytes) in [
        ("a.png", &b"\x89PNG\r\n\x1a\n0000000000000"[..]),
        ("b.txt", &b"hello"[..]),
        ("c.bin", &b"II\x2b"[..]),
        ("d.bin", &b"MM\x00\x07xxxxxxxx"[..]),
    ] {
        let p = d.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let e = TiffSource::open(&p).unwrap_err();
        assert!(matches!(e, IoError::NotTiff { .. }), "{name}: {e}");
        assert_eq!(e.to_string(), format!("{} is not a TIFF file", p.display()));
    }
}

#[test]
fn truncated_file_is_detected_at_open() {
    let d = tmp();
    let p = d.path().join("t.tif");
    let frames = u16_frames(4, 32, 32);
    // Hand-built: data of each page precedes its IFD; cut inside the last
    // page's data but keep its IFD by moving it: build, then truncate the
    // strip by pointing past EOF instead.
    let pages: Vec<Page> = frames
        .iter()
        .map(|f| Page::gray(32, 32, 16, 1, u16_bytes(f, false)))
        .collect();
    let mut bytes = build(false, false, &pages);
    // Corrupt the last page: make its strip offset point near the end.
    let len = bytes.len() as u32;
    let last_ifd = find_last_ifd_le(&bytes);
    patch_tag_le(&mut bytes, last_ifd, 273, len - 100);
    std::fs::write(&p, &bytes).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Truncated { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("is truncated: frame 3 needs bytes up to"), "{msg}");
    assert!(msg.contains(&format!("but the file has {len}")), "{msg}");

    // A file cut short by the writer dying: the chain points past the end.
    let p = d.path().join("cut.tif");
    encode_u16(&p, 32, 32, &frames, false, Compression::Uncompressed);
    let full = std::fs::read(&p).unwrap();
    std::fs::write(&p, &full[..full.len() - 50]).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Truncated { .. }), "{e}");

    // Compressed strips past the end are caught too.
    let p = d.path().join("cutz.tif");
    encode_u16(&p, 32, 32, &frames, false, Compression::Lzw);
    let mut bytes = std::fs::read(&p).unwrap();
    let last_ifd = find_last_ifd_le(&bytes);
    let len = bytes.len() as u32;
    patch_tag_le(&mut bytes, last_ifd, 273, len - 3);
    std::fs::write(&p, &bytes).unwrap();
    assert!(matches!(TiffSource::open(&p), Err(IoError::Truncated { .. })));
}

/// Offset of the last IFD of a little-endian classic TIFF.
fn find_last_ifd_le(b: &[u8]) -> usize {
    let mut at = u32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    loop {
        let n = u16::from_le_bytes([b[at], b[at + 1]]) as usize;
        let next = u32::from_le_bytes(b[at + 2 + n * 12..at + 6 + n * 12].try_into().unwrap()) as usize;
        if next == 0 {
            return at;
        }
        at = next;
    }
}

/// Sets the inline value of a count-1 LONG/SHORT tag in a little-endian IFD.
fn patch_tag_le(b: &mut [u8], ifd: usize, tag: u16, v: u32) {
    let n = u16::from_le_bytes([b[ifd], b[ifd + 1]]) as usize;
    for e in 0..n {
        let at = ifd + 2 + e * 12;
        if u16::from_le_bytes([b[at], b[at + 1]]) == tag {
            let typ = u16::from_le_bytes([b[at + 2], b[at + 3]]);
            if typ == 3 {
                b[at + 8..at + 10].copy_from_slice(&(v as u16).to_le_bytes());
            } else {
                b[at + 8..at + 12].copy_from_slice(&v.to_le_bytes());
            }
            return;
        }
    }
    panic!("tag {tag} not found");
}

#[test]
fn tiff_without_pages_is_reported() {
    let d = tmp();
    let p = d.path().join("nopages.tif");
    std::fs::write(&p, b"II\x2a\x00\x00\x00\x00\x00").unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::NoPages { .. }), "{e}");
    assert_eq!(e.to_string(), format!("{} contains no image pages", p.display()));
    // Only thumbnails: no usable pages either.
    let mut thumb = Page::gray(2, 2, 8, 1, vec![1, 2, 3, 4]);
    thumb.subfile = Some(1);
    std::fs::write(&p, build(false, false, &[thumb])).unwrap();
    assert!(matches!(TiffSource::open(&p), Err(IoError::NoPages { .. })));
}

#[test]
fn unsupported_sample_types_are_reported() {
    let d = tmp();
    let p = d.path().join("rgb.tif");
    let rgb: Vec<Vec<u8>> = vec![vec![7u8; 4 * 3 * 3]];
    encode::<colortype::RGB8>(&p, 4, 3, &rgb, Compression::Uncompressed);
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("3 samples per pixel"), "{e}");

    let mut one_bit = Page::gray(16, 2, 1, 1, vec![0xF0; 4]);
    one_bit.photometric = Some(1);
    std::fs::write(&p, build(false, false, &[one_bit])).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(e.to_string().contains("1-bit unsigned integer samples"), "{e}");

    let complex = Page::gray(2, 2, 64, 6, vec![0; 32]);
    std::fs::write(&p, build(false, false, &[complex])).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(e.to_string().contains("complex"), "{e}");

    let mut palette = Page::gray(2, 2, 8, 1, vec![0; 4]);
    palette.photometric = Some(3);
    std::fs::write(&p, build(false, false, &[palette])).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(
        matches!(e, IoError::Unsupported { .. }) && e.to_string().contains("palette"),
        "{e}"
    );

    let twelve = Page::gray(2, 2, 12, 1, vec![0; 6]);
    std::fs::write(&p, build(false, false, &[twelve])).unwrap();
    assert!(matches!(TiffSource::open(&p), Err(IoError::Unsupported { .. })));
}

#[test]
fn pages_of_different_sizes_are_an_error() {
    let d = tmp();
    let p = d.path().join("mixed.tif");
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut enc = tiff::encoder::TiffEncoder::new(&mut buf).unwrap();
        enc.write_image::<colortype::Gray16>(4, 4, &[1u16; 16]).unwrap();
        enc.write_image::<colortype::Gray16>(4, 4, &[2u16; 16]).unwrap();
        enc.write_image::<colortype::Gray16>(5, 4, &[3u16; 20]).unwrap();
    }
    std::fs::write(&p, buf.into_inner()).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::MixedPages { page: 2, .. }), "{e}");
    assert!(
        e.to_string()
            .contains("page 2 is 5×4 px uint16 but page 0 is 4×4 px uint16"),
        "{e}"
    );

    // Same size, different type.
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut enc = tiff::encoder::TiffEncoder::new(&mut buf).unwrap();
        enc.write_image::<colortype::Gray16>(4, 4, &[1u16; 16]).unwrap();
        enc.write_image::<colortype::Gray32Float>(4, 4, &[2f32; 16]).unwrap();
    }
    std::fs::write(&p, buf.into_inner()).unwrap();
    assert!(matches!(TiffSource::open(&p), Err(IoError::MixedPages { page: 1, .. })));
}

#[test]
fn absurd_dimensions_are_refused() {
    let d = tmp();
    let p = d.path().join("huge.tif");
    // 65536×65536 px claims 8 GiB per frame; the file is tiny.
    let pg = Page::gray(65536, 65536, 16, 1, vec![0; 16]);
    std::fs::write(&p, build(false, false, &[pg])).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(
        matches!(
            e,
            IoError::TooLarge {
                width: 65536,
                height: 65536,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("absurd frame dimensions 65536×65536 px"), "{e}");
}

#[test]
fn loops_and_garbage_directories_do_not_panic() {
    let d = tmp();
    let p = d.path().join("loop.tif");
    let pages: Vec<Page> = u16_frames(2, 4, 4)
        .iter()
        .map(|f| Page::gray(4, 4, 16, 1, u16_bytes(f, false)))
        .collect();
    let mut bytes = build(false, false, &pages);
    // Point the last IFD's next field back at the first IFD.
    let first = u32::from_le_bytes(bytes[4..8].try_into().unwrap());
    let last = find_last_ifd_le(&bytes);
    let n = u16::from_le_bytes([bytes[last], bytes[last + 1]]) as usize;
    let at = last + 2 + n * 12;
    bytes[at..at + 4].copy_from_slice(&first.to_le_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let e = TiffSource::open(&p).unwrap_err();
    assert!(matches!(e, IoError::Corrupt { .. }), "{e}");
    assert!(e.to_string().contains("loops"), "{e}");

    // Every prefix and a few bit flips of a valid file: errors, no panics.
    let good = std::fs::read(&p).unwrap();
    let q = d.path().join("fuzz.tif");
    for cut in (1..good.len()).step_by(7) {
        std::fs::write(&q, &good[..cut]).unwrap();
        let _ = TiffSource::open(&q).map(|mut s| read_all_lossy(&mut s));
    }
    for i in (0..good.len()).step_by(3) {
        let mut b = good.clone();
        b[i] ^= 0xFF;
        std::fs::write(&q, &b).unwrap();
        let _ = TiffSource::open(&q).map(|mut s| read_all_lossy(&mut s));
    }
}

fn read_all_lossy(s: &mut TiffSource) {
    let mut out = vec![0f32; s.width() * s.height()];
    for k in 0..s.len() {
        let _ = s.read(k, &mut out);
    }
}

#[test]
fn read_checks_index_and_buffer() {
    let d = tmp();
    let p = d.path().join("m.tif");
    encode_u16(&p, 4, 4, &u16_frames(2, 4, 4), false, Compression::Uncompressed);
    let mut s = TiffSource::open(&p).unwrap();
    let mut out = vec![0f32; 16];
    assert!(matches!(
        s.read(2, &mut out),
        Err(smlm_core::FrameError::OutOfRange { index: 2, len: 2 })
    ));
    let mut small = vec![0f32; 15];
    assert!(matches!(
        s.read(0, &mut small),
        Err(smlm_core::FrameError::BufferSize { got: 15, .. })
    ));
}

#[test]
fn damaged_bigtiff_and_compressed_files_do_not_panic() {
    let d = tmp();
    let frames = u16_frames(3, 12, 10);
    let q = d.path().join("fuzz.tif");
    for (big, comp) in [
        (true, Compression::Uncompressed),
        (false, Compression::Lzw),
        (true, Compression::Deflate(DeflateLevel::Fast)),
    ] {
        let p = d.path().join("src.tif");
        encode_u16(&p, 12, 10, &frames, big, comp);
        let good = std::fs::read(&p).unwrap();
        let step = (good.len() / 150).max(1);
        for cut in (1..good.len()).step_by(step) {
            std::fs::write(&q, &good[..cut]).unwrap();
            let _ = TiffSource::open(&q).map(|mut s| read_all_lossy(&mut s));
        }
        let mut seed = 12345u64;
        for _ in 0..300 {
            let mut b = good.clone();
            for _ in 0..3 {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let i = (seed >> 33) as usize % b.len();
                b[i] = (seed >> 20) as u8;
            }
            std::fs::write(&q, &b).unwrap();
            let _ = TiffSource::open(&q).map(|mut s| read_all_lossy(&mut s));
        }
    }
}

/// Resident pages of the file mapping whose path is `path` (kB), from
/// /proc/self/smaps.
#[cfg(target_os = "linux")]
fn mapped_rss_kb(path: &std::path::Path) -> usize {
    let smaps = std::fs::read_to_string("/proc/self/smaps").unwrap();
    let name = path.canonicalize().unwrap().to_string_lossy().into_owned();
    let mut inside = false;
    let mut kb = 0;
    for line in smaps.lines() {
        // A mapping's header line: range (a-b), perms (rwxp), offset, dev, inode[, path].
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() >= 5 && f[0].contains('-') && f[1].len() == 4 {
            inside = line.ends_with(&name);
        }
        if inside {
            if let Some(v) = line.strip_prefix("Rss:") {
                kb += v.trim().trim_end_matches("kB").trim().parse::<usize>().unwrap();
            }
        }
    }
    kb
}

/// Frames read through the memory map are released behind the reader, so
/// resident memory stays within a few blocks however long the movie.
#[cfg(target_os = "linux")]
#[test]
fn mapped_frames_are_released_behind_the_reader() {
    let d = tmp();
    let p = d.path().join("long.tif");
    let (w, h, n) = (512usize, 512usize, 64usize);
    let frames: Vec<Vec<u16>> = (0..n)
        .map(|k| (0..w * h).map(|i| ((k * 31 + i) % 4096) as u16).collect())
        .collect();
    encode_u16(&p, w as u32, h as u32, &frames, false, Compression::Uncompressed);
    let movie_kb = n * w * h * 2 / 1024;
    for lend in [true, false] {
        let mut src = TiffSource::open(&p).unwrap();
        let mut buf = vec![0u16; w * h];
        for (k, f) in frames.iter().enumerate() {
            if lend {
                if let Some(m) = src.map_u16(k).unwrap() {
                    assert_eq!(m.samples(), &f[..]);
                    continue;
                }
            }
            assert!(src.read_u16(k, &mut buf).unwrap());
            assert_eq!(&buf, f);
        }
        let rss = mapped_rss_kb(&p);
        // Three 4 MB blocks and a frame at most (the whole movie is 32 MB).
        assert!(
            rss <= 3 * 4096 + 512,
            "lend {lend}: {rss} kB of the {movie_kb} kB movie still resident"
        );
    }
}
