//! What a run read, fingerprinted for its record (`inputs:`), so that a
//! rerun can tell whether the movie, the camera maps, the PSF file or the
//! registration changed since.

use crate::RunSpec;
use anyhow::Result;
use smlm_core::FrameSource;
use smlm_io::record::{hash_files, Fnv1a, Value};
use std::path::Path;

/// The inputs of `spec` as they are now. A run takes them when it starts
/// (a file replaced or deleted during the run does not change what it
/// read); a live run (`spec.follow`) takes its movie's at the end, once it
/// is complete ([`movie_now`]).
///
/// `maps_hash`: [`crate::camera::camera_maps_hash`] of `spec.camera`, as the run read it.
pub fn fingerprint(spec: &RunSpec, maps_hash: &str) -> Result<Value> {
    let mut m = if spec.follow {
        Vec::new()
    } else {
        movie_entries(&spec.movie)?
    };
    m.push(("camera_maps_hash".to_string(), Value::Str(maps_hash.to_string())));
    if let Some(p) = &spec.psf {
        m.push(("psf_file_hash".into(), Value::Str(hash_files(std::slice::from_ref(p))?)));
    }
    if let Some(r) = &spec.registration {
        m.push((
            "registration_hash".into(),
            Value::Str(hash_files(std::slice::from_ref(r))?),
        ));
    }
    Ok(Value::Map(m))
}

/// `inputs` with the movie's entries first, as the file is now (a live
/// run's movie once it is complete); without them if it cannot be read
/// (a rerun then refuses: the movie is not known).
pub fn movie_now(inputs: &mut Value, movie: &Path) {
    let (Value::Map(m), Ok(now)) = (inputs, movie_entries(movie)) else {
        return;
    };
    m.retain(|(k, _)| !k.starts_with("movie_"));
    m.splice(0..0, now);
}

/// The movie's size in bytes and [`movie_hash`].
fn movie_entries(movie: &Path) -> Result<Vec<(String, Value)>> {
    Ok(vec![
        ("movie_bytes".to_string(), Value::Int(std::fs::metadata(movie)?.len())),
        ("movie_pages_hash".to_string(), Value::Str(movie_hash(movie)?)),
    ])
}

/// A hash of a movie's page count and its first and last pages' values.
fn movie_hash(path: &Path) -> Result<String> {
    let mut src = smlm_io::TiffSource::open(path)?;
    let n = src.len();
    let mut h = Fnv1a::new();
    h.eat(&(n as u64).to_le_bytes());
    let mut f = vec![0.0f32; src.width() * src.height()];
    for i in [0, n.saturating_sub(1)].into_iter().filter(|&i| i < n) {
        src.read(i, &mut f)?;
        for v in &f {
            h.eat(&v.to_bits().to_le_bytes());
        }
    }
    Ok(h.finish())
}

/// Which input of a record's `inputs` map differs from `now`'s, told as
/// a line for the user (None: all the same).
pub fn changed(recorded: &Value, now: &Value) -> Option<String> {
    let (Value::Map(a), Value::Map(b)) = (recorded, now) else {
        return Some("the record's `inputs` are not a map".into());
    };
    let what = |k: &str| match k {
        "movie_bytes" | "movie_pages_hash" => "the movie",
        "camera_maps_hash" => "the camera maps",
        "psf_file_hash" => "the PSF file",
        "registration_hash" => "the registration",
        _ => "an input",
    };
    for (k, v) in a {
        match b.iter().find(|(kb, _)| kb == k) {
            Some((_, w)) if w == v => {}
            _ => return Some(format!("{} changed since the run ({k} differs)", what(k))),
        }
    }
    b.iter()
        .find(|(k, _)| !a.iter().any(|(ka, _)| ka == k))
        .map(|(k, _)| format!("the record does not say what {} was (no {k})", what(k)))
}
