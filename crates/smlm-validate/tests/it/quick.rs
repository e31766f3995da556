//! `validate --quick` in CI: every asserted check of the paper's figures
//! must hold (each compares simulated tables with theory or the paper,
//! with margins from the number of fits).

use smlm_validate::{run_all, Scale};

#[test]
fn quick_validation_passes_its_checks_and_writes_the_report() {
    let figs = run_all(Scale::Quick, 2, &mut |m| eprintln!("{m}"));
    assert_eq!(figs.len(), 7);
    let mut failed = Vec::new();
    for f in &figs {
        assert!(!f.checks.is_empty(), "{} has no checks", f.id);
        for c in &f.checks {
            eprintln!(
                "{} {} {} — {}",
                f.id,
                if c.failed() { "FAIL" } else { "ok" },
                c.name,
                c.detail
            );
            if c.failed() {
                failed.push(format!("{}: {} ({})", f.id, c.name, c.detail));
            }
        }
    }
    assert!(failed.is_empty(), "failed checks: {failed:#?}");
    let dir = tempfile::tempdir().unwrap();
    smlm_validate::report::write(dir.path(), &figs, "test run").unwrap();
    let index = std::fs::read_to_string(dir.path().join("index.md")).unwrap();
    assert!(index.contains("fig2_precision.png") && index.contains("Fig. 6") && index.contains("Fig. 7"));
    for f in [
        "fig2_wls_mle_vs_crlb.csv",
        "fig3e_uncorrected_loss.png",
        "fig5_bias_vs_offset.png",
        "fig6_pixel_size.csv",
        "fig7_3d.csv",
        "fig7_axial_precision.png",
        "fig7_3d_spline.csv",
        "fig7_spline_axial_precision.png",
        "multi_emitter_density.csv",
        "multi_emitter_density.png",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
}
