//! 3-D calibration from the bead stacks users have (issue 22 §6), through
//! the real binary: a crop around one bead, and a bright bead with a dim one.

use crate::common;

use common::{fails, ok, p, simulate};
use std::path::Path;

/// Copies the region `x0, y0, w, h` of every frame of `movie` into a new
/// TIFF (a user's crop around a bead).
fn crop(movie: &Path, out: &Path, (x0, y0, w, h): (usize, usize, usize, usize)) {
    use smlm_core::FrameSource;
    let mut src = smlm_io::TiffSource::open(movie).unwrap();
    let sw = src.width();
    let mut wr = smlm_io::StackWriter::create(out, w, h, src.len()).unwrap();
    let mut f = vec![0f32; sw * src.height()];
    for k in 0..src.len() {
        src.read(k, &mut f).unwrap();
        let c: Vec<u16> = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| f[(y0 + r) * sw + x0 + c] as u16)
            .collect();
        wr.push_u16(&c).unwrap();
    }
    wr.finish().unwrap();
}

/// The beads of a simulated stack (beads.csv): x, y (nm), height offset (nm).
fn beads_csv(path: &Path) -> Vec<(f64, f64, f64)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').take(3).map(|x| x.parse().unwrap()).collect();
            (v[0], v[1], v[2])
        })
        .collect()
}

/// One astigmatic bead, 201 planes at 10 nm (−1 to +1 µm), on a 64² px
/// simulated sCMOS camera (pupil PSF, 10⁴ photons, 20 e⁻/px background).
fn one_bead(dir: &Path, seed: &str) {
    simulate(
        dir,
        &[
            "--seed",
            seed,
            "--size",
            "64x64",
            "--frames",
            "1",
            "--pixel-size",
            "100",
            "--psf",
            "pupil",
            "--beads",
            "1",
            "--bead-pairs",
            "0",
            "--bead-z-range",
            "-1000:1000",
            "--bead-z-step",
            "10",
            "--background",
            "20",
        ],
    );
}

/// A 21×21 px crop of 201 planes around one bead (the layout spline tools
/// ship) calibrates, with a warning that one bead cannot be cross-checked
/// and the z precision its photons support; the default window shrinks to
/// fit the crop, with a note. That spline localizes another bead of the
/// same PSF (`localize`, its default ROI) with z RMSE ≤ 1.2× the CRLB over
/// ±600 nm.
#[test]
fn a_one_bead_crop_calibrates_and_localizes_another_bead_at_the_crlb() {
    let t = tempfile::tempdir().unwrap();
    let (a, b) = (t.path().join("a"), t.path().join("b"));
    one_bead(&a, "1");
    one_bead(&b, "5");
    let (x, y, _) = beads_csv(&a.join("beads.csv"))[0];
    let calibrate = |dx: usize, name: &str| -> (String, std::path::PathBuf) {
        let (c0, r0) = ((x / 100.0) as usize - 10 + dx, (y / 100.0) as usize - 10);
        let cropped = t.path().join(format!("{name}.tif"));
        crop(&a.join("beads.tif"), &cropped, (c0, r0, 21, 21));
        let psf = t.path().join(format!("{name}.toml"));
        let origin = format!("{c0},{r0}");
        let said = ok(&[
            "calibrate",
            "psf",
            p(&cropped),
            "--z-step",
            "10",
            "--pixel-size",
            "100",
            "--camera",
            p(&a.join("camera")),
            "--roi-origin",
            &origin,
            "--out",
            p(&psf),
        ]);
        assert!(said.contains("beads: 1 found, 1 used"), "{said}");
        assert!(said.contains("warning: one bead used"), "{said}");
        assert!(said.contains("support a z precision (CRLB, spline)"), "{said}");
        let f = smlm_io::read_psf(&psf).unwrap();
        assert!(
            f.notes.as_deref().unwrap_or("").contains("not cross-checked"),
            "{:?}",
            f.notes
        );
        (said, psf)
    };
    // The crop with the bead one pixel left of its centre: the default
    // 17×17 window (+ 2 px for the fits) does not fit it.
    let (said, off) = calibrate(1, "off");
    assert!(said.contains("note: --half shrunk from 8 to 7 px"), "{said}");
    // A 13×13 crop that the bead fills is still found (the noise from the
    // camera model, not the image's spread) and shrinks the window to 9×9.
    let tight = t.path().join("tight.tif");
    let (c0, r0) = ((x / 100.0) as usize - 6, (y / 100.0) as usize - 6);
    crop(&a.join("beads.tif"), &tight, (c0, r0, 13, 13));
    let origin = format!("{c0},{r0}");
    let out = t.path().join("tight.toml");
    let said = ok(&[
        "calibrate",
        "psf",
        p(&tight),
        "--z-step",
        "10",
        "--pixel-size",
        "100",
        "--camera",
        p(&a.join("camera")),
        "--roi-origin",
        &origin,
        "--out",
        p(&out),
    ]);
    assert!(said.contains("note: --half shrunk from 8 to 4 px"), "{said}");
    // Given, --half is kept: that crop is refused in one line that says why.
    let origin = format!("{},{}", (x / 100.0) as usize - 9, (y / 100.0) as usize - 10);
    let (stack, out) = (t.path().join("off.tif"), t.path().join("given.toml"));
    fails(
        &[
            "calibrate",
            "psf",
            p(&stack),
            "--z-step",
            "10",
            "--pixel-size",
            "100",
            "--camera",
            p(&a.join("camera")),
            "--roi-origin",
            &origin,
            "--half",
            "8",
            "--out",
            p(&out),
        ],
        "--half 8 is too large for this 21×21 px stack",
    );
    assert!(!out.exists());
    assert_eq!(smlm_io::read_psf(&off).unwrap().spline.unwrap().nx, 15);
    // Centred, the default window fits.
    let (said, psf) = calibrate(0, "centred");
    assert!(!said.contains("note:"), "{said}");
    // Another bead of that PSF, localized with the one-bead spline.
    let locs_path = t.path().join("b.csv");
    ok(&[
        "localize",
        p(&b.join("beads.tif")),
        "--camera",
        p(&b.join("camera")),
        "--pixel-size",
        "100",
        "--psf",
        p(&psf),
        "--out",
        p(&locs_path),
    ]);
    let rec = std::fs::read_to_string(locs_path.with_extension("yaml")).unwrap();
    assert!(rec.contains("roi_from: \"the spline's extent less 3 px\""), "{rec}");
    let (bx, by, off) = beads_csv(&b.join("beads.csv"))[0];
    let locs = smlm_io::read_locs_csv(&locs_path).unwrap();
    let (mut ss, mut cr, mut n, mut planes) = (0.0, 0.0, 0usize, 0usize);
    for k in 0..201 {
        let z = -1000.0 + 10.0 * k as f64 + off;
        if z.abs() > 600.0 {
            continue;
        }
        planes += 1;
        // The fit of this plane nearest the bead (a defocused spot may
        // also give a duplicate candidate).
        let Some(l) = locs
            .iter()
            .filter(|l| l.frame == k && (l.x_nm - bx).hypot(l.y_nm - by) < 150.0)
            .min_by(|u, v| {
                (u.x_nm - bx)
                    .hypot(u.y_nm - by)
                    .total_cmp(&(v.x_nm - bx).hypot(v.y_nm - by))
            })
        else {
            continue;
        };
        (ss, cr, n) = (ss + (l.z_nm - z).powi(2), cr + l.crlb_z_nm.powi(2), n + 1);
    }
    assert_eq!(n, planes, "every plane within ±600 nm localized");
    let (rmse, crlb) = ((ss / n as f64).sqrt(), (cr / n as f64).sqrt());
    assert!(
        rmse <= 1.2 * crlb,
        "z RMSE {rmse:.2} nm vs CRLB {crlb:.2} nm over {n} planes"
    );
}

/// A bright bead and one with 5 % of its photons, 2 µm of 20 nm planes:
/// both found and used (weighted by SNR², not cut at 10 % of the
/// brightest), the curves those of the PSF (not pulled by the dim bead's
/// noisy widths), and a leave-one-bead-out check printed for each.
#[test]
fn a_dim_bead_is_used_by_its_snr_and_each_bead_is_checked_by_the_other() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "1",
            "--pixel-size",
            "100",
            "--psf",
            "pupil",
            "--beads",
            "2",
            "--bead-pairs",
            "0",
            "--dim-beads",
            "1",
            "--dim-fraction",
            "0.05",
            "--bead-z-range",
            "-800:800",
        ],
    );
    let psf = t.path().join("psf.toml");
    let said = ok(&[
        "calibrate",
        "psf",
        p(&sim.join("beads.tif")),
        "--z-step",
        "20",
        "--pixel-size",
        "100",
        "--camera",
        p(&sim.join("camera")),
        "--out",
        p(&psf),
    ]);
    assert!(said.contains("beads: 2 found, 2 used"), "{said}");
    let checks: Vec<&str> = said
        .lines()
        .filter(|l| l.contains("under the others' spline"))
        .collect();
    assert_eq!(checks.len(), 2, "{said}");
    // The astigmatic foci of this PSF are ≈ ±240 nm (80 nm rms Z₂²).
    let f = smlm_io::read_psf(&psf).unwrap();
    let a = f.astigmatic.as_ref().unwrap();
    assert!(a.x.c_nm > 150.0 && a.x.c_nm < 330.0, "{a:?}");
    assert!(a.y.c_nm < -150.0 && a.y.c_nm > -330.0, "{a:?}");
    // The dim bead's SNR (≈ 4) is a 15th of the bright one's: its weight
    // SNR² a 200th, so its noisy planes do not pull the models' z error
    // (weighted alike) beyond the bright bead's ~10 nm.
    let snr = |l: &str| -> f64 {
        let s = &l[l.find("(SNR ").unwrap() + 5..];
        s.split(')').next().unwrap().parse().unwrap()
    };
    let (lo, hi) = (snr(checks[0]).min(snr(checks[1])), snr(checks[0]).max(snr(checks[1])));
    assert!(lo < 10.0 && hi > 40.0, "{said}");
    let c = f.calibration.as_ref().unwrap();
    assert!(c.spline_z_error_rms_nm.unwrap() < 15.0, "{c:?}");
    assert!(
        f.notes.as_deref().unwrap_or("").contains("leave-one-bead-out"),
        "{:?}",
        f.notes
    );
}
