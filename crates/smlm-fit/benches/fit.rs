//! Fit kernel throughput: 11×11 ROI, 5 parameters, WLS and MLE.
//! `cargo bench -p smlm-fit` — fits/s = 1 / (time per fit).

use smlm_fit::{fit, FitBatch, Gauss2d, LmConfig, Mle, PsfModel, Roi, Wls};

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

fn main() {
    divan::main();
}
