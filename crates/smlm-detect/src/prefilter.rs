//! Vectorized prefilters: cheap lower bounds on the DoG noise that let the
//! detector skip pixels that cannot pass the threshold (they only skip work).

use crate::*;

/// u₀, u₁ ≥ 0 with u(i)·u(j) ≤ k²(i,j) on the 3×3 centre of the squared DoG
/// kernel (`k2c`, row-major): u₀ = k(0), u₁ as large as the edge and corner
/// weights allow, less 10⁻⁵ so that f32 rounding cannot lift the bound above
/// the exact sum it stands for.
pub(crate) fn separable_lower_weights(k2c: &[f32; 9]) -> (f32, f32) {
    let centre = k2c[4] as f64;
    let edge = [k2c[1], k2c[3], k2c[5], k2c[7]]
        .into_iter()
        .fold(f32::INFINITY, f32::min) as f64;
    let corner = [k2c[0], k2c[2], k2c[6], k2c[8]]
        .into_iter()
        .fold(f32::INFINITY, f32::min) as f64;
    let u0 = centre.max(0.0).sqrt();
    let u1 = if u0 > 0.0 {
        (edge / u0).min(corner.max(0.0).sqrt())
    } else {
        0.0
    };
    let slack = 1.0 - 1e-5;
    ((u0 * slack) as f32, (u1.max(0.0) * slack) as f32)
}

/// Flags (1/0) the pixels of DoG row `y` worth a closer look: D > floor,
/// D > 0 and D² ≥ T²·k(0)²·ε²(p) (the centre tap alone is a lower bound of
/// the DoG variance: its weight only grows at a reflecting border). Used on
/// the frame's first and last rows and columns.
#[inline(always)]
pub(crate) fn weak_flag(v: f32, e: f32, kc0: f32, floor: f32, t2: f32) -> u8 {
    (v > floor && v > 0.0 && v * v >= t2 * kc0 * e) as u8
}

/// The vectorizable test of interior row y (0 < y < h − 1): flags the pixels
/// that are ≥ their 8 neighbours, above the floor, and whose D² reaches
/// T² times a separable lower bound of the 3×3 centre's share of Var D,
/// Σ u(i)u(j)·ε²(y+i, x+j) ≤ Σ k²(i,j)·ε². The bound is within a few per cent
/// of the full variance (k² is nearly separable near its centre), so almost
/// only true candidates are left for the scalar checks, which it never
/// pre-empts: every pixel it rejects, they would reject too.
#[allow(clippy::too_many_arguments)]
pub(crate) fn prefilter_interior(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw") {
            // SAFETY: the features are available (checked above).
            return unsafe { prefilter_interior_avx512(dog, noise, y, w, u, bound, sv, flags) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: as above.
            return unsafe { prefilter_interior_avx2(dog, noise, y, w, u, bound, sv, flags) };
        }
    }
    prefilter_interior_impl(dog, noise, y, w, u, bound, sv, flags)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,fma")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn prefilter_interior_avx512(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    use std::arch::x86_64::*;
    if w < 18 {
        return prefilter_interior_impl(dog, noise, y, w, u, bound, sv, flags);
    }
    let (u0, u1) = u;
    let (kc0, floor, t2) = bound;
    assert!(flags.len() >= w);
    let (a, c, b) = (dog.row(y - 1).as_ptr(), dog.row(y).as_ptr(), dog.row(y + 1).as_ptr());
    let (ea, ec, eb) = (
        noise.row(y - 1).as_ptr(),
        noise.row(y).as_ptr(),
        noise.row(y + 1).as_ptr(),
    );
    let f = flags.as_mut_ptr();
    // SAFETY (all loads and stores below): x − 1 ≥ 0 and x + 16 ≤ w − 1, so
    // every access stays within the w values of rows y − 1..=y + 1 and of flags.
    let (vfloor, vzero, vt2) = (_mm512_set1_ps(floor), _mm512_setzero_ps(), _mm512_set1_ps(t2));
    let (vu0, vu1) = (_mm512_set1_ps(u0), _mm512_set1_ps(u1));
    let (vu00, vu01) = (_mm512_set1_ps(u0 * u0), _mm512_set1_ps(u0 * u1));
    let ones = _mm_set1_epi8(1);
    // A cheap bound of the 16 pixels from x (1 ≤ x, x + 16 ≤ w − 1): the
    // centre and its 4 neighbours, u₀²·ε² + u₀u₁·Σ₄ε² (a part of the
    // separable bound). ~0.1 % of noise pixels pass it (the centre alone:
    // ~1.5 %), so most runs, and most groups of four, stop here.
    let weak = |x: usize| -> u16 {
        let v = _mm512_loadu_ps(c.add(x));
        let four = _mm512_add_ps(
            _mm512_add_ps(_mm512_loadu_ps(ec.add(x - 1)), _mm512_loadu_ps(ec.add(x + 1))),
            _mm512_add_ps(_mm512_loadu_ps(ea.add(x)), _mm512_loadu_ps(eb.add(x))),
        );
        let plus = _mm512_fmadd_ps(vu00, _mm512_loadu_ps(ec.add(x)), _mm512_mul_ps(vu01, four));
        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, vfloor)
            & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, vzero)
            & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(_mm512_mul_ps(v, v), _mm512_mul_ps(vt2, plus))
    };
    // The rest of the test for the pixels of run x that passed `weak`; stores the flags.
    let full = |x: usize, weak: u16| -> u16 {
        let mut m = 0u16;
        if weak != 0 {
            let v = _mm512_loadu_ps(c.add(x));
            let v2 = _mm512_mul_ps(v, v);
            // Separable 3×3 bound: vertical sums at x − 1, x, x + 1, then horizontal.
            let sv = |o: usize| {
                let s = _mm512_add_ps(_mm512_loadu_ps(ea.add(o)), _mm512_loadu_ps(eb.add(o)));
                _mm512_fmadd_ps(vu0, _mm512_loadu_ps(ec.add(o)), _mm512_mul_ps(vu1, s))
            };
            let (sl, sc, sr) = (sv(x - 1), sv(x), sv(x + 1));
            let lb = _mm512_fmadd_ps(vu0, sc, _mm512_mul_ps(vu1, _mm512_add_ps(sl, sr)));
            m = weak & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(v2, _mm512_mul_ps(vt2, lb));
            // ≥ all 8 neighbours: `!(u > v)` (NaN neighbours do not reject).
            for (row, dx) in [(a, 0), (a, 1), (a, 2), (c, 0), (c, 2), (b, 0), (b, 1), (b, 2)] {
                let nb = _mm512_loadu_ps(row.add(x - 1 + dx));
                m &= _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(nb, v);
            }
        }
        _mm_storeu_si128(f.add(x) as *mut __m128i, _mm_maskz_mov_epi8(m, ones));
        m
    };
    let mut any: u16 = 0;
    let mut x = 1;
    // Four runs at a time: four independent bound checks, one branch.
    while x + 64 < w {
        let ws = [weak(x), weak(x + 16), weak(x + 32), weak(x + 48)];
        if ws == [0; 4] {
            _mm512_storeu_si512(f.add(x) as *mut __m512i, _mm512_setzero_si512());
        } else {
            for (k, &wk) in ws.iter().enumerate() {
                any |= full(x + 16 * k, wk);
            }
        }
        x += 64;
    }
    while x + 16 < w {
        any |= full(x, weak(x));
        x += 16;
    }
    if x < w - 1 {
        // The last interior pixels: one more run, overlapping the previous
        // one (the same flags again), ending at w − 2.
        any |= full(w - 17, weak(w - 17));
    }
    let (ecr, cr) = (noise.row(y), dog.row(y));
    flags[0] = weak_flag(cr[0], ecr[0], kc0, floor, t2);
    flags[w - 1] = weak_flag(cr[w - 1], ecr[w - 1], kc0, floor, t2);
    any != 0 || (flags[0] | flags[w - 1]) != 0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn prefilter_interior_avx2(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    prefilter_interior_impl(dog, noise, y, w, u, bound, sv, flags)
}

/// `bound` = (k(0)², floor, T²); `u` = (u₀, u₁), the separable weights.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
// `!(u > v)` on purpose: the same NaN behaviour as `is_max3`.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub(crate) fn prefilter_interior_impl(
    dog: Rows,
    noise: Rows,
    y: usize,
    w: usize,
    u: (f32, f32),
    bound: (f32, f32, f32),
    sv: &mut [f32],
    flags: &mut [u8],
) -> bool {
    let (u0, u1) = u;
    let (kc0, floor, t2) = bound;
    let (ea, ec, eb) = (noise.row(y - 1), noise.row(y), noise.row(y + 1));
    let sv = &mut sv[..w];
    for (((s, &a), &c), &b) in sv.iter_mut().zip(ea).zip(ec).zip(eb) {
        *s = u1 * (a + b) + u0 * c;
    }
    let c = dog.row(y);
    flags[0] = weak_flag(c[0], ec[0], kc0, floor, t2);
    flags[w - 1] = weak_flag(c[w - 1], ec[w - 1], kc0, floor, t2);
    if w < 3 {
        return (flags[0] | flags[w - 1]) != 0;
    }
    let n = w - 2;
    let (a, b) = (dog.row(y - 1), dog.row(y + 1));
    let (a0, a1, a2) = (&a[..n], &a[1..n + 1], &a[2..n + 2]);
    let (b0, b1, b2) = (&b[..n], &b[1..n + 1], &b[2..n + 2]);
    let (c0, c1, c2) = (&c[..n], &c[1..n + 1], &c[2..n + 2]);
    let (s0, s1, s2) = (&sv[..n], &sv[1..n + 1], &sv[2..n + 2]);
    let mut any = flags[0] | flags[w - 1];
    let f = &mut flags[1..n + 1];
    for i in 0..n {
        let v = c1[i];
        let lb = u1 * (s0[i] + s2[i]) + u0 * s1[i];
        // `!(u > v)` as in is_max3 (NaN neighbours do not reject).
        let max3 = !(a0[i] > v)
            & !(a1[i] > v)
            & !(a2[i] > v)
            & !(c0[i] > v)
            & !(c2[i] > v)
            & !(b0[i] > v)
            & !(b1[i] > v)
            & !(b2[i] > v);
        let m = ((v > floor) & (v > 0.0) & (v * v >= t2 * lb) & max3) as u8;
        f[i] = m;
        any |= m;
    }
    any != 0
}
