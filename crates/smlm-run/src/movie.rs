//! The movie of a run: opened, its pixel size and sensor origin from its
//! metadata or record, one channel and slice of a hyperstack, and a check
//! that it was not offset-subtracted already.

use crate::{Events, RunSpec};
use anyhow::{bail, Result};
use smlm_core::FrameSource;
use smlm_io::TiffSource;
use std::path::Path;

pub fn open_movie(path: &Path) -> Result<TiffSource> {
    let src = TiffSource::open(path)?;
    if src.is_empty() {
        bail!("{} has no frames", path.display());
    }
    Ok(src)
}

/// The pixel size (nm) of localize's movie and where it came from.
pub fn pixel_size(a: &RunSpec, ev: &mut dyn Events) -> Result<(f64, String)> {
    movie_pixel_size(a.pixel_size, &a.movie, "movie", ev)
}

/// The pixel size (nm) of a movie or stack and where it came from:
/// --pixel-size, else the file's own metadata (OME-XML, Micro-Manager,
/// an ImageJ header with a length unit), else its record (MOVIE.yaml, as
/// `smlm simulate` and Picasso write it). A --pixel-size that disagrees
/// with the metadata by more than 1 % is used, with a warning.
pub fn movie_pixel_size(given: Option<f64>, movie: &Path, what: &str, ev: &mut dyn Events) -> Result<(f64, String)> {
    let meta = match smlm_io::read_metadata(movie) {
        Ok(m) => m,
        // The file's own error is the one to report when nothing else gives the size.
        Err(e) if given.is_none() => return Err(e.into()),
        Err(_) => smlm_io::MovieMetadata::default(),
    };
    let from_meta = meta.pixel_size_nm.map(|p| {
        (
            p,
            format!("the {what}'s {}", meta.pixel_size_from.unwrap_or("metadata")),
        )
    });
    if let Some((p, from)) = &from_meta {
        if let Some(py) = meta.pixel_size_y_nm.filter(|py| (py - p).abs() > 0.01 * p) {
            ev.warning(&format!(
                "{from} gives {p:.2} × {py:.2} nm pixels; smlm assumes square pixels and uses {}",
                given.map_or(format!("{p:.2} nm"), |g| format!("--pixel-size {g} nm"))
            ));
        }
    }
    match (given, from_meta) {
        (Some(g), Some((p, from))) => {
            if (g - p).abs() > 0.01 * p {
                ev.warning(&format!(
                    "--pixel-size {g} nm differs from the {p:.2} nm of {from} (in {}) by {:.1} %: using --pixel-size",
                    movie.display(),
                    100.0 * (g - p).abs() / p
                ));
            }
            return Ok((g, "--pixel-size".into()));
        }
        (Some(g), None) => return Ok((g, "--pixel-size".into())),
        (None, Some(found)) => return Ok(found),
        (None, None) => {}
    }
    let rec = smlm_io::record::sidecar_path(movie);
    if rec.exists() {
        if let Some(p) = smlm_io::record::read_pixel_size(&rec)? {
            return Ok((p, format!("the {what}'s record")));
        }
        bail!(
            "--pixel-size (nm) is required: {} has no pixel size in its metadata (OME-XML, Micro-Manager, ImageJ) and {} has no Pixelsize",
            movie.display(),
            rec.display()
        )
    }
    bail!(
        "--pixel-size (nm) is required: {} has no pixel size in its metadata (OME-XML, Micro-Manager, ImageJ) and there is no {} (the {what}'s record) to take it from",
        movie.display(),
        rec.display()
    )
}

/// A ROI origin (column, row; px) from a file's metadata, and which metadata.
pub type FileOrigin = ((usize, usize), &'static str);

/// The camera ROI origin a movie's metadata give, if any (errors reading
/// them are reported when the movie is opened).
pub fn file_origin(movie: &Path) -> Option<FileOrigin> {
    let m = smlm_io::read_metadata(movie).ok()?;
    Some((m.roi_origin_px?, m.roi_origin_from.unwrap_or("metadata")))
}

/// One channel / slice of an ImageJ hyperstack, or the movie as it is.
pub fn select_pages(src: TiffSource, a: &RunSpec) -> Result<Box<dyn FrameSource>> {
    let Some(hs) = src.hyperstack() else {
        if a.channel.is_some_and(|c| c != 1) || a.slice.is_some_and(|z| z != 1) {
            bail!(
                "--channel/--slice given, but {} is not an ImageJ hyperstack with several channels or slices",
                a.movie.display()
            );
        }
        return Ok(Box::new(src));
    };
    let pick = |what: &str, opt: &str, n: usize, given: Option<usize>| -> Result<usize> {
        match given {
            None if n > 1 => bail!(
                "{} is an ImageJ hyperstack with {n} {what}s ({} channels × {} slices × {} frames, interleaved): choose one with {opt} N (1 to {n})",
                a.movie.display(),
                hs.channels,
                hs.slices,
                hs.frames
            ),
            None => Ok(0),
            Some(k) if k >= 1 && k <= n => Ok(k - 1),
            Some(k) => bail!("{opt} must be 1 to {n} for {}, got {k}", a.movie.display()),
        }
    };
    let c = pick("channel", "--channel", hs.channels, a.channel)?;
    let z = pick("slice", "--slice", hs.slices, a.slice)?;
    let per_frame = hs.channels.saturating_mul(hs.slices);
    if per_frame.checked_mul(hs.frames) != Some(src.len()) {
        bail!(
            "{} announces {} channels × {} slices × {} frames but has {} pages",
            a.movie.display(),
            hs.channels,
            hs.slices,
            hs.frames,
            src.len()
        );
    }
    Ok(Box::new(smlm_core::Strided::new(
        Box::new(src),
        z * hs.channels + c,
        per_frame,
    )))
}

/// Warns when a movie lies far below the camera offset: it was probably
/// offset-subtracted already (and would be corrected twice).
pub fn check_offset_level(
    src: &mut dyn FrameSource,
    roi: &smlm_core::CameraRoi,
    movie: &Path,
    ev: &mut dyn Events,
) -> Result<()> {
    let mut f = vec![0.0f32; src.width() * src.height()];
    src.read(0, &mut f)?;
    let mut diff: Vec<f32> = f
        .iter()
        .zip(&roi.offset_adu)
        .filter(|(v, _)| v.is_finite())
        .map(|(v, o)| v - o)
        .collect();
    if diff.is_empty() {
        return Ok(());
    }
    let k = diff.len() / 2;
    let med = *diff.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1;
    // Read noise in ADU (median variance over the gain²), and a floor of 5 ADU.
    let g = roi.scale_e_per_adu.get(k).copied().unwrap_or(1.0).max(1e-6);
    let rn_adu = roi.median_var_e2.max(0.0).sqrt() / g;
    if med < -(5.0 * rn_adu).max(5.0) {
        ev.warning(&format!(
            "the first frame of {} lies {:.1} ADU below the camera offset (median): was it offset-subtracted already? smlm subtracts the offset map itself (eq. 3)",
            movie.display(),
            -med
        ));
    }
    Ok(())
}
