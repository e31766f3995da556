//! Which frames the PSF width and the σ of edge fits are measured on
//! (the same for a movie and a live run of it), and the edge fits' σ.

use crate::config::LocalizeConfig;
use crate::error::PipelineError;
use crate::frame_worker::FrameWorker;
use smlm_core::{CameraRoi, FrameSource, LocStatus};

/// At most this many frames are read to measure the PSF's width ([`edge_sigma_px`]):
/// [`edge_sigma_frames`] says which,
pub const EDGE_SIGMA_FRAMES: usize = 64;

/// every this many frames from the start of the movie, so that the frames
/// read are among the first [`EDGE_SIGMA_SPAN`] of any movie that long: a run
/// on a growing file ([`EDGE_SIGMA_SPAN`] frames in) reads the same frames,
/// and so measures the same σ, as a run on the finished file,
pub const EDGE_SIGMA_STRIDE: usize = 4;

/// (that many frames; a shorter movie has its frames spread over it).
pub const EDGE_SIGMA_SPAN: usize = EDGE_SIGMA_FRAMES * EDGE_SIGMA_STRIDE;

/// until this many full-ROI fits are in: their median σ then scatters by
/// ~0.2 % (a σ 1 % off biases a fit 0.6 px from a corner by ~1 nm);
pub(crate) const EDGE_SIGMA_ENOUGH: usize = 200;

/// fewer than this many, and edge fits keep σ free.
pub(crate) const EDGE_SIGMA_FITS: usize = 20;

/// The frames, in the order read, that the PSF's width for edge fits is
/// measured on in a movie of `n` frames: every [`EDGE_SIGMA_STRIDE`]th of
/// the first [`EDGE_SIGMA_SPAN`], or spread over a shorter movie.
pub fn edge_sigma_frames(n: usize) -> impl Iterator<Item = usize> {
    let m = n.min(EDGE_SIGMA_SPAN);
    let k = EDGE_SIGMA_FRAMES.min(m);
    (0..k).map(move |j| j * m / k)
}

/// The PSF's width (px) as the median σ of trusted fits of full ROIs in
/// the frames of [`edge_sigma_frames`] (see the constants above); None if
/// there are too few. Deterministic: every worker then fits the edges alike.
pub fn edge_sigma_px<S: FrameSource + ?Sized>(
    source: &mut S,
    cam: &CameraRoi,
    cfg: &LocalizeConfig,
) -> Result<Option<f64>, PipelineError> {
    let (w, h, n) = (source.width(), source.height(), source.len());
    if n == 0 {
        return Ok(None);
    }
    // (Single-emitter fits: a joint fit's σ is fixed, not measured.)
    let one = LocalizeConfig {
        multi: None,
        ..cfg.clone()
    };
    let mut worker = FrameWorker::new(cam, one);
    let (mut buf, mut locs) = (vec![0.0f32; w * h], Vec::new());
    let (p, half) = (cfg.pixel_size_nm, cfg.roi_half_size as f64);
    let inside = |v: f64, size: usize| v >= half + 1.0 && v <= size as f64 - half - 1.0;
    let mut s: Vec<f64> = Vec::new();
    for i in edge_sigma_frames(n) {
        if s.len() >= EDGE_SIGMA_ENOUGH {
            break;
        }
        source
            .read(i, &mut buf)
            .map_err(|err| PipelineError::Frame { index: i, err })?;
        locs.clear();
        worker.process(i, &buf, &mut locs);
        s.extend(
            locs.iter()
                .filter(|l| l.status == LocStatus::Ok && inside(l.x_nm / p, w) && inside(l.y_nm / p, h))
                .map(|l| l.sigma_nm / p),
        );
    }
    if s.len() < EDGE_SIGMA_FITS {
        return Ok(None);
    }
    let m = s.len() / 2;
    Ok(Some(*s.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_sigma_frames_are_the_same_for_a_movie_and_its_longer_self() {
        // A run on a growing file, EDGE_SIGMA_SPAN frames in, reads the
        // frames a run on the finished file reads, however long it becomes.
        let first: Vec<usize> = edge_sigma_frames(EDGE_SIGMA_SPAN).collect();
        assert_eq!(first.len(), EDGE_SIGMA_FRAMES);
        assert!(first.windows(2).all(|w| w[1] - w[0] == EDGE_SIGMA_STRIDE));
        for n in [EDGE_SIGMA_SPAN + 1, 1000, 100_000] {
            assert_eq!(edge_sigma_frames(n).collect::<Vec<_>>(), first);
        }
        // A shorter movie: distinct frames spread over all of it.
        for n in [1, 7, 64, 65, 200, EDGE_SIGMA_SPAN - 1] {
            let f: Vec<usize> = edge_sigma_frames(n).collect();
            assert_eq!(f.len(), EDGE_SIGMA_FRAMES.min(n));
            assert!(f.windows(2).all(|w| w[1] > w[0]) && *f.last().unwrap() < n);
            assert!(*f.last().unwrap() >= n - n.div_ceil(EDGE_SIGMA_FRAMES));
        }
        assert_eq!(edge_sigma_frames(0).count(), 0);
    }
}
