//! FRC against its theory: binding sites at random, each localized 20
//! times with precision σ; split at random, each half holds n₁, n₂ of a
//! site's localizations, and E[F₁F₂*] ∝ E[n₁n₂]·g, E|F|² ∝ E[n] + E[n(n−1)]·g
//! with g = exp(−4π²σ²q²) (the pixel's transfer cancels in the ratio). With
//! 2n = 20: FRC = (n² − n/2)g / (n + (n² − n/2)g), so FRC = 1/7 at
//! g = n/(6(n² − n/2)) and the resolution is 2πσ/√(−ln g).

use smlm_core::Localization;
use smlm_post::frc::{frc, FrcSpec, Split};

fn sites(sigma: f64, seed: u64) -> Vec<Localization> {
    let mut s = seed;
    let mut u = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut out = Vec::new();
    for k in 0..1500 {
        let (x, y) = (4000.0 * u(), 4000.0 * u());
        for j in 0..20 {
            let g =
                |u: &mut dyn FnMut() -> f64| (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
            out.push(Localization {
                frame: k * 20 + j,
                x_nm: x + sigma * g(&mut u),
                y_nm: y + sigma * g(&mut u),
                ..Localization::default()
            });
        }
    }
    out
}

#[test]
fn frc_resolution_matches_its_theory() {
    let n = 10.0f64;
    let g = n / (6.0 * (n * n - n / 2.0));
    for sigma in [8.0, 15.0] {
        let theory = std::f64::consts::TAU * sigma / (-g.ln()).sqrt();
        let r = frc(&sites(sigma, 5), &FrcSpec::default()).unwrap();
        let (m, sd) = r.resolution_nm();
        eprintln!("σ {sigma} nm: FRC {m:.2} ± {sd:.2} nm, theory {theory:.2} nm");
        assert!((m / theory - 1.0).abs() < 0.10, "σ {sigma}: {m:.1} vs {theory:.1} nm");
        assert!(sd < 0.05 * m, "spread {sd}");
        assert!(r.curve[1] > 0.9, "low frequencies correlate: {}", r.curve[1]);
    }
    // Odd/even frame blocks work too (blocks of 20 frames are whole sites:
    // halves share no site, so nothing correlates).
    let r = frc(
        &sites(10.0, 6),
        &FrcSpec {
            split: Split::FrameBlocks(20),
            ..FrcSpec::default()
        },
    )
    .unwrap();
    assert!(r.resolution_nm().0.is_nan() || r.curve[5] < 0.3, "{:?}", &r.curve[..8]);
}

#[test]
fn bad_requests_are_one_line() {
    let locs = sites(10.0, 7);
    let e = frc(&locs[..50], &FrcSpec::default()).unwrap_err().to_string();
    assert!(e.contains("too few"), "{e}");
    let e = frc(
        &locs,
        &FrcSpec {
            pixel_nm: 0.1,
            ..FrcSpec::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--pixel-size") && e.lines().count() == 1, "{e}");
}
