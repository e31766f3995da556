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
