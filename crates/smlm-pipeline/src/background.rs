//! The temporal background: each pixel's median over the frames within ±F
//! of a frame, a sliding window kept sorted per pixel, so that moving it by
//! one frame costs one removal and one insertion per pixel instead of a
//! median of 2F+1 values. Blinking emitters are on in few frames of the
//! window and fall outside the median; static structure (autofluorescence,
//! out-of-focus light) stays in it. The median is taken of the raw values
//! (ADU); eq. 3 is linear and increasing per pixel, so it commutes with it.

use std::collections::VecDeque;

use smlm_core::CameraRoi;

/// A window of consecutive raw frames and each pixel's sorted values.
#[derive(Debug)]
pub struct TemporalMedian {
    npx: usize,
    /// Largest window (2F + 1 frames).
    cap: usize,
    /// The window's frames (raw ADU), oldest first, with their indices.
    frames: VecDeque<(usize, Vec<f32>)>,
    /// Each pixel's window values, sorted (NaN as +∞), in `cap` slots per
    /// pixel of which the first `frames.len()` are used; the rest hold +∞.
    sorted: Vec<f32>,
    /// Frame buffers no longer in the window, for reuse.
    spare: Vec<Vec<f32>>,
}

impl TemporalMedian {
    /// A window of up to 2·`half` + 1 frames of `npx` pixels.
    pub fn new(npx: usize, half: usize) -> Self {
        let cap = 2 * half + 1;
        TemporalMedian {
            npx,
            cap,
            frames: VecDeque::with_capacity(cap),
            sorted: vec![f32::INFINITY; npx * cap],
            spare: Vec::new(),
        }
    }

    /// Frames in the window, as the index range [lo, hi).
    pub fn window(&self) -> Option<(usize, usize)> {
        Some((self.frames.front()?.0, self.frames.back()?.0 + 1))
    }

    /// The raw frame `index` if it is in the window.
    pub fn frame(&self, index: usize) -> Option<&[f32]> {
        let (lo, hi) = self.window()?;
        (lo..hi).contains(&index).then(|| self.frames[index - lo].1.as_slice())
    }

    /// Moves the window to frames [lo, hi) (at most 2F + 1 of them), reading
    /// the frames it lacks with `read(index, buf)`. A window that cannot
    /// slide forward into the new one (no overlap, or it starts later or
    /// ends later) is emptied first.
    pub fn move_to<E>(
        &mut self,
        lo: usize,
        hi: usize,
        mut read: impl FnMut(usize, &mut [f32]) -> Result<(), E>,
    ) -> Result<(), E> {
        debug_assert!(hi > lo && hi - lo <= self.cap);
        if self
            .window()
            .is_some_and(|(l, h)| h <= lo || l >= hi || l > lo || h > hi)
        {
            while !self.frames.is_empty() {
                self.pop_front();
            }
        }
        while self.window().is_some_and(|(l, _)| l < lo) {
            self.pop_front();
        }
        let mut next = self.window().map_or(lo, |(_, h)| h);
        while next < hi {
            let mut buf = self.spare.pop().unwrap_or_default();
            buf.resize(self.npx, 0.0);
            read(next, &mut buf)?;
            self.push_back(next, buf);
            next += 1;
        }
        Ok(())
    }

    fn push_back(&mut self, index: usize, frame: Vec<f32>) {
        let (n, cap) = (self.frames.len(), self.cap);
        for (p, &v) in frame.iter().enumerate() {
            let s = &mut self.sorted[p * cap..(p + 1) * cap];
            let v = key(v);
            // Slots past the window hold +∞, so counting over all of them
            // (branch-free, vectorized) gives the insertion point.
            let at = count_below(s, v);
            s.copy_within(at..n, at + 1);
            s[at] = v;
        }
        self.frames.push_back((index, frame));
    }

    fn pop_front(&mut self) {
        let Some((_, frame)) = self.frames.pop_front() else {
            return;
        };
        let (n, cap) = (self.frames.len() + 1, self.cap);
        for (p, &v) in frame.iter().enumerate() {
            let s = &mut self.sorted[p * cap..(p + 1) * cap];
            // The first slot equal to the value leaving.
            let at = count_below(s, key(v));
            s.copy_within(at + 1..n, at);
            s[n - 1] = f32::INFINITY;
        }
        self.spare.push(frame);
    }

    /// Each pixel's median over the window (ADU).
    pub fn median_into(&self, out: &mut [f32]) {
        let n = self.frames.len();
        if n == 0 {
            out.fill(f32::NAN);
            return;
        }
        for (p, o) in out.iter_mut().enumerate().take(self.npx) {
            let s = &self.sorted[p * self.cap..p * self.cap + n];
            *o = if n % 2 == 1 {
                s[n / 2]
            } else {
                0.5 * (s[n / 2 - 1] + s[n / 2])
            };
        }
    }

    /// Frames in the window.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The sort key of a raw value: NaN (a float movie's missing pixel) sorts
/// with +∞, above every value.
#[inline(always)]
fn key(v: f32) -> f32 {
    if v.is_nan() {
        f32::INFINITY
    } else {
        v
    }
}

/// How many of `s` are below `v` (no branch per element).
#[inline(always)]
fn count_below(s: &[f32], v: f32) -> usize {
    s.iter().map(|&x| (x < v) as usize).sum()
}

/// The background (e⁻/px, eq. 3 applied to the median `median_adu`) and the
/// variance of that estimate (e⁻²): the median of n values scatters with
/// (π/2)·ε²/n, ε² the pixel's noise (eq. 9). A non-finite median (a pixel
/// without data in most of the window) gives no background.
pub fn background_e(cam: &CameraRoi, median_adu: &[f32], n: usize, bg_e: &mut [f32], var_e2: &mut [f32]) {
    let k = std::f32::consts::FRAC_PI_2 / n.max(1) as f32;
    for i in 0..median_adu.len() {
        let b = cam.scale_e_per_adu[i] * (median_adu[i] - cam.offset_adu[i]);
        let b = if b.is_finite() { b } else { 0.0 };
        bg_e[i] = b;
        var_e2[i] = k * (cam.var_e2[i] + b.max(0.0) + 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sliding_medians_equal_sorted_windows() {
        // 5 pixels, 30 frames of pseudo-random values with ties and a NaN.
        let npx = 5;
        let frames: Vec<Vec<f32>> = (0..30u32)
            .map(|i| {
                (0..npx as u32)
                    .map(|p| {
                        if i == 7 && p == 2 {
                            f32::NAN
                        } else {
                            ((i * 7919 + p * 104_729) % 13) as f32
                        }
                    })
                    .collect()
            })
            .collect();
        let half = 3;
        let mut tm = TemporalMedian::new(npx, half);
        let mut got = vec![0.0f32; npx];
        // Forwards frame by frame, then a jump (the window is refilled).
        for i in (0usize..30).chain([5, 6, 29, 0]) {
            let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(30));
            tm.move_to(lo, hi, |k, buf: &mut [f32]| {
                buf.copy_from_slice(&frames[k]);
                Ok::<(), ()>(())
            })
            .unwrap();
            assert_eq!(tm.window(), Some((lo, hi)));
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(tm.frame(i).unwrap()), bits(&frames[i]));
            tm.median_into(&mut got);
            for p in 0..npx {
                let mut v: Vec<f32> = (lo..hi)
                    .map(|k| frames[k][p])
                    .map(|x| if x.is_nan() { f32::INFINITY } else { x })
                    .collect();
                v.sort_by(|a, b| a.total_cmp(b));
                let n = v.len();
                let want = if n % 2 == 1 {
                    v[n / 2]
                } else {
                    0.5 * (v[n / 2 - 1] + v[n / 2])
                };
                assert!(
                    want.to_bits() == got[p].to_bits() || (want.is_nan() && got[p].is_nan()),
                    // (a NaN counts as +∞: a window mostly without data has no finite median)
                    "frame {i} pixel {p}: {} vs {want}",
                    got[p]
                );
            }
        }
    }
}
