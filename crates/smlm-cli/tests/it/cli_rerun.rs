//! `smlm rerun`, through the real binary: a run replayed from its record
//! gives its table byte for byte, from another directory too; a record
//! whose movie or camera maps changed since, or that is not a run's, is
//! refused in one line.

use crate::common;

use common::{fails, ok, p, simulate};

#[test]
fn a_record_replays_its_run_and_refuses_changed_inputs() {
    let t = tempfile::tempdir().unwrap();
    // Small movies of the same size, one per seed.
    let sim_at = |name: &str, seed: &str| {
        let dir = t.path().join(name);
        let size = ["--size", "48x48", "--frames", "40", "--on-probability", "0.4"];
        simulate(&dir, &[&size[..], &["--seed", seed]].concat());
        dir
    };
    let sim = sim_at("sim", "11");
    // Options away from their defaults, with relative paths from the
    // temporary directory (the record keeps them absolute).
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_smlm"))
            .args(args)
            .current_dir(t.path())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    run(&[
        "localize",
        "sim/movie.tif",
        "--camera",
        "sim/camera",
        "--out",
        "locs.csv",
        "--estimator",
        "wls",
        "--threshold",
        "4",
        "--keep-failed",
        "--background",
        "plane",
    ]);
    let table = t.path().join("locs.csv");
    let record = t.path().join("locs.yaml");
    let first = std::fs::read(&table).unwrap();
    assert!(first.len() > 1000, "a table with rows");
    let rec = std::fs::read_to_string(&record).unwrap();
    assert!(rec.contains("\nrun:\n") && rec.contains("  estimator: \"wls\"") && rec.contains("\ninputs:\n"));

    // From another directory, into another file: the same bytes.
    let other = t.path().join("again").join("b.csv");
    ok(&["rerun", p(&record), "--out", p(&other)]);
    assert_eq!(std::fs::read(&other).unwrap(), first, "rerun --out");
    // In place: the same table (and its record rewritten).
    ok(&["rerun", p(&record)]);
    assert_eq!(std::fs::read(&table).unwrap(), first, "rerun in place");
    // The rerun's own record replays too.
    let third = t.path().join("c.csv");
    ok(&["rerun", p(&other.with_extension("yaml")), "--out", p(&third)]);
    assert_eq!(std::fs::read(&third).unwrap(), first, "the rerun's record");

    // The camera maps changed: refused, naming them.
    let toml = sim.join("camera/camera.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    std::fs::write(&toml, text.replace("gain = 0.5", "gain = 0.45")).unwrap();
    fails(
        &["rerun", p(&record), "--out", p(&third)],
        "the camera maps changed since the run",
    );
    std::fs::write(&toml, &text).unwrap();
    // The movie replaced by another of the same size: refused, naming it.
    let sim2 = sim_at("sim2", "12");
    std::fs::copy(sim2.join("movie.tif"), sim.join("movie.tif")).unwrap();
    fails(
        &["rerun", p(&record), "--out", p(&third)],
        "the movie changed since the run",
    );
    // Not a localization's record.
    fails(&["rerun", p(&sim.join("movie.yaml"))], "has no `run` map");
    fails(&["rerun", p(&t.path().join("none.yaml"))], "none.yaml");
}
