//! Drift correction (RCC) on a synthetic DNA-PAINT-like experiment: binding
//! sites that blink at random, localized with 10 nm precision, under an
//! imposed drift of ≥ 200 nm; the recovered drift must be the imposed one
//! within 5 nm RMS, and correcting it must bring the spread of each site's
//! localizations back to the localization precision.

use smlm_core::Localization;
use smlm_post::drift::{estimate, DriftSpec};

struct Rng(u64);
impl Rng {
    fn u(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        (-2.0 * self.u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * self.u()).cos()
    }
}

const FRAMES: usize = 10_000;

/// Imposed drift (nm) at frame f: a slow curve, 260 nm in x and 210 nm in y
/// over the movie.
fn imposed(f: usize) -> (f64, f64) {
    let t = f as f64 / FRAMES as f64;
    (
        200.0 * t + 60.0 * (std::f64::consts::PI * t).sin(),
        -150.0 * t * t - 60.0 * t,
    )
}

fn experiment(seed: u64) -> (Vec<Localization>, Vec<(f64, f64)>) {
    let mut r = Rng(seed);
    let sites: Vec<(f64, f64)> = (0..400).map(|_| (10_000.0 * r.u(), 10_000.0 * r.u())).collect();
    let mut locs = Vec::new();
    for f in 0..FRAMES {
        let (dx, dy) = imposed(f);
        for (k, &(x, y)) in sites.iter().enumerate() {
            // On in 2 % of frames (DNA-PAINT), precision 10 nm.
            if r.u() < 0.02 {
                let _ = k;
                locs.push(Localization {
                    frame: f,
                    x_nm: x + dx + 10.0 * r.normal(),
                    y_nm: y + dy + 10.0 * r.normal(),
                    unc_x_nm: 10.0,
                    unc_y_nm: 10.0,
                    ..Localization::default()
                });
            }
        }
    }
    (locs, sites)
}

#[test]
fn rcc_recovers_an_imposed_drift() {
    let (locs, _) = experiment(3);
    let d = estimate(&locs, &DriftSpec::default()).unwrap();
    let (mut ss, mut n) = (0.0, 0.0);
    for f in 0..FRAMES {
        let (ex, ey) = imposed(f);
        let (ax, ay) = d.at(f);
        ss += (ax - ex).powi(2) + (ay - ey).powi(2);
        n += 1.0;
    }
    let rms = (ss / n).sqrt();
    eprintln!(
        "{} localizations: drift error {rms:.2} nm rms; pair residual {:.2} nm, {} of {} pairs",
        locs.len(),
        d.residual_rms_nm,
        d.pairs_used,
        d.pairs
    );
    assert!(rms < 5.0, "drift error {rms:.2} nm rms");
    // Corrected, each site's localizations spread by their precision again.
    let fixed = d.apply(&locs);
    let spread = |ls: &[Localization]| {
        // The mean squared distance between localizations of the same site,
        // found as the nearest site: use the first frame's truth (drift 0).
        let (_, sites) = experiment(3);
        let mut s = 0.0;
        for l in ls {
            let best = sites
                .iter()
                .map(|&(x, y)| (l.x_nm - x).powi(2) + (l.y_nm - y).powi(2))
                .fold(f64::MAX, f64::min);
            s += best;
        }
        (s / ls.len() as f64 / 2.0).sqrt()
    };
    let (before, after) = (spread(&locs[..20_000]), spread(&fixed[..20_000]));
    let k = locs.len() - 20_000;
    let (before_end, after_end) = (spread(&locs[k..]), spread(&fixed[k..]));
    assert!(
        after < 11.5 && after_end < 11.5,
        "per-axis spread after correction {after:.1} / {after_end:.1} nm"
    );
    assert!(before_end > 5.0 * after_end, "before {before:.1} / {before_end:.1}");
}

#[test]
fn bad_requests_are_one_line() {
    let (locs, _) = experiment(4);
    for (spec, want) in [
        (
            DriftSpec {
                segments: 2,
                ..DriftSpec::default()
            },
            "--segments",
        ),
        (
            DriftSpec {
                bin_nm: 0.0,
                ..DriftSpec::default()
            },
            "--bin",
        ),
    ] {
        let e = estimate(&locs, &spec).unwrap_err().to_string();
        assert!(e.contains(want) && e.lines().count() == 1, "{e}");
    }
    let e = estimate(&locs[..50], &DriftSpec::default()).unwrap_err().to_string();
    assert!(e.contains("too few"), "{e}");
}
