//! Options by their long names (`threshold`, `roi_origin`), each a flag or
//! a text as it would be typed: how the Python package's keywords become a
//! spec ([`RunSpec::from_options`], [`crate::simulate::SimSpec::set`]),
//! with the value parsers the command line uses too, and its rules of
//! which options need or exclude which.

use crate::spec::{parse_background, parse_estimator, parse_model, parse_split, Fwhm, RunSpec};
use std::path::PathBuf;
use std::str::FromStr;

/// One option's value: a flag (Python's True/False) or text (a number, a
/// name, `X,Y`, a path).
#[derive(Debug, Clone, PartialEq)]
pub enum Opt {
    Flag(bool),
    Text(String),
}

impl Opt {
    /// The flag's value. Err: a text given to a flag.
    pub fn flag(&self, name: &str) -> Result<bool, String> {
        match self {
            Opt::Flag(b) => Ok(*b),
            Opt::Text(t) => Err(format!("'{name}' is a flag: True or False, got '{t}'")),
        }
    }

    /// The text. Err: a flag given to an option that takes a value.
    pub fn text(&self, name: &str) -> Result<&str, String> {
        match self {
            Opt::Text(t) => Ok(t),
            Opt::Flag(_) => Err(format!("'{name}' takes a value, not True or False")),
        }
    }

    /// The text parsed as `T` (a number), with `what` it should be in the error.
    pub fn parsed<T: FromStr>(&self, name: &str, what: &str) -> Result<T, String> {
        let t = self.text(name)?;
        t.trim()
            .parse()
            .map_err(|_| format!("invalid value '{t}' for '{name}': expected {what}"))
    }

    /// A number (f64).
    pub fn number(&self, name: &str) -> Result<f64, String> {
        self.parsed(name, "a number")
    }

    /// A whole number ≥ 0.
    pub fn whole<T: FromStr>(&self, name: &str) -> Result<T, String> {
        self.parsed(name, "a whole number")
    }

    /// The text through a value parser (`parse_origin`, `parse_fwhm`…).
    pub fn with<T>(&self, name: &str, parse: impl Fn(&str) -> Result<T, String>) -> Result<T, String> {
        let t = self.text(name)?;
        parse(t).map_err(|e| format!("invalid value '{t}' for '{name}': {e}"))
    }

    /// Numbers separated by commas.
    pub fn numbers(&self, name: &str) -> Result<Vec<f64>, String> {
        self.with(name, |t| {
            t.split(',')
                .map(|r| {
                    r.trim()
                        .parse::<f64>()
                        .map_err(|_| "expected numbers separated by commas".to_string())
                })
                .collect()
        })
    }
}

/// "X,Y" as two whole pixel numbers (a sensor position: column, row).
pub fn parse_origin(s: &str) -> Result<(usize, usize), String> {
    parse_pair(s, &[','], "X,Y (column,row)")
}

/// "A<sep>B" as two whole numbers; `what` names them in the error ("X,Y").
fn parse_pair<T: std::str::FromStr>(s: &str, sep: &[char], what: &str) -> Result<(T, T), String> {
    let (a, b) = s.split_once(sep).ok_or_else(|| format!("expected {what}, got '{s}'"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<T>()
            .map_err(|_| format!("expected {what} as whole pixel numbers, got '{s}'"))
    };
    Ok((p(a)?, p(b)?))
}

/// "DX,DY" as two finite numbers (a shift, px).
pub fn parse_shift(s: &str) -> Result<(f64, f64), String> {
    let bad = || format!("expected DX,DY (px), got '{s}'");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let p = |v: &str| v.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(bad);
    Ok((p(a)?, p(b)?))
}

/// "DX,DY" as two whole numbers (a pixel offset).
pub fn parse_offset(s: &str) -> Result<(i64, i64), String> {
    parse_pair(s, &[','], "DX,DY")
}

/// "WxH" (a frame size, px; 1 to 16384 a side).
pub fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = parse_pair::<usize>(s, &['x', 'X'], "WxH")?;
    if w == 0 || h == 0 || w > 16384 || h > 16384 {
        return Err(format!("frame size must be 1 to 16384 px per side, got {w}x{h}"));
    }
    Ok((w, h))
}

/// A number, or LO:HI (a range).
pub fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let p = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("expected a number or LO:HI, got '{s}'"))
    };
    match s.split_once(':') {
        Some((a, b)) => Ok((p(a)?, p(b)?)),
        None => {
            let v = p(s)?;
            Ok((v, v))
        }
    }
}

/// A PSF FWHM: `auto` or a positive number of nm (≤ 10⁶).
pub fn parse_fwhm(s: &str) -> Result<Fwhm, String> {
    if s.trim().eq_ignore_ascii_case("auto") {
        return Ok(Fwhm::Auto);
    }
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 1e6 => Ok(Fwhm::Nm(v)),
        _ => Err(format!(
            "expected a PSF FWHM in nm (a positive number) or auto, got '{s}'"
        )),
    }
}

/// Each (option, value, minimum) must be finite, ≥ its minimum and ≤ `max`.
pub fn check_numbers(items: &[(&str, f64, f64)], max: f64) -> anyhow::Result<()> {
    for &(name, v, min) in items {
        if !(v.is_finite() && v >= min && v <= max) {
            let kind = if min > 0.0 { "positive" } else { "non-negative" };
            let limit = if max.is_finite() {
                format!(" up to {max:e}")
            } else {
                String::new()
            };
            anyhow::bail!("{name} must be a {kind} number{limit}, got {v}");
        }
    }
    Ok(())
}

/// Options of `smlm localize` that need another one given (clap's
/// `requires` of the command line's parser).
const RUN_REQUIRES: [(&str, &str); 7] = [
    ("model", "psf"),
    ("split", "registration"),
    ("registration", "split"),
    ("dyes", "split"),
    ("max_emitters", "multi_emitter"),
    ("emitter_threshold", "multi_emitter"),
    ("idle", "follow"),
];

/// Pairs of `smlm localize` options that exclude each other.
const RUN_CONFLICTS: [(&str, &str); 6] = [
    ("psf", "psf_fwhm"),
    ("split", "psf"),
    ("split", "background"),
    ("resume", "split"),
    ("follow", "split"),
    ("edge_sigma", "split"),
];

/// Checks `requires`/`conflicts` rules on the options given (a flag given
/// False counts as not given).
pub fn check_rules(given: &[&str], requires: &[(&str, &str)], conflicts: &[(&str, &str)]) -> Result<(), String> {
    let has = |n: &str| given.contains(&n);
    for &(a, b) in requires {
        if has(a) && !has(b) {
            return Err(format!("'{a}' needs '{b}' too"));
        }
    }
    for &(a, b) in conflicts {
        if has(a) && has(b) {
            return Err(format!("'{a}' cannot be used with '{b}'"));
        }
    }
    Ok(())
}

impl RunSpec {
    /// A run of `movie` with `camera` into `out`, its other options given
    /// by name (`options`: Python's keywords); the rest at their defaults.
    /// Err: one line naming the option.
    pub fn from_options(
        movie: impl Into<PathBuf>,
        camera: impl Into<PathBuf>,
        out: impl Into<PathBuf>,
        options: &[(String, Opt)],
    ) -> Result<RunSpec, String> {
        let mut s = RunSpec::new(movie, camera, out);
        let mut given = Vec::new();
        for (name, v) in options {
            s.set(name, v)?;
            if *v != Opt::Flag(false) {
                given.push(name.as_str());
            }
        }
        check_rules(&given, &RUN_REQUIRES, &RUN_CONFLICTS)?;
        Ok(s)
    }

    /// Sets the option `name` (its long name with `_`). Err: an unknown
    /// name, or a value it cannot take.
    pub fn set(&mut self, name: &str, v: &Opt) -> Result<(), String> {
        let n = name;
        match n {
            "movie" | "camera" | "out" => {
                return Err(format!(
                    "'{n}' is not an option here (it is an argument of the call itself)"
                ))
            }
            "pixel_size" => self.pixel_size = Some(v.number(n)?),
            "roi_origin" => self.roi_origin = Some(v.with(n, parse_origin)?),
            "psf" => self.psf = Some(v.text(n)?.into()),
            "model" => self.model = Some(v.with(n, parse_model)?),
            "channel" => self.channel = Some(v.whole(n)?),
            "slice" => self.slice = Some(v.whole(n)?),
            "uncorrected" => self.uncorrected = v.flag(n)?,
            "threshold" => self.threshold = v.number(n)?,
            "roi_half_size" => self.roi_half_size = Some(v.whole(n)?),
            "min_distance" => self.min_distance = Some(v.whole(n)?),
            "psf_fwhm" => self.psf_fwhm = v.with(n, parse_fwhm)?,
            "estimator" => self.estimator = v.with(n, parse_estimator)?,
            "background" => self.background = v.with(n, parse_background)?,
            "keep_failed" => self.keep_failed = v.flag(n)?,
            "max_iterations" => self.max_iterations = v.whole(n)?,
            "threads" => self.threads = Some(v.whole(n)?),
            "split" => self.split = Some(v.with(n, parse_split)?),
            "registration" => self.registration = Some(v.text(n)?.into()),
            "dyes" => self.dyes = v.numbers(n)?,
            "multi_emitter" => self.multi_emitter = v.flag(n)?,
            "max_emitters" => self.max_emitters = v.whole(n)?,
            "emitter_threshold" => self.emitter_threshold = v.number(n)?,
            "resume" => self.resume = v.flag(n)?,
            "follow" => self.follow = v.flag(n)?,
            "idle" => self.idle = v.number(n)?,
            "edge_sigma" => self.edge_sigma = Some(v.number(n)?),
            _ => {
                return Err(format!(
                    "unexpected option '{n}' (the options are those of `smlm localize --help`)"
                ))
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use smlm_fit::EstimatorKind;

    fn t(s: &str) -> Opt {
        Opt::Text(s.into())
    }

    #[test]
    fn options_by_name_set_the_spec_and_name_themselves_in_errors() {
        let o =
            |v: &[(&str, Opt)]| -> Vec<(String, Opt)> { v.iter().map(|(k, v)| (k.to_string(), v.clone())).collect() };
        let s = RunSpec::from_options(
            "m.tif",
            "cam",
            "o.csv",
            &o(&[
                ("threshold", t("4.5")),
                ("roi_origin", t("3, 4")),
                ("psf_fwhm", t("300")),
                ("estimator", t("wls")),
                ("background", t("temporal:5")),
                ("uncorrected", Opt::Flag(true)),
                ("multi_emitter", Opt::Flag(true)),
                ("max_emitters", t("4")),
            ]),
        )
        .unwrap();
        assert_eq!(s.threshold, 4.5);
        assert_eq!(s.roi_origin, Some((3, 4)));
        assert_eq!(s.psf_fwhm, Fwhm::Nm(300.0));
        assert_eq!(s.estimator, EstimatorKind::Wls);
        assert!(s.uncorrected && s.multi_emitter);
        assert_eq!(s.max_emitters, 4);
        let err = |v: &[(&str, Opt)]| RunSpec::from_options("m", "c", "o", &o(v)).unwrap_err();
        assert!(err(&[("threshold", t("abc"))]).contains("'threshold'"));
        assert!(err(&[("no_such_option", t("1"))]).contains("'no_such_option'"));
        assert!(err(&[("uncorrected", t("yes"))]).contains("flag"));
        assert!(err(&[("threshold", Opt::Flag(true))]).contains("takes a value"));
        assert!(err(&[("max_emitters", t("4"))]).contains("'multi_emitter'"));
        assert!(err(&[("psf", t("p.toml")), ("psf_fwhm", t("300"))]).contains("cannot be used"));
        assert!(err(&[("out", t("x.csv"))]).contains("argument"));
        // A flag given False is not given: its rules do not apply.
        assert!(RunSpec::from_options("m", "c", "o", &o(&[("follow", Opt::Flag(false))])).is_ok());
    }
}
