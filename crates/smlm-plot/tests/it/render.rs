//! Renders figures into a temporary directory and checks the PNGs.

use std::collections::HashSet;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use smlm_plot::{Heatmap, LinePlot, PlotError, Series, Style};

/// Decodes a PNG into (width, height, RGB bytes).
fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(BufReader::new(File::open(path).expect("PNG exists")));
    let mut reader = decoder.read_info().expect("PNG header");
    let mut buf = vec![0; reader.output_buffer_size().expect("buffer size")];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn distinct_colours(rgb: &[u8]) -> usize {
    rgb.chunks_exact(3)
        .map(|p| (p[0], p[1], p[2]))
        .collect::<HashSet<_>>()
        .len()
}

/// Fraction of pixels that are not white.
fn ink(rgb: &[u8]) -> f64 {
    let n = rgb.len() / 3;
    let inked = rgb.chunks_exact(3).filter(|p| p != &[255, 255, 255]).count();
    inked as f64 / n as f64
}

fn crlb_series() -> Vec<Series> {
    let photons: Vec<f64> = (0..13).map(|i| 100.0 * 10f64.powf(i as f64 / 4.0)).collect();
    let crlb = |n: f64, b: f64| 110.0 / n.sqrt() * (1.0 + 4.0 * b / n).sqrt();
    vec![
        Series::new(
            "CRLB σx",
            photons.iter().map(|&n| (n, crlb(n, 10.0))).collect(),
            Style::Dashed,
        ),
        Series::new(
            "WLS σx",
            photons.iter().map(|&n| (n, 1.05 * crlb(n, 10.0))).collect(),
            Style::Points,
        ),
        Series::new(
            "MLE σx",
            photons.iter().map(|&n| (n, 1.01 * crlb(n, 10.0))).collect(),
            Style::LinePoints,
        ),
    ]
}

fn heatmap_5x4() -> Heatmap {
    let x_values = vec![0.5, 1.0, 1.6, 3.0, 6.0];
    let y_values = vec![1.0, 10.0, 50.0, 200.0];
    let mut z: Vec<f64> = (0..20).map(|i| (i as f64 - 9.0) * 0.37).collect();
    z[7] = f64::NAN;
    Heatmap {
        title: "x bias over read noise × background".into(),
        x_label: "read noise σ (e⁻ rms)".into(),
        y_label: "background (e⁻/px)".into(),
        x_values,
        y_values,
        z,
        z_label: "bias x (nm)".into(),
        annotate: true,
    }
}

#[test]
fn log_log_plot_with_three_series() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("precision.png");
    let plot = LinePlot {
        title: "x precision vs photons".into(),
        x_label: "photons per localization".into(),
        y_label: "σx (nm)".into(),
        log_x: true,
        log_y: true,
        series: crlb_series(),
        ..Default::default()
    };
    plot.render_png(&path, 800, 560).unwrap();
    let (w, h, rgb) = decode(&path);
    assert_eq!((w, h), (800, 560));
    let colours = distinct_colours(&rgb);
    assert!(colours > 100, "only {colours} distinct colours");
    let ink = ink(&rgb);
    assert!(ink > 0.01 && ink < 0.5, "ink fraction {ink}");
    // Nothing but the PNG is left in the directory.
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(names.len(), 1);
}

#[test]
fn annotated_heatmap_with_a_nan_cell() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bias.png");
    heatmap_5x4().render_png(&path, 720, 540).unwrap();
    let (w, h, rgb) = decode(&path);
    assert_eq!((w, h), (720, 540));
    let colours = distinct_colours(&rgb);
    assert!(colours > 100, "only {colours} distinct colours");
    // The NaN cell is grey: many pixels of exactly the missing colour.
    let grey = rgb.chunks_exact(3).filter(|p| p == &[0xBD, 0xBD, 0xBD]).count();
    assert!(grey > 1000, "{grey} grey pixels");
}

#[test]
fn overwrites_an_existing_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plot.png");
    std::fs::write(&path, b"old").unwrap();
    let plot = LinePlot {
        series: vec![Series::new("y = x", vec![(0.0, 0.0), (1.0, 1.0)], Style::Line)],
        ..Default::default()
    };
    plot.render_png(&path, 320, 240).unwrap();
    assert_eq!(decode(&path).0, 320);
}

#[test]
fn empty_and_nan_data_do_not_panic() {
    let dir = tempfile::tempdir().unwrap();
    let nan = f64::NAN;
    let cases = [
        // Nothing at all.
        LinePlot::default(),
        // An empty series next to one with NaN and non-positive points on log axes.
        LinePlot {
            title: "empty and NaN".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_x: true,
            log_y: true,
            series: vec![
                Series::new("empty", vec![], Style::Line),
                Series::new(
                    "gappy",
                    vec![
                        (1.0, 2.0),
                        (nan, 3.0),
                        (10.0, nan),
                        (-5.0, 4.0),
                        (100.0, 0.0),
                        (1000.0, 5.0),
                        (f64::INFINITY, 1.0),
                        (1e4, 6.0),
                    ],
                    Style::LinePoints,
                ),
            ],
            ..Default::default()
        },
        // Only NaN.
        LinePlot {
            series: vec![Series::new("nan", vec![(nan, nan); 5], Style::Dashed)],
            ..Default::default()
        },
        // One point, a constant line, and a fixed range that cuts the data.
        LinePlot {
            series: vec![
                Series::new("one", vec![(3.0, 3.0)], Style::Line),
                Series::new("flat", vec![(0.0, 3.0), (10.0, 3.0)], Style::Dashed),
                Series::new("steep", vec![(-100.0, -100.0), (100.0, 100.0)], Style::Line),
            ],
            x_range: Some((0.0, 5.0)),
            ..Default::default()
        },
    ];
    for (i, plot) in cases.iter().enumerate() {
        let path = dir.path().join(format!("case{i}.png"));
        plot.render_png(&path, 400, 300).unwrap();
        assert_eq!(decode(&path).0, 400);
    }
    let all_nan = Heatmap {
        x_values: vec![1.0, 2.0],
        y_values: vec![1.0],
        z: vec![nan, nan],
        annotate: true,
        ..Default::default()
    };
    let path = dir.path().join("all_nan.png");
    all_nan.render_png(&path, 300, 200).unwrap();
    assert_eq!(decode(&path).1, 200);
}

#[test]
fn missing_directory_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no/such/dir/plot.png");
    let err = LinePlot::default().render_png(&path, 300, 200).unwrap_err();
    assert!(matches!(err, PlotError::MissingDirectory { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("plot.png") && !msg.contains('\n'), "{msg}");
    let err = heatmap_5x4().render_png(&path, 300, 200).unwrap_err();
    assert!(matches!(err, PlotError::MissingDirectory { .. }), "{err:?}");
}

#[test]
fn bad_input_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.png");
    let plot = LinePlot {
        log_x: true,
        x_range: Some((0.0, 10.0)),
        ..Default::default()
    };
    let err = plot.render_png(&path, 300, 200).unwrap_err();
    assert!(matches!(err, PlotError::InvalidRange { axis: "x", .. }), "{err:?}");
    assert!(err.to_string().contains("bad.png"));

    let err = LinePlot::default().render_png(&path, 0, 200).unwrap_err();
    assert!(matches!(err, PlotError::InvalidSize { .. }), "{err:?}");

    let mut hm = heatmap_5x4();
    hm.z.pop();
    let err = hm.render_png(&path, 300, 200).unwrap_err();
    assert!(matches!(err, PlotError::InvalidData { .. }), "{err:?}");
    let empty = Heatmap::default();
    assert!(empty.render_png(&path, 300, 200).is_err());
    assert!(!path.exists());
}

/// Writes the example figures to `$SMLM_PLOT_EXAMPLES` (default
/// /tmp/smlm-plot-examples): `cargo test -p smlm-plot -- --ignored`.
#[test]
#[ignore]
fn render_examples() {
    let dir = std::env::var_os("SMLM_PLOT_EXAMPLES")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| "/tmp/smlm-plot-examples".into());
    std::fs::create_dir_all(&dir).unwrap();

    let photons: Vec<f64> = (0..17).map(|i| 50.0 * 10f64.powf(i as f64 / 5.0)).collect();
    // Thompson-like CRLB for σ_PSF = 130 nm, a = 100 nm pixels.
    let crlb = |n: f64, b: f64| {
        let s2 = 130.0f64.powi(2) + 100.0f64.powi(2) / 12.0;
        (s2 / n * (16.0 / 9.0 + 8.0 * std::f64::consts::PI * s2 * b / (n * 100.0f64.powi(2)))).sqrt()
    };
    let wobble = |i: usize| 1.0 + 0.04 * ((i as f64 * 1.7).sin());
    let mut series = Vec::new();
    for (k, b) in [2.0, 20.0, 100.0].into_iter().enumerate() {
        series.push(
            Series::new(
                format!("CRLB, b = {b} e⁻/px"),
                photons.iter().map(|&n| (n, crlb(n, b))).collect(),
                Style::Dashed,
            )
            .with_color(k),
        );
        series.push(
            Series::new(
                format!("measured, b = {b} e⁻/px"),
                photons
                    .iter()
                    .enumerate()
                    .map(|(i, &n)| (n, crlb(n, b) * wobble(i + 3 * k) * 1.03))
                    .collect(),
                Style::Points,
            )
            .with_color(k),
        );
    }
    let plot = LinePlot {
        title: "x precision vs photons (WLS, sCMOS)".into(),
        x_label: "photons per localization N".into(),
        y_label: "x precision σx (nm)".into(),
        log_x: true,
        log_y: true,
        series,
        ..Default::default()
    };
    plot.render_png(&dir.join("precision_vs_photons.png"), 900, 620)
        .unwrap();

    let read_noise = vec![0.5, 1.0, 1.6, 2.5, 4.0, 8.0];
    let background = vec![1.0, 5.0, 20.0, 50.0, 100.0, 200.0];
    let mut z = Vec::new();
    for (iy, &b) in background.iter().enumerate() {
        for (ix, &r) in read_noise.iter().enumerate() {
            let v: f64 = 0.08 * r * r - 0.004 * b + 0.3 * ((ix + 2 * iy) as f64).sin();
            z.push(v);
        }
    }
    z[6 * 4 + 5] = f64::NAN;
    let hm = Heatmap {
        title: "x bias over read noise × background".into(),
        x_label: "read noise σ (e⁻ rms)".into(),
        y_label: "background b (e⁻/px)".into(),
        x_values: read_noise,
        y_values: background,
        z,
        z_label: "bias x (nm)".into(),
        annotate: true,
    };
    hm.render_png(&dir.join("bias_heatmap.png"), 900, 620).unwrap();
}
