//! The movie's own metadata in `smlm localize`: the pixel size of an
//! OME-TIFF and the camera ROI origin of a Micro-Manager file replace
//! --pixel-size and --roi-origin, give the same table as the options, and
//! are recorded as the source in the run record.

use std::path::Path;

use crate::common;
use common::{fails, ok, p, smlm};

/// Copies the region `x0, y0, w, h` of every frame of `movie` into a new
/// TIFF with the given page-0 ASCII tags (no record beside it).
fn rewrite(movie: &Path, out: &Path, (x0, y0, w, h): (usize, usize, usize, usize), tags: &[(u16, String)]) {
    use smlm_core::FrameSource;
    let mut src = smlm_io::TiffSource::open(movie).unwrap();
    let sw = src.width();
    let mut wr = smlm_io::StackWriter::create(out, w, h, src.len()).unwrap();
    for (t, text) in tags {
        wr.set_ascii_tag(*t, text).unwrap();
    }
    let mut f = vec![0f32; sw * src.height()];
    for k in 0..src.len() {
        src.read(k, &mut f).unwrap();
        let crop: Vec<u16> = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| f[(y0 + r) * sw + x0 + c] as u16)
            .collect();
        wr.push_u16(&crop).unwrap();
    }
    wr.finish().unwrap();
}

fn ome_xml(w: usize, h: usize, n: usize, size_attrs: &str) -> String {
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?><OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06"><Image ID="Image:0"><Pixels ID="Pixels:0" DimensionOrder="XYCZT" Type="uint16" SizeX="{w}" SizeY="{h}" SizeC="1" SizeZ="1" SizeT="{n}" {size_attrs}><Channel ID="Channel:0:0"/><TiffData IFD="0" PlaneCount="{n}"/></Pixels></Image></OME>"#
    )
}

fn simulate(dir: &Path, size: &str) {
    ok(&[
        "simulate",
        "--out",
        p(dir),
        "--size",
        size,
        "--frames",
        "12",
        "--photons",
        "3000",
        "--background",
        "10",
        "--seed",
        "21",
    ]);
}

#[test]
fn an_ome_tiff_needs_no_pixel_size() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, "48x40");
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    let reference = t.path().join("ref.csv");
    ok(&[
        "localize",
        p(&movie),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70",
        "--out",
        p(&reference),
    ]);
    let n = smlm_io::read_locs_csv(&reference).unwrap().len();
    assert!(n > 10, "{n} localizations");

    // The same frames as an OME-TIFF in µm and in nm: the same table.
    for (name, attrs) in [
        ("um.ome.tif", r#"PhysicalSizeX="0.07" PhysicalSizeY="0.07""#),
        (
            "nm.ome.tif",
            r#"PhysicalSizeX="70" PhysicalSizeXUnit="nm" PhysicalSizeY="70" PhysicalSizeYUnit="nm""#,
        ),
    ] {
        let ome = t.path().join(name);
        rewrite(&movie, &ome, (0, 0, 48, 40), &[(270, ome_xml(48, 40, 12, attrs))]);
        let out = t.path().join(format!("{name}.csv"));
        let said = ok(&["localize", p(&ome), "--camera", p(&cam), "--out", p(&out)]);
        assert!(!said.contains("warning"), "{said}");
        assert_eq!(
            std::fs::read_to_string(&out).unwrap(),
            std::fs::read_to_string(&reference).unwrap(),
            "{name}: not the table of --pixel-size 70"
        );
        let rec = std::fs::read_to_string(smlm_io::record::sidecar_path(&out)).unwrap();
        assert!(
            rec.contains("Pixelsize: 70.0") && rec.contains("pixel_size_from: \"the movie's OME-XML\""),
            "{rec}"
        );
    }

    // Both given and > 1 % apart: one warning, the user's value wins.
    let ome = t.path().join("um.ome.tif");
    let out = t.path().join("user.csv");
    let said = ok(&[
        "localize",
        p(&ome),
        "--camera",
        p(&cam),
        "--pixel-size",
        "75",
        "--out",
        p(&out),
    ]);
    let warnings: Vec<&str> = said.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 1, "{said}");
    assert!(
        warnings[0].contains("--pixel-size 75") && warnings[0].contains("70.00 nm"),
        "{said}"
    );
    let rec = std::fs::read_to_string(t.path().join("user.yaml")).unwrap();
    assert!(
        rec.contains("Pixelsize: 75.0") && rec.contains("pixel_size_from: \"--pixel-size\""),
        "{rec}"
    );
    // Within 1 %: no warning.
    let said = ok(&[
        "localize",
        p(&ome),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70.3",
        "--out",
        p(&out),
    ]);
    assert!(!said.contains("warning"), "{said}");

    // Neither metadata nor a record nor --pixel-size: one line saying so;
    // broken OME-XML counts as no metadata.
    let bare = t.path().join("bare.tif");
    rewrite(
        &movie,
        &bare,
        (0, 0, 48, 40),
        &[(270, "<OME><Pixels PhysicalSizeX=\"0.0".into())],
    );
    fails(
        &[
            "localize",
            p(&bare),
            "--camera",
            p(&cam),
            "--out",
            p(&t.path().join("bare-locs.csv")),
        ],
        "--pixel-size",
    );
    assert!(!t.path().join("bare-locs.csv").exists());
    ok(&[
        "localize",
        p(&bare),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70",
        "--out",
        p(&t.path().join("bare-locs.csv")),
    ]);
}

#[test]
fn a_micromanager_roi_gives_the_roi_origin() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, "48x40");
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    // A 32×28 ROI at column 8, row 4 of the 48×40 sensor the maps cover.
    let roi = t.path().join("roi.ome.tif");
    let json = r#"{"Camera":"HamamatsuHam_DCAM","ROI":"8-4-32-28","PixelSizeUm":0.07,"Exposure-ms":10}"#;
    rewrite(
        &movie,
        &roi,
        (8, 4, 32, 28),
        &[
            (270, ome_xml(32, 28, 12, r#"PhysicalSizeX="0.07""#)),
            (51123, json.into()),
        ],
    );
    let reference = t.path().join("ref.csv");
    ok(&[
        "localize",
        p(&roi),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70",
        "--roi-origin",
        "8,4",
        "--psf-fwhm",
        "230",
        "--out",
        p(&reference),
    ]);
    // (A width given: 48 spots in 12 small frames are too few to measure one.)
    let out = t.path().join("meta.csv");
    let said = ok(&[
        "localize",
        p(&roi),
        "--camera",
        p(&cam),
        "--psf-fwhm",
        "230",
        "--out",
        p(&out),
    ]);
    assert!(!said.contains("warning"), "{said}");
    assert_eq!(
        std::fs::read_to_string(&out).unwrap(),
        std::fs::read_to_string(&reference).unwrap()
    );
    let rec = std::fs::read_to_string(t.path().join("meta.yaml")).unwrap();
    assert!(
        rec.contains("roi_origin_px: \"8,4\"")
            && rec.contains("roi_origin_from: \"the movie's Micro-Manager metadata\""),
        "{rec}"
    );
    // A different --roi-origin wins, with a warning.
    let said = ok(&[
        "localize",
        p(&roi),
        "--camera",
        p(&cam),
        "--roi-origin",
        "0,0",
        "--out",
        p(&out),
    ]);
    assert!(said.contains("warning: --roi-origin 0,0 differs"), "{said}");
    // Without the metadata the same crop needs --roi-origin.
    let bare = t.path().join("bare.tif");
    rewrite(&movie, &bare, (8, 4, 32, 28), &[]);
    fails(
        &[
            "localize",
            p(&bare),
            "--camera",
            p(&cam),
            "--pixel-size",
            "70",
            "--out",
            p(&t.path().join("bare-locs.csv")),
        ],
        "--roi-origin",
    );
}

/// A seeded uniform / normal generator for the drift table.
struct Xorshift(u64);

impl Xorshift {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        (-2.0 * self.uniform().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }
}

/// `smlm drift --fiducials`: 3 beads (4 nm precision, in 90 % of the
/// frames) among 150 blinking sites, under a drift of 300 nm in x and
/// −200 nm in y over 3000 frames.
#[test]
fn drift_from_fiducials() {
    use smlm_core::LocSink;
    let t = tempfile::tempdir().unwrap();
    let mut r = Xorshift(17);
    let frames = 3000;
    let drift = |f: usize| {
        (
            300.0 * f as f64 / frames as f64,
            -200.0 * (f as f64 / frames as f64).powi(2),
        )
    };
    let sites: Vec<(f64, f64)> = (0..150).map(|_| (6000.0 * r.uniform(), 6000.0 * r.uniform())).collect();
    let beads = [(1000.0, 1200.0), (4000.0, 800.0), (2500.0, 5000.0)];
    let path = t.path().join("drifting.csv");
    let mut w = smlm_io::CsvLocWriter::create(&path).unwrap();
    let mut n_beads = 0;
    let loc = |r: &mut Xorshift, x: f64, y: f64, s: f64, f: usize| smlm_core::Localization {
        frame: f,
        x_nm: x + s * r.normal(),
        y_nm: y + s * r.normal(),
        unc_x_nm: s,
        unc_y_nm: s,
        ..Default::default()
    };
    for f in 0..frames {
        let (dx, dy) = drift(f);
        for &(x, y) in &beads {
            if r.uniform() < 0.9 {
                w.push(&loc(&mut r, x + dx, y + dy, 4.0, f)).unwrap();
                n_beads += 1;
            }
        }
        for &(x, y) in &sites {
            if r.uniform() < 0.03 {
                w.push(&loc(&mut r, x + dx, y + dy, 10.0, f)).unwrap();
            }
        }
    }
    w.finish().unwrap();
    let before = smlm_io::read_locs_csv(&path).unwrap();
    let out = t.path().join("fixed.csv");
    let o = smlm(&["drift", p(&path), "--out", p(&out), "--fiducials", "--smooth", "50"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("from 3 of 3 fiducials"), "{said}");
    // The trace: frame, dx, dy (nm), zero at frame 1; σ/√(n·W) = 4/√(3·0.9·50) = 0.34 nm.
    let trace = std::fs::read_to_string(t.path().join("fixed.drift.csv")).unwrap();
    let rows: Vec<Vec<f64>> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), frames);
    let mut worst = 0.0f64;
    for row in &rows {
        let (ex, ey) = drift(row[0] as usize - 1);
        worst = worst.max((row[1] - ex).abs()).max((row[2] - ey).abs());
    }
    assert!(worst < 3.0, "worst drift error {worst:.2} nm");
    assert!(std::fs::metadata(t.path().join("fixed.drift.png")).unwrap().len() > 1000);
    let list = std::fs::read_to_string(t.path().join("fixed.fiducials.csv")).unwrap();
    assert_eq!(list.lines().count(), 4, "{list}");
    assert!(list.lines().skip(1).all(|l| l.ends_with(",1")), "{list}");
    // Kept by default (the bead's late frames back at its first position,
    // to the zero point's error), corrected like every other row; left out on request.
    let fixed = smlm_io::read_locs_csv(&out).unwrap();
    assert_eq!(fixed.len(), before.len());
    let near = |ls: &[smlm_core::Localization], f0: usize| {
        let v: Vec<f64> = ls
            .iter()
            .filter(|l| {
                l.frame >= f0 && l.unc_x_nm < 5.0 && (l.x_nm - 1000.0).abs() < 400.0 && (l.y_nm - 1200.0).abs() < 400.0
            })
            .map(|l| l.x_nm)
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    assert!((near(&fixed, 2500) - 1000.0).abs() < 2.0, "{}", near(&fixed, 2500));
    let slim = t.path().join("slim.csv");
    ok(&[
        "drift",
        p(&path),
        "--out",
        p(&slim),
        "--fiducials",
        "--remove-fiducials",
    ]);
    let slim = smlm_io::read_locs_csv(&slim).unwrap();
    assert!(
        before.len() - slim.len() > n_beads * 99 / 100,
        "{} of {n_beads}",
        before.len() - slim.len()
    );
    assert!(before.len() - slim.len() <= n_beads + 10);

    // Clear one-line errors.
    fails(
        &[
            "drift",
            p(&path),
            "--out",
            p(&out),
            "--fiducials",
            "--min-presence",
            "1.01",
        ],
        "--min-presence",
    );
    fails(
        &["drift", p(&path), "--out", p(&out), "--fiducials", "--segments", "5"],
        "--segments",
    );
    fails(&["drift", p(&path), "--out", p(&out), "--smooth", "5"], "--fiducials");
    let sparse = t.path().join("sparse.csv");
    let mut w = smlm_io::CsvLocWriter::create(&sparse).unwrap();
    for l in before.iter().filter(|l| l.unc_x_nm > 5.0) {
        w.push(l).unwrap();
    }
    w.finish().unwrap();
    fails(
        &["drift", p(&sparse), "--out", p(&t.path().join("s.csv")), "--fiducials"],
        "no fiducial found",
    );
    assert!(!t.path().join("s.csv").exists());
}
