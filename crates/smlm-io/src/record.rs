//! The record of a run: a YAML file beside every table or movie smlm
//! writes (`locs.csv` → `locs.yaml`, `movie.tif` → `movie.yaml`), as
//! Picasso keeps its metadata beside its HDF5 files. It says what made the
//! file: smlm's version, the command line, the options, the camera (and a
//! hash of its maps), the pixel size under Picasso's key `Pixelsize` (nm),
//! and what the run did. `localize` reads a movie's record for its pixel size.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{AtomicFile, IoError};

/// A value of the record.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Str(String),
    Num(f64),
    Int(u64),
    Bool(bool),
    /// A nested mapping, in order.
    Map(Vec<(String, Value)>),
}

impl From<&str> for Value {
    fn from(s: &str) -> Self {
        Value::Str(s.to_string())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Self {
        Value::Str(s)
    }
}
impl From<f64> for Value {
    fn from(v: f64) -> Self {
        Value::Num(v)
    }
}
impl From<usize> for Value {
    fn from(v: usize) -> Self {
        Value::Int(v as u64)
    }
}
impl From<u64> for Value {
    fn from(v: u64) -> Self {
        Value::Int(v)
    }
}
impl From<bool> for Value {
    fn from(v: bool) -> Self {
        Value::Bool(v)
    }
}

/// An ordered set of keys and values, written as one YAML document.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Record {
    pub entries: Vec<(String, Value)>,
}

impl Record {
    pub fn new() -> Self {
        Record::default()
    }

    /// Appends `key: value`.
    pub fn set(&mut self, key: &str, value: impl Into<Value>) -> &mut Self {
        self.entries.push((key.to_string(), value.into()));
        self
    }

    /// The record as YAML (strings double-quoted and escaped, so any text
    /// round-trips; NaN and infinities as YAML's .nan / .inf).
    pub fn to_yaml(&self) -> String {
        let mut out = String::new();
        write_map(&mut out, &self.entries, 0);
        out
    }

    /// The value at `key` (a top-level key), if any.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// Reads a record that [`Record::write`] wrote (this YAML subset: block
    /// mappings indented by 2, double-quoted strings with these escapes,
    /// integers, floats, booleans, `.nan`/`.inf`, `{}`).
    pub fn read(path: &Path) -> Result<Record, IoError> {
        let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
            path: path.to_path_buf(),
            err,
        })?;
        Record::parse(&text).map_err(|detail| IoError::BadInput {
            path: path.to_path_buf(),
            detail,
        })
    }

    /// [`Record::read`] on text; Err: the line that does not parse, and why.
    pub fn parse(text: &str) -> Result<Record, String> {
        let lines: Vec<(usize, &str)> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
            .collect();
        let mut at = 0;
        let entries = parse_map(&lines, &mut at, 0)?;
        if at < lines.len() {
            return Err(format!("line {}: unexpected indentation", lines[at].0 + 1));
        }
        Ok(Record { entries })
    }

    /// Writes the record to `path` atomically.
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        let mut f = AtomicFile::create(path)?;
        f.write_all(self.to_yaml().as_bytes()).map_err(|e| f.write_err(e))?;
        f.commit()
    }
}

fn write_map(out: &mut String, entries: &[(String, Value)], indent: usize) {
    for (k, v) in entries {
        out.push_str(&" ".repeat(indent));
        out.push_str(&key(k));
        out.push(':');
        match v {
            Value::Map(m) if m.is_empty() => out.push_str(" {}\n"),
            Value::Map(m) => {
                out.push('\n');
                write_map(out, m, indent + 2);
            }
            v => {
                out.push(' ');
                out.push_str(&scalar(v));
                out.push('\n');
            }
        }
    }
}

/// The entries of the mapping at `indent` from `lines[*at]` on.
fn parse_map(lines: &[(usize, &str)], at: &mut usize, indent: usize) -> Result<Vec<(String, Value)>, String> {
    let mut out = Vec::new();
    while let Some(&(no, line)) = lines.get(*at) {
        let ind = line.len() - line.trim_start_matches(' ').len();
        if ind < indent {
            break;
        }
        if ind > indent {
            return Err(format!("line {}: unexpected indentation", no + 1));
        }
        let body = &line[ind..];
        let (k, rest) = split_key(body).ok_or_else(|| format!("line {}: expected `key: value`", no + 1))?;
        *at += 1;
        let rest = rest.trim();
        let v = if rest.is_empty() {
            Value::Map(parse_map(lines, at, indent + 2)?)
        } else if rest == "{}" {
            Value::Map(Vec::new())
        } else {
            parse_scalar(rest).map_err(|e| format!("line {}: {e}", no + 1))?
        };
        out.push((k, v));
    }
    Ok(out)
}

/// A line's key (plain or quoted) and the text after its colon.
fn split_key(body: &str) -> Option<(String, &str)> {
    if body.starts_with('"') {
        let (k, used) = unquote(body).ok()?;
        return body[used..].strip_prefix(':').map(|r| (k, r));
    }
    let (k, r) = body.split_once(':')?;
    Some((k.to_string(), r))
}

fn parse_scalar(s: &str) -> Result<Value, String> {
    if s.starts_with('"') {
        let (v, used) = unquote(s)?;
        if !s[used..].trim().is_empty() {
            return Err(format!("text after a quoted string: {s}"));
        }
        return Ok(Value::Str(v));
    }
    match s {
        "true" => return Ok(Value::Bool(true)),
        "false" => return Ok(Value::Bool(false)),
        ".nan" => return Ok(Value::Num(f64::NAN)),
        ".inf" => return Ok(Value::Num(f64::INFINITY)),
        "-.inf" => return Ok(Value::Num(f64::NEG_INFINITY)),
        _ => {}
    }
    if let Ok(i) = s.parse::<u64>() {
        return Ok(Value::Int(i));
    }
    s.parse::<f64>()
        .map(Value::Num)
        .map_err(|_| format!("not a string, number or boolean: {s}"))
}

/// The string a [`quote`]d text at the start of `s` holds, and the bytes it takes.
fn unquote(s: &str) -> Result<(String, usize), String> {
    let mut out = String::new();
    let mut it = s.char_indices().skip(1);
    while let Some((i, c)) = it.next() {
        match c {
            '"' => return Ok((out, i + 1)),
            '\\' => match it.next().map(|(_, c)| c) {
                Some('"') => out.push('"'),
                Some('\\') => out.push('\\'),
                Some('n') => out.push('\n'),
                Some('t') => out.push('\t'),
                Some('r') => out.push('\r'),
                Some('x') => {
                    let h: String = (0..2).filter_map(|_| it.next().map(|(_, c)| c)).collect();
                    let v = u32::from_str_radix(&h, 16).map_err(|_| format!("bad escape \\x{h}"))?;
                    out.push(char::from_u32(v).ok_or("bad escape")?);
                }
                other => return Err(format!("bad escape in a string: \\{}", other.unwrap_or(' '))),
            },
            c => out.push(c),
        }
    }
    Err("a string without its closing quote".into())
}

/// A plain key where it is safe (letters, digits, `_`, `-`, `.`), else quoted.
fn key(k: &str) -> String {
    let plain = !k.is_empty()
        && k.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && k.starts_with(|c: char| c.is_ascii_alphabetic());
    if plain {
        k.to_string()
    } else {
        quote(k)
    }
}

fn scalar(v: &Value) -> String {
    match v {
        Value::Str(s) => quote(s),
        Value::Int(i) => i.to_string(),
        Value::Bool(b) => b.to_string(),
        Value::Num(x) if x.is_nan() => ".nan".into(),
        Value::Num(x) if x.is_infinite() => if *x > 0.0 { ".inf" } else { "-.inf" }.into(),
        Value::Num(x) => {
            // Shortest text that reads back as the same f64; always a float.
            let s = format!("{x:?}");
            s.replace("inf", ".inf")
        }
        Value::Map(_) => String::new(),
    }
}

fn quote(s: &str) -> String {
    let mut q = String::with_capacity(s.len() + 2);
    q.push('"');
    for c in s.chars() {
        match c {
            '"' => q.push_str("\\\""),
            '\\' => q.push_str("\\\\"),
            '\n' => q.push_str("\\n"),
            '\t' => q.push_str("\\t"),
            '\r' => q.push_str("\\r"),
            c if (c as u32) < 0x20 || c == '\u{7f}' => q.push_str(&format!("\\x{:02x}", c as u32)),
            c => q.push(c),
        }
    }
    q.push('"');
    q
}

/// The record beside a file: the same stem with `.yaml`.
pub fn sidecar_path(file: &Path) -> PathBuf {
    file.with_extension("yaml")
}

/// The pixel size (nm) of a record's top-level `Pixelsize` key, or None if
/// the record has none. A record that cannot be read is an error.
pub fn read_pixel_size(path: &Path) -> Result<Option<f64>, IoError> {
    let text = std::fs::read_to_string(path).map_err(|err| IoError::Read {
        path: path.to_path_buf(),
        err,
    })?;
    for line in text.lines() {
        let Some(v) = line.strip_prefix("Pixelsize:") else {
            continue;
        };
        let v = v.split('#').next().unwrap_or("").trim().trim_matches('"');
        return match v.parse::<f64>() {
            Ok(p) if p > 0.0 && p.is_finite() => Ok(Some(p)),
            _ => Err(IoError::BadInput {
                path: path.to_path_buf(),
                detail: format!("Pixelsize must be a positive number of nm, got \"{v}\""),
            }),
        };
    }
    Ok(None)
}

/// Whether the record at `path` is a localization run's record of the
/// table `table` (its top-level `table:` names a file of that name), so a
/// new run on that table may replace it. A record that cannot be read is not.
pub fn is_record_of(path: &Path, table: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(path) else {
        return false;
    };
    let Some(name) = table.file_name() else {
        return false;
    };
    text.lines()
        .filter_map(|l| l.strip_prefix("table:"))
        .map(|v| v.trim().trim_matches('"').replace("\\\"", "\"").replace("\\\\", "\\"))
        .any(|v| Path::new(&v).file_name() == Some(name))
}

/// A 64-bit FNV-1a hash (hex) of the files that exist among `paths`, in
/// order, each with its name: it changes when any map changes.
pub fn hash_files(paths: &[PathBuf]) -> Result<String, IoError> {
    let mut h = Fnv1a::new();
    for p in paths {
        if !p.exists() {
            continue;
        }
        let bytes = std::fs::read(p).map_err(|err| IoError::Read { path: p.clone(), err })?;
        h.eat(p.file_name().map(|n| n.as_encoded_bytes()).unwrap_or_default());
        h.eat(&bytes);
    }
    Ok(h.finish())
}

/// The 64-bit FNV-1a hash of the run records (an identity check, not
/// cryptography), written `fnv1a64:` and 16 hex digits.
pub struct Fnv1a(u64);

impl Fnv1a {
    pub fn new() -> Fnv1a {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }

    pub fn eat(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    pub fn finish(&self) -> String {
        format!("fnv1a64:{:016x}", self.0)
    }
}

impl Default for Fnv1a {
    fn default() -> Self {
        Fnv1a::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_record_reads_back_as_it_was() {
        let mut r = Record::new();
        r.set("s", "a \"quoted\" \\ back\nslash\t\u{1}é")
            .set("n", 0.1 + 0.2)
            .set("big", 1e300)
            .set("i", u64::MAX)
            .set("b", true)
            .set("inf", f64::NEG_INFINITY)
            .set(
                "m",
                Value::Map(vec![
                    ("x".into(), Value::Map(vec![("deep".into(), Value::Int(1))])),
                    ("key with space".into(), Value::Str(String::new())),
                    ("e".into(), Value::Map(vec![])),
                ]),
            )
            .set("after", 2usize);
        let back = Record::parse(&r.to_yaml()).unwrap();
        assert_eq!(back, r);
        // NaN is not equal to itself: checked apart.
        let nan = Record::parse("x: .nan\n").unwrap();
        assert!(matches!(nan.get("x"), Some(Value::Num(v)) if v.is_nan()));
        for bad in ["x: \"open\n", "  x: 1\n", "x 1\n", "x: [1]\n", "x: \"a\" b\n"] {
            assert!(Record::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn yaml_quotes_strings_and_nests_maps() {
        let mut r = Record::new();
        r.set("smlm", "0.1.0")
            .set("command", "smlm localize \"a b.tif\" --out x\\y")
            .set("Pixelsize", 70.0)
            .set("frames", 12usize)
            .set("keep_failed", false)
            .set("nan", f64::NAN)
            .set("dropped", Value::Map(vec![("at_bound".into(), Value::Int(3))]))
            .set("empty", Value::Map(vec![]));
        let y = r.to_yaml();
        assert_eq!(
            y,
            "smlm: \"0.1.0\"\ncommand: \"smlm localize \\\"a b.tif\\\" --out x\\\\y\"\nPixelsize: 70.0\nframes: 12\n\
             keep_failed: false\nnan: .nan\ndropped:\n  at_bound: 3\nempty: {}\n"
        );
    }

    #[test]
    fn pixel_size_reads_back_and_bad_values_are_errors() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("movie.yaml");
        let mut r = Record::new();
        r.set("Frames", 3usize).set("Pixelsize", 108.5);
        r.write(&p).unwrap();
        assert_eq!(read_pixel_size(&p).unwrap(), Some(108.5));
        std::fs::write(&p, "Frames: 3\n").unwrap();
        assert_eq!(read_pixel_size(&p).unwrap(), None);
        std::fs::write(&p, "Pixelsize: -4\n").unwrap();
        assert!(read_pixel_size(&p).unwrap_err().to_string().contains("Pixelsize"));
        assert_eq!(sidecar_path(Path::new("a/locs.csv")), Path::new("a/locs.yaml"));
    }
}
