//! The DoG response's noise variance Σ k²·ε² at a pixel, with the kernel
//! folded at the frame borders (reflected samples).

use crate::*;

/// Var D(p) = Σ k²·ε² (`k2d`: the squared 2-D weights), with the same
/// reflecting border as the filters.
pub(crate) fn dog_variance(
    k2d: &[f32],
    folds: &mut BorderFolds,
    noise: Rows,
    w: usize,
    h: usize,
    x: usize,
    y: usize,
) -> f64 {
    let radius = folds.r;
    let r = radius as isize;
    let side = 2 * radius + 1;
    let inside = x as isize >= r && y as isize >= r && x as isize + r < w as isize && y as isize + r < h as isize;
    if inside {
        let mut acc = 0.0f64;
        for j in 0..side {
            let nz = &noise.row(y + j - radius)[x - radius..x - radius + side];
            let kz = &k2d[j * side..(j + 1) * side];
            let mut s = 0.0f32;
            for (a, b) in nz.iter().zip(kz) {
                s += a * b;
            }
            acc += s as f64;
        }
        acc
    } else {
        // Near the border several taps read the same pixel, so their weights
        // add before squaring. Reflection acts on each axis separately, so
        // fold the 1-D kernels per axis: k_eff(sx, sy) = a₁(sx)b₁(sy) − a₂(sx)b₂(sy).
        folds.sum(noise, (w, h), (x, y), false)
    }
}

/// Folded 1-D weights: (pixel index, inner weight, outer weight).
type Folded = Vec<(usize, f64, f64)>;

/// The folded 1-D weights of every border coordinate (within the filter
/// radius of an edge) of each axis, for one frame size: folding looks up
/// each tap's pixel among those already folded, too slow to repeat for each
/// border candidate (almost half of the candidates on a 512² frame).
#[derive(Debug, Clone)]
pub(crate) struct BorderFolds {
    /// The inner and outer 1-D kernels zero-padded to ±r.
    k1: Vec<f64>,
    k2: Vec<f64>,
    r: usize,
    /// Frame size (w, h) the folds are for.
    size: (usize, usize),
    /// Per coordinate: its folded weights, empty away from the edges.
    x: Vec<Folded>,
    y: Vec<Folded>,
    /// Scratch for the weights of a coordinate away from the edges.
    tmp: (Folded, Folded),
}

impl BorderFolds {
    pub(crate) fn new(k1: Vec<f64>, k2: Vec<f64>, r: usize) -> Self {
        BorderFolds {
            k1,
            k2,
            r,
            size: (0, 0),
            x: Vec::new(),
            y: Vec::new(),
            tmp: (Vec::new(), Vec::new()),
        }
    }

    fn prepare(&mut self, w: usize, h: usize) {
        if self.size == (w, h) && self.x.len() == w && self.y.len() == h {
            return;
        }
        let (k1, k2, r) = (&self.k1, &self.k2, self.r);
        let axis = |n: usize| -> Vec<Folded> {
            (0..n)
                .map(|c| {
                    let mut f = Vec::new();
                    if c < r || c + r >= n {
                        fold(k1, k2, r, c, n, &mut f);
                    }
                    f
                })
                .collect()
        };
        (self.x, self.y, self.size) = (axis(w), axis(h), (w, h));
    }

    /// Σ k_eff²·ε² around pixel (x, y) with the folded weights, over every
    /// pixel the kernel reaches, or (`near`) over its 3×3 neighbourhood only.
    pub(crate) fn sum(&mut self, noise: Rows, (w, h): (usize, usize), (x, y): (usize, usize), near: bool) -> f64 {
        // The folds of the border coordinates are made once per frame size.
        self.prepare(w, h);
        let BorderFolds {
            k1,
            k2,
            r,
            x: fx,
            y: fy,
            tmp: (tx, ty),
            ..
        } = self;
        let fx = axis_weights(fx, k1, k2, *r, x, tx);
        let fy = axis_weights(fy, k1, k2, *r, y, ty);
        let keep = |s: usize, c: usize| !near || (s + 1 >= c && s <= c + 1);
        let mut acc = 0.0;
        for &(sy, b1, b2) in fy.iter().filter(|e| keep(e.0, y)) {
            let nrow = noise.row(sy);
            for &(sx, a1, a2) in fx.iter().filter(|e| keep(e.0, x)) {
                let kv = a1 * b1 - a2 * b2;
                acc += kv * kv * nrow[sx] as f64;
            }
        }
        acc
    }
}

/// The 1-D weights around `c`: folded (from `cache`) near an edge, else the
/// kernels themselves (what `fold` gives there: no tap leaves the axis).
pub(crate) fn axis_weights<'a>(
    cache: &'a [Folded],
    k1: &[f64],
    k2: &[f64],
    r: usize,
    c: usize,
    tmp: &'a mut Folded,
) -> &'a Folded {
    if !cache[c].is_empty() {
        return &cache[c];
    }
    tmp.clear();
    tmp.extend(k1.iter().zip(k2).enumerate().map(|(j, (&a, &b))| (c + j - r, a, b)));
    tmp
}

/// Folds the two centred 1-D kernels (radius `r`, zero-padded) onto the
/// reflected pixel indices around `c` on an axis of length `n`.
pub(crate) fn fold(k1: &[f64], k2: &[f64], r: usize, c: usize, n: usize, out: &mut Folded) {
    out.clear();
    for (j, (&a, &b)) in k1.iter().zip(k2).enumerate() {
        let s = reflect(c as isize + j as isize - r as isize, n);
        match out.iter_mut().find(|e| e.0 == s) {
            Some(e) => {
                e.1 += a;
                e.2 += b;
            }
            None => out.push((s, a, b)),
        }
    }
}
