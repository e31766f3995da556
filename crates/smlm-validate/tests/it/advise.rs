//! `advise` on a camera with 2 % of its pixels above 20 e⁻ read noise: the
//! paper's §4.5 says correction matters at 1000 photons / background 5 e⁻
//! and not at 6000 photons / background 200 e⁻.

use smlm_core::Camera;
use smlm_validate::advise::{advise, Conditions};

fn camera() -> Camera {
    let (w, h) = (128, 128);
    let n = w * h;
    let mut var = vec![1.5f32 * 1.5; n];
    // Every 50th pixel (2 %) gets 20–30 e⁻, spread evenly.
    let mut noisy = 0;
    for (i, v) in var.iter_mut().enumerate() {
        if i % 50 == 7 {
            let rn = 20.0 + 10.0 * ((i * 7919) % 97) as f32 / 96.0;
            *v = rn * rn;
            noisy += 1;
        }
    }
    assert!((noisy as f64 / n as f64 - 0.02).abs() < 0.001);
    Camera::from_maps(w, h, 0.5, vec![100.0; n], var, None, None).unwrap()
}

#[test]
fn correction_needed_for_dim_low_background_not_for_bright_high_background() {
    let cam = camera();
    let sigma = 230.0 / 2.354_820_045;
    let dim = advise(
        &cam,
        Conditions {
            photons: 1000.0,
            background: 5.0,
            pixel_size_nm: 70.0,
            psf_sigma_nm: sigma,
        },
        2,
    );
    eprintln!("{dim}");
    assert!(dim.read_noise_needed, "{dim}");
    assert!(dim.rn_affected_fraction > 0.2, "{}", dim.rn_affected_fraction);
    let bright = advise(
        &cam,
        Conditions {
            photons: 6000.0,
            background: 200.0,
            pixel_size_nm: 70.0,
            psf_sigma_nm: sigma,
        },
        2,
    );
    eprintln!("{bright}");
    assert!(!bright.read_noise_needed, "{bright}");
    // The report states the numbers behind the advice.
    let text = bright.to_string();
    assert!(text.contains("not needed") && text.contains("σx / σx,uniform"));
}
