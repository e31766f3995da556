//! Delaunay triangulation of points in the plane by sweep-hull (the
//! algorithm of Delaunator, V. Agafonkin, after Sinclair's S-hull, 2010):
//! points are inserted in order of distance from a seed triangle's
//! circumcentre, each joined to the convex hull edges it sees, and the new
//! triangles made Delaunay by edge flips. O(n log n) (the sort), about
//! 0.3–0.5 µs per point; the points are renumbered in insertion order so
//! that the growing hull touches memory that was used last.
//!
//! Plain f64 predicates: exactly collinear or cocircular inputs (grids)
//! may give a triangulation that is not strictly Delaunay, but always one;
//! the renderer jitters every point, so such inputs do not arise there.

/// "No edge / no point".
const NONE: u32 = u32::MAX;

/// A triangulation of `pts` (renumbered in insertion order).
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    /// For each point of `pts`, its index in the input.
    pub order: Vec<u32>,
    /// The input points in insertion order.
    pub pts: Vec<[f64; 2]>,
    /// Three indices into `pts` per triangle, counter-clockwise (y up).
    /// Points that duplicate another (closer than 2⁻⁴⁰ × the extent) are in
    /// no triangle; collinear inputs give none.
    pub triangles: Vec<u32>,
}

/// Twice the signed area of (a, b, c): > 0 if counter-clockwise.
#[inline]
fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether `p` lies inside the circumcircle of the counter-clockwise
/// triangle (a, b, c).
#[inline]
fn in_circle(a: [f64; 2], b: [f64; 2], c: [f64; 2], p: [f64; 2]) -> bool {
    let (dx, dy) = (a[0] - p[0], a[1] - p[1]);
    let (ex, ey) = (b[0] - p[0], b[1] - p[1]);
    let (fx, fy) = (c[0] - p[0], c[1] - p[1]);
    let (ap, bp, cp) = (dx * dx + dy * dy, ex * ex + ey * ey, fx * fx + fy * fy);
    dx * (ey * cp - bp * fy) - dy * (ex * cp - bp * fx) + ap * (ex * fy - ey * fx) > 0.0
}

/// Squared circumradius of (a, b, c); infinite if collinear.
fn circumradius2(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let (ex, ey) = (c[0] - a[0], c[1] - a[1]);
    let (bl, cl) = (dx * dx + dy * dy, ex * ex + ey * ey);
    let d = 0.5 / (dx * ey - dy * ex);
    let (x, y) = ((ey * bl - dy * cl) * d, (dx * cl - ex * bl) * d);
    let r = x * x + y * y;
    if r.is_finite() {
        r
    } else {
        f64::INFINITY
    }
}

fn circumcentre(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let (ex, ey) = (c[0] - a[0], c[1] - a[1]);
    let (bl, cl) = (dx * dx + dy * dy, ex * ex + ey * ey);
    let d = 0.5 / (dx * ey - dy * ex);
    [a[0] + (ey * bl - dy * cl) * d, a[1] + (dx * cl - ex * bl) * d]
}

/// A monotonic stand-in for the angle of (dx, dy), in [0, 1].
#[inline]
fn pseudo_angle(dx: f64, dy: f64) -> f64 {
    let p = dx / (dx.abs() + dy.abs());
    if dy > 0.0 {
        (3.0 - p) / 4.0
    } else {
        (1.0 + p) / 4.0
    }
}

/// Triangulates `input` (finite coordinates).
pub fn triangulate(input: &[[f64; 2]]) -> Mesh {
    let n = input.len();
    let identity = || Mesh {
        order: (0..n as u32).collect(),
        pts: input.to_vec(),
        triangles: Vec::new(),
    };
    if n < 3 || n >= NONE as usize {
        return identity();
    }
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for p in input {
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    let mid = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let argmin = |f: &dyn Fn(usize) -> f64| {
        let (mut best, mut at) = (f64::INFINITY, NONE as usize);
        for i in 0..n {
            let v = f(i);
            if v < best {
                (best, at) = (v, i);
            }
        }
        (at, best)
    };
    // The seed triangle: the point nearest the middle, its nearest
    // neighbour, and the point making the smallest circumcircle with them.
    let (i0, _) = argmin(&|i| d2(input[i], mid));
    let (i1, _) = argmin(&|i| {
        let d = d2(input[i], input[i0]);
        if i == i0 || d == 0.0 {
            f64::INFINITY
        } else {
            d
        }
    });
    if i1 == NONE as usize {
        return identity();
    }
    let (mut i2, r) = argmin(&|i| {
        if i == i0 || i == i1 {
            f64::INFINITY
        } else {
            circumradius2(input[i0], input[i1], input[i])
        }
    });
    if !r.is_finite() {
        return identity(); // all collinear
    }
    let mut i1 = i1;
    if cross(input[i0], input[i1], input[i2]) < 0.0 {
        std::mem::swap(&mut i1, &mut i2);
    }
    let c = circumcentre(input[i0], input[i1], input[i2]);

    // Insertion order: distance from the seed's circumcentre.
    let mut keyed: Vec<(f64, u32)> = input.iter().enumerate().map(|(i, &p)| (d2(p, c), i as u32)).collect();
    keyed.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let order: Vec<u32> = keyed.iter().map(|k| k.1).collect();
    drop(keyed);
    let pts: Vec<[f64; 2]> = order.iter().map(|&i| input[i as usize]).collect();
    let mut rank = [NONE; 3];
    for (k, &i) in order.iter().enumerate() {
        for (r, &s) in rank.iter_mut().zip(&[i0, i1, i2]) {
            if i as usize == s {
                *r = k as u32;
            }
        }
    }
    let triangles = {
        let mut t = Tri::new(&pts, c);
        t.run(rank);
        t.triangles
    };
    Mesh { order, pts, triangles }
}

/// The sweep's state: triangles with their half-edges, and the hull as a
/// doubly linked list of points with a hash by angle around the centre.
struct Tri<'a> {
    pts: &'a [[f64; 2]],
    centre: [f64; 2],
    /// Three point indices per triangle.
    triangles: Vec<u32>,
    /// For half-edge e (from triangles[e] to the next vertex of its
    /// triangle), the opposite half-edge, or NONE on the hull.
    halfedges: Vec<u32>,
    hull_prev: Vec<u32>,
    /// A point's next hull point (counter-clockwise); itself once removed.
    hull_next: Vec<u32>,
    /// The half-edge of the hull edge that starts at a hull point.
    hull_tri: Vec<u32>,
    hull_hash: Vec<u32>,
    hull_start: u32,
    stack: Vec<u32>,
}

impl<'a> Tri<'a> {
    fn new(pts: &'a [[f64; 2]], centre: [f64; 2]) -> Self {
        let n = pts.len();
        let max_tri = 2 * n;
        Tri {
            pts,
            centre,
            triangles: Vec::with_capacity(3 * max_tri),
            halfedges: Vec::with_capacity(3 * max_tri),
            hull_prev: vec![0; n],
            hull_next: vec![0; n],
            hull_tri: vec![0; n],
            hull_hash: vec![NONE; (n as f64).sqrt().ceil().max(1.0) as usize],
            hull_start: 0,
            stack: Vec::with_capacity(64),
        }
    }

    #[inline]
    fn p(&self, i: u32) -> [f64; 2] {
        self.pts[i as usize]
    }

    #[inline]
    fn hash_key(&self, p: [f64; 2]) -> usize {
        let m = self.hull_hash.len();
        ((pseudo_angle(p[0] - self.centre[0], p[1] - self.centre[1]) * m as f64).floor() as usize) % m
    }

    #[inline]
    fn link(&mut self, a: u32, b: u32) {
        self.halfedges[a as usize] = b;
        if b != NONE {
            self.halfedges[b as usize] = a;
        }
    }

    fn add_triangle(&mut self, i0: u32, i1: u32, i2: u32, a: u32, b: u32, c: u32) -> u32 {
        let t = self.triangles.len() as u32;
        self.triangles.extend_from_slice(&[i0, i1, i2]);
        self.halfedges.extend_from_slice(&[NONE; 3]);
        self.link(t, a);
        self.link(t + 1, b);
        self.link(t + 2, c);
        t
    }

    /// Whether `p` sees the hull edge a → b (lies right of it).
    #[inline]
    fn visible(&self, p: [f64; 2], a: u32, b: u32) -> bool {
        cross(self.p(a), self.p(b), p) < 0.0
    }

    fn run(&mut self, [i0, i1, i2]: [u32; 3]) {
        self.hull_next[i0 as usize] = i1;
        self.hull_next[i1 as usize] = i2;
        self.hull_next[i2 as usize] = i0;
        self.hull_prev[i0 as usize] = i2;
        self.hull_prev[i1 as usize] = i0;
        self.hull_prev[i2 as usize] = i1;
        self.hull_tri[i0 as usize] = 0;
        self.hull_tri[i1 as usize] = 1;
        self.hull_tri[i2 as usize] = 2;
        for i in [i0, i1, i2] {
            let k = self.hash_key(self.p(i));
            self.hull_hash[k] = i;
        }
        self.hull_start = i0;
        self.add_triangle(i0, i1, i2, NONE, NONE, NONE);
        // Closer than this to the point before: a duplicate, left out.
        let span = self
            .pts
            .iter()
            .fold(0.0f64, |m, p| m.max(p[0].abs()).max(p[1].abs()))
            .max(1e-300);
        let eps = span * 2f64.powi(-40);
        let mut prev = [f64::NAN; 2];
        for k in 0..self.pts.len() as u32 {
            let p = self.p(k);
            if (p[0] - prev[0]).abs() <= eps && (p[1] - prev[1]).abs() <= eps {
                continue;
            }
            prev = p;
            if k == i0 || k == i1 || k == i2 {
                continue;
            }
            // A visible hull edge: start from the hull point nearest in angle.
            let m = self.hull_hash.len();
            let key = self.hash_key(p);
            let mut start = 0;
            for j in 0..m {
                start = self.hull_hash[(key + j) % m];
                if start != NONE && start != self.hull_next[start as usize] {
                    break;
                }
            }
            start = self.hull_prev[start as usize];
            let mut e = start;
            loop {
                let q = self.hull_next[e as usize];
                if self.visible(p, e, q) {
                    break;
                }
                e = q;
                if e == start {
                    e = NONE;
                    break;
                }
            }
            if e == NONE {
                continue; // inside the hull by rounding: a near-duplicate
            }
            let t = self.add_triangle(e, k, self.hull_next[e as usize], NONE, NONE, self.hull_tri[e as usize]);
            self.hull_tri[k as usize] = self.legalize(t + 2);
            self.hull_tri[e as usize] = t;
            // Forward along the hull while its edges are visible.
            let mut nx = self.hull_next[e as usize];
            loop {
                let q = self.hull_next[nx as usize];
                if !self.visible(p, nx, q) {
                    break;
                }
                let t = self.add_triangle(nx, k, q, self.hull_tri[k as usize], NONE, self.hull_tri[nx as usize]);
                self.hull_tri[k as usize] = self.legalize(t + 2);
                self.hull_next[nx as usize] = nx;
                nx = q;
            }
            // Backward, if the first visible edge was the walk's start.
            if e == start {
                loop {
                    let q = self.hull_prev[e as usize];
                    if !self.visible(p, q, e) {
                        break;
                    }
                    let t = self.add_triangle(q, k, e, NONE, self.hull_tri[e as usize], self.hull_tri[q as usize]);
                    self.legalize(t + 2);
                    self.hull_tri[q as usize] = t;
                    self.hull_next[e as usize] = e;
                    e = q;
                }
            }
            self.hull_start = e;
            self.hull_prev[k as usize] = e;
            self.hull_next[e as usize] = k;
            self.hull_prev[nx as usize] = k;
            self.hull_next[k as usize] = nx;
            let (hk, he) = (self.hash_key(p), self.hash_key(self.p(e)));
            self.hull_hash[hk] = k;
            self.hull_hash[he] = e;
        }
    }

    /// Flips edges from half-edge `a` on until every one is Delaunay;
    /// returns the half-edge that ends up on the new point's hull side.
    fn legalize(&mut self, mut a: u32) -> u32 {
        let mut ar;
        self.stack.clear();
        loop {
            let b = self.halfedges[a as usize];
            let a0 = a - a % 3;
            ar = a0 + (a + 2) % 3;
            if b == NONE {
                match self.stack.pop() {
                    Some(x) => {
                        a = x;
                        continue;
                    }
                    None => break,
                }
            }
            let b0 = b - b % 3;
            let al = a0 + (a + 1) % 3;
            let bl = b0 + (b + 2) % 3;
            let tr = &self.triangles;
            let (p0, pr, pl, p1) = (tr[ar as usize], tr[a as usize], tr[al as usize], tr[bl as usize]);
            if in_circle(self.p(p0), self.p(pr), self.p(pl), self.p(p1)) {
                self.triangles[a as usize] = p1;
                self.triangles[b as usize] = p0;
                let hbl = self.halfedges[bl as usize];
                // The flipped edge was on the hull: repoint the hull to it.
                if hbl == NONE {
                    let mut e = self.hull_start;
                    loop {
                        if self.hull_tri[e as usize] == bl {
                            self.hull_tri[e as usize] = a;
                            break;
                        }
                        e = self.hull_prev[e as usize];
                        if e == self.hull_start {
                            break;
                        }
                    }
                }
                self.link(a, hbl);
                let har = self.halfedges[ar as usize];
                self.link(b, har);
                self.link(ar, bl);
                self.stack.push(b0 + (b + 1) % 3);
            } else {
                match self.stack.pop() {
                    Some(x) => a = x,
                    None => break,
                }
            }
        }
        ar
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(s: &mut u64) -> f64 {
        *s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*s >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Checks a mesh: counter-clockwise triangles, every point used once
    /// at least, 2n − 2 − h triangles (h hull points), no point inside any
    /// triangle's circumcircle (brute force), areas adding to the hull's.
    fn check(m: &Mesh) {
        let n = m.pts.len();
        let t = &m.triangles;
        assert_eq!(t.len() % 3, 0);
        let mut used = vec![false; n];
        let mut area = 0.0;
        for tri in t.chunks(3) {
            let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| m.pts[i as usize]);
            let s = cross(a, b, c);
            assert!(s > 0.0, "clockwise or flat: {tri:?} {s}");
            area += 0.5 * s;
            for &i in tri {
                used[i as usize] = true;
            }
            for (k, &p) in m.pts.iter().enumerate() {
                if !tri.contains(&(k as u32)) {
                    assert!(!in_circle(a, b, c, p), "point {k} in the circle of {tri:?}");
                }
            }
        }
        assert!(used.iter().all(|&u| u), "a point in no triangle");
        // Edges used once are the hull's.
        let mut edges = std::collections::HashMap::new();
        for tri in t.chunks(3) {
            for j in 0..3 {
                let (a, b) = (tri[j], tri[(j + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        assert!(edges.values().all(|&c| c <= 2));
        let hull: Vec<_> = edges.iter().filter(|e| *e.1 == 1).map(|e| *e.0).collect();
        assert_eq!(t.len() / 3, 2 * n - 2 - hull.len(), "Euler");
        // The hull's area by the shoelace formula over its edges, oriented
        // as they appear in the triangles.
        let mut hull_area = 0.0;
        for tri in t.chunks(3) {
            for j in 0..3 {
                let (a, b) = (tri[j], tri[(j + 1) % 3]);
                if edges[&(a.min(b), a.max(b))] == 1 {
                    let (p, q) = (m.pts[a as usize], m.pts[b as usize]);
                    hull_area += 0.5 * (p[0] * q[1] - q[0] * p[1]);
                }
            }
        }
        assert!(
            (area - hull_area).abs() < 1e-9 * area.abs().max(1.0),
            "{area} vs {hull_area}"
        );
    }

    #[test]
    fn random_sets_are_delaunay() {
        let mut s = 1u64;
        for n in [3, 4, 5, 10, 50, 300, 1500] {
            for _ in 0..5 {
                let pts: Vec<[f64; 2]> = (0..n).map(|_| [1e4 * lcg(&mut s) + 3e4, 1e4 * lcg(&mut s)]).collect();
                let m = triangulate(&pts);
                check(&m);
                for (k, &i) in m.order.iter().enumerate() {
                    assert_eq!(m.pts[k], pts[i as usize]);
                }
            }
        }
    }

    #[test]
    fn clusters_lines_and_duplicates() {
        let mut s = 9u64;
        // Tight clusters far apart: very different scales in one set.
        let mut pts = Vec::new();
        for c in 0..4 {
            for _ in 0..200 {
                pts.push([1e5 * c as f64 + lcg(&mut s), 5e4 * (c % 2) as f64 + lcg(&mut s)]);
            }
        }
        check(&triangulate(&pts));
        // Collinear: no triangles, no panic.
        let line: Vec<[f64; 2]> = (0..20).map(|i| [i as f64, 2.0 * i as f64]).collect();
        assert!(triangulate(&line).triangles.is_empty());
        assert!(triangulate(&[[0.0, 0.0], [1.0, 1.0]]).triangles.is_empty());
        // A duplicate is left out of the triangles, the rest are fine.
        let mut d: Vec<[f64; 2]> = (0..100).map(|_| [lcg(&mut s), lcg(&mut s)]).collect();
        d.push(d[17]);
        let m = triangulate(&d);
        let mut used = vec![false; d.len()];
        for &i in &m.triangles {
            used[i as usize] = true;
        }
        assert_eq!(used.iter().filter(|&&u| !u).count(), 1);
        // A jittered grid (the renderer's case).
        let g: Vec<[f64; 2]> = (0..900)
            .map(|i| {
                [
                    (i % 30) as f64 + 1e-3 * lcg(&mut s),
                    (i / 30) as f64 + 1e-3 * lcg(&mut s),
                ]
            })
            .collect();
        check(&triangulate(&g));
    }
}
