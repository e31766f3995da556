//! The scalar pupil-function PSF: energy, the Airy limit, astigmatism's
//! symmetry through focus, sub-pixel positions, convergence and errors.

use smlm_sim::pupil::DEFAULT_ASTIG_RMS_NM;
use smlm_sim::{PupilPsf, PupilSpec, ScalarPsf};

fn psf(spec: PupilSpec) -> PupilPsf {
    PupilPsf::new(&spec).expect("valid spec")
}

fn plain() -> PupilSpec {
    PupilSpec {
        astig_rms_nm: 0.0,
        ..PupilSpec::default()
    }
}

/// A w×w image of one photon at (x, y) px, defocus z.
fn image(p: &PupilPsf, w: usize, x: f64, y: f64, z: f64) -> Vec<f64> {
    let mut img = vec![0.0; w * w];
    p.render_add(x, y, z, 1.0, w, w, &mut img).unwrap();
    img
}

fn peak(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The Gaussian-weighted centroid (px, σ_w = 3 px), its weight re-centred
/// until it settles: the centre of a centrosymmetric spot, unbiased by the
/// window's cut through its r⁻³ wings (which biases a plain centroid
/// toward the window's centre by several % of a shift).
fn centroid(img: &[f64], w: usize) -> (f64, f64) {
    let (mut cx, mut cy) = (w as f64 / 2.0, w as f64 / 2.0);
    for _ in 0..500 {
        let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for r in 0..w {
            for c in 0..w {
                let (x, y) = (c as f64 + 0.5, r as f64 + 0.5);
                let v = img[r * w + c] * (-((x - cx).powi(2) + (y - cy).powi(2)) / 18.0).exp();
                s += v;
                sx += v * x;
                sy += v * y;
            }
        }
        let (nx, ny) = (sx / s, sy / s);
        let done = (nx - cx).abs() + (ny - cy).abs() < 1e-12;
        (cx, cy) = (nx, ny);
        if done {
            break;
        }
    }
    (cx, cy)
}

/// One alias period (the whole periodic image plane) receives the photons,
/// less only the light the pupil's sharp rim diffracts beyond it; no window
/// ever receives more than the photons; and the image scales with them.
#[test]
fn the_image_plane_receives_the_photons_and_no_window_more() {
    let p = psf(PupilSpec::default());
    let w = p.max_window_px();
    assert_eq!(w, 150, "alias period {}", p.alias_period_px());
    for z in [-1000.0, -400.0, 0.0, 250.0, 800.0] {
        let s: f64 = image(&p, w, 75.3, 74.8, z).iter().sum();
        assert!(s > 0.975 && s <= 1.0, "z = {z}: full period receives {s}");
        let s41: f64 = image(&p, 41, 20.5, 20.5, z).iter().sum();
        assert!(s41 < s && s41 > 0.85, "z = {z}: 41 px window receives {s41}");
    }
    let mut a = vec![0.0; 13 * 13];
    p.render_add(6.2, 6.9, -300.0, 2500.0, 13, 13, &mut a).unwrap();
    let b = image(&p, 13, 6.2, 6.9, -300.0);
    assert!(a
        .iter()
        .zip(&b)
        .all(|(a, b)| (a - 2500.0 * b).abs() <= 1e-12 * a.abs().max(1.0)));
    // render_add adds.
    p.render_add(6.2, 6.9, -300.0, 2500.0, 13, 13, &mut a).unwrap();
    assert!(a
        .iter()
        .zip(&b)
        .all(|(a, b)| (a - 5000.0 * b).abs() <= 1e-12 * a.abs().max(1.0)));
}

/// In focus, a 41 × 41 px (4.1 µm) window at 100 nm pixels receives what
/// the diffraction by the pupil's rim predicts: the aplanatic pupil's
/// wings fall as r⁻³, with a fraction outside radius R of
/// κ·2/(π·v), v = 2π·NA·R/λ (the Airy asymptote, κ = 1 for a uniform
/// pupil), κ = A(rim)²/⟨A²⟩ = 2.23 for A = 1/√cos θ at NA 1.45 in oil, and
/// a square of half-side R loses 4√2/(2π) of the circle's wings: 95.3 %.
/// (A uniform pupil would keep 97.9 %; the brief's "≥ 97 %" is not reached
/// by the apodized high-NA pupil.)
#[test]
fn in_focus_energy_in_41_px_matches_the_rim_diffraction() {
    let spec = plain();
    let p = psf(spec.clone());
    let s: f64 = image(&p, 41, 20.5, 20.5, 0.0).iter().sum();
    let sin2 = (spec.na / spec.n_immersion).powi(2);
    let rim = 1.0 / (1.0 - sin2).sqrt();
    // ⟨A²⟩ over the pupil disc: ∫₀¹ 2ρ/√(1 − sin²α·ρ²) dρ.
    let mean = 2.0 * (1.0 - (1.0 - sin2).sqrt()) / sin2;
    let v = 2.0 * std::f64::consts::PI * spec.na * 2050.0 / spec.wavelength_nm;
    let lost = rim / mean * 2.0 / (std::f64::consts::PI * v) * 4.0 * 2f64.sqrt() / (2.0 * std::f64::consts::PI);
    eprintln!("41 px in focus: {s:.4}, predicted {:.4}", 1.0 - lost);
    assert!(
        (s - (1.0 - lost)).abs() < 0.006,
        "receives {s}, predicted {}",
        1.0 - lost
    );
}

/// Without aberrations, in focus, the pupil PSF is the Debye-integral Airy
/// pattern of `ScalarPsf` (same NA, λ, n, same aplanatic apodization): the
/// same radial profile within 0.1 % of the peak out to 1.5 µm, the same
/// FWHM within 0.3 %, and the same pixel image within 0.2 % of its peak.
/// `ScalarPsf` normalizes within its 4 µm table, so its peak is higher by
/// the light beyond 4 µm (≈ 2.6 % by the rim asymptote).
#[test]
fn in_focus_unaberrated_is_the_scalar_airy_pattern() {
    let p = psf(plain());
    let sc = ScalarPsf::new(1.45, 680.0, 1.515);
    let xs: Vec<f64> = (0..1500).map(|i| i as f64).collect();
    let prof = p.intensity(&xs, &[0.0], 0.0).unwrap();
    let shape = xs
        .iter()
        .map(|&r| (prof[r as usize] / prof[0] - sc.at(r) / sc.at(0.0)).abs())
        .fold(0.0, f64::max);
    let half = 0.5 * prof[0];
    let i = prof.iter().position(|&v| v < half).unwrap();
    let fwhm = 2.0 * ((i - 1) as f64 + (prof[i - 1] - half) / (prof[i - 1] - prof[i]));
    let ratio = prof[0] / sc.at(0.0);
    eprintln!(
        "pupil FWHM {fwhm:.2} nm, ScalarPsf {:.2} nm; profile diff {shape:.1e}; peak ratio {ratio:.4}",
        sc.fwhm_nm()
    );
    assert!(shape < 1e-3, "radial profiles differ by {shape} of the peak");
    assert!(
        (fwhm / sc.fwhm_nm() - 1.0).abs() < 3e-3,
        "FWHM {fwhm} vs {}",
        sc.fwhm_nm()
    );
    assert!(ratio > 0.96 && ratio < 0.985, "peak ratio {ratio}");
    // Pixel images (each normalized to its window's sum).
    let w = 21;
    let a = image(&p, w, 10.3, 10.6, 0.0);
    let mut b = vec![0.0; w * w];
    sc.render_add(10.3, 10.6, 1.0, 100.0, w, w, &mut b);
    let (sa, sb): (f64, f64) = (a.iter().sum(), b.iter().sum());
    let a: Vec<f64> = a.iter().map(|v| v / sa).collect();
    let b: Vec<f64> = b.iter().map(|v| v / sb).collect();
    let d = max_abs_diff(&a, &b) / peak(&b);
    assert!(d < 2e-3, "pixel images differ by {d} of the peak");
}

/// On the axis, the unaberrated PSF is a 1-D integral over the pupil
/// radius: I(0, z) = |∫₀¹ A(ρ)·e^{i·k_z(ρ)·z}·ρ dρ|²·2π(NA/λ)² / ∫₀¹ A²ρ dρ
/// per nm², A = (1 − (NA·ρ/n)²)^(−1/4), k_z = (2π/λ)·√(n² − (NA·ρ)²). The
/// 2-D sampled pupil matches it (Simpson, 4000 intervals) within 0.2 % of
/// the in-focus value through ±800 nm (measured ≤ 0.15 %), where the exact
/// curve falls to 1–3 %; the paraxial defocus (a quadratic phase) is off
/// by 30–1600 % beyond ±300 nm at NA 1.45, which the test also checks.
#[test]
fn on_axis_intensity_follows_the_exact_defocus() {
    let spec = plain();
    let p = psf(spec.clone());
    let (na, n, lam) = (spec.na, spec.n_immersion, spec.wavelength_nm);
    let k = 2.0 * std::f64::consts::PI / lam;
    let on_axis = |z: f64, paraxial: bool| {
        let m = 4000;
        let (mut re, mut im, mut e) = (0.0, 0.0, 0.0);
        for j in 0..=m {
            let rho = j as f64 / m as f64;
            let wgt = if j == 0 || j == m {
                1.0
            } else if j % 2 == 1 {
                4.0
            } else {
                2.0
            } / (3.0 * m as f64);
            let a = (1.0 - (na * rho / n).powi(2)).powf(-0.25);
            let phase = if paraxial {
                -k * z * (na * rho).powi(2) / (2.0 * n)
            } else {
                k * z * (n * n - (na * rho).powi(2)).sqrt()
            };
            re += wgt * a * phase.cos() * rho;
            im += wgt * a * phase.sin() * rho;
            e += wgt * a * a * rho;
        }
        (re * re + im * im) * 2.0 * std::f64::consts::PI * (na / lam).powi(2) / e
    };
    let focus = on_axis(0.0, false);
    for z in (-800..=800).step_by(100) {
        let z = z as f64;
        let got = p.intensity(&[0.0], &[0.0], z).unwrap()[0];
        let exact = on_axis(z, false);
        let err = (got - exact).abs() / focus;
        assert!(
            err < 2e-3,
            "z = {z}: {got:.4e} vs exact {exact:.4e} ({err:.1e} of the focus)"
        );
        if z.abs() >= 300.0 {
            let parax = on_axis(z, true);
            assert!(
                (parax / exact - 1.0).abs() > 0.1,
                "z = {z}: paraxial {parax:.4e} ≈ exact {exact:.4e}"
            );
        }
    }
}

/// With astigmatism, σₓ(z) = σ_y(−z) (the pupil's symmetry), the spot is
/// round at z = 0, σₓ is narrowest above focus (z > 0) and σ_y below, at
/// ±200–300 nm; the widths there and at ±600 nm are as documented.
#[test]
fn astigmatism_mirrors_x_and_y_through_focus() {
    let p = psf(PupilSpec::default());
    assert_eq!(p.spec().astig_rms_nm, DEFAULT_ASTIG_RMS_NM);
    let zs: Vec<f64> = (-30..=30).map(|i| i as f64 * 20.0).collect();
    let w: Vec<(f64, f64)> = zs.iter().map(|&z| p.widths_px(z).unwrap()).collect();
    for (i, &z) in zs.iter().enumerate() {
        let (sx, sy) = w[i];
        let (mx, my) = w[zs.len() - 1 - i];
        assert!(
            (sx - my).abs() < 1e-6 * sx && (sy - mx).abs() < 1e-6 * sy,
            "z = {z}: {:?} vs {:?}",
            w[i],
            w[zs.len() - 1 - i]
        );
        if z % 200.0 == 0.0 {
            eprintln!("z {z:6.0} nm: σx {sx:.3} px, σy {sy:.3} px");
        }
    }
    let (s0x, s0y) = p.widths_px(0.0).unwrap();
    assert!((s0x - s0y).abs() < 1e-9 * s0x, "z = 0: {s0x} vs {s0y}");
    let argmin = |f: &dyn Fn(usize) -> f64| (0..zs.len()).min_by(|&a, &b| f(a).total_cmp(&f(b))).unwrap();
    let zx = zs[argmin(&|i| w[i].0)];
    let zy = zs[argmin(&|i| w[i].1)];
    eprintln!("σx narrowest at {zx} nm, σy at {zy} nm");
    assert!((200.0..=300.0).contains(&zx) && zy == -zx, "foci at {zx}, {zy} nm");
    // Narrow axis ≈ 0.9 px at its focus, both 1.3 px at z = 0, and the
    // spot is 2.6 × 6.3 px at ±600 nm.
    assert!((0.85..0.95).contains(&w[argmin(&|i| w[i].0)].0));
    assert!((1.2..1.4).contains(&s0x));
    let (ax, ay) = p.widths_px(600.0).unwrap();
    assert!(
        (2.3..3.0).contains(&ax) && (5.8..6.8).contains(&ay),
        "z = 600: {ax}, {ay}"
    );
    // The sign of the coefficient swaps the axes.
    let q = psf(PupilSpec {
        astig_rms_nm: -DEFAULT_ASTIG_RMS_NM,
        ..PupilSpec::default()
    });
    let (bx, by) = q.widths_px(250.0).unwrap();
    let (cx, cy) = p.widths_px(250.0).unwrap();
    assert!((bx - cy).abs() < 1e-6 * bx && (by - cx).abs() < 1e-6 * by);
}

/// Without astigmatism the image is symmetric in x and y (transposing the
/// emitter's position transposes the image), and without spherical
/// aberration it is even in z; spherical aberration breaks the z symmetry.
#[test]
fn without_astigmatism_x_and_y_are_symmetric() {
    let p = psf(plain());
    let w = 17;
    for z in [-500.0, 0.0, 300.0] {
        let a = image(&p, w, 8.3, 7.6, z);
        let b = image(&p, w, 7.6, 8.3, z);
        for r in 0..w {
            for c in 0..w {
                assert!((a[r * w + c] - b[c * w + r]).abs() < 1e-12, "z = {z}, pixel ({r}, {c})");
            }
        }
        let (sx, sy) = p.widths_px(z).unwrap();
        assert!((sx - sy).abs() < 1e-9 * sx, "z = {z}: {sx} vs {sy}");
        let m = image(&p, w, 8.3, 7.6, -z);
        assert!(max_abs_diff(&a, &m) < 1e-9 * peak(&a), "z = ±{z} differ");
    }
    let s = psf(PupilSpec {
        spherical_rms_nm: 40.0,
        ..plain()
    });
    let (up, down) = (s.widths_px(400.0).unwrap().0, s.widths_px(-400.0).unwrap().0);
    eprintln!("40 nm RMS spherical: σ(+400) {up:.3} px, σ(−400) {down:.3} px");
    assert!(
        (up - down).abs() > 0.05,
        "spherical aberration left σ even in z: {up} vs {down}"
    );
}

/// Widths grow with defocus: without astigmatism monotonically in |z|; with
/// it, each axis away from its own focus, and the round-spot mean σ
/// grows with |z|.
#[test]
fn widths_grow_with_defocus() {
    let p = psf(plain());
    let mut last = 0.0;
    for z in (0..=800).step_by(50) {
        let (s, _) = p.widths_px(z as f64).unwrap();
        assert!(s > last, "z = {z}: σ {s} ≤ {last}");
        last = s;
    }
    let a = psf(PupilSpec::default());
    let (mut lx, mut ly) = (0.0, 0.0);
    for z in (300..=800).step_by(50) {
        let (sx, _) = a.widths_px(z as f64).unwrap();
        let (_, sy) = a.widths_px(-(z as f64)).unwrap();
        assert!(sx > lx && sy > ly, "z = ±{z}");
        (lx, ly) = (sx, sy);
    }
    let mean = |z: f64| {
        let (x, y) = a.widths_px(z).unwrap();
        (x * y).sqrt()
    };
    let mut last = 0.0;
    for z in (0..=800).step_by(100) {
        let m = mean(z as f64);
        assert!(m > last, "z = {z}: mean σ {m}");
        last = m;
    }
}

/// Moving the emitter by a whole pixel moves the image by that pixel
/// exactly; sub-pixel shifts move the (weighted) centroid by the shift
/// within 10⁻⁴ px (measured: ≲ 5·10⁻⁷), and it sits on the emitter.
#[test]
fn shifts_move_the_image() {
    let p = psf(PupilSpec::default());
    let w = 31;
    for z in [-400.0, 0.0, 250.0] {
        let a = image(&p, w, 15.2, 14.7, z);
        let b = image(&p, w, 16.2, 12.7, z);
        // b(r, c) = a(r + 2, c − 1).
        for r in 0..w - 2 {
            for c in 1..w {
                assert!(
                    (b[r * w + c] - a[(r + 2) * w + c - 1]).abs() < 1e-12 * peak(&a),
                    "z = {z}: integer shift, pixel ({r}, {c})"
                );
            }
        }
        let (x0, y0) = centroid(&a, w);
        assert!(
            (x0 - 15.2).abs() < 1e-4 && (y0 - 14.7).abs() < 1e-4,
            "z = {z}: centroid ({x0}, {y0})"
        );
        for d in [0.1, 0.25, 0.5, 0.9] {
            let (x1, _) = centroid(&image(&p, w, 15.2 + d, 14.7, z), w);
            let (_, y1) = centroid(&image(&p, w, 15.2, 14.7 + d, z), w);
            assert!(
                (x1 - x0 - d).abs() < 1e-4 && (y1 - y0 - d).abs() < 1e-4,
                "z = {z}, shift {d}: centroid moved {} px, {} px",
                x1 - x0,
                y1 - y0
            );
        }
    }
}

/// The pupil sampling and the pixel quadrature have converged at the
/// defaults: 64 pupil samples are within 1 % of the peak pixel of 192
/// samples over ±600 nm, and 3 × 3 Gauss–Legendre points per pixel within
/// 10⁻⁴ of 8 × 8.
#[test]
fn sampling_and_quadrature_converge() {
    let p = psf(PupilSpec::default());
    let fine = psf(PupilSpec {
        pupil_samples: 192,
        ..PupilSpec::default()
    });
    let gl8 = psf(PupilSpec {
        oversample: 8,
        ..PupilSpec::default()
    });
    for z in [-600.0, -250.0, 0.0, 400.0, 600.0] {
        let a = image(&p, 25, 12.4, 12.9, z);
        let pk = peak(&a);
        let d_pupil = max_abs_diff(&a, &image(&fine, 25, 12.4, 12.9, z)) / pk;
        let d_quad = max_abs_diff(&a, &image(&gl8, 25, 12.4, 12.9, z)) / pk;
        eprintln!("z {z}: 64 vs 192 samples {d_pupil:.1e}, 3 vs 8 points {d_quad:.1e}");
        assert!(d_pupil < 0.01 && d_quad < 1e-4, "z = {z}: {d_pupil}, {d_quad}");
    }
}

#[test]
fn invalid_specs_and_inputs_are_errors() {
    let d = PupilSpec::default();
    let bad = [
        PupilSpec { na: 1.6, ..d.clone() },
        PupilSpec { na: 1.515, ..d.clone() },
        PupilSpec { na: 0.0, ..d.clone() },
        PupilSpec {
            wavelength_nm: f64::NAN,
            ..d.clone()
        },
        PupilSpec {
            pixel_nm: -100.0,
            ..d.clone()
        },
        PupilSpec {
            astig_rms_nm: f64::INFINITY,
            ..d.clone()
        },
        PupilSpec {
            pupil_samples: 8,
            ..d.clone()
        },
        PupilSpec {
            oversample: 0,
            ..d.clone()
        },
        // 400 nm pixels with 1 point each: coarser than λ/(2NA).
        PupilSpec {
            pixel_nm: 400.0,
            oversample: 1,
            ..d.clone()
        },
    ];
    for s in &bad {
        assert!(PupilPsf::new(s).is_err(), "{s:?} accepted");
    }
    let p = psf(d);
    let mut img = vec![0.0; 13 * 13];
    assert!(p.render_add(6.0, 6.0, 0.0, 1.0, 13, 12, &mut img).is_err());
    assert!(p.render_add(f64::NAN, 6.0, 0.0, 1.0, 13, 13, &mut img).is_err());
    assert!(p.render_add(6.0, 6.0, f64::INFINITY, 1.0, 13, 13, &mut img).is_err());
    assert!(p.render_add(6.0, 6.0, 0.0, -1.0, 13, 13, &mut img).is_err());
    let mut big = vec![0.0; 151 * 2];
    assert!(p.render_add(6.0, 1.0, 0.0, 1.0, 151, 2, &mut big).is_err());
    assert!(p.widths_px(f64::NAN).is_err());
    assert!(p.intensity(&[1e6], &[0.0], 0.0).is_err());
    assert!(img.iter().all(|&v| v == 0.0), "a failed call wrote");
    // An emitter outside its window is fine (its wings land in it).
    assert!(p.render_add(-5.0, 20.0, 0.0, 1.0, 13, 13, &mut img).is_ok());
}

/// Rendering speed (release): `cargo test --release -p smlm-sim --test
/// pupil -- --ignored --nocapture`.
#[test]
#[ignore]
fn render_speed() {
    use std::time::Instant;
    let p = psf(PupilSpec::default());
    for (w, n) in [(13usize, 10_000usize), (21, 2000), (41, 2000)] {
        let mut img = vec![0.0; w * w];
        let t = Instant::now();
        for k in 0..n {
            let z = -600.0 + 1200.0 * (k % 97) as f64 / 96.0;
            let c = w as f64 / 2.0;
            p.render_add(c + 0.37 * (k % 3) as f64, c - 0.21, z, 1000.0, w, w, &mut img)
                .unwrap();
        }
        let s = t.elapsed().as_secs_f64();
        eprintln!(
            "{w}×{w} px: {n} emitters in {s:.2} s ({:.3} ms each)",
            1e3 * s / n as f64
        );
    }
}
