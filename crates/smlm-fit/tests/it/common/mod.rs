//! What the integration tests share.
#![allow(dead_code)] // each test file uses a part

/// A tiny deterministic generator (xorshift64*) so this crate needs no rand.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545F4914F6CDD1D) >> 11) as f64) / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let u = self.next_f64().max(1e-300);
        let v = self.next_f64();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
    pub fn poisson(&mut self, mu: f64) -> f64 {
        if mu < 30.0 {
            let l = (-mu).exp();
            let mut k = 0.0;
            let mut p = 1.0;
            loop {
                p *= self.next_f64();
                if p <= l {
                    return k;
                }
                k += 1.0;
            }
        }
        (mu + mu.sqrt() * self.normal()).round().max(0.0)
    }
}

/// A noisy ROI of expected signal `mu` (e⁻): Poisson shot noise plus
/// Gaussian read noise of `rn_e` e⁻ rms into `d`, and the paper's eq. 9
/// weights 1/(σ²_RN + max(d, 0) + 1) into `wt` (σ²_RN from `rn_var_e2`).
pub fn expose(rng: &mut Rng, mu: &[f64], rn_e: f64, rn_var_e2: &[f32], d: &mut [f32], wt: &mut [f32]) {
    for i in 0..mu.len() {
        d[i] = (rng.poisson(mu[i]) + rn_e * rng.normal()) as f32;
        wt[i] = 1.0 / (rn_var_e2[i] + d[i].max(0.0) + 1.0);
    }
}

/// Defocus curves of a cylindrical lens at 70 nm pixels: x in focus 200 nm
/// below, y 200 nm above the plane where the spot is round.
pub fn curves() -> (smlm_fit::DefocusCurve, smlm_fit::DefocusCurve) {
    let c = |c_nm| smlm_fit::DefocusCurve {
        sigma0_px: 1.2,
        c_nm,
        d_nm: 400.0,
        a: 0.05,
        b: 0.02,
    };
    (c(-200.0), c(200.0))
}
