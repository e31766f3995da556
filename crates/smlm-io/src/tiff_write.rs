//! Writing TIFF stacks and float32 maps, atomically.
//!
//! The files are little-endian, uncompressed, one strip per page, and laid
//! out as `header, IFD 0, frame 0, IFD 1, frame 1, …`, so that they are read
//! back through the memory-mapped path of [`TiffSource`]. The writer is
//! hand-rolled (about a dozen tags) so that it can stream into an
//! [`AtomicFile`] and finish with one seek.

use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use smlm_core::FrameSource;

use crate::tiff_source::MAX_FRAME_PIXELS;
use crate::{AtomicFile, IoError, TiffSource};

/// Above this many pixel bytes a stack is written as BigTIFF (classic TIFF
/// offsets are 32-bit; a margin is kept for the directories).
const BIGTIFF_ABOVE_BYTES: u64 = 3_900_000_000;

/// Sample type of the pages being written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    U8,
    U16,
    F32,
}

impl Kind {
    fn bytes(self) -> u64 {
        match self {
            Kind::U8 => 1,
            Kind::U16 => 2,
            Kind::F32 => 4,
        }
    }
    /// TIFF SampleFormat: 1 unsigned integer, 3 IEEE float.
    fn sample_format(self) -> u64 {
        match self {
            Kind::U8 | Kind::U16 => 1,
            Kind::F32 => 3,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Kind::U8 => "uint8",
            Kind::U16 => "uint16",
            Kind::F32 => "float32",
        }
    }
}

/// TIFF field types used here.
const ASCII: u16 = 2;
const SHORT: u16 = 3;
const LONG: u16 = 4;
const LONG8: u16 = 16;

/// Number of entries in each IFD written.
const ENTRIES: u64 = 11;

/// Layout fixed by the first pushed frame.
#[derive(Debug, Clone, Copy)]
struct Layout {
    kind: Kind,
    big: bool,
}

impl Layout {
    fn header_len(self) -> u64 {
        if self.big {
            16
        } else {
            8
        }
    }
    /// Bytes of an IFD of `entries` entries.
    fn ifd_len(self, entries: u64) -> u64 {
        if self.big {
            8 + entries * 20 + 8
        } else {
            2 + entries * 12 + 4
        }
    }
    /// Offset of the next-IFD field from the start of an IFD.
    fn next_field(self, entries: u64) -> u64 {
        self.ifd_len(entries) - if self.big { 8 } else { 4 }
    }
}

/// Streams frames into a multi-page TIFF (uint16 by default, or float32),
/// BigTIFF when the expected size needs it. The file appears at its path
/// only when [`StackWriter::finish`] succeeds.
#[derive(Debug)]
pub struct StackWriter {
    out: AtomicFile,
    path: PathBuf,
    width: usize,
    height: usize,
    expected_frames: usize,
    layout: Option<Layout>,
    frames: usize,
    /// Offset of the next IFD to write.
    pos: u64,
    /// Offset of the last written IFD's next-IFD field (zeroed at finish).
    last_next_field: u64,
    /// Reused pixel and directory bytes.
    pixels: Vec<u8>,
    ifd: Vec<u8>,
    /// ASCII tags of page 0 (ImageDescription, …), sorted by tag.
    page0_ascii: Vec<(u16, Vec<u8>)>,
}

impl StackWriter {
    /// Starts a stack of `width`×`height` px frames. `expected_frames` only
    /// decides between classic TIFF and BigTIFF (width·height·bytes·frames
    /// above ~3.9 GB gives BigTIFF); pushing more frames than that into a
    /// classic file fails once it reaches 4 GiB.
    pub fn create(path: &Path, width: usize, height: usize, expected_frames: usize) -> Result<Self, IoError> {
        let px = (width as u64).saturating_mul(height as u64);
        if width == 0 || height == 0 || px > MAX_FRAME_PIXELS || width > u32::MAX as usize || height > u32::MAX as usize
        {
            return Err(IoError::BadInput {
                path: path.to_path_buf(),
                detail: format!("frames of {width}×{height} px (need 1 to 2^28 px)"),
            });
        }
        let out = AtomicFile::create(path)?;
        Ok(StackWriter {
            out,
            path: path.to_path_buf(),
            width,
            height,
            expected_frames,
            layout: None,
            frames: 0,
            pos: 0,
            last_next_field: 0,
            pixels: Vec::new(),
            ifd: Vec::new(),
            page0_ascii: Vec::new(),
        })
    }

    /// Gives page 0 an ImageDescription (tag 270): an ImageJ header or
    /// OME-XML, which readers take the pixel size and more from. Only
    /// before the first frame is pushed.
    pub fn set_description(&mut self, text: &str) -> Result<(), IoError> {
        self.set_ascii_tag(270, text)
    }

    /// Gives page 0 an ASCII tag (e.g. 270 ImageDescription, or 51123,
    /// Micro-Manager's JSON metadata); only before the first frame is
    /// pushed, and not one of the image-structure tags this writer sets.
    pub fn set_ascii_tag(&mut self, tag: u16, text: &str) -> Result<(), IoError> {
        if self.frames > 0 {
            return Err(self.bad(format!("tag {tag} was set after the first frame")));
        }
        if matches!(tag, 256..=259 | 262 | 273 | 277..=279 | 284 | 339) {
            return Err(self.bad(format!("tag {tag} is set by the writer itself")));
        }
        if text.len() as u64 > u64::from(u32::MAX) / 2 {
            return Err(self.bad(format!("tag {tag} is longer than 2 GiB")));
        }
        let mut bytes = text.as_bytes().to_vec();
        // NUL-terminated, and too long to fit in the entry itself (so that
        // it is always stored after the IFD).
        bytes.resize(bytes.len().max(8) + 1, 0);
        self.page0_ascii.retain(|(t, _)| *t != tag);
        self.page0_ascii.push((tag, bytes));
        self.page0_ascii.sort_by_key(|(t, _)| *t);
        Ok(())
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Appends a uint16 frame (ADU), row-major, `width·height` values.
    pub fn push_u16(&mut self, frame: &[u16]) -> Result<(), IoError> {
        self.check_len(frame.len())?;
        self.pixels.clear();
        self.pixels.reserve(frame.len() * 2);
        for v in frame {
            self.pixels.extend_from_slice(&v.to_le_bytes());
        }
        self.write_page(Kind::U16)
    }

    /// Appends a float32 frame, row-major, `width·height` values. A stack
    /// holds one sample type: float32 and uint16 frames cannot be mixed.
    pub fn push_f32(&mut self, frame: &[f32]) -> Result<(), IoError> {
        self.check_len(frame.len())?;
        self.pixels.clear();
        self.pixels.reserve(frame.len() * 4);
        for v in frame {
            self.pixels.extend_from_slice(&v.to_le_bytes());
        }
        self.write_page(Kind::F32)
    }

    /// Appends a uint8 frame (masks).
    pub(crate) fn push_u8(&mut self, frame: &[u8]) -> Result<(), IoError> {
        self.check_len(frame.len())?;
        self.pixels.clear();
        self.pixels.extend_from_slice(frame);
        self.write_page(Kind::U8)
    }

    /// Ends the last directory and renames the file into place.
    pub fn finish(mut self) -> Result<(), IoError> {
        let Some(layout) = self.layout else {
            return Err(self.bad("no frames were written".into()));
        };
        let zeros = [0u8; 8];
        let n = if layout.big { 8 } else { 4 };
        let w = self.out.writer();
        let r = w
            .seek(SeekFrom::Start(self.last_next_field))
            .and_then(|_| w.write_all(zeros.get(..n).unwrap_or_default()));
        r.map_err(|e| self.out.write_err(e))?;
        self.out.commit()
    }

    fn bad(&self, detail: String) -> IoError {
        IoError::BadInput {
            path: self.path.clone(),
            detail,
        }
    }

    fn check_len(&self, got: usize) -> Result<(), IoError> {
        if got != self.width * self.height {
            return Err(self.bad(format!(
                "a frame of {got} values was given for {}×{} px frames",
                self.width, self.height
            )));
        }
        Ok(())
    }

    /// Writes one IFD followed by the bytes in `self.pixels`.
    fn write_page(&mut self, kind: Kind) -> Result<(), IoError> {
        let frame_bytes = self.pixels.len() as u64;
        let layout = match self.layout {
            Some(l) if l.kind == kind => l,
            Some(l) => {
                return Err(self.bad(format!(
                    "a {} frame was pushed to a {} stack",
                    kind.name(),
                    l.kind.name()
                )))
            }
            None => {
                let total = frame_bytes.saturating_mul(self.expected_frames.max(1) as u64);
                let l = Layout {
                    kind,
                    big: total > BIGTIFF_ABOVE_BYTES,
                };
                let mut head = Vec::with_capacity(16);
                head.extend_from_slice(b"II");
                if l.big {
                    head.extend_from_slice(&43u16.to_le_bytes());
                    head.extend_from_slice(&8u16.to_le_bytes());
                    head.extend_from_slice(&0u16.to_le_bytes());
                    head.extend_from_slice(&16u64.to_le_bytes());
                } else {
                    head.extend_from_slice(&42u16.to_le_bytes());
                    head.extend_from_slice(&8u32.to_le_bytes());
                }
                self.out.write_all(&head).map_err(|e| self.out.write_err(e))?;
                self.pos = l.header_len();
                self.layout = Some(l);
                l
            }
        };
        let ifd_pos = self.pos;
        // Page 0's ASCII tags: their values follow the IFD (each on a word
        // boundary), before the pixels.
        let ascii = if self.frames == 0 {
            std::mem::take(&mut self.page0_ascii)
        } else {
            Vec::new()
        };
        let entries_n = ENTRIES + ascii.len() as u64;
        let mut at = ifd_pos + layout.ifd_len(entries_n);
        let mut ascii_at = Vec::with_capacity(ascii.len());
        for (_, v) in &ascii {
            ascii_at.push(at);
            at += v.len() as u64 + v.len() as u64 % 2;
        }
        let data_pos = at;
        let pad = frame_bytes % 2; // keep every IFD on a word boundary
        let next = data_pos + frame_bytes + pad;
        if !layout.big && next + layout.ifd_len(ENTRIES) > u64::from(u32::MAX) {
            return Err(self.bad(format!(
                "the stack outgrew classic TIFF (4 GiB) at frame {}; give a larger expected_frames (got {}) so that it is written as BigTIFF",
                self.frames, self.expected_frames
            )));
        }
        let (w, h) = (self.width as u64, self.height as u64);
        let off_type = if layout.big { LONG8 } else { LONG };
        let b = &mut self.ifd;
        b.clear();
        if layout.big {
            b.extend_from_slice(&entries_n.to_le_bytes());
        } else {
            b.extend_from_slice(&(entries_n as u16).to_le_bytes());
        }
        let fixed: [(u16, u16, u64); ENTRIES as usize] = [
            (256, LONG, w),                     // ImageWidth
            (257, LONG, h),                     // ImageLength
            (258, SHORT, kind.bytes() * 8),     // BitsPerSample
            (259, SHORT, 1),                    // Compression: none
            (262, SHORT, 1),                    // Photometric: BlackIsZero
            (273, off_type, data_pos),          // StripOffsets
            (277, SHORT, 1),                    // SamplesPerPixel
            (278, LONG, h),                     // RowsPerStrip: one strip
            (279, off_type, frame_bytes),       // StripByteCounts
            (284, SHORT, 1),                    // PlanarConfiguration: chunky
            (339, SHORT, kind.sample_format()), // SampleFormat
        ];
        // Entries in ascending tag order, as TIFF requires.
        let mut entries: Vec<(u16, u16, u64, u64)> = fixed.iter().map(|&(t, ty, v)| (t, ty, 1, v)).collect();
        for ((tag, v), &off) in ascii.iter().zip(&ascii_at) {
            entries.push((*tag, ASCII, v.len() as u64, off));
        }
        entries.sort_by_key(|e| e.0);
        for (tag, typ, count, value) in entries {
            if typ == ASCII {
                push_offset_entry(b, layout.big, tag, typ, count, value);
            } else {
                push_entry(b, layout.big, tag, typ, value);
            }
        }
        if layout.big {
            b.extend_from_slice(&next.to_le_bytes());
        } else {
            b.extend_from_slice(&(next as u32).to_le_bytes());
        }
        let w = self.out.writer();
        let r = w
            .write_all(&self.ifd)
            .and_then(|_| {
                for (_, v) in &ascii {
                    w.write_all(v)?;
                    if v.len() % 2 == 1 {
                        w.write_all(&[0])?;
                    }
                }
                Ok(())
            })
            .and_then(|_| w.write_all(&self.pixels))
            .and_then(|_| if pad == 1 { w.write_all(&[0]) } else { Ok(()) });
        r.map_err(|e| self.out.write_err(e))?;
        self.last_next_field = ifd_pos + layout.next_field(entries_n);
        self.pos = next;
        self.frames += 1;
        Ok(())
    }
}

/// Appends one count-1 directory entry, little-endian.
fn push_entry(b: &mut Vec<u8>, big: bool, tag: u16, typ: u16, value: u64) {
    b.extend_from_slice(&tag.to_le_bytes());
    b.extend_from_slice(&typ.to_le_bytes());
    let field = if big { 8 } else { 4 };
    if big {
        b.extend_from_slice(&1u64.to_le_bytes());
    } else {
        b.extend_from_slice(&1u32.to_le_bytes());
    }
    let bytes = value.to_le_bytes();
    let n = match typ {
        SHORT => 2,
        LONG => 4,
        _ => 8,
    };
    b.extend_from_slice(bytes.get(..n).unwrap_or_default());
    b.resize(b.len() + (field - n.min(field)), 0);
}

/// Appends one directory entry whose `count` values lie at byte `offset`.
fn push_offset_entry(b: &mut Vec<u8>, big: bool, tag: u16, typ: u16, count: u64, offset: u64) {
    b.extend_from_slice(&tag.to_le_bytes());
    b.extend_from_slice(&typ.to_le_bytes());
    if big {
        b.extend_from_slice(&count.to_le_bytes());
        b.extend_from_slice(&offset.to_le_bytes());
    } else {
        b.extend_from_slice(&(count as u32).to_le_bytes());
        b.extend_from_slice(&(offset as u32).to_le_bytes());
    }
}

/// Writes a single-page float32 TIFF of `width`×`height` px (a camera map).
pub fn write_map_f32(path: &Path, width: usize, height: usize, data: &[f32]) -> Result<(), IoError> {
    let mut w = StackWriter::create(path, width, height, 1)?;
    w.push_f32(data)?;
    w.finish()
}

/// Writes a single-page uint8 TIFF (a mask).
pub(crate) fn write_map_u8(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<(), IoError> {
    let mut w = StackWriter::create(path, width, height, 1)?;
    w.push_u8(data)?;
    w.finish()
}

/// Reads the first page of a TIFF of any supported sample type as f32:
/// `(width, height, row-major values)`.
pub fn read_map(path: &Path) -> Result<(usize, usize, Vec<f32>), IoError> {
    let mut src = TiffSource::open_as(path, "map", true)?;
    let (w, h) = (src.width(), src.height());
    let mut data = vec![0f32; w * h];
    src.read_page(0, &mut data)?;
    Ok((w, h, data))
}
