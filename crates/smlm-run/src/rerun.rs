//! `smlm rerun`: a run replayed from its record. The record's `run:` map
//! is the run's spec (paths absolute); its `inputs:` say what the run read.
//! A movie, camera, PSF file or registration that changed since is refused:
//! the table would not be the same.

use crate::{Events, RunSpec};
use anyhow::{bail, Result};
use smlm_io::Record;
use std::path::{Path, PathBuf};

/// The spec of the run `record` describes, with its table at `out` (None:
/// the recorded table), on the finished movie (not resumed, not live).
pub fn spec_of(record: &Path, out: Option<&Path>) -> Result<RunSpec> {
    let rec = Record::read(record)?;
    let Some(v) = rec.get("run") else {
        bail!(
            "{} has no `run` map: it is not the record of a localization, or an earlier smlm wrote it (run the command in its `command:` line again)",
            record.display()
        );
    };
    let mut spec = RunSpec::from_value(v).map_err(|e| anyhow::anyhow!("{}: {e}", record.display()))?;
    let Some(recorded) = rec.get("inputs") else {
        bail!("{} has no `inputs` map to check the files against", record.display());
    };
    // (A live run's record holds its finished movie's fingerprint.)
    spec.follow = false;
    let now = crate::inputs::fingerprint(&spec, &crate::camera::camera_maps_hash(&spec.camera)?)?;
    if let Some(why) = crate::inputs::changed(recorded, &now) {
        bail!("{}: {why}; the table would not be the same", record.display());
    }
    if let Some(o) = out {
        spec.out = PathBuf::from(o);
    }
    spec.resume = false;
    Ok(spec)
}

/// Replays the run `record` describes ([`spec_of`]), writing its table at
/// `out` (None: the recorded table) and that table's record.
pub fn rerun(record: &Path, out: Option<&Path>, command: &str, ev: &mut dyn Events) -> Result<()> {
    let spec = spec_of(record, out)?;
    crate::localize(&spec, command, ev)
}
