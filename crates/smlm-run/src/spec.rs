//! What one localization run is asked to do: the movie and its pages, the
//! camera, the PSF, the estimator and background, detection, joint fits,
//! the split view and the output. The CLI builds a [`RunSpec`] from its
//! flags and the Python package from its keywords; [`crate::localize`]
//! runs it.

use smlm_core::SplitLayout;
use smlm_fit::EstimatorKind;
use smlm_pipeline::BackgroundMode;
use std::path::PathBuf;

/// One `smlm localize` run (the fields are its options, by their long names).
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// The movie: a multi-page TIFF or BigTIFF.
    pub movie: PathBuf,
    /// The camera directory (camera.toml and maps).
    pub camera: PathBuf,
    /// Pixel size in the sample (nm); None: the movie's metadata or record.
    pub pixel_size: Option<f64>,
    /// The output table (.csv, .hdf5/.h5, .parquet); its record goes beside it.
    pub out: PathBuf,
    /// Sensor position (column, row; px) of the movie's top-left pixel;
    /// None: the movie's metadata, else 0,0.
    pub roi_origin: Option<(usize, usize)>,
    /// A 3-D PSF calibration (smlm-psf TOML) instead of a 2-D width.
    pub psf: Option<PathBuf>,
    /// Which model of the `psf` file (None: the file's own default).
    pub model: Option<Model3d>,
    /// Channel (1-based) of an ImageJ hyperstack.
    pub channel: Option<usize>,
    /// Z slice (1-based) of an ImageJ hyperstack.
    pub slice: Option<usize>,
    /// Median offset and read noise, no flat field (the paper's fallback).
    pub uncorrected: bool,
    /// Detection threshold (SNR of the difference-of-Gaussians response).
    pub threshold: f64,
    /// Fit ROI half size (px); None: from the PSF.
    pub roi_half_size: Option<usize>,
    /// Minimum distance between candidates (px); None: 3, or 1 for joint fits.
    pub min_distance: Option<usize>,
    /// The 2-D PSF's FWHM: measured on the movie, or given (nm).
    pub psf_fwhm: Fwhm,
    pub estimator: EstimatorKind,
    pub background: BackgroundMode,
    /// Write untrusted and failed fits too (flagged).
    pub keep_failed: bool,
    /// Iteration cap of the Levenberg–Marquardt solver.
    pub max_iterations: u32,
    /// Worker threads; None: all cores.
    pub threads: Option<usize>,
    /// A split view's layout (two channels on one chip).
    pub split: Option<SplitLayout>,
    /// The split view's channel registration (smlm-split TOML).
    pub registration: Option<PathBuf>,
    /// The dyes' split ratios N₂/(N₁+N₂).
    pub dyes: Vec<f64>,
    /// Fit overlapping spots jointly.
    pub multi_emitter: bool,
    /// The most emitters in one joint fit.
    pub max_emitters: usize,
    /// The cost (χ² or deviance) an emitter must be worth to be kept.
    pub emitter_threshold: f64,
    /// Continue an interrupted run from its partial table.
    pub resume: bool,
    /// Localize a movie still being written.
    pub follow: bool,
    /// With `follow`: the movie is complete after this many seconds without a frame.
    pub idle: f64,
    /// σ (px) of fits of spots the frame edge cuts; None: measured.
    pub edge_sigma: Option<f64>,
}

impl RunSpec {
    /// A run of `movie` with `camera` into `out` with every other option
    /// at `smlm localize`'s default.
    pub fn new(movie: impl Into<PathBuf>, camera: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        RunSpec {
            movie: movie.into(),
            camera: camera.into(),
            pixel_size: None,
            out: out.into(),
            roi_origin: None,
            psf: None,
            model: None,
            channel: None,
            slice: None,
            uncorrected: false,
            threshold: 5.0,
            roi_half_size: None,
            min_distance: None,
            psf_fwhm: Fwhm::Auto,
            estimator: EstimatorKind::Mle,
            background: BackgroundMode::Constant,
            keep_failed: false,
            max_iterations: 100,
            threads: None,
            split: None,
            registration: None,
            dyes: Vec::new(),
            multi_emitter: false,
            max_emitters: 8,
            emitter_threshold: smlm_pipeline::multi::CHI2_3DOF_999,
            resume: false,
            follow: false,
            idle: 10.0,
            edge_sigma: None,
        }
    }
}

/// The model of a 3-D PSF file a run fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model3d {
    /// The astigmatic Gaussian (defocus curves σx(z), σy(z)).
    Astig,
    /// The cubic spline of the measured PSF.
    Spline,
}

impl Model3d {
    /// The model's name in a PSF file (`model = "…"`).
    pub fn file_name(self) -> &'static str {
        match self {
            Model3d::Astig => "astigmatic",
            Model3d::Spline => "spline",
        }
    }
}

/// A PSF FWHM: measured on the movie, or given in nm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fwhm {
    Auto,
    Nm(f64),
}

impl Fwhm {
    /// The given width (nm), None for `auto`.
    pub fn given_nm(self) -> Option<f64> {
        match self {
            Fwhm::Auto => None,
            Fwhm::Nm(v) => Some(v),
        }
    }
}

impl std::fmt::Display for Fwhm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fwhm::Auto => f.write_str("auto"),
            Fwhm::Nm(v) => write!(f, "{v:?}"),
        }
    }
}

/// A background model from its name: `constant`, `plane`, or
/// `temporal[:FRAMES]` (±FRAMES frames, default 10).
pub fn parse_background(s: &str) -> Result<BackgroundMode, String> {
    use BackgroundMode as B;
    match s.split_once(':') {
        None if s == "constant" => Ok(B::Constant),
        None if s == "plane" => Ok(B::Plane),
        None if s == "temporal" => Ok(B::Temporal { half_window: 10 }),
        Some(("temporal", n)) => match n.trim().parse::<usize>() {
            Ok(k) if (1..=1000).contains(&k) => Ok(B::Temporal { half_window: k }),
            _ => Err(format!("temporal:FRAMES takes 1 to 1000 frames, got '{n}'")),
        },
        _ => Err(format!("expected constant, plane or temporal[:FRAMES], got '{s}'")),
    }
}

/// A 3-D PSF file's model by its `--model` value: `astig` or `spline`.
pub fn parse_model(s: &str) -> Result<Model3d, String> {
    Model3d::parse(s).ok_or_else(|| format!("expected astig or spline, got '{s}'"))
}

/// An estimator by name: `mle` or `wls`.
pub fn parse_estimator(s: &str) -> Result<EstimatorKind, String> {
    match s {
        "mle" => Ok(EstimatorKind::Mle),
        "wls" => Ok(EstimatorKind::Wls),
        _ => Err(format!("expected mle or wls, got '{s}'")),
    }
}

/// A split view's layout by name: `left-right` or `top-bottom`.
pub fn parse_split(s: &str) -> Result<SplitLayout, String> {
    SplitLayout::parse(s).ok_or_else(|| format!("expected left-right or top-bottom, got '{s}'"))
}

use smlm_io::record::Value;

impl RunSpec {
    /// The spec with its paths made absolute (against the working
    /// directory; links kept), as its record keeps it: a rerun from
    /// another directory reads the same files.
    pub fn absolute(&self) -> RunSpec {
        let abs = |p: &std::path::Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        RunSpec {
            movie: abs(&self.movie),
            camera: abs(&self.camera),
            out: abs(&self.out),
            psf: self.psf.as_deref().map(abs),
            registration: self.registration.as_deref().map(abs),
            ..self.clone()
        }
    }

    /// The spec as a run record's map (`run:`): every option, None ones
    /// left out; read back by [`RunSpec::from_value`].
    pub fn to_value(&self) -> Value {
        let mut m: Vec<(String, Value)> = Vec::new();
        let mut put = |k: &str, v: Value| m.push((k.to_string(), v));
        let path = |p: &std::path::Path| Value::Str(p.display().to_string());
        put("movie", path(&self.movie));
        put("camera", path(&self.camera));
        put("out", path(&self.out));
        if let Some(p) = self.pixel_size {
            put("pixel_size_nm", Value::Num(p));
        }
        if let Some((x, y)) = self.roi_origin {
            put("roi_origin_px", Value::Str(format!("{x},{y}")));
        }
        if let Some(p) = &self.psf {
            put("psf", path(p));
        }
        if let Some(mo) = self.model {
            put("model", Value::Str(mo.option_name().into()));
        }
        if let Some(c) = self.channel {
            put("channel", Value::Int(c as u64));
        }
        if let Some(z) = self.slice {
            put("slice", Value::Int(z as u64));
        }
        put("uncorrected", Value::Bool(self.uncorrected));
        put("threshold_snr", Value::Num(self.threshold));
        if let Some(h) = self.roi_half_size {
            put("roi_half_size_px", Value::Int(h as u64));
        }
        if let Some(d) = self.min_distance {
            put("min_distance_px", Value::Int(d as u64));
        }
        put(
            "psf_fwhm_nm",
            match self.psf_fwhm {
                Fwhm::Auto => Value::Str("auto".into()),
                Fwhm::Nm(v) => Value::Num(v),
            },
        );
        put("estimator", Value::Str(self.estimator.name().into()));
        put("background", Value::Str(self.background.name()));
        put("keep_failed", Value::Bool(self.keep_failed));
        put("max_iterations", Value::Int(u64::from(self.max_iterations)));
        if let Some(t) = self.threads {
            put("threads", Value::Int(t as u64));
        }
        if let Some(s) = self.split {
            put("split", Value::Str(s.name().into()));
        }
        if let Some(r) = &self.registration {
            put("registration", path(r));
        }
        if !self.dyes.is_empty() {
            let d: Vec<String> = self.dyes.iter().map(|r| format!("{r:?}")).collect();
            put("dyes", Value::Str(d.join(",")));
        }
        put("multi_emitter", Value::Bool(self.multi_emitter));
        put("max_emitters", Value::Int(self.max_emitters as u64));
        put("emitter_threshold", Value::Num(self.emitter_threshold));
        put("resume", Value::Bool(self.resume));
        put("follow", Value::Bool(self.follow));
        put("idle_s", Value::Num(self.idle));
        if let Some(s) = self.edge_sigma {
            put("edge_sigma_px", Value::Num(s));
        }
        Value::Map(m)
    }

    /// The spec a run record's `run:` map holds ([`RunSpec::to_value`]).
    /// Err: what is missing, of the wrong kind or unknown.
    pub fn from_value(v: &Value) -> Result<RunSpec, String> {
        let Value::Map(m) = v else {
            return Err("`run` is not a map".into());
        };
        let str_of = |k: &str, v: &Value| match v {
            Value::Str(s) => Ok(s.clone()),
            _ => Err(format!("`run.{k}` must be a string")),
        };
        let num_of = |k: &str, v: &Value| match v {
            Value::Num(x) => Ok(*x),
            Value::Int(i) => Ok(*i as f64),
            _ => Err(format!("`run.{k}` must be a number")),
        };
        let int_of = |k: &str, v: &Value| match v {
            Value::Int(i) => usize::try_from(*i).map_err(|_| format!("`run.{k}` is too large")),
            _ => Err(format!("`run.{k}` must be a whole number")),
        };
        let bool_of = |k: &str, v: &Value| match v {
            Value::Bool(b) => Ok(*b),
            _ => Err(format!("`run.{k}` must be true or false")),
        };
        let need = |k: &str| {
            m.iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v)
                .ok_or_else(|| format!("`run.{k}` is missing"))
        };
        let mut s = RunSpec::new(
            str_of("movie", need("movie")?)?,
            str_of("camera", need("camera")?)?,
            str_of("out", need("out")?)?,
        );
        for (k, v) in m {
            match k.as_str() {
                "movie" | "camera" | "out" => {}
                "pixel_size_nm" => s.pixel_size = Some(num_of(k, v)?),
                "roi_origin_px" => {
                    let t = str_of(k, v)?;
                    let (x, y) = t
                        .split_once(',')
                        .and_then(|(x, y)| Some((x.trim().parse().ok()?, y.trim().parse().ok()?)))
                        .ok_or_else(|| format!("`run.{k}` must be X,Y, got {t}"))?;
                    s.roi_origin = Some((x, y));
                }
                "psf" => s.psf = Some(str_of(k, v)?.into()),
                "model" => {
                    let t = str_of(k, v)?;
                    s.model = Some(parse_model(&t).map_err(|e| format!("`run.model`: {e}"))?);
                }
                "channel" => s.channel = Some(int_of(k, v)?),
                "slice" => s.slice = Some(int_of(k, v)?),
                "uncorrected" => s.uncorrected = bool_of(k, v)?,
                "threshold_snr" => s.threshold = num_of(k, v)?,
                "roi_half_size_px" => s.roi_half_size = Some(int_of(k, v)?),
                "min_distance_px" => s.min_distance = Some(int_of(k, v)?),
                "psf_fwhm_nm" => {
                    s.psf_fwhm = match v {
                        Value::Str(t) if t == "auto" => Fwhm::Auto,
                        v => Fwhm::Nm(num_of(k, v)?),
                    }
                }
                "estimator" => {
                    s.estimator = parse_estimator(&str_of(k, v)?).map_err(|e| format!("`run.estimator`: {e}"))?
                }
                "background" => {
                    s.background = parse_background(&str_of(k, v)?).map_err(|e| format!("`run.background`: {e}"))?
                }
                "keep_failed" => s.keep_failed = bool_of(k, v)?,
                "max_iterations" => {
                    s.max_iterations =
                        u32::try_from(int_of(k, v)?).map_err(|_| "`run.max_iterations` is too large".to_string())?
                }
                "threads" => s.threads = Some(int_of(k, v)?),
                "split" => s.split = Some(parse_split(&str_of(k, v)?).map_err(|e| format!("`run.split`: {e}"))?),
                "registration" => s.registration = Some(str_of(k, v)?.into()),
                "dyes" => {
                    s.dyes = str_of(k, v)?
                        .split(',')
                        .map(|r| r.trim().parse::<f64>())
                        .collect::<Result<_, _>>()
                        .map_err(|_| "`run.dyes` must be numbers separated by commas".to_string())?
                }
                "multi_emitter" => s.multi_emitter = bool_of(k, v)?,
                "max_emitters" => s.max_emitters = int_of(k, v)?,
                "emitter_threshold" => s.emitter_threshold = num_of(k, v)?,
                "resume" => s.resume = bool_of(k, v)?,
                "follow" => s.follow = bool_of(k, v)?,
                "idle_s" => s.idle = num_of(k, v)?,
                "edge_sigma_px" => s.edge_sigma = Some(num_of(k, v)?),
                other => {
                    return Err(format!(
                        "`run.{other}` is not an option of this smlm (a record of a newer version?)"
                    ))
                }
            }
        }
        Ok(s)
    }
}

/// The command-line flag of a key of [`RunSpec::to_value`]: its unit
/// suffix left out (`threshold_snr` is `--threshold`, `idle_s` is
/// `--idle`).
pub fn flag_of(key: &str) -> String {
    let name = ["_nm", "_px", "_snr", "_s"]
        .iter()
        .find_map(|u| key.strip_suffix(u))
        .unwrap_or(key);
    format!("--{}", name.replace('_', "-"))
}

impl Model3d {
    /// The `--model` value.
    pub fn option_name(self) -> &'static str {
        match self {
            Model3d::Astig => "astig",
            Model3d::Spline => "spline",
        }
    }

    /// From its `--model` value.
    pub fn parse(s: &str) -> Option<Model3d> {
        match s {
            "astig" => Some(Model3d::Astig),
            "spline" => Some(Model3d::Spline),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every option, set away from its default, comes back from the
    /// record's text as it was; so do the defaults (None left out).
    #[test]
    fn a_spec_reads_back_from_its_record_text() {
        let mut s = RunSpec::new("/m/movie.tif", "/m/cam", "/o/locs.hdf5");
        let d = s.clone();
        s.pixel_size = Some(108.5);
        s.roi_origin = Some((64, 3));
        s.psf = Some("/m/psf.toml".into());
        s.model = Some(Model3d::Astig);
        s.channel = Some(2);
        s.slice = Some(1);
        s.uncorrected = true;
        s.threshold = 4.25;
        s.roi_half_size = Some(6);
        s.min_distance = Some(1);
        s.psf_fwhm = Fwhm::Nm(312.5);
        s.estimator = EstimatorKind::Wls;
        s.background = BackgroundMode::Temporal { half_window: 7 };
        s.keep_failed = true;
        s.max_iterations = 33;
        s.threads = Some(3);
        s.split = Some(SplitLayout::TopBottom);
        s.registration = Some("/m/reg.toml".into());
        s.dyes = vec![0.3, 0.1 + 0.2];
        s.multi_emitter = true;
        s.max_emitters = 4;
        s.emitter_threshold = 20.5;
        s.resume = true;
        s.follow = true;
        s.idle = 0.5;
        s.edge_sigma = Some(1.3);
        for spec in [s, d] {
            let mut r = smlm_io::Record::new();
            r.set("run", spec.to_value());
            let back = smlm_io::Record::parse(&r.to_yaml()).unwrap();
            assert_eq!(RunSpec::from_value(back.get("run").unwrap()).unwrap(), spec);
        }
        // An option this build does not know is refused, by name.
        let v = Value::Map(vec![
            ("movie".into(), Value::Str("a".into())),
            ("camera".into(), Value::Str("b".into())),
            ("out".into(), Value::Str("c".into())),
            ("colour".into(), Value::Bool(true)),
        ]);
        assert!(RunSpec::from_value(&v).unwrap_err().contains("run.colour"));
        // Every key names its command-line flag.
        let Value::Map(m) = RunSpec::new("m", "c", "o").to_value() else {
            panic!()
        };
        let flags: Vec<String> = m.iter().map(|(k, _)| flag_of(k)).collect();
        for f in [
            "--threshold",
            "--psf-fwhm",
            "--idle",
            "--estimator",
            "--max-iterations",
            "--keep-failed",
        ] {
            assert!(flags.contains(&f.to_string()), "{f}: {flags:?}");
        }
        assert_eq!(flag_of("roi_half_size_px"), "--roi-half-size");
        assert_eq!(flag_of("edge_sigma_px"), "--edge-sigma");
    }
}
