//! `smlm simulate --split`: a split-view movie (two spectral channels on
//! one chip, ratiometric colour), its registration beads and truth.

use crate::events::Events;
use crate::sim_spec::{SimLayout, SimPsf, SimSpec};
use anyhow::{bail, Context, Result};
use smlm_core::{Affine, SplitLayout};
use smlm_io::StackWriter;
use std::io::Write as _;

/// `smlm simulate --split`: a split-view movie (ratiometric colour) of
/// `a`, its bead frames for the registration, truth and camera.
pub fn simulate_split(
    a: &SimSpec,
    layout: SplitLayout,
    cam_spec: &smlm_sim::CameraSpec,
    command: &str,
    events: &mut dyn Events,
) -> Result<Vec<String>> {
    use smlm_sim::{SimCamera, SplitScene, SplitSpec};
    if a.psf != SimPsf::Gaussian || a.layout != SimLayout::Grid {
        bail!("--split simulates the Gaussian PSF on a grid (--psf gaussian, --layout grid)");
    }
    if a.dyes.is_empty() || a.dyes.iter().any(|r| !(0.0..=1.0).contains(r)) {
        bail!("--dyes must be split ratios between 0 and 1, e.g. 0.3,0.7");
    }
    if !(a.channel_scale > 0.5 && a.channel_scale < 2.0 && a.channel_rotation.abs() <= 45.0) {
        bail!("--channel-scale must be in (0.5, 2) and --channel-rotation within ±45°");
    }
    if a.bead_frames == 0 {
        bail!("--bead-frames must be at least 1 (beads.tif is the registration's input)");
    }
    let (w, h) = a.size;
    let view = layout.view(w, h).map_err(anyhow::Error::msg)?;
    let to_ch1 = Affine::similarity(
        a.channel_scale,
        a.channel_rotation.to_radians(),
        [a.channel_shift.0, a.channel_shift.1],
    );
    let bg = a.background.0;
    let spec = SplitSpec {
        view,
        to_ch1,
        pixel_size_nm: a.pixel_size,
        sigma_nm: a.psf_fwhm / 2.354_820_045,
        dyes: a.dyes.clone(),
        photons: a.photons,
        background_e: [bg, bg],
        spacing_px: a.spacing,
        margin_px: a.margin,
        on_probability: a.on_probability,
        seed: a.seed.wrapping_add(1),
    };
    let scene = SplitScene::new(spec).map_err(anyhow::Error::msg)?;
    let sensor = SimCamera::new(cam_spec);
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut raw = vec![0u16; w * h];
    let movie = a.out.join("movie.tif");
    let mut wr = StackWriter::create(&movie, w, h, a.frames)?;
    let mut truth = Vec::new();
    events.begin(a.frames, 0);
    for i in 0..a.frames {
        if smlm_core::cancel::requested() {
            bail!("interrupted");
        }
        scene.render(&sensor, i, &mut raw, &mut truth);
        wr.push_u16(&raw)?;
        events.frames(i + 1, a.frames, 0);
    }
    wr.finish()?;
    events.end();
    let mut bw = StackWriter::create(&a.out.join("beads.tif"), w, h, a.bead_frames)?;
    for i in 0..a.bead_frames {
        scene.render_beads(&sensor, a.bead_photons, i, &mut raw);
        bw.push_u16(&raw)?;
    }
    bw.finish()?;
    // truth.csv: channel-1 positions, photons in both channels, the dye.
    let tpath = a.out.join("truth.csv");
    let mut f = smlm_io::AtomicFile::create(&tpath)?;
    let mut text = String::from("\"frame\",\"x [nm]\",\"y [nm]\",\"photons\",\"dye\"\n");
    for t in &truth {
        text.push_str(&format!(
            "{},{:.3},{:.3},{:.3},{}\n",
            t.frame + 1,
            t.x_nm,
            t.y_nm,
            t.photons,
            t.dye
        ));
    }
    f.write_all(text.as_bytes()).map_err(|e| f.write_err(e))?;
    f.commit()?;
    let mut rec = a.movie_record(command);
    rec.set("split", layout.name())
        .set(
            "dyes",
            a.dyes.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(","),
        )
        .set(
            "channel_transform",
            format!(
                "channel 2 -> 1: scale {}, rotation {} deg, shift {},{} px",
                a.channel_scale, a.channel_rotation, a.channel_shift.0, a.channel_shift.1
            ),
        )
        .set("photons", format!("{}:{}", a.photons.0, a.photons.1))
        .set("background_e_per_px", bg)
        .set("seed", a.seed);
    rec.write(&smlm_io::record::sidecar_path(&movie))?;
    rec.write(&smlm_io::record::sidecar_path(&a.out.join("beads.tif")))?;
    let meta = smlm_io::CameraToml {
        gain: a.gain,
        serial: Some(format!("smlm-sim-{}", a.seed)),
        notes: Some("simulated sCMOS sensor: the maps a long dark series and a perfect flat would give".into()),
        ..smlm_io::CameraToml::default()
    };
    smlm_io::write_camera(&a.out.join("camera"), &sensor.measured(), &meta)?;
    Ok(vec![format!(
        "simulated {} frames of {}×{} px split {} ({} emitters on, dyes {}), {} bead frames; wrote {} (movie.tif, beads.tif, truth.csv, camera/)",
        a.frames,
        w,
        h,
        layout.name(),
        truth.len(),
        a.dyes.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(","),
        a.bead_frames,
        a.out.display()
    )])
}
