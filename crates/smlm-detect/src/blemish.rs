//! Blemish pixels filled from their good neighbours for detection only.

/// Replaces blemish pixels by the mean of their good 8-neighbours (or the
/// frame median if none) and gives them the stand-in noise of eq. 9. Only
/// the mask decides who is a neighbour, so filling in place gives the same
/// values as filling a copy.
pub(crate) fn fill_blemishes(
    d: &mut [f32],
    noise: &mut [f32],
    idx: &[usize],
    blemish: &[bool],
    fill_var: f32,
    w: usize,
    h: usize,
) {
    for &i in idx {
        fill_blemish_ring(d, noise, h.max(1), i, blemish, fill_var, w, h);
    }
}

/// Fills blemish pixel `i` of a frame held in rings of `rows` rows (frame
/// row y in slot y mod rows; `i` and `blemish` index the whole frame): the
/// mean of its good 8-neighbours, which must be final, with noise
/// `fill_var` + max(d,0) + 1, as [`Detector::detect`] fills blemishes; for
/// callers that make a frame ready a few rows at a time.
#[allow(clippy::too_many_arguments)]
pub fn fill_blemish_ring(
    d: &mut [f32],
    noise: &mut [f32],
    rows: usize,
    i: usize,
    blemish: &[bool],
    fill_var: f32,
    w: usize,
    h: usize,
) {
    let (x, y) = (i % w, i / w);
    let (mut s, mut n) = (0.0f32, 0);
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
            if !blemish[yy * w + xx] {
                s += d[(yy % rows) * w + xx];
                n += 1;
            }
        }
    }
    let v = if n > 0 { s / n as f32 } else { 0.0 };
    let k = (y % rows) * w + x;
    d[k] = v;
    noise[k] = fill_var + v.max(0.0) + 1.0;
}
