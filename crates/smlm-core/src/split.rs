//! A split view: two spectral channels side by side on one sensor, and the
//! affine map between their pixel coordinates.
//!
//! Each channel has its own coordinates: pixel (r, c) of a channel covers
//! [c, c+1) × [r, r+1) px from the channel's top-left pixel. Channel 1 is
//! the left (or top) half, channel 2 the right (or bottom) half.

// `!(a > b)` comparisons deliberately catch NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// How the two channels share the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitLayout {
    /// Channel 1 the left half, channel 2 the right half.
    LeftRight,
    /// Channel 1 the top half, channel 2 the bottom half.
    TopBottom,
}

impl SplitLayout {
    pub fn name(self) -> &'static str {
        match self {
            SplitLayout::LeftRight => "left-right",
            SplitLayout::TopBottom => "top-bottom",
        }
    }

    /// From its [`SplitLayout::name`].
    pub fn parse(s: &str) -> Option<SplitLayout> {
        match s {
            "left-right" => Some(SplitLayout::LeftRight),
            "top-bottom" => Some(SplitLayout::TopBottom),
            _ => None,
        }
    }

    /// The two channels of a `w`×`h` px frame: each half of it (an odd
    /// frame's middle column or row belongs to neither).
    pub fn view(self, w: usize, h: usize) -> Result<SplitView, String> {
        let (cw, ch, o2) = match self {
            SplitLayout::LeftRight => (w / 2, h, (w - w / 2, 0)),
            SplitLayout::TopBottom => (w, h / 2, (0, h - h / 2)),
        };
        if cw < 8 || ch < 8 {
            return Err(format!(
                "a {w}×{h} px frame split {} gives channels of {cw}×{ch} px; at least 8×8 are needed",
                self.name()
            ));
        }
        Ok(SplitView {
            layout: self,
            width: cw,
            height: ch,
            origin: [(0, 0), o2],
        })
    }
}

/// The two channels of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitView {
    pub layout: SplitLayout,
    /// Size of each channel (px).
    pub width: usize,
    pub height: usize,
    /// Top-left pixel (column, row) of channel 1 and channel 2 in the frame.
    pub origin: [(usize, usize); 2],
}

impl SplitView {
    /// Copies channel `k` (0 or 1) of a row-major frame `frame_w` px wide into `out`.
    pub fn extract<T: Copy>(&self, k: usize, frame: &[T], frame_w: usize, out: &mut [T]) {
        let (c0, r0) = self.origin[k];
        for r in 0..self.height {
            let s = (r0 + r) * frame_w + c0;
            out[r * self.width..(r + 1) * self.width].copy_from_slice(&frame[s..s + self.width]);
        }
    }
}

/// An affine map p' = A·p + t between channel coordinates (px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    pub a: [[f64; 2]; 2],
    pub t: [f64; 2],
}

impl Affine {
    pub const IDENTITY: Affine = Affine {
        a: [[1.0, 0.0], [0.0, 1.0]],
        t: [0.0, 0.0],
    };

    /// A rotation by `angle_rad` and a scale about the origin, then a shift (px).
    pub fn similarity(scale: f64, angle_rad: f64, shift: [f64; 2]) -> Affine {
        let (s, c) = angle_rad.sin_cos();
        Affine {
            a: [[scale * c, -scale * s], [scale * s, scale * c]],
            t: shift,
        }
    }

    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let a = &self.a;
        (
            a[0][0] * x + a[0][1] * y + self.t[0],
            a[1][0] * x + a[1][1] * y + self.t[1],
        )
    }

    pub fn det(&self) -> f64 {
        self.a[0][0] * self.a[1][1] - self.a[0][1] * self.a[1][0]
    }

    /// The inverse map; None when A is singular.
    pub fn inverse(&self) -> Option<Affine> {
        let d = self.det();
        if !(d.abs() > 1e-12) || !d.is_finite() {
            return None;
        }
        let a = &self.a;
        let inv = [[a[1][1] / d, -a[0][1] / d], [-a[1][0] / d, a[0][0] / d]];
        let t = [
            -(inv[0][0] * self.t[0] + inv[0][1] * self.t[1]),
            -(inv[1][0] * self.t[0] + inv[1][1] * self.t[1]),
        ];
        Some(Affine { a: inv, t })
    }

    /// The least-squares affine map taking each `from` point onto its `to`
    /// point (px); None for fewer than 3 pairs or collinear points.
    pub fn fit(from: &[(f64, f64)], to: &[(f64, f64)]) -> Option<Affine> {
        let n = from.len().min(to.len());
        if n < 3 {
            return None;
        }
        // Centred coordinates: the normal equations of [x y 1] are
        // block-diagonal, a 2×2 system per output coordinate.
        let mean = |p: &[(f64, f64)]| {
            let (sx, sy) = p[..n].iter().fold((0.0, 0.0), |(a, b), q| (a + q.0, b + q.1));
            (sx / n as f64, sy / n as f64)
        };
        let (fx, fy) = mean(from);
        let (tx, ty) = mean(to);
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        let (mut bx, mut by) = ([0.0; 2], [0.0; 2]);
        for i in 0..n {
            let (u, v) = (from[i].0 - fx, from[i].1 - fy);
            let (p, q) = (to[i].0 - tx, to[i].1 - ty);
            sxx += u * u;
            sxy += u * v;
            syy += v * v;
            bx[0] += u * p;
            bx[1] += v * p;
            by[0] += u * q;
            by[1] += v * q;
        }
        let d = sxx * syy - sxy * sxy;
        if !(d > 1e-9 * (sxx * syy).max(1e-300)) {
            return None;
        }
        let solve = |b: [f64; 2]| [(syy * b[0] - sxy * b[1]) / d, (sxx * b[1] - sxy * b[0]) / d];
        let (r0, r1) = (solve(bx), solve(by));
        let a = [r0, r1];
        let t = [tx - (a[0][0] * fx + a[0][1] * fy), ty - (a[1][0] * fx + a[1][1] * fy)];
        Some(Affine { a, t })
    }
}

/// One ratiometric localization: the joint fit's emitter in channel-1
/// coordinates (`loc`: photons are N₁ + N₂, background b₁) and its
/// per-channel terms.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SplitLoc {
    pub loc: crate::Localization,
    /// Photons (e⁻) in channel 1 and channel 2.
    pub photons: [f64; 2],
    /// Background (e⁻ per pixel) in channel 1 and channel 2.
    pub background: [f64; 2],
    /// N₂/(N₁ + N₂) and its standard error from the fit's covariance.
    pub ratio: f64,
    pub ratio_err: f64,
    /// The dye assigned (1-based), 0 when ambiguous.
    pub dye: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_a_map_and_inverse_undoes_it() {
        let m = Affine::similarity(1.01, 0.02, [3.5, -2.25]);
        let from: Vec<(f64, f64)> = (0..12)
            .map(|i| ((i * 7 % 11) as f64 * 5.0, (i * 5 % 13) as f64 * 4.0))
            .collect();
        let to: Vec<(f64, f64)> = from.iter().map(|&(x, y)| m.apply(x, y)).collect();
        let f = Affine::fit(&from, &to).unwrap();
        for i in 0..2 {
            assert!((f.t[i] - m.t[i]).abs() < 1e-9);
            for j in 0..2 {
                assert!((f.a[i][j] - m.a[i][j]).abs() < 1e-12);
            }
        }
        let inv = m.inverse().unwrap();
        let (x, y) = inv.apply(m.apply(10.0, 20.0).0, m.apply(10.0, 20.0).1);
        assert!((x - 10.0).abs() < 1e-12 && (y - 20.0).abs() < 1e-12);
        assert!(Affine::fit(&from[..2], &to[..2]).is_none());
        let line: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, 2.0 * i as f64)).collect();
        assert!(Affine::fit(&line, &line).is_none());
    }

    #[test]
    fn views_split_the_frame() {
        let v = SplitLayout::LeftRight.view(65, 40).unwrap();
        assert_eq!((v.width, v.height, v.origin), (32, 40, [(0, 0), (33, 0)]));
        let v = SplitLayout::TopBottom.view(40, 64).unwrap();
        assert_eq!((v.width, v.height, v.origin), (40, 32, [(0, 0), (0, 32)]));
        assert!(SplitLayout::LeftRight.view(10, 40).is_err());
        let frame: Vec<u16> = (0..40 * 64).map(|i| i as u16).collect();
        let mut out = vec![0u16; 40 * 32];
        v.extract(1, &frame, 40, &mut out);
        assert_eq!(out[0], 32 * 40);
        assert_eq!(SplitLayout::parse("top-bottom"), Some(SplitLayout::TopBottom));
    }
}
