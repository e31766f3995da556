//! A high-NA scalar PSF (Debye integral with aplanatic apodization), in
//! focus: I(r) ∝ |∫₀^α √cosθ · sinθ · J₀(k·n·r·sinθ) dθ|², k = 2π/λ,
//! sin α = NA/n. Used where the fitted Gaussian should *not* equal the truth
//! (model mismatch, as in real data; the paper's Fig. 6).

/// Radial profile table and its pixel integration.
#[derive(Debug, Clone)]
pub struct ScalarPsf {
    pub na: f64,
    pub wavelength_nm: f64,
    pub n_immersion: f64,
    /// I(r) at r = i·dr (nm), normalized so that ∫ I dA = 1 over the plane.
    table: Vec<f64>,
    dr_nm: f64,
}

impl ScalarPsf {
    /// Tabulates the profile to `r_max_nm` in steps of 1 nm.
    pub fn new(na: f64, wavelength_nm: f64, n_immersion: f64) -> ScalarPsf {
        let r_max_nm = 4000.0;
        let dr_nm = 1.0;
        let alpha = (na / n_immersion).min(1.0).asin();
        let k = 2.0 * std::f64::consts::PI / wavelength_nm * n_immersion;
        let m = 400; // Simpson intervals over θ (even)
        let h = alpha / m as f64;
        let n = (r_max_nm / dr_nm) as usize + 1;
        let mut table: Vec<f64> = (0..n)
            .map(|i| {
                let r = i as f64 * dr_nm;
                let mut s = 0.0;
                for j in 0..=m {
                    let t = j as f64 * h;
                    let f = t.cos().sqrt() * t.sin() * libm::j0(k * r * t.sin());
                    let wgt = if j == 0 || j == m {
                        1.0
                    } else if j % 2 == 1 {
                        4.0
                    } else {
                        2.0
                    };
                    s += wgt * f;
                }
                let a = s * h / 3.0;
                a * a
            })
            .collect();
        // Normalize: ∫ I 2πr dr = 1 (trapezoid).
        let mut total = 0.0;
        for i in 1..n {
            let (r0, r1) = ((i - 1) as f64 * dr_nm, i as f64 * dr_nm);
            total += 0.5 * (table[i - 1] * r0 + table[i] * r1) * dr_nm * 2.0 * std::f64::consts::PI;
        }
        table.iter_mut().for_each(|v| *v /= total);
        ScalarPsf {
            na,
            wavelength_nm,
            n_immersion,
            table,
            dr_nm,
        }
    }

    /// The paper's Fig. 6 objective: NA 1.47 at 700 nm in oil (n = 1.518).
    pub fn paper() -> ScalarPsf {
        ScalarPsf::new(1.47, 700.0, 1.518)
    }

    /// Intensity per nm² at radius r (nm), linear interpolation.
    pub fn at(&self, r_nm: f64) -> f64 {
        let t = r_nm / self.dr_nm;
        let i = t.floor() as usize;
        if i + 1 >= self.table.len() {
            return 0.0;
        }
        let f = t - i as f64;
        self.table[i] * (1.0 - f) + self.table[i + 1] * f
    }

    /// Full width at half maximum (nm).
    pub fn fwhm_nm(&self) -> f64 {
        let half = 0.5 * self.table[0];
        let i = self
            .table
            .iter()
            .position(|&v| v < half)
            .unwrap_or(self.table.len() - 1);
        let (a, b) = (self.table[i - 1], self.table[i]);
        2.0 * ((i - 1) as f64 + (a - half) / (a - b)) * self.dr_nm
    }

    /// σ (nm) of the Gaussian with the same FWHM.
    pub fn equivalent_sigma_nm(&self) -> f64 {
        self.fwhm_nm() / (2.0 * (2.0f64 * std::f64::consts::LN_2).sqrt())
    }

    /// Adds N·(PSF integrated over each pixel) to a `w`×`h` window whose pixel
    /// (r, c) covers [c, c+1)×[r, r+1) px; the emitter is at (x, y) px.
    /// Gauss–Legendre quadrature, 8×8 points per pixel.
    #[allow(clippy::too_many_arguments)]
    pub fn render_add(&self, x: f64, y: f64, n: f64, pixel_nm: f64, w: usize, h: usize, out: &mut [f64]) {
        const G: [(f64, f64); 8] = [
            (-0.960_289_856_497_536, 0.101_228_536_290_376),
            (-0.796_666_477_413_627, 0.222_381_034_453_374),
            (-0.525_532_409_916_329, 0.313_706_645_877_887),
            (-0.183_434_642_495_650, 0.362_683_783_378_362),
            (0.183_434_642_495_650, 0.362_683_783_378_362),
            (0.525_532_409_916_329, 0.313_706_645_877_887),
            (0.796_666_477_413_627, 0.222_381_034_453_374),
            (0.960_289_856_497_536, 0.101_228_536_290_376),
        ];
        let area = pixel_nm * pixel_nm;
        for r in 0..h {
            for c in 0..w {
                let mut s = 0.0;
                for &(u, wu) in &G {
                    let dy = (r as f64 + 0.5 + 0.5 * u - y) * pixel_nm;
                    for &(v, wv) in &G {
                        let dx = (c as f64 + 0.5 + 0.5 * v - x) * pixel_nm;
                        s += wu * wv * self.at((dx * dx + dy * dy).sqrt());
                    }
                }
                out[r * w + c] += n * s * 0.25 * area;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_psf_is_about_230_nm_wide_and_normalized() {
        let p = ScalarPsf::paper();
        let f = p.fwhm_nm();
        eprintln!("scalar PSF FWHM {f:.1} nm");
        // Scalar high-NA theory: FWHM ≈ 0.51 λ/NA ≈ 243 nm, narrowed by the aperture's edge weight.
        assert!(f > 200.0 && f < 260.0, "FWHM {f}");
        // Integrated over a 3 µm × 3 µm window at 50 nm pixels: most of the energy.
        let (w, px) = (60usize, 50.0);
        let mut img = vec![0.0; w * w];
        p.render_add(30.0, 30.0, 1.0, px, w, w, &mut img);
        let s: f64 = img.iter().sum();
        assert!(s > 0.95 && s <= 1.0 + 1e-6, "sum {s}");
    }
}
