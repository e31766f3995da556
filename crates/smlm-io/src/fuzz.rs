//! Byte-level entry points of the fuzz targets (`fuzz/` at the repository
//! root) and of their regression test (`tests/it/fuzz_corpus.rs`), so that the
//! test replays exactly what the fuzzer ran. Not a public API.
//!
//! Each function takes one input, opens it with the crate's own reader and
//! reads all of it (every frame, every row). The readers take paths (the
//! TIFF source memory-maps its file), so the bytes are written to a scratch
//! file first: in `$TMPDIR/smlm-fuzz-<pid>/<thread>/`, removed after the
//! call ([`cleanup`] removes the directories). An `Err` is a correct answer to a bad file; a panic, an
//! unbounded allocation or an error message of more than one line is a bug.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use smlm_core::FrameSource;

use crate::{camera_dir, ome, tiff_source, TiffSource};

/// The most pixels one call decodes in total (frames beyond are not read),
/// so a tiny file of many directories that all point to one large
/// compressed strip costs bounded time per input.
pub const PIXEL_BUDGET: usize = 1 << 24;

/// The most frames one call reads per source (the rest are skipped, as
/// for [`PIXEL_BUDGET`]).
pub const FRAME_BUDGET: usize = 256;

/// A uniform camera whose size comes from camera.toml alone is only built
/// up to this many pixels here: the reader accepts sensors of up to
/// 2^28 px by design (`MAX_FRAME_PIXELS`), whose maps take gigabytes, which
/// is not a bug the fuzzer should report.
pub const CAMERA_PIXEL_BUDGET: u64 = 1 << 22;

/// An error that a reader returned: its message must be one line.
fn one_line(e: impl std::fmt::Display) -> String {
    let s = e.to_string();
    assert!(!s.contains('\n'), "an error message of more than one line: {s:?}");
    s
}

/// This thread's scratch directory (created on first use).
fn scratch_dir() -> Result<PathBuf, String> {
    let thread = format!("{:?}", std::thread::current().id());
    let thread: String = thread.chars().filter(char::is_ascii_alphanumeric).collect();
    let dir = std::env::temp_dir()
        .join(format!("smlm-fuzz-{}", std::process::id()))
        .join(thread);
    fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    Ok(dir)
}

/// Removes this thread's scratch directory, and the process's once it is
/// empty (another thread may still be using its own): call when done.
pub fn cleanup() {
    if let Ok(dir) = scratch_dir() {
        let _ = fs::remove_dir_all(&dir);
        if let Some(parent) = dir.parent() {
            let _ = fs::remove_dir(parent);
        }
    }
}

/// Writes `data` to `path` (replacing it).
fn put(path: &Path, data: &[u8]) -> Result<(), String> {
    let mut f = fs::File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
    f.write_all(data)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Runs `f` on `data` written to a scratch file named `name`, then removes it.
fn with_file<T>(name: &str, data: &[u8], f: impl FnOnce(&Path) -> T) -> Result<T, String> {
    let path = scratch_dir()?.join(name);
    put(&path, data)?;
    let r = f(&path);
    let _ = fs::remove_file(&path);
    Ok(r)
}

/// Reads every frame of `src` (within the budgets) as f32, as u16 and as a
/// mapped u16 frame; then a fork reads them again backwards.
fn read_frames(src: &mut dyn FrameSource) -> Result<(), String> {
    let (w, h, n) = (src.width(), src.height(), src.len());
    let px = w.checked_mul(h).ok_or("frame size overflows")?;
    let frames = n.min(FRAME_BUDGET).min(PIXEL_BUDGET / px.max(1));
    let mut f = vec![0f32; px];
    let mut u = vec![0u16; px];
    for i in 0..frames {
        src.read(i, &mut f).map_err(one_line)?;
        src.read_u16(i, &mut u).map_err(one_line)?;
        if let Some(m) = src.map_u16(i).map_err(one_line)? {
            assert_eq!(m.samples().len(), px, "a mapped frame of the wrong size");
        }
    }
    // Out-of-range frames and wrong buffer sizes are errors, not panics.
    assert!(src.read(n, &mut f).is_err(), "frame {n} of {n} was read");
    if px > 1 {
        assert!(src.read(0, &mut f[..px - 1]).is_err(), "a short buffer was filled");
    }
    if let Some(mut fork) = src.fork() {
        for i in (0..frames).rev() {
            fork.read(i, &mut f).map_err(one_line)?;
        }
    }
    Ok(())
}

/// A TIFF/BigTIFF movie: opened memory-mapped and with positioned reads,
/// its metadata, every frame read (f32, u16, mapped) and through a fork.
pub fn tiff(data: &[u8]) -> Result<(), String> {
    with_file("movie.tif", data, |path| {
        let meta = tiff_source::read_metadata(path).map_err(one_line);
        let mut first = Err(String::new());
        for mmap in [true, false] {
            let open = if mmap {
                TiffSource::open(path)
            } else {
                TiffSource::open_buffered(path)
            };
            let mut src = open.map_err(one_line)?;
            let _ = (src.describe(), src.hyperstack(), src.sample_max_adu(), src.is_float());
            // The metadata of a whole walk and of page 0 alone agree.
            if let Ok(m) = &meta {
                assert_eq!(
                    format!("{m:?}"),
                    format!("{:?}", src.metadata()),
                    "read_metadata and TiffSource::metadata differ"
                );
            }
            first = read_frames(&mut src);
        }
        first
    })?
}

/// A TIFF/BigTIFF still being written (`--follow`): the input after its
/// first two bytes is the file; those bytes say where it is cut (mod its
/// length). The part before the cut is opened as a growing file and looked
/// at, the rest appended and looked at twice more, then every frame found
/// is read.
pub fn growing_tiff(data: &[u8]) -> Result<(), String> {
    let (head, body) = data.split_at(data.len().min(2));
    let cut = match head {
        [a, b] => u16::from_le_bytes([*a, *b]) as usize % (body.len() + 1),
        _ => body.len(),
    };
    with_file("live.tif", &body[..cut], |path| {
        let mut src = TiffSource::open_growing(path).map_err(one_line)?;
        let g0 = src.grow().map_err(one_line)?;
        let mut f = fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| format!("cannot append to {}: {e}", path.display()))?;
        f.write_all(&body[cut..])
            .map_err(|e| format!("cannot append to {}: {e}", path.display()))?;
        drop(f);
        let mut last = g0;
        for _ in 0..2 {
            let g = src.grow().map_err(one_line)?;
            // A growing file only gains frames.
            assert!(
                g.frames >= last.frames,
                "a look lost frames: {} then {}",
                last.frames,
                g.frames
            );
            last = g;
        }
        assert_eq!(src.len(), last.frames, "len and the last look differ");
        read_frames(&mut src)
    })?
}

/// A partial run's sidecar (`OUT.partial.toml`): read, written back and
/// read again (the same checkpoint), then a partial CSV table of no rows
/// resumed from it, whatever byte and row counts it claims.
pub fn checkpoint(data: &[u8]) -> Result<(), String> {
    let dir = scratch_dir()?;
    let out = dir.join("out.csv");
    let paths = crate::PartialPaths::of(&out);
    put(&paths.sidecar, data)?;
    let r = (|| {
        let c = crate::Checkpoint::read(&paths.sidecar).map_err(one_line)?;
        let _ = c.edge_sigma_px();
        let _ = c.differs(&c.identity);
        c.write(&paths.sidecar).map_err(one_line)?;
        let again = crate::Checkpoint::read(&paths.sidecar).map_err(one_line)?;
        assert_eq!(c, again, "a checkpoint changed on its way through write and read");
        // A partial table with its header only, as a run starts one.
        let cols = crate::TableColumns {
            three_d: false,
            group_size: false,
            merged: false,
        };
        let mut t = crate::PartialTable::create(&out, cols).map_err(one_line)?;
        t.flush().map_err(one_line)?;
        drop(t);
        crate::PartialTable::resume(&out, cols, &c).map_err(one_line)?;
        Ok(())
    })();
    crate::PartialPaths::remove_all(&out);
    r
}

/// Acquisition metadata text: the same bytes as an ImageJ description,
/// OME-XML and Micro-Manager JSON.
pub fn ome(data: &[u8]) -> Result<(), String> {
    let text = String::from_utf8_lossy(data);
    let mut m = ome::MovieMetadata::default();
    ome::read_ome_xml(&text, &mut m);
    ome::read_micromanager_json(&text, &mut m);
    ome::read_imagej(&text, Some(0.1), None, &mut m);
    let _ = m.is_empty();
    Ok(())
}

/// A camera directory: the input is `camera.toml`'s text, optionally
/// followed by a 0 byte, one byte whose bits 0–3 say which of offset.tif,
/// variance.tif, flatfield.tif and blemish.tif are present, and the bytes
/// of that map TIFF (the same file for each map present).
pub fn camera(data: &[u8]) -> Result<(), String> {
    let dir = scratch_dir()?.join("camera");
    fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let (toml, rest) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let (flags, map) = match rest.split_first() {
        Some((&f, m)) => (f, m),
        None => (0, &[][..]),
    };
    put(&dir.join(camera_dir::CAMERA_TOML), toml)?;
    let names = [
        camera_dir::OFFSET_TIF,
        camera_dir::VARIANCE_TIF,
        camera_dir::FLATFIELD_TIF,
        camera_dir::BLEMISH_TIF,
    ];
    let mut any_map = false;
    for (k, name) in names.iter().enumerate() {
        let p = dir.join(name);
        if flags >> k & 1 == 1 {
            put(&p, map)?;
            any_map = true;
        } else {
            let _ = fs::remove_file(&p);
        }
    }
    let r = (|| {
        if any_map {
            let (w, h, v) = crate::read_map(&dir.join(names[flags.trailing_zeros() as usize])).map_err(one_line)?;
            assert_eq!(v.len(), w * h, "a map of the wrong size");
        }
        let t = crate::read_camera_toml(&dir).map_err(one_line)?;
        let px = t.width.unwrap_or(8) as u64 * t.height.unwrap_or(8) as u64;
        if !any_map && px > CAMERA_PIXEL_BUDGET {
            return Ok(());
        }
        let cam = crate::load_camera(&dir, Some((8, 8))).map_err(one_line)?;
        assert_eq!(
            cam.offset_adu.len(),
            cam.width * cam.height,
            "a camera of the wrong size"
        );
        Ok(())
    })();
    let _ = fs::remove_dir_all(&dir);
    r
}

/// A CSV table, read as a localization table (the answer), and also as a
/// ground-truth table, a two-colour table and a YAML record (pixel size,
/// Picasso metadata), whose errors need only be one line.
pub fn table_csv(data: &[u8]) -> Result<(), String> {
    with_file("table.csv", data, |path| {
        let others = [
            crate::read_truth_csv(path).map(|_| ()),
            crate::read_split_csv(path).map(|_| ()),
            crate::record::read_pixel_size(path).map(|_| ()),
            crate::read_sidecar(path).map(|_| ()),
        ];
        for r in others {
            if let Err(e) = r {
                one_line(e);
            }
        }
        crate::read_locs_csv(path).map(|_| ()).map_err(one_line)
    })?
}

/// A Picasso HDF5 table, read twice: alone (its metadata must be the
/// embedded `/metadata`) and with a sidecar `.yaml` giving the pixel size
/// (as smlm writes it), so that the rows are read whatever the file embeds.
pub fn table_hdf5(data: &[u8]) -> Result<(), String> {
    let alone = with_file("alone.hdf5", data, |path| {
        crate::read_picasso_hdf5(path).map(|_| ()).map_err(one_line)
    })?;
    let sidecar = scratch_dir()?.join("table.yaml");
    put(&sidecar, b"Pixelsize: 100.0\nWidth: 64\nHeight: 64\nFrames: 10\n")?;
    let with = with_file("table.hdf5", data, |path| {
        crate::read_picasso_hdf5(path).map(|_| ()).map_err(one_line)
    })?;
    let _ = fs::remove_file(&sidecar);
    with.or(alone)
}

/// A Parquet table.
#[cfg(feature = "parquet")]
pub fn table_parquet(data: &[u8]) -> Result<(), String> {
    with_file("table.parquet", data, |path| {
        crate::read_parquet_table(path).map(|_| ()).map_err(one_line)
    })?
}

/// A PSF calibration file (`smlm-psf` TOML).
pub fn psf_file(data: &[u8]) -> Result<(), String> {
    with_file("psf.toml", data, |path| {
        let psf = crate::read_psf(path).map_err(one_line)?;
        let _ = psf.models();
        Ok(())
    })?
}

/// A split-view registration file (`smlm-split` TOML).
pub fn split_file(data: &[u8]) -> Result<(), String> {
    with_file("split.toml", data, |path| {
        crate::read_split(path).map(|_| ()).map_err(one_line)
    })?
}

/// An entry function: one input in, Ok or a one-line error out.
pub type Entry = fn(&[u8]) -> Result<(), String>;

/// The entry function of each fuzz target, by the target's name.
pub fn target(name: &str) -> Option<Entry> {
    Some(match name {
        "tiff" => tiff,
        "ome" => ome,
        "camera" => camera,
        "table_csv" => table_csv,
        "table_hdf5" => table_hdf5,
        #[cfg(feature = "parquet")]
        "table_parquet" => table_parquet,
        "psf_file" => psf_file,
        "split_file" => split_file,
        "growing_tiff" => growing_tiff,
        "checkpoint" => checkpoint,
        _ => return None,
    })
}
