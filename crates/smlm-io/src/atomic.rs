//! Write-to-temp-then-rename, so that a failed run never leaves a
//! half-written output behind.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::IoError;

/// Distinguishes the temporary files of one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Buffer size of the writer (bytes).
const BUF_BYTES: usize = 1 << 20;

/// An output file that appears at its path only on [`AtomicFile::commit`].
///
/// The data goes to `.<name>.tmp-<pid>-<n>` in the same directory (so the
/// final rename stays on one file system); dropping the value without
/// committing deletes that temporary file.
#[derive(Debug)]
pub struct AtomicFile {
    // Field order matters: the file is closed before the guard deletes it.
    file: BufWriter<File>,
    guard: TempGuard,
    dest: PathBuf,
}

/// Deletes the temporary file on drop unless disarmed.
#[derive(Debug)]
struct TempGuard {
    tmp: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

impl AtomicFile {
    /// Opens a temporary file next to `path`. Fails right away when the
    /// directory is missing or not writable, or when `path` has no file name.
    pub fn create(path: &Path) -> Result<AtomicFile, IoError> {
        let name = path.file_name().ok_or_else(|| IoError::Create {
            path: path.to_path_buf(),
            err: io::Error::new(io::ErrorKind::InvalidInput, "the path has no file name"),
        })?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        // Renaming over a device, a directory or a pipe would replace it.
        // (A symbolic link would be replaced by the file, its target left as it was.)
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            let t = meta.file_type();
            if !t.is_file() {
                let what = if t.is_symlink() {
                    match std::fs::read_link(path) {
                        Ok(to) => format!(
                            "it is a symbolic link to {}: give that path, or remove the link",
                            to.display()
                        ),
                        Err(_) => "it is a symbolic link: give the path it leads to, or remove the link".into(),
                    }
                } else if t.is_dir() {
                    "it is a directory".into()
                } else {
                    "it exists and is not a regular file (a device, pipe or socket)".into()
                };
                return Err(IoError::Create {
                    path: path.to_path_buf(),
                    err: io::Error::new(io::ErrorKind::InvalidInput, what),
                });
            }
        }
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp_name = format!(".{}.tmp-{}-{}", name.to_string_lossy(), std::process::id(), n);
        let tmp = dir.join(tmp_name);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|err| IoError::Create {
                path: path.to_path_buf(),
                err,
            })?;
        Ok(AtomicFile {
            file: BufWriter::with_capacity(BUF_BYTES, file),
            guard: TempGuard { tmp, armed: true },
            dest: path.to_path_buf(),
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.dest
    }

    /// The buffered writer of the temporary file (it can also seek).
    pub fn writer(&mut self) -> &mut BufWriter<File> {
        &mut self.file
    }

    /// Turns an `io::Error` into an [`IoError::Write`] naming the final path.
    pub fn write_err(&self, err: io::Error) -> IoError {
        IoError::Write {
            path: self.dest.clone(),
            err,
        }
    }

    /// Flushes, syncs and renames the temporary file onto the final path.
    /// On error the temporary file is deleted and `path` is left untouched.
    pub fn commit(self) -> Result<(), IoError> {
        let AtomicFile { file, mut guard, dest } = self;
        let werr = |err| IoError::Write {
            path: dest.clone(),
            err,
        };
        let file = file.into_inner().map_err(|e| werr(e.into_error()))?;
        file.sync_all().map_err(werr)?;
        drop(file);
        fs::rename(&guard.tmp, &dest).map_err(werr)?;
        guard.armed = false;
        sync_dir_of(&dest);
        Ok(())
    }
}

/// Syncs the directory holding `path`, so that a rename onto it survives a
/// crash of the machine, not only of the process. Best effort: some file
/// systems cannot sync a directory, and the file itself is already synced.
pub fn sync_dir_of(path: &Path) {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.write(buf)
    }
    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.file.write_all(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}
