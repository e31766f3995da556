//! 3-D localization end to end: a movie of astigmatic emitters at random z
//! over ±400 nm (fixed seeds), localized with the calibration that made it.

use rand::{RngExt, SeedableRng};
use smlm_core::{Localization, MemorySource, TruthRow};
use smlm_fit::{Astig3d, AstigCalibration, DefocusCurve};
use smlm_pipeline::eval::match_locs;
use smlm_pipeline::LocalizeConfig;
use smlm_sim::{CameraSpec, SimCamera};

fn calibration() -> AstigCalibration {
    let c = |c_nm| DefocusCurve {
        sigma0_px: 1.2,
        c_nm,
        d_nm: 400.0,
        a: 0.05,
        b: 0.02,
    };
    AstigCalibration {
        x: c(-200.0),
        y: c(200.0),
        z_range_nm: (-600.0, 600.0),
    }
}

#[test]
fn astigmatic_movies_localize_in_3d_at_the_crlb() {
    let (w, h, frames) = (96usize, 96usize, 120usize);
    let cal = calibration();
    let cfg = LocalizeConfig {
        threads: 2,
        psf3d: Some(smlm_pipeline::psf3d::Psf3d::Astig(cal)),
        roi_half_size: LocalizeConfig::auto_roi_half_size(cal.max_sigma_px()),
        psf_sigma_nm: 1.45 * 70.0,
        ..LocalizeConfig::default()
    };
    let cam = SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        seed: 21,
        ..CameraSpec::default()
    });
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(22);
    let mut model = Astig3d::exact(cal.x, cal.y, cal.z_range_nm);
    const R: usize = 9;
    let side = 2 * R + 1;
    let (mut mu, mut spot, mut raw) = (vec![0.0; w * h], vec![0.0; side * side], vec![0u16; w * h]);
    let (mut movie, mut truth) = (Vec::new(), Vec::new());
    for f in 0..frames {
        mu.iter_mut().for_each(|v| *v = 10.0);
        // A grid of emitters 16 px apart, each at a new z every frame.
        for gy in 0..5 {
            for gx in 0..5 {
                let (x, y) = (
                    16.0 + 16.0 * gx as f64 + rng.random::<f64>(),
                    16.0 + 16.0 * gy as f64 + rng.random::<f64>(),
                );
                let z = -400.0 + 800.0 * rng.random::<f64>();
                let (c0, r0) = (x as usize - R, y as usize - R);
                model.render(&[x - c0 as f64, y - r0 as f64, 2000.0, 0.0, z], side, side, &mut spot);
                for r in 0..side {
                    for c in 0..side {
                        mu[(r0 + r) * w + c0 + c] += spot[r * side + c];
                    }
                }
                truth.push((
                    TruthRow {
                        frame: f,
                        x_nm: x * 70.0,
                        y_nm: y * 70.0,
                        photons: 2000.0,
                        background: 10.0,
                        z_nm: Some(z),
                    },
                    z,
                ));
            }
        }
        cam.expose(&mu, &mut rng, &mut raw);
        movie.push(raw.iter().map(|&v| v as f32).collect());
    }
    let mut src = MemorySource {
        width: w,
        height: h,
        frames: movie,
    };
    let roi = cam.measured().for_roi(0, 0, w, h).unwrap();
    let mut locs: Vec<Localization> = Vec::new();
    smlm_pipeline::localize(&mut src, &roi, &cfg, &mut locs, |_, _| {}).unwrap();
    let rows: Vec<TruthRow> = truth.iter().map(|t| t.0).collect();
    let (pairs, det) = match_locs(&rows, &locs, 70.0);
    let k = pairs.len() as f64;
    let (mut s, mut ss, mut crlb2) = (0.0, 0.0, 0.0);
    for &(i, j) in &pairs {
        let e = locs[j].z_nm - truth[i].1;
        s += e;
        ss += e * e;
        crlb2 += locs[j].crlb_z_nm.powi(2);
    }
    let (bias, rmse, crlb) = (s / k, (ss / k).sqrt(), (crlb2 / k).sqrt());
    let se = ((ss / k - bias * bias) / k).sqrt();
    eprintln!(
        "3-D: recall {:.3}, precision {:.3}; z RMSE {rmse:.1} nm, rms CRLB {crlb:.1} nm (×{:.3}), z bias {bias:+.2} ± {se:.2} nm",
        det.recall(),
        det.precision(),
        rmse / crlb
    );
    assert!(det.recall() >= 0.98 && det.precision() >= 0.98, "{det:?}");
    // Over n fits the RMSE ratio scatters by ~1/√(2n).
    assert!(
        rmse / crlb <= 1.10 * (1.0 + 3.0 / (2.0 * k).sqrt()),
        "z RMSE/CRLB {}",
        rmse / crlb
    );
    assert!(bias.abs() < 2.0 + 3.0 * se, "z bias {bias} ± {se}");
    assert!(locs.iter().all(|l| l.z_nm.is_finite() && l.unc_z_nm.is_finite()));
}
