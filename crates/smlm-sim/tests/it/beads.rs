//! Simulated bead z-stacks: determinism, placement, camera statistics and
//! the z convention.

use smlm_sim::{BeadStack, BeadStackSpec, CameraSpec, PupilPsf, PupilSpec, SimCamera};

fn uniform_camera(w: usize, h: usize) -> SimCamera {
    SimCamera::new(&CameraSpec {
        width: w,
        height: h,
        uniform: true,
        ..CameraSpec::default()
    })
}

fn small() -> BeadStackSpec {
    BeadStackSpec {
        width: 96,
        height: 80,
        n_beads: 5,
        n_pairs: 1,
        n_frames: 6,
        z_start_nm: -100.0,
        z_step_nm: 40.0,
        min_separation_px: 16.0,
        window_px: 21,
        seed: 7,
        ..BeadStackSpec::default()
    }
}

/// The same spec gives the same beads and frames; frames do not depend on
/// the order they are made in; another seed gives another stack.
#[test]
fn stacks_are_deterministic_from_the_seed() {
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let cam = SimCamera::new(&CameraSpec {
        width: 96,
        height: 80,
        ..CameraSpec::default()
    });
    let a = BeadStack::new(small()).unwrap();
    let b = BeadStack::new(small()).unwrap();
    assert_eq!(a.beads, b.beads);
    let fa = a.render(&psf, &cam).unwrap();
    assert_eq!(fa.len(), 6);
    let mut f = vec![0u16; 96 * 80];
    for k in [4, 1, 5] {
        b.render_frame(&psf, &cam, k, &mut f).unwrap();
        assert_eq!(f, fa[k], "frame {k}");
    }
    assert_ne!(fa[0], fa[1], "frames share their noise");
    let c = BeadStack::new(BeadStackSpec { seed: 8, ..small() }).unwrap();
    assert_ne!(c.beads, a.beads);
    c.render_frame(&psf, &cam, 0, &mut f).unwrap();
    assert_ne!(f, fa[0]);
}

/// n_beads isolated beads and n_pairs pairs: pairs 2–3 px apart, everyone
/// else at least min_separation_px apart and inside the margins; offsets
/// within ±axial_jitter_nm and not all equal.
#[test]
fn beads_are_counted_placed_and_separated() {
    let spec = BeadStackSpec::default();
    let st = BeadStack::new(spec.clone()).unwrap();
    let beads = &st.beads;
    assert_eq!(beads.len(), spec.n_beads + 2 * spec.n_pairs);
    assert_eq!(beads.iter().filter(|b| b.is_paired()).count(), 2 * spec.n_pairs);
    let m = spec.margin_px;
    for (i, b) in beads.iter().enumerate() {
        assert!(b.x_px >= m && b.x_px <= spec.width as f64 - m && b.y_px >= m && b.y_px <= spec.height as f64 - m);
        assert!(b.z_offset_nm.abs() <= spec.axial_jitter_nm);
        if let Some(j) = b.partner {
            assert_eq!(beads[j].partner, Some(i), "partners are mutual");
        }
        for (j, o) in beads.iter().enumerate().filter(|&(j, _)| j != i) {
            let d = ((b.x_px - o.x_px).powi(2) + (b.y_px - o.y_px).powi(2)).sqrt();
            if b.partner == Some(j) {
                assert!((2.0..=3.0).contains(&d), "pair {i}–{j} {d} px apart");
            } else {
                assert!(d >= spec.min_separation_px, "beads {i}, {j} {d} px apart");
            }
        }
    }
    let spread = beads.iter().map(|b| b.z_offset_nm).fold(f64::MIN, f64::max)
        - beads.iter().map(|b| b.z_offset_nm).fold(f64::MAX, f64::min);
    assert!(spread > spec.axial_jitter_nm, "offsets spread only {spread} nm");
}

/// Far from every bead's window the frames read offset + background/gain
/// on average (uniform camera: 100 ADU + 20 e⁻ / 0.5 e⁻/ADU = 140 ADU),
/// within 4 standard errors of the shot and read noise; and the expected
/// photons of a frame add up to background plus the beads' light.
#[test]
fn dark_regions_read_offset_plus_background() {
    let spec = small();
    let (w, h) = (spec.width, spec.height);
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let cam = uniform_camera(w, h);
    let st = BeadStack::new(BeadStackSpec {
        n_frames: 40,
        ..spec.clone()
    })
    .unwrap();
    let half = (spec.window_px / 2) as f64 + 1.0;
    let dark: Vec<usize> = (0..w * h)
        .filter(|&i| {
            let (c, r) = ((i % w) as f64, (i / w) as f64);
            st.beads
                .iter()
                .all(|b| (c - b.x_px.floor()).abs() > half || (r - b.y_px.floor()).abs() > half)
        })
        .collect();
    assert!(dark.len() > 1000, "{} dark pixels", dark.len());
    let frames = st.render(&psf, &cam).unwrap();
    let n = (dark.len() * frames.len()) as f64;
    let mean = frames
        .iter()
        .map(|f| dark.iter().map(|&i| f[i] as f64).sum::<f64>())
        .sum::<f64>()
        / n;
    let g = cam.gain_e_per_adu;
    let expect = 100.0 + spec.background_e / g;
    // Per pixel: (Poisson b + read variance)/g² ADU², plus rounding's 1/12.
    let var = (spec.background_e + cam.read_var_e2[0] as f64) / (g * g) + 1.0 / 12.0;
    let se = (var / n).sqrt();
    eprintln!("dark mean {mean:.3} ADU, expected {expect} ± {se:.3}");
    assert!((mean - expect).abs() < 4.0 * se, "mean {mean} vs {expect} ± {se}");
    // Expected frame: background everywhere, plus each bead's light in its
    // window (≈ 90 % of its photons at 21 px).
    let mut mu = vec![0.0; w * h];
    st.expected_frame(&psf, 2, &mut mu).unwrap();
    let light: f64 = mu.iter().map(|v| v - spec.background_e).sum();
    let nb = st.beads.len() as f64;
    assert!(dark.iter().all(|&i| mu[i] == spec.background_e));
    assert!(
        light < nb * spec.photons && light > 0.85 * nb * spec.photons,
        "beads' light {light} of {}",
        nb * spec.photons
    );
}

/// Each isolated bead is brightest in the frame nearest its own focus,
/// z_k = −(its offset): the centre of its peak-brightness curve (frames
/// above half its maximum) is within 1 frame (20 nm) of `focus_frame`,
/// and the brightest frame within 3; the offsets span ±150 nm, so a stack
/// that ignored them, or ran z the other way, would fail.
#[test]
fn beads_are_brightest_at_their_own_focus() {
    let spec = BeadStackSpec {
        width: 128,
        height: 128,
        n_beads: 8,
        n_pairs: 0,
        photons: 50_000.0,
        background_e: 10.0,
        z_start_nm: -700.0,
        z_step_nm: 20.0,
        n_frames: 61,
        axial_jitter_nm: 150.0,
        window_px: 25,
        seed: 11,
        ..BeadStackSpec::default()
    };
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let cam = uniform_camera(128, 128);
    let st = BeadStack::new(spec.clone()).unwrap();
    let frames = st.render(&psf, &cam).unwrap();
    let g = cam.gain_e_per_adu;
    for (i, b) in st.beads.iter().enumerate() {
        let (c, r) = (b.x_px.floor() as usize, b.y_px.floor() as usize);
        // Photons in the 3 × 3 px around the bead, background removed.
        let curve: Vec<f64> = frames
            .iter()
            .map(|f| {
                let mut s = 0.0;
                for rr in r - 1..=r + 1 {
                    for cc in c - 1..=c + 1 {
                        s += (f[rr * 128 + cc] as f64 - 100.0) * g - spec.background_e;
                    }
                }
                s
            })
            .collect();
        let max = curve.iter().cloned().fold(f64::MIN, f64::max);
        let brightest = curve.iter().position(|&v| v == max).unwrap() as f64;
        let (mut sw, mut swk) = (0.0, 0.0);
        for (k, &v) in curve.iter().enumerate() {
            if v > 0.5 * max {
                sw += v - 0.5 * max;
                swk += (v - 0.5 * max) * k as f64;
            }
        }
        let centre = swk / sw;
        let focus = st.focus_frame(i).unwrap();
        eprintln!(
            "bead {i}: offset {:6.1} nm, focus frame {focus:5.2}, curve centre {centre:5.2}, brightest {brightest}",
            b.z_offset_nm
        );
        assert!((centre - focus).abs() < 1.0, "bead {i}: centre {centre}, focus {focus}");
        assert!(
            (brightest - focus).abs() <= 3.0,
            "bead {i}: brightest {brightest}, focus {focus}"
        );
    }
    let offsets: Vec<f64> = st.beads.iter().map(|b| b.z_offset_nm).collect();
    assert!(offsets.iter().any(|&o| o > 60.0) && offsets.iter().any(|&o| o < -60.0));
}

#[test]
fn impossible_requests_are_errors() {
    let d = small();
    let bad = [
        BeadStackSpec {
            n_beads: 0,
            n_pairs: 0,
            ..d.clone()
        },
        BeadStackSpec {
            n_frames: 0,
            ..d.clone()
        },
        BeadStackSpec {
            n_beads: 500,
            ..d.clone()
        },
        BeadStackSpec {
            margin_px: 50.0,
            ..d.clone()
        },
        BeadStackSpec {
            photons: -1.0,
            ..d.clone()
        },
        BeadStackSpec {
            background_e: f64::NAN,
            ..d.clone()
        },
        BeadStackSpec {
            z_step_nm: f64::INFINITY,
            ..d.clone()
        },
        BeadStackSpec {
            pair_distance_px: (3.0, 2.0),
            ..d.clone()
        },
        BeadStackSpec {
            pair_distance_px: (2.0, 30.0),
            ..d.clone()
        },
        BeadStackSpec {
            window_px: 0,
            ..d.clone()
        },
    ];
    for s in &bad {
        assert!(BeadStack::new(s.clone()).is_err(), "{s:?} accepted");
    }
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let st = BeadStack::new(d.clone()).unwrap();
    let mut f = vec![0u16; 96 * 80];
    // Camera of another size, frame beyond the stack, wrong buffer.
    assert!(st.render_frame(&psf, &uniform_camera(64, 64), 0, &mut f).is_err());
    let cam = uniform_camera(96, 80);
    assert!(st.render_frame(&psf, &cam, 6, &mut f).is_err());
    assert!(st.render_frame(&psf, &cam, 0, &mut f[1..]).is_err());
    // A window wider than the PSF's alias period.
    let coarse = PupilPsf::new(&PupilSpec {
        pupil_samples: 16,
        ..PupilSpec::default()
    })
    .unwrap();
    let wide = BeadStack::new(BeadStackSpec { window_px: 41, ..d }).unwrap();
    assert!(wide.render_frame(&coarse, &cam, 0, &mut f).is_err());
}

/// Rendering speed of the default stack (101 frames × 24 beads, 256 ×
/// 256 px): `cargo test --release -p smlm-sim --test it beads:: -- --ignored
/// --nocapture`.
#[test]
#[ignore]
fn default_stack_speed() {
    use std::time::Instant;
    let spec = BeadStackSpec::default();
    let psf = PupilPsf::new(&PupilSpec::default()).unwrap();
    let cam = SimCamera::new(&CameraSpec {
        width: spec.width,
        height: spec.height,
        ..CameraSpec::default()
    });
    let t = Instant::now();
    let st = BeadStack::new(spec).unwrap();
    let frames = st.render(&psf, &cam).unwrap();
    eprintln!(
        "{} frames × {} beads in {:.2} s",
        frames.len(),
        st.beads.len(),
        t.elapsed().as_secs_f64()
    );
}
