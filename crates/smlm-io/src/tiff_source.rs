//! Multi-page TIFF / BigTIFF movies as a [`FrameSource`].
//!
//! At open, every IFD is walked once (tags only) and each page's size,
//! sample type, compression and strip offsets are recorded. Uncompressed
//! pages are then read by slicing a memory map of the file (O(1) random
//! access, no decoder); compressed or tiled pages go through the `tiff`
//! crate's decoder, which is fast when frames are read in order.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use smlm_core::{FrameError, FrameSource};
use tiff::decoder::{Decoder, Limits};

use crate::ome::{self, MovieMetadata};
use crate::tiff_parse::{self, tag, Bytes, Ifd, Order, ParseError, Walker};
use crate::IoError;

/// Largest frame accepted (px).
pub const MAX_FRAME_PIXELS: u64 = 1 << 28;

/// The most bytes a compressed, tiled or predicted frame may decode to per
/// byte of its chunks: deflate expands at most ~1032×, TIFF's LZW ~1400×,
/// PackBits 64×. A frame announcing more cannot be honest and is refused
/// before its buffer is allocated.
pub const MAX_CODED_EXPANSION: u64 = 4096;

/// Reading limit for page 0's ImageDescription (an ImageJ header, or
/// OME-XML, which for long multi-dimensional series runs to megabytes) and
/// its Micro-Manager JSON (tag 51123): bytes beyond this are not read, and
/// metadata found only there are treated as absent.
pub const METADATA_LIMIT_BYTES: u64 = 16 << 20;

/// The sample type of a page (one grayscale sample per pixel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sample {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
    F64,
}

impl Sample {
    pub(crate) fn bytes(self) -> usize {
        match self {
            Sample::U8 | Sample::I8 => 1,
            Sample::U16 | Sample::I16 => 2,
            Sample::U32 | Sample::I32 | Sample::F32 => 4,
            Sample::F64 => 8,
        }
    }
    pub(crate) fn name(self) -> &'static str {
        match self {
            Sample::U8 => "uint8",
            Sample::I8 => "int8",
            Sample::U16 => "uint16",
            Sample::I16 => "int16",
            Sample::U32 => "uint32",
            Sample::I32 => "int32",
            Sample::F32 => "float32",
            Sample::F64 => "float64",
        }
    }
}

/// Where the pixels of one page are.
#[derive(Debug, Clone)]
enum PageData {
    /// Uncompressed, one run of `width·height·bytes` bytes from this offset.
    Contiguous(u64),
    /// Uncompressed strips of `rows_per_strip` rows that are not back to back.
    Strips { rows_per_strip: u64, offsets: Box<[u64]> },
    /// Compressed, tiled or predicted: decoded by the `tiff` crate.
    Coded { compression: u16 },
}

#[derive(Debug, Clone)]
struct Page {
    /// Index of the page's IFD in the file's chain (thumbnails are skipped).
    ifd: usize,
    data: PageData,
}

/// Positioned reads or a memory map, for uncompressed pages.
enum Raw {
    Mapped(std::sync::Arc<Mapping>),
    File { file: File, buf: Vec<u8> },
}

/// A memory map and the file it maps: the file is asked its length before
/// each frame is read from the map (see [`check_covered`]).
struct Mapping {
    map: Mmap,
    file: File,
}

impl std::ops::Deref for Mapping {
    type Target = Mmap;
    fn deref(&self) -> &Mmap {
        &self.map
    }
}

/// Whether the mapped file still holds bytes up to `end`. A file truncated
/// under its map raises SIGBUS (a crash, not an error) when a page past its
/// new end is touched, so every frame read from the map first asks the file
/// its length (one fstat per frame) and a frame past the end is an error.
/// The residual race: a truncation after this check, while the frame's
/// bytes are still being read (the frame's correction, ~1 ms), still
/// faults; the `smlm` binary turns that SIGBUS into one `error:` line.
fn check_covered(m: &Mapping, end: u64) -> std::io::Result<()> {
    let len = m.file.metadata()?.len();
    if len < end {
        return Err(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            format!(
                "the file shrank to {len} bytes during the run (truncated?), but this frame needs bytes up to {end}"
            ),
        ));
    }
    Ok(())
}

/// The `tiff` decoder, for compressed pages, and its reused byte buffer.
struct Coded {
    dec: Decoder<BufReader<File>>,
    /// IFD index currently loaded in `dec`.
    current: Option<usize>,
    buf: Vec<u8>,
}

/// A TIFF or BigTIFF movie of grayscale pages (u8/i8/u16/i16/u32/i32/f32/f64),
/// in either byte order. Frames come out as ADU in f32.
pub struct TiffSource {
    path: PathBuf,
    width: usize,
    height: usize,
    sample: Sample,
    order: Order,
    big: bool,
    imagej_big: bool,
    /// ImageJ hyperstack dimensions, where page 0's description gives them.
    hyperstack: Option<Hyperstack>,
    /// Acquisition metadata of page 0 (OME-XML, Micro-Manager, ImageJ).
    metadata: std::sync::Arc<MovieMetadata>,
    /// Shared with this source's forks.
    pages: std::sync::Arc<Vec<Page>>,
    raw: Option<Raw>,
    coded: Option<Coded>,
    /// A file still being written ([`TiffSource::open_growing`]): where its
    /// directory walk stopped.
    growing: Option<Growing>,
    /// Why the page at the growing end did not parse at the last look (a
    /// page its writer had begun, e.g. through a buffered writer's flushes,
    /// reads as corrupt until it is complete): an error only if it stays so
    /// once the file has stopped growing ([`unparsable_end`](Self::unparsable_end)).
    growing_corrupt: Option<String>,
}

/// Where the walk of a growing file stopped, to go on from there.
#[derive(Debug, Clone, Copy)]
struct Growing {
    /// The offset field (the header's or the last directory's) that leads on.
    next_field_at: u64,
    /// Chain index of the next directory, and the offset of the last one
    /// (an appending writer puts each after the one before).
    index: usize,
    last_ifd_at: u64,
    /// Looks that ended at a link to a directory not (all) written yet, at
    /// distinct links (the last one's field offset beside): a writer that
    /// links each directory to the next before writing it, as
    /// Micro-Manager and smlm do, zeroes the last link when it closes the
    /// file. One such look could be a writer caught between two writes, so
    /// a zero link ends the file only after two.
    ahead_links: u32,
    ahead_field: u64,
    /// The last look ended at a zero link, and a zero link was later
    /// linked on (libtiff's way: the chain ends at the newest directory
    /// while the file grows, so a zero link does not mark the end).
    zero_seen: bool,
    zero_then_grew: bool,
    /// A writer that links ahead has zeroed the last link: it closed the file.
    closed: bool,
}

/// What a growing file holds now ([`TiffSource::grow`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Growth {
    /// Complete frames (their directory and pixels are in the file).
    pub frames: usize,
    /// Its writer has closed it (see [`TiffSource::grow`]).
    pub closed: bool,
}

impl std::fmt::Debug for TiffSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TiffSource")
            .field("path", &self.path)
            .field("describe", &self.describe())
            .finish()
    }
}

/// The decoder limits: enough for the largest accepted frame in f64.
fn limits() -> Limits {
    let mut l = Limits::default();
    l.decoding_buffer_size = (MAX_FRAME_PIXELS * 8) as usize;
    l.intermediate_buffer_size = 256 << 20;
    l.ifd_value_size = 64 << 20;
    l
}

/// Memory-maps `file` read-only. The only `unsafe` of this crate.
///
/// Safety: a map is unsound if the file is modified or truncated while
/// mapped (another process could change the bytes under a `&[u8]`, and a
/// truncation raises SIGBUS on access). Like ripgrep, we accept this for
/// files opened for reading: we never write through the map, every slice
/// is bounds-checked against the map's length, the file's length is
/// checked before each frame is read from the map ([`check_covered`]: a
/// truncation is an error, not SIGBUS, but for a narrow race), and the
/// bytes are only ever copied out as plain integers (any bit pattern is
/// valid). Use
/// [`TiffSource::open_buffered`] for files that may change while open.
#[allow(unsafe_code)]
fn map_file(file: &File) -> std::io::Result<Mmap> {
    // SAFETY: see above.
    let m = unsafe { Mmap::map(file) }?;
    // Movies are streamed front to back: ask for read-ahead.
    let _ = m.advise(memmap2::Advice::Sequential);
    Ok(m)
}

/// Drops the pages of `[off, off+len)` from this process's mapping once a
/// frame has been copied out, so resident memory stays flat however long
/// the movie (the data stays in the page cache; a later access re-reads it).
///
/// Safety of MADV_DONTNEED here: the map is read-only and file-backed
/// (shared), so discarding pages loses nothing; a later access faults them
/// back in from the file. No reference into the range outlives this call
/// (the caller has finished converting the bytes).
#[allow(unsafe_code)]
fn release(m: &Mmap, off: u64, len: usize) {
    let page = 4096usize;
    let Ok(start) = usize::try_from(off) else {
        return;
    };
    // Whole pages inside the range only, so neighbouring frames are untouched.
    let a = start.div_ceil(page) * page;
    let b = (start + len) / page * page;
    if b > a && b <= m.len() {
        // SAFETY: see above.
        let _ = unsafe { m.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, a, b - a) };
    }
}

/// Releases mapped frames in blocks: a small frame's own pages would cost
/// a system call (and the other cores a TLB shootdown) per frame. A frame
/// at least a block long releases its own pages; a smaller one, when it
/// crosses into a new block, the block two behind the one it starts in
/// (its frames were finished at least a block ago; a straggler there would
/// only fault its pages back in). Resident memory stays within a few blocks.
const RELEASE_BLOCK: usize = 4 << 20;

fn release_behind(m: &Mmap, off: u64, len: usize) {
    let Ok(s) = usize::try_from(off) else {
        return;
    };
    if len >= RELEASE_BLOCK {
        release(m, off, len);
        return;
    }
    let (bs, be) = (s / RELEASE_BLOCK, (s + len) / RELEASE_BLOCK);
    if be > bs && bs >= 2 {
        release(m, ((bs - 2) * RELEASE_BLOCK) as u64, RELEASE_BLOCK);
    }
}

/// How the walker's page is described in errors: "512×512 px uint16".
fn format_name(w: u64, h: u64, s: Sample) -> String {
    format!("{w}×{h} px {}", s.name())
}

fn compression_name(c: u16) -> &'static str {
    match c {
        1 => "none",
        2 => "CCITT RLE",
        3 | 4 => "CCITT fax",
        5 => "LZW",
        6 | 7 => "JPEG",
        8 | 32946 => "deflate",
        32773 => "PackBits",
        34887 => "LERC",
        34925 => "LZMA",
        50000 => "zstd",
        _ => "unknown",
    }
}

/// Compression methods the `tiff` crate decodes with this crate's features.
fn decodable(c: u16) -> bool {
    matches!(c, 1 | 5 | 8 | 32946 | 32773)
}

/// Reused buffers of the open-time walk.
#[derive(Default)]
struct Scratch {
    ifd: Ifd,
    offsets: Vec<u64>,
    counts: Vec<u64>,
}

/// Page 0's properties that all other pages must share.
#[derive(Clone, Copy, PartialEq)]
struct Format {
    width: u64,
    height: u64,
    sample: Sample,
}

impl TiffSource {
    /// Opens a movie, reading uncompressed pages through a memory map.
    pub fn open(path: &Path) -> Result<TiffSource, IoError> {
        Self::open_as(path, "movie", true)
    }

    /// Opens a movie without memory-mapping it: uncompressed frames are read
    /// with positioned reads into a reused buffer. Safer for files that may
    /// change while open (network shares, files still being written).
    pub fn open_buffered(path: &Path) -> Result<TiffSource, IoError> {
        Self::open_as(path, "movie", false)
    }

    /// `what` names the file in open errors ("movie", "map").
    pub(crate) fn open_as(path: &Path, what: &'static str, mmap: bool) -> Result<TiffSource, IoError> {
        Self::open_with(path, what, mmap, false)
    }

    /// Opens a movie that its writer is still appending frames to (read
    /// without a memory map): the pages complete so far are its frames; a
    /// directory or pixels beyond the end of the file are not there yet,
    /// and [`grow`](Self::grow) looks again. Compressed pages are not read
    /// this way. Fails as [`open_buffered`](Self::open_buffered) does while
    /// the file has no complete page.
    pub fn open_growing(path: &Path) -> Result<TiffSource, IoError> {
        Self::open_with(path, "movie", false, true)
    }

    /// Looks for frames appended since the last look (a source from
    /// [`open_growing`](Self::open_growing); others are complete): new
    /// complete pages become frames. `closed` is true once the writer has
    /// closed the file, which is known for writers that link each
    /// directory to the next before writing it and zero the last link at
    /// the end (Micro-Manager's, smlm's), once a look has found such a link;
    /// for others (libtiff's), and for a file complete when opened, it
    /// stays false.
    pub fn grow(&mut self) -> Result<Growth, IoError> {
        let Some(mut g) = self.growing else {
            return Ok(Growth {
                frames: self.pages.len(),
                closed: true,
            });
        };
        let p = || self.path.clone();
        let Some(Raw::File { file, .. }) = &self.raw else {
            return Ok(Growth {
                frames: self.pages.len(),
                closed: g.closed,
            });
        };
        let len = file.metadata().map_err(|err| IoError::Read { path: p(), err })?.len();
        let conv = |e: ParseError| parse_err(&self.path, e);
        let mut walker = match Walker::resume(Bytes::File(file), len, (self.order, self.big), g.next_field_at, g.index)
        {
            Ok(w) => w,
            Err(ParseError::Truncated(detail)) => return Err(IoError::Truncated { path: p(), detail }),
            Err(e) => return Err(conv(e)),
        };
        let format = Format {
            width: self.width as u64,
            height: self.height as u64,
            sample: self.sample,
        };
        let mut s = Scratch::default();
        let mut new = Vec::new();
        let mut corrupt = None;
        walk_growing(
            &mut walker,
            &mut s,
            &mut g,
            self.pages.len(),
            len,
            format,
            &mut new,
            &mut corrupt,
        )
        .map_err(conv)?;
        self.growing_corrupt = corrupt;
        if !new.is_empty() {
            // (Copied only while a snapshot still holds the old table.)
            std::sync::Arc::make_mut(&mut self.pages).extend(new);
        }
        self.growing = Some(g);
        Ok(Growth {
            frames: self.pages.len(),
            closed: g.closed,
        })
    }

    /// The error of the page at the growing end, if it did not parse at the
    /// last [`grow`](Self::grow): a page being written, unless the file has
    /// stopped growing — then the caller reports this.
    pub fn unparsable_end(&self) -> Option<IoError> {
        self.growing_corrupt.as_ref().map(|detail| IoError::Corrupt {
            path: self.path.clone(),
            detail: format!("{detail} (the page at the end of the file stayed so after it stopped growing)"),
        })
    }

    fn open_with(path: &Path, what: &'static str, mmap: bool, growing: bool) -> Result<TiffSource, IoError> {
        let p = || path.to_path_buf();
        let file = File::open(path).map_err(|err| IoError::Open { what, path: p(), err })?;
        let meta = file.metadata().map_err(|err| IoError::Read { path: p(), err })?;
        if meta.is_dir() {
            return Err(IoError::Open {
                what,
                path: p(),
                err: std::io::Error::other("it is a directory"),
            });
        }
        let len = meta.len();
        if len == 0 {
            return Err(IoError::Empty { path: p() });
        }
        let map = if mmap { map_file(&file).ok() } else { None };
        // Walk the IFDs with positioned reads even when the pixels will be
        // mapped: touching each IFD through the map would fault in (and keep
        // resident) the pages around every IFD of a long movie.
        let bytes = Bytes::File(&file);
        let conv = |e: ParseError| parse_err(path, e);
        let mut walker = Walker::new(bytes, len).map_err(conv)?;
        let (order, big) = (walker.order, walker.big);

        let mut s = Scratch::default();
        let mut pages: Vec<Page> = Vec::new();
        let mut format: Option<Format> = None;
        let mut description: Vec<u8> = Vec::new();
        let mut metadata = MovieMetadata::default();
        let mut ifd_index = 0usize;
        let mut ifd0_at = 0u64;
        let mut grow_state = None;
        let mut growing_corrupt = None;
        if growing {
            // Page 0 must be complete; the pages after it are taken as far
            // as the file holds them.
            let Some(at) = walker.next_ifd(&mut s.ifd).map_err(conv)? else {
                return Err(IoError::NoPages { path: p() });
            };
            (description, metadata) = page0_metadata(&mut walker, &s.ifd);
            let Some((f, data)) = parse_page(&mut walker, &mut s, 0, len).map_err(conv)? else {
                return Err(IoError::NoPages { path: p() });
            };
            pages.push(Page { ifd: 0, data });
            format = Some(f);
            let mut g = Growing {
                next_field_at: walker.next_field_at,
                index: 1,
                last_ifd_at: at,
                ahead_links: 0,
                ahead_field: 0,
                zero_seen: false,
                zero_then_grew: false,
                closed: false,
            };
            walk_growing(&mut walker, &mut s, &mut g, 1, len, f, &mut pages, &mut growing_corrupt).map_err(conv)?;
            if pages.iter().any(|pg| matches!(pg.data, PageData::Coded { .. })) {
                return Err(IoError::Unsupported {
                    path: p(),
                    detail: "its pages are compressed or tiled: a movie still being written is read only with uncompressed strips".into(),
                });
            }
            grow_state = Some(g);
        }
        while let Some(at) = (!growing)
            .then(|| walker.next_ifd(&mut s.ifd))
            .transpose()
            .map_err(conv)?
            .flatten()
        {
            let this = ifd_index;
            ifd_index += 1;
            if this == 0 {
                ifd0_at = at;
                (description, metadata) = page0_metadata(&mut walker, &s.ifd);
            }
            let Some((f, data)) = parse_page(&mut walker, &mut s, pages.len(), len).map_err(conv)? else {
                continue; // reduced-resolution page (thumbnail)
            };
            match format {
                None => format = Some(f),
                Some(first) if first != f => {
                    return Err(IoError::MixedPages {
                        path: p(),
                        page: pages.len(),
                        got: format_name(f.width, f.height, f.sample),
                        first: format_name(first.width, first.height, first.sample),
                    })
                }
                Some(_) => {}
            }
            pages.push(Page { ifd: this, data });
        }
        let Some(format) = format else {
            return Err(IoError::NoPages { path: p() });
        };
        let frame_bytes = format.width * format.height * format.sample.bytes() as u64;

        // ImageJ ">4 GB" stacks: one IFD, `images=N` in the description,
        // frames back to back after the first.
        let mut imagej_big = false;
        if let (
            1,
            Some(Page {
                data: PageData::Contiguous(first),
                ..
            }),
        ) = (ifd_index, pages.first().filter(|_| !growing))
        {
            let first = *first;
            if let Some(n) = imagej_images(&description).filter(|&n| n > 1) {
                let end = (n as u128) * (frame_bytes as u128) + first as u128;
                if end > len as u128 {
                    return Err(IoError::Truncated {
                        path: p(),
                        detail: format!(
                            "its ImageJ header announces {n} frames, which need bytes up to {end} but the file has {len}"
                        ),
                    });
                }
                let data = (first + frame_bytes) as u128..end;
                if data.contains(&(ifd0_at as u128)) {
                    return Err(IoError::Corrupt {
                        path: p(),
                        detail: format!(
                            "its ImageJ header announces {n} frames from byte {first}, but its directory at byte {ifd0_at} lies among them"
                        ),
                    });
                }
                pages = (0..n)
                    .map(|i| Page {
                        ifd: 0,
                        data: PageData::Contiguous(first + i * frame_bytes),
                    })
                    .collect();
                imagej_big = true;
            }
        }

        let any_raw = pages.iter().any(|pg| !matches!(pg.data, PageData::Coded { .. }));
        let first_coded = pages.iter().find(|pg| matches!(pg.data, PageData::Coded { .. }));
        let coded = match first_coded {
            None => None,
            Some(pg) => Some(open_decoder(path, pg.ifd, format)?),
        };
        let raw = if !any_raw {
            None
        } else {
            match map {
                Some(map) => Some(Raw::Mapped(std::sync::Arc::new(Mapping { map, file }))),
                None => Some(Raw::File { file, buf: Vec::new() }),
            }
        };
        Ok(TiffSource {
            path: p(),
            width: format.width as usize,
            height: format.height as usize,
            sample: format.sample,
            order,
            big,
            imagej_big,
            hyperstack: imagej_hyperstack(&description),
            metadata: std::sync::Arc::new(metadata),
            pages: pages.into(),
            raw,
            coded,
            growing: grow_state,
            growing_corrupt,
        })
    }

    /// The acquisition metadata of page 0 (pixel size, exposure, ROI
    /// origin, OME dimensions), where the file carries them; see [`crate::ome`].
    pub fn metadata(&self) -> &MovieMetadata {
        &self.metadata
    }

    /// The ImageJ hyperstack dimensions (channels, z slices, time frames)
    /// from page 0's description, when it has more than one channel, or
    /// more than one slice and more than one frame: its pages interleave
    /// them (channel fastest, then slice). A plain stack (ImageJ writes
    /// `slices=N` alone for a stack that was never made a hyperstack) is a
    /// series of frames, not a hyperstack.
    pub fn hyperstack(&self) -> Option<Hyperstack> {
        self.hyperstack
            .filter(|h| h.channels > 1 || (h.slices > 1 && h.frames > 1))
    }

    /// The largest value the file's integer samples can hold (ADU): a
    /// camera's ADC clips there. None for float samples.
    pub fn sample_max_adu(&self) -> Option<f32> {
        match self.sample {
            Sample::U8 => Some(u8::MAX as f32),
            Sample::I8 => Some(i8::MAX as f32),
            Sample::U16 => Some(u16::MAX as f32),
            Sample::I16 => Some(i16::MAX as f32),
            Sample::U32 => Some(u32::MAX as f32),
            Sample::I32 => Some(i32::MAX as f32),
            Sample::F32 | Sample::F64 => None,
        }
    }

    /// Whether samples are floating point (possibly already processed).
    pub fn is_float(&self) -> bool {
        matches!(self.sample, Sample::F32 | Sample::F64)
    }

    /// The file this source reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A one-line summary, e.g.
    /// "1000 frames of 512×512 px, uint16, BigTIFF, memory-mapped".
    pub fn describe(&self) -> String {
        let n = self.pages.len();
        let mut s = format!(
            "{n} frame{} of {}×{} px, {}, {}",
            if n == 1 { "" } else { "s" },
            self.width,
            self.height,
            self.sample.name(),
            if self.big { "BigTIFF" } else { "classic TIFF" },
        );
        if self.order == Order::Big {
            s.push_str(", big-endian");
        }
        if self.imagej_big {
            s.push_str(", ImageJ >4 GB layout");
        }
        let coded = self
            .pages
            .iter()
            .filter_map(|p| match p.data {
                PageData::Coded { compression } => Some(compression),
                _ => None,
            })
            .collect::<Vec<_>>();
        let raw = match &self.raw {
            Some(Raw::Mapped(_)) => "memory-mapped",
            Some(Raw::File { .. }) => "read with positioned reads",
            None => "",
        };
        if coded.is_empty() {
            s.push_str(", ");
            s.push_str(raw);
        } else {
            let mut names: Vec<String> = coded
                .iter()
                .map(|&c| match c {
                    1 => "tiled or predicted".to_string(),
                    c => format!("{}-compressed", compression_name(c)),
                })
                .collect();
            names.sort_unstable();
            names.dedup();
            let what = format!("{}, decoded by the tiff crate", names.join("/"));
            if coded.len() == n {
                s.push_str(", ");
                s.push_str(&what);
            } else {
                s.push_str(&format!(", {} frames {what}, the others {raw}", coded.len()));
            }
        }
        s
    }

    /// The typed error behind [`FrameSource::read`] (out-of-range indices
    /// and wrong buffer sizes are reported as `FrameError`s by `read`).
    pub(crate) fn read_page(&mut self, index: usize, out: &mut [f32]) -> Result<(), IoError> {
        self.read_page_into(index, out)
    }

    /// Reads page `index` into any destination that converts samples.
    fn read_page_into<D: Dest + ?Sized>(&mut self, index: usize, out: &mut D) -> Result<(), IoError> {
        let Some(page) = self.pages.get(index) else {
            return Err(self.decode_err(index, "no such frame".into()));
        };
        let row_bytes = self.width * self.sample.bytes();
        let frame_bytes = row_bytes * self.height;
        let (sample, order) = (self.sample, self.order);
        match (&page.data, &mut self.raw, &mut self.coded) {
            (PageData::Contiguous(off), Some(raw), _) => {
                if let Raw::Mapped(m) = raw {
                    check_covered(m, off.saturating_add(frame_bytes as u64)).map_err(|err| IoError::Read {
                        path: self.path.clone(),
                        err,
                    })?;
                }
                let src = raw_bytes(raw, *off, frame_bytes).map_err(|e| IoError::Read {
                    path: self.path.clone(),
                    err: e,
                })?;
                out.put(sample, order, src, 0);
                if let Raw::Mapped(m) = raw {
                    release_behind(m, *off, frame_bytes);
                }
                Ok(())
            }
            (
                PageData::Strips {
                    rows_per_strip,
                    offsets,
                },
                Some(raw),
                _,
            ) => {
                let strip = (*rows_per_strip as usize).max(1) * self.width;
                let total = out.count();
                if let Raw::Mapped(m) = raw {
                    let end = offsets
                        .iter()
                        .enumerate()
                        .take_while(|(k, _)| k * strip < total)
                        .map(|(k, &off)| off.saturating_add(((strip.min(total - k * strip)) * sample.bytes()) as u64))
                        .max()
                        .unwrap_or(0);
                    check_covered(m, end).map_err(|err| IoError::Read {
                        path: self.path.clone(),
                        err,
                    })?;
                }
                for (k, &off) in offsets.iter().enumerate() {
                    let at = k * strip;
                    if at >= total {
                        break;
                    }
                    let n = strip.min(total - at) * sample.bytes();
                    let src = raw_bytes(raw, off, n).map_err(|e| IoError::Read {
                        path: self.path.clone(),
                        err: e,
                    })?;
                    out.put(sample, order, src, at);
                    if let Raw::Mapped(m) = raw {
                        release_behind(m, off, n);
                    }
                }
                Ok(())
            }
            (PageData::Coded { .. }, _, Some(c)) => {
                let ifd = page.ifd;
                let res = decode_into(c, ifd, frame_bytes, sample, out);
                res.map_err(|detail| IoError::Decode {
                    path: self.path.clone(),
                    frame: index,
                    detail,
                })
            }
            _ => Err(self.decode_err(index, "no reader for this page".into())),
        }
    }

    /// A frame index and buffer length that [`FrameSource`] calls must meet.
    fn check_request(&self, index: usize, len: usize) -> Result<(), FrameError> {
        if index >= self.pages.len() {
            return Err(FrameError::OutOfRange {
                index,
                len: self.pages.len(),
            });
        }
        if len != self.width * self.height {
            return Err(FrameError::BufferSize {
                got: len,
                w: self.width,
                h: self.height,
            });
        }
        Ok(())
    }

    fn decode_err(&self, frame: usize, detail: String) -> IoError {
        IoError::Decode {
            path: self.path.clone(),
            frame,
            detail,
        }
    }
}

impl FrameSource for TiffSource {
    fn len(&self) -> usize {
        self.pages.len()
    }
    /// Shares the page table and the memory map; opens the file again for
    /// positioned reads and for its own decoder of compressed pages.
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        let raw = match &self.raw {
            None => None,
            Some(Raw::Mapped(m)) => Some(Raw::Mapped(m.clone())),
            Some(Raw::File { file, .. }) => Some(Raw::File {
                file: file.try_clone().ok()?,
                buf: Vec::new(),
            }),
        };
        let coded = match &self.coded {
            None => None,
            Some(c) => {
                let ifd = c.current.or_else(|| {
                    self.pages
                        .iter()
                        .find_map(|pg| matches!(pg.data, PageData::Coded { .. }).then_some(pg.ifd))
                })?;
                let f = Format {
                    width: self.width as u64,
                    height: self.height as u64,
                    sample: self.sample,
                };
                Some(open_decoder(&self.path, ifd, f).ok()?)
            }
        };
        Some(Box::new(TiffSource {
            path: self.path.clone(),
            width: self.width,
            height: self.height,
            sample: self.sample,
            order: self.order,
            big: self.big,
            imagej_big: self.imagej_big,
            hyperstack: self.hyperstack,
            metadata: self.metadata.clone(),
            pages: self.pages.clone(),
            raw,
            coded,
            // A fork reads the pages of now; the source itself grows.
            growing: None,
            growing_corrupt: None,
        }))
    }
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    /// Reads frame `index` (0-based) as ADU.
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        self.check_request(index, out.len())?;
        self.read_page(index, out).map_err(|e| FrameError::Read(e.to_string()))
    }

    /// Memory-mapped uint16 frames in host byte order, stored in one run
    /// (how smlm, ImageJ and most cameras write them), are lent as they lie
    /// in the map; their pages are released when the frame is dropped.
    fn map_u16(&mut self, index: usize) -> Result<Option<Box<dyn smlm_core::MappedU16>>, FrameError> {
        let Some(page) = self.pages.get(index) else {
            return Err(FrameError::OutOfRange {
                index,
                len: self.pages.len(),
            });
        };
        let (PageData::Contiguous(off), Some(Raw::Mapped(m))) = (&page.data, &self.raw) else {
            return Ok(None);
        };
        if self.sample != Sample::U16 || self.order != Order::native() {
            return Ok(None);
        }
        let len = self.width * self.height * 2;
        let Some(start) = usize::try_from(*off)
            .ok()
            .filter(|&s| s.checked_add(len).is_some_and(|e| e <= m.len()))
        else {
            return Err(FrameError::Read(format!(
                "{}: frame {} lies past the end of the file",
                self.path.display(),
                index + 1
            )));
        };
        if let Err(e) = check_covered(m, (start + len) as u64) {
            return Err(FrameError::Read(format!("cannot read {}: {e}", self.path.display())));
        }
        // u16s must be aligned (an even offset in the page-aligned map).
        if !(m.as_ptr() as usize + start).is_multiple_of(2) {
            return Ok(None);
        }
        Ok(Some(Box::new(MappedFrame {
            map: std::sync::Arc::clone(m),
            start,
            len,
        })))
    }

    /// uint16 movies (the usual sCMOS recording) are handed out as they are
    /// stored, with no float copy of the frame.
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        if self.sample != Sample::U16 {
            return Ok(false);
        }
        self.check_request(index, out.len())?;
        self.read_page_into(index, out)
            .map_err(|e| FrameError::Read(e.to_string()))?;
        Ok(true)
    }
}

/// A uint16 frame lent from the memory map; its pages are released on drop.
struct MappedFrame {
    map: std::sync::Arc<Mapping>,
    start: usize,
    len: usize,
}

impl smlm_core::MappedU16 for MappedFrame {
    #[allow(unsafe_code)]
    fn samples(&self) -> &[u16] {
        let bytes = &self.map[self.start..self.start + self.len];
        // SAFETY: any bit pattern is a valid u16; `align_to` only yields the
        // aligned middle, which is all of it (the start was checked to be aligned).
        let (head, mid, _) = unsafe { bytes.align_to::<u16>() };
        assert!(head.is_empty(), "misaligned uint16 frame");
        mid
    }
}

impl Drop for MappedFrame {
    fn drop(&mut self) {
        release_behind(&self.map, self.start as u64, self.len);
    }
}

/// Where decoded samples go: f32 ADU for any sample type, or the raw counts
/// of a uint16 movie.
trait Dest {
    /// Values the destination holds.
    fn count(&self) -> usize;
    /// Stores the samples in `src` (type `s`, byte order `o`) from value `at` on.
    fn put(&mut self, s: Sample, o: Order, src: &[u8], at: usize);
}

impl Dest for [f32] {
    fn count(&self) -> usize {
        self.len()
    }
    fn put(&mut self, s: Sample, o: Order, src: &[u8], at: usize) {
        convert(s, o, src, &mut self[at..]);
    }
}

impl Dest for [u16] {
    fn count(&self) -> usize {
        self.len()
    }
    /// Only called for uint16 pages (see `read_u16`).
    fn put(&mut self, s: Sample, o: Order, src: &[u8], at: usize) {
        debug_assert_eq!(s, Sample::U16);
        let dst = &mut self[at..];
        let pairs = src.chunks_exact(2);
        if o == Order::Little {
            for (d, b) in dst.iter_mut().zip(pairs) {
                *d = u16::from_le_bytes([b[0], b[1]]);
            }
        } else {
            for (d, b) in dst.iter_mut().zip(pairs) {
                *d = u16::from_be_bytes([b[0], b[1]]);
            }
        }
    }
}

/// An ImageJ hyperstack's dimensions (`channels=`, `slices=`, `frames=` of
/// its description; 1 where absent).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hyperstack {
    pub channels: usize,
    pub slices: usize,
    pub frames: usize,
}

fn imagej_hyperstack(desc: &[u8]) -> Option<Hyperstack> {
    let text = std::str::from_utf8(desc.split(|&b| b == 0).next()?).ok()?;
    if !text.starts_with("ImageJ=") {
        return None;
    }
    let get = |key: &str| {
        text.lines()
            .find_map(|l| l.trim().strip_prefix(key))
            .and_then(|v| v.trim().parse::<usize>().ok())
            .filter(|&v| v > 0)
    };
    let (c, z, t) = (get("channels="), get("slices="), get("frames="));
    (c.is_some() || z.is_some() || t.is_some()).then(|| Hyperstack {
        channels: c.unwrap_or(1),
        slices: z.unwrap_or(1),
        frames: t.unwrap_or(1),
    })
}

/// Page 0's ImageDescription (up to [`METADATA_LIMIT_BYTES`]) and the
/// metadata read from it, its Micro-Manager tag and its resolution. A broken
/// tag does not make the pixels unreadable: it is read as absent.
fn page0_metadata(w: &mut Walker<'_>, ifd: &Ifd) -> (Vec<u8>, MovieMetadata) {
    let mut ascii = |t: u16| -> Vec<u8> {
        match ifd.get(t).copied() {
            Some(e) => w.ascii_prefix(&e, METADATA_LIMIT_BYTES).unwrap_or_default(),
            None => Vec::new(),
        }
    };
    let description = ascii(tag::IMAGE_DESCRIPTION);
    let mm = ascii(tag::MICROMANAGER);
    let text = |b: &[u8]| String::from_utf8_lossy(b.split(|&c| c == 0).next().unwrap_or_default()).into_owned();
    let (desc, mm) = (text(&description), text(&mm));
    let mut m = MovieMetadata::default();
    ome::read_ome_xml(&desc, &mut m);
    ome::read_micromanager_json(&mm, &mut m);
    let mut res = |t: u16| ifd.get(t).copied().and_then(|e| w.rational(&e).ok().flatten());
    let (xr, yr) = (res(tag::X_RESOLUTION), res(tag::Y_RESOLUTION));
    ome::read_imagej(&desc, xr, yr, &mut m);
    (description, m)
}

/// The metadata of a movie's first page only (one directory read; cheap
/// for a long movie): see [`TiffSource::metadata`].
pub fn read_metadata(path: &Path) -> Result<MovieMetadata, IoError> {
    let p = || path.to_path_buf();
    let file = File::open(path).map_err(|err| IoError::Open {
        what: "movie",
        path: p(),
        err,
    })?;
    let len = file.metadata().map_err(|err| IoError::Read { path: p(), err })?.len();
    if len == 0 {
        return Err(IoError::Empty { path: p() });
    }
    let conv = |e: ParseError| match e {
        ParseError::NotTiff => IoError::NotTiff { path: p() },
        ParseError::Truncated(detail) => IoError::Truncated { path: p(), detail },
        ParseError::Io(err) => IoError::Read { path: p(), err },
        ParseError::Corrupt(detail) | ParseError::Unsupported(detail) => IoError::Corrupt { path: p(), detail },
        ParseError::TooLarge { width, height } => IoError::TooLarge {
            path: p(),
            width,
            height,
        },
    };
    let mut walker = Walker::new(Bytes::File(&file), len).map_err(conv)?;
    let mut ifd = Ifd::default();
    match walker.next_ifd(&mut ifd).map_err(conv)? {
        Some(_) => Ok(page0_metadata(&mut walker, &ifd).1),
        None => Err(IoError::NoPages { path: p() }),
    }
}

/// `images=N` from an ImageJ ImageDescription ("ImageJ=1.x\nimages=N\n…").
fn imagej_images(desc: &[u8]) -> Option<u64> {
    let text = std::str::from_utf8(desc.split(|&b| b == 0).next()?).ok()?;
    if !text.starts_with("ImageJ=") {
        return None;
    }
    text.lines()
        .find_map(|l| l.trim().strip_prefix("images="))
        .and_then(|v| v.trim().parse().ok())
}

/// The bytes `[off, off+n)` of an uncompressed page.
fn raw_bytes(raw: &mut Raw, off: u64, n: usize) -> std::io::Result<&[u8]> {
    let bad = || std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "strip lies past the end of the file");
    match raw {
        Raw::Mapped(m) => {
            let start = usize::try_from(off).map_err(|_| bad())?;
            m.get(start..start.checked_add(n).ok_or_else(bad)?).ok_or_else(bad)
        }
        Raw::File { file, buf } => {
            buf.resize(n, 0);
            tiff_parse::read_exact_at(file, buf, off)?;
            Ok(buf)
        }
    }
}

fn unsupported(detail: String) -> ParseError {
    ParseError::Unsupported(detail)
}

/// Reads one IFD's image tags; `None` for a reduced-resolution page.
/// `page` is the index the page will get (for messages), `len` the file size.
fn parse_page(
    w: &mut Walker<'_>,
    s: &mut Scratch,
    page: usize,
    len: u64,
) -> Result<Option<(Format, PageData)>, ParseError> {
    let ifd = &s.ifd;
    let get = |t: u16| ifd.get(t).copied();
    let (e_w, e_h) = (get(tag::IMAGE_WIDTH), get(tag::IMAGE_LENGTH));
    let e_sub = get(tag::NEW_SUBFILE_TYPE);
    let e_bps = get(tag::BITS_PER_SAMPLE);
    let e_fmt = get(tag::SAMPLE_FORMAT);
    let e_spp = get(tag::SAMPLES_PER_PIXEL);
    let e_comp = get(tag::COMPRESSION);
    let e_photo = get(tag::PHOTOMETRIC);
    let e_pred = get(tag::PREDICTOR);
    let e_rps = get(tag::ROWS_PER_STRIP);
    let tiled = get(tag::TILE_WIDTH).is_some() || get(tag::TILE_OFFSETS).is_some();
    let (e_off, e_cnt) = if tiled {
        (get(tag::TILE_OFFSETS), get(tag::TILE_BYTE_COUNTS))
    } else {
        (get(tag::STRIP_OFFSETS), get(tag::STRIP_BYTE_COUNTS))
    };

    if let Some(e) = e_sub {
        if w.uint(&e)? & 1 == 1 {
            return Ok(None);
        }
    }
    let (Some(e_w), Some(e_h)) = (e_w, e_h) else {
        return Err(ParseError::Corrupt(format!(
            "page {page} has no ImageWidth/ImageLength tag"
        )));
    };
    let (width, height) = (w.uint(&e_w)?, w.uint(&e_h)?);
    if width == 0 || height == 0 {
        return Err(ParseError::Corrupt(format!("page {page} is {width}×{height} px")));
    }
    if width.saturating_mul(height) > MAX_FRAME_PIXELS {
        return Err(ParseError::TooLarge { width, height });
    }
    let spp = match e_spp {
        Some(e) => w.uint(&e)?,
        None => 1,
    };
    if spp != 1 {
        return Err(unsupported(format!(
            "page {page} has {spp} samples per pixel (RGB or multi-channel); only grayscale pages are read"
        )));
    }
    let bits = match e_bps {
        Some(e) => w.uint(&e)?,
        None => 1,
    };
    let fmt = match e_fmt {
        Some(e) => w.uint(&e)?,
        None => 1,
    };
    let photometric = match e_photo {
        Some(e) => Some(w.uint(&e)?),
        None => None,
    };
    match photometric {
        None | Some(1) => {}
        Some(0) => return Err(unsupported(format!("page {page} is WhiteIsZero (inverted grayscale)"))),
        Some(2) => return Err(unsupported(format!("page {page} is RGB"))),
        Some(3) => return Err(unsupported(format!("page {page} is a palette (indexed colour) image"))),
        Some(4) => return Err(unsupported(format!("page {page} is a transparency mask"))),
        Some(v) => return Err(unsupported(format!("page {page} has photometric interpretation {v}"))),
    }
    let sample = match (fmt, bits) {
        (1 | 4, 8) => Sample::U8,
        (1 | 4, 16) => Sample::U16,
        (1 | 4, 32) => Sample::U32,
        (2, 8) => Sample::I8,
        (2, 16) => Sample::I16,
        (2, 32) => Sample::I32,
        (3, 32) => Sample::F32,
        (3, 64) => Sample::F64,
        (5 | 6, _) => return Err(unsupported(format!("page {page} has complex samples"))),
        (1..=4, b) => {
            let kind = match fmt {
                2 => "signed integer",
                3 => "floating-point",
                _ => "unsigned integer",
            };
            return Err(unsupported(format!(
                "page {page} has {b}-bit {kind} samples (need 8/16/32-bit integers or 32/64-bit floats)"
            )));
        }
        (f, _) => return Err(unsupported(format!("page {page} has sample format {f}"))),
    };
    let compression = match e_comp {
        Some(e) => u16::try_from(w.uint(&e)?).unwrap_or(u16::MAX),
        None => 1,
    };
    if !decodable(compression) {
        return Err(unsupported(format!(
            "page {page} uses {} compression (method {compression}); only none, LZW, deflate and PackBits are read",
            compression_name(compression)
        )));
    }
    let predictor = match e_pred {
        Some(e) => w.uint(&e)?,
        None => 1,
    };
    let format = Format { width, height, sample };

    let Some(e_off) = e_off else {
        return Err(ParseError::Corrupt(format!("page {page} has no strip or tile offsets")));
    };
    w.uints(&e_off, &mut s.offsets)?;
    match e_cnt {
        Some(e) => w.uints(&e, &mut s.counts)?,
        None => s.counts.clear(),
    }
    let row_bytes = width * sample.bytes() as u64;
    let frame_bytes = row_bytes * height;

    let raw = compression == 1 && !tiled && predictor == 1;
    if !raw {
        // The decoder reads `counts[k]` bytes at `offsets[k]`: check they exist.
        if s.counts.len() != s.offsets.len() {
            return Err(ParseError::Corrupt(format!(
                "page {page} has {} chunk offsets but {} byte counts",
                s.offsets.len(),
                s.counts.len()
            )));
        }
        for (&o, &c) in s.offsets.iter().zip(&s.counts) {
            let end = o.saturating_add(c);
            if end > len {
                return Err(truncated(page, end, len));
            }
        }
        // A lying size must not make us allocate: the frame's bytes have to
        // come from the file (chunks may overlap, so at most all of it).
        let stored = s.counts.iter().fold(0u64, |a, &c| a.saturating_add(c)).min(len);
        if frame_bytes > stored.saturating_mul(MAX_CODED_EXPANSION) {
            return Err(ParseError::Corrupt(format!(
                "page {page} is {width}×{height} px ({frame_bytes} bytes) but its compressed data are {stored} bytes, more than {MAX_CODED_EXPANSION}× smaller"
            )));
        }
        return Ok(Some((format, PageData::Coded { compression })));
    }

    let rps = match e_rps {
        Some(e) => w.uint(&e)?.clamp(1, height),
        None => height,
    };
    let n_strips = height.div_ceil(rps);
    if s.offsets.len() as u64 != n_strips {
        return Err(ParseError::Corrupt(format!(
            "page {page} has {} strip offsets but {height} rows in strips of {rps} need {n_strips}",
            s.offsets.len()
        )));
    }
    let mut contiguous = true;
    let mut expect_next = s.offsets.first().copied().unwrap_or(0);
    for (k, &off) in s.offsets.iter().enumerate() {
        let rows = rps.min(height - k as u64 * rps);
        let need = rows * row_bytes;
        if let Some(&c) = s.counts.get(k) {
            if c < need {
                return Err(ParseError::Corrupt(format!(
                    "strip {k} of page {page} has {c} bytes but its {rows} rows need {need}"
                )));
            }
        }
        let end = off.saturating_add(need);
        if end > len {
            return Err(truncated(page, end, len));
        }
        contiguous &= off == expect_next;
        expect_next = end;
    }
    let data = match s.offsets.first() {
        Some(&first) if contiguous => {
            debug_assert_eq!(expect_next - first, frame_bytes);
            PageData::Contiguous(first)
        }
        _ => PageData::Strips {
            rows_per_strip: rps,
            offsets: s.offsets.clone().into_boxed_slice(),
        },
    };
    Ok(Some((format, data)))
}

/// A walk's error as an [`IoError`] naming the file.
fn parse_err(path: &Path, e: ParseError) -> IoError {
    let p = || path.to_path_buf();
    match e {
        ParseError::NotTiff => IoError::NotTiff { path: p() },
        ParseError::Truncated(detail) => IoError::Truncated { path: p(), detail },
        ParseError::Corrupt(detail) => IoError::Corrupt { path: p(), detail },
        ParseError::Unsupported(detail) => IoError::Unsupported { path: p(), detail },
        ParseError::TooLarge { width, height } => IoError::TooLarge {
            path: p(),
            width,
            height,
        },
        ParseError::Io(err) => IoError::Read { path: p(), err },
    }
}

/// Walks on through the directories of a growing file of `len` bytes,
/// appending its complete pages (`have` before them) to `pages`; stops,
/// with `g` where the next look begins, at the first directory or pixels
/// not all in the file yet, or at the end of the chain (`g.closed` if the
/// writer is one that links ahead: see [`Growing`]). A directory at the
/// end that does not parse is taken as one its writer has begun (a
/// buffered writer flushes a directory in pieces): the walk stops there
/// too, with why in `corrupt`.
#[allow(clippy::too_many_arguments)]
fn walk_growing(
    w: &mut Walker<'_>,
    s: &mut Scratch,
    g: &mut Growing,
    have: usize,
    len: u64,
    format: Format,
    pages: &mut Vec<Page>,
    corrupt: &mut Option<String>,
) -> Result<(), ParseError> {
    let first = pages.len();
    *corrupt = None;
    loop {
        let field = w.next_field_at;
        let ahead = |g: &mut Growing| {
            if g.ahead_links == 0 || g.ahead_field != field {
                g.ahead_links += 1;
                g.ahead_field = field;
            }
        };
        let next = w.next_offset();
        if next == 0 {
            g.zero_seen = true;
            g.closed |= g.ahead_links >= 2 && !g.zero_then_grew;
            return Ok(());
        }
        if std::mem::take(&mut g.zero_seen) {
            g.zero_then_grew = true;
        }
        // Not written yet (or not all): look again later.
        let mut unfinished = |g: &mut Growing, e: ParseError| match e {
            ParseError::Truncated(_) => {
                ahead(g);
                Ok(())
            }
            ParseError::Corrupt(detail) => {
                ahead(g);
                *corrupt = Some(detail);
                Ok(())
            }
            e => Err(e),
        };
        if next <= g.last_ifd_at {
            return unfinished(
                g,
                ParseError::Corrupt(format!(
                    "directory {} at byte {next} lies before the one before it (byte {}): not a file being appended to",
                    g.index, g.last_ifd_at
                )),
            );
        }
        if next >= len {
            ahead(g);
            return Ok(());
        }
        let at = match w.next_ifd(&mut s.ifd) {
            Ok(Some(at)) => at,
            Ok(None) => return Ok(()),
            Err(e) => return unfinished(g, e),
        };
        let k = have + pages.len() - first;
        match parse_page(w, s, k, len) {
            Ok(Some((f, data))) => {
                if f != format {
                    return unfinished(
                        g,
                        ParseError::Corrupt(format!(
                            "page {k} is {} but page 0 is {}",
                            format_name(f.width, f.height, f.sample),
                            format_name(format.width, format.height, format.sample)
                        )),
                    );
                }
                pages.push(Page { ifd: g.index, data });
            }
            Ok(None) => {} // a thumbnail
            // Its pixels (or a tag's values) are not all written yet.
            Err(e) => return unfinished(g, e),
        }
        g.index += 1;
        g.last_ifd_at = at;
        g.next_field_at = w.next_field_at;
    }
}

fn truncated(page: usize, end: u64, len: u64) -> ParseError {
    ParseError::Truncated(format!("frame {page} needs bytes up to {end} but the file has {len}"))
}

/// Opens the `tiff` decoder at open time and checks it agrees with the walk.
fn open_decoder(path: &Path, first_ifd: usize, f: Format) -> Result<Coded, IoError> {
    let p = || path.to_path_buf();
    let file = File::open(path).map_err(|err| IoError::Open {
        what: "movie",
        path: p(),
        err,
    })?;
    let derr = |e: tiff::TiffError| IoError::Unsupported {
        path: p(),
        detail: format!("the tiff decoder cannot read it: {e}"),
    };
    let mut dec = Decoder::new(BufReader::new(file)).map_err(derr)?.with_limits(limits());
    dec.seek_to_image(first_ifd).map_err(derr)?;
    let (w, h) = dec.dimensions().map_err(derr)?;
    if (u64::from(w), u64::from(h)) != (f.width, f.height) {
        return Err(IoError::Corrupt {
            path: p(),
            detail: format!(
                "the decoder sees page {first_ifd} as {w}×{h} px, the directory says {}×{} px",
                f.width, f.height
            ),
        });
    }
    Ok(Coded {
        dec,
        current: Some(first_ifd),
        buf: Vec::new(),
    })
}

/// Decodes the page at IFD index `ifd` into `out`.
fn decode_into<D: Dest + ?Sized>(
    c: &mut Coded,
    ifd: usize,
    frame_bytes: usize,
    sample: Sample,
    out: &mut D,
) -> Result<(), String> {
    if c.current != Some(ifd) {
        let step = c.current.is_some_and(|cur| cur + 1 == ifd) && c.dec.more_images();
        let r = if step {
            c.dec.next_image()
        } else {
            c.dec.seek_to_image(ifd)
        };
        c.current = None;
        r.map_err(|e| e.to_string())?;
        c.current = Some(ifd);
    }
    let layout = c.dec.image_buffer_layout().map_err(|e| e.to_string())?;
    if layout.len != frame_bytes {
        return Err(format!(
            "the decoder wants {} bytes for a frame of {frame_bytes} bytes",
            layout.len
        ));
    }
    c.buf.resize(frame_bytes, 0);
    c.dec.read_image_bytes(&mut c.buf).map_err(|e| e.to_string())?;
    // The decoder hands out samples in the host byte order.
    out.put(sample, Order::native(), &c.buf, 0);
    Ok(())
}

/// Converts `src` samples of type `s` in byte order `o` to f32 into `dst`
/// (as many as both hold).
#[allow(unsafe_code)] // run-time CPU feature dispatch only
pub(crate) fn convert(s: Sample, o: Order, src: &[u8], dst: &mut [f32]) {
    // The common case, little-endian u16, gets a vectorized loop.
    if s == Sample::U16 && o == Order::Little {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw") {
                // SAFETY: the CPU supports AVX-512F/BW (checked just above).
                unsafe { u16le_avx512(src, dst) };
                return;
            }
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                unsafe { u16le_avx2(src, dst) };
                return;
            }
        }
        u16le(src, dst);
        return;
    }
    convert_any(s, o, src, dst);
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn u16le_avx512(src: &[u8], dst: &mut [f32]) {
    u16le(src, dst);
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
unsafe fn u16le_avx2(src: &[u8], dst: &mut [f32]) {
    u16le(src, dst);
}

/// Little-endian u16 samples to f32, in fixed chunks the compiler vectorizes.
#[inline(always)]
fn u16le(src: &[u8], dst: &mut [f32]) {
    let n = dst.len().min(src.len() / 2);
    let (src, dst) = (&src[..2 * n], &mut dst[..n]);
    let mut d = dst.chunks_exact_mut(16);
    let mut s = src.chunks_exact(32);
    for (dc, sc) in (&mut d).zip(&mut s) {
        for l in 0..16 {
            dc[l] = f32::from(u16::from_le_bytes([sc[2 * l], sc[2 * l + 1]]));
        }
    }
    for (dv, sv) in d.into_remainder().iter_mut().zip(s.remainder().chunks_exact(2)) {
        *dv = f32::from(u16::from_le_bytes([sv[0], sv[1]]));
    }
}

fn convert_any(s: Sample, o: Order, src: &[u8], dst: &mut [f32]) {
    fn run<const N: usize>(src: &[u8], dst: &mut [f32], f: impl Fn([u8; N]) -> f32) {
        for (d, c) in dst.iter_mut().zip(src.chunks_exact(N)) {
            let mut b = [0u8; N];
            b.copy_from_slice(c);
            *d = f(b);
        }
    }
    let le = o == Order::Little;
    match s {
        Sample::U8 => {
            for (d, &b) in dst.iter_mut().zip(src) {
                *d = f32::from(b);
            }
        }
        Sample::I8 => {
            for (d, &b) in dst.iter_mut().zip(src) {
                *d = f32::from(b as i8);
            }
        }
        Sample::U16 if le => run(src, dst, |b| f32::from(u16::from_le_bytes(b))),
        Sample::U16 => run(src, dst, |b| f32::from(u16::from_be_bytes(b))),
        Sample::I16 if le => run(src, dst, |b| f32::from(i16::from_le_bytes(b))),
        Sample::I16 => run(src, dst, |b| f32::from(i16::from_be_bytes(b))),
        Sample::U32 if le => run(src, dst, |b| u32::from_le_bytes(b) as f32),
        Sample::U32 => run(src, dst, |b| u32::from_be_bytes(b) as f32),
        Sample::I32 if le => run(src, dst, |b| i32::from_le_bytes(b) as f32),
        Sample::I32 => run(src, dst, |b| i32::from_be_bytes(b) as f32),
        Sample::F32 if le => run(src, dst, f32::from_le_bytes),
        Sample::F32 => run(src, dst, f32::from_be_bytes),
        Sample::F64 if le => run(src, dst, |b| f64::from_le_bytes(b) as f32),
        Sample::F64 => run(src, dst, |b| f64::from_be_bytes(b) as f32),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(unsafe_code)]
    fn u16_fast_paths_match_the_generic_conversion() {
        for n in [0usize, 1, 15, 16, 17, 37, 512] {
            let src: Vec<u8> = (0..2 * n).map(|i| (i * 131 % 251) as u8).collect();
            let mut want = vec![0.0; n];
            convert_any(Sample::U16, Order::Little, &src, &mut want);
            let mut got = vec![-1.0; n];
            u16le(&src, &mut got);
            assert_eq!(got, want, "portable {n}");
            let mut got = vec![-1.0; n];
            convert(Sample::U16, Order::Little, &src, &mut got);
            assert_eq!(got, want, "dispatched {n}");
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                let mut got = vec![-1.0; n];
                // SAFETY: AVX2 is available (checked above).
                unsafe { u16le_avx2(&src, &mut got) };
                assert_eq!(got, want, "avx2 {n}");
            }
        }
    }
}
