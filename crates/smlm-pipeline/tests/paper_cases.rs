//! The 2-D pipeline in the paper's conditions (70 nm pixels, PSF FWHM 230 nm),
//! on simulated data with fixed seeds.

use smlm_pipeline::demo::{demo_cases, format_table, run_arms, Arm};
use smlm_pipeline::LocalizeConfig;

fn cfg() -> LocalizeConfig {
    LocalizeConfig {
        threads: 2,
        ..LocalizeConfig::default()
    }
}

#[test]
fn typical_maps_detect_all_and_reach_the_crlb() {
    let (title, cam, scene) = demo_cases(200, 11).remove(0);
    let r = run_arms(&cam, &scene, &cfg(), &[Arm::Corrected]).unwrap();
    eprintln!("{}", format_table(&title, &r));
    let a = &r[0];
    assert!(a.detection.recall() >= 0.99, "recall {}", a.detection.recall());
    assert!(a.detection.precision() >= 0.99, "precision {}", a.detection.precision());
    let e = &a.errors;
    assert!(
        e.rmse_x_nm <= 1.10 * e.crlb_x_nm,
        "rmse {} crlb {}",
        e.rmse_x_nm,
        e.crlb_x_nm
    );
    // SE of the mean is ~0.05 nm here; 0.5 nm is the bound.
    assert!(
        e.bias_x_nm.abs() < 0.5 && e.bias_y_nm.abs() < 0.5,
        "bias {} {}",
        e.bias_x_nm,
        e.bias_y_nm
    );
}

#[test]
fn noisy_pixel_broadens_only_uncorrected_fits() {
    let (title, cam, scene) = demo_cases(200, 21).remove(1);
    let r = run_arms(&cam, &scene, &cfg(), &[Arm::Uniform, Arm::Corrected, Arm::Uncorrected]).unwrap();
    eprintln!("{}", format_table(&title, &r));
    let (u, c, x) = (&r[0].errors, &r[1].errors, &r[2].errors);
    assert!(
        c.sd_x_nm <= 1.10 * u.sd_x_nm,
        "corrected {} uniform {}",
        c.sd_x_nm,
        u.sd_x_nm
    );
    assert!(
        x.sd_x_nm / x.sd_y_nm >= 1.3,
        "uncorrected σx/σy {}",
        x.sd_x_nm / x.sd_y_nm
    );
}

#[test]
fn hot_pixel_biases_only_uncorrected_fits() {
    let (title, cam, scene) = demo_cases(200, 31).remove(2);
    let r = run_arms(&cam, &scene, &cfg(), &[Arm::Uniform, Arm::Corrected, Arm::Uncorrected]).unwrap();
    eprintln!("{}", format_table(&title, &r));
    let (c, x) = (&r[1].errors, &r[2].errors);
    assert!(c.bias_x_nm.abs() < 1.0, "corrected bias {}", c.bias_x_nm);
    // The paper reports ~18 nm towards the hot pixel (Fig. 5c); the SE of the
    // mean here is ~0.1 nm, so ±5 nm allows for the camera-model details.
    assert!(
        x.bias_x_nm < -13.0 && x.bias_x_nm > -23.0,
        "uncorrected bias {}",
        x.bias_x_nm
    );
}

/// A sink that fails after a few rows: the pipeline must stop with the
/// error, not hang or drop it.
#[test]
fn a_failing_sink_stops_the_run_with_its_error() {
    use smlm_core::{LocSink, Localization};
    struct Failing(usize);
    impl LocSink for Failing {
        type Error = String;
        fn push(&mut self, _: &Localization) -> Result<(), String> {
            self.0 += 1;
            if self.0 > 5 {
                Err("disk full".into())
            } else {
                Ok(())
            }
        }
    }
    let (_, cam, scene) = demo_cases(40, 3).remove(0);
    let mut movie = smlm_pipeline::demo::simulate(&cam, &scene).unwrap();
    let c = movie.sensor.measured().for_roi(0, 0, 128, 128).unwrap();
    let e = smlm_pipeline::localize(&mut movie.source, &c, &cfg(), &mut Failing(0), |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("disk full"), "{e}");
}
