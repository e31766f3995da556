use std::fs;

use smlm_core::{LocSink, LocStatus, Localization, TruthRow};
use smlm_io::{read_locs_csv, read_truth_csv, write_truth_csv, CsvLocWriter, IoError};

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

const HEADER: &str = r#""id","frame","x [nm]","y [nm]","sigma [nm]","intensity [photon]","offset [photon]","bkgstd [photon]","uncertainty_xy [nm]","uncertainty_x [nm]","uncertainty_y [nm]","crlb_x [nm]","crlb_y [nm]","intensity_err [photon]","snr","chi2","dof","iterations","status","saturated_px""#;

fn loc(k: usize) -> Localization {
    Localization {
        frame: k / 3,
        x_nm: 1234.5 + k as f64 * 10.125,
        y_nm: 987.25 - k as f64 * 3.5,
        z_nm: -250.5 + k as f64,
        unc_z_nm: 30.25,
        crlb_z_nm: 29.5,
        sigma_nm: 130.0 + k as f64 * 0.001,
        photons: 1500.0 + k as f64,
        background: 12.5,
        bkgstd: 3.75,
        unc_x_nm: 10.5,
        unc_y_nm: 11.25 + k as f64,
        crlb_x_nm: 9.875,
        crlb_y_nm: 10.0,
        unc_photons: 45.5,
        chi2: 118.1234,
        dof: 116,
        iterations: 7 + k as u32,
        status: LocStatus::ALL[k % LocStatus::ALL.len()],
        saturated_px: (k % 4) as u32,
        snr: 21.4321,
        group_size: 1 + (k % 3) as u32,
    }
}

#[test]
fn group_size_column_only_when_asked_and_read_back() {
    let d = tmp();
    let (p, q) = (d.path().join("multi.csv"), d.path().join("plain.csv"));
    let locs: Vec<Localization> = (0..6).map(loc).collect();
    let mut w = CsvLocWriter::create_with_group_size(&p, false).unwrap();
    let mut plain = CsvLocWriter::create(&q).unwrap();
    for l in &locs {
        w.push(l).unwrap();
        plain.push(l).unwrap();
    }
    w.finish().unwrap();
    plain.finish().unwrap();
    let text = fs::read_to_string(&p).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], format!("{HEADER},\"group_size\""));
    assert!(lines[3].ends_with(",3"), "{}", lines[3]);
    let back = read_locs_csv(&p).unwrap();
    assert_eq!(
        back.iter().map(|l| l.group_size).collect::<Vec<_>>(),
        [1, 2, 3, 1, 2, 3]
    );
    // The default table keeps its columns; its rows read back as fitted alone.
    assert!(fs::read_to_string(&q).unwrap().starts_with(&format!("{HEADER}\n")));
    assert!(read_locs_csv(&q).unwrap().iter().all(|l| l.group_size == 1));
}

#[test]
fn header_is_exact() {
    assert_eq!(smlm_io::table::LOC_HEADER, HEADER);
    let d = tmp();
    let p = d.path().join("locs.csv");
    let mut w = CsvLocWriter::create(&p).unwrap();
    w.finish().unwrap();
    assert_eq!(fs::read_to_string(&p).unwrap(), format!("{HEADER}\n"));
}

#[test]
fn locs_round_trip() {
    let d = tmp();
    let p = d.path().join("locs.csv");
    let mut w = CsvLocWriter::create(&p).unwrap();
    let mut locs: Vec<Localization> = (0..10).map(loc).collect();
    locs[4].snr = f64::NAN;
    locs[5].x_nm = -0.25;
    for l in &locs {
        w.push(l).unwrap();
    }
    assert!(!p.exists());
    w.finish().unwrap();
    assert!(w.push(&locs[0]).is_err(), "push after finish");
    let text = fs::read_to_string(&p).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], HEADER);
    assert_eq!(
        lines[1],
        "1,1,1234.500,987.250,130.000,1500.000,12.500,3.750,10.875,10.500,11.250,9.875,10.000,45.500,21.4321,118.1234,116,7,0,0"
    );
    assert!(lines[5].contains(",NaN,"), "{}", lines[5]);
    let back = read_locs_csv(&p).unwrap();
    // A 2-D table has no z columns: z reads back as NaN.
    assert!(back
        .iter()
        .all(|l| l.z_nm.is_nan() && l.unc_z_nm.is_nan() && l.crlb_z_nm.is_nan()));
    assert_eq!(back.len(), locs.len());
    for (a, b) in back.iter().zip(&locs) {
        assert_eq!(a.frame, b.frame);
        for (x, y) in [
            (a.x_nm, b.x_nm),
            (a.y_nm, b.y_nm),
            (a.sigma_nm, b.sigma_nm),
            (a.photons, b.photons),
            (a.background, b.background),
            (a.bkgstd, b.bkgstd),
            (a.unc_x_nm, b.unc_x_nm),
            (a.unc_y_nm, b.unc_y_nm),
            (a.crlb_x_nm, b.crlb_x_nm),
            (a.crlb_y_nm, b.crlb_y_nm),
            (a.unc_photons, b.unc_photons),
            (a.chi2, b.chi2),
        ] {
            assert!((x - y).abs() <= 5e-4, "{x} vs {y}");
        }
        assert!((a.snr - b.snr).abs() <= 5e-5 || (a.snr.is_nan() && b.snr.is_nan()));
        assert_eq!(
            (a.dof, a.iterations, a.status, a.saturated_px),
            (b.dof, b.iterations, b.status, b.saturated_px)
        );
    }
}

#[test]
fn three_d_tables_carry_z_and_read_it_back() {
    let d = tmp();
    let p = d.path().join("locs3d.csv");
    let mut w = CsvLocWriter::create_3d(&p).unwrap();
    let locs: Vec<Localization> = (0..4).map(loc).collect();
    for l in &locs {
        w.push(l).unwrap();
    }
    w.finish().unwrap();
    let text = fs::read_to_string(&p).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), smlm_io::table::LOC_HEADER_3D);
    assert!(lines
        .next()
        .unwrap()
        .starts_with("1,1,1234.500,987.250,-250.500,130.000,"));
    let back = read_locs_csv(&p).unwrap();
    for (a, b) in back.iter().zip(&locs) {
        assert_eq!((a.z_nm, a.unc_z_nm, a.crlb_z_nm), (b.z_nm, b.unc_z_nm, b.crlb_z_nm));
        assert_eq!((a.x_nm, a.photons, a.status), (b.x_nm, b.photons, b.status));
    }
}

#[test]
fn thunderstorm_files_and_any_column_order() {
    let d = tmp();
    let p = d.path().join("ts.csv");
    fs::write(
        &p,
        "\u{feff}\"id\",\"frame\",\"x [nm]\",\"y [nm]\",\"sigma [nm]\",\"intensity [photon]\",\"offset [photon]\",\"bkgstd [photon]\",\"uncertainty_xy [nm]\"\r\n\
         1.0,1.0,100.5,200.25,120.0,900.0,10.0,3.0,12.0\r\n\
         2.0,3.0,101.5,201.25,121.0,901.0,11.0,3.5,13.0\r\n\r\n",
    )
    .unwrap();
    let locs = read_locs_csv(&p).unwrap();
    assert_eq!(locs.len(), 2);
    assert_eq!(locs[1].frame, 2);
    assert_eq!(locs[1].x_nm, 101.5);
    assert_eq!(locs[0].unc_x_nm, 12.0);
    assert_eq!(locs[0].unc_y_nm, 12.0);
    assert!(locs[0].crlb_x_nm.is_nan());
    assert_eq!(locs[0].status, LocStatus::Ok);

    // An earlier release's table: `converged` 0/1 instead of `status`.
    fs::write(&p, "frame,x [nm],y [nm],converged\n1,5,6,1\n2,5,6,0\n").unwrap();
    let locs = read_locs_csv(&p).unwrap();
    assert_eq!(
        (locs[0].status, locs[1].status),
        (LocStatus::Ok, LocStatus::MaxIterations)
    );
    fs::write(&p, "frame,x [nm],y [nm],status\n1,5,6,9\n").unwrap();
    let e = read_locs_csv(&p).unwrap_err().to_string();
    assert!(e.contains("status") && e.contains("0 to 7"), "{e}");

    fs::write(&p, "y [nm],frame,x [nm]\n5,2,7\n").unwrap();
    let locs = read_locs_csv(&p).unwrap();
    assert_eq!((locs[0].frame, locs[0].x_nm, locs[0].y_nm), (1, 7.0, 5.0));
    assert!(locs[0].photons.is_nan());
}

#[test]
fn table_errors_name_the_line() {
    let d = tmp();
    let p = d.path().join("bad.csv");
    fs::write(&p, "frame,x [nm],y [nm]\n1,2,3\n2,abc,3\n").unwrap();
    let e = read_locs_csv(&p).unwrap_err();
    assert!(matches!(e, IoError::Csv { line: 3, .. }), "{e}");
    assert_eq!(
        e.to_string(),
        format!(
            "{}, line 3: column \"x [nm]\": cannot read \"abc\" as a number",
            p.display()
        )
    );

    fs::write(&p, "frame,x [nm]\n1,2\n").unwrap();
    let e = read_locs_csv(&p).unwrap_err();
    assert!(matches!(e, IoError::Csv { line: 1, .. }), "{e}");
    assert!(e.to_string().contains("no \"y [nm]\" column"), "{e}");

    fs::write(&p, "frame,x [nm],y [nm]\n0,2,3\n").unwrap();
    let e = read_locs_csv(&p).unwrap_err();
    assert!(
        e.to_string()
            .contains("line 2: column \"frame\": expected a whole number ≥ 1"),
        "{e}"
    );

    fs::write(&p, "frame,x [nm],y [nm]\n1,2\n").unwrap();
    let e = read_locs_csv(&p).unwrap_err();
    assert!(matches!(e, IoError::Csv { line: 2, .. }), "{e}");

    fs::write(&p, "").unwrap();
    assert!(matches!(read_locs_csv(&p), Err(IoError::Csv { line: 1, .. })));
    assert!(matches!(
        read_locs_csv(&d.path().join("none.csv")),
        Err(IoError::Open { .. })
    ));
}

#[test]
fn truth_round_trip() {
    let d = tmp();
    let p = d.path().join("truth.csv");
    let rows: Vec<TruthRow> = (0..50)
        .map(|k| TruthRow {
            frame: k / 4,
            x_nm: 100.0 + k as f64 * 33.125,
            y_nm: 5000.0 - k as f64,
            photons: 2000.0 + k as f64 * 0.5,
            background: 10.0,
            z_nm: None,
        })
        .collect();
    write_truth_csv(&p, &rows).unwrap();
    let text = fs::read_to_string(&p).unwrap();
    assert_eq!(
        text.lines().next(),
        Some(r#""frame","x [nm]","y [nm]","photons","background""#)
    );
    assert_eq!(text.lines().nth(1), Some("1,100.000,5000.000,2000.000,10.000"));
    assert_eq!(read_truth_csv(&p).unwrap(), rows);
}

#[test]
fn many_rows_are_written_quickly() {
    let d = tmp();
    let p = d.path().join("big.csv");
    let mut w = CsvLocWriter::create(&p).unwrap();
    let l = loc(3);
    let t = std::time::Instant::now();
    for _ in 0..200_000 {
        w.push(&l).unwrap();
    }
    w.finish().unwrap();
    let dt = t.elapsed();
    assert_eq!(read_locs_csv(&p).unwrap().len(), 200_000);
    eprintln!("200k rows written in {dt:?}");
}
