//! `smlm bench soak` through the binary: a short run writes its samples
//! (CSV with the expected columns, one row per sample) and a valid PNG.

use std::process::Command;

#[test]
fn a_short_soak_writes_its_samples_and_plot() {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().join("soak");
    let o = Command::new(env!("CARGO_BIN_EXE_smlm"))
        .args([
            "bench",
            "soak",
            "--frames",
            "2000",
            "--size",
            "64",
            "--threads",
            "2",
            "--out",
        ])
        .arg(&dir)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{text}");
    for want in [
        "RSS:",
        "throughput:",
        "CPU cost:",
        "localization alone",
        "soak.csv",
        "soak.png",
    ] {
        assert!(text.contains(want), "no '{want}' in: {text}");
    }
    let csv = std::fs::read_to_string(dir.join("soak.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("frame,seconds,cpu_s,render_cpu_s,rss_mb,frames_per_s,locs_per_s,localizations")
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    // Frame 0 and every 20th frame (a hundredth of the run) to 2000.
    assert_eq!(rows.len(), 101);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), 8);
        assert!(r[3] <= r[2], "rendering's CPU time within the run's: {r:?}");
        assert_eq!(r[0], (20 * i) as f64);
        assert!(r[4] > 0.0, "RSS {r:?}");
    }
    assert!(rows
        .windows(2)
        .all(|w| w[1][1] >= w[0][1] && w[1][2] >= w[0][2] && w[1][3] >= w[0][3] && w[1][7] >= w[0][7]));
    assert!(rows[1..].iter().all(|r| r[5] > 0.0 && r[3] > 0.0));
    // The table is a real file with the rows counted.
    let table = smlm_io::read_locs_csv(&dir.join("locs.csv")).unwrap();
    assert!(!table.is_empty());
    assert!(table.len() as f64 <= rows[100][7]);
    // A PNG: signature, IHDR of 1000×600 px, IEND last.
    let png = std::fs::read(dir.join("soak.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(&png[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    assert_eq!((be(&png[16..20]), be(&png[20..24])), (1000, 600));
    assert_eq!(&png[png.len() - 8..png.len() - 4], b"IEND");
}
