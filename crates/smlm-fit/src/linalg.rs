//! Tiny dense linear algebra on fixed-size arrays (no heap): Cholesky
//! factorization, solve and inverse of symmetric positive-definite P×P matrices.

/// A Cholesky factorization A = L Lᵀ, with the reciprocals of L's diagonal
/// kept so that solves multiply instead of divide.
#[derive(Debug, Clone, Copy)]
pub struct Cholesky<const P: usize> {
    l: [[f64; P]; P],
    inv_diag: [f64; P],
}

/// Cholesky factorization of a symmetric matrix, or None if it is not
/// positive definite.
#[inline]
pub fn cholesky<const P: usize>(a: &[[f64; P]; P]) -> Option<Cholesky<P>> {
    let mut l = [[0.0; P]; P];
    let mut inv_diag = [0.0; P];
    for i in 0..P {
        for j in 0..=i {
            let mut s = a[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if !(s > 0.0) || !s.is_finite() {
                    return None;
                }
                l[i][i] = s.sqrt();
                inv_diag[i] = 1.0 / l[i][i];
            } else {
                l[i][j] = s * inv_diag[j];
            }
        }
    }
    Some(Cholesky { l, inv_diag })
}

/// Solves L Lᵀ x = b.
#[inline]
pub fn cholesky_solve<const P: usize>(c: &Cholesky<P>, b: &[f64; P]) -> [f64; P] {
    let l = &c.l;
    let mut y = [0.0; P];
    for i in 0..P {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s * c.inv_diag[i];
    }
    let mut x = [0.0; P];
    for i in (0..P).rev() {
        let mut s = y[i];
        for k in i + 1..P {
            s -= l[k][i] * x[k];
        }
        x[i] = s * c.inv_diag[i];
    }
    x
}

/// The diagonal of the inverse of a symmetric positive-definite matrix:
/// (A⁻¹)ᵢᵢ = Σₖ (L⁻¹)ₖᵢ², from the columns of L⁻¹ (no full inverse).
#[inline]
pub fn spd_inverse_diag<const P: usize>(a: &[[f64; P]; P]) -> Option<[f64; P]> {
    let c = cholesky(a)?;
    let l = &c.l;
    // M = L⁻¹ (lower triangular), column by column.
    let mut m = [[0.0; P]; P];
    for j in 0..P {
        m[j][j] = c.inv_diag[j];
        for i in j + 1..P {
            let mut s = 0.0;
            for k in j..i {
                s -= l[i][k] * m[k][j];
            }
            m[i][j] = s * c.inv_diag[i];
        }
    }
    Some(std::array::from_fn(|i| (i..P).map(|k| m[k][i] * m[k][i]).sum()))
}

/// Inverse of a symmetric positive-definite matrix.
pub fn spd_inverse<const P: usize>(a: &[[f64; P]; P]) -> Option<[[f64; P]; P]> {
    let c = cholesky(a)?;
    let mut inv = [[0.0; P]; P];
    for j in 0..P {
        let mut e = [0.0; P];
        e[j] = 1.0;
        let col = cholesky_solve(&c, &e);
        for i in 0..P {
            inv[i][j] = col[i];
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn inverse_of_spd() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let inv = spd_inverse(&a).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| a[i][k] * inv[k][j]).sum();
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let d = spd_inverse_diag(&a).unwrap();
        for i in 0..3 {
            assert!((d[i] - inv[i][i]).abs() < 1e-14, "{i}");
        }
        assert!(cholesky(&[[1.0, 2.0], [2.0, 1.0]]).is_none());
    }
}
