use crate::common;

use common::*;
use smlm_io::{read_map, write_map_f32, IoError, StackWriter, TiffSource};
use tiff::decoder::{Decoder, DecodingResult};

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// All pages as decoded by the `tiff` crate (an independent reader).
fn decode_all(path: &std::path::Path) -> Vec<DecodingResult> {
    let mut dec = Decoder::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut out = vec![dec.read_image().unwrap()];
    while dec.more_images() {
        dec.next_image().unwrap();
        out.push(dec.read_image().unwrap());
    }
    out
}

#[test]
fn uint16_stack_round_trips_and_the_tiff_crate_agrees() {
    let d = tmp();
    let p = d.path().join("s.tif");
    let frames = u16_frames(10, 13, 7);
    let mut w = StackWriter::create(&p, 13, 7, 10).unwrap();
    for f in &frames {
        w.push_u16(f).unwrap();
    }
    assert_eq!(w.frames(), 10);
    assert!(!p.exists(), "the stack must not appear before finish");
    w.finish().unwrap();
    let mut s = TiffSource::open(&p).unwrap();
    assert_eq!(
        s.describe(),
        "10 frames of 13×7 px, uint16, classic TIFF, memory-mapped"
    );
    let want: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| f.iter().map(|&v| f32::from(v)).collect())
        .collect();
    assert_eq!(read_all(&mut s), want);
    let pages = decode_all(&p);
    assert_eq!(pages.len(), 10);
    for (pg, f) in pages.iter().zip(&frames) {
        match pg {
            DecodingResult::U16(v) => assert_eq!(v, f),
            _ => panic!("not u16"),
        }
    }
    // No temporary files are left next to it.
    let names: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
}

#[test]
fn odd_sized_uint16_frames_and_float32_stacks() {
    let d = tmp();
    let p = d.path().join("f.tif");
    let frames: Vec<Vec<f32>> = (0..4)
        .map(|k| (0..15).map(|i| k as f32 - i as f32 * 0.125).collect())
        .collect();
    let mut w = StackWriter::create(&p, 5, 3, 4).unwrap();
    for f in &frames {
        w.push_f32(f).unwrap();
    }
    w.finish().unwrap();
    let mut s = TiffSource::open(&p).unwrap();
    assert!(s.describe().contains("float32"));
    assert_eq!(read_all(&mut s), frames);
    assert_eq!(decode_all(&p).len(), 4);
}

#[test]
fn bigtiff_is_chosen_from_the_expected_size() {
    let d = tmp();
    let p = d.path().join("big.tif");
    let frames = u16_frames(3, 64, 32);
    // 64·32·2 bytes × 10^6 frames ≈ 4.1 GB: BigTIFF, though only 3 are written.
    let mut w = StackWriter::create(&p, 64, 32, 1_000_000).unwrap();
    for f in &frames {
        w.push_u16(f).unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&p).unwrap();
    assert_eq!(&bytes[..4], b"II\x2b\x00");
    let mut s = TiffSource::open(&p).unwrap();
    assert_eq!(s.describe(), "3 frames of 64×32 px, uint16, BigTIFF, memory-mapped");
    let want: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| f.iter().map(|&v| f32::from(v)).collect())
        .collect();
    assert_eq!(read_all(&mut s), want);
    let pages = decode_all(&p);
    assert_eq!(pages.len(), 3);
    match &pages[2] {
        DecodingResult::U16(v) => assert_eq!(v, &frames[2]),
        _ => panic!("not u16"),
    }
}

#[test]
fn writer_input_errors() {
    let d = tmp();
    let p = d.path().join("e.tif");
    let mut w = StackWriter::create(&p, 4, 4, 2).unwrap();
    let e = w.push_u16(&[0; 15]).unwrap_err();
    assert!(matches!(e, IoError::BadInput { .. }));
    assert!(
        e.to_string()
            .contains("a frame of 15 values was given for 4×4 px frames"),
        "{e}"
    );
    w.push_u16(&[1; 16]).unwrap();
    let e = w.push_f32(&[1.0; 16]).unwrap_err();
    assert!(
        e.to_string().contains("a float32 frame was pushed to a uint16 stack"),
        "{e}"
    );
    drop(w);
    assert!(!p.exists());
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0, "temp file left behind");

    let w = StackWriter::create(&p, 4, 4, 2).unwrap();
    let e = w.finish().unwrap_err();
    assert!(e.to_string().contains("no frames were written"), "{e}");
    assert!(!p.exists());

    assert!(StackWriter::create(&p, 0, 4, 1).is_err());
    assert!(StackWriter::create(&p, 1 << 15, 1 << 14, 1).is_err());
    let e = StackWriter::create(&d.path().join("no/such/dir/x.tif"), 4, 4, 1).unwrap_err();
    assert!(matches!(e, IoError::Create { .. }), "{e}");
}

#[test]
fn map_round_trip_and_read_map_of_other_types() {
    let d = tmp();
    let p = d.path().join("map.tif");
    let data: Vec<f32> = (0..6 * 5).map(|i| i as f32 * 0.37 - 2.0).collect();
    write_map_f32(&p, 6, 5, &data).unwrap();
    assert_eq!(read_map(&p).unwrap(), (6, 5, data.clone()));
    match &decode_all(&p)[0] {
        DecodingResult::F32(v) => assert_eq!(v, &data),
        _ => panic!("not f32"),
    }
    // Wrong length.
    assert!(matches!(write_map_f32(&p, 6, 4, &data), Err(IoError::BadInput { .. })));
    // read_map takes the first page of a uint16 stack.
    let s = d.path().join("s.tif");
    let frames = u16_frames(3, 4, 2);
    encode_u16(&s, 4, 2, &frames, false, tiff::encoder::Compression::Lzw);
    let (w, h, v) = read_map(&s).unwrap();
    assert_eq!((w, h), (4, 2));
    assert_eq!(v, frames[0].iter().map(|&x| f32::from(x)).collect::<Vec<_>>());
    // Errors name the map.
    let e = read_map(&d.path().join("missing.tif")).unwrap_err();
    assert!(e.to_string().starts_with("cannot open map "), "{e}");
}
