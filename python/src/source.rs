//! Movies from Python as frame sources: a numpy array (frames × rows ×
//! cols, any integer or float dtype, any strides) read in place, an
//! iterable of 2-D frames, or a TIFF path.
//!
//! A uint16 array whose frames are C-contiguous lends its frames to the
//! pipeline with no copy ([`FrameSource::map_u16`]); any other layout or
//! dtype is converted one frame at a time into the worker's buffer, so no
//! copy of the whole movie is ever made.

use numpy::{Element, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;
use smlm_core::{FrameError, FrameSource, MappedU16, MemorySource};

/// A sample type numpy arrays may hold.
pub trait Sample: Element + Copy + Send + Sync + 'static {
    fn to_f32(self) -> f32;
    /// The type's largest value (ADU): the saturation level an integer
    /// movie implies; None for floats.
    fn max_adu() -> Option<f32>;
    /// `p` as a uint16 pointer when the type is u16.
    fn as_u16(p: *const Self) -> Option<*const u16> {
        let _ = p;
        None
    }
}

macro_rules! sample {
    ($t:ty, $max:expr) => {
        impl Sample for $t {
            fn to_f32(self) -> f32 {
                self as f32
            }
            fn max_adu() -> Option<f32> {
                $max
            }
        }
    };
}
sample!(u8, Some(u8::MAX as f32));
sample!(i8, Some(i8::MAX as f32));
sample!(i16, Some(i16::MAX as f32));
sample!(u32, Some(u32::MAX as f32));
sample!(i32, Some(i32::MAX as f32));
sample!(u64, Some(u64::MAX as f32));
sample!(i64, Some(i64::MAX as f32));
sample!(f32, None);
sample!(f64, None);
impl Sample for u16 {
    fn to_f32(self) -> f32 {
        self as f32
    }
    fn max_adu() -> Option<f32> {
        Some(u16::MAX as f32)
    }
    fn as_u16(p: *const Self) -> Option<*const u16> {
        Some(p)
    }
}

/// A numpy array's frames, read through its data pointer and strides.
///
/// Safety: the array must outlive the source, its forks and the frames it
/// lends, and not be resized while they exist. [`with_source`] keeps the
/// array borrowed (read-only) for the whole run, and the pipeline drops
/// every fork and lent frame before `localize` returns.
pub struct ArraySource<T: Sample> {
    ptr: *const T,
    /// Frames, rows, columns.
    shape: [usize; 3],
    /// Element strides of frames, rows, columns.
    strides: [isize; 3],
}

impl<T: Sample> Clone for ArraySource<T> {
    fn clone(&self) -> Self {
        ArraySource { ..*self }
    }
}

// SAFETY: the source only reads the array (see the type's docs).
unsafe impl<T: Sample> Send for ArraySource<T> {}

impl<T: Sample> ArraySource<T> {
    /// Element `(f, r, c)`'s pointer.
    fn at(&self, f: usize, r: usize, c: usize) -> *const T {
        let off = f as isize * self.strides[0] + r as isize * self.strides[1] + c as isize * self.strides[2];
        // SAFETY: indices are within the shape, strides are numpy's own.
        unsafe { self.ptr.offset(off) }
    }
    /// Whether frame rows are back to back (C order within a frame).
    fn frame_contiguous(&self) -> bool {
        self.strides[2] == 1 && self.strides[1] == self.shape[2] as isize
    }
    fn check(&self, index: usize, out: usize) -> Result<(), FrameError> {
        if index >= self.shape[0] {
            return Err(FrameError::OutOfRange {
                index,
                len: self.shape[0],
            });
        }
        if out != self.shape[1] * self.shape[2] {
            return Err(FrameError::BufferSize {
                got: out,
                w: self.shape[2],
                h: self.shape[1],
            });
        }
        Ok(())
    }
}

/// A uint16 frame lent from the array.
struct Lent {
    ptr: *const u16,
    len: usize,
}

// SAFETY: read only, and the array outlives the run (see ArraySource).
unsafe impl Send for Lent {}

impl MappedU16 for Lent {
    fn samples(&self) -> &[u16] {
        // SAFETY: `len` contiguous u16 samples of the borrowed array.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }
}

impl<T: Sample> FrameSource for ArraySource<T> {
    fn len(&self) -> usize {
        self.shape[0]
    }
    fn width(&self) -> usize {
        self.shape[2]
    }
    fn height(&self) -> usize {
        self.shape[1]
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        self.check(index, out.len())?;
        let w = self.shape[2];
        for r in 0..self.shape[1] {
            let row = &mut out[r * w..(r + 1) * w];
            for (c, o) in row.iter_mut().enumerate() {
                // SAFETY: in bounds (checked above).
                *o = unsafe { *self.at(index, r, c) }.to_f32();
            }
        }
        Ok(())
    }
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        if T::as_u16(self.ptr).is_none() {
            return Ok(false);
        }
        self.check(index, out.len())?;
        let w = self.shape[2];
        for r in 0..self.shape[1] {
            for c in 0..w {
                // SAFETY: in bounds; T is u16.
                out[r * w + c] = unsafe { *T::as_u16(self.at(index, r, c)).unwrap_or(std::ptr::null()) };
            }
        }
        Ok(true)
    }
    fn map_u16(&mut self, index: usize) -> Result<Option<Box<dyn MappedU16>>, FrameError> {
        let Some(p) = T::as_u16(self.at(0, 0, 0)) else {
            return Ok(None);
        };
        if !self.frame_contiguous() {
            return Ok(None);
        }
        self.check(index, self.shape[1] * self.shape[2])?;
        // SAFETY: frame `index` starts at p + index·stride₀.
        let ptr = unsafe { p.offset(index as isize * self.strides[0]) };
        Ok(Some(Box::new(Lent {
            ptr,
            len: self.shape[1] * self.shape[2],
        })))
    }
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        Some(Box::new(self.clone()))
    }
}

/// Calls `f` with a source over `arr` (any supported dtype, 2-D: one
/// frame, or 3-D) and the saturation level its dtype implies. The array
/// stays borrowed until `f` returns.
pub fn with_array<R>(
    arr: &Bound<'_, PyAny>,
    f: &mut dyn FnMut(&mut dyn FrameSource, Option<f32>, bool) -> PyResult<R>,
) -> PyResult<Option<R>> {
    macro_rules! try_type {
        ($t:ty) => {
            if let Ok(a) = arr.cast::<PyArray3<$t>>() {
                let ro: PyReadonlyArray3<'_, $t> = a
                    .try_readonly()
                    .map_err(|e| crate::errors::value(e.to_string()))?;
                let mut src = array_source(&ro);
                return f(&mut src, <$t>::max_adu(), <$t>::max_adu().is_none()).map(Some);
            }
            if let Ok(a) = arr.cast::<PyArray2<$t>>() {
                let ro = a
                    .try_readonly()
                    .map_err(|e| crate::errors::value(e.to_string()))?;
                let s = ro.strides();
                let shape = ro.shape();
                let es = std::mem::size_of::<$t>() as isize;
                let mut src = ArraySource::<$t> {
                    ptr: ro.as_array().as_ptr(),
                    shape: [1, shape[0], shape[1]],
                    strides: [0, s[0] / es, s[1] / es],
                };
                return f(&mut src, <$t>::max_adu(), <$t>::max_adu().is_none()).map(Some);
            }
        };
    }
    try_type!(u16);
    try_type!(u8);
    try_type!(i16);
    try_type!(i8);
    try_type!(u32);
    try_type!(i32);
    try_type!(u64);
    try_type!(i64);
    try_type!(f32);
    try_type!(f64);
    Ok(None)
}

fn array_source<T: Sample>(ro: &PyReadonlyArray3<'_, T>) -> ArraySource<T> {
    let v = ro.as_array();
    let s = v.strides();
    let sh = v.shape();
    ArraySource {
        ptr: v.as_ptr(),
        shape: [sh[0], sh[1], sh[2]],
        strides: [s[0], s[1], s[2]],
    }
}

/// Gathers an iterable of 2-D frames (anything numpy can turn into a
/// float32 2-D array) into memory.
pub fn gather_frames(obj: &Bound<'_, PyAny>) -> PyResult<MemorySource> {
    let np = obj.py().import("numpy")?;
    let mut frames = Vec::new();
    let (mut w, mut h) = (0usize, 0usize);
    let iter = obj.try_iter().map_err(|_| {
        crate::errors::value(format!(
            "a movie must be a numpy array (frames × rows × columns), an iterable of 2-D frames or a TIFF path, got {}",
            type_name(obj)
        ))
    })?;
    for (i, item) in iter.enumerate() {
        let item = item?;
        let a = np.call_method1("asarray", (item, "float32"))?;
        let a = a
            .cast::<PyArray2<f32>>()
            .map_err(|_| crate::errors::value(format!("frame {i} of the movie is not a 2-D array")))?;
        let ro = a.readonly();
        let v = ro.as_array();
        let (fh, fw) = (v.shape()[0], v.shape()[1]);
        if i == 0 {
            (w, h) = (fw, fh);
        } else if (fw, fh) != (w, h) {
            return Err(crate::errors::value(format!(
                "frame {i} of the movie is {fw}×{fh} px but frame 0 is {w}×{h} px"
            )));
        }
        frames.push(v.iter().copied().collect());
    }
    if frames.is_empty() {
        return Err(crate::errors::value("the movie has no frames"));
    }
    Ok(MemorySource {
        width: w,
        height: h,
        frames,
    })
}

/// A Python object's type name, for messages.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an unknown type".into())
}
