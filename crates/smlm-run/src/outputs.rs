//! Output paths checked before any work: a table must not replace its
//! input movie or table, a camera file, or another table's record.

use anyhow::{bail, Context, Result};
use std::path::Path;

/// Whether two paths name one existing file.
pub fn same_file(a: &Path, b: &Path) -> bool {
    matches!((std::fs::canonicalize(a), std::fs::canonicalize(b)), (Ok(x), Ok(y)) if x == y)
}

/// Refuses an output table that would replace its input table.
pub fn check_table_output(out: &Path, input: &Path) -> Result<()> {
    if same_file(out, input) {
        bail!("--out {} is the input table; choose another file", out.display());
    }
    Ok(())
}

/// Refuses an output path that would replace the input movie or a file of
/// the camera directory.
pub fn check_output(out: &Path, movie: &Path, camera: &Path) -> Result<()> {
    if same_file(out, movie) {
        bail!("--out {} is the input movie; choose another file", out.display());
    }
    // The table's run record goes beside it as <stem>.yaml.
    let record = smlm_io::record::sidecar_path(out);
    if record == out {
        bail!(
            "--out {} would be replaced by its own run record ({}); give the table another extension, e.g. .csv",
            out.display(),
            record.display()
        );
    }
    // (Only a record that is there and is not this table's own earlier one.)
    let movie_record = smlm_io::record::sidecar_path(movie);
    if (record == movie_record || same_file(&record, &movie_record))
        && std::fs::symlink_metadata(&record).is_ok()
        && !smlm_io::record::is_record_of(&record, out)
    {
        bail!(
            "--out {}: its run record {} would replace the movie's record; choose another name",
            out.display(),
            record.display()
        );
    }
    if let Ok(m) = std::fs::symlink_metadata(&record) {
        if m.is_dir() {
            bail!(
                "--out {}: its run record {} is a directory; choose another name",
                out.display(),
                record.display()
            );
        }
        // locs.csv and locs.hdf5 share locs.yaml: a second table of the
        // same stem would replace the first one's record (and Picasso's
        // metadata of an .hdf5).
        if !smlm_io::record::is_record_of(&record, out) {
            let other = ["csv", "hdf5", "h5", "parquet"]
                .iter()
                .map(|e| out.with_extension(e))
                .find(|t| t != out && t.exists());
            if let Some(t) = other {
                bail!(
                    "--out {}: its run record {} is the record of {}; choose another name (the two tables would share it)",
                    out.display(),
                    record.display(),
                    t.display()
                );
            }
        }
    }
    for name in smlm_io::camera_dir::FILES {
        if same_file(out, &camera.join(name)) {
            bail!(
                "--out {} would replace the camera's {name}; choose another file",
                out.display()
            );
        }
    }
    Ok(())
}

/// Creates the directory an output file goes into (as `simulate` and
/// `calibrate` create theirs).
pub fn create_parent(out: &Path) -> Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create the directory {}", dir.display()))?;
    }
    Ok(())
}
