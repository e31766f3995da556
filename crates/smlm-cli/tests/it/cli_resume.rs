//! Interrupted, resumed and live runs of `smlm localize`, driving the real
//! binary: a run killed (SIGKILL) or stopped (SIGINT) and resumed gives
//! the uninterrupted run's table byte for byte; `--follow` on a movie
//! written while it runs gives the finished movie's table.

use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common;
use common::{fails, ok, p};

fn simulate(dir: &Path, size: &str, frames: usize, seed: u64, spacing_px: u32) {
    simulate_with(dir, size, frames, seed, &["--spacing", &spacing_px.to_string()]);
}

fn simulate_with(dir: &Path, size: &str, frames: usize, seed: u64, extra: &[&str]) {
    let frames = frames.to_string();
    let seed = seed.to_string();
    let mut a = vec![
        "simulate",
        "--out",
        p(dir),
        "--size",
        size,
        "--frames",
        &frames,
        "--seed",
        &seed,
    ];
    a.extend_from_slice(extra);
    ok(&a);
}

/// `localize MOVIE --camera CAM --pixel-size 70 --out OUT` and `extra`.
fn args<'a>(movie: &'a Path, cam: &'a Path, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "localize",
        p(movie),
        "--camera",
        p(cam),
        "--pixel-size",
        "70",
        "--out",
        p(out),
    ];
    v.extend_from_slice(extra);
    v
}

fn spawn(a: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_smlm"))
        .args(a)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start smlm")
}

/// Frames complete in the sidecar `OUT.partial.toml`, once it exists.
fn frames_done(sidecar: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(sidecar).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("frames_done = "))
        .and_then(|v| v.trim().parse().ok())
}

/// Starts `a` and sends it `signal` once its sidecar says at least
/// `frames` frames are complete; returns its output. Panics if it ends first.
fn stop_after(a: &[&str], out: &Path, frames: u64, signal: i32) -> Output {
    let sidecar = out.with_extension("partial.toml");
    let mut child = spawn(a);
    let t0 = Instant::now();
    loop {
        if frames_done(&sidecar).is_some_and(|k| k >= frames) {
            break;
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("the run ended ({st}) before frame {frames}: make the test movie longer");
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(2));
    }
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, signal) };
    child.wait_with_output().unwrap()
}

#[test]
fn runs_killed_or_stopped_at_several_points_resume_to_the_uninterrupted_table() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    simulate(&sim, "64x64", 6000, 11, 12);
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    let whole = t.path().join("whole.csv");
    ok(&args(&movie, &cam, &whole, &[]));
    let expect = std::fs::read(&whole).unwrap();
    let expect_rec = std::fs::read_to_string(whole.with_extension("yaml")).unwrap();
    // (The `run` map says where each table went and that it was resumed.)
    let counts = |rec: &str| -> Vec<String> {
        rec.split("\nrun:\n")
            .next()
            .unwrap_or(rec)
            .lines()
            .filter(|l| l.starts_with("  ") || l.starts_with("candidates") || l.starts_with("edge_sigma"))
            .map(str::to_string)
            .collect()
    };
    // SIGKILL after 1, 4 and 9 blocks of 256 frames (one thread: slower, so
    // the kill lands mid-run); the resumed runs may use other threads.
    for (i, blocks) in [1u64, 4, 9].into_iter().enumerate() {
        let out = t.path().join(format!("k{i}.csv"));
        let o = stop_after(
            &args(&movie, &cam, &out, &["--threads", "1"]),
            &out,
            blocks * 256,
            libc::SIGKILL,
        );
        assert!(!o.status.success());
        assert!(out.with_extension("partial.csv").exists() && !out.exists());
        // Without --resume a partial run is not overwritten.
        fails(&args(&movie, &cam, &out, &[]), "--resume");
        let said = ok(&args(&movie, &cam, &out, &["--resume"]));
        assert!(said.contains("resumed at frame"), "{said}");
        assert_eq!(std::fs::read(&out).unwrap(), expect, "killed after {blocks} blocks");
        assert!(!out.with_extension("partial.csv").exists() && !out.with_extension("partial.toml").exists());
        // The run record counts the whole run.
        let rec = std::fs::read_to_string(out.with_extension("yaml")).unwrap();
        assert_eq!(counts(&rec), counts(&expect_rec));
    }
    // Ctrl-C (SIGINT) keeps the partial table at the last complete frame and
    // says how to go on; a resumed run killed again resumes again.
    let out = t.path().join("int.csv");
    let o = stop_after(&args(&movie, &cam, &out, &["--threads", "1"]), &out, 512, libc::SIGINT);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted") && err.contains("--resume"), "{err}");
    let o = stop_after(
        &args(&movie, &cam, &out, &["--resume", "--threads", "1"]),
        &out,
        3000,
        libc::SIGKILL,
    );
    assert!(!o.status.success());
    ok(&args(&movie, &cam, &out, &["--resume"]));
    assert_eq!(
        std::fs::read(&out).unwrap(),
        expect,
        "interrupted, resumed, killed, resumed"
    );
    // A temporal background: the resumed run fills its window from the
    // frames before the one it starts at (a SIGINT stops at any frame, not
    // at a block of 256).
    let rnd = t.path().join("rnd");
    simulate_with(&rnd, "64x64", 3000, 4, &["--layout", "random"]);
    let (rmovie, rcam) = (rnd.join("movie.tif"), rnd.join("camera"));
    let tb = ["--background", "temporal:5"];
    let whole_t = t.path().join("whole-t.csv");
    ok(&args(&rmovie, &rcam, &whole_t, &tb));
    let out = t.path().join("t.csv");
    let o = stop_after(
        &args(&rmovie, &rcam, &out, &["--background", "temporal:5", "--threads", "1"]),
        &out,
        700,
        libc::SIGINT,
    );
    assert_eq!(o.status.code(), Some(130));
    let mut resume = tb.to_vec();
    resume.push("--resume");
    ok(&args(&rmovie, &rcam, &out, &resume));
    let expect_t = std::fs::read(&whole_t).unwrap();
    assert!(expect_t.len() > 100_000, "the temporal run finds emitters");
    assert_eq!(std::fs::read(&out).unwrap(), expect_t, "temporal background");
    // An HDF5 table too (its partial rows are binary, converted at the end).
    // (Its own stem: whole.csv's record is whole.yaml.)
    let h5 = t.path().join("whole_h5.hdf5");
    ok(&args(&movie, &cam, &h5, &[]));
    let out = t.path().join("k.hdf5");
    stop_after(
        &args(&movie, &cam, &out, &["--threads", "1"]),
        &out,
        1024,
        libc::SIGKILL,
    );
    assert!(out.with_extension("partial.rows").exists());
    ok(&args(&movie, &cam, &out, &["--resume"]));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&h5).unwrap());
}

#[test]
fn resume_refuses_other_options_and_another_movie() {
    let t = tempfile::tempdir().unwrap();
    let (a, b) = (t.path().join("a"), t.path().join("b"));
    simulate(&a, "64x64", 3000, 1, 12);
    simulate(&b, "64x64", 3000, 2, 12);
    let (movie, cam) = (a.join("movie.tif"), a.join("camera"));
    let out = t.path().join("o.csv");
    stop_after(&args(&movie, &cam, &out, &["--threads", "1"]), &out, 256, libc::SIGKILL);
    fails(
        &args(&movie, &cam, &out, &["--resume", "--threshold", "6"]),
        "--threshold",
    );
    fails(
        &args(&movie, &cam, &out, &["--resume", "--estimator", "wls"]),
        "--estimator",
    );
    fails(
        &args(&movie, &cam, &out, &["--resume", "--edge-sigma", "1.4"]),
        "--edge-sigma",
    );
    fails(&args(&b.join("movie.tif"), &cam, &out, &["--resume"]), "movie");
    // The same movie cut short (its first frames the same), live or not.
    let short = t.path().join("short");
    simulate(&short, "64x64", 100, 1, 12);
    for live in [&["--resume"][..], &["--resume", "--follow", "--idle", "0.2"]] {
        fails(&args(&short.join("movie.tif"), &cam, &out, live), "movie");
    }
    fails(
        &args(&movie, &cam, &t.path().join("e.csv"), &["--edge-sigma", "0"]),
        "--edge-sigma",
    );
    // A live movie that never appears: a clean error after --idle.
    let never = t.path().join("never.tif");
    fails(
        &args(&never, &cam, &t.path().join("n.csv"), &["--follow", "--idle", "0.2"]),
        "never.tif",
    );
    // Refusals leave the partial run as it was: it still resumes.
    ok(&args(&movie, &cam, &out, &["--resume", "--threads", "2"]));
    let whole = t.path().join("whole.csv");
    ok(&args(&movie, &cam, &whole, &[]));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&whole).unwrap());
    // --resume with nothing to resume starts from frame 1.
    let fresh = t.path().join("fresh.csv");
    let said = ok(&args(&movie, &cam, &fresh, &["--resume"]));
    assert!(said.contains("starting from frame 1"), "{said}");
    assert_eq!(std::fs::read(&fresh).unwrap(), std::fs::read(&whole).unwrap());
}

/// How a live writer ends its file.
#[derive(Clone, Copy, PartialEq)]
enum Link {
    /// Each directory links to the next before it is written; the last link
    /// is zeroed at the end (Micro-Manager's writer, smlm's).
    Ahead,
    /// Each directory ends the chain until the next one is written and
    /// linked (libtiff's way): the end is not marked.
    OnWrite,
}

/// Copies `src`'s uint16 frames into a new TIFF (BigTIFF if `big`) at
/// `dst`, one frame every 1/`fps` s, as a camera's acquisition writes it
/// (directory, then pixels, each written as it comes); returns when the
/// last frame is in the file (the file is then closed as `link` says).
fn write_live(src: &Path, dst: &Path, fps: f64, big: bool, link: Link) -> Instant {
    use smlm_core::FrameSource;
    let mut movie = smlm_io::TiffSource::open(src).unwrap();
    let (w, h, n) = (movie.width(), movie.height(), movie.len());
    let mut f = std::fs::File::create(dst).unwrap();
    let mut head = b"II".to_vec();
    if big {
        head.extend_from_slice(&43u16.to_le_bytes());
        head.extend_from_slice(&8u16.to_le_bytes());
        head.extend_from_slice(&0u16.to_le_bytes());
        head.extend_from_slice(&(if link == Link::Ahead { 16u64 } else { 0 }).to_le_bytes());
    } else {
        head.extend_from_slice(&42u16.to_le_bytes());
        head.extend_from_slice(&(if link == Link::Ahead { 8u32 } else { 0 }).to_le_bytes());
    }
    f.write_all(&head).unwrap();
    let (entry, count_len, off_len) = if big { (20u64, 8u64, 8u64) } else { (12, 2, 4) };
    let tags: [(u16, u16, u64); 9] = [
        (256, 4, w as u64),
        (257, 4, h as u64),
        (258, 3, 16),
        (259, 3, 1),
        (262, 3, 1),
        (273, if big { 16 } else { 4 }, 0), // StripOffsets, filled in below
        (277, 3, 1),
        (278, 4, h as u64),
        (279, if big { 16 } else { 4 }, (w * h * 2) as u64),
    ];
    let ifd_len = count_len + tags.len() as u64 * entry + off_len;
    let mut pos = head.len() as u64;
    // Where the link to the next directory lies (the header's at first).
    let mut link_at = if big { 8 } else { 4 };
    let mut buf = vec![0u16; w * h];
    let t0 = Instant::now();
    let mut last = t0;
    for k in 0..n {
        let due = t0 + Duration::from_secs_f64(k as f64 / fps);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        assert!(movie.read_u16(k, &mut buf).unwrap());
        let data = pos + ifd_len;
        let next = data + (w * h * 2) as u64;
        let mut ifd = Vec::new();
        if big {
            ifd.extend_from_slice(&(tags.len() as u64).to_le_bytes());
        } else {
            ifd.extend_from_slice(&(tags.len() as u16).to_le_bytes());
        }
        for (tag, typ, v) in tags {
            let v = if tag == 273 { data } else { v };
            ifd.extend_from_slice(&tag.to_le_bytes());
            ifd.extend_from_slice(&typ.to_le_bytes());
            if big {
                ifd.extend_from_slice(&1u64.to_le_bytes());
                ifd.extend_from_slice(&v.to_le_bytes());
            } else {
                ifd.extend_from_slice(&1u32.to_le_bytes());
                // (A SHORT lies in the first two bytes of the field.)
                ifd.extend_from_slice(&(v as u32).to_le_bytes());
            }
        }
        let link_to = if link == Link::Ahead { next } else { 0 };
        if big {
            ifd.extend_from_slice(&link_to.to_le_bytes());
        } else {
            ifd.extend_from_slice(&(link_to as u32).to_le_bytes());
        }
        f.seek(SeekFrom::Start(pos)).unwrap();
        f.write_all(&ifd).unwrap();
        let px: Vec<u8> = buf.iter().flat_map(|v| v.to_le_bytes()).collect();
        f.write_all(&px).unwrap();
        if link == Link::OnWrite {
            // Link the new directory from the one before, now it is complete.
            f.seek(SeekFrom::Start(link_at)).unwrap();
            if big {
                f.write_all(&pos.to_le_bytes()).unwrap();
            } else {
                f.write_all(&(pos as u32).to_le_bytes()).unwrap();
            }
        }
        link_at = pos + count_len + tags.len() as u64 * entry;
        pos = next;
        last = Instant::now();
    }
    if link == Link::Ahead {
        f.seek(SeekFrom::Start(link_at)).unwrap();
        f.write_all(&vec![0u8; off_len as usize]).unwrap();
    }
    f.sync_all().unwrap();
    last
}

/// The record's `key: value` as a string.
fn record_value(rec: &Path, key: &str) -> String {
    let text = std::fs::read_to_string(rec).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{key}: ")))
        .unwrap_or_else(|| panic!("no {key} in {text}"))
        .trim()
        .to_string()
}

/// Follows a movie written at `fps` while it runs; returns the seconds from
/// the last frame written to the end of the run, after checking the table
/// against a run on the finished file with the same edge σ.
fn follow_case(
    t: &Path,
    sim: &Path,
    name: &str,
    (fps, frames): (f64, usize),
    big: bool,
    link: Link,
    extra: &[&str],
) -> f64 {
    let (movie, cam) = (sim.join("movie.tif"), sim.join("camera"));
    let live: PathBuf = t.join(format!("{name}.tif"));
    let out = t.join(format!("{name}-live.csv"));
    let mut a = args(&live, &cam, &out, &["--follow"]);
    a.extend_from_slice(extra);
    let child = spawn(&a);
    let last = write_live(&movie, &live, fps, big, link);
    let o = child.wait_with_output().unwrap();
    let lag = last.elapsed().as_secs_f64();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    // A plain run on the finished file gives the same table (edge fits
    // take σ from the same frames).
    let done = t.join(format!("{name}-finished.csv"));
    let again: Vec<&str> = extra.iter().copied().filter(|&x| x != "--idle" && x != "1").collect();
    ok(&args(&live, &cam, &done, &again));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&done).unwrap(), "{name}");
    assert_eq!(record_value(&out.with_extension("yaml"), "Frames"), frames.to_string());
    println!("{name}: --follow ended {lag:.2} s after the last frame was written ({err})");
    lag
}

#[test]
fn follow_localizes_a_movie_while_it_is_written() {
    let t = tempfile::tempdir().unwrap();
    let sim = t.path().join("sim");
    // 512² px at 200 frames/s for 2 s, ~90 emitters per frame.
    simulate(&sim, "512x512", 400, 5, 48);
    // A writer that marks the end (Micro-Manager's way): no idle wait.
    follow_case(t.path(), &sim, "ahead", (200.0, 400), false, Link::Ahead, &[]);
    // One that does not, in BigTIFF: the run ends after --idle 1.
    follow_case(
        t.path(),
        &sim,
        "idle",
        (200.0, 400),
        true,
        Link::OnWrite,
        &["--idle", "1"],
    );
    // A temporal background: each frame waits for the 5 after it, the last
    // ones for the end of the movie.
    let rnd = t.path().join("rnd");
    simulate_with(&rnd, "64x64", 600, 3, &["--layout", "random"]);
    follow_case(
        t.path(),
        &rnd,
        "temporal",
        (1000.0, 600),
        false,
        Link::Ahead,
        &["--background", "temporal:5"],
    );
    // A wide window at a slower rate: pieces wait until the movie holds a
    // whole window (2·25 + 1 frames), not start on too short a movie.
    follow_case(
        t.path(),
        &rnd,
        "temporal-wide",
        (200.0, 600),
        false,
        Link::Ahead,
        &["--background", "temporal:25"],
    );
}
