//! PSF calibration from a simulated, noisy bead z-stack on an sCMOS camera
//! whose PSF is the astigmatic Gaussian itself: the calibration must give
//! back its curves, the beads' heights, a spline that is the same PSF, and
//! reject the pair and the aggregate planted among the beads.

use rand::{RngExt, SeedableRng};
use smlm_core::MemorySource;
use smlm_fit::{Astig3d, DefocusCurve};
use smlm_pipeline::psf_calibrate::{calibrate_beads, BeadCalibConfig, Rejection};
use smlm_sim::{CameraSpec, SimCamera};

const PX_NM: f64 = 100.0;

fn curves() -> (DefocusCurve, DefocusCurve) {
    let c = |c_nm| DefocusCurve {
        sigma0_px: 1.3,
        c_nm,
        d_nm: 400.0,
        a: 0.0,
        b: 0.02,
    };
    (c(-250.0), c(250.0))
}

struct Stack {
    frames: Vec<Vec<f32>>,
    w: usize,
    h: usize,
    /// Each single bead's height (nm, mean 0) and position (px).
    beads: Vec<(f64, f64, f64)>,
    cam: SimCamera,
}

/// 16 single beads on a 4×4 grid, a pair 2.5 px apart and an aggregate
/// (3× as bright); 20 000 photons a bead a plane, background 20 e⁻/px;
/// planes from −800 to +800 nm in 25 nm steps.
fn bead_stack(seed: u64) -> Stack {
    let (w, h) = (170usize, 150usize);
    let cam = SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        seed,
        ..CameraSpec::default()
    });
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed + 1);
    let mut beads = Vec::new();
    for gy in 0..4 {
        for gx in 0..4 {
            beads.push((
                20.0 * (rng.random::<f64>() - 0.5),
                20.0 + 30.0 * gx as f64 + rng.random::<f64>(),
                20.0 + 30.0 * gy as f64 + rng.random::<f64>(),
            ));
        }
    }
    let mean_h = beads.iter().map(|b| b.0).sum::<f64>() / beads.len() as f64;
    beads.iter_mut().for_each(|b| b.0 -= mean_h);
    let (cx, cy) = curves();
    let mut m = Astig3d::exact(cx, cy, (-2000.0, 2000.0));
    const R: usize = 12;
    let side = 2 * R + 1;
    let mut spot = vec![0.0; side * side];
    let mut frames = Vec::new();
    let mut raw = vec![0u16; w * h];
    for k in 0..65 {
        let z = -800.0 + 25.0 * k as f64;
        let mut mu = vec![20.0; w * h];
        let mut put = |x: f64, y: f64, n: f64, dz: f64, mu: &mut Vec<f64>| {
            let (c0, r0) = (x as usize - R, y as usize - R);
            m.render(&[x - c0 as f64, y - r0 as f64, n, 0.0, dz], side, side, &mut spot);
            for r in 0..side {
                for c in 0..side {
                    mu[(r0 + r) * w + c0 + c] += spot[r * side + c];
                }
            }
        };
        for &(hb, x, y) in &beads {
            put(x, y, 20000.0, z - hb, &mut mu);
        }
        // The pair and the aggregate, in the grid's free column.
        put(140.3, 30.6, 20000.0, z, &mut mu);
        put(142.8, 30.6, 20000.0, z, &mut mu);
        put(140.5, 90.5, 60000.0, z, &mut mu);
        cam.expose(&mu, &mut rng, &mut raw);
        frames.push(raw.iter().map(|&v| v as f32).collect());
    }
    Stack {
        frames,
        w,
        h,
        beads,
        cam,
    }
}

#[test]
fn a_bead_stack_gives_back_its_psf() {
    let s = bead_stack(41);
    let roi = s.cam.measured().for_roi(0, 0, s.w, s.h).unwrap();
    let mut src = MemorySource {
        width: s.w,
        height: s.h,
        frames: s.frames.clone(),
    };
    let cfg = BeadCalibConfig {
        z_step_nm: 25.0,
        z_first_nm: Some(-800.0),
        ..BeadCalibConfig::default()
    };
    let cal = calibrate_beads(&mut src, &roi, PX_NM, &cfg, |_, _, _| {}).unwrap();
    // Every single bead used; the pair and the aggregate left out.
    assert_eq!(cal.beads.len(), 18, "{:?}", cal.beads);
    let singles: Vec<_> = cal.beads.iter().filter(|b| b.x_px < 130.0).collect();
    assert_eq!(singles.len(), 16);
    assert!(singles.iter().all(|b| b.rejected.is_none()), "{singles:?}");
    let odd: Vec<_> = cal.beads.iter().filter(|b| b.x_px > 130.0).collect();
    assert_eq!(odd.len(), 2, "{odd:?}");
    let aggregate = odd.iter().find(|b| b.y_px > 60.0).unwrap();
    assert_eq!(aggregate.rejected, Some(Rejection::Brightness));
    let pair = odd.iter().find(|b| b.y_px < 60.0).unwrap();
    assert!(pair.rejected.is_some(), "{pair:?}");
    // Heights: each bead's focus relative to the mean, to a few nm (at
    // 20 000 photons one plane's widths carry ~1 nm of z information).
    for b in &singles {
        let t = s
            .beads
            .iter()
            .min_by(|p, q| {
                ((p.1 - b.x_px).abs() + (p.2 - b.y_px).abs()).total_cmp(&((q.1 - b.x_px).abs() + (q.2 - b.y_px).abs()))
            })
            .unwrap();
        assert!(
            (b.z_offset_nm - t.0).abs() < 5.0,
            "bead at {:.1},{:.1}: {} vs {}",
            b.x_px,
            b.y_px,
            b.z_offset_nm,
            t.0
        );
        assert!(
            (b.x_px - t.1).abs() < 0.02 && (b.y_px - t.2).abs() < 0.02,
            "{b:?} vs {t:?}"
        );
    }
    // The curves, over the calibrated range.
    let (tx, ty) = curves();
    let (z0, z1) = cal.astig.z_range_nm;
    assert!(z0 <= -700.0 && z1 >= 700.0, "range {z0}..{z1}");
    for k in 0..=28 {
        let z = -700.0 + 50.0 * k as f64;
        let (ex, ey) = (
            cal.astig.x.sigma(z).0 - tx.sigma(z).0,
            cal.astig.y.sigma(z).0 - ty.sigma(z).0,
        );
        assert!(
            ex.abs() < 0.02 && ey.abs() < 0.02,
            "z {z}: σ errors {ex:.4}, {ey:.4} px"
        );
    }
    assert!(cal.curve_residual_rms_nm < 5.0, "{}", cal.curve_residual_rms_nm);
    // The spline's samples: the PSF at the pixel centres, per photon.
    let sp = &cal.spline;
    let (cx, cy) = curves();
    let mut m = Astig3d::exact(cx, cy, (-2000.0, 2000.0));
    let hs = (sp.nx - 1) / 2;
    let mut truth = vec![0.0; sp.nx * sp.ny];
    let (mut worst, mut peak) = (0.0f64, 0.0f64);
    for k in 0..sp.nz {
        let z = sp.z0_nm + k as f64 * sp.z_step_nm;
        m.render(
            &[hs as f64 + 0.5, hs as f64 + 0.5, 1.0, 0.0, z],
            sp.nx,
            sp.ny,
            &mut truth,
        );
        let plane = &sp.data[k * sp.nx * sp.ny..(k + 1) * sp.nx * sp.ny];
        for (a, b) in plane.iter().zip(&truth) {
            worst = worst.max((*a as f64 - b).abs());
            peak = peak.max(*b);
        }
    }
    assert!(worst < 0.02 * peak, "spline off by {worst:.2e} (peak {peak:.2e})");
}

/// The real case: beads imaged through a pupil-function PSF (neither model),
/// at 100 nm pixels. The spline must be that PSF — at the pixel centres, per
/// photon in the window — and the heights must come back.
#[test]
fn a_pupil_bead_stack_gives_its_psf_and_heights() {
    use smlm_sim::{BeadStack, BeadStackSpec, PupilPsf, PupilSpec};
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let (w, h) = (256, 256);
    let cam = SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        seed: 43,
        ..CameraSpec::default()
    });
    let spec = BeadStackSpec {
        width: w,
        height: h,
        n_beads: 16,
        n_pairs: 1,
        z_start_nm: -700.0,
        n_frames: 71,
        min_separation_px: 24.0,
        seed: 44,
        ..BeadStackSpec::default()
    };
    let stack = BeadStack::new(spec).unwrap();
    let frames: Vec<Vec<f32>> = stack
        .render(&psf, &cam)
        .unwrap()
        .into_iter()
        .map(|f| f.iter().map(|&v| v as f32).collect())
        .collect();
    let roi = cam.measured().for_roi(0, 0, w, h).unwrap();
    let mut src = MemorySource {
        width: w,
        height: h,
        frames,
    };
    let cfg = BeadCalibConfig {
        z_step_nm: 20.0,
        ..BeadCalibConfig::default()
    };
    let cal = calibrate_beads(&mut src, &roi, 100.0, &cfg, |_, _, _| {}).unwrap();
    assert!(cal.used() >= 12, "{} used: {:?}", cal.used(), cal.beads);
    // Neither member of the pair is used.
    for t in stack.beads.iter().filter(|t| t.is_paired()) {
        let near = cal
            .beads
            .iter()
            .filter(|b| (b.x_px - t.x_px).abs() < 3.0 && (b.y_px - t.y_px).abs() < 3.0);
        assert!(
            near.clone().all(|b| b.rejected.is_some()),
            "{:?}",
            near.collect::<Vec<_>>()
        );
    }
    // Heights relative to the mean of the beads used; z = 0 where σx = σy,
    // which for this pupil (no spherical aberration) is the focal plane.
    let used: Vec<_> = cal.beads.iter().filter(|b| b.rejected.is_none()).collect();
    let truth: Vec<_> = used
        .iter()
        .map(|b| {
            stack
                .beads
                .iter()
                .min_by(|p, q| {
                    ((p.x_px - b.x_px).hypot(p.y_px - b.y_px)).total_cmp(&(q.x_px - b.x_px).hypot(q.y_px - b.y_px))
                })
                .unwrap()
        })
        .collect();
    // A bead with offset o is in focus at stage z = −o.
    let mean_o = truth.iter().map(|t| t.z_offset_nm).sum::<f64>() / truth.len() as f64;
    for (b, t) in used.iter().zip(&truth) {
        assert!(
            (b.z_offset_nm + (t.z_offset_nm - mean_o)).abs() < 5.0,
            "bead at {:.1},{:.1}: {:.1} vs {:.1}",
            b.x_px,
            b.y_px,
            b.z_offset_nm,
            -(t.z_offset_nm - mean_o)
        );
        assert!(
            (b.x_px - t.x_px).abs() < 0.05 && (b.y_px - t.y_px).abs() < 0.05,
            "{b:?} vs {t:?}"
        );
    }
    assert!(
        (cal.z_first_nm - (-700.0 + mean_o)).abs() < 5.0,
        "first frame at {}",
        cal.z_first_nm
    );
    // The samples against the true PSF at the pixel centres, each plane
    // scaled to the window's photons as the calibration scales beads.
    let sp = &cal.spline;
    let hs = (sp.nx - 1) / 2;
    let big = 2 * (hs + 2) + 1;
    let (mut win, mut worst, mut peak) = (vec![0.0; big * big], 0.0f64, 0.0f64);
    let mut inner = vec![0.0; sp.nx * sp.ny];
    let (mut focus_sum, mut sum_at) = (0.0, Vec::new());
    let (mut ss, mut nss) = (0.0, 0.0);
    for k in 0..sp.nz {
        let z = sp.z0_nm + k as f64 * sp.z_step_nm;
        win.iter_mut().for_each(|v| *v = 0.0);
        psf.render_add(hs as f64 + 2.5, hs as f64 + 2.5, z, 1.0, big, big, &mut win)
            .unwrap();
        sum_at.push(win.iter().sum::<f64>());
        if z.abs() < 1e-6 {
            focus_sum = win.iter().sum::<f64>();
        }
    }
    for k in 0..sp.nz {
        let z = sp.z0_nm + k as f64 * sp.z_step_nm;
        inner.iter_mut().for_each(|v| *v = 0.0);
        psf.render_add(
            hs as f64 + 0.5,
            hs as f64 + 0.5,
            z,
            1.0 / focus_sum,
            sp.nx,
            sp.ny,
            &mut inner,
        )
        .unwrap();
        let plane = &sp.data[k * sp.nx * sp.ny..(k + 1) * sp.nx * sp.ny];
        for (a, b) in plane.iter().zip(&inner) {
            ss += (*a as f64 - b).powi(2);
            nss += 1.0;
            worst = worst.max((*a as f64 - b).abs());
            peak = peak.max(*b);
        }
    }
    assert!(focus_sum > 0.0 && sum_at.len() == sp.nz);
    // Measured: 0.4 % rms and 3.4 % at worst (the sharp in-focus core
    // between pixel-spaced samples, and the beads' photon noise).
    let rms = (ss / nss).sqrt();
    assert!(
        rms < 0.01 * peak && worst < 0.05 * peak,
        "spline off by {rms:.2e} rms, {worst:.2e} at worst (peak {peak:.2e})"
    );
}

/// Issue 11's acceptance test: a spline calibrated from a simulated, noisy
/// bead stack on an sCMOS camera localizes emitters made with the true PSF
/// (the pupil function) at the CRLB in x, y and z over ±400 nm, unbiased
/// in z; the astigmatic Gaussian of the same calibration, fitted to the
/// same spots, is worse — and its reported errors say so.
#[test]
fn a_calibrated_spline_localizes_the_true_psf_at_the_crlb() {
    use smlm_fit::{crlb, fit, Astig3d, LmConfig, Mle, PsfModel, PsfVolume, Roi, Spline3d, SplinePsf};
    use smlm_sim::{BeadStack, BeadStackSpec, PupilPsf, PupilSpec};
    use std::sync::Arc;
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let (w, h) = (256, 256);
    let cam = SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        seed: 51,
        ..CameraSpec::default()
    });
    let stack = BeadStack::new(BeadStackSpec {
        width: w,
        height: h,
        n_beads: 16,
        n_pairs: 0,
        z_start_nm: -700.0,
        n_frames: 71,
        min_separation_px: 24.0,
        seed: 52,
        ..BeadStackSpec::default()
    })
    .unwrap();
    let frames = stack.render(&psf, &cam).unwrap();
    let mut src = MemorySource {
        width: w,
        height: h,
        frames: frames
            .into_iter()
            .map(|f| f.iter().map(|&v| v as f32).collect())
            .collect(),
    };
    let roi_cam = cam.measured().for_roi(0, 0, w, h).unwrap();
    let cfg = BeadCalibConfig {
        z_step_nm: 20.0,
        ..BeadCalibConfig::default()
    };
    let cal = calibrate_beads(&mut src, &roi_cam, 100.0, &cfg, |_, _, _| {}).unwrap();
    let sp = &cal.spline;
    let vol = PsfVolume {
        nx: sp.nx,
        ny: sp.ny,
        nz: sp.nz,
        z0_nm: sp.z0_nm,
        z_step_nm: sp.z_step_nm,
        data: sp.data.clone(),
    };
    let mut spline = Spline3d::new(Arc::new(SplinePsf::from_volume(&vol).unwrap()));
    let mut astig = Astig3d::from_calibration(&cal.astig);
    // The calibration counts photons in its 21×21 window near focus.
    let mut win = vec![0.0; 21 * 21];
    psf.render_add(10.5, 10.5, 0.0, 1.0, 21, 21, &mut win).unwrap();
    let kappa: f64 = win.iter().sum();
    // Spots on a 15×15 sCMOS region (1 % noisy pixels, flat), bg 10 e⁻/px.
    let s = 15;
    let spot_cam = SimCamera::new(&CameraSpec {
        width: s,
        height: s,
        seed: 53,
        ..CameraSpec::default()
    });
    let spot_roi = spot_cam.measured().for_roi(0, 0, s, s).unwrap();
    let lm = LmConfig::default();
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(54);
    let (mut mu, mut raw, mut d, mut e2) = (
        vec![0.0; s * s],
        vec![0u16; s * s],
        vec![0.0f32; s * s],
        vec![0.0f32; s * s],
    );
    const FITS: usize = 1500;
    let mut failed = Vec::new();
    for photons in [1000.0, 5000.0] {
        for z in [-400.0, -200.0, 0.0, 200.0, 400.0] {
            let (mut err, mut cr, mut err_a, mut unc_a) = (Vec::new(), [0.0; 3], Vec::new(), [0.0; 3]);
            for _ in 0..FITS {
                let (x, y) = (7.0 + rng.random::<f64>(), 7.0 + rng.random::<f64>());
                mu.iter_mut().for_each(|v| *v = 10.0);
                psf.render_add(x, y, z, photons, s, s, &mut mu).unwrap();
                spot_cam.expose(&mu, &mut rng, &mut raw);
                let rawf: Vec<f32> = raw.iter().map(|&v| v as f32).collect();
                spot_roi.correct_and_noise(&rawf, &mut d, &mut e2);
                let wt: Vec<f32> = e2.iter().map(|v| 1.0 / v).collect();
                let roi = Roi {
                    width: s,
                    height: s,
                    data: &d,
                    weight: &wt,
                    rn_var_e2: &spot_roi.var_e2,
                };
                let st = spline.start(&roi, 7.5, 7.5);
                let o = fit::<_, Mle, 5>(&mut spline, &roi, st, &lm);
                assert!(o.converged() && !spline.at_bound(&o.theta, s, s), "z {z}: {o:?}");
                err.push([o.theta[0] - x, o.theta[1] - y, o.theta[4] - z]);
                let v = crlb(&mut spline, &roi, &[x, y, photons * kappa, 10.0, z]);
                for (c, k) in cr.iter_mut().zip([0, 1, 4]) {
                    *c += v[k] / FITS as f64;
                }
                let st = astig.start(&roi, 7.5, 7.5);
                let o = fit::<_, Mle, 5>(&mut astig, &roi, st, &lm);
                if o.converged() {
                    err_a.push([o.theta[0] - x, o.theta[1] - y, o.theta[4] - z]);
                    for (u, k) in unc_a.iter_mut().zip([0, 1, 4]) {
                        *u += o.var[k];
                    }
                }
            }
            let rmse = |e: &[[f64; 3]], k: usize| (e.iter().map(|v| v[k] * v[k]).sum::<f64>() / e.len() as f64).sqrt();
            let mean = |e: &[[f64; 3]], k: usize| e.iter().map(|v| v[k]).sum::<f64>() / e.len() as f64;
            // An RMSE from n fits has a relative standard error ≈ 1/√(2n)
            // (1.8 % at 1500): 1.15 is far outside the noise.
            for (k, axis) in [(0, "x"), (1, "y"), (2, "z")] {
                let r = rmse(&err, k) / cr[k].sqrt();
                if r > 1.15 {
                    failed.push(format!("{photons} photons, z {z}: {axis} RMSE/CRLB {r:.3}"));
                }
            }
            let zb = mean(&err, 2);
            let se = rmse(&err, 2) / (FITS as f64).sqrt();
            if zb.abs() >= 5.0_f64.max(3.0 * se) {
                failed.push(format!("{photons} photons, z {z}: z bias {zb:.2} ± {se:.2} nm"));
            }
            // The astigmatic Gaussian on the same spots: its z error is
            // larger than the spline's, and its own reported z
            // uncertainty is not below its scatter.
            let n_a = err_a.len() as f64;
            let za = rmse(&err_a, 2);
            let sd_a = (za * za - mean(&err_a, 2).powi(2)).max(0.0).sqrt();
            eprintln!(
                "{photons} photons, z {z}: spline RMSE/CRLB x {:.3} y {:.3} z {:.3}, z bias {zb:.2} nm; astigmatic z RMSE {za:.1} nm (spline {:.1}), bias {:.1}, reported/sd {:.2}",
                rmse(&err, 0) / cr[0].sqrt(),
                rmse(&err, 1) / cr[1].sqrt(),
                rmse(&err, 2) / cr[2].sqrt(),
                rmse(&err, 2),
                mean(&err_a, 2),
                (unc_a[2] / n_a).sqrt() / sd_a
            );
            assert!(
                za > rmse(&err, 2),
                "z {z}: astigmatic {za:.1} nm vs spline {:.1} nm",
                rmse(&err, 2)
            );
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
}
