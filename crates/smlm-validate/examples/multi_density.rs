//! The multi-emitter density study at full scale (40 frames per density of
//! 96×96 px) written as a report: `cargo run --release -p smlm-validate
//! --example multi_density -- OUT_DIR` → multi_emitter_density.csv, .png,
//! index.md.

fn main() {
    let Some(dir) = std::env::args().nth(1) else {
        eprintln!("error: usage: multi_density OUT_DIR");
        std::process::exit(2);
    };
    let t = std::time::Instant::now();
    let mut fig = smlm_validate::density::fig_multi(smlm_validate::Scale::Full, 2);
    fig.seconds = t.elapsed().as_secs_f64();
    for row in &fig.tables[0].rows {
        eprintln!("{row:.2?}");
    }
    let header = "# Multi-emitter fitting at high density\n\nWritten by `cargo run --release -p smlm-validate --example multi_density -- DIR`.\n";
    if let Err(e) = smlm_validate::report::write(std::path::Path::new(&dir), &[fig], header) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
