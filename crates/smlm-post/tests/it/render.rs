//! Rendering: what goes in comes out — counts, positions and widths — in
//! both formats, on any number of threads; bad requests are one line.

use smlm_core::Localization;
use smlm_post::render::{render, scale_bar_nm, write_png, write_tiff, Contrast, Image, Method, RenderSpec};

fn at(x: f64, y: f64, unc: f64) -> Localization {
    Localization {
        x_nm: x,
        y_nm: y,
        unc_x_nm: unc,
        unc_y_nm: unc,
        ..Localization::default()
    }
}

fn spec(method: Method, threads: usize) -> RenderSpec {
    RenderSpec {
        pixel_nm: 10.0,
        region_nm: Some([0.0, 0.0, 1000.0, 800.0]),
        method,
        threads,
    }
}

/// Sum, centroid (nm) and second moments (nm²) of an image.
fn moments(img: &Image) -> (f64, f64, f64, f64, f64) {
    let (mut s, mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for r in 0..img.height {
        for c in 0..img.width {
            let v = img.data[r * img.width + c] as f64;
            let (x, y) = (
                img.origin_nm.0 + (c as f64 + 0.5) * img.pixel_nm,
                img.origin_nm.1 + (r as f64 + 0.5) * img.pixel_nm,
            );
            (s, sx, sy, sxx, syy) = (s + v, sx + v * x, sy + v * y, sxx + v * x * x, syy + v * y * y);
        }
    }
    let (mx, my) = (sx / s, sy / s);
    (s, mx, my, sxx / s - mx * mx, syy / s - my * my)
}

#[test]
fn a_histogram_counts_each_localization_in_its_pixel() {
    let locs = [
        at(15.0, 25.0, 5.0),
        at(19.9, 21.0, 5.0),
        at(995.0, 795.0, 5.0),
        at(-5.0, 5.0, 5.0),
        at(f64::NAN, 3.0, 1.0),
    ];
    let img = render(&locs, &spec(Method::Histogram, 2)).unwrap();
    assert_eq!((img.width, img.height), (100, 80));
    assert_eq!(img.data[2 * 100 + 1], 2.0);
    assert_eq!(img.data[79 * 100 + 99], 1.0);
    assert_eq!(
        img.data.iter().sum::<f32>(),
        3.0,
        "the point outside and the NaN are left out"
    );
}

#[test]
fn a_gaussian_is_where_the_point_is_and_as_wide_as_its_uncertainty() {
    for (unc, fixed) in [(25.0, None), (4.0, None), (1.0, Some(30.0))] {
        let img = render(&[at(503.0, 397.0, unc)], &spec(Method::Gaussian { sigma_nm: fixed }, 1)).unwrap();
        let s = fixed.unwrap_or(unc);
        let (sum, mx, my, vx, vy) = moments(&img);
        assert!((sum - 1.0).abs() < 1e-5, "sum {sum}");
        if s < 10.0 {
            // Narrower than a pixel: nearly all in the point's own pixel
            // (binned values at pixel centres have no exact centroid).
            assert!(img.data[39 * 100 + 50] > 0.5, "σ {s}");
            continue;
        }
        assert!(
            // (the 3σ + 1 px window, renormalized: ≤ 0.02 nm)
            (mx - 503.0).abs() < 2e-2 && (my - 397.0).abs() < 2e-2,
            "σ {s}: centroid {mx}, {my}"
        );
        // A pixel-integrated Gaussian's variance is σ² + p²/12.
        let want = s * s + 100.0 / 12.0;
        assert!(
            (vx / want - 1.0).abs() < 0.01 && (vy / want - 1.0).abs() < 0.01,
            "σ {s}: {vx} {vy} vs {want}"
        );
    }
}

#[test]
fn threads_do_not_change_the_picture() {
    let mut s = 12345u64;
    let mut u = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    // Inside the region by more than 3σ + 2 px: nothing falls past its edge.
    let locs: Vec<Localization> = (0..20_000)
        .map(|_| at(150.0 + 700.0 * u(), 150.0 + 500.0 * u(), 3.0 + 20.0 * u()))
        .collect();
    for m in [Method::Histogram, Method::Gaussian { sigma_nm: None }] {
        let one = render(&locs, &spec(m, 1)).unwrap();
        let four = render(&locs, &spec(m, 4)).unwrap();
        let worst = one
            .data
            .iter()
            .zip(&four.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "{m:?}: {worst}");
        let total: f64 = one.data.iter().map(|&v| v as f64).sum();
        assert!(
            (total - 20_000.0).abs() < if m == Method::Histogram { 1e-9 } else { 0.05 },
            "{m:?}: {total}"
        );
    }
}

#[test]
fn tiff_and_png_are_written_and_read_back() {
    let d = tempfile::tempdir().unwrap();
    let locs: Vec<Localization> = (0..50).map(|k| at(100.0 + 15.0 * k as f64, 400.0, 8.0)).collect();
    let img = render(&locs, &spec(Method::Gaussian { sigma_nm: None }, 2)).unwrap();
    let t = d.path().join("img.tif");
    write_tiff(&t, &img).unwrap();
    let (w, h, back) = smlm_io::read_map(&t).unwrap();
    assert_eq!((w, h), (img.width, img.height));
    assert_eq!(back, img.data);
    let p = d.path().join("img.png");
    let bar = write_png(&p, &img, &Contrast::default()).unwrap();
    assert_eq!(bar, 200.0, "a fifth of 1 µm");
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
    let r = dec.read_info().unwrap();
    assert_eq!((r.info().width, r.info().height), (100, 80));
    assert_eq!(r.info().pixel_dims.map(|d| d.xppu), Some(100_000_000));
    assert_eq!(
        [scale_bar_nm(1000.0), scale_bar_nm(4000.0), scale_bar_nm(30_000.0)],
        [200.0, 500.0, 5000.0]
    );
}

#[test]
fn bad_requests_are_one_line_errors() {
    let one = [at(10.0, 10.0, 5.0)];
    let mut s = spec(Method::Histogram, 1);
    s.pixel_nm = 0.0;
    let cases = [
        (
            render(
                &[],
                &RenderSpec {
                    region_nm: None,
                    ..spec(Method::Histogram, 1)
                },
            )
            .map(|_| ()),
            "no localizations",
        ),
        (render(&one, &s).map(|_| ()), "--pixel-size"),
        (
            render(
                &one,
                &RenderSpec {
                    region_nm: Some([5.0, 0.0, 1.0, 9.0]),
                    ..spec(Method::Histogram, 1)
                },
            )
            .map(|_| ()),
            "--region",
        ),
        (
            render(
                &one,
                &RenderSpec {
                    pixel_nm: 1e-3,
                    ..spec(Method::Histogram, 1)
                },
            )
            .map(|_| ()),
            "at most",
        ),
        (
            render(&one, &spec(Method::Gaussian { sigma_nm: Some(-1.0) }, 1)).map(|_| ()),
            "--sigma",
        ),
    ];
    for (r, want) in cases {
        let e = r.unwrap_err().to_string();
        assert!(e.contains(want) && e.lines().count() == 1, "{e}");
    }
    let img = render(&one, &spec(Method::Histogram, 1)).unwrap();
    let d = tempfile::tempdir().unwrap();
    let bad = Contrast {
        low_percentile: 50.0,
        high_percentile: 10.0,
    };
    assert!(write_png(&d.path().join("x.png"), &img, &bad)
        .unwrap_err()
        .to_string()
        .contains("--contrast"));
    assert!(!d.path().join("x.png").exists(), "no partial output");
}
