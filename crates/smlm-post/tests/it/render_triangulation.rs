//! Jittered triangulation: it keeps every localization (the image sums to
//! their number), shows their density, resolves what is apart, and is the
//! same picture for the same seed.

use smlm_core::Localization;
use smlm_post::render::{render, Image, Method, RenderSpec};

fn at(x: f64, y: f64, unc: f64) -> Localization {
    Localization {
        x_nm: x,
        y_nm: y,
        unc_x_nm: unc,
        unc_y_nm: unc,
        ..Localization::default()
    }
}

/// A seeded uniform generator in [0, 1).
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

fn tri(sigma_nm: Option<f64>, copies: usize, seed: u64) -> Method {
    Method::Triangulation { sigma_nm, copies, seed }
}

fn spec(method: Method, threads: usize) -> RenderSpec {
    RenderSpec {
        pixel_nm: 10.0,
        region_nm: Some([0.0, 0.0, 1000.0, 800.0]),
        method,
        threads,
    }
}

fn sum(img: &Image) -> f64 {
    img.data.iter().map(|&v| v as f64).sum()
}

/// Sum of the pixels whose centres are in [x0, x1) × [y0, y1) (nm).
fn block(img: &Image, [x0, y0, x1, y1]: [f64; 4]) -> (f64, usize) {
    let (mut s, mut n) = (0.0, 0);
    for r in 0..img.height {
        for c in 0..img.width {
            let (x, y) = (
                img.origin_nm.0 + (c as f64 + 0.5) * img.pixel_nm,
                img.origin_nm.1 + (r as f64 + 0.5) * img.pixel_nm,
            );
            if x >= x0 && x < x1 && y >= y0 && y < y1 {
                s += img.data[r * img.width + c] as f64;
                n += 1;
            }
        }
    }
    (s, n)
}

#[test]
fn a_uniform_set_sums_to_its_count_and_shows_its_density() {
    let mut r = Xs(4242);
    let n = 20_000;
    // 100 nm inside the 1000 × 800 nm region: no triangle reaches its edge.
    let locs: Vec<Localization> = (0..n)
        .map(|_| at(100.0 + 800.0 * r.u(), 100.0 + 600.0 * r.u(), 3.0))
        .collect();
    let img = render(&locs, &spec(tri(None, 4, 7), 2)).unwrap();
    // Each localization's weight is shared by its triangles, and each
    // triangle's by its pixels: exact but for f32 sums (~10⁻⁶ relative).
    let total = sum(&img);
    assert!((total - n as f64).abs() < 1e-4 * n as f64, "{total}");
    // Away from the edges the density is n / area: 20 000 / (800 × 600 nm²)
    // × 100 nm² per pixel = 4.17 per pixel. The block holds a binomial
    // share of the points (sd 1.2 %); 5 % is four of those.
    let b = [300.0, 250.0, 700.0, 550.0];
    let (s, px) = block(&img, b);
    let want = n as f64 / (800.0 * 600.0) * 100.0;
    assert!((s / px as f64 / want - 1.0).abs() < 0.05, "{} vs {want}", s / px as f64);
    // And it holds the localizations inside it, give or take those whose
    // triangles straddle its 1400 nm edge (~5 nm apart: ~280 of them,
    // each moving part of its weight across): 1.5 %.
    let inside = locs
        .iter()
        .filter(|l| l.x_nm >= b[0] && l.x_nm < b[2] && l.y_nm >= b[1] && l.y_nm < b[3])
        .count() as f64;
    assert!((s / inside - 1.0).abs() < 0.015, "{s} vs {inside}");
    // Empty beyond the points' hull (more than 3σ of jitter outside it).
    let (edge, _) = block(&img, [0.0, 0.0, 1000.0, 80.0]);
    assert_eq!(edge, 0.0);
}

#[test]
fn two_clusters_40_nm_apart_are_resolved() {
    let mut r = Xs(99);
    let mut locs = Vec::new();
    for cx in [480.0, 520.0] {
        for _ in 0..400 {
            locs.push(at(cx + 5.0 * r.normal(), 400.0 + 5.0 * r.normal(), 5.0));
        }
    }
    // A sparse background, as real data have.
    for _ in 0..200 {
        locs.push(at(1000.0 * r.u(), 800.0 * r.u(), 10.0));
    }
    let s = RenderSpec {
        pixel_nm: 2.0,
        region_nm: Some([400.0, 350.0, 600.0, 450.0]),
        method: tri(None, 10, 1),
        threads: 2,
    };
    let img = render(&locs, &s).unwrap();
    // Mean over 6 nm × 10 nm windows on the axis: peaks at the centres
    // (σ ≈ 7 nm with the jitter, 5.7σ apart) and a deep dip between.
    let win = |x: f64| block(&img, [x - 3.0, 395.0, x + 3.0, 405.0]).0;
    let (a, mid, b) = (win(480.0), win(500.0), win(520.0));
    assert!(mid < 0.3 * a.min(b), "peaks {a} {b}, dip {mid}");
    // Off the clusters, the background is orders of magnitude fainter.
    let far = block(&img, [400.0, 430.0, 440.0, 450.0]);
    assert!(far.0 / (far.1 as f64) < 0.01 * a / 15.0, "{far:?} vs {a}");
}

#[test]
fn the_seed_makes_the_picture_not_the_thread_count() {
    let mut r = Xs(5);
    let locs: Vec<Localization> = (0..3000)
        .map(|_| at(200.0 + 600.0 * r.u(), 200.0 + 400.0 * r.u(), 2.0 + 20.0 * r.u()))
        .collect();
    let a = render(&locs, &spec(tri(None, 6, 11), 2)).unwrap();
    let b = render(&locs, &spec(tri(None, 6, 11), 2)).unwrap();
    assert_eq!(a, b, "same seed, same threads: the same bytes");
    let one = render(&locs, &spec(tri(None, 6, 11), 1)).unwrap();
    let three = render(&locs, &spec(tri(None, 6, 11), 3)).unwrap();
    let peak = a.data.iter().copied().fold(0.0f32, f32::max);
    for o in [&one, &three] {
        let worst = a
            .data
            .iter()
            .zip(&o.data)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-5 * peak, "{worst} of {peak}");
    }
    let c = render(&locs, &spec(tri(None, 6, 12), 2)).unwrap();
    let diff = a.data.iter().zip(&c.data).filter(|(x, y)| x != y).count();
    assert!(diff > a.data.len() / 10, "another seed, another jitter: {diff}");
    // Both still hold every localization.
    assert!((sum(&c) - 3000.0).abs() < 0.05);
}

#[test]
fn more_copies_are_smoother() {
    // The jitter's copies average: the pixel-to-pixel noise of a uniform
    // set falls as copies are added.
    let mut r = Xs(8);
    let locs: Vec<Localization> = (0..4000)
        .map(|_| at(100.0 + 800.0 * r.u(), 100.0 + 600.0 * r.u(), 15.0))
        .collect();
    let rough = |copies| {
        let img = render(&locs, &spec(tri(None, copies, 3), 2)).unwrap();
        let mut d = Vec::new();
        for row in 30..50 {
            for c in 30..70 {
                d.push((img.data[row * 100 + c] - img.data[row * 100 + c + 1]) as f64);
            }
        }
        (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt()
    };
    let (r1, r16) = (rough(1), rough(16));
    assert!(r16 < 0.5 * r1, "1 copy {r1}, 16 copies {r16}");
}

#[test]
fn few_collinear_or_repeated_points_still_count() {
    for locs in [
        vec![at(500.0, 400.0, 5.0)],
        vec![at(500.0, 400.0, 5.0), at(520.0, 400.0, 5.0)],
        (0..6).map(|k| at(300.0 + 50.0 * k as f64, 400.0, f64::NAN)).collect(),
        vec![at(500.0, 400.0, 0.0); 50],
    ] {
        let img = render(&locs, &spec(tri(None, 3, 0), 2)).unwrap();
        assert!(
            (sum(&img) - locs.len() as f64).abs() < 1e-3,
            "{} of {}",
            sum(&img),
            locs.len()
        );
    }
}

#[test]
fn a_huge_jitter_is_quick_and_loses_what_falls_outside() {
    // σ = 100 µm on a 1 µm image: the points land up to ~0.5 mm away and
    // their triangles are walked only near the image.
    let mut r = Xs(2);
    let locs: Vec<Localization> = (0..3000).map(|_| at(1000.0 * r.u(), 800.0 * r.u(), 5.0)).collect();
    let t = std::time::Instant::now();
    let img = render(&locs, &spec(tri(Some(1e5), 4, 1), 2)).unwrap();
    assert!(t.elapsed().as_secs_f64() < 20.0, "{:?}", t.elapsed());
    // The image holds about its share of a 2-D Gaussian of σ 100 µm.
    let s = sum(&img);
    assert!(s > 0.0 && s < 3.0, "{s}");
}

#[test]
fn bad_triangulation_requests_are_one_line_errors() {
    let one = [at(10.0, 10.0, 5.0)];
    for (m, want) in [
        (tri(None, 0, 1), "--jitter"),
        (tri(None, 5000, 1), "--jitter"),
        (tri(Some(0.0), 10, 1), "--sigma"),
        (tri(Some(f64::NAN), 10, 1), "--sigma"),
    ] {
        let e = render(&one, &spec(m, 1)).unwrap_err().to_string();
        assert!(e.contains(want) && e.lines().count() == 1, "{e}");
    }
}

/// 10⁶ localizations (10 copies) on two threads: `cargo test --release -p
/// smlm-post --test it render_triangulation:: -- --ignored --nocapture`, and
/// `SMLM_TRI_N=10000000` for 10⁷.
#[test]
#[ignore]
fn speed_of_a_large_table() {
    let n: usize = std::env::var("SMLM_TRI_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let threads: usize = std::env::var("SMLM_TRI_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    // The render_10m example's table: uniform over a 51.2 µm field,
    // uncertainties 5–25 nm; 10 nm pixels (5122 × 5122).
    let mut r = Xs(7);
    let locs: Vec<Localization> = (0..n)
        .map(|_| {
            let unc = 5.0 + 20.0 * r.u();
            at(51_200.0 * r.u(), 51_200.0 * r.u(), unc)
        })
        .collect();
    let s = RenderSpec {
        pixel_nm: 10.0,
        region_nm: None,
        method: tri(None, 10, 1),
        threads,
    };
    let t = std::time::Instant::now();
    let img = render(&locs, &s).unwrap();
    println!(
        "triangulation: {n} localizations × 10 copies → {}×{} px in {:.2} s on {threads} threads (sum {:.0})",
        img.width,
        img.height,
        t.elapsed().as_secs_f64(),
        sum(&img)
    );
}
