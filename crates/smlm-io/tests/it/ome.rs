//! Acquisition metadata of movies: OME-XML (µm, nm, a long document), a
//! Micro-Manager tag 51123 with the camera ROI, an ImageJ header with a
//! micron unit, and broken metadata that must not stop the pixels being read.

use smlm_core::FrameSource;
use smlm_io::{read_metadata, MovieMetadata, StackWriter, TiffSource};

const W: usize = 12;
const H: usize = 8;

/// A 3-frame uint16 movie whose page 0 has the given ASCII tags.
fn movie(path: &std::path::Path, tags: &[(u16, &str)]) {
    let mut w = StackWriter::create(path, W, H, 3).unwrap();
    for &(t, text) in tags {
        w.set_ascii_tag(t, text).unwrap();
    }
    for k in 0..3u16 {
        let f: Vec<u16> = (0..(W * H) as u16).map(|i| 100 * k + i).collect();
        w.push_u16(&f).unwrap();
    }
    w.finish().unwrap();
}

/// Opens `path` (both ways), checks the pixels read and returns its metadata.
fn open(path: &std::path::Path) -> MovieMetadata {
    let mut src = TiffSource::open(path).unwrap();
    assert_eq!(src.len(), 3);
    let mut f = vec![0f32; W * H];
    src.read(2, &mut f).unwrap();
    assert_eq!(f[5], 205.0);
    let m = src.metadata().clone();
    assert_eq!(read_metadata(path).unwrap(), m, "first-page read agrees");
    let b = TiffSource::open_buffered(path).unwrap();
    assert_eq!(b.metadata(), &m);
    let fork = src.fork().unwrap();
    drop(fork);
    m
}

fn ome(pixels_attrs: &str, preamble: &str) -> String {
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06" Creator="test">{preamble}
  <Image ID="Image:0" Name="movie">
    <Pixels ID="Pixels:0" DimensionOrder="XYCZT" Type="uint16" SizeX="{W}" SizeY="{H}" SizeC="1" SizeZ="1" SizeT="3" {pixels_attrs}>
      <Channel ID="Channel:0:0" SamplesPerPixel="1"/>
      <TiffData FirstC="0" FirstT="0" FirstZ="0" IFD="0" PlaneCount="3"/>
      <Plane TheC="0" TheT="0" TheZ="0" ExposureTime="50" ExposureTimeUnit="ms"/>
    </Pixels>
  </Image>
</OME>"#
    )
}

#[test]
fn ome_xml_pixel_size_in_um_and_nm() {
    let t = tempfile::tempdir().unwrap();
    let a = t.path().join("um.ome.tif");
    movie(&a, &[(270, &ome(r#"PhysicalSizeX="0.108" PhysicalSizeY="0.108""#, ""))]);
    let m = open(&a);
    assert!((m.pixel_size_nm.unwrap() - 108.0).abs() < 1e-9, "{m:?}");
    assert!((m.pixel_size_y_nm.unwrap() - 108.0).abs() < 1e-9);
    assert_eq!(m.pixel_size_from, Some("OME-XML"));
    assert!((m.exposure_s.unwrap() - 0.05).abs() < 1e-12);
    assert_eq!((m.size_c, m.size_z, m.size_t), (Some(1), Some(1), Some(3)));
    assert_eq!(m.dimension_order.as_deref(), Some("XYCZT"));
    assert_eq!(m.roi_origin_px, None);

    let b = t.path().join("nm.ome.tif");
    let attrs = r#"PhysicalSizeX="65" PhysicalSizeXUnit="nm" PhysicalSizeY="65" PhysicalSizeYUnit="nm""#;
    movie(&b, &[(270, &ome(attrs, ""))]);
    assert!((open(&b).pixel_size_nm.unwrap() - 65.0).abs() < 1e-9);

    // µm spelled with the micro sign, after 300 kB of other elements (well
    // beyond the 4 kB an ImageJ header needs).
    let c = t.path().join("long.ome.tif");
    let junk = "<Instrument ID=\"Instrument:0\"><Detector ID=\"Detector:0\" Model=\"x\"/></Instrument>".repeat(4000);
    movie(
        &c,
        &[(270, &ome("PhysicalSizeX=\"0.16\" PhysicalSizeXUnit=\"µm\"", &junk))],
    );
    assert!((open(&c).pixel_size_nm.unwrap() - 160.0).abs() < 1e-9);
}

#[test]
fn micromanager_tag_gives_the_roi_origin() {
    let t = tempfile::tempdir().unwrap();
    let a = t.path().join("mm.ome.tif");
    let json = r#"{"Camera":"HamamatsuHam_DCAM","Exposure-ms":20.0,"PixelSizeUm":0.065,"ROI":"512-256-12-8","Width":12,"Height":8}"#;
    movie(&a, &[(270, &ome(r#"PhysicalSizeX="0.065""#, "")), (51123, json)]);
    let m = open(&a);
    assert_eq!(m.roi_origin_px, Some((512, 256)));
    assert_eq!(m.roi_origin_from, Some("Micro-Manager metadata"));
    // OME-XML first: its exposure (50 ms), not the JSON's.
    assert!((m.exposure_s.unwrap() - 0.05).abs() < 1e-12);
    assert!((m.pixel_size_nm.unwrap() - 65.0).abs() < 1e-9);

    // A plain Micro-Manager stack (no OME-XML): everything from the JSON.
    let b = t.path().join("mm.tif");
    movie(
        &b,
        &[(
            51123,
            r#"{"ROI-X-start": "100", "ROI-Y-start": "40", "PixelSizeUm": 0.1, "Exposure-ms": 10}"#,
        )],
    );
    let m = open(&b);
    assert_eq!(m.roi_origin_px, Some((100, 40)));
    assert!((m.pixel_size_nm.unwrap() - 100.0).abs() < 1e-9);
    assert_eq!(m.pixel_size_from, Some("Micro-Manager metadata"));
    assert!((m.exposure_s.unwrap() - 0.01).abs() < 1e-12);
}

#[test]
fn broken_metadata_are_absent_and_the_pixels_still_read() {
    let t = tempfile::tempdir().unwrap();
    for (k, (desc, mm)) in [
        ("<OME><Image><Pixels PhysicalSizeX=\"0.1", "{\"ROI\": \"1-2"),
        ("<OME><Pixels PhysicalSizeX=\"abc\"/></OME>", "{\"ROI\": \"a-b-c-d\"}"),
        ("<OME><Pixels PhysicalSizeX=\"-1\"/></OME>", "not json at all"),
        ("<<<>>>&&&\"'", "{\"PixelSizeUm\": 0}"),
        (
            "<OME><Pixels PhysicalSizeX=\"1\" PhysicalSizeXUnit=\"pixel\"/></OME>",
            "{\"ROI\": 5}",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let p = t.path().join(format!("bad{k}.tif"));
        movie(&p, &[(270, desc), (51123, mm)]);
        let m = open(&p);
        assert_eq!(m.pixel_size_nm, None, "{desc}");
        assert_eq!(m.roi_origin_px, None, "{mm}");
    }
    // An ImageJ header with a unit that is no length: nothing found.
    let p = t.path().join("bytes.tif");
    movie(&p, &[(270, "ImageJ=1.54f\nunit=\u{FFFD}\n")]);
    assert!(open(&p).is_empty());
}

#[test]
fn imagej_header_with_a_micron_unit() {
    use tiff::encoder::{colortype, Rational, TiffEncoder};
    use tiff::tags::ResolutionUnit;
    let t = tempfile::tempdir().unwrap();
    let write = |name: &str, desc: &str, ppu: u32| {
        let p = t.path().join(name);
        let mut file = std::fs::File::create(&p).unwrap();
        let mut enc = TiffEncoder::new(&mut file).unwrap();
        for k in 0..3u16 {
            let px: Vec<u16> = (0..(W * H) as u16).map(|i| 100 * k + i).collect();
            let mut img = enc.new_image::<colortype::Gray16>(W as u32, H as u32).unwrap();
            if k == 0 {
                img.encoder()
                    .write_tag(tiff::tags::Tag::ImageDescription, desc)
                    .unwrap();
            }
            img.resolution(ResolutionUnit::None, Rational { n: ppu, d: 1000 });
            img.write_data(&px).unwrap();
        }
        p
    };
    // 10 px per µm: 100 nm pixels.
    let p = write("ij.tif", "ImageJ=1.54f\nimages=3\nunit=micron\nspacing=1\n", 10_000);
    let m = open(&p);
    assert!((m.pixel_size_nm.unwrap() - 100.0).abs() < 1e-9, "{m:?}");
    assert_eq!(m.pixel_size_from, Some("ImageJ header"));
    // A plain TIFF's resolution (72 dpi) is not a sample pixel size.
    let p = write("plain.tif", "a camera", 72_000);
    assert!(open(&p).is_empty());
    // Nor is an ImageJ file's without a length unit.
    let p = write("ij-px.tif", "ImageJ=1.54f\nimages=3\nunit=pixel\n", 72_000);
    assert!(open(&p).is_empty());
}
