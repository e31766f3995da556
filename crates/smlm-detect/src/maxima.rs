//! Local maxima of the DoG response: 3×3, over the minimum-distance disc,
//! and the sub-pixel centroid of a maximum.

use crate::*;

/// True if `dog[y][x]` is ≥ its 8 neighbours (cheap first test).
#[inline(always)]
pub(crate) fn is_max3(dog: Rows, w: usize, h: usize, x: usize, y: usize) -> bool {
    let v = dog.at(y, x);
    let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for u in &dog.row(yy)[x0..=x1] {
            if *u > v {
                return false;
            }
        }
    }
    true
}

/// Half-widths of the minimum-distance disc of radius `r` px: row offset
/// |dy| ≤ r (index) reaches columns |dx| ≤ ⌊√(r² − dy²)⌋, i.e. the pixels
/// with dx² + dy² ≤ r². The 8 neighbours are always in reach (a candidate is
/// a peak, as [`is_max3`] requires first), which matters only for r ≤ 1.
pub(crate) fn disc_half_widths(r: usize) -> Vec<usize> {
    (0..=r.max(1))
        .map(|dy| {
            let left = (r * r).saturating_sub(dy * dy);
            // ⌊√left⌋, exact for any size (the f64 root is off by at most one).
            let mut hw = (left as f64).sqrt() as usize;
            while hw * hw > left {
                hw -= 1;
            }
            while (hw + 1) * (hw + 1) <= left {
                hw += 1;
            }
            if dy <= 1 {
                hw.max(1)
            } else {
                hw
            }
        })
        .collect()
}

/// True if `dog[y][x]` is the maximum of the disc `half` (row half-widths
/// by |dy|, from [`disc_half_widths`]) around it; ties go to the first pixel
/// in raster order.
#[inline]
pub(crate) fn is_window_max(dog: Rows, w: usize, h: usize, x: usize, y: usize, half: &[usize]) -> bool {
    let v = dog.at(y, x);
    let r = half.len() - 1;
    for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
        let hw = half[yy.abs_diff(y)];
        let x0 = x.saturating_sub(hw);
        for (xx, &u) in (x0..).zip(&dog.row(yy)[x0..=(x + hw).min(w - 1)]) {
            let before = (yy, xx) < (y, x);
            if u > v || (before && u == v) {
                return false;
            }
        }
    }
    true
}

/// Centroid of the positive DoG response in the 3×3 window (px, centres at +0.5).
pub(crate) fn centroid3(dog: Rows, w: usize, h: usize, x: usize, y: usize) -> (f64, f64) {
    let (mut s, mut sx, mut sy) = (0.0f64, 0.0, 0.0);
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        let x0 = x.saturating_sub(1);
        for (xx, &u) in (x0..).zip(&dog.row(yy)[x0..=(x + 1).min(w - 1)]) {
            let v = u.max(0.0) as f64;
            s += v;
            sx += v * xx as f64;
            sy += v * yy as f64;
        }
    }
    if s > 0.0 {
        (sx / s + 0.5, sy / s + 0.5)
    } else {
        (x as f64 + 0.5, y as f64 + 0.5)
    }
}
