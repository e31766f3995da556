//! Fit-kernel throughput and iteration counts on simulated 11×11 spots:
//! `cargo run --release -p smlm-fit --example fit_speed`.

use smlm_fit::{fit, Estimator, Gauss2d, LmConfig, Mle, PsfModel, Roi, Wls};
use std::time::Instant;

fn main() {
    let (w, h) = (11, 11);
    let mut m = Gauss2d::new(1.4);
    let mut mu = vec![0.0; w * h];
    let mut s = 12345u64;
    let mut u = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let rn = vec![2.25f32; w * h];
    let n = 20000;
    let (mut data, mut noise, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..n {
        let t = [5.0 + u(), 5.0 + u(), 1000.0 + 4000.0 * u(), 10.0 + 90.0 * u(), 1.4];
        m.render(&t, w, h, &mut mu);
        let d: Vec<f32> = mu
            .iter()
            .map(|&v| {
                let z = (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
                (v + (v + 2.25).sqrt() * z) as f32
            })
            .collect();
        noise.push(d.iter().map(|&x| 1.0 / (2.25 + x.max(0.0) + 1.0)).collect::<Vec<f32>>());
        data.push(d);
        truth.push(t);
    }
    run::<Wls>("wls", &mut m, &data, &noise, &rn, &truth);
    run::<Mle>("mle", &mut m, &data, &noise, &rn, &truth);
}

fn run<E: Estimator>(
    name: &str,
    m: &mut Gauss2d,
    data: &[Vec<f32>],
    noise: &[Vec<f32>],
    rn: &[f32],
    truth: &[[f64; 5]],
) {
    let cfg = LmConfig::default();
    for _round in 0..2 {
        let t0 = Instant::now();
        let (mut it, mut conv, mut se) = (0u64, 0, 0.0);
        for i in 0..data.len() {
            let roi = Roi {
                width: 11,
                height: 11,
                data: &data[i],
                weight: &noise[i],
                rn_var_e2: rn,
            };
            let start = m.start(&roi, 5.5, 5.5);
            let o = fit::<_, E, 5>(m, &roi, start, &cfg);
            it += o.iterations as u64;
            conv += o.converged() as usize;
            se += (o.theta[0] - truth[i][0]).powi(2);
        }
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "{name}: {:.0} fits/s ({:.2} µs/fit), {:.2} iterations/fit, {}/{} converged, rmse x {:.4} px",
            data.len() as f64 / dt,
            1e6 * dt / data.len() as f64,
            it as f64 / data.len() as f64,
            conv,
            data.len(),
            (se / data.len() as f64).sqrt()
        );
    }
}
