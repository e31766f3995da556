//! Faults a user's run meets, through the real binary: a full disk, an
//! unwritable output directory, a movie truncated or deleted mid-run,
//! camera maps replaced mid-run, and the end-of-run accounting of fits.
//! Each fault is one `error:` line, a non-zero exit and no output (neither
//! the table, nor its record, nor a temporary file).

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_smlm"));
    c.env("RUST_BACKTRACE", "1");
    c
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = bin().args(args).output().unwrap();
    assert!(
        o.status.success(),
        "smlm {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A clean failure: non-zero exit (not a signal), exactly one stderr line
/// `error: …` containing each of `expect` (case-insensitive), after at
/// most the run's PSF width line.
fn one_error(o: &Output, expect: &[&str]) -> String {
    let all = String::from_utf8_lossy(&o.stderr).into_owned();
    // (A run that failed while it ran has told its PSF width before.)
    let err: String = all
        .lines()
        .filter(|l| !l.starts_with("PSF FWHM "))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(o.status.signal(), None, "killed by a signal: {err}");
    assert!(!o.status.success(), "should fail: {err}");
    assert_eq!(err.lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked") && !err.contains("backtrace"), "{err}");
    for e in expect {
        assert!(
            err.to_lowercase().contains(&e.to_lowercase()),
            "expected '{e}' in: {err}"
        );
    }
    err
}

/// The files in `dir` (names), hidden ones too.
fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// `smlm simulate --out DIR …` (a movie with its camera directory).
fn simulate(dir: &Path, extra: &[&str]) {
    let mut args = vec!["simulate", "--out", p(dir)];
    args.extend_from_slice(extra);
    ok(&args);
}

/// A movie that takes a few seconds to localize on one thread: 1200 frames
/// of 128×128 px with ~30 emitters each (~6 kB of table per frame).
fn slow_movie(dir: &Path, seed: &str) {
    simulate(
        dir,
        &[
            "--size",
            "128x128",
            "--frames",
            "1200",
            "--layout",
            "random",
            "--density",
            "30",
            "--seed",
            seed,
        ],
    );
}

fn localize_args<'a>(movie: &'a Path, camera: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "localize",
        p(movie),
        "--camera",
        p(camera),
        "--out",
        p(out),
        "--threads",
        "1",
    ]
}

/// Starts `smlm localize` and returns once it has written table rows (its
/// partial table is no longer empty: the first buffer went out, so the run
/// is past its start and, on a slow movie, well before its end).
fn start_and_wait_for_rows(args: &[&str], out_dir: &Path) -> Child {
    let mut child = bin()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    loop {
        let written = std::fs::read_dir(out_dir).unwrap().any(|e| {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().into_owned();
            (name.contains(".tmp-") || name.ends_with(".partial.csv")) && e.metadata().is_ok_and(|m| m.len() > 0)
        });
        if written {
            return child;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("smlm ended ({status}) before it wrote rows");
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Runs the binary with a file-size limit (RLIMIT_FSIZE, bytes).
fn with_file_limit(args: &[&str], bytes: u64) -> Output {
    let mut c = bin();
    c.args(args);
    // SAFETY: only setrlimit (async-signal-safe) between fork and exec.
    unsafe {
        c.pre_exec(move || {
            let r = libc::rlimit {
                rlim_cur: bytes as libc::rlim_t,
                rlim_max: bytes as libc::rlim_t,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &r) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    c.output().unwrap()
}

/// A tmpfs mounted at `dir` for the guard's life (root only); Err with the
/// reason when the mount is refused.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, options: &str) -> Result<Tmpfs, String> {
        std::fs::create_dir_all(dir).unwrap();
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", options, "tmpfs", p(dir)])
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if !o.status.success() {
            return Err(String::from_utf8_lossy(&o.stderr).trim().to_string());
        }
        Ok(Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// What a failed run may leave: nothing, or its partial table and
/// checkpoint (to `--resume`), never the final table or a temporary file.
fn only_the_partial_run(dir: &Path) {
    for f in files(dir) {
        assert!(
            f == "locs.partial.csv" || f == "locs.partial.toml",
            "left {f} in {}",
            dir.display()
        );
    }
}

/// `--resume` after a failure gives the table of an undisturbed run.
fn resumes_to(args: &[&str], reference: &Path, out: &Path) {
    let mut a = args.to_vec();
    a.push("--resume");
    ok(&a);
    assert_eq!(std::fs::read(out).unwrap(), std::fs::read(reference).unwrap());
}

#[test]
fn a_full_disk_is_one_error_naming_the_table_and_leaves_no_file() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "200",
            "--layout",
            "random",
            "--density",
            "10",
        ],
    );
    let (movie, camera) = (sim.join("movie.tif"), sim.join("camera"));
    // A file-size limit: the table (~400 kB) outgrows 64 kB.
    let dir = t.path().join("out");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("locs.csv");
    let reference = t.path().join("reference.csv");
    ok(&localize_args(&movie, &camera, &reference));
    let o = with_file_limit(&localize_args(&movie, &camera, &out), 64 << 10);
    // The rows go to the partial table beside the output (see --resume).
    one_error(
        &o,
        &[&format!("{}", dir.join("locs.partial.csv").display()), "file too large"],
    );
    only_the_partial_run(&dir);
    // With room again, the run resumes to the undisturbed table.
    resumes_to(&localize_args(&movie, &camera, &out), &reference, &out);
    // A full file system: a 64 kB tmpfs.
    let small = t.path().join("small");
    match Tmpfs::mount(&small, "size=64k") {
        Ok(_fs) => {
            let out = small.join("locs.csv");
            let o = bin().args(localize_args(&movie, &camera, &out)).output().unwrap();
            one_error(
                &o,
                &[&format!("{}", small.join("locs.partial.csv").display()), "no space"],
            );
            only_the_partial_run(&small);
        }
        Err(why) => eprintln!("skipped the tmpfs case: mount refused: {why}"),
    }
}

#[test]
fn an_unwritable_output_directory_fails_before_any_work() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, &["--size", "64x64", "--frames", "20"]);
    let (movie, camera) = (sim.join("movie.tif"), sim.join("camera"));
    // Root ignores permission bits: a directory that cannot exist (under a
    // regular file) fails for every user.
    let file = t.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let out = file.join("sub").join("locs.csv");
    let o = bin().args(localize_args(&movie, &camera, &out)).output().unwrap();
    one_error(&o, &[p(&file), "cannot create"]);
    // A read-only file system fails for root too.
    let ro = t.path().join("ro");
    match Tmpfs::mount(&ro, "ro,size=1m") {
        Ok(_fs) => {
            let out = ro.join("locs.csv");
            let o = bin().args(localize_args(&movie, &camera, &out)).output().unwrap();
            one_error(&o, &[p(&out), "read-only"]);
        }
        Err(why) => eprintln!("skipped the read-only mount case: mount refused: {why}"),
    }
}

#[test]
fn a_movie_truncated_mid_run_is_one_error_naming_the_frame_and_no_crash() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    slow_movie(&sim, "3");
    let (movie, camera) = (sim.join("movie.tif"), sim.join("camera"));
    let whole = t.path().join("whole.tif");
    std::fs::copy(&movie, &whole).unwrap();
    std::fs::copy(sim.join("movie.yaml"), t.path().join("whole.yaml")).unwrap(); // its pixel size
    let dir = t.path().join("out");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("locs.csv");
    let child = start_and_wait_for_rows(&localize_args(&movie, &camera, &out), &dir);
    // Keep 60 % of the movie: the run is within its first fifth now.
    let len = std::fs::metadata(&movie).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&movie)
        .unwrap()
        .set_len(len * 6 / 10)
        .unwrap();
    let o = child.wait_with_output().unwrap();
    let err = one_error(&o, &["reading frame", p(&movie), "shrank"]);
    // The frame named is the first that the cut reaches (one thread reads in order).
    let number_after = |key: &str| -> u64 {
        err.split(key)
            .nth(1)
            .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no number after '{key}' in {err}"))
    };
    let cut = len * 6 / 10;
    assert_eq!(number_after("shrank to "), cut);
    // The frame named lies past the cut (how far the run had gone when the
    // file was cut depends on the machine's load).
    let needs = number_after("needs bytes up to ");
    assert!(needs > cut, "{err}");
    assert!(number_after("reading frame ") >= 1);
    assert!(err.contains("--resume"), "{err}");
    only_the_partial_run(&dir);
    // The movie restored, the run resumes to the table of the whole movie.
    let reference = t.path().join("reference.csv");
    ok(&localize_args(&whole, &camera, &reference));
    std::fs::copy(&whole, &movie).unwrap();
    resumes_to(&localize_args(&movie, &camera, &out), &reference, &out);
}

#[test]
fn a_movie_deleted_mid_run_is_localized_in_full() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    slow_movie(&sim, "4");
    let (movie, camera) = (sim.join("movie.tif"), sim.join("camera"));
    let dir = t.path().join("out");
    std::fs::create_dir_all(&dir).unwrap();
    let reference = t.path().join("reference.csv");
    ok(&localize_args(&movie, &camera, &reference));
    let out = dir.join("locs.csv");
    let child = start_and_wait_for_rows(&localize_args(&movie, &camera, &out), &dir);
    // Unlinking keeps the data while the file is open (and mapped).
    std::fs::remove_file(&movie).unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(&reference).unwrap(),
        "the table differs from an undisturbed run's"
    );
}

#[test]
fn camera_maps_replaced_mid_run_leave_the_run_on_the_maps_it_read() {
    let t = tempfile::tempdir().unwrap();
    let (sim, other) = (t.path().join("sim"), t.path().join("other"));
    slow_movie(&sim, "5");
    simulate(&other, &["--size", "128x128", "--frames", "1", "--seed", "6"]);
    let movie = sim.join("movie.tif");
    let camera = t.path().join("camera");
    std::fs::create_dir_all(&camera).unwrap();
    let names: Vec<String> = files(&sim.join("camera"));
    for f in &names {
        std::fs::copy(sim.join("camera").join(f), camera.join(f)).unwrap();
    }
    let maps_hash = |record: &Path| {
        let text = std::fs::read_to_string(record).unwrap();
        let line = text
            .lines()
            .find(|l| l.starts_with("camera_maps_hash:"))
            .map(str::to_string);
        line.unwrap_or_else(|| panic!("no camera_maps_hash in {text}"))
    };
    let reference = t.path().join("reference.csv");
    ok(&localize_args(&movie, &camera, &reference));
    let dir = t.path().join("out");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("locs.csv");
    let child = start_and_wait_for_rows(&localize_args(&movie, &camera, &out), &dir);
    for f in &names {
        std::fs::copy(other.join("camera").join(f), camera.join(f)).unwrap();
    }
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&reference).unwrap());
    // The record names the maps the run read, not the files there now.
    let started_with = maps_hash(&t.path().join("reference.yaml"));
    assert_eq!(maps_hash(&dir.join("locs.yaml")), started_with);
    let now = t.path().join("now.csv");
    ok(&localize_args(&movie, &camera, &now));
    assert_ne!(
        maps_hash(&t.path().join("now.yaml")),
        started_with,
        "the maps were not replaced"
    );
}

/// The numbers of the end-of-run line: (candidates, written, left out or
/// flagged, the reasons' counts by name).
fn summary(stderr: &str) -> (usize, usize, usize, Vec<(String, usize)>) {
    let line = stderr
        .lines()
        .find(|l| l.starts_with("localized "))
        .unwrap_or_else(|| panic!("no summary in {stderr}"));
    let num = |after: &str| -> usize {
        line.split(after)
            .nth(1)
            .and_then(|s| s.split_whitespace().next())
            .unwrap()
            .parse()
            .unwrap()
    };
    let (cands, written) = (num("localized "), num("wrote "));
    let (dropped, reasons) = match line.split_once(", left out ").or_else(|| line.split_once(" fits, ")) {
        Some((_, rest)) if rest.contains('(') => {
            let d: usize = rest.split_whitespace().next().unwrap().parse().unwrap();
            let inside = rest.split_once('(').unwrap().1.split([';', ')']).next().unwrap();
            let r = inside
                .split(", ")
                .map(|s| {
                    let (k, name) = s.trim().split_once(' ').unwrap();
                    (name.to_string(), k.parse().unwrap())
                })
                .collect();
            (d, r)
        }
        _ => (0, Vec::new()),
    };
    (cands, written, dropped, reasons)
}

#[test]
fn every_fit_is_written_or_counted_by_reason() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    // Crowded emitters up to the frame edge, a blemish (variance 0) beside each.
    simulate(
        &sim,
        &[
            "--size",
            "64x64",
            "--frames",
            "40",
            "--spacing",
            "6",
            "--margin",
            "1",
            "--photons",
            "100:5000",
            "--bad-pixel-read-noise",
            "0",
            "--seed",
            "8",
        ],
    );
    let (movie, camera) = (sim.join("movie.tif"), sim.join("camera"));
    for keep in [false, true] {
        let out = t.path().join(format!("locs-{keep}.csv"));
        let mut args = vec!["localize", p(&movie), "--camera", p(&camera), "--out", p(&out)];
        if keep {
            args.push("--keep-failed");
        }
        let err = ok(&args);
        let (cands, written, dropped, reasons) = summary(&err);
        assert!(dropped > 0, "the movie should produce untrusted fits: {err}");
        assert_eq!(reasons.iter().map(|r| r.1).sum::<usize>(), dropped, "{err}");
        let rows = smlm_io::read_locs_csv(&out).unwrap();
        assert_eq!(rows.len(), written, "{err}");
        if keep {
            assert_eq!(written, cands, "{err}");
            for (name, k) in &reasons {
                let n = rows.iter().filter(|l| l.status.name() == name).count();
                assert_eq!(n, *k, "{name}: {err}");
            }
            assert_eq!(rows.iter().filter(|l| !l.status.trusted()).count(), dropped);
        } else {
            assert_eq!(written + dropped, cands, "{err}");
            assert!(rows.iter().all(|l| l.status.trusted()));
        }
    }
}
