//! Fit kernel throughput: 11×11 ROI, 5 parameters, WLS and MLE; and the
//! 3-D models (astigmatic Gaussian, cubic spline) against the 2-D Gaussian.
//! `cargo bench -p smlm-fit` — fits/s = 1 / (time per fit; the start
//! values are part of it).

use smlm_fit::batch::GenericLanes;
use smlm_fit::{
    fit, Astig3d, DefocusCurve, Estimator, FitBatch, Gauss2d, LaneModel, LmConfig, Mle, PsfModel, PsfVolume, Roi,
    Spline3d, Wls,
};

struct Set {
    data: Vec<Vec<f32>>,
    noise: Vec<Vec<f32>>,
    rn: Vec<f32>,
}

/// 256 noisy spots (1000–5000 photons, background 10–100 e⁻) from a fixed seed.
fn spots() -> Set {
    let (w, h) = (11, 11);
    let mut m = Gauss2d::new(1.4);
    let mut mu = vec![0.0; w * h];
    let mut s = 12345u64;
    let mut u = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let rn = vec![2.25f32; w * h];
    let (mut data, mut noise) = (Vec::new(), Vec::new());
    for _ in 0..256 {
        let t = [5.0 + u(), 5.0 + u(), 1000.0 + 4000.0 * u(), 10.0 + 90.0 * u(), 1.4];
        m.render(&t, w, h, &mut mu);
        let d: Vec<f32> = mu
            .iter()
            .map(|&v| {
                // Normal approximation to Poisson + read noise (enough for timing).
                let z = (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
                (v + (v + 2.25).sqrt() * z) as f32
            })
            .collect();
        noise.push(d.iter().map(|&x| 1.0 / (2.25 + x.max(0.0) + 1.0)).collect());
        data.push(d);
    }
    Set { data, noise, rn }
}

#[divan::bench(args = ["wls", "mle"], sample_count = 100, sample_size = 256)]
fn fit_11x11(bencher: divan::Bencher, est: &str) {
    let set = spots();
    let mut m = Gauss2d::new(1.4);
    let cfg = LmConfig::default();
    let mut k = 0;
    bencher.bench_local(|| {
        let i = k % set.data.len();
        k += 1;
        let roi = Roi {
            width: 11,
            height: 11,
            data: &set.data[i],
            weight: &set.noise[i],
            rn_var_e2: &set.rn,
        };
        let start = m.start(&roi, 5.5, 5.5);
        let o = if est == "wls" {
            fit::<_, Wls, 5>(&mut m, &roi, start, &cfg)
        } else {
            fit::<_, Mle, 5>(&mut m, &roi, start, &cfg)
        };
        divan::black_box(o.theta[0])
    });
}

/// The same 256 fits through the batched fitter (8 lanes, refilled):
/// time per sample / 256 = time per fit.
#[divan::bench(args = ["wls", "mle"], sample_count = 100)]
fn fit_11x11_batched_256(bencher: divan::Bencher, est: &str) {
    let set = spots();
    let m = Gauss2d::new(1.4);
    let cfg = LmConfig::default();
    let mut batch = FitBatch::new(11, 11);
    bencher.bench_local(|| {
        let mut next = 0;
        let mut sum = 0.0;
        loop {
            while batch.has_room() && next < set.data.len() {
                let roi = Roi {
                    width: 11,
                    height: 11,
                    data: &set.data[next],
                    weight: &set.noise[next],
                    rn_var_e2: &set.rn,
                };
                let (start, bounds) = (m.start(&roi, 5.5, 5.5), smlm_fit::PositionBox::roi(11, 11));
                if est == "wls" {
                    batch.push::<Wls>(next, &m, &roi, start, bounds);
                } else {
                    batch.push::<Mle>(next, &m, &roi, start, bounds);
                }
                next += 1;
            }
            if batch.is_empty() {
                break;
            }
            if est == "wls" {
                batch.step::<Wls>(&m, &cfg, |_, o| sum += o.theta[0]);
            } else {
                batch.step::<Mle>(&m, &cfg, |_, o| sum += o.theta[0]);
            }
        }
        divan::black_box(sum)
    });
}

/// The astigmatic calibration `smlm simulate --psf astigmatic` writes by
/// default: σ₀ 1.2 px, foci at ∓200 nm, depth 400 nm.
fn astig() -> Astig3d {
    let c = |c_nm| DefocusCurve {
        sigma0_px: 1.2,
        c_nm,
        d_nm: 400.0,
        a: 0.0,
        b: 0.0,
    };
    Astig3d::new(c(-200.0), c(200.0), (-600.0, 600.0))
}

/// The spline of the same astigmatic PSF: sampled at pixel centres in a
/// 21×21 window every 20 nm over ±700 nm (as `smlm calibrate psf` makes it).
fn spline() -> Spline3d {
    let mut a = astig();
    a.exact = true;
    let (half, nz) = (10usize, 71usize);
    let side = 2 * half + 1;
    let mut plane = vec![0.0; side * side];
    let mut data = Vec::new();
    for k in 0..nz {
        let z = -700.0 + 20.0 * k as f64;
        a.render(
            &[half as f64 + 0.5, half as f64 + 0.5, 1.0, 0.0, z],
            side,
            side,
            &mut plane,
        );
        data.extend(plane.iter().map(|&v| v as f32));
    }
    Spline3d::from_volume(&PsfVolume {
        nx: side,
        ny: side,
        nz,
        z0_nm: -700.0,
        z_step_nm: 20.0,
        data,
    })
    .expect("a valid volume")
}

/// 256 noisy 11×11 spots of 1000 photons on a background of 10 e⁻/px from
/// a fixed seed: the 2-D Gaussian (σ 1.4 px) or astigmatic at z over ±400 nm.
fn spots_1000(three_d: bool) -> Set {
    let (w, h) = (11, 11);
    let (mut g, mut a) = (Gauss2d::exact(1.4), astig());
    a.exact = true;
    let mut mu = vec![0.0; w * h];
    let mut s = 54321u64;
    let mut u = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let rn = vec![2.25f32; w * h];
    let (mut data, mut noise) = (Vec::new(), Vec::new());
    for _ in 0..256 {
        let (x, y) = (5.0 + u(), 5.0 + u());
        if three_d {
            a.render(&[x, y, 1000.0, 10.0, -400.0 + 800.0 * u()], w, h, &mut mu);
        } else {
            g.render(&[x, y, 1000.0, 10.0, 1.4], w, h, &mut mu);
        }
        let d: Vec<f32> = mu
            .iter()
            .map(|&v| {
                let z = (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
                (v + (v + 2.25).sqrt() * z) as f32
            })
            .collect();
        noise.push(d.iter().map(|&x| 1.0 / (2.25 + x.max(0.0) + 1.0)).collect());
        data.push(d);
    }
    Set { data, noise, rn }
}

fn roi_of(set: &Set, i: usize) -> Roi<'_> {
    Roi {
        width: 11,
        height: 11,
        data: &set.data[i],
        weight: &set.noise[i],
        rn_var_e2: &set.rn,
    }
}

/// One by one: start and fit of the next spot.
fn one_by_one<M: PsfModel<5>, E: Estimator>(bencher: divan::Bencher, mut m: M, set: Set) {
    let cfg = LmConfig::default();
    let mut k = 0;
    bencher.bench_local(|| {
        let roi = roi_of(&set, k % set.data.len());
        k += 1;
        let start = m.start(&roi, 5.5, 5.5);
        divan::black_box(fit::<_, E, 5>(&mut m, &roi, start, &cfg).theta[0])
    });
}

/// All 256 spots through the batch (8 lanes, refilled): time / 256 = time per fit.
fn batched<M: LaneModel<5>, E: Estimator>(bencher: divan::Bencher, m: M, set: Set) {
    let cfg = LmConfig::default();
    let mut batch = FitBatch::<M, 5>::new(11, 11);
    bencher.bench_local(|| {
        let (mut next, mut sum) = (0, 0.0);
        loop {
            while batch.has_room() && next < set.data.len() {
                let roi = roi_of(&set, next);
                let start = m.start(&roi, 5.5, 5.5);
                batch.push::<E>(next, &m, &roi, start, smlm_fit::PositionBox::roi(11, 11));
                next += 1;
            }
            if batch.is_empty() {
                break;
            }
            batch.step::<E>(&m, &cfg, |_, o| sum += o.theta[0]);
        }
        divan::black_box(sum)
    });
}

const CASES: [&str; 6] = [
    "gauss2d wls",
    "astig wls",
    "spline wls",
    "gauss2d mle",
    "astig mle",
    "spline mle",
];

/// The batched cases, and the astigmatic model through the generic lane
/// path (per-pixel μ and ∂μ/∂θ, no structure-aware override: what a model
/// such as the spline gets).
const BATCH_CASES: [&str; 8] = [
    "gauss2d wls",
    "astig wls",
    "astig generic wls",
    "spline wls",
    "gauss2d mle",
    "astig mle",
    "astig generic mle",
    "spline mle",
];

/// 2-D Gaussian and astigmatic 3-D fits, one by one, at 1000 photons and
/// background 10 e⁻/px (11×11).
#[divan::bench(args = CASES, sample_count = 100, sample_size = 256)]
fn psf_1000ph_11x11(bencher: divan::Bencher, case: &str) {
    match case {
        "gauss2d wls" => one_by_one::<_, Wls>(bencher, Gauss2d::new(1.4), spots_1000(false)),
        "gauss2d mle" => one_by_one::<_, Mle>(bencher, Gauss2d::new(1.4), spots_1000(false)),
        "astig wls" => one_by_one::<_, Wls>(bencher, astig(), spots_1000(true)),
        "spline wls" => one_by_one::<_, Wls>(bencher, spline(), spots_1000(true)),
        "spline mle" => one_by_one::<_, Mle>(bencher, spline(), spots_1000(true)),
        _ => one_by_one::<_, Mle>(bencher, astig(), spots_1000(true)),
    }
}

/// The same fits batched: time per sample / 256 = time per fit.
#[divan::bench(args = BATCH_CASES, sample_count = 100)]
fn psf_1000ph_11x11_batched_256(bencher: divan::Bencher, case: &str) {
    match case {
        "gauss2d wls" => batched::<_, Wls>(bencher, Gauss2d::new(1.4), spots_1000(false)),
        "gauss2d mle" => batched::<_, Mle>(bencher, Gauss2d::new(1.4), spots_1000(false)),
        "astig wls" => batched::<_, Wls>(bencher, astig(), spots_1000(true)),
        "astig mle" => batched::<_, Mle>(bencher, astig(), spots_1000(true)),
        "astig generic wls" => batched::<_, Wls>(bencher, GenericLanes(astig()), spots_1000(true)),
        "spline wls" => batched::<_, Wls>(bencher, spline(), spots_1000(true)),
        "spline mle" => batched::<_, Mle>(bencher, spline(), spots_1000(true)),
        _ => batched::<_, Mle>(bencher, GenericLanes(astig()), spots_1000(true)),
    }
}

fn main() {
    divan::main();
}
