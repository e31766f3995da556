//! Throughput checks, ignored by default:
//! `cargo test -p smlm-io --release --test it perf:: -- --ignored --nocapture`.

use std::time::Instant;

use smlm_core::{FrameSource, LocSink, Localization};
use smlm_io::{CsvLocWriter, StackWriter, TiffSource};

#[test]
#[ignore]
fn csv_rows_per_second() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("locs.csv");
    let mut w = CsvLocWriter::create(&p).unwrap();
    let n = 2_000_000;
    let t = Instant::now();
    for k in 0..n {
        let l = Localization {
            frame: k / 50,
            x_nm: 12345.678 + k as f64 * 0.37,
            y_nm: 5432.1 + k as f64 * 0.11,
            sigma_nm: 131.2,
            photons: 1543.2,
            background: 12.3,
            bkgstd: 3.9,
            unc_x_nm: 9.8,
            unc_y_nm: 10.1,
            crlb_x_nm: 9.1,
            crlb_y_nm: 9.3,
            unc_photons: 40.2,
            chi2: 121.77,
            dof: 116,
            iterations: 6,
            z_nm: f64::NAN,
            unc_z_nm: f64::NAN,
            crlb_z_nm: f64::NAN,
            status: Default::default(),
            saturated_px: 0,
            snr: 25.3,
            group_size: 1,
        };
        w.push(&l).unwrap();
    }
    w.finish().unwrap();
    let dt = t.elapsed().as_secs_f64();
    eprintln!("csv: {:.2} M rows/s", n as f64 / dt / 1e6);
}

#[test]
#[ignore]
fn tiff_frames_per_second() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("m.tif");
    let (w, h, n) = (512, 512, 400);
    let frame: Vec<u16> = (0..w * h).map(|i| (i % 4000) as u16).collect();
    let t = Instant::now();
    let mut sw = StackWriter::create(&p, w, h, n).unwrap();
    for _ in 0..n {
        sw.push_u16(&frame).unwrap();
    }
    sw.finish().unwrap();
    let dt = t.elapsed().as_secs_f64();
    let mb = (w * h * 2 * n) as f64 / 1e6;
    eprintln!("write: {:.0} MB/s", mb / dt);
    let mut out = vec![0f32; w * h];
    for (name, mut src) in [
        ("mmap", TiffSource::open(&p).unwrap()),
        ("pread", TiffSource::open_buffered(&p).unwrap()),
    ] {
        let t = Instant::now();
        for k in 0..n {
            src.read(k, &mut out).unwrap();
        }
        let dt = t.elapsed().as_secs_f64();
        eprintln!("{name}: {:.0} fps, {:.0} MB/s", n as f64 / dt, mb / dt);
    }
}
