//! The integrated Gaussian with its width fixed: parameters [x (px), y (px),
//! N (e⁻), b (e⁻/px)], σ known. Where the frame edge cuts a spot, σ and the
//! position trade off against each other (a wider spot further out looks
//! like a narrower one further in): with σ free, fits of emitters 0.6 px
//! from a corner scatter twice as much and are biased outward by ~3 nm at
//! 1000 photons; with σ fixed at the PSF's measured width neither happens.

use crate::gauss2d::Gauss2d;
use crate::model::{PsfModel, Roi};

/// [`Gauss2d`] with σ fixed at `sigma_px`.
#[derive(Debug, Clone)]
pub struct Gauss2dFixedSigma {
    gauss: Gauss2d,
    sigma_px: f64,
}

impl Gauss2dFixedSigma {
    pub fn new(sigma_px: f64) -> Self {
        Gauss2dFixedSigma {
            gauss: Gauss2d::new(sigma_px),
            sigma_px,
        }
    }

    /// The fixed σ (px).
    pub fn sigma_px(&self) -> f64 {
        self.sigma_px
    }

    fn full(&self, t: &[f64; 4]) -> [f64; 5] {
        [t[0], t[1], t[2], t[3], self.sigma_px]
    }
}

impl PsfModel<4> for Gauss2dFixedSigma {
    const NAMES: [&'static str; 4] = ["x [px]", "y [px]", "photons [e-]", "background [e-/px]"];
    const X: usize = 0;
    const Y: usize = 1;
    const PHOTONS: usize = 2;

    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; 4] {
        let s = self.gauss.start(roi, x_px, y_px);
        [s[0], s[1], s[2], s[3]]
    }

    fn constrain(&self, t: &mut [f64; 4], roi: &Roi) {
        let mut f = self.full(t);
        self.gauss.constrain(&mut f, roi);
        t.copy_from_slice(&f[..4]);
    }

    /// Photons at their floor (σ cannot be at a bound: it is not fitted).
    fn at_bound(&self, t: &[f64; 4], w: usize, h: usize) -> bool {
        let mut f = self.full(t);
        // A σ inside its range, so only the photon floor counts.
        f[4] = 1.0;
        self.gauss.at_bound(&f, w, h)
    }

    #[inline]
    fn eval<F: FnMut(usize, f64, &[f64; 4])>(&mut self, t: &[f64; 4], w: usize, h: usize, mut visit: F) {
        let f = self.full(t);
        self.gauss
            .eval(&f, w, h, |i, mu, j| visit(i, mu, &[j[0], j[1], j[2], j[3]]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equals_the_free_model_at_its_sigma() {
        let (w, h) = (7, 6);
        let mut free = Gauss2d::new(1.3);
        let mut fixed = Gauss2dFixedSigma::new(1.3);
        let t = [2.2, 3.1, 800.0, 12.0];
        let mut a = Vec::new();
        free.eval(&[t[0], t[1], t[2], t[3], 1.3], w, h, |_, mu, j| {
            a.push((mu, [j[0], j[1], j[2], j[3]]))
        });
        let mut k = 0;
        fixed.eval(&t, w, h, |_, mu, j| {
            assert_eq!((mu, *j), a[k]);
            k += 1;
        });
        assert_eq!(k, w * h);
        assert!(fixed.at_bound(&[1.0, 1.0, 1.0, 0.0], w, h));
        assert!(!fixed.at_bound(&t, w, h));
    }
}
