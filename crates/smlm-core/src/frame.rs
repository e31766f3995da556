//! Frame sources: anything that yields camera frames in ADU, one at a time.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum FrameError {
    #[error("frame {index} is out of range (the movie has {len} frames)")]
    OutOfRange { index: usize, len: usize },
    #[error("buffer of {got} values given for a {w}×{h} frame")]
    BufferSize { got: usize, w: usize, h: usize },
    #[error("{0}")]
    Read(String),
}

/// A movie: `len()` frames of `width()`×`height()` px, read into a caller's
/// buffer (row-major, ADU as f32), so that memory does not grow with the movie.
pub trait FrameSource: Send {
    fn len(&self) -> usize;
    fn width(&self) -> usize;
    fn height(&self) -> usize;
    /// Reads frame `index` (0-based) into `out` (`width()*height()` values, ADU).
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError>;
    /// Reads frame `index` as the camera's own 16-bit counts (ADU) when the
    /// movie stores them so, and returns true; returns false, leaving `out`
    /// alone, for any other sample type (then use [`read`](Self::read)).
    /// Spares a reader of uint16 movies a float copy of every frame.
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        let _ = (index, out);
        Ok(false)
    }
    /// Frame `index` as the camera's 16-bit counts (ADU) in the source's own
    /// memory (a memory-mapped file), with no copy, when the movie stores
    /// it so (uint16, host byte order, one contiguous run); None otherwise
    /// (then use [`read_u16`](Self::read_u16) or [`read`](Self::read)).
    /// The frame stays valid after the source is borrowed again.
    fn map_u16(&mut self, index: usize) -> Result<Option<Box<dyn MappedU16>>, FrameError> {
        let _ = index;
        Ok(None)
    }
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// A second, independent reader of the same frames (e.g. with its own
    /// decoder), so that another thread can read frames while this one
    /// does; None if the source cannot provide one (then threads share it).
    /// A decoder of compressed frames is stateful: without forks, threads
    /// would decode one frame at a time.
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        None
    }
}

/// A boxed source is a source (a movie chosen at run time, e.g. one channel
/// of a hyperstack or the file itself).
impl<T: FrameSource + ?Sized> FrameSource for Box<T> {
    fn len(&self) -> usize {
        (**self).len()
    }
    fn width(&self) -> usize {
        (**self).width()
    }
    fn height(&self) -> usize {
        (**self).height()
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        (**self).read(index, out)
    }
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        (**self).read_u16(index, out)
    }
    fn map_u16(&mut self, index: usize) -> Result<Option<Box<dyn MappedU16>>, FrameError> {
        (**self).map_u16(index)
    }
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        (**self).fork()
    }
}

/// A borrowed source is a source (a `&mut dyn FrameSource` handed to a
/// generic stage).
impl<T: FrameSource + ?Sized> FrameSource for &mut T {
    fn len(&self) -> usize {
        (**self).len()
    }
    fn width(&self) -> usize {
        (**self).width()
    }
    fn height(&self) -> usize {
        (**self).height()
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        (**self).read(index, out)
    }
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        (**self).read_u16(index, out)
    }
    fn map_u16(&mut self, index: usize) -> Result<Option<Box<dyn MappedU16>>, FrameError> {
        (**self).map_u16(index)
    }
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        (**self).fork()
    }
}

/// A uint16 frame held in a source's memory (see [`FrameSource::map_u16`]).
pub trait MappedU16: Send {
    /// The frame's samples (ADU), row-major.
    fn samples(&self) -> &[u16];
}

/// Every `step`-th frame of another source from frame `first` (0-based):
/// one channel or z slice of an interleaved hyperstack.
pub struct Strided {
    inner: Box<dyn FrameSource>,
    first: usize,
    step: usize,
    len: usize,
}

impl Strided {
    /// Frames `first`, `first + step`, … of `inner` (step ≥ 1).
    pub fn new(inner: Box<dyn FrameSource>, first: usize, step: usize) -> Strided {
        let step = step.max(1);
        let len = inner.len().saturating_sub(first).div_ceil(step);
        Strided {
            inner,
            first,
            step,
            len,
        }
    }

    fn page(&self, index: usize) -> Result<usize, FrameError> {
        if index >= self.len {
            return Err(FrameError::OutOfRange { index, len: self.len });
        }
        Ok(self.first + index * self.step)
    }
}

impl FrameSource for Strided {
    fn len(&self) -> usize {
        self.len
    }
    fn width(&self) -> usize {
        self.inner.width()
    }
    fn height(&self) -> usize {
        self.inner.height()
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        let p = self.page(index)?;
        self.inner.read(p, out)
    }
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        let p = self.page(index)?;
        self.inner.read_u16(p, out)
    }
    fn map_u16(&mut self, index: usize) -> Result<Option<Box<dyn MappedU16>>, FrameError> {
        let p = self.page(index)?;
        self.inner.map_u16(p)
    }
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        let inner = self.inner.fork()?;
        Some(Box::new(Strided {
            inner,
            first: self.first,
            step: self.step,
            len: self.len,
        }))
    }
}

/// Frames held in memory (tests, simulations, bindings).
#[derive(Debug, Clone)]
pub struct MemorySource {
    pub width: usize,
    pub height: usize,
    pub frames: Vec<Vec<f32>>,
}

impl FrameSource for MemorySource {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        let f = self.frames.get(index).ok_or(FrameError::OutOfRange {
            index,
            len: self.frames.len(),
        })?;
        if out.len() != f.len() {
            return Err(FrameError::BufferSize {
                got: out.len(),
                w: self.width,
                h: self.height,
            });
        }
        out.copy_from_slice(f);
        Ok(())
    }
}

/// The (2·half + 1)² pixel window centred on pixel (col, row), clipped to a
/// w×h frame: (c0, r0, c1, r1) with c1, r1 exclusive (px). A fit's ROI.
pub fn clipped_window(col: usize, row: usize, half: usize, w: usize, h: usize) -> (usize, usize, usize, usize) {
    (
        col.saturating_sub(half),
        row.saturating_sub(half),
        (col + half + 1).min(w),
        (row + half + 1).min(h),
    )
}

#[cfg(test)]
mod strided_tests {
    use super::*;

    #[test]
    fn strided_reads_every_step_th_frame() {
        let frames = (0..7).map(|i| vec![i as f32; 4]).collect();
        let src = MemorySource {
            width: 2,
            height: 2,
            frames,
        };
        let mut s = Strided::new(Box::new(src), 1, 3);
        assert_eq!(s.len(), 2); // frames 1 and 4 (7 would be past the end)
        let mut buf = [0.0f32; 4];
        s.read(1, &mut buf).unwrap();
        assert_eq!(buf, [4.0; 4]);
        assert!(matches!(
            s.read(2, &mut buf),
            Err(FrameError::OutOfRange { index: 2, len: 2 })
        ));
    }
}

#[cfg(test)]
mod window_tests {
    #[test]
    fn clipped_window_stays_inside_the_frame() {
        assert_eq!(super::clipped_window(10, 10, 5, 64, 32), (5, 5, 16, 16));
        assert_eq!(super::clipped_window(1, 30, 5, 64, 32), (0, 25, 7, 32));
        assert_eq!(super::clipped_window(0, 0, 0, 1, 1), (0, 0, 1, 1));
    }
}
