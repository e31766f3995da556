//! A scalar pupil-function PSF with exact defocus, astigmatism and spherical
//! aberration: a 3-D ground truth that is neither a Gaussian nor a spline,
//! for model-mismatch tests of PSF calibrations and 3-D fits.
//!
//! The image field of a point emitter is the 2-D Fourier transform of the
//! pupil (Goodman, *Introduction to Fourier Optics*, ch. 6; Hanser et al.,
//! J. Microsc. 216, 32 (2004)):
//!
//! E(r; r₀, z) = ∫∫_{|f| ≤ NA/λ} A(f)·exp(i·2π/λ·W(f))·exp(i·k_z(f)·z)·exp(i·2π f·(r − r₀)) d²f,
//!
//! with f the transverse spatial frequency (cycles/nm, sample space),
//! ρ = |f|·λ/NA the normalized pupil radius, φ its angle from the x axis,
//!
//! - A = (1 − (NA·ρ/n)²)^(−1/4) = 1/√cos θ: the aplanatic (sine-condition)
//!   apodization of an isotropic emitter in Fourier-space coordinates, the
//!   same as the Debye integral of [`crate::ScalarPsf`] (which is this PSF's
//!   in-focus, aberration-free case);
//! - W = a₂₂·√6·ρ²·cos 2φ + a₄₀·√5·(6ρ⁴ − 6ρ² + 1) (nm): Zernike vertical/
//!   horizontal astigmatism Z₂² and primary spherical Z₄⁰, both normalized
//!   to unit RMS over the pupil disc, so a₂₂ and a₄₀ are RMS wavefront errors;
//! - k_z = (2π/λ)·√(n² − (NA·ρ)²): the exact (non-paraxial) defocus phase of
//!   an emitter at z (nm) from the focal plane, in a medium matched to the
//!   immersion (no refractive-index mismatch).
//!
//! **z sign:** the defocus phase is +k_z·z, the phase a source at depth z
//! beyond the focal plane carries at the pupil relative to one in focus:
//! z > 0 is an emitter farther from the objective than the focal plane
//! (deeper into the sample). With a₂₂ > 0 the x profile is sharpest
//! (σₓ smallest) at z > 0 and the y profile at z < 0; a₂₂ < 0 swaps them.
//! Rotating the pupil by 90° negates Z₂² and leaves the rest, and negating
//! the whole phase mirrors the intensity through the centre, so without
//! spherical aberration σₓ(z) = σ_y(−z) exactly, and without any
//! aberration the PSF is even in z.
//!
//! The pupil is sampled on an N × N grid of cells across its diameter, a
//! rim cell weighted by the fraction of it inside the disc (so the image
//! converges like N⁻², not N⁻¹). The computed image is periodic with period
//! L = N·λ/(2·NA) (the alias period, [`PupilPsf::alias_period_px`]); windows
//! must be no larger than L. The field is evaluated exactly where it is
//! needed by a separable matrix DFT (two small complex matrix products, any
//! sub-pixel position, no FFT), the intensity |E|² is integrated over each
//! pixel by Gauss–Legendre quadrature, and the intensity is normalized by
//! Parseval's theorem to the pupil's energy ∫|P|² d²f: an infinite image
//! plane receives exactly the emitter's photons. One alias period receives
//! slightly less (97.9 % at the defaults: the light the pupil's sharp rim
//! diffracts beyond it), and any window at most that. Photons falling
//! outside a window are lost, as on a real camera.

use std::f64::consts::PI;

/// What to image: objective, wavelength, camera pixel and aberrations.
#[derive(Debug, Clone, PartialEq)]
pub struct PupilSpec {
    /// Numerical aperture (< `n_immersion`).
    pub na: f64,
    /// Emission wavelength in vacuum (nm).
    pub wavelength_nm: f64,
    /// Refractive index of the immersion medium and sample (index-matched).
    pub n_immersion: f64,
    /// Camera pixel size in sample space (nm).
    pub pixel_nm: f64,
    /// Zernike Z₂² (√6·ρ²·cos 2φ) coefficient: RMS wavefront error (nm). The
    /// sign chooses which axis focuses at z > 0 (see the module docs).
    pub astig_rms_nm: f64,
    /// Zernike Z₄⁰ (√5·(6ρ⁴ − 6ρ² + 1)) coefficient: RMS wavefront error (nm).
    pub spherical_rms_nm: f64,
    /// Pupil samples across its diameter (16–512). The alias period is
    /// `pupil_samples`·λ/(2·NA): 64 gives 150 px at the defaults. The
    /// error grows with defocus (the pupil's phase steepens at its rim): at
    /// the defaults, against 512 samples, 64 are within 0.1 % of the peak
    /// pixel in focus, 0.6 % at ±600 nm and 1.4 % at ±1 µm; 96 within 0.05,
    /// 0.2 and 0.4 % (at about twice the time).
    pub pupil_samples: usize,
    /// Gauss–Legendre points per pixel axis for the pixel integration (1–16).
    pub oversample: usize,
}

/// The default astigmatism (nm RMS of Z₂²). At the default objective it
/// puts the σₓ minimum (0.89 px) at z ≈ +230 nm and the σ_y minimum at
/// z ≈ −230 nm; the spot is round (1.31 px) at z = 0.
pub const DEFAULT_ASTIG_RMS_NM: f64 = 80.0;

impl Default for PupilSpec {
    /// An oil objective (NA 1.45, n = 1.515), 680 nm emission, 100 nm
    /// pixels, [`DEFAULT_ASTIG_RMS_NM`] of astigmatism, no spherical
    /// aberration, 64 pupil samples, 3 × 3 points per pixel.
    fn default() -> Self {
        PupilSpec {
            na: 1.45,
            wavelength_nm: 680.0,
            n_immersion: 1.515,
            pixel_nm: 100.0,
            astig_rms_nm: DEFAULT_ASTIG_RMS_NM,
            spherical_rms_nm: 0.0,
            pupil_samples: 64,
            oversample: 3,
        }
    }
}

/// The precomputed pupil and quadrature of a [`PupilSpec`]. Immutable, so
/// one PSF can serve many threads.
#[derive(Debug, Clone)]
pub struct PupilPsf {
    spec: PupilSpec,
    n: usize,
    /// Transverse frequency of sample index p (cycles/nm), the same grid for
    /// x (index p) and y (index q): f_p = (p + ½ − N/2)·df.
    f0: f64,
    df: f64,
    /// For each pupil row q, the range [p0, p1) of samples inside the pupil.
    rows: Vec<(usize, usize)>,
    /// coverage·A·exp(i·2π/λ·W) at (q, p), row-major, 0 outside the pupil.
    base_re: Vec<f64>,
    base_im: Vec<f64>,
    /// k_z (rad/nm) at (q, p).
    kz: Vec<f64>,
    /// Intensity per nm² = norm·|Σ P·e|²: df² / Σ coverage·A² (Parseval
    /// with the continuous pupil's energy).
    norm: f64,
    /// Gauss–Legendre nodes on [0, 1] and weights summing to 1.
    nodes: Vec<f64>,
    weights: Vec<f64>,
}

/// Reusable buffers of one field evaluation.
#[derive(Debug, Default)]
struct Work {
    p_re: Vec<f64>,
    p_im: Vec<f64>,
    ex_re: Vec<f64>,
    ex_im: Vec<f64>,
    ey_re: Vec<f64>,
    ey_im: Vec<f64>,
    t_re: Vec<f64>,
    t_im: Vec<f64>,
    e_re: Vec<f64>,
    e_im: Vec<f64>,
}

fn finite(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(format!("{name} must be finite, got {v}"))
    }
}

impl PupilPsf {
    /// Samples the pupil of `spec`. Errors name the invalid field.
    pub fn new(spec: &PupilSpec) -> Result<PupilPsf, String> {
        let s = spec;
        for (name, v) in [
            ("NA", s.na),
            ("wavelength (nm)", s.wavelength_nm),
            ("immersion index", s.n_immersion),
            ("pixel size (nm)", s.pixel_nm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive and finite, got {v}"));
            }
        }
        finite("astigmatism (nm RMS)", s.astig_rms_nm)?;
        finite("spherical aberration (nm RMS)", s.spherical_rms_nm)?;
        if !(s.na < s.n_immersion) {
            return Err(format!(
                "NA ({}) must be below the immersion index ({})",
                s.na, s.n_immersion
            ));
        }
        if !(16..=512).contains(&s.pupil_samples) {
            return Err(format!("pupil samples must be 16–512, got {}", s.pupil_samples));
        }
        if !(1..=16).contains(&s.oversample) {
            return Err(format!(
                "oversampling must be 1–16 points per pixel axis, got {}",
                s.oversample
            ));
        }
        // The intensity is band-limited to 2·NA/λ; quadrature points much
        // coarser than its Nyquist spacing would not integrate it.
        let nyquist_nm = s.wavelength_nm / (2.0 * s.na);
        if s.pixel_nm / s.oversample as f64 > nyquist_nm {
            return Err(format!(
                "{} points per {} nm pixel are coarser than the PSF's Nyquist spacing λ/(2NA) = {nyquist_nm:.0} nm; \
                 raise the oversampling to at least {}",
                s.oversample,
                s.pixel_nm,
                (s.pixel_nm / nyquist_nm).ceil()
            ));
        }

        let n = s.pupil_samples;
        let lam = s.wavelength_nm;
        let df = 2.0 * s.na / (lam * n as f64);
        let f0 = (0.5 - n as f64 / 2.0) * df;
        let k = 2.0 * PI / lam;
        let (sq5, sq6) = (5.0f64.sqrt(), 6.0f64.sqrt());
        let mut base_re = vec![0.0; n * n];
        let mut base_im = vec![0.0; n * n];
        let mut kz = vec![0.0; n * n];
        let mut rows = vec![(0, 0); n];
        let mut total = 0.0;
        // Each cell's fraction inside the pupil disc (16 × 16 sub-points
        // for cells the rim crosses): a smooth rim instead of a jagged one,
        // which makes the image converge much faster in N.
        let cell = 2.0 / n as f64; // cell side in ρ units
        let coverage = |rx: f64, ry: f64| -> f64 {
            let r = (rx * rx + ry * ry).sqrt();
            if r + cell * std::f64::consts::FRAC_1_SQRT_2 <= 1.0 {
                return 1.0;
            }
            if r - cell * std::f64::consts::FRAC_1_SQRT_2 >= 1.0 {
                return 0.0;
            }
            const M: usize = 16;
            let mut inside = 0;
            for a in 0..M {
                for b in 0..M {
                    let u = rx + cell * ((a as f64 + 0.5) / M as f64 - 0.5);
                    let v = ry + cell * ((b as f64 + 0.5) / M as f64 - 0.5);
                    if u * u + v * v <= 1.0 {
                        inside += 1;
                    }
                }
            }
            inside as f64 / (M * M) as f64
        };
        for q in 0..n {
            let ry = (f0 + q as f64 * df) * lam / s.na;
            let (mut p0, mut p1) = (n, 0);
            for p in 0..n {
                let rx = (f0 + p as f64 * df) * lam / s.na;
                let cov = coverage(rx, ry);
                if cov == 0.0 {
                    continue;
                }
                p0 = p0.min(p);
                p1 = p1.max(p + 1);
                // Rim cells are evaluated at their centre, clamped to the rim.
                let rho2 = (rx * rx + ry * ry).min(1.0);
                let sin2 = (s.na / s.n_immersion).powi(2) * rho2;
                let a = (1.0 - sin2).powf(-0.25);
                let amp = cov * a;
                // ρ²·cos 2φ = ρx² − ρy² (rim cells slightly outside keep their angle).
                let w = s.astig_rms_nm * sq6 * (rx * rx - ry * ry)
                    + s.spherical_rms_nm * sq5 * (6.0 * rho2 * rho2 - 6.0 * rho2 + 1.0);
                let (sn, cs) = (k * w).sin_cos();
                let i = q * n + p;
                base_re[i] = amp * cs;
                base_im[i] = amp * sn;
                kz[i] = k * (s.n_immersion * s.n_immersion - s.na * s.na * rho2).sqrt();
                // The continuous pupil's energy ∫|P|², not the cells' Σ|P|²:
                // a rim cell's missing sub-cell structure is light diffracted
                // beyond the alias period, lost from any window.
                total += cov * a * a;
            }
            rows[q] = if p1 > p0 { (p0, p1) } else { (0, 0) };
        }
        let (nodes, weights) = gauss_legendre_unit(s.oversample);
        Ok(PupilPsf {
            spec: s.clone(),
            n,
            f0,
            df,
            rows,
            base_re,
            base_im,
            kz,
            norm: df * df / total,
            nodes,
            weights,
        })
    }

    pub fn spec(&self) -> &PupilSpec {
        &self.spec
    }

    /// The image's period (px): L = N·λ/(2·NA)/pixel. A window may be at
    /// most this wide; replicas of the PSF one period away add their faint
    /// wings to a window's edges (the accuracy figures under
    /// [`PupilSpec::pupil_samples`] include this).
    pub fn alias_period_px(&self) -> f64 {
        1.0 / (self.df * self.spec.pixel_nm)
    }

    /// The widest window (px) [`Self::render_add`] accepts: ⌊L⌋.
    pub fn max_window_px(&self) -> usize {
        (self.alias_period_px() + 1e-9).floor() as usize
    }

    /// Adds the expected photons per pixel of an emitter with `photons`
    /// photons (e⁻) at (`x_px`, `y_px`) and defocus `z_nm` to a `w`×`h`
    /// window whose pixel (r, c) covers [c, c+1) × [r, r+1) px (`out`
    /// row-major, length w·h). The emitter may lie anywhere, also outside.
    #[allow(clippy::too_many_arguments)]
    pub fn render_add(
        &self,
        x_px: f64,
        y_px: f64,
        z_nm: f64,
        photons: f64,
        w: usize,
        h: usize,
        out: &mut [f64],
    ) -> Result<(), String> {
        for (name, v) in [
            ("x (px)", x_px),
            ("y (px)", y_px),
            ("z (nm)", z_nm),
            ("photons", photons),
        ] {
            finite(name, v)?;
        }
        if photons < 0.0 {
            return Err(format!("photons must be ≥ 0, got {photons}"));
        }
        if out.len() != w * h {
            return Err(format!("the output has {} values for a {w}×{h} window", out.len()));
        }
        let max = self.max_window_px();
        if w > max || h > max {
            return Err(format!(
                "a {w}×{h} px window exceeds the PSF's alias period ({max} px); raise pupil_samples"
            ));
        }
        if w == 0 || h == 0 {
            return Ok(());
        }
        let px = self.spec.pixel_nm;
        let s = self.nodes.len();
        let axis = |len: usize, at: f64| -> Vec<f64> {
            (0..len)
                .flat_map(|c| self.nodes.iter().map(move |&u| (c as f64 + u - at) * px))
                .collect()
        };
        let (xs, ys) = (axis(w, x_px), axis(h, y_px));
        let mut work = Work::default();
        let mut inten = Vec::new();
        self.intensity_grid(&xs, &ys, z_nm, &mut work, &mut inten);
        let ws = w * s;
        let scale = photons * px * px;
        for r in 0..h {
            for c in 0..w {
                let mut acc = 0.0;
                for (a, &wa) in self.weights.iter().enumerate() {
                    let row = &inten[(r * s + a) * ws + c * s..(r * s + a) * ws + c * s + s];
                    let mut racc = 0.0;
                    for (b, &wb) in self.weights.iter().enumerate() {
                        racc += wb * row[b];
                    }
                    acc += wa * racc;
                }
                out[r * w + c] += scale * acc;
            }
        }
        Ok(())
    }

    /// Intensity per nm² (the emitter normalized to 1) at the points
    /// (`xs[i]`, `ys[j]`) nm from the emitter, for defocus `z_nm`: `out[j·nx + i]`.
    fn intensity_grid(&self, xs: &[f64], ys: &[f64], z_nm: f64, wk: &mut Work, out: &mut Vec<f64>) {
        let n = self.n;
        let (nx, ny) = (xs.len(), ys.len());
        // The pupil at this defocus.
        wk.p_re.clear();
        wk.p_re.resize(n * n, 0.0);
        wk.p_im.clear();
        wk.p_im.resize(n * n, 0.0);
        for q in 0..n {
            let (p0, p1) = self.rows[q];
            for i in q * n + p0..q * n + p1 {
                let (sn, cs) = (self.kz[i] * z_nm).sin_cos();
                let (br, bi) = (self.base_re[i], self.base_im[i]);
                wk.p_re[i] = br * cs - bi * sn;
                wk.p_im[i] = br * sn + bi * cs;
            }
        }
        // Kernels exp(i·2π·f_p·x) for all p and points, p-major for the x
        // axis (inner loops over points), by recurrence in p.
        let kernel = |pts: &[f64], re: &mut Vec<f64>, im: &mut Vec<f64>, p_major: bool| {
            let m = pts.len();
            re.clear();
            re.resize(n * m, 0.0);
            im.clear();
            im.resize(n * m, 0.0);
            for (j, &x) in pts.iter().enumerate() {
                let (mut sn, mut cs) = (2.0 * PI * self.f0 * x).sin_cos();
                let (ss, sc) = (2.0 * PI * self.df * x).sin_cos();
                for p in 0..n {
                    let idx = if p_major { p * m + j } else { j * n + p };
                    re[idx] = cs;
                    im[idx] = sn;
                    (cs, sn) = (cs * sc - sn * ss, cs * ss + sn * sc);
                }
            }
        };
        kernel(xs, &mut wk.ex_re, &mut wk.ex_im, true);
        kernel(ys, &mut wk.ey_re, &mut wk.ey_im, false);
        // T[q][i] = Σ_p P[q][p]·Ex[p][i].
        wk.t_re.clear();
        wk.t_re.resize(n * nx, 0.0);
        wk.t_im.clear();
        wk.t_im.resize(n * nx, 0.0);
        for q in 0..n {
            let (p0, p1) = self.rows[q];
            let tr = &mut wk.t_re[q * nx..(q + 1) * nx];
            let ti = &mut wk.t_im[q * nx..(q + 1) * nx];
            for p in p0..p1 {
                let (a, b) = (wk.p_re[q * n + p], wk.p_im[q * n + p]);
                let er = &wk.ex_re[p * nx..(p + 1) * nx];
                let ei = &wk.ex_im[p * nx..(p + 1) * nx];
                for i in 0..nx {
                    tr[i] += a * er[i] - b * ei[i];
                    ti[i] += a * ei[i] + b * er[i];
                }
            }
        }
        // E[j][i] = Σ_q Ey[j][q]·T[q][i]; intensity = norm·|E|².
        out.clear();
        out.resize(nx * ny, 0.0);
        wk.e_re.clear();
        wk.e_re.resize(nx, 0.0);
        wk.e_im.clear();
        wk.e_im.resize(nx, 0.0);
        for j in 0..ny {
            wk.e_re.iter_mut().for_each(|v| *v = 0.0);
            wk.e_im.iter_mut().for_each(|v| *v = 0.0);
            for q in 0..n {
                if self.rows[q].1 == 0 {
                    continue;
                }
                let (a, b) = (wk.ey_re[j * n + q], wk.ey_im[j * n + q]);
                let tr = &wk.t_re[q * nx..(q + 1) * nx];
                let ti = &wk.t_im[q * nx..(q + 1) * nx];
                for i in 0..nx {
                    wk.e_re[i] += a * tr[i] - b * ti[i];
                    wk.e_im[i] += a * ti[i] + b * tr[i];
                }
            }
            let o = &mut out[j * nx..(j + 1) * nx];
            for i in 0..nx {
                o[i] = self.norm * (wk.e_re[i] * wk.e_re[i] + wk.e_im[i] * wk.e_im[i]);
            }
        }
    }

    /// The PSF as a spline model's samples ([`smlm_fit::PsfVolume`]): a
    /// (2·`half_px` + 1)² window of pixel-integrated fractions of one
    /// photon, the emitter on the centre pixel's centre, at `nz` planes
    /// z = `z0_nm` + k·`z_step_nm` — a perfect calibration of this PSF.
    pub fn sample_volume(
        &self,
        half_px: usize,
        z0_nm: f64,
        z_step_nm: f64,
        nz: usize,
    ) -> Result<smlm_fit::PsfVolume, String> {
        let side = 2 * half_px + 1;
        let mut data = Vec::with_capacity(side * side * nz);
        let mut plane = vec![0.0; side * side];
        for k in 0..nz {
            plane.iter_mut().for_each(|v| *v = 0.0);
            let c = half_px as f64 + 0.5;
            self.render_add(c, c, z0_nm + k as f64 * z_step_nm, 1.0, side, side, &mut plane)?;
            data.extend(plane.iter().map(|&v| v as f32));
        }
        let v = smlm_fit::PsfVolume {
            nx: side,
            ny: side,
            nz,
            z0_nm,
            z_step_nm,
            data,
        };
        v.validate()?;
        Ok(v)
    }

    /// Intensity per nm² (the emitter normalized to 1), before pixel
    /// integration, at points (`xs_nm[i]`, `ys_nm[j]`) relative to the emitter
    /// at defocus `z_nm`, row-major `[j·nx + i]`. For profiles and tests.
    pub fn intensity(&self, xs_nm: &[f64], ys_nm: &[f64], z_nm: f64) -> Result<Vec<f64>, String> {
        finite("z (nm)", z_nm)?;
        let reach = 0.5 * self.alias_period_px() * self.spec.pixel_nm;
        if let Some(&v) = xs_nm.iter().chain(ys_nm).find(|v| !(v.abs() <= reach)) {
            return Err(format!("{v} nm is outside ±{reach:.0} nm, half the PSF's alias period"));
        }
        let mut out = Vec::new();
        self.intensity_grid(xs_nm, ys_nm, z_nm, &mut Work::default(), &mut out);
        Ok(out)
    }

    /// Widths (σₓ, σ_y) in px at defocus `z_nm`: the σ of the axis-aligned
    /// Gaussian with the same adaptive (Gaussian-weighted) second moments
    /// as the intensity, before pixel integration, so comparable with an
    /// astigmatic Gaussian model's σ(z). Plain second moments of a sharp
    /// pupil's PSF diverge (its wings fall as r⁻³); the weight, iterated to
    /// σ_w = σ (exact for a Gaussian), bounds them.
    pub fn widths_px(&self, z_nm: f64) -> Result<(f64, f64), String> {
        finite("z (nm)", z_nm)?;
        // ±16 px (or less than half the period) at ¼ px.
        let px = self.spec.pixel_nm;
        let half = (0.45 * self.alias_period_px()).min(16.0);
        let m = (half * 4.0).floor() as i64;
        let pts: Vec<f64> = (-m..=m).map(|i| i as f64 * 0.25 * px).collect();
        let img = self.intensity(&pts, &pts, z_nm)?;
        let np = pts.len();
        let (mut sx2, mut sy2) = (4.0 * px * px, 4.0 * px * px);
        for _ in 0..500 {
            let (mut s0, mut sxx, mut syy) = (0.0, 0.0, 0.0);
            let wx: Vec<f64> = pts.iter().map(|x| (-x * x / (2.0 * sx2)).exp()).collect();
            let wy: Vec<f64> = pts.iter().map(|y| (-y * y / (2.0 * sy2)).exp()).collect();
            for j in 0..np {
                for i in 0..np {
                    let v = img[j * np + i] * wx[i] * wy[j];
                    s0 += v;
                    sxx += v * pts[i] * pts[i];
                    syy += v * pts[j] * pts[j];
                }
            }
            if !(s0 > 0.0) {
                return Err(format!("no light within ±{half:.0} px at z = {z_nm} nm"));
            }
            let (nx2, ny2) = (2.0 * sxx / s0, 2.0 * syy / s0);
            let done = (nx2 - sx2).abs() < 1e-10 * sx2 && (ny2 - sy2).abs() < 1e-10 * sy2;
            (sx2, sy2) = (nx2, ny2);
            if done {
                break;
            }
        }
        Ok((sx2.sqrt() / px, sy2.sqrt() / px))
    }
}

/// n-point Gauss–Legendre nodes on [0, 1] and weights summing to 1
/// (Newton's iteration on Pₙ from the Chebyshev guesses).
fn gauss_legendre_unit(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut nodes = vec![0.0; n];
    let mut weights = vec![0.0; n];
    for i in 0..n {
        let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            // P_n(x) and P_n'(x) by the three-term recurrence.
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=n {
                let pk = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = pk;
            }
            dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
            let dx = p1 / dp;
            x -= dx;
            if dx.abs() < 1e-15 {
                break;
            }
        }
        nodes[n - 1 - i] = 0.5 * (1.0 + x);
        weights[n - 1 - i] = 1.0 / ((1.0 - x * x) * dp * dp);
    }
    (nodes, weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        for n in 1..=16 {
            let (x, w) = gauss_legendre_unit(n);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-13, "n = {n}");
            assert!(x.windows(2).all(|p| p[0] < p[1]) && x[0] > 0.0 && x[n - 1] < 1.0);
            // ∫₀¹ t^k dt = 1/(k+1) for k ≤ 2n − 1.
            for k in 0..2 * n {
                let s: f64 = x.iter().zip(&w).map(|(t, w)| w * t.powi(k as i32)).sum();
                assert!((s - 1.0 / (k + 1) as f64).abs() < 1e-12, "n = {n}, k = {k}: {s}");
            }
        }
    }
}
