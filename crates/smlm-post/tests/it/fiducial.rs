//! Drift from fiducial beads: a DNA-PAINT-like table (400 sites blinking
//! at random, 10 nm precision) with 3 beads localized in 95 % of the frames
//! at 5 nm precision, under an imposed drift of ≥ 200 nm. The recovered
//! drift must match the imposed one to the precision the beads allow,
//! σ/√(n_fiducials · presence · window) for a window of `smooth` frames.

use smlm_core::Localization;
use smlm_post::fiducial::{estimate_fiducials, FiducialSpec};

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
const BEAD_SIGMA: f64 = 5.0;
const PRESENCE: f64 = 0.95;

/// Imposed drift (nm) at frame f: 260 nm in x and 210 nm in y over the movie.
fn imposed(f: usize) -> (f64, f64) {
    let t = f as f64 / FRAMES as f64;
    (
        200.0 * t + 60.0 * (std::f64::consts::PI * t).sin(),
        -150.0 * t * t - 60.0 * t,
    )
}

/// The table; `loose` adds a fourth bead that wanders by itself (±40 nm).
fn table(seed: u64, loose: bool) -> Vec<Localization> {
    let mut r = Rng(seed);
    let sites: Vec<(f64, f64)> = (0..400).map(|_| (10_000.0 * r.u(), 10_000.0 * r.u())).collect();
    let mut beads: Vec<(f64, f64)> = (0..3).map(|_| (10_000.0 * r.u(), 10_000.0 * r.u())).collect();
    if loose {
        beads.push((5000.0, 5000.0));
    }
    let mut locs = Vec::new();
    for f in 0..FRAMES {
        let (dx, dy) = imposed(f);
        for (k, &(x, y)) in beads.iter().enumerate() {
            if r.u() < PRESENCE {
                let own = if k == 3 { 40.0 * (f as f64 / 700.0).sin() } else { 0.0 };
                locs.push(Localization {
                    frame: f,
                    x_nm: x + dx + own + BEAD_SIGMA * r.normal(),
                    y_nm: y + dy + BEAD_SIGMA * r.normal(),
                    unc_x_nm: BEAD_SIGMA,
                    unc_y_nm: BEAD_SIGMA,
                    photons: 50_000.0,
                    ..Localization::default()
                });
            }
        }
        for &(x, y) in &sites {
            if r.u() < 0.02 {
                locs.push(Localization {
                    frame: f,
                    x_nm: x + dx + 10.0 * r.normal(),
                    y_nm: y + dy + 10.0 * r.normal(),
                    unc_x_nm: 10.0,
                    unc_y_nm: 10.0,
                    photons: 2000.0,
                    ..Localization::default()
                });
            }
        }
    }
    locs
}

/// RMS (nm, per axis) of the recovered minus the imposed drift about their
/// mean difference (a constant shift of the whole image is arbitrary), and
/// the largest absolute error (the first frame's estimate included).
fn errors(d: &smlm_post::drift::Drift) -> (f64, f64) {
    let diff: Vec<(f64, f64)> = (0..FRAMES)
        .map(|f| {
            let (a, b) = d.at(f);
            let (x, y) = imposed(f);
            (a - x, b - y)
        })
        .collect();
    let n = FRAMES as f64;
    let (mx, my) = (
        diff.iter().map(|d| d.0).sum::<f64>() / n,
        diff.iter().map(|d| d.1).sum::<f64>() / n,
    );
    let ss: f64 = diff.iter().map(|d| (d.0 - mx).powi(2) + (d.1 - my).powi(2)).sum();
    let worst = diff.iter().fold(0.0f64, |m, d| m.max(d.0.abs()).max(d.1.abs()));
    ((ss / (2.0 * n)).sqrt(), worst)
}

#[test]
fn three_beads_give_the_drift_to_their_precision() {
    let locs = table(7, false);
    let spec = FiducialSpec::default();
    let r = estimate_fiducials(&locs, &spec).unwrap();
    let used: Vec<_> = r.fiducials.iter().filter(|f| f.used).collect();
    assert_eq!((r.fiducials.len(), used.len()), (3, 3), "{:?}", r.fiducials);
    let limit = BEAD_SIGMA / (3.0 * PRESENCE * spec.smooth_frames as f64).sqrt();
    let (rms, worst) = errors(&r.drift);
    eprintln!(
        "{} localizations, link radius {:.0} nm: drift error {rms:.3} nm rms (σ/√(n·W) = {limit:.3} nm), worst {worst:.3} nm; fiducial precision {:?}",
        locs.len(),
        r.link_radius_nm,
        used.iter().map(|f| format!("{:.2}", f.precision_nm)).collect::<Vec<_>>()
    );
    assert!(rms < 1.5 * limit, "drift error {rms:.3} nm rms, limit {limit:.3}");
    // The ends (one-sided windows) and the zero at frame 0 are noisier.
    assert!(worst < 8.0 * limit, "worst {worst:.3} nm");
    for f in &used {
        assert!((f.precision_nm / BEAD_SIGMA - 1.0).abs() < 0.1, "{f:?}");
        assert!(f.presence > 0.9, "{f:?}");
    }
    // Every bead localization is a fiducial row; no site's is.
    assert!(r.fiducial_rows.iter().all(|&i| locs[i].photons > 10_000.0));
    let beads = locs.iter().filter(|l| l.photons > 10_000.0).count();
    assert!(r.fiducial_rows.len() as f64 > 0.999 * beads as f64);
}

#[test]
fn a_loose_bead_is_rejected() {
    let locs = table(8, true);
    let spec = FiducialSpec::default();
    let r = estimate_fiducials(&locs, &spec).unwrap();
    assert_eq!(r.fiducials.len(), 4);
    let rejected: Vec<_> = r.fiducials.iter().filter(|f| !f.used).collect();
    assert_eq!(rejected.len(), 1, "{:?}", r.fiducials);
    assert!((rejected[0].x_nm - 5000.0).abs() < 300.0, "{:?}", rejected[0]);
    let limit = BEAD_SIGMA / (3.0 * PRESENCE * spec.smooth_frames as f64).sqrt();
    let (rms, _) = errors(&r.drift);
    assert!(rms < 1.5 * limit, "drift error {rms:.3} nm rms, limit {limit:.3}");
}

#[test]
fn no_fiducial_is_a_clear_error() {
    let locs: Vec<Localization> = table(9, false).into_iter().filter(|l| l.photons < 10_000.0).collect();
    let e = estimate_fiducials(&locs, &FiducialSpec::default())
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("no fiducial found") && !e.contains('\n'), "{e}");
    let e = estimate_fiducials(
        &locs,
        &FiducialSpec {
            min_presence: 1.5,
            ..FiducialSpec::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--min-presence"), "{e}");
    assert!(estimate_fiducials(&[], &FiducialSpec::default()).is_err());
}
