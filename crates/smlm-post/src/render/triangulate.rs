//! Jittered triangulation (Baddeley, Cannell & Soeller, Microsc. Microanal.
//! 2010; PYME's default): a density estimate whose resolution follows the
//! local density of localizations — fine where they are dense, coarse where
//! they are sparse — averaged over copies of the table in which every
//! localization is moved by a Gaussian of its own uncertainty, so that how
//! well it is known blurs it, as in the Gaussian render.
//!
//! Each copy is Delaunay-triangulated ([`super::delaunay`]). Normalization:
//! each localization's weight 1 is shared equally among the triangles it
//! is a corner of, so a triangle carries Σ 1/degree over its three corners
//! (≈ ½ inside a uniform set) and its density is that over its area
//! (localizations per nm², ≈ n/area of the set far from the edges). A
//! triangle's weight is spread evenly over the pixels whose centres it
//! covers, or put into the pixel of its centroid if it covers none; a
//! localization in no triangle (fewer than three, collinear, duplicates)
//! counts in its own pixel. The image therefore sums to the number of
//! localizations inside it, as the histogram does, and a pixel's value is
//! the density there times the pixel's area. Copies are averaged.
//!
//! Copies run in parallel, one image per thread; copy `c` is jittered by
//! its own generator, seeded from (seed, c), so the picture depends on the
//! seed but not on the thread count (up to f32 rounding of the sum).

use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use smlm_core::Localization;

use super::{delaunay, sigma_px, Channels, Geom};

/// Renders `locs` by jittered triangulation into the image `g`.
pub(super) fn draw(
    locs: &[&Localization],
    g: &Geom,
    sigma_nm: Option<f64>,
    copies: usize,
    seed: u64,
    threads: usize,
    with_z: bool,
) -> Channels {
    // Localizations far outside the image would only add triangles that
    // miss it: keep those within a quarter of the image's larger side.
    let margin = 0.25 * g.w.max(g.h) as f64;
    let (mut base, mut sig, mut z) = (Vec::new(), Vec::new(), Vec::new());
    for l in locs {
        let (u, v) = ((l.x_nm - g.x0) / g.p, (l.y_nm - g.y0) / g.p);
        if u >= -margin && v >= -margin && u <= g.w as f64 + margin && v <= g.h as f64 + margin {
            base.push([u, v]);
            sig.push(sigma_px(l, sigma_nm, g.p));
            if with_z {
                z.push(l.z_nm as f32);
            }
        }
    }
    let threads = threads.clamp(1, copies.max(1));
    let parts: Vec<Channels> = std::thread::scope(|s| {
        let (base, sig, z) = (&base, &sig, &z);
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let mut acc = Channels::new(g.w * g.h, with_z);
                    for c in (t..copies).step_by(threads) {
                        one_copy(base, sig, z, g, copy_seed(seed, c as u64), &mut acc);
                    }
                    acc
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a render thread panicked"))
            .collect()
    });
    let mut out = Channels::sum(parts, g.w * g.h, with_z);
    let k = 1.0 / copies.max(1) as f32;
    for ch in [&mut out.d, &mut out.zw, &mut out.zs] {
        ch.iter_mut().for_each(|v| *v *= k);
    }
    out
}

/// The seed of copy `c`: SplitMix64 of the two (independent streams).
fn copy_seed(seed: u64, c: u64) -> u64 {
    let mut x = seed ^ c.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// One jittered copy, triangulated and added into `acc`.
fn one_copy(base: &[[f64; 2]], sig: &[f64], z: &[f32], g: &Geom, seed: u64, acc: &mut Channels) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let pts: Vec<[f64; 2]> = base
        .iter()
        .zip(sig)
        .map(|(&[u, v], &s)| {
            let (a, b): (f64, f64) = (StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng));
            [u + s * a, v + s * b]
        })
        .collect();
    let mesh = delaunay::triangulate(&pts);
    drop(pts);
    let n = mesh.pts.len();
    let mut deg = vec![0u32; n];
    for &i in &mesh.triangles {
        deg[i as usize] += 1;
    }
    let with_z = !acc.zw.is_empty();
    // Per point (insertion order): its share of each triangle, and z × share.
    let share: Vec<f32> = deg.iter().map(|&d| if d > 0 { 1.0 / d as f32 } else { 0.0 }).collect();
    let zs: Vec<f32> = if with_z {
        mesh.order.iter().map(|&i| z[i as usize]).collect()
    } else {
        Vec::new()
    };
    let (w, h) = (g.w as i64, g.h as i64);
    // Points in no triangle count where they are.
    for (k, &d) in deg.iter().enumerate() {
        if d == 0 {
            let [u, v] = mesh.pts[k];
            if u >= 0.0 && v >= 0.0 && (u as i64) < w && (v as i64) < h {
                let i = v as usize * g.w + u as usize;
                acc.d[i] += 1.0;
                if with_z && zs[k].is_finite() {
                    acc.zw[i] += 1.0;
                    acc.zs[i] += zs[k];
                }
            }
        }
    }
    // Drawn tile by tile (64 px squares), by a counting sort of each run of
    // CHUNK triangles by the tile of their first corner: in the sweep's
    // order consecutive triangles lie anywhere on a ring, and each pixel
    // write missed the cache; the triangles of a run (made one after the
    // other) are near each other in memory, all of them would not be.
    let (tiles_x, tiles_y) = (g.w.div_ceil(TILE), g.h.div_ceil(TILE));
    let tile_of = |p: [f64; 2]| {
        let tx = (p[0].max(0.0) as usize / TILE).min(tiles_x - 1);
        let ty = (p[1].max(0.0) as usize / TILE).min(tiles_y - 1);
        ty * tiles_x + tx
    };
    let mut start = vec![0u32; tiles_x * tiles_y + 1];
    let mut by_tile = vec![0u32; CHUNK.min(mesh.triangles.len() / 3)];
    for (ci, run) in mesh.triangles.chunks(3 * CHUNK).enumerate() {
        start.iter_mut().for_each(|v| *v = 0);
        for tri in run.chunks_exact(3) {
            start[tile_of(mesh.pts[tri[0] as usize]) + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        for (t, tri) in run.chunks_exact(3).enumerate() {
            let k = &mut start[tile_of(mesh.pts[tri[0] as usize])];
            by_tile[*k as usize] = (ci * CHUNK + t) as u32;
            *k += 1;
        }
        for &t in &by_tile[..run.len() / 3] {
            let tri = &mesh.triangles[3 * t as usize..][..3];
            let (a, b, c) = (tri[0] as usize, tri[1] as usize, tri[2] as usize);
            let mass = share[a] + share[b] + share[c];
            let (mut zw, mut zsum) = (0.0f32, 0.0f32);
            if with_z {
                for v in [a, b, c] {
                    if zs[v].is_finite() {
                        zw += share[v];
                        zsum += share[v] * zs[v];
                    }
                }
            }
            raster([mesh.pts[a], mesh.pts[b], mesh.pts[c]], w, h, g.w, |i, k| {
                acc.d[i] += mass * k;
                if with_z {
                    acc.zw[i] += zw * k;
                    acc.zs[i] += zsum * k;
                }
            });
        }
    }
}

/// Rows beyond the image walked exactly (see [`raster`]).
const FAR: i64 = 64;

/// The area (px²) of the part of triangle `t` with y < `yc`
/// (Sutherland–Hodgman clipping, then the shoelace formula).
fn area_below(t: [[f64; 2]; 3], yc: f64) -> f64 {
    let mut poly = [[0.0; 2]; 4];
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (t[i], t[(i + 1) % 3]);
        if a[1] < yc {
            poly[n] = a;
            n += 1;
        }
        if (a[1] < yc) != (b[1] < yc) && yc.is_finite() {
            let f = (yc - a[1]) / (b[1] - a[1]);
            poly[n] = [a[0] + f * (b[0] - a[0]), yc];
            n += 1;
        }
    }
    let mut s = 0.0;
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        s += p[0] * q[1] - q[0] * p[1];
    }
    0.5 * s.abs()
}

/// Triangles sorted by tile at a time.
const CHUNK: usize = 1 << 16;

/// The side (px) of the squares the triangles are drawn in.
const TILE: usize = 64;

/// ⌈x⌉ for |x| < 2⁶³ (libm's ceil is a call without SSE4.1).
#[inline]
fn ceil(x: f64) -> i64 {
    let i = x as i64;
    i + ((i as f64) < x) as i64
}

/// Calls `add(i, 1/count)` for each of the `count` pixels `i` of the
/// w × h image (row stride `stride`) whose centre lies in the triangle `t`
/// (pixel coordinates; spans half-open, so that a centre on a shared edge
/// goes to one triangle), or `add(i, 1)` for the pixel of its centroid if
/// it covers no centre. Pixels outside the image count but are not drawn
/// (those more than [`FAR`] rows beyond it by the triangle's area there).
#[inline]
fn raster(t: [[f64; 2]; 3], w: i64, h: i64, stride: usize, mut add: impl FnMut(usize, f32)) {
    // Entirely beside the image: nothing to draw (its weight falls outside).
    let (xmin, xmax) = (t[0][0].min(t[1][0]).min(t[2][0]), t[0][0].max(t[1][0]).max(t[2][0]));
    let (ymin, ymax) = (t[0][1].min(t[1][1]).min(t[2][1]), t[0][1].max(t[1][1]).max(t[2][1]));
    if xmax < 0.0 || ymax < 0.0 || xmin > w as f64 || ymin > h as f64 {
        return;
    }
    let mut t = t;
    t.sort_unstable_by(|a, b| a[1].total_cmp(&b[1]));
    let [p0, p1, p2] = t;
    // Rows whose centre y = r + ½ lies in [y0, y2).
    let (r0, r2) = (ceil(p0[1] - 0.5), ceil(p2[1] - 0.5));
    let s02 = (p2[0] - p0[0]) / (p2[1] - p0[1]);
    let s01 = (p1[0] - p0[0]) / (p1[1] - p0[1]);
    let s12 = (p2[0] - p1[0]) / (p2[1] - p1[1]);
    let span = |r: i64| {
        let y = r as f64 + 0.5;
        let a = p0[0] + (y - p0[1]) * s02;
        let b = if y < p1[1] {
            p0[0] + (y - p0[1]) * s01
        } else {
            p1[0] + (y - p1[1]) * s12
        };
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        (ceil(lo - 0.5), ceil(hi - 0.5))
    };
    // Rows more than FAR beyond the image are not walked: their centres are
    // counted as the triangle's area there (px²), so that a huge triangle
    // (a large --sigma) costs only its rows near the image.
    let (ra, rb) = (r0.max(-FAR), r2.min(h + FAR));
    // The spans of up to 32 rows are kept from counting to drawing.
    let mut kept = [(0i64, 0i64); 32];
    let keep = rb - ra <= kept.len() as i64;
    let mut count = 0i64;
    for r in ra..rb {
        let sp = span(r);
        if keep {
            kept[(r - ra) as usize] = sp;
        }
        count += (sp.1 - sp.0).max(0);
    }
    let mut far = 0.0;
    if r0 < ra {
        far += area_below(t, ra as f64);
    }
    if rb < r2 {
        far += area_below(t, f64::INFINITY) - area_below(t, rb as f64);
    }
    let count = count as f64 + far.max(0.0);
    if count == 0.0 {
        let (u, v) = ((p0[0] + p1[0] + p2[0]) / 3.0, (p0[1] + p1[1] + p2[1]) / 3.0);
        if u >= 0.0 && v >= 0.0 && (u as i64) < w && (v as i64) < h {
            add(v as usize * stride + u as usize, 1.0);
        }
        return;
    }
    let k = (1.0 / count) as f32;
    for r in r0.max(0)..r2.min(h) {
        let (c0, c1) = if keep { kept[(r - ra) as usize] } else { span(r) };
        let row = r as usize * stride;
        for c in c0.max(0)..c1.min(w) {
            add(row + c as usize, k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `raster` gives the pixels of a w × h image.
    fn drawn(t: [[f64; 2]; 3], w: usize, h: usize) -> Vec<f32> {
        let mut img = vec![0.0f32; w * h];
        raster(t, w as i64, h as i64, w, |i, k| img[i] += k);
        img
    }

    #[test]
    fn a_triangle_spreads_its_weight_over_the_centres_it_covers() {
        // Inside the image: all of it, on the centres inside.
        let img = drawn([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 12, 12);
        let s: f64 = img.iter().map(|&v| v as f64).sum();
        assert!((s - 1.0).abs() < 1e-6);
        let lit = img.iter().filter(|&&v| v > 0.0).count();
        // Centres (c + ½, r + ½) with c + r + 1 < 10 (those on the long edge
        // belong to the triangle beyond it): 1 + 2 + … + 9.
        assert_eq!(lit, 45);
        // Smaller than a pixel, between centres: its centroid's pixel.
        let img = drawn([[3.1, 3.1], [3.3, 3.1], [3.1, 3.4]], 8, 8);
        assert_eq!(img[3 * 8 + 3], 1.0);
        // Partly outside (x < 0): 150 of its 200 px² are inside.
        let img = drawn([[-10.0, 0.0], [10.0, 0.0], [10.0, 20.0]], 10, 20);
        let s: f64 = img.iter().map(|&v| v as f64).sum();
        assert!((s - 0.75).abs() < 0.03, "{s}");
        // Far beyond the image (rows counted by area): its share inside.
        let big = [[-5000.0, -3000.0], [5000.0, -3000.0], [0.0, 7000.0]];
        let img = drawn(big, 40, 30);
        let s: f64 = img.iter().map(|&v| v as f64).sum();
        assert!((s / (1200.0 / 5e7) - 1.0).abs() < 0.01, "{s}");
        assert!(drawn([[100.0, 0.0], [110.0, 0.0], [100.0, 5.0]], 10, 10)
            .iter()
            .all(|&v| v == 0.0));
    }

    #[test]
    fn clipped_areas() {
        let t = [[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]];
        assert_eq!(area_below(t, f64::INFINITY), 8.0);
        assert_eq!(area_below(t, 2.0), 6.0);
        assert_eq!(area_below(t, -1.0), 0.0);
        assert_eq!(area_below(t, 9.0), 8.0);
    }
}
