//! z-coloured PNGs put the colour of each z where its localizations are,
//! with a colour bar that says which z a colour is; TIFFs carry their
//! pixel size the way ImageJ/Fiji and other readers understand it.

use smlm_core::Localization;
use smlm_post::render::colour::{has_z, to_rgb_z, write_png_z, z_colour, z_range, MIN_WIDTH};
use smlm_post::render::{render, render_z, write_tiff, Contrast, Image, Method, RenderSpec};

fn at(x: f64, y: f64, z: f64) -> Localization {
    Localization {
        x_nm: x,
        y_nm: y,
        z_nm: z,
        unc_x_nm: 8.0,
        unc_y_nm: 8.0,
        ..Localization::default()
    }
}

struct Xs(u64);
impl Xs {
    fn u(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Three clusters: z = −300 nm at (300, 400), +300 nm at (700, 400), no z
/// at (500, 150); each 300 localizations within ±15 nm.
fn clusters() -> Vec<Localization> {
    let mut r = Xs(3);
    let mut locs = Vec::new();
    for (x, y, z) in [(300.0, 400.0, -300.0), (700.0, 400.0, 300.0), (500.0, 150.0, f64::NAN)] {
        for _ in 0..300 {
            locs.push(at(
                x + 30.0 * (r.u() - 0.5),
                y + 30.0 * (r.u() - 0.5),
                z + 20.0 * (r.u() - 0.5),
            ));
        }
    }
    locs
}

fn spec(method: Method) -> RenderSpec {
    RenderSpec {
        pixel_nm: 10.0,
        region_nm: Some([0.0, 0.0, 1000.0, 800.0]),
        method,
        threads: 2,
    }
}

fn px(img: &Image, x: f64, y: f64) -> usize {
    ((y - img.origin_nm.1) / img.pixel_nm) as usize * img.width + ((x - img.origin_nm.0) / img.pixel_nm) as usize
}

#[test]
fn each_pixel_has_the_mean_z_of_its_localizations() {
    let locs = clusters();
    for m in [
        Method::Histogram,
        Method::Gaussian { sigma_nm: None },
        Method::Triangulation {
            sigma_nm: None,
            copies: 4,
            seed: 1,
        },
    ] {
        let (img, z) = render_z(&locs, &spec(m)).unwrap();
        assert_eq!(img, render(&locs, &spec(m)).unwrap(), "{m:?}: the density is the same");
        // ±10 nm of z spread, averaged over ≥ several localizations.
        for (x, y, want) in [(300.0, 400.0, -300.0), (700.0, 400.0, 300.0)] {
            let got = z[px(&img, x, y)];
            assert!((got as f64 - want).abs() < 8.0, "{m:?}: z {got} at ({x}, {y})");
        }
        assert!(z[px(&img, 500.0, 150.0)].is_nan(), "{m:?}: no z there");
        assert!(z[px(&img, 50.0, 750.0)].is_nan(), "{m:?}: empty");
    }
    // A 2-D table has no z anywhere.
    let flat: Vec<Localization> = locs.iter().map(|l| at(l.x_nm, l.y_nm, f64::NAN)).collect();
    assert!(!has_z(&flat) && has_z(&locs));
    let (img, z) = render_z(&flat, &spec(Method::Histogram)).unwrap();
    assert!(z.iter().all(|v| v.is_nan()));
    assert_eq!(z_range(&flat, &img), None);
}

#[test]
fn the_picture_is_coloured_by_z_with_a_colour_bar() {
    let locs = clusters();
    let (img, z) = render_z(&locs, &spec(Method::Gaussian { sigma_nm: Some(5.0) })).unwrap();
    // The default range: 1st–99th percentiles of the z that there are.
    let (z0, z1) = z_range(&locs, &img).unwrap();
    assert!((z0 + 305.0).abs() < 5.0 && (z1 - 305.0).abs() < 5.0, "{z0} {z1}");
    let range = (-400.0, 400.0);
    // Contrast 0:90: the clusters' cores are at full brightness.
    let c = Contrast {
        low_percentile: 0.0,
        high_percentile: 90.0,
    };
    let pic = to_rgb_z(&img, &z, &c, range).unwrap();
    assert_eq!(pic.width, img.width.max(MIN_WIDTH));
    assert!(pic.height > img.height + 20);
    let rgb = |x: usize, y: usize| {
        let i = (y * pic.width + x) * 3;
        [pic.rgb[i], pic.rgb[i + 1], pic.rgb[i + 2]]
    };
    let close = |a: [u8; 3], b: [u8; 3]| a.iter().zip(&b).all(|(&p, &q)| (p as i32 - q as i32).abs() <= 6);
    // −300 nm is 1/8 of the way up the range, +300 nm 7/8.
    assert!(
        close(rgb(30, 40), z_colour(0.125)),
        "{:?} vs {:?}",
        rgb(30, 40),
        z_colour(0.125)
    );
    assert!(
        close(rgb(70, 40), z_colour(0.875)),
        "{:?} vs {:?}",
        rgb(70, 40),
        z_colour(0.875)
    );
    // No z: grey; empty: black.
    let g = rgb(50, 15);
    assert!(g[0] == g[1] && g[1] == g[2] && g[0] > 100, "{g:?}");
    assert_eq!(rgb(5, 70), [0, 0, 0]);
    // The colour bar shows z0 at its left end and each z at its place.
    let [x0, x1, y0, y1] = pic.bar;
    assert!(y0 >= img.height && y1 > y0 && x1 > x0 + 50);
    let col = |zv: f64| x0 + ((zv - range.0) / (range.1 - range.0) * (x1 - x0) as f64) as usize;
    let mid = (y0 + y1) / 2;
    for zv in [-300.0, 0.0, 300.0] {
        let t = (zv - range.0) / (range.1 - range.0);
        assert!(close(rgb(col(zv), mid), z_colour(t)), "bar at {zv} nm");
    }
    // Ticks at round z inside the range, labelled (white text under the bar).
    assert!(pic.ticks_nm.len() >= 2 && pic.ticks_nm.iter().all(|&t| (-400.0..=400.0).contains(&t)));
    assert!(pic.ticks_nm.iter().all(|&t| t % 100.0 == 0.0), "{:?}", pic.ticks_nm);
    let text_rows = y1 + 2..pic.height;
    let white = text_rows
        .flat_map(|y| (0..pic.width).map(move |x| (x, y)))
        .filter(|&(x, y)| rgb(x, y)[0] > 200)
        .count();
    assert!(white > 50, "labels drawn: {white}");
    // The scale bar is still in the image's corner.
    assert_eq!(pic.scale_bar_nm, 200.0);
    assert_eq!(rgb(img.width - 3, img.height - 3), [255, 255, 255]);
}

#[test]
fn z_pngs_are_written_and_read_back_and_refuse_bad_ranges() {
    let locs = clusters();
    let (img, z) = render_z(&locs, &spec(Method::Histogram)).unwrap();
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("z.png");
    let pic = write_png_z(&p, &img, &z, &Contrast::default(), (-350.0, 350.0)).unwrap();
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
    let mut r = dec.read_info().unwrap();
    assert_eq!(
        (r.info().width as usize, r.info().height as usize),
        (pic.width, pic.height)
    );
    assert_eq!(r.info().pixel_dims.map(|d| d.xppu), Some(100_000_000));
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    r.next_frame(&mut buf).unwrap();
    assert_eq!(buf, pic.rgb);
    for bad in [(1.0, 1.0), (5.0, -5.0), (f64::NAN, 3.0)] {
        let q = d.path().join("bad.png");
        let e = write_png_z(&q, &img, &z, &Contrast::default(), bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--z-range") && e.lines().count() == 1, "{e}");
        assert!(!q.exists());
    }
}

#[test]
fn tiffs_carry_their_pixel_size_for_imagej_and_others() {
    use tiff::decoder::{ifd::Value, Decoder};
    use tiff::tags::Tag;
    let d = tempfile::tempdir().unwrap();
    for pixel in [10.0, 2.5, 0.7, 160.0, 33.3] {
        let img = render(
            &[at(50.0, 50.0, f64::NAN)],
            &RenderSpec {
                pixel_nm: pixel,
                region_nm: Some([0.0, 0.0, 100.0 * pixel, 60.0 * pixel]),
                method: Method::Histogram,
                threads: 1,
            },
        )
        .unwrap();
        let p = d.path().join("r.tif");
        write_tiff(&p, &img).unwrap();
        let mut dec = Decoder::new(std::fs::File::open(&p).unwrap()).unwrap();
        assert_eq!(dec.dimensions().unwrap(), (img.width as u32, img.height as u32));
        // ResolutionUnit 3: centimetres.
        assert_eq!(dec.get_tag_u32(Tag::ResolutionUnit).unwrap(), 3);
        let per_cm = |v: Value| match v {
            Value::Rational(n, d) => n as f64 / d as f64,
            other => panic!("{other:?}"),
        };
        let (xr, yr) = (
            per_cm(dec.get_tag(Tag::XResolution).unwrap()),
            per_cm(dec.get_tag(Tag::YResolution).unwrap()),
        );
        // 1 cm = 10⁷ nm.
        assert!((1e7 / xr / pixel - 1.0).abs() < 1e-6 && xr == yr, "{pixel}: {xr}");
        // What ImageJ does (FileOpener.decodeDescriptionString): a TIFF in
        // cm with unit=um in its description → pixel width 10⁴/xr µm.
        let desc = dec.get_tag_ascii_string(Tag::ImageDescription).unwrap();
        assert!(
            desc.starts_with("ImageJ=") && desc.lines().any(|l| l == "unit=um"),
            "{desc}"
        );
        let um = 1e4 / xr;
        assert!((um * 1000.0 / pixel - 1.0).abs() < 1e-6, "{pixel} nm → {um} µm");
    }
}
