//! The cubic-spline 3-D PSF (Babcock & Zhuang, Sci. Rep. 2017; Li et al.,
//! Nat. Methods 2018): an experimental PSF, sampled from beads at camera-pixel
//! spacing laterally and in steps of z, represented by the tensor-product
//! cubic B-spline that interpolates the samples. Any PSF shape a bead stack
//! shows (astigmatism with aberrations, a double helix, a tilted lobe) fits
//! without a parametric form.
//!
//! μ(r, c) = N·s(c + ½ − x, r + ½ − y, z) + b, parameters
//! [x (px), y (px), N (e⁻), b (e⁻/px), z (nm)] as [`crate::Astig3d`]'s, with
//! s(u, v, z) the spline: the fraction of the emitter's photons in a pixel
//! whose centre is (u, v) px from the emitter.
//!
//! Conventions ([`PsfVolume`], [`SplinePsf`]):
//! - Samples are pixel-integrated fractions at integer lateral offsets
//!   (i − (nx−1)/2, j − (ny−1)/2) px and at z = z0 + k·Δz; each plane of a
//!   calibration sums to 1, so N counts the photons within the volume's
//!   lateral extent. The spline is not renormalized: by the B-spline's
//!   partition of unity its sum over the pixels of an unbounded ROI is the
//!   same at every sub-pixel position (the plane's sum, less what the
//!   tails put beyond the zero rings: 10⁻⁶ where the edge samples are
//!   10⁻³ of the peak), and between planes it interpolates the planes' sums.
//! - Laterally the volume is treated as surrounded by zeros: two rings of
//!   zero samples are added around it and the spline's coefficients are 0
//!   beyond them, so it passes through 0 at 1 and 2 px beyond the outermost
//!   samples, fades to exactly 0 by 4 px beyond, and is C² everywhere.
//! - In z the spline is *natural* (zero second derivative at the first and
//!   last plane; no slope is imposed, so ∂μ/∂z stays informative up to the
//!   ends; its interpolation error is largest in the outer two intervals).
//!   z is evaluated within [z0, z0 + (nz−1)·Δz] only: beyond, the value and
//!   gradient are those at the nearer end (fits are clamped to the range by
//!   [`PsfModel::constrain`]).
//!
//! Accuracy: sampled at camera pixels, as Li et al. do, a spot of σ ≥ 1.2 px
//! is interpolated laterally to 0.3 % rms of its signal (worst pixel 0.6 %
//! of the peak; tests/it/spline.rs, an astigmatic PSF); 20 nm planes add
//! < 10⁻⁵ rms in z. Speed: one evaluation of value and Jacobian on an 11×11
//! ROI is a separable contraction of ~5 400 multiply-adds in 8-lane chunks;
//! a WLS fit from [`PsfModel::start`] costs 1.1–1.35× a [`crate::Gauss2d`]
//! fit with AVX-512, ≤ 1.6× on the AVX2 path (tests/it/spline.rs
//! `timing_against_gauss2d`).

use std::sync::Arc;

use crate::estimator::Estimator;
use crate::fastmath;
use crate::gauss2d::{on_bound, xyn_at_bound, MAX_SIDE, MIN_PHOTONS};
use crate::model::{NormalEq, PsfModel, Roi};

/// Rings of zero samples added around a volume's lateral extent.
const PAD: usize = 2;

/// Planes of the start's scan of the z range (evenly spread, ends
/// included; one SIMD lane each).
const Z_SCAN: usize = 16;

/// A sampled PSF, laid out [z][y][x] (x fastest). Sample (i, j, k) is the
/// pixel-integrated fraction of an emitter's photons that falls in a camera
/// pixel whose centre is (i − (nx−1)/2, j − (ny−1)/2) px from the emitter,
/// with the emitter at z = `z0_nm` + k·`z_step_nm`. The bead calibration
/// averages aligned beads into such a volume, each plane normalized to sum 1.
#[derive(Debug, Clone, PartialEq)]
pub struct PsfVolume {
    /// Lateral samples (odd: the emitter sits on the centre sample).
    pub nx: usize,
    pub ny: usize,
    /// Planes.
    pub nz: usize,
    /// z of plane 0 (nm).
    pub z0_nm: f64,
    /// z spacing of the planes (nm, > 0).
    pub z_step_nm: f64,
    /// nx·ny·nz samples, index (k·ny + j)·nx + i.
    pub data: Vec<f32>,
}

impl PsfVolume {
    /// Index of sample (i, j, k) in `data`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.ny + j) * self.nx + i
    }

    /// z (nm) of plane k.
    pub fn z_nm(&self, k: usize) -> f64 {
        self.z0_nm + k as f64 * self.z_step_nm
    }

    /// Checks what [`SplinePsf::from_volume`] needs: at least 4 samples per
    /// axis, odd nx and ny, nx·ny·nz finite samples, finite z0, positive step.
    pub fn validate(&self) -> Result<(), String> {
        let (nx, ny, nz) = (self.nx, self.ny, self.nz);
        if nx < 4 || ny < 4 || nz < 4 {
            return Err(format!("PSF volume {nx}×{ny}×{nz}: need at least 4 samples per axis"));
        }
        if nx % 2 == 0 || ny % 2 == 0 {
            return Err(format!("PSF volume {nx}×{ny}: nx and ny must be odd (centred emitter)"));
        }
        let n = nx.checked_mul(ny).and_then(|v| v.checked_mul(nz));
        if n != Some(self.data.len()) {
            return Err(format!(
                "PSF volume {nx}×{ny}×{nz} holds {} samples, expected nx·ny·nz",
                self.data.len()
            ));
        }
        if !(self.z_step_nm > 0.0) || !self.z_step_nm.is_finite() {
            return Err(format!("PSF volume z step {} nm: must be positive", self.z_step_nm));
        }
        if !self.z0_nm.is_finite() {
            return Err(format!("PSF volume z0 {} nm: must be finite", self.z0_nm));
        }
        if let Some(i) = self.data.iter().position(|v| !v.is_finite()) {
            return Err(format!("PSF volume sample {i} is {}", self.data[i]));
        }
        Ok(())
    }
}

/// The interpolating tensor-product cubic B-spline of a [`PsfVolume`]
/// (see the module doc for its boundaries). Immutable once built: wrap it
/// in an [`Arc`] and give it to as many [`Spline3d`] models (one per thread)
/// as needed.
#[derive(Debug, Clone)]
pub struct SplinePsf {
    nx: usize,
    ny: usize,
    nz: usize,
    /// Coefficient grid: (nx + 2·PAD) × (ny + 2·PAD) laterally, nz + 2
    /// planes (the natural boundary's c₋₁ and c_nz stored explicitly).
    gx: usize,
    gy: usize,
    z0_nm: f64,
    z_step_nm: f64,
    /// [plane][row][column], column fastest.
    coef: Vec<f64>,
    /// The start's scan: the lateral coefficients of the spline at the
    /// [`Z_SCAN`] planes (z contracted), [row][column] of lane vectors, in
    /// f32 (one AVX-512 vector; a start value needs no more).
    scan: Vec<[f32; Z_SCAN]>,
    /// (σx, σy) of each plane (px): Gaussian-weighted second moments of the
    /// samples (see [`SplinePsf::widths_px`]).
    widths: Vec<(f64, f64)>,
}

/// (σx, σy) (px) of plane k of a volume: see [`SplinePsf::widths_px`].
fn plane_widths(v: &PsfVolume, k: usize) -> (f64, f64) {
    let (hx, hy) = ((v.nx / 2) as f64, (v.ny / 2) as f64);
    let mut vals = Vec::with_capacity(v.nx * v.ny);
    for j in 0..v.ny {
        for i in 0..v.nx {
            vals.push((i as f64 - hx, j as f64 - hy, (v.data[v.index(i, j, k)] as f64).max(0.0)));
        }
    }
    let (mut sx, mut sy) = (1.5f64, 1.5f64);
    for _ in 0..50 {
        let (mut m0, mut mx, mut my) = (0.0, 0.0, 0.0);
        for &(i, j, val) in &vals {
            let g = val * (-(i * i) / (2.0 * sx * sx) - (j * j) / (2.0 * sy * sy)).exp();
            m0 += g;
            mx += g * i * i;
            my += g * j * j;
        }
        // A Gaussian of σ under a weight of width s has the weighted second
        // moment m = σ²s²/(σ² + s²), so σ² = m·s²/(s² − m).
        let solve = |m: f64, s: f64| {
            let m = (m / m0.max(1e-300)).max(1e-6);
            if m < 0.95 * s * s {
                (m * s * s / (s * s - m)).sqrt()
            } else {
                2.0 * s
            }
        };
        let (nx, ny) = (solve(mx, sx).clamp(0.3, 20.0), solve(my, sy).clamp(0.3, 20.0));
        let done = (nx - sx).abs() < 1e-4 && (ny - sy).abs() < 1e-4;
        (sx, sy) = (nx, ny);
        if done {
            break;
        }
    }
    (sx, sy)
}

/// The four cubic B-spline weights (and their derivatives) of coefficients
/// first..first+3 at a position first + 1 + t, t ∈ [0, 1).
#[derive(Debug, Clone, Copy)]
struct Taps {
    first: i64,
    w: [f64; 4],
    d: [f64; 4],
}

/// Weights of the uniform cubic B-spline at fraction t, and dw/dt.
#[inline(always)]
fn bspline(t: f64) -> ([f64; 4], [f64; 4]) {
    const S: f64 = 1.0 / 6.0;
    let (t2, u) = (t * t, 1.0 - t);
    let t3 = t2 * t;
    (
        [
            S * u * u * u,
            S * (3.0 * t3 - 6.0 * t2 + 4.0),
            S * (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0),
            S * t3,
        ],
        [
            -0.5 * u * u,
            0.5 * (3.0 * t2 - 4.0 * t),
            0.5 * (-3.0 * t2 + 2.0 * t + 1.0),
            0.5 * t2,
        ],
    )
}

impl Taps {
    /// Taps at grid coordinate `f` (any finite or NaN value: far values are
    /// clamped so that index arithmetic cannot overflow; NaN gives NaN weights).
    #[inline(always)]
    fn lateral(f: f64) -> Taps {
        let f = f.clamp(-1e9, 1e9);
        let m = f.floor();
        let (w, d) = bspline(f - m);
        Taps {
            first: m as i64 - 1,
            w,
            d,
        }
    }
}

/// Solves c[i−1] + 4c[i] + c[i+1] = rhs[i] for i in 0..n, with c = 0 beyond
/// both ends, in place (Thomas algorithm; the matrix is diagonally
/// dominant, so no pivoting). `cp`: n slots of workspace.
fn solve_141(rhs: &mut [f64], cp: &mut [f64]) {
    let n = rhs.len();
    if n == 0 {
        return;
    }
    cp[0] = 0.25;
    rhs[0] *= 0.25;
    for i in 1..n {
        let m = 1.0 / (4.0 - cp[i - 1]);
        cp[i] = m;
        rhs[i] = (rhs[i] - rhs[i - 1]) * m;
    }
    for i in (0..n - 1).rev() {
        rhs[i] -= cp[i] * rhs[i + 1];
    }
}

/// Lateral prefilter: the coefficients of samples s (zeros included) with
/// coefficients 0 beyond the ends: (c[i−1] + 4c[i] + c[i+1])/6 = s[i].
fn prefilter_zero_ends(v: &mut [f64], cp: &mut [f64]) {
    v.iter_mut().for_each(|x| *x *= 6.0);
    solve_141(v, cp);
}

/// Axial prefilter of the natural spline: `v` holds c₋₁, s₀ … s_{n−1}, c_n
/// (the two ends ignored on input); on output the coefficients c₋₁ … c_n
/// with c₋₁ − 2c₀ + c₁ = 0 and c_{n−2} − 2c_{n−1} + c_n = 0 (zero second
/// derivative at the ends), so c₀ = s₀ and c_{n−1} = s_{n−1}.
fn prefilter_natural(v: &mut [f64], cp: &mut [f64]) {
    let n = v.len() - 2;
    let (s0, s1) = (v[1], v[n]);
    {
        let inner = &mut v[2..n];
        inner.iter_mut().for_each(|x| *x *= 6.0);
        inner[0] -= s0;
        let m = inner.len();
        inner[m - 1] -= s1;
        solve_141(inner, cp);
    }
    v[0] = 2.0 * v[1] - v[2];
    v[n + 1] = 2.0 * v[n] - v[n - 1];
}

/// Lanes of the contraction's chunks (one AVX-512 vector of f64).
const LANES: usize = 8;

/// Length of the scratch rows: the w + 3 coefficient columns a row of a
/// w-wide ROI reads, in whole chunks from any start within them, plus the
/// x taps' reach past the last chunk.
const ROW: usize = MAX_SIDE + 2 * LANES;

/// A ring of the four z-contracted coefficient rows (value and ∂z) a pixel
/// row needs, and the y-contracted row (value, ∂y, ∂z) made from them.
#[derive(Debug, Clone)]
struct Rows {
    a: [[f64; ROW]; 4],
    az: [[f64; ROW]; 4],
    /// y-contracted: value, ∂/∂v, ∂/∂z, for two pixel rows in turn.
    b: [[[f64; ROW]; 3]; 2],
}

impl Rows {
    fn new() -> Self {
        Rows {
            a: [[0.0; ROW]; 4],
            az: [[0.0; ROW]; 4],
            b: [[[0.0; ROW]; 3]; 2],
        }
    }
}

/// a·b + c, fused where the CPU has FMA (`F`), else plain (where
/// `mul_add` would be a library call).
#[inline(always)]
fn ma<const F: bool>(a: f64, b: f64, c: f64) -> f64 {
    if F {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// [`ma`] in f32.
#[inline(always)]
fn maf<const F: bool>(a: f32, b: f32, c: f32) -> f32 {
    if F {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// Σ w[q]·x[q] over four taps.
#[inline(always)]
fn dot4<const F: bool>(w: &[f64; 4], x0: f64, x1: f64, x2: f64, x3: f64) -> f64 {
    ma::<F>(w[3], x3, ma::<F>(w[2], x2, ma::<F>(w[1], x1, w[0] * x0)))
}

impl SplinePsf {
    /// The interpolating spline of a volume: coefficients by the separable
    /// cubic B-spline prefilter (exact tridiagonal solves along x, y and z;
    /// see the module doc for the boundaries), so that the spline passes
    /// through every sample.
    pub fn from_volume(v: &PsfVolume) -> Result<SplinePsf, String> {
        v.validate()?;
        let (nx, ny, nz) = (v.nx, v.ny, v.nz);
        let (gx, gy, gz) = (nx + 2 * PAD, ny + 2 * PAD, nz + 2);
        let plane = gx * gy;
        let mut coef = vec![0.0f64; plane * gz];
        for k in 0..nz {
            for j in 0..ny {
                let dst = (k + 1) * plane + (j + PAD) * gx + PAD;
                let src = v.index(0, j, k);
                for i in 0..nx {
                    coef[dst + i] = v.data[src + i] as f64;
                }
            }
        }
        // One chunk of slack at the end: z_row reads whole chunks.
        coef.resize(plane * gz + LANES, 0.0);
        let mut cp = vec![0.0; gx.max(gy).max(gz)];
        let mut line = vec![0.0; gx.max(gy).max(gz)];
        // x: every row that holds samples (the zero rows stay zero).
        for k in 1..=nz {
            for j in PAD..PAD + ny {
                let row = &mut coef[k * plane + j * gx..][..gx];
                prefilter_zero_ends(row, &mut cp);
            }
        }
        // y: every column of the grid.
        for k in 1..=nz {
            for i in 0..gx {
                let base = k * plane + i;
                for j in 0..gy {
                    line[j] = coef[base + j * gx];
                }
                prefilter_zero_ends(&mut line[..gy], &mut cp);
                for j in 0..gy {
                    coef[base + j * gx] = line[j];
                }
            }
        }
        // z: natural ends, c₋₁ and c_nz into planes 0 and nz + 1.
        for p in 0..plane {
            for k in 0..gz {
                line[k] = coef[k * plane + p];
            }
            prefilter_natural(&mut line[..gz], &mut cp);
            for k in 0..gz {
                coef[k * plane + p] = line[k];
            }
        }
        let mut psf = SplinePsf {
            nx,
            ny,
            nz,
            gx,
            gy,
            z0_nm: v.z0_nm,
            z_step_nm: v.z_step_nm,
            coef,
            scan: vec![[0.0; Z_SCAN]; plane],
            widths: (0..nz).map(|k| plane_widths(v, k)).collect(),
        };
        for k in 0..Z_SCAN {
            let tz = psf.taps_z(psf.scan_z_nm(k));
            for p in 0..plane {
                let c = |q: usize| psf.coef[(tz.first as usize + q) * plane + p];
                psf.scan[p][k] = dot4::<false>(&tz.w, c(0), c(1), c(2), c(3)) as f32;
            }
        }
        Ok(psf)
    }

    /// The spot's widths σx, σy (px) at z (nm), linear between the planes:
    /// the Gaussian-weighted second moments of each plane's samples, the
    /// weight's width iterated to the measured one — a Gaussian's σ for a
    /// Gaussian, and the core's width for a real PSF, whose faint wings
    /// would swamp plain moments. (For ROI sizes and the table's σ column.)
    pub fn widths_px(&self, z_nm: f64) -> (f64, f64) {
        let (z0, z1) = self.z_range_nm();
        let t = (z_nm.clamp(z0, z1) - z0) / self.z_step_nm;
        let k = (t.floor().max(0.0) as usize).min(self.nz - 1);
        let k1 = (k + 1).min(self.nz - 1);
        let f = t - k as f64;
        let (a, b) = (self.widths[k], self.widths[k1]);
        (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
    }

    /// z (nm) of the start's scan plane k.
    fn scan_z_nm(&self, k: usize) -> f64 {
        let (z0, z1) = self.z_range_nm();
        z0 + (z1 - z0) * k as f64 / (Z_SCAN - 1) as f64
    }

    /// Samples per axis of the volume it was built from (nx, ny, nz).
    pub fn size(&self) -> (usize, usize, usize) {
        (self.nx, self.ny, self.nz)
    }

    /// z range it covers (nm): the first and last plane.
    pub fn z_range_nm(&self) -> (f64, f64) {
        (self.z0_nm, self.z0_nm + (self.nz - 1) as f64 * self.z_step_nm)
    }

    /// Spacing of its planes (nm).
    pub fn z_step_nm(&self) -> f64 {
        self.z_step_nm
    }

    /// Lateral offsets (px) beyond which the spline is exactly 0: it is
    /// non-zero only for |u| < (nx−1)/2 + 4, |v| < (ny−1)/2 + 4.
    pub fn support_half_width_px(&self) -> (f64, f64) {
        let h = |n: usize| (n - 1) as f64 / 2.0 + (PAD + 2) as f64;
        (h(self.nx), h(self.ny))
    }

    /// Grid coordinate of lateral offset u = 0 (the emitter) along x, y.
    #[inline(always)]
    fn centre(&self) -> (f64, f64) {
        (
            (self.nx - 1) as f64 / 2.0 + PAD as f64,
            (self.ny - 1) as f64 / 2.0 + PAD as f64,
        )
    }

    /// Taps in z at `z_nm` (clamped to the range), derivatives per nm;
    /// `first` is the stored plane of the first coefficient.
    #[inline(always)]
    fn taps_z(&self, z_nm: f64) -> Taps {
        let zi = ((z_nm - self.z0_nm) / self.z_step_nm).clamp(0.0, (self.nz - 1) as f64);
        // NaN casts to 0 (and gives NaN weights).
        let k = (zi.floor() as usize).min(self.nz - 2);
        let (w, d) = bspline(zi - k as f64);
        let s = 1.0 / self.z_step_nm;
        Taps {
            first: k as i64,
            w,
            d: d.map(|v| v * s),
        }
    }

    /// s(u, v, z): the fraction of the photons in a pixel whose centre is
    /// (u, v) px from the emitter, at z (nm).
    pub fn value(&self, u_px: f64, v_px: f64, z_nm: f64) -> f64 {
        self.value_and_gradient(u_px, v_px, z_nm).0
    }

    /// s(u, v, z) and its gradient (∂/∂u per px, ∂/∂v per px, ∂/∂z per nm),
    /// one point at a time (the model's evaluation shares the weights over a
    /// ROI instead).
    pub fn value_and_gradient(&self, u_px: f64, v_px: f64, z_nm: f64) -> (f64, [f64; 3]) {
        let (cx, cy) = self.centre();
        let (tx, ty, tz) = (Taps::lateral(u_px + cx), Taps::lateral(v_px + cy), self.taps_z(z_nm));
        let plane = self.gx * self.gy;
        let (mut s, mut g) = (0.0, [0.0; 3]);
        for c in 0..4 {
            let k = tz.first as usize + c;
            for b in 0..4 {
                let j = ty.first + b as i64;
                if j < 0 || j >= self.gy as i64 {
                    continue;
                }
                for a in 0..4 {
                    let i = tx.first + a as i64;
                    if i < 0 || i >= self.gx as i64 {
                        continue;
                    }
                    let q = self.coef[k * plane + j as usize * self.gx + i as usize];
                    let (wx, wy, wz) = (tx.w[a], ty.w[b], tz.w[c]);
                    s += wx * wy * wz * q;
                    g[0] += tx.d[a] * wy * wz * q;
                    g[1] += wx * ty.d[b] * wz * q;
                    g[2] += wx * wy * tz.d[c] * q;
                }
            }
        }
        (s, g)
    }

    /// One z-contracted coefficient row: `a[i]` = Σ_q wz[q]·C[plane q][row
    /// gj][column first + i] and its ∂z `az[i]` for i < n, 0 where the row
    /// or column lies outside the grid. Computed in whole 8-lane chunks
    /// (slots from n up to the next chunk hold finite filler).
    #[inline(always)]
    fn z_row<const F: bool>(&self, first: i64, n: usize, gj: i64, tz: &Taps, a: &mut [f64; ROW], az: &mut [f64; ROW]) {
        let (gx, gy) = (self.gx as i64, self.gy as i64);
        let lo = first.max(0);
        let hi = (first + n as i64).min(gx);
        let nr = n.next_multiple_of(LANES);
        if gj < 0 || gj >= gy || lo >= hi {
            a[..nr].fill(0.0);
            az[..nr].fill(0.0);
            return;
        }
        let (o0, o1) = ((lo - first) as usize, (hi - first) as usize);
        let len = (o1 - o0).next_multiple_of(LANES);
        let plane = self.gx * self.gy;
        let base = tz.first as usize * plane + gj as usize * self.gx + lo as usize;
        // (The coefficients carry a chunk of slack at their end.)
        let c = &self.coef[base..base + 3 * plane + len];
        let (w, d) = (&tz.w, &tz.d);
        for i0 in (0..len).step_by(LANES) {
            let p = |q: usize| -> &[f64; LANES] { c[q * plane + i0..][..LANES].try_into().unwrap() };
            let (p0, p1, p2, p3) = (p(0), p(1), p(2), p(3));
            let (mut out, mut outz) = ([0.0; LANES], [0.0; LANES]);
            for l in 0..LANES {
                let (q0, q1, q2, q3) = (p0[l], p1[l], p2[l], p3[l]);
                out[l] = dot4::<F>(w, q0, q1, q2, q3);
                outz[l] = dot4::<F>(d, q0, q1, q2, q3);
            }
            a[o0 + i0..o0 + i0 + LANES].copy_from_slice(&out);
            az[o0 + i0..o0 + i0 + LANES].copy_from_slice(&outz);
        }
        // After the chunks: they may have run past the grid's last column.
        a[..o0].fill(0.0);
        a[o1..nr].fill(0.0);
        az[..o0].fill(0.0);
        az[o1..nr].fill(0.0);
    }

    /// The separable contraction over a w×h ROI whose pixel (r, c) sits at
    /// grid coordinates (c + tx.first + 1 + t, r + ty.first + 1 + t): z
    /// first for the (w + 3)·(h + 3) coefficient columns the ROI reads (a
    /// ring of four rows), then y per pixel row, then x per pixel: s,
    /// ∂s/∂u, ∂s/∂v, ∂s/∂z of pixel i into `out[..][i]` (row-major; each
    /// row is written in whole chunks, so up to 7 slots past the ROI's last
    /// pixel get filler).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn contract<const F: bool>(
        &self,
        tx: &Taps,
        ty: &Taps,
        tz: &Taps,
        w: usize,
        h: usize,
        rows: &mut Rows,
        out: [&mut [f64]; 4],
    ) {
        assert!(w <= MAX_SIDE && h <= MAX_SIDE, "ROI {w}×{h} beyond {MAX_SIDE} px");
        let n = w + 3;
        let nr = n.next_multiple_of(LANES);
        for q in 0..3 {
            self.z_row::<F>(tx.first, n, ty.first + q as i64, tz, &mut rows.a[q], &mut rows.az[q]);
        }
        let [s, su, sv, sz] = out;
        let (wy, dy) = (&ty.w, &ty.d);
        // Row r's y contraction goes into b[r & 1] and its x contraction
        // follows one row later: by then the stores have left the store
        // buffer (the x taps read them unaligned, which cannot be forwarded).
        for r in 0..=h {
            if r < h {
                let q = (r + 3) & 3;
                self.z_row::<F>(
                    tx.first,
                    n,
                    ty.first + (r + 3) as i64,
                    tz,
                    &mut rows.a[q],
                    &mut rows.az[q],
                );
                // y: value, ∂v from the ring's values, ∂z from its ∂z.
                let (k0, k1, k2, k3) = (r & 3, (r + 1) & 3, (r + 2) & 3, (r + 3) & 3);
                let [b, bv, bz] = &mut rows.b[r & 1];
                for i0 in (0..nr).step_by(LANES) {
                    let ch = |v: &[f64; ROW]| -> [f64; LANES] { v[i0..i0 + LANES].try_into().unwrap() };
                    let (a0, a1, a2, a3) = (ch(&rows.a[k0]), ch(&rows.a[k1]), ch(&rows.a[k2]), ch(&rows.a[k3]));
                    let (z0, z1, z2, z3) = (ch(&rows.az[k0]), ch(&rows.az[k1]), ch(&rows.az[k2]), ch(&rows.az[k3]));
                    let (mut ob, mut ov, mut oz) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
                    for l in 0..LANES {
                        let (q0, q1, q2, q3) = (a0[l], a1[l], a2[l], a3[l]);
                        ob[l] = dot4::<F>(wy, q0, q1, q2, q3);
                        ov[l] = dot4::<F>(dy, q0, q1, q2, q3);
                        oz[l] = dot4::<F>(wy, z0[l], z1[l], z2[l], z3[l]);
                    }
                    b[i0..i0 + LANES].copy_from_slice(&ob);
                    bv[i0..i0 + LANES].copy_from_slice(&ov);
                    bz[i0..i0 + LANES].copy_from_slice(&oz);
                }
            }
            if r > 0 {
                let o = (r - 1) * w;
                x_row::<F>(
                    tx,
                    &rows.b[(r - 1) & 1],
                    w,
                    [&mut s[o..], &mut su[o..], &mut sv[o..], &mut sz[o..]],
                );
            }
        }
    }
}

/// The x contraction of one pixel row: s, ∂s/∂u, ∂s/∂v, ∂s/∂z of its w
/// pixels (in whole chunks) from the y-contracted rows `b` (value, ∂v, ∂z);
/// the four taps of pixel c are columns c … c + 3.
#[inline(always)]
fn x_row<const F: bool>(tx: &Taps, b: &[[f64; ROW]; 3], w: usize, out: [&mut [f64]; 4]) {
    let [s, su, sv, sz] = out;
    let (wx, dx) = (&tx.w, &tx.d);
    let [b, bv, bz] = b;
    for c0 in (0..w).step_by(LANES) {
        let ch = |v: &[f64; ROW], a: usize| -> [f64; LANES] { v[c0 + a..c0 + a + LANES].try_into().unwrap() };
        let (b0, b1, b2, b3) = (ch(b, 0), ch(b, 1), ch(b, 2), ch(b, 3));
        let (v0, v1, v2, v3) = (ch(bv, 0), ch(bv, 1), ch(bv, 2), ch(bv, 3));
        let (z0, z1, z2, z3) = (ch(bz, 0), ch(bz, 1), ch(bz, 2), ch(bz, 3));
        let (mut os, mut ou, mut ov, mut oz) = ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for l in 0..LANES {
            let (q0, q1, q2, q3) = (b0[l], b1[l], b2[l], b3[l]);
            os[l] = dot4::<F>(wx, q0, q1, q2, q3);
            ou[l] = dot4::<F>(dx, q0, q1, q2, q3);
            ov[l] = dot4::<F>(wx, v0[l], v1[l], v2[l], v3[l]);
            oz[l] = dot4::<F>(wx, z0[l], z1[l], z2[l], z3[l]);
        }
        s[c0..c0 + LANES].copy_from_slice(&os);
        su[c0..c0 + LANES].copy_from_slice(&ou);
        sv[c0..c0 + LANES].copy_from_slice(&ov);
        sz[c0..c0 + LANES].copy_from_slice(&oz);
    }
}

/// The model's per-evaluation workspace, sized once for ROIs up to
/// [`MAX_SIDE`]²: the contraction's rows and the spline's value and
/// derivatives per pixel (row-major).
#[derive(Debug, Clone)]
struct Scratch {
    rows: Rows,
    s: Vec<f64>,
    su: Vec<f64>,
    sv: Vec<f64>,
    sz: Vec<f64>,
}

/// The spline PSF model: μ(r, c) = N·s(c + ½ − x, r + ½ − y, z) + b, pixel
/// (r, c) covering [c, c+1) × [r, r+1) in ROI coordinates; parameters
/// [x (px), y (px), N (e⁻), b (e⁻/px), z (nm)]. z is bounded to the
/// spline's range. One evaluation computes the B-spline weights once (every
/// pixel shares the emitter's sub-pixel offset and z) and contracts the
/// coefficients separably — z, then y, then x — at ~(w+3)(h+3)·8 +
/// h(w+3)·12 + wh·16 multiply-adds for the value and all three
/// derivatives, instead of 4·64 per pixel.
#[derive(Clone)]
pub struct Spline3d {
    psf: Arc<SplinePsf>,
    scratch: Box<Scratch>,
}

impl std::fmt::Debug for Spline3d {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spline3d")
            .field("size", &self.psf.size())
            .field("z_range_nm", &self.psf.z_range_nm())
            .finish()
    }
}

/// Fixed-size lanes of the normal equations' sums.
const NSUM: usize = 22;
/// Indices into the sums: Σh·gₚ·g_q for g = (s_u, s_v, s, 1, s_z), then
/// Σr·gₚ, the cost and its log part.
const SUM_H: [[usize; 5]; 5] = [
    [0, 1, 2, 3, 4],
    [1, 5, 6, 7, 8],
    [2, 6, 9, 10, 11],
    [3, 7, 10, 12, 13],
    [4, 8, 11, 13, 14],
];
const R0: usize = 15;
const COST: usize = 20;
const LOG: usize = 21;

impl Spline3d {
    /// A model of the shared spline `psf`.
    pub fn new(psf: Arc<SplinePsf>) -> Self {
        // One chunk of slack: rows are written in whole chunks.
        let n = MAX_SIDE * MAX_SIDE + LANES;
        Spline3d {
            psf,
            scratch: Box::new(Scratch {
                rows: Rows::new(),
                s: vec![0.0; n],
                su: vec![0.0; n],
                sv: vec![0.0; n],
                sz: vec![0.0; n],
            }),
        }
    }

    /// A model of its own spline of `volume`.
    pub fn from_volume(volume: &PsfVolume) -> Result<Self, String> {
        Ok(Self::new(Arc::new(SplinePsf::from_volume(volume)?)))
    }

    /// The spline it evaluates.
    pub fn psf(&self) -> &Arc<SplinePsf> {
        &self.psf
    }

    /// Calibrated z range (nm): z is kept inside, and a fit that ends on
    /// its ends is at a bound.
    pub fn z_range_nm(&self) -> (f64, f64) {
        self.psf.z_range_nm()
    }

    /// Expected e⁻ in every pixel (row-major) for parameters `theta`.
    pub fn render(&mut self, theta: &[f64; 5], w: usize, h: usize, out: &mut [f64]) {
        self.eval(theta, w, h, |i, mu, _| out[i] = mu);
    }

    /// The taps of a w×h ROI's pixel grid for an emitter at (x, y) px.
    #[inline(always)]
    fn lateral_taps(psf: &SplinePsf, x: f64, y: f64) -> (Taps, Taps) {
        let (cx, cy) = psf.centre();
        (Taps::lateral(0.5 - x + cx), Taps::lateral(0.5 - y + cy))
    }

    /// The spline's value and derivatives (by u, v, z) at every pixel of a
    /// w×h ROI for an emitter at θ, into the scratch arrays.
    #[inline(always)]
    fn fill<const F: bool>(&mut self, t: &[f64; 5], w: usize, h: usize) {
        let psf = &*self.psf;
        let (tx, ty) = Self::lateral_taps(psf, t[0], t[1]);
        let tz = psf.taps_z(t[4]);
        let Scratch { rows, s, su, sv, sz } = &mut *self.scratch;
        psf.contract::<F>(&tx, &ty, &tz, w, h, rows, [s, su, sv, sz]);
    }

    #[inline(always)]
    fn eval_impl<V: FnMut(usize, f64, &[f64; 5]), const F: bool>(
        &mut self,
        t: &[f64; 5],
        w: usize,
        h: usize,
        mut visit: V,
    ) {
        self.fill::<F>(t, w, h);
        let (n, b) = (t[2], t[3]);
        let sc = &*self.scratch;
        let mut jac = [0.0; 5];
        jac[3] = 1.0;
        for i in 0..w * h {
            let s = sc.s[i];
            jac[0] = -n * sc.su[i];
            jac[1] = -n * sc.sv[i];
            jac[2] = s;
            jac[4] = n * sc.sz[i];
            visit(i, ma::<F>(n, s, b), &jac);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn eval_fma<V: FnMut(usize, f64, &[f64; 5])>(&mut self, t: &[f64; 5], w: usize, h: usize, visit: V) {
        self.eval_impl::<V, true>(t, w, h, visit);
    }

    /// The normal equations from the scratch arrays, `L` pixels at a time
    /// (the sums held per lane, so they vectorize), under estimator `E`.
    #[inline(always)]
    fn normal_equations_impl<E: Estimator, const F: bool, const L: usize>(
        &mut self,
        t: &[f64; 5],
        roi: &Roi,
    ) -> Option<NormalEq<5>> {
        let (w, h) = (roi.width, roi.height);
        self.fill::<F>(t, w, h);
        let (nph, b) = (t[2], t[3]);
        let n = w * h;
        let sc = &*self.scratch;
        let (d, wt, rn) = (&roi.data[..n], &roi.weight[..n], &roi.rn_var_e2[..n]);
        let mut acc = [[0.0f64; L]; NSUM];
        /// One chunk of `L` pixels; the first `len` are real (the rest, if
        /// `MASK`, contribute nothing).
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn chunk<E: Estimator, const F: bool, const L: usize, const MASK: bool>(
            acc: &mut [[f64; L]; NSUM],
            px: [&[f32; L]; 3],
            g: [&[f64; L]; 4],
            len: usize,
            nph: f64,
            b: f64,
        ) {
            let [d, wt, rn] = px;
            let [s, su, sv, sz] = g;
            for l in 0..L {
                let mu = ma::<F>(nph, s[l], b);
                let q = E::prepare(d[l] as f64, wt[l] as f64, rn[l] as f64);
                let (c, hh, rr, co, ar) = E::pixel_lane(q, mu);
                let (c, hh, rr, co, ar) = if !MASK || l < len {
                    (c, hh, rr, co, ar)
                } else {
                    (0.0, 0.0, 0.0, 0.0, 1.0)
                };
                acc[COST][l] += c;
                if E::SPLIT_LOG {
                    acc[LOG][l] = ma::<F>(co, fastmath::ln(ar), acc[LOG][l]);
                }
                let gv = [su[l], sv[l], s[l], 1.0, sz[l]];
                for p in 0..5 {
                    let hp = hh * gv[p];
                    acc[R0 + p][l] = ma::<F>(rr, gv[p], acc[R0 + p][l]);
                    for q in p..5 {
                        if p == 3 && q == 3 {
                            acc[SUM_H[3][3]][l] += hh;
                        } else if q == 3 {
                            acc[SUM_H[p][q]][l] += hp;
                        } else {
                            acc[SUM_H[p][q]][l] = ma::<F>(hp, gv[q], acc[SUM_H[p][q]][l]);
                        }
                    }
                }
            }
        }
        let full = n / L * L;
        for i0 in (0..full).step_by(L) {
            let a = |v: &[f32]| -> [f32; L] { v[i0..i0 + L].try_into().unwrap() };
            let g = |v: &[f64]| -> [f64; L] { v[i0..i0 + L].try_into().unwrap() };
            let (dd, ww, rr) = (a(d), a(wt), a(rn));
            let (s, su, sv, sz) = (g(&sc.s), g(&sc.su), g(&sc.sv), g(&sc.sz));
            chunk::<E, F, L, false>(&mut acc, [&dd, &ww, &rr], [&s, &su, &sv, &sz], L, nph, b);
        }
        if full < n {
            let len = n - full;
            let a = |v: &[f32], pad: f32| -> [f32; L] {
                let mut o = [pad; L];
                o[..len].copy_from_slice(&v[full..n]);
                o
            };
            let g = |v: &[f64]| -> [f64; L] {
                let mut o = [0.0; L];
                o[..len].copy_from_slice(&v[full..n]);
                o
            };
            let (dd, ww, rr) = (a(d, 0.0), a(wt, 0.0), a(rn, 1.0));
            let (s, su, sv, sz) = (g(&sc.s), g(&sc.su), g(&sc.sv), g(&sc.sz));
            chunk::<E, F, L, true>(&mut acc, [&dd, &ww, &rr], [&s, &su, &sv, &sz], len, nph, b);
        }
        let sum = |k: usize| acc[k].iter().sum::<f64>();
        let cost = sum(COST) + sum(LOG);
        if !cost.is_finite() {
            return None;
        }
        // J = (−N·s_u, −N·s_v, s, 1, N·s_z): scale the sums of g's products.
        let f = [-nph, -nph, 1.0, 1.0, nph];
        let mut am = [[0.0; 5]; 5];
        let mut g = [0.0; 5];
        for p in 0..5 {
            g[p] = f[p] * sum(R0 + p);
            for q in 0..5 {
                am[p][q] = f[p] * f[q] * sum(SUM_H[p][q]);
            }
        }
        Some((cost, am, g))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn normal_equations_avx512<E: Estimator>(&mut self, t: &[f64; 5], roi: &Roi) -> Option<NormalEq<5>> {
        self.normal_equations_impl::<E, true, 8>(t, roi)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn normal_equations_avx2<E: Estimator>(&mut self, t: &[f64; 5], roi: &Roi) -> Option<NormalEq<5>> {
        self.normal_equations_impl::<E, true, 4>(t, roi)
    }

    /// The start's scan: for each of the [`Z_SCAN`] planes over the range,
    /// the spot shape s at (x, y) with its photons fitted linearly over the
    /// background `b0`; the z whose shape leaves the least squared residual
    /// (refined by a parabola through it and its neighbours), and its
    /// photons. All planes at once, one per SIMD lane, from the stack of
    /// z-contracted coefficients: y, then x, then the sums Σ(d − b0)·s, Σs².
    #[inline(always)]
    fn scan_z<const F: bool>(&self, roi: &Roi, x: f64, y: f64, b0: f64) -> (f64, f64) {
        const Z: usize = Z_SCAN;
        let psf = &*self.psf;
        let (w, h) = (roi.width, roi.height);
        assert!(w <= MAX_SIDE && h <= MAX_SIDE, "ROI {w}×{h} beyond {MAX_SIDE} px");
        let (tx, ty) = Self::lateral_taps(psf, x, y);
        let n = w + 3;
        let (gx, gy) = (psf.gx as i64, psf.gy as i64);
        let lo = tx.first.clamp(0, gx);
        let hi = (tx.first + n as i64).clamp(lo, gx);
        let (o0, o1) = ((lo - tx.first) as usize, (hi - tx.first) as usize);
        // y-contracted row (f32); columns outside the grid stay 0. Rows
        // outside it are read clamped, with weight 0 (no branch per column).
        let mut brow = [[0.0f32; Z]; MAX_SIDE + 3];
        let (mut ds, mut ss) = ([0.0f64; Z], [0.0f64; Z]);
        let wx = tx.w.map(|v| v as f32);
        for r in 0..h {
            let gj = ty.first + r as i64;
            let mut wy = [0.0f32; 4];
            let mut rowp = [0usize; 4];
            for b in 0..4 {
                let j = gj + b as i64;
                let inside = j >= 0 && j < gy;
                wy[b] = if inside { ty.w[b] as f32 } else { 0.0 };
                rowp[b] = j.clamp(0, gy - 1) as usize * psf.gx;
            }
            for ii in o0..o1 {
                let gi = (tx.first + ii as i64) as usize;
                let v = |b: usize| &psf.scan[rowp[b] + gi];
                let (v0, v1, v2, v3) = (v(0), v(1), v(2), v(3));
                let mut acc = [0.0f32; Z];
                for k in 0..Z {
                    acc[k] = maf::<F>(
                        wy[3],
                        v3[k],
                        maf::<F>(wy[2], v2[k], maf::<F>(wy[1], v1[k], wy[0] * v0[k])),
                    );
                }
                brow[ii] = acc;
            }
            // A row's sums in f32 (≤ 64 terms), the rows' in f64.
            let (mut rds, mut rss) = ([0.0f32; Z], [0.0f32; Z]);
            let d = &roi.data[r * w..r * w + w];
            for c in 0..w {
                let dv = (d[c] as f64 - b0) as f32;
                let (q0, q1, q2, q3) = (&brow[c], &brow[c + 1], &brow[c + 2], &brow[c + 3]);
                for k in 0..Z {
                    let sv = maf::<F>(
                        wx[3],
                        q3[k],
                        maf::<F>(wx[2], q2[k], maf::<F>(wx[1], q1[k], wx[0] * q0[k])),
                    );
                    rds[k] = maf::<F>(dv, sv, rds[k]);
                    rss[k] = maf::<F>(sv, sv, rss[k]);
                }
            }
            for k in 0..Z {
                ds[k] += rds[k] as f64;
                ss[k] += rss[k] as f64;
            }
        }
        // Σ(d − b0 − n·s)² less the Σ(d − b0)² all planes share.
        let mut score = [0.0f64; Z];
        let mut photons = [0.0f64; Z];
        for k in 0..Z {
            photons[k] = (ds[k] / ss[k].max(1e-300)).max(MIN_PHOTONS);
            score[k] = photons[k] * (photons[k] * ss[k] - 2.0 * ds[k]);
        }
        let best = (0..Z).fold(0, |bi, k| if score[k] < score[bi] { k } else { bi });
        let mut z = psf.scan_z_nm(best);
        if best > 0 && best + 1 < Z {
            let (a, c, e) = (score[best - 1], score[best], score[best + 1]);
            let curv = a - 2.0 * c + e;
            if curv > 0.0 {
                let off = (0.5 * (a - e) / curv).clamp(-0.5, 0.5);
                z += off * (psf.scan_z_nm(1) - psf.scan_z_nm(0));
            }
        }
        (z, photons[best])
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn scan_z_avx512(&self, roi: &Roi, x: f64, y: f64, b0: f64) -> (f64, f64) {
        self.scan_z::<true>(roi, x, y, b0)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn scan_z_fma(&self, roi: &Roi, x: f64, y: f64, b0: f64) -> (f64, f64) {
        self.scan_z::<true>(roi, x, y, b0)
    }
}

/// Median of a ROI's border pixels (robust to the spot), as
/// [`crate::Gauss2d`]'s start takes the background.
fn border_median(roi: &Roi) -> f64 {
    let (w, h, d) = (roi.width, roi.height, roi.data);
    let mut edge = [0.0f32; 4 * MAX_SIDE];
    let mut n = 0;
    let mut put = |v: f32| {
        edge[n] = v;
        n += 1;
    };
    if h > 0 {
        d[..w].iter().for_each(|&v| put(v));
    }
    if h > 1 {
        d[(h - 1) * w..h * w].iter().for_each(|&v| put(v));
    }
    for r in 1..h.saturating_sub(1) {
        put(d[r * w]);
        if w > 1 {
            put(d[r * w + w - 1]);
        }
    }
    let e = &mut edge[..n];
    if n > 0 {
        *e.select_nth_unstable_by(n / 2, |a, b| a.total_cmp(b)).1 as f64
    } else {
        0.0
    }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn has_fma() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

impl PsfModel<5> for Spline3d {
    const NAMES: [&'static str; 5] = ["x [px]", "y [px]", "photons [e-]", "background [e-/px]", "z [nm]"];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    /// Background as [`crate::Gauss2d::start`] (median of the border); then
    /// z from a scan of 16 planes over the calibrated range: the one whose
    /// spot shape at (x, y), photons fitted linearly, leaves the least
    /// squared residual, refined by a parabola through its neighbours'
    /// residuals; the photons of that plane's fit.
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 5] {
        let b0 = border_median(roi);
        #[cfg(target_arch = "x86_64")]
        let (z, n) = if std::is_x86_feature_detected!("avx512f") && has_fma() {
            // SAFETY: the CPU supports AVX-512F, AVX2 and FMA (checked just above).
            unsafe { self.scan_z_avx512(roi, x_px, y_px, b0) }
        } else if has_fma() {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            unsafe { self.scan_z_fma(roi, x_px, y_px, b0) }
        } else {
            self.scan_z::<false>(roi, x_px, y_px, b0)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let (z, n) = self.scan_z::<false>(roi, x_px, y_px, b0);
        [x_px, y_px, n, b0, z]
    }

    fn constrain(&self, t: &mut [f64; 5], roi: &Roi) {
        let (w, h) = (roi.width as f64, roi.height as f64);
        let (z0, z1) = self.psf.z_range_nm();
        t[0] = t[0].clamp(-1.0, w + 1.0);
        t[1] = t[1].clamp(-1.0, h + 1.0);
        t[2] = t[2].max(MIN_PHOTONS);
        t[3] = t[3].max(0.0);
        t[4] = t[4].clamp(z0, z1);
    }

    /// z at either end of the calibrated range, photons at their floor, or
    /// the position on its clamp (as [`crate::Astig3d`]).
    fn at_bound(&self, t: &[f64; 5], w: usize, h: usize) -> bool {
        let (z0, z1) = self.psf.z_range_nm();
        on_bound(t[4], z0) || on_bound(t[4], z1) || xyn_at_bound(t[0], t[1], t[2], w, h)
    }

    #[inline]
    fn eval<V: FnMut(usize, f64, &[f64; 5])>(&mut self, t: &[f64; 5], w: usize, h: usize, visit: V) {
        #[cfg(target_arch = "x86_64")]
        {
            if has_fma() {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { self.eval_fma(t, w, h, visit) };
            }
        }
        self.eval_impl::<V, false>(t, w, h, visit)
    }

    /// The same sums as the generic normal equations, from the separable
    /// contraction's per-pixel (s, ∂s) and accumulated in SIMD lanes.
    #[inline]
    fn normal_equations<E: Estimator>(&mut self, t: &[f64; 5], roi: &Roi) -> Option<NormalEq<5>> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") && has_fma() {
                // SAFETY: the CPU supports AVX-512F, AVX2 and FMA (checked just above).
                return unsafe { self.normal_equations_avx512::<E>(t, roi) };
            }
            if has_fma() {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { self.normal_equations_avx2::<E>(t, roi) };
            }
        }
        self.normal_equations_impl::<E, false, 2>(t, roi)
    }
}

/// The batch's per-lane workspace: each lane's contraction rows and its
/// spline values and derivatives per pixel (row-major).
#[derive(Debug, Clone)]
pub struct SplineLanes {
    w: usize,
    lanes: Vec<Scratch>,
}

/// Batched spline fits ([`crate::FitBatch`]) through the generic lane path:
/// each lane's spline is contracted as in the single fit (its taps are its
/// own), and the normal equations are accumulated across the lanes. The
/// results equal the single fit's to rounding (the sums are added in
/// another order). The localizer fits the spline one by one
/// ([`crate::LaneModel::BATCH_PAYS`]).
impl crate::batch::LaneModel<5> for Spline3d {
    /// A single spline fit is already vectorized over the pixels (the
    /// contraction in 8-lane chunks, its own SIMD normal equations); the
    /// batch contracts each lane's spline the same way and only adds the
    /// lane sums: 7.7 µs a batched WLS fit against 6.4 µs one by one
    /// (11×11, 1000 photons; `cargo bench -p smlm-fit`).
    const BATCH_PAYS: bool = false;

    type LaneScratch = SplineLanes;

    fn lane_scratch(w: usize, h: usize) -> SplineLanes {
        assert!(w <= MAX_SIDE && h <= MAX_SIDE, "ROI {w}×{h} beyond {MAX_SIDE} px");
        // Rows are written in whole chunks: one chunk of slack.
        let n = w * h + LANES;
        let one = Scratch {
            rows: Rows::new(),
            s: vec![0.0; n],
            su: vec![0.0; n],
            sv: vec![0.0; n],
            sz: vec![0.0; n],
        };
        SplineLanes {
            w,
            lanes: vec![one; crate::batch::LANES],
        }
    }

    #[inline(always)]
    fn lane_begin(&self, sc: &mut SplineLanes, th: &[crate::batch::Lanes; 5], w: usize, h: usize) {
        let psf = &*self.psf;
        for (l, lane) in sc.lanes.iter_mut().enumerate() {
            let (tx, ty) = Self::lateral_taps(psf, th[0][l], th[1][l]);
            let tz = psf.taps_z(th[4][l]);
            let Scratch { rows, s, su, sv, sz } = lane;
            // The batch runs on FMA hardware (FitBatch::available).
            psf.contract::<true>(&tx, &ty, &tz, w, h, rows, [s, su, sv, sz]);
        }
    }

    #[inline(always)]
    fn lane_row(
        &self,
        sc: &SplineLanes,
        th: &[crate::batch::Lanes; 5],
        r: usize,
        mu: &mut [crate::batch::Lanes],
        jac: &mut [[crate::batch::Lanes; 5]],
    ) {
        let w = sc.w;
        let (n, b) = (&th[2], &th[3]);
        for c in 0..w.min(mu.len()) {
            let i = r * w + c;
            for (l, lane) in sc.lanes.iter().enumerate() {
                let s = lane.s[i];
                mu[c][l] = ma::<true>(n[l], s, b[l]);
                jac[c][0][l] = -n[l] * lane.su[i];
                jac[c][1][l] = -n[l] * lane.sv[i];
                jac[c][2][l] = s;
                jac[c][3][l] = 1.0;
                jac[c][4][l] = n[l] * lane.sz[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::astig::Astig3d;
    use crate::estimator::{Mle, Wls};
    use crate::lm::FisherWeights;
    use crate::model::normal_equations_generic;
    use crate::DefocusCurve;

    /// A deterministic uniform in [0, 1) (xorshift64*).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545F4914F6CDD1D) >> 11) as f64) / (1u64 << 53) as f64
        }
    }

    /// An astigmatic PSF sampled n×n px over `range` (nm) in `step` nm
    /// planes, each plane normalized to sum 1.
    fn astig_volume(n: usize, step: f64, range: (f64, f64)) -> PsfVolume {
        let c = |c_nm| DefocusCurve {
            sigma0_px: 1.2,
            c_nm,
            d_nm: 400.0,
            a: 0.05,
            b: 0.02,
        };
        let mut m = Astig3d::exact(c(-200.0), c(200.0), range);
        let nz = ((range.1 - range.0) / step).round() as usize + 1;
        let mut data = Vec::new();
        let mut plane = vec![0.0; n * n];
        for k in 0..nz {
            let z = range.0 + k as f64 * step;
            m.render(&[n as f64 / 2.0, n as f64 / 2.0, 1.0, 0.0, z], n, n, &mut plane);
            let sum: f64 = plane.iter().sum();
            data.extend(plane.iter().map(|&v| (v / sum) as f32));
        }
        PsfVolume {
            nx: n,
            ny: n,
            nz,
            z0_nm: range.0,
            z_step_nm: step,
            data,
        }
    }

    /// Random samples in [0, 1): any data, edges far from 0.
    fn random_volume(nx: usize, ny: usize, nz: usize, seed: u64) -> PsfVolume {
        let mut rng = Rng(seed);
        PsfVolume {
            nx,
            ny,
            nz,
            z0_nm: -130.0,
            z_step_nm: 35.0,
            data: (0..nx * ny * nz).map(|_| rng.next() as f32).collect(),
        }
    }

    #[test]
    fn knots_reproduce_the_samples_and_the_tails_go_to_zero() {
        let v = random_volume(9, 7, 6, 3);
        let psf = SplinePsf::from_volume(&v).unwrap();
        let (cx, cy) = (4.0, 3.0);
        let mut worst = 0.0f64;
        for k in 0..v.nz {
            for j in 0..v.ny {
                for i in 0..v.nx {
                    let s = psf.value(i as f64 - cx, j as f64 - cy, v.z_nm(k));
                    let d = v.data[v.index(i, j, k)] as f64;
                    worst = worst.max((s - d).abs() / d.abs().max(1e-3));
                }
            }
        }
        assert!(worst <= 1e-5, "knots: worst relative error {worst}");
        // The zero rings 1 and 2 px beyond the edge, in x and in y, at a
        // plane and between planes; exactly 0 from 4 px beyond.
        for z in [v.z_nm(2), v.z_nm(2) + 11.0] {
            for j in 0..v.ny {
                for off in [1.0, 2.0] {
                    for u in [-cx - off, cx + off] {
                        let s = psf.value(u, j as f64 - cy, z);
                        let knot = z == v.z_nm(2);
                        assert!(!knot || s.abs() < 1e-12, "ring at u {u}: {s}");
                    }
                }
                for u in [-cx - 4.0, cx + 4.0, -cx - 7.3, cx + 50.0] {
                    assert_eq!(psf.value(u, j as f64 - cy, z), 0.0);
                    assert_eq!(psf.value(j as f64 - cy, u, z), 0.0);
                }
            }
        }
        assert_eq!(psf.support_half_width_px(), (8.0, 7.0));
        // Between knots, the tail (edge samples up to 1) stays small.
        let tail = (0..50)
            .map(|q| psf.value(cx + 1.0 + 0.06 * q as f64, 0.3, -60.0).abs())
            .fold(0.0, f64::max);
        assert!(tail < 0.3, "tail {tail}");
    }

    #[test]
    fn z_ends_are_natural_and_z_outside_the_range_takes_the_end() {
        let psf = SplinePsf::from_volume(&random_volume(5, 5, 7, 4)).unwrap();
        let (z0, z1) = psf.z_range_nm();
        assert_eq!((z0, z1), (-130.0, -130.0 + 6.0 * 35.0));
        let h = 1e-2;
        let d2 = |z: f64, sgn: f64| {
            let f = |k: f64| psf.value(0.3, -0.6, z + sgn * k * h);
            (f(2.0) - 2.0 * f(1.0) + f(0.0)) / (h * h)
        };
        // Interior curvature for scale: the second difference across a plane.
        let interior = (0..5)
            .map(|k| d2(z0 + 35.0 * (k as f64 + 1.0), 1.0).abs())
            .fold(0.0, f64::max);
        for (z, sgn) in [(z0, 1.0), (z1, -1.0)] {
            assert!(
                d2(z, sgn).abs() < 1e-3 * interior + 1e-9,
                "s'' at {z}: {} vs {interior}",
                d2(z, sgn)
            );
        }
        assert_eq!(
            psf.value_and_gradient(0.3, 0.2, z0 - 50.0),
            psf.value_and_gradient(0.3, 0.2, z0)
        );
        assert_eq!(
            psf.value_and_gradient(0.3, 0.2, z1 + 1e6),
            psf.value_and_gradient(0.3, 0.2, z1)
        );
    }

    #[test]
    fn the_model_sums_to_the_photons_anywhere() {
        // Planes normalized to 1 with tails near 0 at the edge: the spline
        // of each plane sums to 1 at every sub-pixel position and z, less
        // what its tails put beyond the zero rings (here ≤ 1.3·10⁻⁶, where
        // the widest spot's edge samples are ~10⁻³ of its peak).
        let psf = Arc::new(SplinePsf::from_volume(&astig_volume(21, 50.0, (-500.0, 500.0))).unwrap());
        let mut m = Spline3d::new(psf);
        let (w, h) = (40, 40);
        let mut mu = vec![0.0; w * h];
        let mut rng = Rng(5);
        for _ in 0..20 {
            let t = [
                19.0 + 2.0 * rng.next(),
                19.0 + 2.0 * rng.next(),
                1000.0,
                0.0,
                -500.0 + 1000.0 * rng.next(),
            ];
            m.render(&t, w, h, &mut mu);
            let s: f64 = mu.iter().sum();
            assert!((s - 1000.0).abs() < 1e-2, "{t:?}: {s}");
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let psf = Arc::new(SplinePsf::from_volume(&astig_volume(15, 50.0, (-500.0, 500.0))).unwrap());
        let mut m = Spline3d::new(psf.clone());
        let (w, h) = (11, 9);
        // Sub-pixel offsets on and off the lateral knots, z on a plane, between
        // planes, at and near the range ends.
        for t in [
            [5.2, 4.1, 1500.0, 12.0, -250.0],
            [4.5, 4.5, 800.0, 3.0, 130.0],
            [6.93, 3.02, 3000.0, 0.0, -487.0],
            [5.0, 5.0, 1000.0, 10.0, 499.0],
            [0.3, 8.7, 2000.0, 5.0, 17.5],
        ] {
            let mut jac = vec![[0.0; 5]; w * h];
            let mut mu = vec![0.0; w * h];
            m.eval(&t, w, h, |i, v, j| {
                jac[i] = *j;
                mu[i] = v;
            });
            for p in 0..5 {
                let step = [1e-5, 1e-5, 1e-3, 1e-3, 1e-3][p];
                let (mut tp, mut tm) = (t, t);
                tp[p] += step;
                tm[p] -= step;
                let (mut up, mut dn) = (vec![0.0; w * h], vec![0.0; w * h]);
                m.render(&tp, w, h, &mut up);
                m.render(&tm, w, h, &mut dn);
                let scale = jac.iter().map(|j| j[p].abs()).fold(0.0, f64::max);
                for i in 0..w * h {
                    let fd = (up[i] - dn[i]) / (2.0 * step);
                    assert!(
                        (jac[i][p] - fd).abs() < 1e-6 * scale,
                        "θ {t:?} param {p} pixel {i}: {} vs {fd}",
                        jac[i][p]
                    );
                }
            }
            // The ROI evaluation is the point evaluation at every pixel.
            for i in 0..w * h {
                let (r, c) = (i / w, i % w);
                let (s, g) = psf.value_and_gradient(c as f64 + 0.5 - t[0], r as f64 + 0.5 - t[1], t[4]);
                let want = [-t[2] * g[0], -t[2] * g[1], s, 1.0, t[2] * g[2]];
                assert!((mu[i] - (t[2] * s + t[3])).abs() < 1e-12 * t[2]);
                for p in 0..5 {
                    assert!(
                        (jac[i][p] - want[p]).abs() < 1e-12 * (1.0 + want[p].abs()),
                        "pixel {i} param {p}"
                    );
                }
            }
        }
    }

    /// A noisy ROI of the model at θ (Gaussian approximation to the noise).
    fn noisy(m: &mut Spline3d, t: &[f64; 5], w: usize, h: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = Rng(seed);
        let mut mu = vec![0.0; w * h];
        m.render(t, w, h, &mut mu);
        let rn: Vec<f32> = (0..w * h).map(|_| (1.0 + 5.0 * rng.next()) as f32).collect();
        let d: Vec<f32> = (0..w * h)
            .map(|i| {
                let g = (-2.0 * rng.next().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * rng.next()).cos();
                (mu[i] + (mu[i] + rn[i] as f64).sqrt() * g) as f32
            })
            .collect();
        let wt = (0..w * h).map(|i| 1.0 / (rn[i] + d[i].max(0.0) + 1.0)).collect();
        (d, wt, rn)
    }

    fn assert_same(a: &NormalEq<5>, b: &NormalEq<5>, what: &str) {
        let close = |x: f64, y: f64, s: f64| (x - y).abs() <= 1e-11 * s.max(1e-300);
        let sa = a.1.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        let sg = a.2.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(close(a.0, b.0, a.0.abs().max(1.0)), "{what}: cost {} vs {}", a.0, b.0);
        for p in 0..5 {
            assert!(close(a.2[p], b.2[p], sg), "{what}: g[{p}] {} vs {}", a.2[p], b.2[p]);
            for q in 0..5 {
                // Each entry against its own diagonal scale.
                let s = (a.1[p][p] * a.1[q][q]).sqrt().max(1e-12 * sa);
                assert!(
                    close(a.1[p][q], b.1[p][q], s),
                    "{what}: A[{p}][{q}] {} vs {}",
                    a.1[p][q],
                    b.1[p][q]
                );
            }
        }
    }

    #[test]
    fn normal_equations_equal_the_generic_sums_on_every_instruction_set_path() {
        // A small volume, so ROIs reach past the spline's support (clipped
        // rows and columns), and ROI widths that are not whole chunks.
        for (n, w, h, t) in [
            (15, 11, 11, [5.3, 5.6, 1200.0, 10.0, -120.0]),
            (7, 13, 5, [1.2, 2.7, 900.0, 4.0, 333.0]),
            (7, 3, 17, [-0.8, 16.5, 700.0, 2.0, -480.0]),
            (21, 64, 64, [40.1, 22.9, 5000.0, 20.0, 250.0]),
        ] {
            let psf = Arc::new(SplinePsf::from_volume(&astig_volume(n, 50.0, (-500.0, 500.0))).unwrap());
            let mut m = Spline3d::new(psf);
            let (d, wt, rn) = noisy(&mut m, &t, w, h, 11);
            let roi = Roi {
                width: w,
                height: h,
                data: &d,
                weight: &wt,
                rn_var_e2: &rn,
            };
            // Off the truth, so the residual sums are not ~0.
            let th = [t[0] + 0.13, t[1] - 0.07, t[2] * 0.9, t[3] + 1.0, t[4] + 23.0];
            fn paths<E: Estimator>(m: &mut Spline3d, roi: &Roi, th: &[f64; 5], what: &str) {
                let want = normal_equations_generic::<_, E, 5>(m, roi, th).unwrap();
                let got = m.normal_equations::<E>(th, roi).unwrap();
                assert_same(&want, &got, &format!("{what} dispatched"));
                let plain = m.normal_equations_impl::<E, false, 2>(th, roi).unwrap();
                assert_same(&want, &plain, &format!("{what} plain"));
                #[cfg(target_arch = "x86_64")]
                {
                    if has_fma() {
                        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                        let v = unsafe { m.normal_equations_avx2::<E>(th, roi) }.unwrap();
                        assert_same(&want, &v, &format!("{what} avx2"));
                    }
                }
            }
            paths::<Wls>(&mut m, &roi, &th, "wls");
            paths::<Mle>(&mut m, &roi, &th, "mle");
            paths::<FisherWeights>(&mut m, &roi, &th, "fisher");
        }
    }

    #[test]
    fn an_invalid_model_is_rejected() {
        let psf = Arc::new(SplinePsf::from_volume(&astig_volume(9, 100.0, (-500.0, 500.0))).unwrap());
        let mut m = Spline3d::new(psf);
        let (w, h) = (7, 7);
        let z = vec![0.0f32; w * h];
        let d = vec![5.0f32; w * h];
        let roi = Roi {
            width: w,
            height: h,
            data: &d,
            weight: &d,
            rn_var_e2: &z,
        };
        // μ < 0 (negative photons, no read noise): the MLE rejects it; NaN too.
        assert!(m.normal_equations::<Mle>(&[3.5, 3.5, -500.0, 0.0, 0.0], &roi).is_none());
        assert!(m
            .normal_equations::<Wls>(&[f64::NAN, 3.5, 500.0, 0.0, 0.0], &roi)
            .is_none());
        assert!(m
            .normal_equations::<Wls>(&[3.5, 3.5, 500.0, 0.0, f64::NAN], &roi)
            .is_none());
        assert!(m
            .normal_equations::<Wls>(&[1e300, -1e300, 500.0, 0.0, 0.0], &roi)
            .is_some());
    }

    #[test]
    fn start_finds_z_over_the_range() {
        let psf = Arc::new(SplinePsf::from_volume(&astig_volume(21, 25.0, (-600.0, 600.0))).unwrap());
        let mut m = Spline3d::new(psf);
        let (w, h) = (15, 15);
        for z in [-590.0, -400.0, -150.0, 0.0, 90.0, 150.0, 400.0, 570.0] {
            for (x, y) in [(7.5, 7.5), (7.1, 7.9)] {
                let mut mu = vec![0.0; w * h];
                m.render(&[x, y, 5000.0, 10.0, z], w, h, &mut mu);
                let d: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
                let z0 = vec![0.0f32; w * h];
                let roi = Roi {
                    width: w,
                    height: h,
                    data: &d,
                    weight: &z0,
                    rn_var_e2: &z0,
                };
                let s = m.start(&roi, 7.5, 7.5);
                assert!((s[4] - z).abs() < 50.0, "z {z} at ({x}, {y}): start {}", s[4]);
                assert!((s[3] - 10.0).abs() < 0.5, "background {}", s[3]);
                assert!((s[2] / 5000.0 - 1.0).abs() < 0.25, "photons {}", s[2]);
            }
        }
    }

    #[test]
    fn volumes_are_validated() {
        let ok = random_volume(5, 7, 4, 1);
        assert!(SplinePsf::from_volume(&ok).is_ok());
        let bad = |f: &dyn Fn(&mut PsfVolume)| {
            let mut v = ok.clone();
            f(&mut v);
            SplinePsf::from_volume(&v).unwrap_err()
        };
        assert!(bad(&|v| v.nz = 3).contains("at least 4"));
        assert!(bad(&|v| {
            v.nx = 6;
            v.data.resize(6 * 7 * 4, 0.0)
        })
        .contains("odd"));
        assert!(bad(&|v| {
            v.nx = 3;
            v.data.truncate(3 * 7 * 4)
        })
        .contains("at least 4"));
        assert!(bad(&|v| v.data.pop().map(|_| ()).unwrap()).contains("samples"));
        assert!(bad(&|v| v.data[17] = f32::NAN).contains("sample 17"));
        assert!(bad(&|v| v.z_step_nm = 0.0).contains("z step"));
        assert!(bad(&|v| v.z_step_nm = f64::INFINITY).contains("z step"));
        assert!(bad(&|v| v.z0_nm = f64::NAN).contains("z0"));
    }

    #[test]
    fn models_share_one_spline_across_threads() {
        fn send_sync<T: Send + Sync>() {}
        send_sync::<SplinePsf>();
        send_sync::<Spline3d>();
        let psf = Arc::new(SplinePsf::from_volume(&astig_volume(9, 100.0, (-300.0, 300.0))).unwrap());
        let m = Spline3d::new(psf.clone());
        let c = m.clone();
        assert!(Arc::ptr_eq(m.psf(), c.psf()) && Arc::ptr_eq(m.psf(), &psf));
        assert_eq!(m.z_range_nm(), (-300.0, 300.0));
    }
}
