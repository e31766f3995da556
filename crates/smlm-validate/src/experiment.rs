//! One condition of a simulation study: an emitter at the centre of a small
//! sensor, many frames, fitted under a chosen camera correction.

use rand::RngExt;
use smlm_core::Camera;
use smlm_fit::{
    crlb, fit, Astig3d, AstigCalibration, Estimator, EstimatorKind, Gauss2d, LmConfig, Mle, PsfModel, Roi, Spline3d,
    SplinePsf, Wls,
};
use smlm_sim::{ScalarPsf, SimCamera};
use std::sync::Arc;

/// The true PSF of a condition.
#[derive(Debug, Clone)]
pub enum TruePsf {
    /// Pixel-integrated Gaussian of σ (nm): the fitted model is exact.
    Gaussian { sigma_nm: f64 },
    /// High-NA scalar PSF: the Gaussian fit is a model mismatch.
    Scalar(Arc<ScalarPsf>),
    /// The astigmatic 3-D Gaussian of a calibration, the emitter at `z_nm`;
    /// fitted with the same model (x, y, N, b, z).
    Astigmatic { cal: AstigCalibration, z_nm: f64 },
    /// A cubic-spline PSF, the emitter at `z_nm`; fitted with the same
    /// spline (x, y, N, b, z).
    Spline { psf: Arc<SplinePsf>, z_nm: f64 },
}

impl TruePsf {
    /// σ (nm) to start the fit from (the Gaussian of equal FWHM).
    pub fn sigma_nm(&self) -> f64 {
        match self {
            TruePsf::Gaussian { sigma_nm } => *sigma_nm,
            TruePsf::Scalar(p) => p.equivalent_sigma_nm(),
            // Not used by the 3-D fit (its widths come from z).
            TruePsf::Astigmatic { .. } | TruePsf::Spline { .. } => f64::NAN,
        }
    }
}

/// How the fit sees the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Correction {
    /// A sensor with uniform (median) properties, fitted with its maps.
    Uniform,
    /// The sCMOS sensor fitted with its maps (offset, variance, flat).
    Maps,
    /// The sCMOS sensor fitted with median offset and variance, no flat (the fallback).
    Medians,
    /// Medians, but the bad pixel flagged as a blemish (variance 10⁸ e⁻²).
    Blemish,
}

impl Correction {
    pub fn label(self) -> &'static str {
        match self {
            Correction::Uniform => "uniform sensor",
            Correction::Maps => "sCMOS corrected",
            Correction::Medians => "sCMOS uncorrected",
            Correction::Blemish => "blemish correction",
        }
    }
}

/// One simulated condition.
#[derive(Debug, Clone)]
pub struct Condition {
    pub photons: f64,
    /// Background (e⁻ per pixel).
    pub background: f64,
    pub pixel_size_nm: f64,
    pub psf: TruePsf,
    /// ROI half size (px): the sensor is (2h+1)².
    pub roi_half: usize,
    /// Read noise of every normal pixel (e⁻ rms); 0 = pure Poisson.
    pub read_noise_e: f64,
    pub gain_e_per_adu: f64,
    pub offset_adu: f64,
    /// A special pixel at (dx, dy) px from the emitter's pixel: read noise (e⁻) and excess offset (ADU).
    pub bad_pixel: Option<(i64, i64, f64, f64)>,
    /// Sensitivity variation (sd of the flat field) and independent sensor realizations.
    pub flat_sd: f64,
    pub sites: usize,
    /// Frames per site.
    pub frames: usize,
    pub estimator: EstimatorKind,
    pub seed: u64,
}

impl Default for Condition {
    fn default() -> Self {
        Condition {
            photons: 1000.0,
            background: 20.0,
            pixel_size_nm: 70.0,
            psf: TruePsf::Gaussian {
                sigma_nm: 230.0 / 2.354_820_045,
            },
            roi_half: 5,
            read_noise_e: 1.5,
            gain_e_per_adu: 0.5,
            offset_adu: 100.0,
            bad_pixel: None,
            flat_sd: 0.0,
            sites: 1,
            frames: 1000,
            estimator: EstimatorKind::Wls,
            seed: 1,
        }
    }
}

/// Errors of the fits of one condition (nm).
#[derive(Debug, Clone, Copy, Default)]
pub struct Outcome {
    pub n: usize,
    pub converged: usize,
    /// Precision: sd of x and y errors about each site's mean (pooled).
    pub sd_x_nm: f64,
    pub sd_y_nm: f64,
    /// Mean error over all fits.
    pub bias_x_nm: f64,
    pub bias_y_nm: f64,
    pub rmse_x_nm: f64,
    /// RMS over sites of each site's mean x error, less its sampling noise:
    /// the bias a fixed configuration shows (flat-field studies).
    pub site_bias_x_nm: f64,
    /// √(mean CRLB) of x at the true parameters (NaN for a mismatched PSF).
    pub crlb_x_nm: f64,
    /// 3-D conditions: sd and mean of the z errors and √(mean CRLB) of z
    /// (nm); NaN in 2-D.
    pub sd_z_nm: f64,
    pub bias_z_nm: f64,
    pub crlb_z_nm: f64,
}

impl Outcome {
    /// Relative standard error of a precision estimated from n fits.
    pub fn sd_rel_se(&self) -> f64 {
        1.0 / (2.0 * self.n.max(1) as f64).sqrt()
    }
}

/// Runs one condition under one correction.
pub fn run_condition(c: &Condition, corr: Correction) -> Outcome {
    match c.estimator {
        EstimatorKind::Wls => run_with::<Wls>(c, corr),
        EstimatorKind::Mle => run_with::<Mle>(c, corr),
    }
}

fn run_with<E: Estimator>(c: &Condition, corr: Correction) -> Outcome {
    match &c.psf {
        TruePsf::Astigmatic { cal, z_nm } => {
            let truth = Astig3d::exact(cal.x, cal.y, cal.z_range_nm);
            return run_3d::<E, _>(c, corr, Astig3d::from_calibration(cal), truth, *z_nm);
        }
        TruePsf::Spline { psf, z_nm } => {
            let m = Spline3d::new(psf.clone());
            return run_3d::<E, _>(c, corr, m.clone(), m, *z_nm);
        }
        _ => {}
    }
    let hs = c.roi_half;
    let s = 2 * hs + 1;
    let n = s * s;
    let p = c.pixel_size_nm;
    let sigma_px = c.psf.sigma_nm() / p;
    let mut model = Gauss2d::new(sigma_px);
    let mut truth_model = Gauss2d::exact(sigma_px);
    let lm = LmConfig::default();
    let (mut mu, mut raw, mut d, mut wgt) = (vec![0.0f64; n], vec![0u16; n], vec![0.0f32; n], vec![0.0f32; n]);
    let mut site_stats = Vec::new();
    let (mut all_x, mut all_y) = (Vec::new(), Vec::new());
    let mut crlb_sum = 0.0;
    let mut crlb_n = 0usize;
    let mut converged = 0;
    for site in 0..c.sites.max(1) {
        let sensor = make_sensor(c, corr, site as u64);
        let measured = sensor.measured();
        let fit_cam = fit_camera(c, corr, &measured);
        let roi_cam = fit_cam.for_roi(0, 0, s, s).expect("sizes match");
        let true_cam = measured.for_roi(0, 0, s, s).expect("sizes match");
        let mut rng = smlm_sim::stream(c.seed, 100 + site as u64, corr as u64);
        let (mut ex, mut ey) = (Vec::with_capacity(c.frames), Vec::with_capacity(c.frames));
        for _ in 0..c.frames {
            let x = hs as f64 + 0.5 + (rng.random::<f64>() - 0.5);
            let y = hs as f64 + 0.5 + (rng.random::<f64>() - 0.5);
            mu.iter_mut().for_each(|v| *v = c.background);
            match &c.psf {
                TruePsf::Gaussian { .. } => {
                    let mut tmp = [0.0f64; 64 * 64];
                    truth_model.render(&[x, y, c.photons, 0.0, sigma_px], s, s, &mut tmp[..n]);
                    mu.iter_mut().zip(&tmp[..n]).for_each(|(m, t)| *m += t);
                }
                TruePsf::Scalar(psf) => psf.render_add(x, y, c.photons, p, s, s, &mut mu),
                TruePsf::Astigmatic { .. } | TruePsf::Spline { .. } => unreachable!("3-D conditions run in run_3d"),
            }
            expose_and_correct(&sensor, &roi_cam, &mu, &mut rng, &mut raw, &mut d, &mut wgt);
            let roi = Roi {
                width: s,
                height: s,
                data: &d,
                weight: &wgt,
                rn_var_e2: &roi_cam.var_e2,
            };
            let start = model.start(&roi, hs as f64 + 0.5, hs as f64 + 0.5);
            let o = fit::<_, E, 5>(&mut model, &roi, start, &lm);
            if o.converged() {
                converged += 1;
                ex.push((o.theta[0] - x) * p);
                ey.push((o.theta[1] - y) * p);
            }
            if matches!(c.psf, TruePsf::Gaussian { .. }) {
                let troi = Roi {
                    width: s,
                    height: s,
                    data: &d,
                    weight: &wgt,
                    rn_var_e2: &true_cam.var_e2,
                };
                crlb_sum += crlb(&mut truth_model, &troi, &[x, y, c.photons, c.background, sigma_px])[0];
                crlb_n += 1;
            }
        }
        site_stats.push((mean(&ex), mean(&ey), var(&ex), ex.len()));
        all_x.extend(ex);
        all_y.extend(ey);
    }
    let k = all_x.len();
    if k < 2 {
        return Outcome {
            n: k,
            converged,
            ..Outcome::default()
        };
    }
    // Pooled within-site variance.
    let (mut ssx, mut ssy, mut dof) = (0.0, 0.0, 0.0);
    let mut off = 0;
    let mut site_b2 = Vec::new();
    for &(mx, _my, vx, m) in &site_stats {
        let ys = &all_y[off..off + m];
        let my = mean(ys);
        ssx += vx * (m as f64 - 1.0).max(0.0);
        ssy += ys.iter().map(|v| (v - my).powi(2)).sum::<f64>();
        dof += (m as f64 - 1.0).max(0.0);
        site_b2.push(mx * mx - vx / m.max(1) as f64);
        off += m;
    }
    Outcome {
        n: k,
        converged,
        sd_x_nm: (ssx / dof).sqrt(),
        sd_y_nm: (ssy / dof).sqrt(),
        bias_x_nm: mean(&all_x),
        bias_y_nm: mean(&all_y),
        rmse_x_nm: (all_x.iter().map(|v| v * v).sum::<f64>() / k as f64).sqrt(),
        site_bias_x_nm: mean(&site_b2).max(0.0).sqrt(),
        crlb_x_nm: if crlb_n > 0 {
            (crlb_sum / crlb_n as f64).sqrt() * p
        } else {
            f64::NAN
        },
        sd_z_nm: f64::NAN,
        bias_z_nm: f64::NAN,
        crlb_z_nm: f64::NAN,
    }
}

/// One frame of expected signal `mu` (e⁻) through the sensor (`raw`,
/// ADU), corrected with the fitting camera into data `d` (e⁻, eq. 3) and
/// WLS weights `wgt` = 1/ε² (eq. 9).
fn expose_and_correct(
    sensor: &SimCamera,
    roi_cam: &smlm_core::CameraRoi,
    mu: &[f64],
    rng: &mut impl rand::Rng,
    raw: &mut [u16],
    d: &mut [f32],
    wgt: &mut [f32],
) {
    sensor.expose(mu, rng, raw);
    let rawf: Vec<f32> = raw.iter().map(|&v| v as f32).collect();
    roi_cam.correct(&rawf, d);
    roi_cam.noise(d, wgt);
    wgt.iter_mut().for_each(|e| *e = 1.0 / *e);
}

/// The fitting camera of a correction (the blemish arm flags the bad pixel).
fn fit_camera(c: &Condition, corr: Correction, measured: &Camera) -> Camera {
    let s = 2 * c.roi_half + 1;
    match corr {
        Correction::Uniform | Correction::Maps => measured.clone(),
        Correction::Medians => measured.medians(),
        Correction::Blemish => {
            let mut m = measured.medians();
            if let Some((dx, dy, _, _)) = c.bad_pixel {
                let i = ((c.roi_half as i64 + dy) * s as i64 + c.roi_half as i64 + dx) as usize;
                m.blemish[i] = true;
            }
            m
        }
    }
}

/// A 3-D condition: the emitter at `z_nm` drawn from `truth_model` and
/// fitted with `model` in x, y, N, b and z (parameters in that order); x
/// and z statistics, CRLBs at the truth with the true read noise.
fn run_3d<E: Estimator, M: PsfModel<5>>(
    c: &Condition,
    corr: Correction,
    mut model: M,
    mut truth_model: M,
    z_nm: f64,
) -> Outcome {
    let hs = c.roi_half;
    let s = 2 * hs + 1;
    let n = s * s;
    let p = c.pixel_size_nm;
    let lm = LmConfig::default();
    let (mut mu, mut raw, mut d, mut wgt) = (vec![0.0f64; n], vec![0u16; n], vec![0.0f32; n], vec![0.0f32; n]);
    let (mut ex, mut ez) = (Vec::new(), Vec::new());
    let (mut cx, mut cz, mut cn) = (0.0, 0.0, 0usize);
    let mut converged = 0;
    for site in 0..c.sites.max(1) {
        let sensor = make_sensor(c, corr, site as u64);
        let measured = sensor.measured();
        let roi_cam = fit_camera(c, corr, &measured).for_roi(0, 0, s, s).expect("sizes match");
        let true_cam = measured.for_roi(0, 0, s, s).expect("sizes match");
        let mut rng = smlm_sim::stream(c.seed, 100 + site as u64, corr as u64);
        for _ in 0..c.frames {
            let x = hs as f64 + 0.5 + (rng.random::<f64>() - 0.5);
            let y = hs as f64 + 0.5 + (rng.random::<f64>() - 0.5);
            let t = [x, y, c.photons, c.background, z_nm];
            truth_model.eval(&t, s, s, |i, m, _| mu[i] = m);
            expose_and_correct(&sensor, &roi_cam, &mu, &mut rng, &mut raw, &mut d, &mut wgt);
            let roi = Roi {
                width: s,
                height: s,
                data: &d,
                weight: &wgt,
                rn_var_e2: &roi_cam.var_e2,
            };
            let start = model.start(&roi, hs as f64 + 0.5, hs as f64 + 0.5);
            let o = fit::<_, E, 5>(&mut model, &roi, start, &lm);
            if o.converged() && !model.at_bound(&o.theta, s, s) {
                converged += 1;
                ex.push((o.theta[0] - x) * p);
                ez.push(o.theta[4] - z_nm);
            }
            let troi = Roi {
                rn_var_e2: &true_cam.var_e2,
                ..roi
            };
            let v = crlb(&mut truth_model, &troi, &t);
            (cx, cz, cn) = (cx + v[0], cz + v[4], cn + 1);
        }
    }
    let k = ex.len();
    if k < 2 {
        return Outcome {
            n: k,
            converged,
            ..Outcome::default()
        };
    }
    Outcome {
        n: k,
        converged,
        sd_x_nm: var(&ex).sqrt(),
        sd_y_nm: f64::NAN,
        bias_x_nm: mean(&ex),
        bias_y_nm: f64::NAN,
        rmse_x_nm: (ex.iter().map(|v| v * v).sum::<f64>() / k as f64).sqrt(),
        site_bias_x_nm: f64::NAN,
        crlb_x_nm: (cx / cn as f64).sqrt() * p,
        sd_z_nm: var(&ez).sqrt(),
        bias_z_nm: mean(&ez),
        crlb_z_nm: (cz / cn as f64).sqrt(),
    }
}

/// The sensor of one site: uniform baseline, a flat field of sd `flat_sd`
/// (drawn per site), and the bad pixel; the uniform arm has none of them.
fn make_sensor(c: &Condition, corr: Correction, site: u64) -> SimCamera {
    let s = 2 * c.roi_half + 1;
    let n = s * s;
    let mut cam = SimCamera {
        width: s,
        height: s,
        gain_e_per_adu: c.gain_e_per_adu,
        base_offset_adu: vec![c.offset_adu as f32; n],
        read_var_e2: vec![(c.read_noise_e * c.read_noise_e) as f32; n],
        dark_e: vec![0.0; n],
        sensitivity: vec![1.0; n],
    };
    if corr == Correction::Uniform {
        return cam;
    }
    if c.flat_sd > 0.0 {
        let mut rng = smlm_sim::stream(c.seed, 7, site);
        let normal = rand_distr::Normal::new(0.0, 1.0).expect("unit normal");
        for v in cam.sensitivity.iter_mut() {
            let z: f64 = rand_distr::Distribution::sample(&normal, &mut rng);
            *v = (1.0 + c.flat_sd * z).max(0.05) as f32;
        }
    }
    if let Some((dx, dy, rn, excess)) = c.bad_pixel {
        let i = ((c.roi_half as i64 + dy) * s as i64 + c.roi_half as i64 + dx) as usize;
        if rn > 0.0 {
            cam.read_var_e2[i] = (rn * rn) as f32;
        }
        if excess > 0.0 {
            cam.dark_e[i] = (excess * c.gain_e_per_adu) as f32;
        }
    }
    cam
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn var(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
}

/// Runs `f` over `items` on `threads` threads, keeping the order.
pub fn par_map<T: Sync, R: Send>(items: &[T], threads: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let out: Vec<std::sync::Mutex<Option<R>>> = items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|sc| {
        for _ in 0..threads.max(1) {
            sc.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= items.len() {
                    break;
                }
                let r = f(&items[i]);
                *out[i].lock().expect("no panics while locked") = Some(r);
            });
        }
    });
    out.into_iter()
        .map(|m| m.into_inner().expect("not poisoned").expect("every item ran"))
        .collect()
}
