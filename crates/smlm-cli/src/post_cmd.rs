//! The commands on tables: `render`, `drift`, `merge`, `frc`, `filter`.

use crate::args::*;
use crate::terminal::outln;
use anyhow::{bail, Context, Result};
use smlm_io::{PicassoMeta, TableColumns, TableFormat, TableWriter};
use smlm_run::config::threads;
use smlm_run::outputs::{check_table_output, create_parent, same_file};
use std::path::Path;

pub fn render(a: RenderArgs) -> Result<()> {
    use smlm_post::render::colour::{has_z, write_png_z, z_range};
    use smlm_post::render::{render, render_z, write_png, write_tiff, Contrast, Method, RenderSpec};
    let ext = a.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let png = match ext.as_deref() {
        Some("png") => true,
        Some("tif" | "tiff") => false,
        _ => bail!("--out {} must end in .tif, .tiff or .png", a.out.display()),
    };
    let locs = smlm_io::read_table(&a.locs)?;
    let by_z = png
        && match a.colour_by {
            ColourByArg::Density => false,
            ColourByArg::Auto => has_z(&locs),
            ColourByArg::Z => {
                if !has_z(&locs) {
                    bail!(
                        "--colour-by z: {} has no z values (a 2-D table); use --colour-by density",
                        a.locs.display()
                    );
                }
                true
            }
        };
    create_parent(&a.out)?;
    let t0 = std::time::Instant::now();
    let spec = RenderSpec {
        pixel_nm: a.pixel_size,
        region_nm: a.region,
        method: match a.method {
            RenderMethodArg::Histogram => Method::Histogram,
            RenderMethodArg::Gaussian => Method::Gaussian { sigma_nm: a.sigma },
            RenderMethodArg::Triangulation => Method::Triangulation {
                sigma_nm: a.sigma,
                copies: a.jitter,
                seed: a.seed,
            },
        },
        threads: threads(a.threads)?,
    };
    let (img, z_mean) = if by_z {
        let (img, z) = render_z(&locs, &spec)?;
        (img, Some(z))
    } else {
        (render(&locs, &spec)?, None)
    };
    let secs = t0.elapsed().as_secs_f64();
    let inside: f64 = img.data.iter().map(|&v| v as f64).sum();
    let c = Contrast {
        low_percentile: a.contrast.0,
        high_percentile: a.contrast.1,
    };
    let extra = match (png, &z_mean) {
        (true, Some(z)) => {
            let range = match a.z_range {
                Some(r) => r,
                None => z_range(&locs, &img).context(
                    "--colour-by z: no localization with a z value inside the image; use --colour-by density",
                )?,
            };
            let pic = write_png_z(&a.out, &img, z, &c, range)?;
            format!(
                " (scale bar {} nm; colour by z from {:.0} to {:.0} nm)",
                pic.scale_bar_nm, range.0, range.1
            )
        }
        (true, None) => format!(" (scale bar {} nm)", write_png(&a.out, &img, &c)?),
        (false, _) => {
            write_tiff(&a.out, &img)?;
            String::new()
        }
    };
    outln!(
        "rendered {} localizations ({:.0} inside the image) as {}×{} px of {} nm in {secs:.2} s; wrote {}{extra}",
        locs.len(),
        inside,
        img.width,
        img.height,
        img.pixel_nm,
        a.out.display(),
    );
    Ok(())
}

/// A table read for a table-to-table command, with what an HDF5 output
/// needs to know (the pixel size, image size and frames).
struct InputTable {
    locs: Vec<smlm_core::Localization>,
    meta: Option<PicassoMeta>,
}

/// Reads the input table (CSV, Picasso HDF5 or Parquet) of `filter`, `drift`,
/// `merge`; refuses an output that would replace the input or, for an HDF5
/// output, the input's .yaml.
fn read_input_table(input: &Path, out: &Path) -> Result<InputTable> {
    check_table_output(out, input)?;
    if TableFormat::of(out) == TableFormat::PicassoHdf5 {
        let (side_in, side_out) = (smlm_io::record::sidecar_path(input), smlm_io::record::sidecar_path(out));
        if side_out == side_in || same_file(&side_out, &side_in) || same_file(&side_out, input) {
            bail!(
                "--out {}: its Picasso metadata file {} would replace the input's; choose another name",
                out.display(),
                side_out.display()
            );
        }
    }
    let (locs, meta) = smlm_io::read_table_meta(input)?;
    Ok(InputTable { locs, meta })
}

/// The metadata of an HDF5 output table made from `input` (None for CSV;
/// for Parquet the input's own, if any):
/// --pixel-size, else the input's (an HDF5 table's .yaml, a CSV table's run
/// record), enlarged to hold every output row.
fn output_meta(
    out: &Path,
    input: &Path,
    t: &InputTable,
    pixel_size: Option<f64>,
    rows: &[smlm_core::Localization],
) -> Result<Option<PicassoMeta>> {
    match TableFormat::of(out) {
        TableFormat::PicassoHdf5 => {}
        // A Parquet table keeps what the input knew (in its schema metadata).
        TableFormat::Parquet => return Ok(t.meta.map(|m| m.covering(rows))),
        TableFormat::Csv => return Ok(None),
    }
    let record = smlm_io::record::sidecar_path(input);
    let known = match t.meta {
        Some(m) => Some(m),
        None => smlm_io::read_sidecar(&record)?,
    };
    let meta = match (pixel_size, known) {
        (Some(p), _) if !(p.is_finite() && p > 0.0) => bail!("--pixel-size must be a positive number of nm, got {p}"),
        (Some(p), Some(k)) => PicassoMeta { pixel_size_nm: p, ..k },
        (Some(p), None) => PicassoMeta::from_extent(rows, p),
        (None, Some(k)) => k,
        (None, None) => bail!(
            "--out {} is a Picasso HDF5 table (x, y in camera pixels): give the camera pixel size with --pixel-size NM ({} has no Pixelsize{})",
            out.display(),
            input.display(),
            if record.exists() { format!(", nor has {}", record.display()) } else { String::new() }
        ),
    };
    Ok(Some(meta.covering(rows)))
}

pub fn drift(a: DriftArgs) -> Result<()> {
    use smlm_post::drift::{estimate, write_trace, DriftSpec};
    let input = read_input_table(&a.locs, &a.out)?;
    let locs = &input.locs;
    let t0 = std::time::Instant::now();
    let stem = a.out.with_extension("");
    let beside = |ext: &str| std::path::PathBuf::from(format!("{}.{ext}", stem.display()));
    let (d, fid) = if a.fiducials {
        use smlm_post::fiducial::{estimate_fiducials, FiducialSpec};
        let r = estimate_fiducials(
            locs,
            &FiducialSpec {
                min_presence: a.min_presence,
                link_radius_nm: a.link_radius,
                smooth_frames: a.smooth,
                max_gap: a.max_gap,
            },
        )?;
        (r.drift.clone(), Some(r))
    } else {
        let d = estimate(
            locs,
            &DriftSpec {
                segments: a.segments,
                bin_nm: a.bin,
                max_drift_nm: a.max_drift,
                threads: threads(a.threads)?,
            },
        )?;
        (d, None)
    };
    let secs = t0.elapsed().as_secs_f64();
    create_parent(&a.out)?;
    let mut fixed = d.apply(locs);
    if let (Some(r), true) = (&fid, a.remove_fiducials) {
        let mut drop = vec![false; fixed.len()];
        for &i in &r.fiducial_rows {
            drop[i] = true;
        }
        let mut k = 0;
        fixed.retain(|_| {
            k += 1;
            !drop[k - 1]
        });
    }
    let meta = output_meta(&a.out, &a.locs, &input, a.pixel_size, &fixed)?;
    smlm_io::write_table(&a.out, &fixed, meta)?;
    let (csv, png) = (beside("drift.csv"), beside("drift.png"));
    write_trace(&csv, &png, &d)?;
    let (mut mx, mut my) = (0.0f64, 0.0f64);
    for &(dx, dy) in &d.per_frame {
        (mx, my) = (mx.max(dx.abs()), my.max(dy.abs()));
    }
    match &fid {
        None => outln!(
            "drift over {} frames: up to {mx:.1} nm in x, {my:.1} nm in y; {} segments, {} of {} pairs used, residual {:.2} nm rms; {secs:.2} s",
            d.per_frame.len(),
            d.segments.len(),
            d.pairs_used,
            d.pairs,
            d.residual_rms_nm
        ),
        Some(r) => {
            let list = beside("fiducials.csv");
            write_fiducials(&list, r)?;
            outln!(
                "drift over {} frames from {} of {} fiducials (link radius {:.0} nm, {}-frame window): up to {mx:.1} nm in x, {my:.1} nm in y; their scatter about it {:.2} nm rms; {secs:.2} s",
                d.per_frame.len(),
                d.pairs_used,
                d.pairs,
                r.link_radius_nm,
                a.smooth,
                d.residual_rms_nm
            );
            for (k, f) in r.fiducials.iter().enumerate() {
                outln!(
                    "  fiducial {} at ({:.0}, {:.0}) nm: in {:.1} % of the frames, precision {:.2} nm, departs from the median fiducial by {:.2} nm rms{}",
                    k + 1,
                    f.x_nm,
                    f.y_nm,
                    100.0 * f.presence,
                    f.precision_nm,
                    f.departure_nm,
                    if f.used { "" } else { ": rejected" }
                );
            }
            if a.remove_fiducials {
                outln!("left out the {} localizations of the used fiducials", r.fiducial_rows.len());
            }
            outln!("wrote {}", list.display());
        }
    }
    outln!("wrote {}, {} and {}", a.out.display(), csv.display(), png.display());
    Ok(())
}

/// The fiducials of a drift estimate as CSV: id, mean x, y (nm), frames,
/// presence, precision (nm), departure from the median fiducial (nm), used.
fn write_fiducials(path: &Path, r: &smlm_post::fiducial::FiducialDrift) -> Result<()> {
    use std::io::Write;
    let mut text = String::from(
        "\"id\",\"x [nm]\",\"y [nm]\",\"frames\",\"presence\",\"precision [nm]\",\"departure [nm]\",\"used\"\n",
    );
    for (k, f) in r.fiducials.iter().enumerate() {
        text += &format!(
            "{},{:.2},{:.2},{},{:.4},{:.3},{:.3},{}\n",
            k + 1,
            f.x_nm,
            f.y_nm,
            f.frames,
            f.presence,
            f.precision_nm,
            f.departure_nm,
            u8::from(f.used)
        );
    }
    let mut out = smlm_io::AtomicFile::create(path)?;
    out.writer().write_all(text.as_bytes()).map_err(|e| out.write_err(e))?;
    out.commit()?;
    Ok(())
}

pub fn merge(a: MergeArgs) -> Result<()> {
    use smlm_post::merge::{merge, MergeSpec};
    let input = read_input_table(&a.locs, &a.out)?;
    let locs = &input.locs;
    let t0 = std::time::Instant::now();
    let spec = MergeSpec {
        radius_nm: a.radius,
        sigmas: a.sigmas,
        gap_frames: a.gap,
    };
    let (events, s) = merge(locs, &spec)?;
    let secs = t0.elapsed().as_secs_f64();
    create_parent(&a.out)?;
    let rows: Vec<_> = events.iter().map(|e| e.loc).collect();
    let meta = output_meta(&a.out, &a.locs, &input, a.pixel_size, &rows)?;
    let cols = TableColumns {
        three_d: locs.iter().any(|l| l.z_nm.is_finite()),
        group_size: false,
        merged: true,
    };
    let mut w = TableWriter::create(&a.out, cols, meta)?;
    for e in &events {
        w.push_merged(&e.loc, e.detections, e.last_frame)?;
    }
    smlm_core::LocSink::finish(&mut w)?;
    let radius = match a.radius {
        Some(r) => format!("radius {r} nm"),
        None => format!(
            "radius {} × the combined uncertainty, at most {:.1} nm",
            a.sigmas, s.radius_cap_nm
        ),
    };
    outln!(
        "merged {} localizations into {} events ({} of more than one frame; {} untrusted rows passed through unlinked); {radius}, gaps up to {} frames; {secs:.2} s",
        s.rows,
        s.events,
        s.linked_events,
        s.untrusted,
        a.gap
    );
    outln!("wrote {}", a.out.display());
    Ok(())
}

pub fn frc(a: FrcArgs) -> Result<()> {
    use smlm_post::frc::{frc, write_curve, FrcSpec, Split};
    let locs = smlm_io::read_table(&a.locs)?;
    let spec = FrcSpec {
        pixel_nm: a.pixel_size,
        split: a.block_frames.map_or(Split::Random, Split::FrameBlocks),
        repeats: a.repeats,
        seed: a.seed,
    };
    let t0 = std::time::Instant::now();
    let r = frc(&locs, &spec)?;
    let (m, sd) = r.resolution_nm();
    let how = match spec.split {
        Split::Random => format!("{} random splits", spec.repeats.max(1)),
        Split::FrameBlocks(n) => format!("blocks of {n} frames"),
    };
    if m.is_finite() {
        outln!(
            "FRC resolution {m:.1} ± {sd:.1} nm ({how}, {} localizations, {} nm pixels; {:.1} s)",
            locs.len(),
            a.pixel_size,
            t0.elapsed().as_secs_f64()
        );
    } else {
        outln!("the FRC never fell below 1/7: the resolution is finer than 2 pixels of {} nm, or the halves do not correlate ({how})", a.pixel_size);
    }
    if let Some(out) = &a.out {
        create_parent(out)?;
        let png = out.with_extension("png");
        write_curve(out, &png, &r)?;
        outln!("wrote {} and {}", out.display(), png.display());
    }
    Ok(())
}

pub fn filter(a: FilterArgs) -> Result<()> {
    let expr = smlm_post::filter::parse(&a.expr)?;
    let input = read_input_table(&a.locs, &a.out)?;
    let locs = &input.locs;
    let (kept, removed) = smlm_post::filter::apply(locs, &expr);
    create_parent(&a.out)?;
    let meta = output_meta(&a.out, &a.locs, &input, a.pixel_size, &kept)?;
    smlm_io::write_table(&a.out, &kept, meta)?;
    let conds = expr.conjuncts();
    if conds.len() > 1 {
        for (k, n) in removed.iter().enumerate() {
            outln!("  condition {}: removed {n}", k + 1);
        }
    }
    outln!(
        "kept {} of {} rows ({} removed); wrote {}",
        kept.len(),
        locs.len(),
        locs.len() - kept.len(),
        a.out.display()
    );
    Ok(())
}
