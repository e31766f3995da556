//! A small TIFF/BigTIFF directory walker: header, IFD chain and integer or
//! ASCII tag values, in either byte order. It never touches pixel data, and
//! every offset is checked against the file length before it is read.

use std::collections::HashSet;
use std::fs::File;
use std::io;

/// Byte order of a TIFF file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Order {
    Little,
    Big,
}

impl Order {
    pub(crate) fn native() -> Order {
        if cfg!(target_endian = "big") {
            Order::Big
        } else {
            Order::Little
        }
    }
    fn u16(self, b: [u8; 2]) -> u16 {
        match self {
            Order::Little => u16::from_le_bytes(b),
            Order::Big => u16::from_be_bytes(b),
        }
    }
    fn u32(self, b: [u8; 4]) -> u32 {
        match self {
            Order::Little => u32::from_le_bytes(b),
            Order::Big => u32::from_be_bytes(b),
        }
    }
    fn u64(self, b: [u8; 8]) -> u64 {
        match self {
            Order::Little => u64::from_le_bytes(b),
            Order::Big => u64::from_be_bytes(b),
        }
    }
}

/// `N` bytes of `s` from `at`, or zeros where `s` is too short (callers
/// only ask for in-range bytes; this keeps the parser free of panics).
fn arr<const N: usize>(s: &[u8], at: usize) -> [u8; N] {
    let mut b = [0u8; N];
    if let Some(src) = at.checked_add(N).and_then(|end| s.get(at..end)) {
        b.copy_from_slice(src);
    }
    b
}

/// Why a directory walk failed; the caller adds the path.
#[derive(Debug)]
pub(crate) enum ParseError {
    NotTiff,
    Truncated(String),
    Corrupt(String),
    Unsupported(String),
    TooLarge { width: u64, height: u64 },
    Io(io::Error),
}

type PResult<T> = Result<T, ParseError>;

/// Random access to the bytes of a file by positioned reads (the IFD walk
/// never goes through a memory map, so it leaves nothing resident).
pub(crate) enum Bytes<'a> {
    File(&'a File),
}

impl Bytes<'_> {
    /// Fills `buf` from byte `off`; the caller has checked the range.
    fn read_at(&self, off: u64, buf: &mut [u8]) -> PResult<()> {
        match self {
            Bytes::File(f) => read_exact_at(f, buf, off).map_err(ParseError::Io),
        }
    }
}

/// `pread`-style read that does not move a shared file cursor (on Unix).
pub(crate) fn read_exact_at(file: &File, buf: &mut [u8], off: u64) -> io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileExt;
        file.read_exact_at(buf, off)
    }
    #[cfg(not(unix))]
    {
        use std::io::{Read, Seek, SeekFrom};
        let mut f = file;
        f.seek(SeekFrom::Start(off))?;
        f.read_exact(buf)
    }
}

/// Tags this crate looks at.
pub(crate) mod tag {
    pub const NEW_SUBFILE_TYPE: u16 = 254;
    pub const IMAGE_WIDTH: u16 = 256;
    pub const IMAGE_LENGTH: u16 = 257;
    pub const BITS_PER_SAMPLE: u16 = 258;
    pub const COMPRESSION: u16 = 259;
    pub const PHOTOMETRIC: u16 = 262;
    pub const IMAGE_DESCRIPTION: u16 = 270;
    pub const STRIP_OFFSETS: u16 = 273;
    pub const SAMPLES_PER_PIXEL: u16 = 277;
    pub const ROWS_PER_STRIP: u16 = 278;
    pub const STRIP_BYTE_COUNTS: u16 = 279;
    pub const X_RESOLUTION: u16 = 282;
    pub const Y_RESOLUTION: u16 = 283;
    pub const PREDICTOR: u16 = 317;
    pub const TILE_WIDTH: u16 = 322;
    pub const TILE_OFFSETS: u16 = 324;
    pub const TILE_BYTE_COUNTS: u16 = 325;
    pub const SAMPLE_FORMAT: u16 = 339;
    /// Micro-Manager's per-image JSON metadata (a private tag).
    pub const MICROMANAGER: u16 = 51123;

    /// Tags kept by [`super::Walker`]; anything else is skipped.
    pub const WANTED: [u16; 19] = [
        NEW_SUBFILE_TYPE,
        IMAGE_WIDTH,
        IMAGE_LENGTH,
        BITS_PER_SAMPLE,
        COMPRESSION,
        PHOTOMETRIC,
        IMAGE_DESCRIPTION,
        STRIP_OFFSETS,
        SAMPLES_PER_PIXEL,
        ROWS_PER_STRIP,
        STRIP_BYTE_COUNTS,
        PREDICTOR,
        TILE_WIDTH,
        TILE_OFFSETS,
        TILE_BYTE_COUNTS,
        SAMPLE_FORMAT,
        X_RESOLUTION,
        Y_RESOLUTION,
        MICROMANAGER,
    ];
}

/// One directory entry, with its value field still raw.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Entry {
    pub tag: u16,
    typ: u16,
    count: u64,
    /// The value/offset field (4 bytes used in classic TIFF, 8 in BigTIFF).
    field: [u8; 8],
}

/// The wanted entries of one IFD.
#[derive(Debug, Default)]
pub(crate) struct Ifd {
    entries: Vec<Entry>,
}

impl Ifd {
    pub(crate) fn get(&self, tag: u16) -> Option<&Entry> {
        self.entries.iter().find(|e| e.tag == tag)
    }
}

/// Largest number of entries accepted in one IFD (real files have < 100).
const MAX_ENTRIES: u64 = 65_536;

/// Walks the IFD chain of a TIFF or BigTIFF file.
pub(crate) struct Walker<'a> {
    bytes: Bytes<'a>,
    len: u64,
    pub order: Order,
    pub big: bool,
    next: u64,
    /// Where the offset in `next` was read: the header's first-IFD field,
    /// or the next-IFD field of the last directory read (a growing file
    /// has it rewritten by its writer).
    pub next_field_at: u64,
    seen: HashSet<u64>,
    index: usize,
    scratch: Vec<u8>,
}

impl<'a> Walker<'a> {
    /// Reads the header of a file of `len` bytes.
    pub(crate) fn new(bytes: Bytes<'a>, len: u64) -> PResult<Walker<'a>> {
        let mut head = [0u8; 16];
        let n = len.min(16) as usize;
        let head = head.get_mut(..n).unwrap_or_default();
        bytes.read_at(0, head)?;
        let order = match head.get(..2) {
            Some(b"II") => Order::Little,
            Some(b"MM") => Order::Big,
            _ => return Err(ParseError::NotTiff),
        };
        let magic = match head.get(2..4) {
            Some(&[a, b]) => order.u16([a, b]),
            _ => return Err(ParseError::NotTiff),
        };
        let short = || ParseError::Truncated("the file ends inside the TIFF header".into());
        let (big, first) = match magic {
            42 => {
                let b: [u8; 4] = head.get(4..8).and_then(|s| s.try_into().ok()).ok_or_else(short)?;
                (false, u64::from(order.u32(b)))
            }
            43 => {
                let b: [u8; 4] = head.get(4..8).and_then(|s| s.try_into().ok()).ok_or_else(short)?;
                let (bytesize, zero) = (order.u16([b[0], b[1]]), order.u16([b[2], b[3]]));
                if bytesize != 8 || zero != 0 {
                    return Err(ParseError::Corrupt(format!(
                        "BigTIFF header gives offset size {bytesize}, expected 8"
                    )));
                }
                let b: [u8; 8] = head.get(8..16).and_then(|s| s.try_into().ok()).ok_or_else(short)?;
                (true, order.u64(b))
            }
            _ => return Err(ParseError::NotTiff),
        };
        Ok(Walker {
            bytes,
            len,
            order,
            big,
            next: first,
            next_field_at: if big { 8 } else { 4 },
            seen: HashSet::new(),
            index: 0,
            scratch: Vec::new(),
        })
    }

    /// A walk of a file that grew to `len` bytes, going on from the offset
    /// field at `next_field_at` (read again: its writer may have changed
    /// it) as directory `index`.
    pub(crate) fn resume(
        bytes: Bytes<'a>,
        len: u64,
        (order, big): (Order, bool),
        next_field_at: u64,
        index: usize,
    ) -> PResult<Walker<'a>> {
        let n = if big { 8 } else { 4 };
        if next_field_at + n > len {
            return Err(ParseError::Truncated(format!(
                "the file has {len} bytes, less than it had"
            )));
        }
        let mut b = [0u8; 8];
        bytes.read_at(next_field_at, b.get_mut(..n as usize).unwrap_or_default())?;
        let next = if big {
            order.u64(b)
        } else {
            u64::from(order.u32([b[0], b[1], b[2], b[3]]))
        };
        Ok(Walker {
            bytes,
            len,
            order,
            big,
            next,
            next_field_at,
            seen: HashSet::new(),
            index,
            scratch: Vec::new(),
        })
    }

    /// The offset of the next directory (0: the chain ends here).
    pub(crate) fn next_offset(&self) -> u64 {
        self.next
    }

    /// The next IFD of the chain (and its byte offset), or `None` at the end.
    pub(crate) fn next_ifd(&mut self, ifd: &mut Ifd) -> PResult<Option<u64>> {
        let at = self.next;
        if at == 0 {
            return Ok(None);
        }
        let index = self.index;
        if !self.seen.insert(at) {
            return Err(ParseError::Corrupt(format!(
                "the directory chain loops back to byte {at} after {index} directories"
            )));
        }
        let (count_len, entry_len, next_len) = if self.big { (8, 20, 8) } else { (2, 12, 4) };
        if at.saturating_add(count_len) > self.len {
            return Err(ParseError::Truncated(format!(
                "directory {index} should start at byte {at} but the file has {} bytes",
                self.len
            )));
        }
        let mut cb = [0u8; 8];
        let cbuf = cb.get_mut(..count_len as usize).unwrap_or_default();
        self.bytes.read_at(at, cbuf)?;
        let count = if self.big {
            self.order.u64(cb)
        } else {
            u64::from(self.order.u16([cb[0], cb[1]]))
        };
        if count > MAX_ENTRIES {
            return Err(ParseError::Corrupt(format!(
                "directory {index} at byte {at} claims {count} entries"
            )));
        }
        let body = count * entry_len + next_len;
        let end = at + count_len + body;
        if end > self.len {
            return Err(ParseError::Truncated(format!(
                "directory {index} needs bytes up to {end} but the file has {}",
                self.len
            )));
        }
        let body = body as usize;
        self.scratch.clear();
        self.scratch.resize(body, 0);
        self.bytes.read_at(at + count_len, &mut self.scratch)?;
        ifd.entries.clear();
        let order = self.order;
        for raw in self.scratch.chunks_exact(entry_len as usize) {
            let tag = order.u16(arr(raw, 0));
            if !tag::WANTED.contains(&tag) {
                continue;
            }
            let typ = order.u16(arr(raw, 2));
            let (count, field) = if self.big {
                (order.u64(arr(raw, 4)), arr::<8>(raw, 12))
            } else {
                let f4: [u8; 4] = arr(raw, 8);
                let field = [f4[0], f4[1], f4[2], f4[3], 0, 0, 0, 0];
                (u64::from(order.u32(arr(raw, 4))), field)
            };
            ifd.entries.push(Entry { tag, typ, count, field });
        }
        let tail_at = body - next_len as usize;
        self.next_field_at = at + count_len + tail_at as u64;
        self.next = if self.big {
            order.u64(arr(&self.scratch, tail_at))
        } else {
            u64::from(order.u32(arr(&self.scratch, tail_at)))
        };
        self.index += 1;
        Ok(Some(at))
    }

    /// Size in bytes of one value of TIFF field type `typ`, for integer types.
    fn int_size(typ: u16) -> Option<u64> {
        match typ {
            1 | 6 | 7 => Some(1),  // BYTE, SBYTE, UNDEFINED
            3 | 8 => Some(2),      // SHORT, SSHORT
            4 | 9 | 13 => Some(4), // LONG, SLONG, IFD
            16..=18 => Some(8),    // LONG8, SLONG8, IFD8
            _ => None,
        }
    }

    /// Reads the raw value bytes of `e` (at most `max` values) into `scratch`.
    fn value_bytes(&mut self, e: &Entry, size: u64, max: u64) -> PResult<()> {
        let n = e.count.min(max);
        let total = n.saturating_mul(size);
        let inline = if self.big { 8 } else { 4 };
        self.scratch.clear();
        if e.count.saturating_mul(size) <= inline {
            let src = e.field.get(..total as usize).unwrap_or_default();
            self.scratch.extend_from_slice(src);
            return Ok(());
        }
        let off = if self.big {
            self.order.u64(e.field)
        } else {
            u64::from(self.order.u32([e.field[0], e.field[1], e.field[2], e.field[3]]))
        };
        let end = off.saturating_add(total);
        if end > self.len {
            return Err(ParseError::Truncated(format!(
                "the values of tag {} (bytes {off}..{end}) lie past the end of the file ({} bytes)",
                e.tag, self.len
            )));
        }
        self.scratch.resize(total as usize, 0);
        self.bytes.read_at(off, &mut self.scratch)
    }

    /// All values of an integer tag, appended to `out` (cleared first).
    pub(crate) fn uints(&mut self, e: &Entry, out: &mut Vec<u64>) -> PResult<()> {
        let size = Self::int_size(e.typ).ok_or_else(|| {
            ParseError::Corrupt(format!(
                "tag {} has field type {}, expected an integer type",
                e.tag, e.typ
            ))
        })?;
        // Every value must be stored in the file, which bounds the count.
        if e.count.saturating_mul(size) > self.len.max(8) {
            return Err(ParseError::Corrupt(format!(
                "tag {} claims {} values, more than the file can hold",
                e.tag, e.count
            )));
        }
        self.value_bytes(e, size, u64::MAX)?;
        out.clear();
        let order = self.order;
        match size {
            1 => out.extend(self.scratch.iter().map(|&b| u64::from(b))),
            2 => out.extend(self.scratch.chunks_exact(2).map(|c| u64::from(order.u16(arr(c, 0))))),
            4 => out.extend(self.scratch.chunks_exact(4).map(|c| u64::from(order.u32(arr(c, 0))))),
            _ => out.extend(self.scratch.chunks_exact(8).map(|c| order.u64(arr(c, 0)))),
        }
        Ok(())
    }

    /// The first value of an integer tag.
    pub(crate) fn uint(&mut self, e: &Entry) -> PResult<u64> {
        let size = Self::int_size(e.typ).ok_or_else(|| {
            ParseError::Corrupt(format!(
                "tag {} has field type {}, expected an integer type",
                e.tag, e.typ
            ))
        })?;
        if e.count == 0 {
            return Err(ParseError::Corrupt(format!("tag {} has no value", e.tag)));
        }
        self.value_bytes(e, size, 1)?;
        let s = &self.scratch;
        let order = self.order;
        Ok(match (size, s.as_slice()) {
            (1, [a, ..]) => u64::from(*a),
            (2, [a, b, ..]) => u64::from(order.u16([*a, *b])),
            (4, [a, b, c, d, ..]) => u64::from(order.u32([*a, *b, *c, *d])),
            (8, [a, b, c, d, e, f, g, h, ..]) => order.u64([*a, *b, *c, *d, *e, *f, *g, *h]),
            _ => return Err(ParseError::Corrupt(format!("tag {} has no value", e.tag))),
        })
    }

    /// The first value of a RATIONAL tag (numerator / denominator); None
    /// for another field type or a zero denominator.
    pub(crate) fn rational(&mut self, e: &Entry) -> PResult<Option<f64>> {
        if e.typ != 5 || e.count == 0 {
            return Ok(None);
        }
        self.value_bytes(e, 8, 1)?;
        let s = &self.scratch;
        let (n, d) = (self.order.u32(arr(s, 0)), self.order.u32(arr(s, 4)));
        Ok((d != 0).then(|| f64::from(n) / f64::from(d)))
    }

    /// The first `max` bytes of an ASCII (or byte) tag.
    pub(crate) fn ascii_prefix(&mut self, e: &Entry, max: u64) -> PResult<Vec<u8>> {
        if !matches!(e.typ, 1 | 2 | 7) {
            return Err(ParseError::Corrupt(format!(
                "tag {} has field type {}, expected ASCII",
                e.tag, e.typ
            )));
        }
        // Out-of-line values: the start must lie in the file even if we
        // read only a prefix.
        self.value_bytes(e, 1, max)?;
        Ok(self.scratch.clone())
    }
}
