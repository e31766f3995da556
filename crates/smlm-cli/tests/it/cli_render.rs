//! `smlm render` as a user runs it: every method to TIFF and PNG, the
//! triangulation reproducible by its seed, 3-D tables coloured by z, and
//! mistakes as one line `error: …`.

use std::path::Path;

use smlm_core::{LocSink, Localization};

use crate::common;
use common::{fails, ok, p};

struct Xs(u64);
impl Xs {
    fn u(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        (-2.0 * self.u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * self.u()).cos()
    }
}

/// Sites across a 4 µm field, each localized ~12 times with 8 nm
/// precision; with `z`, the sites left of x = 2 µm at z = −300 nm, the
/// others at +300 nm (±8 nm). Returns the number of rows.
fn table(path: &Path, z: bool) -> usize {
    let mut r = Xs(31);
    let mut w = if z {
        smlm_io::CsvLocWriter::create_3d(path).unwrap()
    } else {
        smlm_io::CsvLocWriter::create(path).unwrap()
    };
    let mut n = 0;
    for s in 0..300 {
        let (x, y) = (200.0 + 3600.0 * r.u(), 200.0 + 3600.0 * r.u());
        let zs = if x < 2000.0 { -300.0 } else { 300.0 };
        for f in 0..12 {
            w.push(&Localization {
                frame: 12 * s + f,
                x_nm: x + 8.0 * r.normal(),
                y_nm: y + 8.0 * r.normal(),
                z_nm: if z { zs + 8.0 * r.normal() } else { f64::NAN },
                unc_x_nm: 8.0,
                unc_y_nm: 8.0,
                unc_z_nm: if z { 20.0 } else { f64::NAN },
                photons: 2000.0,
                ..Default::default()
            })
            .unwrap();
            n += 1;
        }
    }
    w.finish().unwrap();
    n
}

fn png_info(path: &Path) -> (usize, usize, Vec<u8>) {
    smlm_post::render::read_png_rgb(path).unwrap()
}

#[test]
fn every_method_renders_to_tiff_and_png() {
    let t = tempfile::tempdir().unwrap();
    let locs = t.path().join("locs.csv");
    let n = table(&locs, false);
    for method in ["histogram", "gaussian", "triangulation"] {
        let tif = t.path().join(format!("{method}.tif"));
        let said = ok(&[
            "render",
            p(&locs),
            "--out",
            p(&tif),
            "--pixel-size",
            "20",
            "--method",
            method,
        ]);
        assert!(said.contains(&format!("rendered {n} localizations")), "{said}");
        let (w, h, img) = smlm_io::read_map(&tif).unwrap();
        // The table's extent plus a pixel: every localization is inside
        // (the Gaussian loses what falls past the edge: < 1 %).
        let sum: f64 = img.iter().map(|&v| v as f64).sum();
        assert!((sum - n as f64).abs() < 0.01 * n as f64, "{method}: {sum} of {n}");
        let png = t.path().join(format!("{method}.png"));
        let said = ok(&[
            "render",
            p(&locs),
            "--out",
            p(&png),
            "--pixel-size",
            "20",
            "--method",
            method,
        ]);
        assert!(said.contains("scale bar") && !said.contains("colour by z"), "{said}");
        let (pw, ph, _) = png_info(&png);
        assert_eq!((pw, ph), (w, h), "{method}: a 2-D table's PNG is the image alone");
    }
}

#[test]
fn the_triangulation_is_reproducible_by_its_seed() {
    let t = tempfile::tempdir().unwrap();
    let locs = t.path().join("locs.csv");
    table(&locs, false);
    let run = |name: &str, extra: &[&str]| {
        let out = t.path().join(name);
        let mut a = vec!["render", p(&locs), "--out", p(&out), "--method", "triangulation"];
        a.extend_from_slice(extra);
        ok(&a);
        smlm_io::read_map(&out).unwrap().2
    };
    let a = run("a.tif", &["--seed", "5"]);
    let b = run("b.tif", &["--seed", "5", "--threads", "1"]);
    let c = run("c.tif", &["--seed", "6"]);
    let peak = a.iter().copied().fold(0.0f32, f32::max);
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-5 * peak, "threads change the picture: {worst} of {peak}");
    assert!(a.iter().zip(&c).filter(|(x, y)| x != y).count() > a.len() / 50);
    // One copy with a fixed jitter is a valid request too.
    let one = run("one.tif", &["--jitter", "1", "--sigma", "3"]);
    assert_eq!(one.len(), a.len());
}

#[test]
fn a_3d_table_is_coloured_by_z_in_the_png() {
    let t = tempfile::tempdir().unwrap();
    let locs = t.path().join("locs3d.csv");
    table(&locs, true);
    let png = t.path().join("z.png");
    let said = ok(&[
        "render",
        p(&locs),
        "--out",
        p(&png),
        "--pixel-size",
        "20",
        "--method",
        "histogram",
    ]);
    // The default z range: the 1st and 99th percentiles, ~±(300 + 2.3 × 8) nm.
    let range: Vec<f64> = said
        .split("colour by z from ")
        .nth(1)
        .and_then(|s| s.split(" nm").next())
        .map(|s| s.split(" to ").map(|v| v.parse().unwrap()).collect())
        .unwrap_or_default();
    assert!(
        range.len() == 2 && (range[0] + 318.0).abs() < 8.0 && (range[1] - 318.0).abs() < 8.0,
        "{said}"
    );
    let tif = t.path().join("z.tif");
    ok(&[
        "render",
        p(&locs),
        "--out",
        p(&tif),
        "--pixel-size",
        "20",
        "--method",
        "histogram",
    ]);
    let (w, h, dens) = smlm_io::read_map(&tif).unwrap();
    let (pw, ph, rgb) = png_info(&png);
    assert!(
        pw >= w && ph > h + 20,
        "a colour bar under the image: {pw}×{ph} for {w}×{h}"
    );
    // Lit pixels left of 2 µm are blue, right of it red.
    let (mut blue, mut red, mut lit) = (0, 0, 0);
    for r in 0..h {
        for c in 0..w {
            if dens[r * w + c] < 3.0 {
                continue;
            }
            lit += 1;
            let i = (r * pw + c) * 3;
            let (rr, bb) = (rgb[i] as i32, rgb[i + 2] as i32);
            // Pixel centres: the image starts a pixel before the leftmost point.
            let x_left = c * 20 < 1800;
            let x_right = c * 20 > 2100;
            if x_left && bb > rr + 40 {
                blue += 1;
            }
            if x_right && rr > bb + 40 {
                red += 1;
            }
        }
    }
    assert!(
        lit > 100 && blue + red > lit * 8 / 10,
        "lit {lit}, blue {blue}, red {red}"
    );
    assert!(blue > lit / 4 && red > lit / 4, "lit {lit}, blue {blue}, red {red}");
    // --colour-by density: the inferno picture, no bar; a fixed --z-range.
    let flat = t.path().join("flat.png");
    let said = ok(&[
        "render",
        p(&locs),
        "--out",
        p(&flat),
        "--pixel-size",
        "20",
        "--colour-by",
        "density",
    ]);
    assert!(!said.contains("colour by z"), "{said}");
    assert_eq!((png_info(&flat).0, png_info(&flat).1), (w, h));
    let said = ok(&[
        "render",
        p(&locs),
        "--out",
        p(&png),
        "--pixel-size",
        "20",
        "--method",
        "triangulation",
        "--z-range",
        "-500:500",
    ]);
    assert!(said.contains("colour by z from -500 to 500"), "{said}");
    fails(&["render", p(&locs), "--out", p(&png), "--z-range", "5:5"], "--z-range");
}

#[test]
fn mistakes_are_one_line_errors() {
    let t = tempfile::tempdir().unwrap();
    let locs = t.path().join("locs.csv");
    table(&locs, false);
    let out = t.path().join("r.png");
    let tri = ["render", p(&locs), "--out", p(&out), "--method", "triangulation"];
    let with = |extra: &[&'static str]| tri.iter().chain(extra).copied().collect::<Vec<&str>>();
    fails(&with(&["--jitter", "0"]), "--jitter");
    fails(&with(&["--jitter", "100000"]), "--jitter");
    fails(&with(&["--sigma", "-2"]), "--sigma");
    fails(&with(&["--seed", "minus one"]), "--seed");
    fails(&with(&["--colour-by", "z"]), "no z values");
    fails(&with(&["--pixel-size", "0"]), "--pixel-size");
    fails(
        &["render", p(&locs), "--out", p(&out), "--method", "voronoi"],
        "voronoi",
    );
    fails(
        &["render", p(&t.path().join("missing.csv")), "--out", p(&out)],
        "missing.csv",
    );
    assert!(!out.exists(), "nothing written by a failed run");
}
