//! Detector throughput on a 512×512 frame with ~50 spots on background
//! 10–100 e⁻: `cargo bench -p smlm-detect`.

use smlm_detect::dog::DogFilter;
use smlm_detect::{DetectConfig, DetectInput, Detector};

fn frame(w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut s = 99u64;
    let mut u = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let bg = 50.0;
    let mut d = vec![0.0f32; w * h];
    let spots: Vec<(f64, f64, f64)> = (0..50)
        .map(|_| {
            (
                8.0 + (w as f64 - 16.0) * u(),
                8.0 + (h as f64 - 16.0) * u(),
                500.0 + 4500.0 * u(),
            )
        })
        .collect();
    for y in 0..h {
        for x in 0..w {
            let mut mu = bg;
            for &(sx, sy, n) in &spots {
                let (dx, dy) = (x as f64 + 0.5 - sx, y as f64 + 0.5 - sy);
                let r2 = dx * dx + dy * dy;
                if r2 < 64.0 {
                    mu += n / (2.0 * std::f64::consts::PI * 1.96) * (-r2 / 3.92).exp();
                }
            }
            let z = (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
            d[y * w + x] = (mu + (mu + 2.0).sqrt() * z) as f32;
        }
    }
    let noise = d.iter().map(|&v| 2.0 + v.max(0.0) + 1.0).collect();
    (d, noise)
}

#[divan::bench]
fn detect_512(bencher: divan::Bencher) {
    let (w, h) = (512, 512);
    let (d, noise) = frame(w, h);
    let bl = vec![false; w * h];
    let mut det = Detector::new(DetectConfig {
        psf_sigma_px: 1.4,
        ..DetectConfig::default()
    });
    let mut out = Vec::new();
    bencher.bench_local(|| {
        out.clear();
        let input = DetectInput {
            width: w,
            height: h,
            d_e: &d,
            noise_e2: &noise,
            blemish_idx: &[],
            blemish: &bl,
            fill_var_e2: 2.0,
            min_noise_e2: 3.0,
        };
        det.detect(&input, &mut out);
        divan::black_box(out.len())
    });
}

#[divan::bench(args = [128, 512, 2048])]
fn dog_only(bencher: divan::Bencher, side: usize) {
    let (d, _) = frame(side, 64);
    let k1 = smlm_core::filter::gaussian_kernel(1.4, 3.0);
    let k2 = smlm_core::filter::gaussian_kernel(3.5, 3.0);
    let mut f = DogFilter::new(k1, k2);
    let mut out = vec![0.0; side * 64];
    bencher
        .counter(divan::counter::ItemsCount::new(side * 64))
        .bench_local(|| {
            f.apply(&d, side, 64, &mut out);
            divan::black_box(out[7])
        });
}

fn main() {
    divan::main();
}
