//! Tests that drive the real `smlm` binary, as a user would.

use std::path::Path;
use std::process::Command;

use crate::common;
use common::{fails, ok, p, simulate, smlm};

/// A seeded uniform generator for the tables the tests make.
struct Xorshift(u64);

impl Xorshift {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A standard normal draw (Box–Muller).
    fn normal(&mut self) -> f64 {
        (-2.0 * self.uniform().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }

    /// A localization of the site (x, y) nm in `frame`, with precision σ nm.
    fn localize(&mut self, x: f64, y: f64, sigma: f64, frame: usize) -> smlm_core::Localization {
        smlm_core::Localization {
            frame,
            x_nm: x + sigma * self.normal(),
            y_nm: y + sigma * self.normal(),
            unc_x_nm: sigma,
            unc_y_nm: sigma,
            ..Default::default()
        }
    }
}

fn read_map(path: &Path) -> Vec<f32> {
    smlm_io::read_map(path).unwrap().2
}

/// `smlm calibrate dark DIR/dark.tif --gain 0.5 --out CAM [extra]`; returns its output.
fn calibrate_dark(sim: &Path, cam: &Path, extra: &[&str]) -> String {
    let dark = sim.join("dark.tif");
    let mut args = vec!["calibrate", "dark", p(&dark), "--gain", "0.5", "--out", p(cam)];
    args.extend_from_slice(extra);
    ok(&args)
}

/// `smlm localize SIM/movie.tif --camera SIM/camera --out OUT [extra]`; its output.
fn localize_sim(sim: &Path, out: &Path, extra: &[&str]) -> String {
    let (movie, camera) = (sim.join("movie.tif"), sim.join("camera"));
    let mut args = vec!["localize", p(&movie), "--camera", p(&camera), "--out", p(out)];
    args.extend_from_slice(extra);
    ok(&args)
}

#[test]
fn dark_calibration_recovers_offset_and_variance_to_their_statistical_limits() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    // 1000 dark frames at 1.5 e⁻ / 0.5 e⁻/ADU = 3 ADU read noise.
    simulate(
        &sim,
        &[
            "--size",
            "64x48",
            "--frames",
            "1",
            "--dark-frames",
            "1000",
            "--seed",
            "5",
        ],
    );
    let cam = t.path().join("cam");
    let out = calibrate_dark(&sim, &cam, &[]);
    assert!(out.contains("read noise"), "{out}");
    let (o_true, o_meas) = (
        read_map(&sim.join("camera/offset.tif")),
        read_map(&cam.join("offset.tif")),
    );
    let (v_true, v_meas) = (
        read_map(&sim.join("camera/variance.tif")),
        read_map(&cam.join("variance.tif")),
    );
    let n = o_true.len() as f64;
    let mae: f64 = o_true
        .iter()
        .zip(&o_meas)
        .map(|(a, b)| (a - b).abs() as f64)
        .sum::<f64>()
        / n;
    // E|mean error| = √(2/π)·√(σ²/1000) per pixel with σ² in ADU² (+1/12 for rounding).
    let expect: f64 = v_true
        .iter()
        .map(|v| (2.0 / std::f64::consts::PI).sqrt() * ((*v as f64 / 0.25 + 1.0 / 12.0) / 1000.0).sqrt())
        .sum::<f64>()
        / n;
    assert!(
        (mae / expect - 1.0).abs() < 0.1,
        "offset MAE {mae:.4} ADU, expected {expect:.4}"
    );
    assert!(mae < 0.1, "offset MAE {mae}");
    // Variance: the sd of a 1000-frame variance estimate is √(2/999) ≈ 4.5 %.
    let within = v_true
        .iter()
        .zip(&v_meas)
        .filter(|(a, b)| ((*b / *a) - 1.0).abs() < 0.10)
        .count();
    assert!(within as f64 / n > 0.95, "only {within} of {n} variances within 10 %");
    let toml = std::fs::read_to_string(cam.join("camera.toml")).unwrap();
    assert!(toml.contains("gain = 0.5"), "{toml}");
}

#[test]
fn flat_calibration_recovers_a_2_percent_flat_field() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "96x96",
            "--frames",
            "1",
            "--flat-sd",
            "0.02",
            "--dark-frames",
            "200",
            "--flat-frames",
            "100",
            "--seed",
            "9",
        ],
    );
    let cam = t.path().join("cam");
    calibrate_dark(&sim, &cam, &[]);
    let out = ok(&["calibrate", "flat", p(&sim.join("flat.tif")), "--camera", p(&cam)]);
    assert!(out.contains("sensitivity variation"), "{out}");
    let truth = read_map(&sim.join("camera/flatfield.tif"));
    let meas = read_map(&cam.join("flatfield.tif"));
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for r in 10..86 {
        for c in 10..86 {
            a.push(truth[r * 96 + c] as f64);
            b.push(meas[r * 96 + c] as f64);
        }
    }
    let corr = smlm_core::stats::correlation(&a, &b);
    assert!(corr > 0.9, "correlation {corr}");
}

#[test]
fn localize_writes_thunderstorm_csv_with_the_pixel_centre_convention() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "20",
            "--photons",
            "3000",
            "--background",
            "10",
            "--seed",
            "3",
        ],
    );
    let csv = t.path().join("locs.csv");
    let out = ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&sim.join("camera")),
        "--pixel-size",
        "70",
        "--out",
        p(&csv),
    ]);
    assert!(out.contains("localized") && out.contains("wrote"), "{out}");
    // Its run record, beside it: the pixel size under Picasso's key; the
    // simulation's record is beside its movie and its truth table.
    for f in ["movie.yaml", "truth.yaml"] {
        let r = std::fs::read_to_string(sim.join(f)).unwrap();
        assert!(
            r.contains("Pixelsize: 70.0") && r.contains("simulated: true"),
            "{f}: {r}"
        );
    }
    let rec = std::fs::read_to_string(t.path().join("locs.yaml")).unwrap();
    assert!(
        rec.contains("Pixelsize: 70.0") && rec.contains("estimator: \"mle\""),
        "{rec}"
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let header = text.lines().next().unwrap();
    assert!(header.starts_with(
        r#""id","frame","x [nm]","y [nm]","sigma [nm]","intensity [photon]","offset [photon]","bkgstd [photon]","uncertainty_xy [nm]""#
    ));
    let locs = smlm_io::read_locs_csv(&csv).unwrap();
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    assert_eq!(locs.len(), truth.len());
    // First data row is frame 1 (1-based in the file, 0-based in memory).
    assert!(text.lines().nth(1).unwrap().starts_with("1,1,"));
    let (pairs, score) = smlm_pipeline::eval::match_locs(&truth, &locs, 70.0);
    assert_eq!(score.matched, truth.len());
    // Positions agree with the truth to a few nm: no half-pixel shift.
    let e = smlm_pipeline::eval::error_stats(&truth, &locs, &pairs, None);
    assert!(e.bias_x_nm.abs() < 1.0 && e.bias_y_nm.abs() < 1.0, "{e:?}");
    assert!(e.rmse_x_nm < 5.0, "{e:?}");
    // No temporary file is left behind.
    let names: Vec<String> = std::fs::read_dir(t.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains("tmp")), "{names:?}");
}

/// An ImageJ hyperstack of `frames` time points × `channels` channels
/// (channel fastest), channel c's pixels all `base + 1000·c` plus the
/// simulated movie's frame t.
fn write_hyperstack(path: &Path, movie: &Path, channels: usize, frames: usize) {
    use tiff::encoder::{colortype, TiffEncoder};
    let mut src = smlm_io::TiffSource::open(movie).unwrap();
    use smlm_core::FrameSource;
    let (w, h) = (src.width(), src.height());
    let mut f = vec![0.0f32; w * h];
    let mut file = std::fs::File::create(path).unwrap();
    let mut enc = TiffEncoder::new(&mut file).unwrap();
    let desc = format!(
        "ImageJ=1.54f\nimages={}\nchannels={channels}\nframes={frames}\nhyperstack=true\n",
        channels * frames
    );
    for t in 0..frames {
        src.read(t, &mut f).unwrap();
        for c in 0..channels {
            // Channel 2 is the movie; others are dark.
            let px: Vec<u16> = f.iter().map(|&v| if c == 1 { v as u16 } else { 100 }).collect();
            let mut img = enc.new_image::<colortype::Gray16>(w as u32, h as u32).unwrap();
            if t == 0 && c == 0 {
                img.encoder()
                    .write_tag(tiff::tags::Tag::ImageDescription, desc.as_str())
                    .unwrap();
            }
            img.write_data(&px).unwrap();
        }
    }
}

#[test]
fn inputs_that_would_silently_go_wrong_get_an_error_or_a_warning() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "32x32", "--frames", "3", "--seed", "4"]);
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    let out = t.path().join("l.csv");
    let base = ["localize", p(&movie), "--camera", p(&cam), "--out", p(&out)];
    let with = |extra: &[&'static str]| -> Vec<&str> { base.iter().copied().chain(extra.iter().copied()).collect() };

    // A movie smaller than the maps needs its origin on the sensor.
    let small = t.path().join("small.tif");
    {
        use smlm_core::FrameSource;
        let mut src = smlm_io::TiffSource::open(&movie).unwrap();
        let mut f = vec![0.0f32; 32 * 32];
        let mut wr = smlm_io::StackWriter::create(&small, 16, 16, 3).unwrap();
        for i in 0..3 {
            src.read(i, &mut f).unwrap();
            let crop: Vec<u16> = (0..16 * 16).map(|k| f[(8 + k / 16) * 32 + 8 + k % 16] as u16).collect();
            wr.push_u16(&crop).unwrap();
        }
        wr.finish().unwrap();
    }
    let small_args = [
        "localize",
        p(&small),
        "--camera",
        p(&cam),
        "--out",
        p(&out),
        "--pixel-size",
        "70",
    ];
    fails(&small_args, "--roi-origin");
    assert!(!out.exists());
    let mut a = small_args.to_vec();
    a.extend(["--roi-origin", "8,8"]);
    ok(&a);

    // An offset-subtracted float movie: warned about.
    let sub = t.path().join("subtracted.tif");
    {
        use smlm_core::FrameSource;
        let offset = read_map(&cam.join("offset.tif"));
        let mut src = smlm_io::TiffSource::open(&movie).unwrap();
        let mut f = vec![0.0f32; 32 * 32];
        let mut wr = smlm_io::StackWriter::create(&sub, 32, 32, 3).unwrap();
        for i in 0..3 {
            src.read(i, &mut f).unwrap();
            let d: Vec<f32> = f.iter().zip(&offset).map(|(v, o)| v - o).collect();
            wr.push_f32(&d).unwrap();
        }
        wr.finish().unwrap();
    }
    let said = ok(&[
        "localize",
        p(&sub),
        "--camera",
        p(&cam),
        "--out",
        p(&out),
        "--pixel-size",
        "70",
    ]);
    assert!(
        said.contains("warning:") && said.contains("offset-subtracted"),
        "{said}"
    );
    // (A width given: three spots are too few to measure one.)
    let said = ok(&with(&["--pixel-size", "70", "--psf-fwhm", "230"]));
    assert!(!said.contains("warning:"), "{said}");

    // An ImageJ hyperstack: refused without --channel; one channel with it.
    let hs = t.path().join("hyper.tif");
    write_hyperstack(&hs, &movie, 2, 3);
    let hs_args = [
        "localize",
        p(&hs),
        "--camera",
        p(&cam),
        "--out",
        p(&out),
        "--pixel-size",
        "70",
    ];
    fails(&hs_args, "--channel");
    let mut a = hs_args.to_vec();
    a.extend(["--channel", "3"]);
    fails(&a, "--channel must be 1 to 2");
    let mut a = hs_args.to_vec();
    a.extend(["--channel", "2"]);
    ok(&a);
    let from_hs = std::fs::read_to_string(&out).unwrap();
    ok(&with(&["--pixel-size", "70"]));
    let direct = std::fs::read_to_string(&out).unwrap();
    assert!(direct.lines().count() > 1);
    assert_eq!(from_hs, direct, "channel 2 of the hyperstack is the movie");

    // Options that cannot work, with a hint at the likely mistake.
    fails(&with(&["--pixel-size", "70", "--max-iterations", "0"]), "iteration cap");
    fails(
        &with(&["--pixel-size", "70", "--min-distance", "1000000"]),
        "at most 100",
    );
    fails(
        &with(&["--pixel-size", "70", "--background", "temporal:10"]),
        "needs at least 21 frames",
    );
    // The run record must not replace the table or the movie's record.
    let y = t.path().join("l.yaml");
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--pixel-size",
            "70",
            "--out",
            p(&y),
        ],
        "run record",
    );
    let m_csv = sim.join("movie.csv");
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--pixel-size",
            "70",
            "--out",
            p(&m_csv),
        ],
        "movie's record",
    );
    fails(&with(&["--pixel-size", "0.07"]), "µm");
    // A usage error points to the subcommand's help.
    fails(&with(&["--bogus"]), "smlm localize --help");
    fails(&["calibrate", "dark", p(&movie)], "smlm calibrate dark --help");

    // The pixel size comes from the simulated movie's record; without one
    // it must be given.
    ok(&base);
    let rec = std::fs::read_to_string(t.path().join("l.yaml")).unwrap();
    assert!(
        rec.contains("Pixelsize: 70.0") && rec.contains("pixel_size_from: \"the movie's record\""),
        "{rec}"
    );
    std::fs::remove_file(sim.join("movie.yaml")).unwrap();
    fails(&base, "--pixel-size");

    // The output's directory is created, as simulate and calibrate do.
    let deep = t.path().join("new/dir/locs.csv");
    ok(&[
        "localize",
        p(&movie),
        "--camera",
        p(&cam),
        "--out",
        p(&deep),
        "--pixel-size",
        "70",
    ]);
    assert!(deep.exists() && t.path().join("new/dir/locs.yaml").exists());
}

#[test]
fn crlb_takes_the_psf_fwhm_as_localize_does() {
    let a = ok(&[
        "crlb",
        "--photons",
        "1000",
        "--background",
        "20",
        "--pixel-size",
        "70",
        "--psf-fwhm",
        "230",
    ]);
    let b = ok(&[
        "crlb",
        "--photons",
        "1000",
        "--background",
        "20",
        "--pixel-size",
        "70",
        "--sigma",
        "97.6717",
    ]);
    assert_eq!(a.lines().nth(1), b.lines().nth(1), "{a}\n{b}");
    fails(
        &[
            "crlb",
            "--photons",
            "1000",
            "--background",
            "20",
            "--pixel-size",
            "70",
            "--sigma",
            "97",
            "--psf-fwhm",
            "230",
        ],
        "cannot be used with",
    );
}

#[test]
fn uncorrected_fallback_and_scalar_camera_run() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "48x48", "--frames", "5", "--seed", "4"]);
    let csv = t.path().join("u.csv");
    let out = ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&sim.join("camera")),
        "--pixel-size",
        "70",
        "--out",
        p(&csv),
        "--uncorrected",
    ]);
    assert!(out.contains("uncorrected"), "{out}");
    // A camera directory with scalars only.
    let scal = t.path().join("scalar");
    std::fs::create_dir(&scal).unwrap();
    std::fs::write(
        scal.join("camera.toml"),
        "gain = 0.5\noffset = 100.0\nread_noise = 1.5\n",
    )
    .unwrap();
    let out = ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&scal),
        "--pixel-size",
        "70",
        "--out",
        p(&csv),
        "--estimator",
        "mle",
    ]);
    assert!(out.contains("uniform camera"), "{out}");
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    let locs = smlm_io::read_locs_csv(&csv).unwrap();
    let (_, score) = smlm_pipeline::eval::match_locs(&truth, &locs, 70.0);
    assert_eq!(score.matched, truth.len());
}

#[test]
fn roi_origin_selects_the_maps_of_a_sub_region() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "48x40", "--frames", "2", "--seed", "6"]);
    let csv = t.path().join("r.csv");
    // The 48×40 movie inside a 48×40 sensor fits only at 0,0.
    fails(
        &[
            "localize",
            p(&sim.join("movie.tif")),
            "--camera",
            p(&sim.join("camera")),
            "--pixel-size",
            "70",
            "--out",
            p(&csv),
            "--roi-origin",
            "1,0",
        ],
        "not covered",
    );
    assert!(!csv.exists());
}

#[test]
fn bad_input_gives_one_line_errors_and_no_output() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "32x32", "--frames", "2", "--seed", "8"]);
    let movie = sim.join("movie.tif");
    let camdir = sim.join("camera");
    let out = t.path().join("o.csv");
    let loc = |m: &Path, c: &Path, o: &Path| -> Vec<String> {
        ["localize", p(m), "--camera", p(c), "--pixel-size", "70", "--out", p(o)]
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let run = |v: Vec<String>, expect: &str| {
        let r: Vec<&str> = v.iter().map(|s| s.as_str()).collect();
        fails(&r, expect);
    };
    // Missing movie.
    run(loc(&t.path().join("nope.tif"), &camdir, &out), "nope.tif");
    // Not a TIFF.
    let junk = t.path().join("junk.tif");
    std::fs::write(&junk, b"this is not a tiff file at all").unwrap();
    run(loc(&junk, &camdir, &out), "tiff");
    // Truncated TIFF.
    let bytes = std::fs::read(&movie).unwrap();
    let trunc = t.path().join("trunc.tif");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    run(loc(&trunc, &camdir, &out), "trunc");
    // Empty file.
    let empty = t.path().join("empty.tif");
    std::fs::write(&empty, b"").unwrap();
    run(loc(&empty, &camdir, &out), "empty.tif");
    // A TIFF header with no pages (first IFD offset 0): zero frames.
    let zero = t.path().join("zero.tif");
    std::fs::write(&zero, [0x49, 0x49, 42, 0, 0, 0, 0, 0]).unwrap();
    run(loc(&zero, &camdir, &out), "zero.tif");
    // Thread counts no machine runs (they aborted, or tried to allocate
    // 275 GB): refused before any output, so the next plain run starts.
    for n in ["40000", "4294967296"] {
        let mut v = loc(&movie, &camdir, &out);
        v.extend(["--threads".to_string(), n.to_string()]);
        run(v, "--threads must be 1 to 1024");
        assert!(!out.exists() && !t.path().join("o.partial.csv").exists());
    }
    // A record path that is a directory, and a table beside another table
    // of its stem (they would share its record): refused before any work.
    let dir_rec = t.path().join("d.yaml");
    std::fs::create_dir(&dir_rec).unwrap();
    run(loc(&movie, &camdir, &t.path().join("d.csv")), "is a directory");
    assert!(!t.path().join("d.csv").exists());
    let first = t.path().join("pair.csv");
    ok(&loc(&movie, &camdir, &first)
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>());
    run(loc(&movie, &camdir, &t.path().join("pair.hdf5")), "is the record of");
    assert!(!t.path().join("pair.hdf5").exists());
    // A pixel size in the wrong unit by far: a short line that says so.
    let mut v = loc(&movie, &camdir, &out);
    v[5] = "1e-308".into();
    let err = {
        let r: Vec<&str> = v.iter().map(|s| s.as_str()).collect();
        fails(&r, "pixel size")
    };
    assert!(err.len() < 300, "{} characters: {err}", err.len());
    // Maps of the wrong size.
    let small = t.path().join("small");
    std::fs::create_dir(&small).unwrap();
    std::fs::write(small.join("camera.toml"), "gain = 0.5\n").unwrap();
    smlm_io::write_map_f32(&small.join("offset.tif"), 16, 16, &[100.0; 256]).unwrap();
    smlm_io::write_map_f32(&small.join("variance.tif"), 16, 16, &[2.0; 256]).unwrap();
    run(loc(&movie, &small, &out), "not covered");
    // Maps of different sizes.
    smlm_io::write_map_f32(&small.join("variance.tif"), 8, 8, &[2.0; 64]).unwrap();
    run(loc(&movie, &small, &out), "variance");
    // A negative variance in a map (a wrong file: no dark series gives one).
    let nan = t.path().join("nan");
    std::fs::create_dir(&nan).unwrap();
    std::fs::write(nan.join("camera.toml"), "gain = 0.5\n").unwrap();
    let mut var = vec![2.0f32; 32 * 32];
    var[40] = -1.0;
    smlm_io::write_map_f32(&nan.join("offset.tif"), 32, 32, &[100.0; 1024]).unwrap();
    smlm_io::write_map_f32(&nan.join("variance.tif"), 32, 32, &var).unwrap();
    run(loc(&movie, &nan, &out), "invalid value");
    // A NaN offset is an unmeasured pixel: a blemish, and the user is told.
    let mut off = vec![100.0f32; 32 * 32];
    off[40] = f32::NAN;
    smlm_io::write_map_f32(&nan.join("offset.tif"), 32, 32, &off).unwrap();
    smlm_io::write_map_f32(&nan.join("variance.tif"), 32, 32, &[2.0; 1024]).unwrap();
    let v = loc(&movie, &nan, &out);
    let said = ok(&v.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert!(said.contains("note: 1 pixel") && said.contains("blemish"), "{said}");
    std::fs::remove_file(&out).unwrap();
    std::fs::remove_file(out.with_extension("yaml")).unwrap();
    // Gain ≤ 0.
    let g0 = t.path().join("g0");
    std::fs::create_dir(&g0).unwrap();
    std::fs::write(g0.join("camera.toml"), "gain = -1\noffset = 100\nread_noise = 1\n").unwrap();
    run(loc(&movie, &g0, &out), "gain");
    fails(
        &[
            "calibrate",
            "dark",
            p(&movie),
            "--gain",
            "0",
            "--out",
            p(&t.path().join("c")),
        ],
        "gain",
    );
    // Missing camera directory.
    run(loc(&movie, &t.path().join("nocam"), &out), "nocam");
    // Unwritable output path.
    // (a missing directory is created, but not inside a file)
    std::fs::write(t.path().join("blocker"), b"a file").unwrap();
    run(loc(&movie, &camdir, &t.path().join("blocker/dir/o.csv")), "blocker");
    // Bad option values.
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&camdir),
            "--pixel-size",
            "-70",
            "--out",
            p(&out),
        ],
        "pixel size",
    );
    fails(
        &["localize", p(&movie), "--camera", p(&camdir), "--pixel-size", "70"],
        "--out",
    );
    fails(
        &[
            "crlb",
            "--photons",
            "0",
            "--background",
            "1",
            "--pixel-size",
            "70",
            "--sigma",
            "100",
        ],
        "photons",
    );
    assert!(!out.exists(), "no output after failures");
}

#[test]
fn crlb_command_prints_the_bound() {
    let out = ok(&[
        "crlb",
        "--photons",
        "1000",
        "--background",
        "20",
        "--pixel-size",
        "70",
        "--sigma",
        "97.7",
        "--read-noise",
        "1.5",
    ]);
    let line = out.lines().find(|l| l.contains("x, y:")).unwrap();
    let v: f64 = line.split_whitespace().nth(2).unwrap().parse().unwrap();
    // The library's bound for the same conditions, centred emitter: ~5 nm.
    assert!(v > 3.0 && v < 7.0, "{line}");
}

#[test]
fn demo_runs_and_shows_the_three_arms() {
    let out = ok(&["demo", "--frames", "20"]);
    for s in ["uniform sensor", "sCMOS, corrected", "sCMOS, uncorrected", "CRLB"] {
        assert!(out.contains(s), "{out}");
    }
}

#[test]
fn advise_reads_a_camera_directory_and_recommends() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "1",
            "--noisy-fraction",
            "0.05",
            "--seed",
            "12",
        ],
    );
    let out = ok(&[
        "advise",
        "--camera",
        p(&sim.join("camera")),
        "--photons",
        "1000",
        "--background",
        "5",
        "--pixel-size",
        "70",
    ]);
    assert!(
        out.contains("Recommendation") && out.contains("Read-noise correction"),
        "{out}"
    );
    fails(
        &[
            "advise",
            "--camera",
            p(&sim.join("camera")),
            "--photons",
            "-1",
            "--background",
            "5",
            "--pixel-size",
            "70",
        ],
        "photons",
    );
}

#[test]
fn validate_rejects_an_unwritable_output() {
    let t = tempfile::tempdir().unwrap();
    let file = t.path().join("f");
    std::fs::write(&file, b"x").unwrap();
    fails(&["validate", "--quick", "--out", p(&file.join("sub"))], "cannot create");
}

#[test]
fn blemish_flags_from_dark_calibration_are_used_by_localize() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    // Many hot pixels so that some are flagged on a small sensor.
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "10",
            "--hot-fraction",
            "0.01",
            "--dark-frames",
            "50",
            "--seed",
            "21",
        ],
    );
    let cam = t.path().join("cam");
    let out = calibrate_dark(&sim, &cam, &["--blemish-offset", "40"]);
    let flagged: usize = out
        .lines()
        .find(|l| l.contains("blemish pixels flagged"))
        .and_then(|l| l.rsplit(':').next())
        .and_then(|v| v.trim().parse().ok())
        .unwrap();
    assert!(flagged > 0, "{out}");
    assert!(cam.join("blemish.tif").exists());
    let csv = t.path().join("b.csv");
    ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70",
        "--out",
        p(&csv),
    ]);
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    let locs = smlm_io::read_locs_csv(&csv).unwrap();
    let (_, score) = smlm_pipeline::eval::match_locs(&truth, &locs, 70.0);
    assert_eq!(score.matched, truth.len());
    assert!(score.precision() > 0.95, "{score:?}");
}

#[test]
fn scalar_psf_movies_localize_despite_the_model_mismatch() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "20",
            "--psf",
            "scalar",
            "--photons",
            "3000",
            "--background",
            "10",
            "--seed",
            "13",
        ],
    );
    let csv = t.path().join("s.csv");
    ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&sim.join("camera")),
        "--pixel-size",
        "70",
        "--out",
        p(&csv),
    ]);
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    let locs = smlm_io::read_locs_csv(&csv).unwrap();
    let (pairs, score) = smlm_pipeline::eval::match_locs(&truth, &locs, 70.0);
    assert_eq!(score.matched, truth.len());
    let e = smlm_pipeline::eval::error_stats(&truth, &locs, &pairs, None);
    // A symmetric PSF: no bias from the mismatch, precision a few nm at 3000 photons.
    assert!(e.bias_x_nm.abs() < 1.5 && e.rmse_x_nm < 6.0, "{e:?}");
    // The fitted Gaussian σ is close to that of equal FWHM (233 nm / 2.355 ≈ 99 nm).
    let s: f64 = pairs.iter().map(|&(_, j)| locs[j].sigma_nm).sum::<f64>() / pairs.len() as f64;
    assert!((s - 99.0).abs() < 15.0, "fitted σ {s}");
}

/// A dark series shorter than 100 frames is warned about in one stderr
/// line (2 frames: each variance ±141 %, and good pixels that read one
/// value twice look dead); the summary gives the maps' statistical errors
/// and the dead/stuck count. 100 frames get no warning.
#[test]
fn a_short_dark_series_is_warned_about() {
    let t = tempfile::tempdir().unwrap();
    let run = |frames: &str| {
        let sim = t.path().join(format!("sim{frames}"));
        simulate(
            &sim,
            &[
                "--size",
                "32x32",
                "--frames",
                "1",
                "--dark-frames",
                frames,
                "--seed",
                "3",
            ],
        );
        let cam = t.path().join(format!("cam{frames}"));
        let o = smlm(&[
            "calibrate",
            "dark",
            p(&sim.join("dark.tif")),
            "--gain",
            "0.5",
            "--out",
            p(&cam),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let out = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(out.contains("statistical error of the maps: offset ±"), "{out}");
        assert!(out.contains("dead/stuck pixels (variance < "), "{out}");
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        err.lines()
            .filter(|l| l.starts_with("warning: "))
            .map(String::from)
            .collect::<Vec<_>>()
    };
    let short = run("2");
    assert!(
        short.iter().any(|l| l.contains("only 2 frames") && l.contains("100")),
        "{short:?}"
    );
    let enough = run("100");
    assert!(enough.is_empty(), "{enough:?}");
}

/// A saturation level written into camera.toml by hand survives a new dark
/// calibration (it is the camera's, not the series').
#[test]
fn recalibrating_keeps_the_saturation_level() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "32x32",
            "--frames",
            "1",
            "--dark-frames",
            "100",
            "--seed",
            "2",
        ],
    );
    let cam = t.path().join("cam");
    calibrate_dark(&sim, &cam, &[]);
    let toml = cam.join("camera.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    std::fs::write(&toml, format!("{text}saturation = 4000.0\n")).unwrap();
    calibrate_dark(&sim, &cam, &[]);
    assert_eq!(smlm_io::read_camera_toml(&cam).unwrap().saturation, Some(4000.0));
}

/// `smlm crlb --psf FILE --z NM`: the 3-D bound of an astigmatic
/// calibration; z outside its range, another pixel size and a broken file
/// are one-line errors.
#[test]
fn crlb_of_an_astigmatic_calibration() {
    use smlm_io::psf_file::{Astigmatic, AxisCurve};
    let t = tempfile::tempdir().unwrap();
    let psf = t.path().join("psf.toml");
    let c = |c_nm| AxisCurve {
        sigma0_px: 1.2,
        c_nm,
        d_nm: 400.0,
        a: 0.0,
        b: 0.0,
    };
    let curves = Astigmatic {
        x: c(-200.0),
        y: c(200.0),
    };
    smlm_io::write_psf(&psf, &smlm_io::PsfFile::astigmatic(70.0, [-600.0, 600.0], curves)).unwrap();
    let base = [
        "crlb",
        "--psf",
        p(&psf),
        "--photons",
        "1000",
        "--background",
        "10",
        "--pixel-size",
        "70",
    ];
    let at = |z: &str| {
        let mut a = base.to_vec();
        a.extend(["--z", z, "--roi-half-size", "7"]);
        ok(&a)
    };
    let num = |out: &str, key: &str| -> f64 {
        let l = out.lines().find(|l| l.trim_start().starts_with(key)).unwrap();
        l.split_whitespace().nth(1).unwrap().parse().unwrap()
    };
    let (below, focus, above) = (at("-300"), at("0"), at("300"));
    // Mirror-image curves: x below focus is y above it, and z is resolved.
    assert!((num(&below, "x:") - num(&above, "y:")).abs() < 1e-3, "{below}\n{above}");
    let zf = num(&focus, "z:");
    assert!(zf > 5.0 && zf < 200.0, "{focus}");
    let mut a = base.to_vec();
    a.extend(["--z", "900"]);
    fails(&a, "outside the calibrated range");
    let mut a = base.to_vec();
    a[8] = "100";
    a.extend(["--z", "0"]);
    fails(&a, "calibrated at 70 nm pixels");
    std::fs::write(&psf, "format = \"smlm-psf\"\nversion = 9\n").unwrap();
    let mut a = base.to_vec();
    a.extend(["--z", "0"]);
    fails(&a, "psf.toml");
}

/// `localize --psf FILE` fits in 3-D: the table has z columns, its z lies
/// near the truth on a noiseless movie, the record names the model, and a
/// calibration of another pixel size is refused.
#[test]
fn localize_with_an_astigmatic_calibration_gives_z() {
    use smlm_fit::{Astig3d, DefocusCurve};
    use smlm_io::psf_file::{Astigmatic, AxisCurve};
    let t = tempfile::tempdir().unwrap();
    let (w, h) = (48usize, 48usize);
    let curve = |c_nm| AxisCurve {
        sigma0_px: 1.2,
        c_nm,
        d_nm: 400.0,
        a: 0.0,
        b: 0.0,
    };
    let psf = t.path().join("psf.toml");
    let cal = Astigmatic {
        x: curve(-200.0),
        y: curve(200.0),
    };
    smlm_io::write_psf(&psf, &smlm_io::PsfFile::astigmatic(70.0, [-600.0, 600.0], cal)).unwrap();
    let dc = |c: AxisCurve| DefocusCurve {
        sigma0_px: c.sigma0_px,
        c_nm: c.c_nm,
        d_nm: c.d_nm,
        a: c.a,
        b: c.b,
    };
    let mut m = Astig3d::exact(dc(cal.x), dc(cal.y), (-600.0, 600.0));
    // A uniform camera: offset 100 ADU, gain 0.5 e⁻/ADU; four emitters.
    let cam = t.path().join("cam");
    std::fs::create_dir(&cam).unwrap();
    std::fs::write(cam.join("camera.toml"), "gain = 0.5\noffset = 100\nread_noise = 1.5\n").unwrap();
    let zs = [-300.0, -100.0, 150.0, 350.0];
    let mut mu = vec![10.0; w * h];
    let mut spot = vec![0.0; 15 * 15];
    for (k, &z) in zs.iter().enumerate() {
        let (x, y) = (12.3 + 22.0 * (k % 2) as f64, 12.6 + 22.0 * (k / 2) as f64);
        let (c0, r0) = (x as usize - 7, y as usize - 7);
        m.render(&[x - c0 as f64, y - r0 as f64, 20_000.0, 0.0, z], 15, 15, &mut spot);
        for r in 0..15 {
            for c in 0..15 {
                mu[(r0 + r) * w + c0 + c] += spot[r * 15 + c];
            }
        }
    }
    let frame: Vec<u16> = mu.iter().map(|&v| (100.0 + v / 0.5).round() as u16).collect();
    let movie = t.path().join("m.tif");
    let mut wr = smlm_io::StackWriter::create(&movie, w, h, 2).unwrap();
    wr.push_u16(&frame).unwrap();
    wr.push_u16(&frame).unwrap();
    wr.finish().unwrap();
    let out = t.path().join("l.csv");
    let args = [
        "localize",
        p(&movie),
        "--camera",
        p(&cam),
        "--pixel-size",
        "70",
        "--psf",
        p(&psf),
        "--out",
        p(&out),
    ];
    ok(&args);
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.starts_with(smlm_io::table::LOC_HEADER_3D),
        "{}",
        text.lines().next().unwrap()
    );
    let locs = smlm_io::read_locs_csv(&out).unwrap();
    assert_eq!(locs.len(), 8, "{text}");
    let mut got: Vec<f64> = locs.iter().filter(|l| l.frame == 0).map(|l| l.z_nm).collect();
    got.sort_by(f64::total_cmp);
    for (g, z) in got.iter().zip(zs) {
        assert!((g - z).abs() < 15.0, "z {z}: got {g}");
    }
    let rec = std::fs::read_to_string(t.path().join("l.yaml")).unwrap();
    assert!(rec.contains("model: \"astigmatic\""), "{rec}");
    let mut a = args.to_vec();
    a[5] = "100";
    fails(&a, "calibrated at 70 nm pixels");
}

/// A 3-D simulation (`--psf astigmatic`) writes its calibration and a truth
/// table with z; localizing it with that calibration finds z at its CRLB.
#[test]
fn simulated_astigmatic_movies_localize_in_3d() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("s3");
    simulate(
        &sim,
        &[
            "--psf",
            "astigmatic",
            "--size",
            "64x64",
            "--frames",
            "40",
            "--photons",
            "2000",
            "--background",
            "10",
            "--seed",
            "8",
        ],
    );
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    assert!(truth
        .iter()
        .all(|r| r.z_nm.is_some_and(|z| (-400.0..=400.0).contains(&z))));
    let out = t.path().join("l.csv");
    ok(&[
        "localize",
        p(&sim.join("movie.tif")),
        "--camera",
        p(&sim.join("camera")),
        "--psf",
        p(&sim.join("psf.toml")),
        "--out",
        p(&out),
    ]);
    let locs = smlm_io::read_locs_csv(&out).unwrap();
    let (pairs, det) = smlm_pipeline::eval::match_locs(&truth, &locs, 70.0);
    assert!(det.recall() >= 0.98, "recall {}", det.recall());
    let n = pairs.len() as f64;
    let e2: f64 = pairs
        .iter()
        .map(|&(i, j)| (locs[j].z_nm - truth[i].z_nm.unwrap()).powi(2))
        .sum::<f64>()
        / n;
    let c2: f64 = pairs.iter().map(|&(_, j)| locs[j].crlb_z_nm.powi(2)).sum::<f64>() / n;
    // RMSE over the rms CRLB; its relative standard error is ~1/√(2n).
    let ratio = (e2 / c2).sqrt();
    assert!(
        ratio <= 1.10 * (1.0 + 3.0 / (2.0 * n).sqrt()),
        "z RMSE/CRLB {ratio} over {n} fits"
    );
}

/// `simulate --beads` + `calibrate psf`: a bead stack of the pupil PSF on a
/// simulated camera gives one smlm-psf file with both models, its plots and
/// a summary; `crlb` reads both models from it; bad requests are one line.
#[test]
fn calibrate_psf_from_a_simulated_bead_stack() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "160x160",
            "--frames",
            "1",
            "--pixel-size",
            "100",
            "--beads",
            "9",
            "--bead-pairs",
            "1",
            "--bead-z-range",
            "-700:700",
        ],
    );
    let (beads, cam, out) = (sim.join("beads.tif"), sim.join("camera"), t.path().join("cal/psf.toml"));
    let base = [
        "calibrate",
        "psf",
        p(&beads),
        "--z-step",
        "20",
        "--pixel-size",
        "100",
        "--camera",
        p(&cam),
        "--out",
        p(&out),
    ];
    let said = ok(&base);
    assert!(said.contains("beads: 10 found, 9 used"), "{said}");
    assert!(said.contains("z = 0 where σx = σy"), "{said}");
    let f = smlm_io::read_psf(&out).unwrap();
    assert_eq!(f.model, "spline");
    assert_eq!(f.models(), ["astigmatic", "spline"]);
    let c = f.calibration.as_ref().unwrap();
    assert_eq!((c.beads_used, c.beads_rejected), (Some(9), Some(1)));
    assert!(said.contains("refitted to the beads' planes"), "{said}");
    assert!(
        c.astig_z_error_rms_nm.unwrap() > c.spline_z_error_rms_nm.unwrap(),
        "{c:?}"
    );
    for png in ["curves", "zerror", "xz", "yz", "xy"] {
        let path = t.path().join(format!("cal/psf.{png}.png"));
        assert!(
            std::fs::metadata(&path).map(|m| m.len() > 1000).unwrap_or(false),
            "{png}"
        );
    }
    // Both models give a 3-D bound; the spline's is the tighter in z at focus.
    let crlb = |model: &str| -> f64 {
        let o = ok(&[
            "crlb",
            "--psf",
            p(&out),
            "--model",
            model,
            "--z",
            "0",
            "--photons",
            "2000",
            "--background",
            "10",
            "--pixel-size",
            "100",
            "--roi-half-size",
            "7",
        ]);
        let l = o.lines().find(|l| l.trim_start().starts_with("z:")).unwrap();
        l.split_whitespace().nth(1).unwrap().parse().unwrap()
    };
    let (zs, za) = (crlb("spline"), crlb("astig"));
    assert!(zs > 3.0 && zs < 40.0 && za > 3.0 && za < 40.0, "{zs} {za}");
    // Faults.
    let with = |k: usize, v: &'static str| {
        let mut a = base.to_vec();
        a[k] = v;
        a
    };
    fails(&with(4, "-5"), "--z-step");
    fails(&with(10, "psf.csv"), ".toml");
    let mut a = base.to_vec();
    a.extend(["--z-range", "-2000:0"]);
    fails(&a, "reaches beyond");
    let mut a = base.to_vec();
    a.extend(["--roi-origin", "2,2"]);
    fails(&a, "camera");
    // A stack of dark frames has no beads.
    simulate(
        &t.path().join("dark"),
        &[
            "--size",
            "160x160",
            "--frames",
            "10",
            "--photons",
            "1",
            "--pixel-size",
            "100",
        ],
    );
    let mut a = base.to_vec();
    let movie = t.path().join("dark/movie.tif");
    a[2] = p(&movie);
    fails(&a, "bead");
}

/// The whole 3-D path as a user runs it: a bead stack and a movie of the
/// pupil PSF (neither model) → `calibrate psf` → `localize --model spline`
/// finds every emitter with z at its CRLB and unbiased; `--model astig` on
/// the same movie is worse in z, as a Gaussian on a real PSF is.
#[test]
fn localize_a_pupil_movie_with_a_calibrated_spline() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "160x160",
            "--frames",
            "12",
            "--pixel-size",
            "100",
            "--psf",
            "pupil",
            "--z-range",
            "-300:300",
            "--layout",
            "grid",
            "--spacing",
            "24",
            "--margin",
            "14",
            "--photons",
            "3000",
            "--background",
            "10",
            "--beads",
            "9",
            "--bead-pairs",
            "0",
            "--bead-z-range",
            "-600:600",
        ],
    );
    let psf = t.path().join("psf.toml");
    let (beads, cam) = (sim.join("beads.tif"), sim.join("camera"));
    ok(&[
        "calibrate",
        "psf",
        p(&beads),
        "--z-step",
        "20",
        "--pixel-size",
        "100",
        "--camera",
        p(&cam),
        "--out",
        p(&psf),
    ]);
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    let movie = sim.join("movie.tif");
    let run = |model: &str| -> (usize, f64, f64, f64) {
        let out = t.path().join(format!("{model}.csv"));
        ok(&[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--psf",
            p(&psf),
            "--model",
            model,
            "--out",
            p(&out),
        ]);
        let rec = std::fs::read_to_string(out.with_extension("yaml")).unwrap();
        let name = if model == "astig" { "astigmatic" } else { model };
        assert!(rec.contains(&format!("model: \"{name}\"")), "{rec}");
        let locs = smlm_io::read_locs_csv(&out).unwrap();
        let (mut ss, mut sum, mut cr, mut n) = (0.0, 0.0, 0.0, 0usize);
        for l in &locs {
            let best = truth
                .iter()
                .filter(|r| r.frame == l.frame)
                .min_by(|a, b| {
                    let d = |r: &&smlm_core::TruthRow| (r.x_nm - l.x_nm).hypot(r.y_nm - l.y_nm);
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            if (best.x_nm - l.x_nm).hypot(best.y_nm - l.y_nm) < 100.0 {
                let dz = l.z_nm - best.z_nm.unwrap();
                (ss, sum, cr, n) = (ss + dz * dz, sum + dz, cr + l.crlb_z_nm * l.crlb_z_nm, n + 1);
            }
        }
        (n, (ss / n as f64).sqrt(), sum / n as f64, (cr / n as f64).sqrt())
    };
    let (n, rmse, bias, crlb) = run("spline");
    assert_eq!(n, truth.len(), "every emitter found once");
    // n fits: the RMSE's relative standard error is 1/√(2n) (3.6 % here).
    let se = 1.0 / (2.0 * n as f64).sqrt();
    assert!(
        rmse <= crlb * (1.15 + 3.0 * se),
        "spline z RMSE {rmse:.1} nm vs CRLB {crlb:.1} nm"
    );
    assert!(
        bias.abs() < 5.0 + 3.0 * rmse / (n as f64).sqrt(),
        "spline z bias {bias:.2} nm"
    );
    let (_, rmse_a, _, _) = run("astig");
    eprintln!("{n} emitters: spline z RMSE {rmse:.1} nm (CRLB {crlb:.1}), bias {bias:.2} nm; astigmatic z RMSE {rmse_a:.1} nm");
    assert!(
        rmse_a > 1.2 * rmse,
        "astigmatic z RMSE {rmse_a:.1} nm vs spline {rmse:.1} nm"
    );
    // A file without the asked model, and a model without a file.
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--model",
            "spline",
            "--out",
            p(&t.path().join("x.csv")),
        ],
        "--psf",
    );
}

/// `smlm render` and `smlm filter` on a localized simulation: the image
/// holds every localization, the filter keeps what its expression says and
/// counts what each condition removed; mistakes are one line.
#[test]
fn render_and_filter_a_table() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "64x64", "--frames", "20", "--photons", "300:3000"]);
    let locs = t.path().join("locs.csv");
    localize_sim(&sim, &locs, &[]);
    let table = smlm_io::read_locs_csv(&locs).unwrap();
    let tif = t.path().join("img.tif");
    let said = ok(&["render", p(&locs), "--out", p(&tif), "--pixel-size", "20"]);
    assert!(
        said.contains(&format!("rendered {} localizations", table.len())),
        "{said}"
    );
    let (_, _, img) = smlm_io::read_map(&tif).unwrap();
    let sum: f64 = img.iter().map(|&v| v as f64).sum();
    assert!(
        (sum - table.len() as f64).abs() < 0.01 * table.len() as f64,
        "{sum} vs {}",
        table.len()
    );
    let png = t.path().join("img.png");
    let said = ok(&[
        "render",
        p(&locs),
        "--out",
        p(&png),
        "--method",
        "histogram",
        "--region",
        "0,0,4480,4480",
    ]);
    assert!(
        said.contains("448×448 px") && said.contains("scale bar 500 nm"),
        "{said}"
    );
    let out = t.path().join("bright.csv");
    let said = ok(&[
        "filter",
        p(&locs),
        "--where",
        "intensity > 1000 and uncertainty < 15",
        "--out",
        p(&out),
    ]);
    let kept = smlm_io::read_locs_csv(&out).unwrap();
    let want = table
        .iter()
        .filter(|l| l.photons > 1000.0 && l.uncertainty_nm() < 15.0)
        .count();
    assert_eq!(kept.len(), want);
    assert!(kept.len() < table.len() && !kept.is_empty(), "{said}");
    assert!(
        said.contains(&format!("kept {want} of {}", table.len())) && said.contains("condition 2"),
        "{said}"
    );
    fails(
        &["filter", p(&locs), "--where", "intensty > 3", "--out", p(&out)],
        "no column \"intensty\"",
    );
    fails(
        &["filter", p(&locs), "--where", "x < 3", "--out", p(&locs)],
        "input table",
    );
    fails(&["render", p(&locs), "--out", p(&t.path().join("x.jpg"))], ".png");
    fails(
        &["render", p(&locs), "--out", p(&png), "--pixel-size", "0.001"],
        "at most",
    );
}

/// `smlm drift`: a table with an imposed drift of 300 nm in x comes back
/// corrected, with its trace as CSV and PNG.
#[test]
fn drift_correction_of_a_table() {
    use smlm_core::LocSink;
    let t = tempfile::tempdir().unwrap();
    let mut r = Xorshift(99);
    let sites: Vec<(f64, f64)> = (0..200).map(|_| (8000.0 * r.uniform(), 8000.0 * r.uniform())).collect();
    let locs_path = t.path().join("drifting.csv");
    let mut w = smlm_io::CsvLocWriter::create(&locs_path).unwrap();
    let frames = 4000;
    for f in 0..frames {
        let dx = 300.0 * f as f64 / frames as f64;
        for &(x, y) in &sites {
            if r.uniform() < 0.02 {
                w.push(&r.localize(x + dx, y, 8.0, f)).unwrap();
            }
        }
    }
    w.finish().unwrap();
    let out = t.path().join("fixed.csv");
    let said = ok(&["drift", p(&locs_path), "--out", p(&out), "--segments", "8"]);
    assert!(said.contains("drift over 4000 frames"), "{said}");
    let trace = std::fs::read_to_string(t.path().join("fixed.drift.csv")).unwrap();
    let last: Vec<f64> = trace
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(last[0], 4000.0);
    assert!(
        (last[1] - 300.0 * 3999.0 / 4000.0).abs() < 10.0 && last[2].abs() < 10.0,
        "{last:?}"
    );
    assert!(std::fs::metadata(t.path().join("fixed.drift.png")).unwrap().len() > 1000);
    let fixed = smlm_io::read_locs_csv(&out).unwrap();
    let before = smlm_io::read_locs_csv(&locs_path).unwrap();
    assert_eq!(fixed.len(), before.len());
    let late = |ls: &[smlm_core::Localization]| ls.iter().filter(|l| l.frame > 3500).map(|l| l.x_nm).sum::<f64>();
    // The last frames move back by ~290 nm on average.
    let n = before.iter().filter(|l| l.frame > 3500).count() as f64;
    assert!(((late(&before) - late(&fixed)) / n - 281.0).abs() < 15.0);
    fails(
        &["drift", p(&locs_path), "--out", p(&out), "--segments", "1"],
        "--segments",
    );
}

/// `smlm frc`: sites localized 20 times each with 12 nm precision give the
/// FRC resolution its theory predicts (2πσ/√ln 57 ≈ 37.5 nm), and its curve.
#[test]
fn frc_of_a_table() {
    use smlm_core::LocSink;
    let t = tempfile::tempdir().unwrap();
    let mut r = Xorshift(17);
    let path = t.path().join("sites.csv");
    let mut w = smlm_io::CsvLocWriter::create(&path).unwrap();
    for k in 0..1500 {
        let (x, y) = (4000.0 * r.uniform(), 4000.0 * r.uniform());
        for j in 0..20 {
            w.push(&r.localize(x, y, 12.0, k * 20 + j)).unwrap();
        }
    }
    w.finish().unwrap();
    let curve = t.path().join("frc.csv");
    let said = ok(&["frc", p(&path), "--out", p(&curve)]);
    let r: f64 = said
        .split("FRC resolution ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let theory = std::f64::consts::TAU * 12.0 / 57f64.ln().sqrt();
    assert!((r / theory - 1.0).abs() < 0.1, "{said} vs {theory:.1}");
    assert!(std::fs::read_to_string(&curve).unwrap().lines().count() > 100);
    assert!(t.path().join("frc.png").exists());
    fails(&["frc", p(&path), "--block-frames", "0"], "--block-frames");
}

/// The truth table of `simulate --split`: (frame 0-based, x nm, y nm, dye).
fn split_truth(path: &Path) -> Vec<(usize, f64, f64, usize)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|s| s.parse().unwrap()).collect();
            (v[0] as usize - 1, v[1], v[2], v[4] as usize)
        })
        .collect()
}

/// Ratiometric two-colour run: simulate a split view (dyes 0.3 and 0.7,
/// 1000–3000 photons, a shifted, rotated and scaled channel 2), register it
/// from the simulated beads, localize with the joint fit; dyes assigned,
/// precision against the joint model's CRLB, registration residual.
fn split_run(dir: &Path, split: &str, shift: &str, uncorrected: bool) {
    let sim = dir.join("sim");
    let (size, seed) = if split == "left-right" {
        ("192x96", "5")
    } else {
        ("96x192", "6")
    };
    simulate(
        &sim,
        &[
            "--split",
            split,
            "--size",
            size,
            "--frames",
            "30",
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
            "--channel-shift",
            shift,
            "--seed",
            seed,
        ],
    );
    let reg = dir.join("reg.toml");
    let cam = sim.join("camera");
    let out = ok(&[
        "calibrate",
        "split",
        p(&sim.join("beads.tif")),
        "--split",
        split,
        "--camera",
        p(&cam),
        "--pixel-size",
        "100",
        "--psf-fwhm",
        "306",
        "--out",
        p(&reg),
    ]);
    assert!(out.contains("residual"), "{out}");
    let r = smlm_io::read_split(&reg).unwrap();
    assert!(
        r.residual_rms_nm < 10.0,
        "registration residual {} nm",
        r.residual_rms_nm
    );
    assert!(r.pairs >= 20, "{} pairs", r.pairs);
    let movie = sim.join("movie.tif");
    let csv = dir.join("locs.csv");
    let mut args = vec![
        "localize",
        p(&movie),
        "--camera",
        p(&cam),
        "--out",
        p(&csv),
        "--split",
        split,
        "--registration",
        p(&reg),
        "--dyes",
        "0.3,0.7",
        "--psf-fwhm",
        "306",
    ];
    if uncorrected {
        args.push("--uncorrected");
    }
    ok(&args);
    assert!(csv.with_extension("yaml").exists());
    assert!(dir.join("locs.ratio.png").exists());
    let locs = smlm_io::read_split_csv(&csv).unwrap();
    let truth = split_truth(&sim.join("truth.csv"));
    let (mut found, mut correct, mut se, mut cr) = (0usize, 0usize, 0.0, 0.0);
    for &(f, x, y, dye) in &truth {
        let best = locs
            .iter()
            .filter(|l| l.loc.frame == f)
            .map(|l| (l, (l.loc.x_nm - x).powi(2) + (l.loc.y_nm - y).powi(2)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((l, d2)) = best.filter(|b| b.1 < 200.0 * 200.0) {
            found += 1;
            correct += (l.dye == dye) as usize;
            se += d2;
            cr += l.loc.crlb_x_nm.powi(2) + l.loc.crlb_y_nm.powi(2);
        }
    }
    let (rmse, crlb) = ((se / found as f64).sqrt(), (cr / found as f64).sqrt());
    eprintln!(
        "{split} (uncorrected {uncorrected}): registration {:.2} nm, found {found}/{}, dyes {:.4}, rmse {rmse:.2} nm vs crlb {crlb:.2} nm",
        r.residual_rms_nm,
        truth.len(),
        correct as f64 / found as f64
    );
    assert!(
        found as f64 >= 0.99 * truth.len() as f64,
        "found {found}/{}",
        truth.len()
    );
    assert!(correct as f64 >= 0.95 * found as f64, "dyes {correct}/{found}");
    // Within 10 % of the CRLB (3 standard errors of the RMSE over 2·found axes).
    let se = 1.0 / (4.0 * found as f64).sqrt();
    assert!(rmse / crlb < 1.10 + 3.0 * se, "rmse {rmse} vs crlb {crlb}");
    assert!(rmse / crlb > 1.0 - 3.0 * se, "rmse {rmse} below crlb {crlb}");
}

#[test]
fn split_view_dyes_with_camera_maps() {
    let t = tempfile::tempdir().unwrap();
    split_run(t.path(), "left-right", "2.7,-1.6", false);
    // Mistakes get one line each.
    let sim = t.path().join("sim");
    let (movie, cam, reg) = (sim.join("movie.tif"), sim.join("camera"), t.path().join("reg.toml"));
    let out = t.path().join("x.csv");
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--out",
            p(&out),
            "--split",
            "top-bottom",
            "--registration",
            p(&reg),
        ],
        "registers a left-right split",
    );
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--out",
            p(&out),
            "--split",
            "left-right",
        ],
        "--registration",
    );
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--out",
            p(&out),
            "--split",
            "left-right",
            "--registration",
            p(&reg),
            "--dyes",
            "0.3,1.7",
        ],
        "between 0 and 1",
    );
    // No beads above the threshold: refused, saying how many pairs were found.
    fails(
        &[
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
            p(&t.path().join("r2.toml")),
            "--threshold",
            "1e9",
        ],
        "found 0 bead pairs",
    );
    assert!(!t.path().join("r2.toml").exists());
    std::fs::write(&reg, "format = \"smlm-split\"\nversion = 7\n").unwrap();
    fails(
        &[
            "localize",
            p(&movie),
            "--camera",
            p(&cam),
            "--out",
            p(&out),
            "--split",
            "left-right",
            "--registration",
            p(&reg),
        ],
        "reg.toml",
    );
}

#[test]
fn split_view_dyes_uncorrected_top_bottom() {
    let t = tempfile::tempdir().unwrap();
    split_run(t.path(), "top-bottom", "-3.1,2.4", true);
}

#[test]
fn multi_emitter_localize_writes_group_sizes_with_maps_and_uncorrected() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    // Random positions, no minimum distance: 40 emitters per 64×64 frame of
    // 100 nm pixels (≈ 1 per µm²), so many spots overlap.
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "6",
            "--seed",
            "9",
            "--pixel-size",
            "100",
            "--layout",
            "random",
            "--density",
            "40",
            "--min-distance",
            "0",
            "--photons",
            "2000",
        ],
    );
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    let truth = smlm_io::read_truth_csv(&sim.join("truth.csv")).unwrap();
    let base = |out: &Path| {
        vec![
            "localize".to_string(),
            p(&movie).into(),
            "--camera".into(),
            p(&cam).into(),
            "--out".into(),
            p(out).into(),
            "--threads".into(),
            "2".into(),
        ]
    };
    let run = |out: &Path, extra: &[&str]| {
        let mut a = base(out);
        a.extend(extra.iter().map(|s| s.to_string()));
        let a: Vec<&str> = a.iter().map(|s| s.as_str()).collect();
        ok(&a);
        smlm_io::read_locs_csv(out).unwrap()
    };
    let single = run(&t.path().join("one.csv"), &[]);
    let header = |f: &str| {
        std::fs::read_to_string(t.path().join(f))
            .unwrap()
            .lines()
            .next()
            .unwrap()
            .to_string()
    };
    assert!(!header("one.csv").contains("group_size"));
    let (_, s1) = smlm_pipeline::eval::match_locs(&truth, &single, 250.0);
    for extra in [&[][..], &["--uncorrected"][..], &["--estimator", "wls"][..]] {
        let mut args = vec!["--multi-emitter"];
        args.extend_from_slice(extra);
        let multi = run(&t.path().join("multi.csv"), &args);
        assert!(header("multi.csv").ends_with(",\"group_size\""));
        assert!(multi.iter().any(|l| l.group_size >= 2), "{extra:?}: no joint fits");
        assert!(multi.iter().all(|l| (1..=8).contains(&l.group_size)));
        let (_, s2) = smlm_pipeline::eval::match_locs(&truth, &multi, 250.0);
        assert!(
            s2.matched > s1.matched && s2.precision() >= 0.95,
            "{extra:?}: multi {s2:?} vs single {s1:?}"
        );
    }
    let rec = std::fs::read_to_string(t.path().join("multi.yaml")).unwrap();
    assert!(
        rec.contains("multi_emitter: true") && rec.contains("max_emitters: 8"),
        "{rec}"
    );
    // Settings that cannot work are refused in one line.
    let refuse = |extra: &[&str], expect: &str| {
        let mut a = base(&t.path().join("x.csv"));
        a.extend(extra.iter().map(|s| s.to_string()));
        let a: Vec<&str> = a.iter().map(|s| s.as_str()).collect();
        fails(&a, expect);
    };
    refuse(&["--multi-emitter", "--background", "plane"], "constant background");
    refuse(&["--multi-emitter", "--max-emitters", "9"], "1 to 8");
    refuse(&["--multi-emitter", "--emitter-threshold", "-1"], "threshold");
    refuse(&["--multi-emitter", "--roi-half-size", "12"], "half size");
    refuse(&["--max-emitters", "3"], "--multi-emitter");
}

/// Picasso 0.11.3's `csv2hdf` takes smlm's 2-D CSV (ThunderSTORM's
/// `uncertainty_xy [nm]` header) with the same rows and coordinates. Needs
/// Picasso (`bash bench/setup_picasso.sh`); skipped with a message without it.
#[test]
fn picasso_csv2hdf_reads_smlm_tables() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let (picasso, python) = (
        root.join("bench/.venv/bin/picasso"),
        root.join("bench/.venv/bin/python"),
    );
    if !picasso.exists() || !python.exists() {
        eprintln!(
            "skipped: no Picasso at {} (bash bench/setup_picasso.sh installs it)",
            picasso.display()
        );
        return;
    }
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "64x64", "--frames", "10"]);
    let locs = t.path().join("locs.csv");
    localize_sim(&sim, &locs, &[]);
    let o = Command::new(&picasso)
        .args(["csv2hdf", "-p", "70", p(&locs)])
        .output()
        .unwrap();
    assert!(o.status.success(), "csv2hdf: {}", String::from_utf8_lossy(&o.stderr));
    let h5 = t.path().join("locs_locs.hdf5");
    let script = format!(
        "import h5py; l = h5py.File('{}', 'r')['locs'][:]; print(len(l)); print(' '.join(repr(float(v)) for v in l['x'][:5]))",
        h5.display()
    );
    let o = Command::new(&python).args(["-c", &script]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let mut lines = out.lines();
    let table = smlm_io::read_locs_csv(&locs).unwrap();
    assert_eq!(lines.next().unwrap().parse::<usize>().unwrap(), table.len());
    for (v, l) in lines.next().unwrap().split(' ').zip(&table) {
        let x_px: f64 = v.parse().unwrap();
        assert!((x_px * 70.0 - l.x_nm).abs() < 0.01, "{x_px} px vs {} nm", l.x_nm);
    }
}

/// `smlm merge`: molecules on for 1–5 consecutive frames, 15 nm precision
/// per frame, 2 µm apart: each becomes one event, at precision 15/√n nm,
/// with its frame count; the table reads back (render, filter take it).
#[test]
fn merge_links_a_molecule_over_its_frames() {
    use smlm_core::LocSink;
    let t = tempfile::tempdir().unwrap();
    let mut r = Xorshift(5);
    let path = t.path().join("blinks.csv");
    let mut w = smlm_io::CsvLocWriter::create(&path).unwrap();
    let mut truth = Vec::new();
    let mut rows = Vec::new();
    for k in 0..400usize {
        let (x, y) = (2000.0 * (k % 20) as f64 + 1000.0, 2000.0 * (k / 20) as f64 + 1000.0);
        let (start, on) = ((r.uniform() * 50.0) as usize, 1 + (r.uniform() * 5.0) as usize);
        for f in start..start + on {
            rows.push(r.localize(x, y, 15.0, f));
        }
        truth.push((x, y, on));
    }
    rows.sort_by_key(|l| l.frame);
    for l in &rows {
        w.push(l).unwrap();
    }
    w.finish().unwrap();
    let out = t.path().join("merged.csv");
    let said = ok(&["merge", p(&path), "--out", p(&out)]);
    assert!(
        said.contains(&format!("merged {} localizations into", rows.len())),
        "{said}"
    );
    let header = std::fs::read_to_string(&out).unwrap();
    assert!(
        header
            .lines()
            .next()
            .unwrap()
            .ends_with("\"detections\",\"first_frame\",\"last_frame\""),
        "{}",
        header.lines().next().unwrap()
    );
    let ev = smlm_io::read_locs_csv(&out).unwrap();
    // At 3σ a row is cut from its event with chance ≈ 1.1 %.
    assert!(
        ev.len() >= truth.len() && ev.len() as f64 <= truth.len() as f64 * 1.05 + 3.0,
        "{}",
        ev.len()
    );
    // Errors over the merged uncertainty: N(0, 1) per axis (5 standard errors).
    let mut z2 = 0.0;
    for e in &ev {
        let (tx, ty) = (
            (e.x_nm / 2000.0).floor() * 2000.0 + 1000.0,
            (e.y_nm / 2000.0).floor() * 2000.0 + 1000.0,
        );
        z2 += ((e.x_nm - tx) / e.unc_x_nm).powi(2) + ((e.y_nm - ty) / e.unc_y_nm).powi(2);
    }
    let n = 2.0 * ev.len() as f64;
    assert!((z2 / n - 1.0).abs() < 5.0 * (2.0 / n).sqrt(), "{}", z2 / n);
    let again = t.path().join("again.csv");
    let said = ok(&["merge", p(&out), "--out", p(&again), "--radius", "100", "--gap", "0"]);
    assert!(said.contains("radius 100 nm"), "{said}");
    fails(&["merge", p(&path), "--out", p(&path)], "input table");
    fails(&["merge", p(&path), "--out", p(&again), "--radius=-3"], "radius");
}

/// `localize --out locs.hdf5` writes Picasso's table and metadata with the
/// same rows as the CSV (x_px = x_nm / pixel − 0.5); render, filter, merge,
/// drift and frc read it, and CSV ↔ HDF5 conversions through filter keep
/// every row and value.
#[test]
fn hdf5_tables_round_trip_through_the_commands() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "64x64", "--frames", "20"]);
    let (csv, h5) = (t.path().join("locs.csv"), t.path().join("h5/locs.hdf5"));
    for out in [&csv, &h5] {
        ok(&[
            "localize",
            p(&sim.join("movie.tif")),
            "--camera",
            p(&sim.join("camera")),
            "--out",
            p(out),
        ]);
    }
    let yaml = std::fs::read_to_string(t.path().join("h5/locs.yaml")).unwrap();
    for key in ["Width: 64\n", "Height: 64\n", "Frames: 20\n", "Pixelsize: 70.0\n"] {
        assert!(yaml.contains(key), "{key} not in {yaml}");
    }
    let a = smlm_io::read_locs_csv(&csv).unwrap();
    let (b, meta) = smlm_io::read_picasso_hdf5(&h5).unwrap();
    assert!(a.len() > 100, "{}", a.len());
    assert_eq!(a.len(), b.len());
    assert_eq!(meta.pixel_size_nm, 70.0);
    let same = |a: &[smlm_core::Localization], b: &[smlm_core::Localization], tol: f64| {
        assert_eq!(a.len(), b.len());
        for (u, v) in a.iter().zip(b) {
            assert_eq!(
                (u.frame, u.status, u.iterations, u.dof),
                (v.frame, v.status, v.iterations, v.dof)
            );
            assert!(
                (u.x_nm - v.x_nm).abs() < tol && (u.y_nm - v.y_nm).abs() < tol,
                "{u:?} vs {v:?}"
            );
            for (x, y) in [
                (u.photons, v.photons),
                (u.unc_x_nm, v.unc_x_nm),
                (u.sigma_nm, v.sigma_nm),
                (u.chi2, v.chi2),
            ] {
                assert!((x - y).abs() <= 1e-3 + 1e-6 * y.abs(), "{x} vs {y}");
            }
        }
    };
    // The CSV has 3 decimals (nm); the HDF5 file f64 pixels.
    same(&a, &b, 6e-4);
    // Raw Picasso pixels: the first row's x in the file is x_nm / 70 − 0.5.
    let raw = std::fs::read(&h5).unwrap();
    let x_px = (b[0].x_nm / 70.0 - 0.5).to_le_bytes();
    assert!(
        raw.windows(8).any(|w| w == x_px),
        "x in Picasso's pixel-centre convention"
    );
    let said = ok(&["render", p(&h5), "--out", p(&t.path().join("r.png"))]);
    assert!(said.contains(&format!("rendered {} localizations", b.len())), "{said}");
    // HDF5 → CSV → HDF5 (the pixel size from the CSV's run record) → CSV.
    let (c2, h2, c3) = (t.path().join("c2.csv"), t.path().join("h2.h5"), t.path().join("c3.csv"));
    ok(&["filter", p(&h5), "--where", "snr > 0", "--out", p(&c2)]);
    ok(&["filter", p(&csv), "--where", "snr > 0", "--out", p(&h2)]);
    ok(&["filter", p(&h2), "--where", "snr > 0", "--out", p(&c3)]);
    same(&smlm_io::read_locs_csv(&c2).unwrap(), &a, 6e-4);
    same(&smlm_io::read_picasso_hdf5(&h2).unwrap().0, &a, 1e-6);
    same(&smlm_io::read_locs_csv(&c3).unwrap(), &a, 6e-4);
    let merged = t.path().join("m.hdf5");
    let said = ok(&["merge", p(&h5), "--out", p(&merged)]);
    assert!(said.contains(&format!("merged {} localizations", b.len())), "{said}");
    assert!(!smlm_io::read_picasso_hdf5(&merged).unwrap().0.is_empty());
    ok(&["drift", p(&h5), "--out", p(&t.path().join("d.hdf5")), "--segments", "3"]);
    ok(&["frc", p(&h5)]);
    // A CSV without a run record has no pixel size; nor may the output's
    // metadata replace the input's record.
    let bare = t.path().join("bare/locs.csv");
    std::fs::create_dir_all(bare.parent().unwrap()).unwrap();
    std::fs::copy(&csv, &bare).unwrap();
    let to = t.path().join("bare/x.hdf5");
    fails(
        &["filter", p(&bare), "--where", "snr > 0", "--out", p(&to)],
        "--pixel-size",
    );
    ok(&[
        "filter",
        p(&bare),
        "--where",
        "snr > 0",
        "--out",
        p(&to),
        "--pixel-size",
        "70",
    ]);
    same(&smlm_io::read_picasso_hdf5(&to).unwrap().0, &a, 1e-6);
    fails(
        &[
            "filter",
            p(&csv),
            "--where",
            "snr > 0",
            "--out",
            p(&t.path().join("locs.h5")),
        ],
        "metadata",
    );
    // Not an HDF5 file: one line.
    std::fs::write(t.path().join("fake.hdf5"), "frame,x,y\n").unwrap();
    fails(
        &[
            "render",
            p(&t.path().join("fake.hdf5")),
            "--out",
            p(&t.path().join("f.png")),
        ],
        "not a readable HDF5",
    );
}

/// Picasso 0.11.3's `io.load_locs` opens smlm's HDF5 table with the same
/// rows and coordinates (< 0.01 nm) and renders it; a table Picasso writes
/// (`io.save_locs`) opens in smlm, with its .yaml or, without it, from the
/// metadata Picasso embeds. Needs Picasso (`bash bench/setup_picasso.sh`);
/// skipped with a message without it.
#[test]
fn picasso_and_smlm_open_each_others_hdf5_tables() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = root.join("bench/.venv/bin/python");
    if !python.exists() {
        eprintln!(
            "skipped: no Picasso at {} (bash bench/setup_picasso.sh installs it)",
            python.display()
        );
        return;
    }
    let work = root.join("bench/.work");
    let py = |script: &str| {
        let o = Command::new(&python)
            .args(["-c", script])
            .env("HOME", work.join("home"))
            .env("NUMBA_CACHE_DIR", work.join("numba_cache"))
            .output()
            .unwrap();
        assert!(o.status.success(), "python: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "64x64", "--frames", "20"]);
    let h5 = t.path().join("locs.hdf5");
    localize_sim(&sim, &h5, &[]);
    let (ours, _) = smlm_io::read_picasso_hdf5(&h5).unwrap();
    let out = py(&format!(
        "from picasso import io, render\n\
         l, info = io.load_locs({h5:?})\n\
         n, img = render.render(l, info, disp_px_size=10)\n\
         print(len(l), n)\n\
         print(' '.join(f'{{f}},{{x!r}},{{y!r}}' for f, x, y in zip(l['frame'], l['x'], l['y'])))",
        h5 = p(&h5)
    ));
    let mut lines = out.lines();
    let counts: Vec<usize> = lines.next().unwrap().split(' ').map(|v| v.parse().unwrap()).collect();
    assert_eq!(
        counts,
        vec![ours.len(), ours.len()],
        "rows loaded and rendered by Picasso"
    );
    let rows: Vec<&str> = lines.next().unwrap().split(' ').collect();
    assert_eq!(rows.len(), ours.len());
    for (r, l) in rows.iter().zip(&ours) {
        let v: Vec<f64> = r.split(',').map(|s| s.parse().unwrap()).collect();
        assert_eq!(v[0] as usize, l.frame);
        assert!(
            ((v[1] + 0.5) * 70.0 - l.x_nm).abs() < 0.01,
            "{} px vs {} nm",
            v[1],
            l.x_nm
        );
        assert!(
            ((v[2] + 0.5) * 70.0 - l.y_nm).abs() < 0.01,
            "{} px vs {} nm",
            v[2],
            l.y_nm
        );
    }
    // Picasso writes a table (its own dtypes: x, y float32).
    let pic = t.path().join("pic.hdf5");
    py(&format!(
        "import numpy as np, pandas as pd\n\
         from picasso import io\n\
         n = 6\n\
         f4 = lambda v: np.asarray(v, np.float32)\n\
         df = pd.DataFrame({{'frame': np.arange(n, dtype=np.uint32) // 2, 'x': f4([1.25, 2.5, 10, 20.75, 30, 63.2]),\n\
           'y': f4([5, 6, 7, 8, 9, 10.5]), 'photons': f4([1500] * n), 'sx': f4([1.1] * n), 'sy': f4([1.3] * n),\n\
           'bg': f4([10] * n), 'lpx': f4([0.05] * n), 'lpy': f4([0.06] * n), 'ellipticity': f4([0.15] * n),\n\
           'net_gradient': f4([5000] * n), 'iterations': np.full(n, 4, np.int32)}})\n\
         io.save_locs({pic:?}, df, [{{'Width': 64, 'Height': 64, 'Frames': 3}}, {{'Generated by': 'Picasso Localize', 'Pixelsize': 130}}])",
        pic = p(&pic)
    ));
    let check = |locs: &[smlm_core::Localization]| {
        assert_eq!(locs.len(), 6);
        let x = [1.25f32, 2.5, 10.0, 20.75, 30.0, 63.2];
        for (i, l) in locs.iter().enumerate() {
            assert_eq!(l.frame, i / 2);
            assert!(((x[i] as f64 + 0.5) * 130.0 - l.x_nm).abs() < 1e-9, "{l:?}");
            assert!((l.sigma_nm - (1.1f32 as f64 * 1.3f32 as f64).sqrt() * 130.0).abs() < 1e-6);
            assert!((l.unc_y_nm - 0.06f32 as f64 * 130.0).abs() < 1e-6 && l.iterations == 4);
        }
    };
    let (locs, meta) = smlm_io::read_picasso_hdf5(&pic).unwrap();
    check(&locs);
    assert_eq!(
        (meta.width_px, meta.height_px, meta.frames, meta.pixel_size_nm),
        (64, 64, 3, 130.0)
    );
    std::fs::remove_file(t.path().join("pic.yaml")).unwrap();
    check(&smlm_io::read_picasso_hdf5(&pic).unwrap().0);
    let said = ok(&["render", p(&pic), "--out", p(&t.path().join("pic.tif"))]);
    assert!(said.contains("rendered 6 localizations"), "{said}");
}

/// `localize --out locs.parquet` writes the same rows as the CSV (exact f64
/// in Parquet, 3 decimals in CSV); render, filter, merge, drift and frc read
/// it, and Parquet → CSV → Parquet through filter keeps every row.
#[cfg(feature = "parquet")]
#[test]
fn parquet_tables_round_trip_through_the_commands() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "64x64", "--frames", "20"]);
    let (csv, pq) = (t.path().join("locs.csv"), t.path().join("pq/locs.parquet"));
    for out in [&csv, &pq] {
        ok(&[
            "localize",
            p(&sim.join("movie.tif")),
            "--camera",
            p(&sim.join("camera")),
            "--out",
            p(out),
        ]);
    }
    let a = smlm_io::read_locs_csv(&csv).unwrap();
    let (b, meta) = smlm_io::read_parquet_table(&pq).unwrap();
    assert!(a.len() > 100, "{}", a.len());
    assert_eq!(
        meta.map(|m| (m.width_px, m.height_px, m.frames, m.pixel_size_nm)),
        Some((64, 64, 20, 70.0))
    );
    let same = |a: &[smlm_core::Localization], b: &[smlm_core::Localization], tol: f64| {
        assert_eq!(a.len(), b.len());
        for (u, v) in a.iter().zip(b) {
            assert_eq!(
                (u.frame, u.status, u.iterations, u.dof, u.saturated_px),
                (v.frame, v.status, v.iterations, v.dof, v.saturated_px)
            );
            for (x, y) in [
                (u.x_nm, v.x_nm),
                (u.y_nm, v.y_nm),
                (u.photons, v.photons),
                (u.unc_x_nm, v.unc_x_nm),
                (u.sigma_nm, v.sigma_nm),
                (u.background, v.background),
                (u.chi2, v.chi2),
            ] {
                assert!((x - y).abs() <= tol + 1e-9 * y.abs(), "{x} vs {y}");
            }
        }
    };
    // The CSV rounds to 3 decimals (χ², SNR 4).
    same(&a, &b, 5.0001e-4);
    let said = ok(&["render", p(&pq), "--out", p(&t.path().join("r.png"))]);
    assert!(said.contains(&format!("rendered {} localizations", b.len())), "{said}");
    // Parquet → Parquet is exact; Parquet → CSV → Parquet as the CSV.
    let (p2, c2, p3) = (
        t.path().join("p2.parquet"),
        t.path().join("c2.csv"),
        t.path().join("p3.parquet"),
    );
    ok(&["filter", p(&pq), "--where", "snr > 0", "--out", p(&p2)]);
    ok(&["filter", p(&p2), "--where", "snr > 0", "--out", p(&c2)]);
    ok(&["filter", p(&c2), "--where", "snr > 0", "--out", p(&p3)]);
    let (b2, meta2) = smlm_io::read_parquet_table(&p2).unwrap();
    assert_eq!(b2.len(), b.len());
    // Debug prints the shortest round-trip text, so equal text is equal bits (and NaN == NaN).
    if let Some((u, v)) = b2.iter().zip(&b).find(|(u, v)| format!("{u:?}") != format!("{v:?}")) {
        panic!("Parquet → Parquet is bit for bit: {u:?} vs {v:?}");
    }
    assert_eq!(meta2, meta, "the metadata goes along");
    same(&smlm_io::read_locs_csv(&c2).unwrap(), &a, 0.0);
    same(&smlm_io::read_parquet_table(&p3).unwrap().0, &a, 0.0);
    // Parquet → HDF5 needs no --pixel-size: it is in the Parquet metadata.
    ok(&[
        "filter",
        p(&pq),
        "--where",
        "snr > 0",
        "--out",
        p(&t.path().join("h.hdf5")),
    ]);
    let merged = t.path().join("m.parquet");
    let said = ok(&["merge", p(&pq), "--out", p(&merged)]);
    assert!(said.contains(&format!("merged {} localizations", b.len())), "{said}");
    let m = smlm_io::read_parquet_table(&merged).unwrap().0;
    assert!(!m.is_empty() && m.len() <= b.len());
    ok(&[
        "drift",
        p(&pq),
        "--out",
        p(&t.path().join("d.parquet")),
        "--segments",
        "3",
    ]);
    ok(&["frc", p(&pq)]);
    // Not a Parquet file: one line.
    std::fs::write(t.path().join("fake.parquet"), "frame,x,y\n").unwrap();
    fails(
        &[
            "render",
            p(&t.path().join("fake.parquet")),
            "--out",
            p(&t.path().join("f.png")),
        ],
        "not a readable Parquet table",
    );
}

/// pandas (through pyarrow) reads smlm's Parquet table: the CSV's column
/// names, the same values bit for bit, units in the schema metadata.
/// Needs a Python with pyarrow and pandas ($SMLM_PYTHON, bench/.venv or
/// python3); skipped with a message without one.
#[cfg(feature = "parquet")]
#[test]
fn pandas_reads_smlm_parquet_tables() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut candidates: Vec<std::path::PathBuf> = std::env::var_os("SMLM_PYTHON").map(Into::into).into_iter().collect();
    candidates.push(root.join("bench/.venv/bin/python"));
    candidates.push("python3".into());
    let Some(python) = candidates.into_iter().find(|py| {
        Command::new(py)
            .args(["-c", "import pyarrow, pandas"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    }) else {
        eprintln!("skipped: no Python with pyarrow and pandas (set SMLM_PYTHON, or pip install pyarrow pandas)");
        return;
    };
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "48x48", "--frames", "10"]);
    let pq = t.path().join("locs.parquet");
    localize_sim(&sim, &pq, &[]);
    let (locs, _) = smlm_io::read_parquet_table(&pq).unwrap();
    let script = r#"
import sys, json, pandas as pd, pyarrow.parquet as pq
df = pd.read_parquet(sys.argv[1])
md = pq.read_schema(sys.argv[1]).metadata
units = json.loads(md[b"smlm.units"])
assert units["x [nm]"] == "nm" and units["intensity [photon]"] == "photon", units
print(",".join(df.columns))
print(str(df["frame"].dtype), str(df["x [nm]"].dtype), float(md[b"smlm.pixel_size_nm"]))
for r in df.itertuples(index=False):
    print(r[1], repr(r[2]), repr(r[3]), repr(r[5]))
"#;
    let o = Command::new(&python).args(["-c", script, p(&pq)]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).unwrap();
    let mut lines = out.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(|n| format!("\"{n}\"")).collect();
    assert_eq!(header.join(","), smlm_io::table::LOC_HEADER);
    assert_eq!(lines.next().unwrap(), "int64 float64 70.0");
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), locs.len());
    for (r, l) in rows.iter().zip(&locs) {
        let f: Vec<&str> = r.split(' ').collect();
        assert_eq!(f[0], (l.frame + 1).to_string());
        // repr() is the shortest round-trip text: parsed back it is the same f64.
        for (text, v) in [(f[1], l.x_nm), (f[2], l.y_nm), (f[3], l.photons)] {
            assert_eq!(text.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{text} vs {v}");
        }
    }
    eprintln!("pandas read {} rows from {} identically", rows.len(), python.display());
}

/// Without the `parquet` feature a `.parquet` path is a one-line error that
/// says how to rebuild.
#[cfg(not(feature = "parquet"))]
#[test]
fn parquet_paths_without_the_feature_say_how_to_rebuild() {
    let t = tempfile::tempdir().unwrap();
    let f = t.path().join("locs.parquet");
    std::fs::write(&f, b"PAR1").unwrap();
    fails(
        &["render", p(&f), "--out", p(&t.path().join("r.png"))],
        "rebuild with `cargo build --release`",
    );
}

/// A calibration series kept in the camera directory under a map's name
/// is refused, not overwritten by the map it gives (both were replaced).
#[test]
fn calibrations_do_not_overwrite_their_own_series() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "32x32",
            "--frames",
            "1",
            "--dark-frames",
            "20",
            "--flat-frames",
            "5",
            "--seed",
            "4",
        ],
    );
    let cam = sim.join("camera");
    let offset = cam.join("offset.tif");
    std::fs::copy(sim.join("dark.tif"), &offset).unwrap();
    let before = std::fs::read(&offset).unwrap();
    fails(
        &["calibrate", "dark", p(&offset), "--gain", "0.5", "--out", p(&cam)],
        "is the camera's offset.tif",
    );
    assert_eq!(std::fs::read(&offset).unwrap(), before);
    let flat = cam.join("flatfield.tif");
    std::fs::copy(sim.join("flat.tif"), &flat).unwrap();
    let before = std::fs::read(&flat).unwrap();
    fails(
        &["calibrate", "flat", p(&flat), "--camera", p(&cam)],
        "is the camera's flatfield.tif",
    );
    assert_eq!(std::fs::read(&flat).unwrap(), before);
}
