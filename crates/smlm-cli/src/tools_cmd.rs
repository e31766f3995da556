//! `smlm demo`, `validate`, `advise` and `bench`: the method shown,
//! checked, judged for a camera, and timed.

use crate::args::*;
use crate::terminal::outln;
use anyhow::{bail, Context, Result};
use smlm_fit::EstimatorKind;
use smlm_pipeline::demo::{demo_cases, format_table, run_arms, Arm};
use smlm_pipeline::LocalizeConfig;
use smlm_run::config::threads;

pub fn demo(a: DemoArgs) -> Result<()> {
    if !(10..=100_000).contains(&a.frames) {
        bail!("--frames must be 10 to 100000, got {}", a.frames);
    }
    let t0 = std::time::Instant::now();
    // The paper's estimator (eq. 10), as in its §4; `localize` defaults to the MLE.
    let cfg = LocalizeConfig {
        estimator: EstimatorKind::Wls,
        ..LocalizeConfig::default()
    };
    outln!(
        "smlm demo: simulated sCMOS movies (128×128 px, 70 nm pixels, PSF FWHM 230 nm, 49 emitters × {} frames per case),\n\
         localized by weighted least squares (the paper's eq. 10) on the sCMOS maps (corrected) and with the median camera values (uncorrected).\n\
         σ = precision (sd of each emitter's localizations), bias = mean error, CRLB = Cramér–Rao bound of x.\n",
        a.frames
    );
    for (i, (title, cam, scene)) in demo_cases(a.frames, a.seed).into_iter().enumerate() {
        let arms: &[Arm] = if i == 0 {
            &[Arm::Corrected]
        } else {
            &[Arm::Uniform, Arm::Corrected, Arm::Uncorrected]
        };
        let r = run_arms(&cam, &scene, &cfg, arms).map_err(anyhow::Error::msg)?;
        outln!("{}", format_table(&title, &r));
    }
    outln!(
        "What to read: with the maps, precision and bias match the uniform sensor and the CRLB. Without them, a noisy pixel\n\
         broadens the localizations along x (σx/σy > 1) at low background, and a hot pixel pulls them ~20 nm towards itself.\n\
         ({:.1} s)",
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

pub fn validate(a: ValidateArgs) -> Result<()> {
    use smlm_validate::Scale;
    let t0 = std::time::Instant::now();
    let scale = if a.quick { Scale::Quick } else { Scale::Full };
    let th = threads(a.threads)?;
    // Fail early on an unwritable output.
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let figs = smlm_validate::run_all(scale, th, &mut |m| eprintln!("{m}"));
    let secs = t0.elapsed().as_secs_f64();
    let header = format!(
        "Run: `smlm validate{} --out {}` ({} threads), {:.0} s on this machine. Single emitters in small simulated ROIs, \
         70 nm pixels and a pixel-integrated Gaussian PSF of FWHM 230 nm unless stated; fitted where the emitter is, so the \
         estimator (not the detector) is measured. Precision = sd of x errors; CRLB at the true parameters; 3 SE margins \
         from the number of fits.",
        if a.quick { " --quick" } else { "" },
        a.out.display(),
        th,
        secs
    );
    smlm_validate::report::write(&a.out, &figs, &header)?;
    let mut failed = 0;
    for f in &figs {
        for c in &f.checks {
            if c.failed() {
                failed += 1;
            }
            let r = match (c.informational, c.passed) {
                (false, true) => "ok",
                (false, false) => "FAIL",
                (true, true) => "info",
                (true, false) => "info: not reproduced;",
            };
            outln!("{} {r} {} — {}", f.id, c.name, c.detail);
        }
    }
    outln!("wrote {} ({:.0} s)", a.out.join("index.md").display(), secs);
    if failed > 0 {
        bail!(
            "{failed} validation checks failed (see {})",
            a.out.join("index.md").display()
        );
    }
    Ok(())
}

pub fn advise(a: AdviseArgs) -> Result<()> {
    check_numbers(
        &[
            ("--photons", a.photons, f64::MIN_POSITIVE),
            ("--pixel-size", a.pixel_size, f64::MIN_POSITIVE),
            ("--psf-fwhm", a.psf_fwhm, f64::MIN_POSITIVE),
            ("--background", a.background, 0.0),
        ],
        f64::INFINITY,
    )?;
    let cam = smlm_io::load_camera(&a.camera, None)?;
    let cond = smlm_validate::advise::Conditions {
        photons: a.photons,
        background: a.background,
        pixel_size_nm: a.pixel_size,
        psf_sigma_nm: a.psf_fwhm / 2.354_820_045,
    };
    let advice = smlm_validate::advise::advise(&cam, cond, threads(a.threads)?);
    outln!("{advice}");
    Ok(())
}

pub fn bench(a: BenchArgs) -> Result<()> {
    if let Some(BenchCommand::Soak(s)) = a.command {
        return crate::soak_cmd::soak(s);
    }
    if a.frames == 0 || !(a.density > 0.0) {
        bail!("--frames and --density must be positive");
    }
    let spec = smlm_validate::bench::BenchSpec {
        dir: a.dir,
        frames: a.frames,
        width: a.size.0,
        height: a.size.1,
        per_frame: a.density,
        threads: threads(a.threads)?,
        seed: a.seed,
        multi_emitter: a.multi_emitter,
    };
    let report = smlm_validate::bench::run_bench(&spec, &mut |m| eprintln!("{m}")).map_err(anyhow::Error::msg)?;
    outln!("{report}");
    Ok(())
}
