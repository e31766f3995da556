//! A TIFF still being written (`TiffSource::open_growing` and `grow`): at
//! any length the file has, its complete pages are its frames, and later
//! looks see the pages appended since.

use smlm_core::FrameSource;
use smlm_io::{StackWriter, TiffSource};

/// A 16×8 px uint16 stack of `n` frames (frame k's pixel i is 7k + i),
/// written by smlm's writer: it links each directory to the next before
/// writing it and zeroes the last link at the end, as Micro-Manager does.
fn stack(path: &std::path::Path, n: usize) -> Vec<Vec<u16>> {
    let mut w = StackWriter::create(path, 16, 8, n).unwrap();
    w.set_description("a live acquisition").unwrap();
    let frames: Vec<Vec<u16>> = (0..n).map(|k| (0..128).map(|i| (7 * k + i) as u16).collect()).collect();
    for f in &frames {
        w.push_u16(f).unwrap();
    }
    w.finish().unwrap();
    frames
}

#[test]
fn a_growing_file_shows_its_complete_pages_and_then_the_rest() {
    let t = tempfile::tempdir().unwrap();
    let full = t.path().join("full.tif");
    let frames = stack(&full, 6);
    let bytes = std::fs::read(&full).unwrap();
    let mut buf = vec![0u16; 128];
    // Cuts through directories and pixels of every page (one page is about
    // a sixth of the file).
    let page = bytes.len() / 6;
    let cuts = (1..6).map(|k| k * page - 100).chain((1..6).map(|k| k * page + 3));
    let live = t.path().join("live.tif");
    for cut in cuts {
        std::fs::write(&live, &bytes[..cut]).unwrap();
        let mut g = match TiffSource::open_growing(&live) {
            Ok(g) => g,
            // Not even page 0 complete: a clean error, not a panic.
            Err(e) => {
                assert!(cut < page + 200, "cut {cut}: {e}");
                continue;
            }
        };
        let n0 = g.len();
        assert!((1..6).contains(&n0), "cut {cut}: {n0} frames");
        for (k, f) in frames.iter().enumerate().take(n0) {
            assert!(g.read_u16(k, &mut buf).unwrap());
            assert_eq!(&buf, f, "cut {cut}, frame {k}");
        }
        // Nothing new yet: the same frames, not closed.
        let same = g.grow().unwrap();
        assert_eq!((same.frames, same.closed), (n0, false), "cut {cut}");
        // A page later (where the file has one): more frames, still open.
        let mid = cut + page;
        let two_looks = mid + 100 < bytes.len();
        if two_looks {
            std::fs::write(&live, &bytes[..mid]).unwrap();
            let m = g.grow().unwrap();
            assert!(m.frames > n0 && !m.closed, "cut {cut}: {m:?}");
        }
        // The rest is written (and the last link zeroed): every frame, and
        // closed once two looks ended at links ahead of the file (one could
        // be a writer caught between linking and writing a page: --follow
        // then ends by --idle instead of ending early).
        std::fs::write(&live, &bytes).unwrap();
        let all = g.grow().unwrap();
        assert_eq!((all.frames, all.closed), (6, two_looks), "cut {cut}");
        // A fork made now reads the new frames too.
        let mut f = g.fork().unwrap();
        assert_eq!(f.len(), 6);
        assert!(f.read_u16(5, &mut buf).unwrap());
        assert_eq!(buf, frames[5]);
    }
    // A complete file opened this way has all its frames, but whether its
    // writer is done cannot be told from the file alone (--follow waits --idle).
    let mut g = TiffSource::open_growing(&full).unwrap();
    assert_eq!(
        g.grow().unwrap(),
        smlm_io::tiff_source::Growth {
            frames: 6,
            closed: false
        }
    );
}
