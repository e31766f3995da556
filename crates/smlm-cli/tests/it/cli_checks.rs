//! What a run measures on the movie itself, through the real binary: the
//! PSF width (`--psf-fwhm auto`), the camera-model checks (median χ²/dof and
//! the background noise against the maps), and the table named after its movie.

use crate::common;

use common::{fails, ok, p, simulate};
use std::path::Path;

/// The first number after `key:` in a run record (YAML).
fn record_num(yaml: &Path, key: &str) -> f64 {
    let text = std::fs::read_to_string(yaml).unwrap();
    let pat = format!("{key}:");
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with(&pat))
        .unwrap_or_else(|| panic!("no {key} in {text}"));
    line.trim_start()[pat.len()..].trim().parse().unwrap()
}

/// A copy of `cam` whose variance map predicts `factor`× the variance of a
/// pixel at background `bg_e` (e⁻): σ²' = factor·(σ² + bg) − bg.
fn overstated_camera(cam: &Path, out: &Path, factor: f32, bg_e: f32) {
    std::fs::create_dir_all(out).unwrap();
    for f in std::fs::read_dir(cam).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, out.join(f.file_name().unwrap())).unwrap();
    }
    let (w, h, v) = smlm_io::read_map(&cam.join("variance.tif")).unwrap();
    let v2: Vec<f32> = v.iter().map(|&s| factor * (s + bg_e) - bg_e).collect();
    smlm_io::write_map_f32(&out.join("variance.tif"), w, h, &v2).unwrap();
}

fn warnings(out: &str) -> Vec<&str> {
    out.lines().filter(|l| l.starts_with("warning: ")).collect()
}

/// Matched maps: both figures near 1 and no warning; maps that predict 2×
/// the background's variance: the noise figure near 0.5 (its standard error
/// on ~10⁵ pixel-pairs is < 1 %), χ²/dof well below 1, and a warning for each.
fn check_pair(dir: &Path, sim: &Path, extra: &[&str], bg_e: f32) {
    let movie = sim.join("movie.tif");
    let run = |cam: &Path, name: &str| {
        let out = dir.join(name);
        let mut args = vec!["localize", p(&movie), "--camera", p(cam), "--out", p(&out)];
        args.extend_from_slice(extra);
        (ok(&args), out.with_extension("yaml"))
    };
    let (text, rec) = run(&sim.join("camera"), "matched.csv");
    assert!(warnings(&text).is_empty(), "{text}");
    assert!(text.contains("background noise"), "{text}");
    let noise = record_num(&rec, "background_noise_ratio");
    let chi2 = record_num(&rec, "median_deviance_per_dof");
    assert!((noise - 1.0).abs() < 0.05, "noise ratio {noise}: {text}");
    assert!((chi2 - 1.0).abs() < 0.1, "deviance/dof {chi2}: {text}");
    let cam2 = dir.join("cam2");
    overstated_camera(&sim.join("camera"), &cam2, 2.0, bg_e);
    let (text, rec) = run(&cam2, "overstated.csv");
    let noise = record_num(&rec, "background_noise_ratio");
    assert!((noise - 0.5).abs() < 0.03, "noise ratio {noise}: {text}");
    let w = warnings(&text);
    assert_eq!(w.len(), 2, "{text}");
    assert!(w[0].contains("0.50× as much as the camera model predicts"), "{text}");
    assert!(w[1].contains("deviance/dof"), "{text}");
    assert!(record_num(&rec, "median_deviance_per_dof") < 0.7, "{text}");
}

#[test]
fn run_checks_flag_maps_that_overstate_the_noise_2d_and_3d() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("s2");
    simulate(
        &sim,
        &[
            "--size",
            "96x96",
            "--frames",
            "70",
            "--background",
            "20",
            "--seed",
            "21",
        ],
    );
    check_pair(t.path(), &sim, &[], 20.0);
    let t3 = tempfile::tempdir().unwrap();
    let sim = t3.path().join("s3");
    simulate(
        &sim,
        &[
            "--psf",
            "astigmatic",
            "--size",
            "96x96",
            "--frames",
            "70",
            "--photons",
            "2000",
            "--background",
            "10",
            "--seed",
            "22",
        ],
    );
    let psf = sim.join("psf.toml");
    check_pair(t3.path(), &sim, &["--psf", p(&psf)], 10.0);
}

/// A background that changes from frame to frame (uniform 10–100 e⁻, drawn
/// per frame: a flickering source) is the sample's, not the camera's noise:
/// matched maps still give a noise ratio of 1 (its standard error on ~10⁵
/// pixel-pairs is < 1 %; was 14.9 with the pairs' level change counted as
/// noise) and no warning.
#[test]
fn a_background_that_changes_between_frames_is_not_camera_noise() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("s");
    simulate(
        &sim,
        &[
            "--size",
            "96x96",
            "--frames",
            "70",
            "--background",
            "10:100",
            "--seed",
            "24",
        ],
    );
    let out = t.path().join("l.csv");
    let text = ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&sim.join("camera")),
        "--out",
        p(&out),
    ]);
    let noise = record_num(&out.with_extension("yaml"), "background_noise_ratio");
    assert!((noise - 1.0).abs() < 0.05, "noise ratio {noise}: {text}");
    assert!(warnings(&text).is_empty(), "{text}");
}

#[test]
fn run_checks_of_a_split_view() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--split",
            "left-right",
            "--size",
            "192x96",
            "--frames",
            "40",
            "--pixel-size",
            "100",
            "--psf-fwhm",
            "306",
            "--spacing",
            "10",
            "--margin",
            "7",
            "--photons",
            "1000:3000",
            "--background",
            "10",
            "--seed",
            "5",
        ],
    );
    let cam = sim.join("camera");
    let reg = t.path().join("reg.toml");
    ok(&[
        "calibrate",
        "split",
        p(&sim.join("beads.tif")),
        "--split",
        "left-right",
        "--camera",
        p(&cam),
        "--pixel-size",
        "100",
        "--out",
        p(&reg),
    ]);
    let run = |cam: &Path, name: &str| {
        let out = t.path().join(name);
        let text = ok(&[
            "localize",
            p(&sim.join("movie.tif")),
            "--camera",
            p(cam),
            "--split",
            "left-right",
            "--registration",
            p(&reg),
            "--pixel-size",
            "100",
            "--out",
            p(&out),
        ]);
        (text, out.with_extension("yaml"))
    };
    let (text, rec) = run(&cam, "matched.csv");
    assert!(warnings(&text).is_empty(), "{text}");
    let noise = record_num(&rec, "background_noise_ratio");
    assert!((noise - 1.0).abs() < 0.05, "noise ratio {noise}: {text}");
    let cam2 = t.path().join("cam2");
    overstated_camera(&cam, &cam2, 2.0, 10.0);
    let (text, rec) = run(&cam2, "overstated.csv");
    let noise = record_num(&rec, "background_noise_ratio");
    assert!((noise - 0.5).abs() < 0.03, "noise ratio {noise}: {text}");
    assert!(
        warnings(&text)
            .iter()
            .any(|w| w.contains("as much as the camera model predicts")),
        "{text}"
    );
}

/// A 430 nm PSF on 160 nm pixels at 1 emitter/µm² (the real sCMOS movie's
/// optics): the default run measures the width within 3 % and finds what a
/// run given the true width finds.
#[test]
fn the_psf_width_is_measured_by_default() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("wide");
    // 128² px of 160 nm: 419 µm², 419 emitters per frame.
    simulate(
        &sim,
        &[
            "--size",
            "128x128",
            "--frames",
            "24",
            "--pixel-size",
            "160",
            "--psf-fwhm",
            "430",
            "--layout",
            "random",
            "--density",
            "419",
            "--min-distance",
            "1",
            "--photons",
            "1000:3000",
            "--background",
            "20",
            "--seed",
            "23",
        ],
    );
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    let run = |name: &str, extra: &[&str]| {
        let out = t.path().join(name);
        let mut args = vec![
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--pixel-size",
            "160",
            "--out",
            p(&out),
        ];
        args.extend_from_slice(extra);
        let text = ok(&args);
        let locs = smlm_io::read_locs_csv(&out).unwrap();
        let (_, det) = smlm_pipeline::eval::match_locs(&truth, &locs, 160.0);
        (text, det.recall(), out.with_extension("yaml"))
    };
    let (text, recall, rec) = run("auto.csv", &[]);
    let fwhm = record_num(&rec, "measured_fwhm_nm");
    assert!((fwhm / 430.0 - 1.0).abs() < 0.03, "measured {fwhm} nm: {text}");
    assert!(text.contains("PSF FWHM") && text.contains("spots in"), "{text}");
    assert!(record_num(&rec, "fwhm_nm") == fwhm, "the run uses what it measured");
    let (_, right, _) = run("given.csv", &["--psf-fwhm", "430"]);
    assert!(recall >= 0.99 * right, "recall {recall} vs {right} at the true width");
    // A given width far off is used, with a warning naming both.
    let (text, _, _) = run("narrow.csv", &["--psf-fwhm", "230"]);
    let w = warnings(&text);
    assert!(
        w.iter()
            .any(|l| l.contains("--psf-fwhm 230 nm disagrees") && l.contains("measured")),
        "{text}"
    );
}

/// Too few isolated spots for a width: a warning, and the default used.
#[test]
fn too_few_spots_for_a_width_warn_and_use_the_default() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("few");
    simulate(
        &sim,
        &["--size", "48x48", "--frames", "3", "--spacing", "20", "--seed", "24"],
    );
    let out = t.path().join("l.csv");
    let text = ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&sim.join("camera")),
        "--out",
        p(&out),
    ]);
    assert!(
        warnings(&text)
            .iter()
            .any(|l| l.contains("cannot measure the PSF width") && l.contains("using the default 230 nm")),
        "{text}"
    );
    assert!((record_num(&out.with_extension("yaml"), "fwhm_nm") - 230.0).abs() < 1e-6);
}

/// A table named after its movie (crop.tif → crop.csv, record crop.yaml):
/// allowed unless crop.yaml exists and is not this table's own record.
#[test]
fn a_table_may_be_named_after_its_movie() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("s");
    simulate(&sim, &["--size", "48x48", "--frames", "4", "--seed", "25"]);
    let movie = t.path().join("crop.tif");
    std::fs::copy(sim.join("movie.tif"), &movie).unwrap();
    let out = t.path().join("crop.csv");
    let cam = sim.join("camera");
    let args = [
        "localize",
        p(&movie),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70",
        "--out",
        p(&out),
    ];
    ok(&args);
    assert!(t.path().join("crop.yaml").exists());
    // Again: crop.yaml is this table's own record now.
    ok(&args);
    // Another tool's crop.yaml is not replaced.
    std::fs::write(t.path().join("crop.yaml"), "acquisition: theirs\n").unwrap();
    fails(&args, "would replace the movie's record");
    assert_eq!(
        std::fs::read_to_string(t.path().join("crop.yaml")).unwrap(),
        "acquisition: theirs\n"
    );
}
