//! Branch-free `exp` and `ln` in f64 that the compiler can vectorize (libm's
//! are calls, one lane at a time). Relative error below 10⁻¹⁴ on the ranges
//! the fits use; no special values (inputs are clamped or known positive).

const LOG2E: f64 = std::f64::consts::LOG2_E;
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// 1.5·2⁵²: adding it rounds a |x| < 2⁵¹ to an integer held in the low mantissa bits.
const ROUND: f64 = 6_755_399_441_055_744.0;

/// eˣ for x in [−708, 709] (clamped outside), relative error < 10⁻¹⁴.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    let x = x.clamp(-708.0, 709.0);
    // x = n·ln2 + r, |r| ≤ ln2/2; eʳ by its Taylor series to r¹¹ (error r¹²/12! < 7·10⁻¹⁵).
    let y = x * LOG2E + ROUND;
    let n = y - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Horner over 1/11!, 1/10!, …, 1/1!, 1 (constant loop, unrolled).
    const C: [f64; 12] = [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        1.0 / 2.0,
        1.0,
        1.0,
    ];
    let mut p = C[0];
    for c in &C[1..] {
        p = p * r + c;
    }
    // 2ⁿ from the low bits of y: (n + 1023) < 2¹² lands in the exponent field.
    p * f64::from_bits(y.to_bits().wrapping_add(1023) << 52)
}

/// ln x for a positive normal x, relative error < 10⁻¹⁴ (absolute near x = 1).
#[inline(always)]
pub fn ln(x: f64) -> f64 {
    const SQRT_2: f64 = std::f64::consts::SQRT_2;
    const MANT: u64 = (1 << 52) - 1;
    let bits = x.to_bits();
    // Exponent as a float without an integer conversion: 2⁵² + e_bits − 2⁵².
    let e = f64::from_bits(0x4330_0000_0000_0000 | (bits >> 52)) - 4_503_599_627_370_496.0 - 1023.0;
    let m = f64::from_bits((bits & MANT) | (1023 << 52)); // [1, 2)
    let big = m > SQRT_2;
    let m = if big { 0.5 * m } else { m };
    let e = if big { e + 1.0 } else { e };
    // ln m = 2 atanh s, s = (m − 1)/(m + 1), |s| ≤ 0.172: series to s¹⁷.
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    // Horner in s² over 1/17, 1/15, …, 1/3, 1.
    const C: [f64; 9] = [
        1.0 / 17.0,
        1.0 / 15.0,
        1.0 / 13.0,
        1.0 / 11.0,
        1.0 / 9.0,
        1.0 / 7.0,
        1.0 / 5.0,
        1.0 / 3.0,
        1.0,
    ];
    let mut p = C[0];
    for c in &C[1..] {
        p = p * s2 + c;
    }
    e * std::f64::consts::LN_2 + 2.0 * s * p
}

#[cfg(test)]
mod tests {
    #[test]
    fn exp_matches_libm() {
        let mut worst = 0.0f64;
        for i in -70_800..=7_000 {
            let x = i as f64 * 0.01 + 0.003;
            worst = worst.max((super::exp(x) / libm::exp(x) - 1.0).abs());
        }
        assert!(worst < 1e-14, "{worst}");
        assert_eq!(super::exp(0.0), 1.0);
        assert!(super::exp(-1e6) > 0.0 && super::exp(-1e6) < 1e-300);
    }

    #[test]
    fn ln_matches_libm() {
        let mut worst = 0.0f64;
        let mut x = 1e-300;
        while x < 1e300 {
            for f in [1.0, 1.0001, 1.3, 1.41, 1.42, 1.9999] {
                let v = x * f;
                let (a, b) = (super::ln(v), libm::log(v));
                worst = worst.max((a - b).abs() / b.abs().max(1.0));
            }
            x *= 7.3;
        }
        assert!(worst < 1e-14, "{worst}");
        assert_eq!(super::ln(1.0), 0.0);
    }
}
