//! The PSF model trait and the region of interest a fit sees.

/// The pixels of one fit: corrected data and its noise, row-major.
#[derive(Debug, Clone, Copy)]
pub struct Roi<'a> {
    pub width: usize,
    pub height: usize,
    /// Corrected data d (e⁻), eq. 3.
    pub data: &'a [f32],
    /// WLS weights w = 1/ε² (e⁻⁻²), with ε² the total noise of eq. 9.
    pub weight: &'a [f32],
    /// Read-noise variance σ²_RN (e⁻²): the MLE's shift and the CRLB's noise.
    pub rn_var_e2: &'a [f32],
}

impl Roi<'_> {
    pub fn len(&self) -> usize {
        self.width * self.height
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Cost, normal matrix Σ h·J·Jᵀ and vector Σ r·J of one evaluation.
pub type NormalEq<const P: usize> = (f64, [[f64; P]; P], [f64; P]);

/// A PSF model with `P` parameters, in ROI pixel coordinates: pixel (r, c)
/// covers [c, c+1) × [r, r+1). Implementations hold their own scratch space,
/// so [`PsfModel::eval`] allocates nothing.
pub trait PsfModel<const P: usize> {
    /// Parameter names with units, e.g. `"x [px]"`.
    const NAMES: [&'static str; P];
    /// Indices of x and y (px) and photons (e⁻) in the parameter vector.
    const X: usize;
    const Y: usize;
    const PHOTONS: usize;

    /// Start values for a ROI, given a position guess (px, ROI coordinates).
    fn start(&self, roi: &Roi, x_px: f64, y_px: f64) -> [f64; P];

    /// Projects parameters onto their valid range.
    fn constrain(&self, theta: &mut [f64; P], roi: &Roi);

    /// Whether θ sits on a bound that [`PsfModel::constrain`] enforces for a
    /// `w`×`h` ROI where the fit is not trustworthy (the unconstrained
    /// minimum lies outside the model's range). A background at 0 is not
    /// such a bound (a dark sample is valid).
    fn at_bound(&self, _theta: &[f64; P], _w: usize, _h: usize) -> bool {
        false
    }

    /// Calls `visit(pixel, μ, ∂μ/∂θ)` for every pixel of a `w`×`h` ROI in
    /// row-major order; μ is the expected signal (e⁻).
    fn eval<F: FnMut(usize, f64, &[f64; P])>(&mut self, theta: &[f64; P], w: usize, h: usize, visit: F);

    /// The LM's normal equations at θ under estimator `E` (None where the
    /// estimator rejects the model). The default goes through [`PsfModel::eval`];
    /// a model may override it with a structure-aware version that gives the
    /// same sums faster (the separable Gaussian does).
    fn normal_equations<E: crate::Estimator>(&mut self, theta: &[f64; P], roi: &Roi) -> Option<NormalEq<P>>
    where
        Self: Sized,
    {
        normal_equations_generic::<Self, E, P>(self, roi, theta)
    }
}

/// Cost, curvature matrix and gradient vector at θ through
/// [`PsfModel::eval`], for any model; None if invalid.
#[inline]
pub fn normal_equations_generic<M, E, const P: usize>(
    model: &mut M,
    roi: &Roi,
    theta: &[f64; P],
) -> Option<(f64, [[f64; P]; P], [f64; P])>
where
    M: PsfModel<P>,
    E: crate::Estimator,
{
    let mut a = [[0.0; P]; P];
    let mut g = [0.0; P];
    let mut cost = 0.0;
    let mut ok = true;
    let (d, wt, rn) = (roi.data, roi.weight, roi.rn_var_e2);
    model.eval(theta, roi.width, roi.height, |i, mu, jac| {
        match E::pixel(d[i] as f64, mu, wt[i] as f64, rn[i] as f64) {
            Some((c, h, r)) => {
                cost += c;
                for p in 0..P {
                    let hj = h * jac[p];
                    g[p] += r * jac[p];
                    for q in 0..=p {
                        a[p][q] += hj * jac[q];
                    }
                }
            }
            None => ok = false,
        }
    });
    if !ok || !cost.is_finite() {
        return None;
    }
    for p in 0..P {
        for q in p + 1..P {
            a[p][q] = a[q][p];
        }
    }
    Some((cost, a, g))
}

/// Test helpers shared by the models' unit tests.
#[cfg(test)]
pub(crate) mod testing {
    use super::PsfModel;

    /// Asserts that the model's Jacobian at θ equals central finite
    /// differences of its values (step 10⁻⁶·max(|θₚ|, 1), relative
    /// tolerance 10⁻⁵) at every pixel of a w×h ROI.
    pub(crate) fn assert_jacobian<M: PsfModel<P>, const P: usize>(m: &mut M, t: &[f64; P], w: usize, h: usize) {
        let mut jac = vec![[0.0; P]; w * h];
        m.eval(t, w, h, |i, _, j| jac[i] = *j);
        let render = |m: &mut M, t: &[f64; P]| {
            let mut v = vec![0.0; w * h];
            m.eval(t, w, h, |i, mu, _| v[i] = mu);
            v
        };
        for p in 0..P {
            let step = 1e-6 * t[p].abs().max(1.0);
            let (mut tp, mut tm) = (*t, *t);
            tp[p] += step;
            tm[p] -= step;
            let (up, dn) = (render(m, &tp), render(m, &tm));
            for i in 0..w * h {
                let fd = (up[i] - dn[i]) / (2.0 * step);
                assert!(
                    (jac[i][p] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                    "param {p} pixel {i}: {} vs {fd}",
                    jac[i][p]
                );
            }
        }
    }
}
