//! Replays the committed fuzz corpus (fuzz/corpus/<target>/, the seeds
//! and minimized inputs) and the inputs that once crashed a reader
//! (fuzz/regressions/<target>/) through the same entry functions the fuzz
//! targets call (`smlm_io::fuzz`): every file must come back as Ok or Err,
//! never a panic (a panic fails the test). `SMLM_FUZZ_VERBOSE=1` prints
//! each file's answer.

use std::fs;
use std::path::{Path, PathBuf};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

/// The files of `dir` in name order (none if it does not exist).
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Runs every corpus and regression file of `target`; returns (files, Ok answers).
fn replay(target: &str) -> (usize, usize) {
    let f = smlm_io::fuzz::target(target).unwrap_or_else(|| panic!("no fuzz entry function {target}"));
    let corpus = files(&fuzz_dir().join("corpus").join(target));
    assert!(
        !corpus.is_empty(),
        "fuzz/corpus/{target} is empty or missing: the committed corpus is lost"
    );
    let regressions = files(&fuzz_dir().join("regressions").join(target));
    let mut ok = 0;
    for p in corpus.iter().chain(&regressions) {
        let data = fs::read(p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()));
        let r = std::panic::catch_unwind(|| f(&data));
        if std::env::var_os("SMLM_FUZZ_VERBOSE").is_some() {
            eprintln!("{}: {:?}", p.display(), r.as_ref().map_err(|_| "panic"));
        }
        match r {
            Ok(Ok(())) => ok += 1,
            Ok(Err(e)) => assert!(!e.contains('\n'), "{}: a multi-line error {e:?}", p.display()),
            Err(_) => panic!("fuzz target {target} panicked on {}", p.display()),
        }
    }
    smlm_io::fuzz::cleanup();
    (corpus.len() + regressions.len(), ok)
}

/// The corpus is made of valid seeds as well as broken files: some of
/// each must be there, or the corpus no longer tests what it should.
fn check(target: &str) {
    let (n, ok) = replay(target);
    assert!(ok > 0, "{target}: none of the {n} corpus files was read without error");
    assert!(
        ok < n || n == 1,
        "{target}: all {n} corpus files read without error (no broken inputs)"
    );
}

#[test]
fn tiff_corpus() {
    check("tiff");
}

#[test]
fn ome_corpus() {
    // Metadata scanners never fail: every input is Ok.
    let (n, ok) = replay("ome");
    assert_eq!(ok, n);
}

#[test]
fn camera_corpus() {
    check("camera");
}

#[test]
fn table_csv_corpus() {
    check("table_csv");
}

#[test]
fn table_hdf5_corpus() {
    check("table_hdf5");
}

#[cfg(feature = "parquet")]
#[test]
fn table_parquet_corpus() {
    check("table_parquet");
}

#[test]
fn psf_file_corpus() {
    check("psf_file");
}

#[test]
fn split_file_corpus() {
    check("split_file");
}

#[test]
fn growing_tiff_corpus() {
    check("growing_tiff");
}

#[test]
fn checkpoint_corpus() {
    check("checkpoint");
}

#[test]
fn unknown_target_is_none() {
    assert!(smlm_io::fuzz::target("no-such-target").is_none());
}

/// A seed whose deflate page announces a 16384×16384 px frame from 39
/// bytes is refused at open (`MAX_CODED_EXPANSION`), before any buffer.
#[test]
fn a_compressed_frame_cannot_announce_more_than_its_bytes_can_hold() {
    let data = fs::read(fuzz_dir().join("corpus/tiff/seed_deflate_lying_size")).expect("seed");
    let e = smlm_io::fuzz::tiff(&data).expect_err("a lying frame size was accepted");
    smlm_io::fuzz::cleanup();
    assert!(e.contains("4096×"), "{e}");
}

/// A truncated HDF5 table is reported as an HDF5 table, not as a TIFF.
#[test]
fn a_broken_hdf5_table_is_named_as_such() {
    let data = fs::read(fuzz_dir().join("corpus/table_hdf5/project_truncated")).expect("seed");
    let e = smlm_io::fuzz::table_hdf5(&data).expect_err("a truncated table was read");
    smlm_io::fuzz::cleanup();
    assert!(e.contains("Picasso HDF5 table") && !e.contains("TIFF"), "{e}");
}
