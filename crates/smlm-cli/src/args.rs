//! Command-line definitions (clap). Validation of values lives in the stages.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "smlm",
    version,
    about = "Single-molecule localization for sCMOS cameras (Lin et al., Opt. Express 2017)",
    long_about = "Single-molecule localization for sCMOS cameras: per-pixel camera maps, \
                  weighted least squares (or sCMOS MLE) fits of an integrated Gaussian PSF at the \
                  Cramér–Rao bound, and a simulator that shows when correction matters."
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Measure camera maps from dark or flat series.
    #[command(subcommand)]
    Calibrate(Calibrate),
    /// Localize single molecules in a movie (TIFF/BigTIFF) and write a CSV table.
    Localize(LocalizeArgs),
    /// Run a localization again from its run record (<table>.yaml): the same
    /// table, byte for byte; refused if the movie, camera maps, PSF file or
    /// registration changed since.
    Rerun(RerunArgs),
    /// Simulate an sCMOS movie with ground truth and its camera directory.
    Simulate(SimulateArgs),
    /// Cramér–Rao bound of an integrated Gaussian under Poisson + read noise.
    Crlb(CrlbArgs),
    /// Render a super-resolution image of a localization table (float32 TIFF or PNG).
    Render(RenderArgs),
    /// Keep the rows of a localization table for which an expression holds.
    Filter(FilterArgs),
    /// Correct stage drift by redundant cross-correlation of time segments.
    Drift(DriftArgs),
    /// Fourier ring correlation resolution of a localization table.
    Frc(FrcArgs),
    /// Link a molecule's localizations in consecutive frames into one event (inverse-variance weighted).
    Merge(MergeArgs),
    /// Run the whole method on simulated data and print what sCMOS correction does.
    Demo(DemoArgs),
    /// Run the paper's simulation studies (Figs 2–7) and the multi-emitter density study: CSV tables, PNG plots, index.md.
    Validate(ValidateArgs),
    /// Predict what uncorrected fitting would cost on your camera at your photon levels.
    Advise(AdviseArgs),
    /// Benchmark: simulate a realistic movie and time the whole pipeline on it.
    Bench(BenchArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum RenderMethodArg {
    /// Localizations per pixel (2-D binning).
    Histogram,
    /// Each localization a Gaussian of its own uncertainty (or --sigma).
    Gaussian,
    /// Jittered triangulation (Baddeley et al. 2010): the mean over --jitter
    /// copies, each localization moved by its uncertainty (or --sigma), of
    /// a Delaunay-triangle density; sharp where localizations are dense.
    Triangulation,
}

/// What a PNG's colours say.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum ColourByArg {
    /// z if the table has z values (a 3-D fit), else density.
    Auto,
    /// Density (inferno).
    Density,
    /// Hue from each pixel's mean z, brightness from density, a colour bar.
    Z,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct RenderArgs {
    /// Localization table (CSV, as `smlm localize` or ThunderSTORM write it,
    /// or Picasso HDF5 .hdf5/.h5 with its .yaml).
    pub locs: PathBuf,
    /// Image to write: .tif/.tiff (float32, localizations per pixel, with
    /// its pixel size) or .png (a colour map, contrast and a scale bar; a
    /// table with z: coloured by z with a colour bar, see --colour-by).
    #[arg(long)]
    pub out: PathBuf,
    /// Pixel size of the image (nm).
    #[arg(long, value_name = "NM", default_value_t = 10.0)]
    pub pixel_size: f64,
    #[arg(long, value_enum, default_value_t = RenderMethodArg::Gaussian)]
    pub method: RenderMethodArg,
    /// σ (nm) of every localization's Gaussian (or triangulation jitter)
    /// instead of its uncertainty.
    #[arg(long, value_name = "NM")]
    pub sigma: Option<f64>,
    /// Triangulation: how many jittered copies are averaged (1–1000).
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub jitter: usize,
    /// Triangulation: seed of the jitter (the same seed, the same image).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// PNG colours: by density, by z (needs a table with z), or auto (z
    /// when the table has z). A TIFF is always density.
    #[arg(long, alias = "color-by", value_enum, default_value_t = ColourByArg::Auto)]
    pub colour_by: ColourByArg,
    /// z (nm) at the ends of the z colour bar, Z0:Z1; default the 1st and
    /// 99th percentiles of the z inside the image.
    #[arg(long, value_name = "Z0:Z1", value_parser = parse_range, allow_hyphen_values = true)]
    pub z_range: Option<(f64, f64)>,
    /// Only this region, X0,Y0,X1,Y1 (nm); default: the table's extent.
    #[arg(long, value_name = "X0,Y0,X1,Y1", value_parser = parse_region, allow_hyphen_values = true)]
    pub region: Option<[f64; 4]>,
    /// PNG contrast: the percentiles of the non-empty pixels at the ends of the colour map, LOW:HIGH.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "0:99.5")]
    pub contrast: (f64, f64),
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Debug, Args)]
pub struct DriftArgs {
    /// Localization table (.csv, or Picasso .hdf5/.h5).
    pub locs: PathBuf,
    /// The corrected table (.csv, or Picasso .hdf5 with its .yaml); the
    /// drift trace goes beside it as <stem>.drift.csv and <stem>.drift.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Camera pixel size (nm) of an HDF5 --out (Picasso's x, y are in camera
    /// pixels): default the input's — an HDF5 table's .yaml, or the
    /// Pixelsize in a CSV table's run record <stem>.yaml.
    #[arg(long, value_name = "NM")]
    pub pixel_size: Option<f64>,
    /// Number of time segments cross-correlated (3–200).
    #[arg(long, default_value_t = 10)]
    pub segments: usize,
    /// Bin of the segments' images (nm).
    #[arg(long, value_name = "NM", default_value_t = 20.0)]
    pub bin: f64,
    /// The largest drift between two segments searched for (nm).
    #[arg(long, value_name = "NM", default_value_t = 1000.0)]
    pub max_drift: f64,
    /// Drift from fiducial beads instead of RCC: localizations linked frame
    /// to frame that are present in at least --min-presence of the frames;
    /// their list goes beside --out as <stem>.fiducials.csv.
    #[arg(long, conflicts_with_all = ["segments", "bin", "max_drift"])]
    pub fiducials: bool,
    /// Fraction of the frames a fiducial must be localized in (0–1).
    #[arg(long, value_name = "FRACTION", default_value_t = 0.8, requires = "fiducials")]
    pub min_presence: f64,
    /// Largest step (nm) from a fiducial's position to its next
    /// localization; default 4× the median uncertainty, within 20–200 nm.
    #[arg(long, value_name = "NM", requires = "fiducials")]
    pub link_radius: Option<f64>,
    /// Smoothing window (frames): each frame's drift is a local linear fit
    /// to the fiducials in the FRAMES frames around it (precision about
    /// σ/√(fiducials · FRAMES)).
    #[arg(long, value_name = "FRAMES", default_value_t = 100, requires = "fiducials")]
    pub smooth: usize,
    /// Frames a fiducial may be missing before its track ends.
    #[arg(long, value_name = "FRAMES", default_value_t = 20, requires = "fiducials")]
    pub max_gap: usize,
    /// Leave the fiducials' own localizations out of the corrected table
    /// (by default they are kept, as Picasso and ThunderSTORM keep them).
    #[arg(long, requires = "fiducials")]
    pub remove_fiducials: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Localization table (.csv, or Picasso .hdf5/.h5).
    pub locs: PathBuf,
    /// The merged table (.csv, or Picasso .hdf5 with its .yaml), with last
    /// columns detections, first_frame, last_frame (HDF5: detections, last_frame).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera pixel size (nm) of an HDF5 --out (Picasso's x, y are in camera
    /// pixels): default the input's — an HDF5 table's .yaml, or the
    /// Pixelsize in a CSV table's run record <stem>.yaml.
    #[arg(long, value_name = "NM")]
    pub pixel_size: Option<f64>,
    /// A fixed linking radius (nm); default: --sigmas × the pair's combined uncertainty.
    #[arg(long, value_name = "NM")]
    pub radius: Option<f64>,
    /// Without --radius: the linking radius in units of √(σ_event² + σ_loc²).
    #[arg(long, default_value_t = 3.0)]
    pub sigmas: f64,
    /// Dark frames an event may skip and still be continued.
    #[arg(long, value_name = "FRAMES", default_value_t = 1)]
    pub gap: usize,
}

#[derive(Debug, Args)]
pub struct FrcArgs {
    /// Localization table (.csv, or Picasso .hdf5/.h5).
    pub locs: PathBuf,
    /// Pixel of the two half images (nm); well below the resolution.
    #[arg(long, value_name = "NM", default_value_t = 5.0)]
    pub pixel_size: f64,
    /// Split the table at random (repeated --repeats times), or into
    /// alternating blocks of this many frames.
    #[arg(long, value_name = "FRAMES")]
    pub block_frames: Option<usize>,
    /// Random splits averaged.
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Random seed of the splits.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The FRC curve (CSV); a PNG goes beside it.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct FilterArgs {
    /// Localization table (.csv, or Picasso .hdf5/.h5).
    pub locs: PathBuf,
    /// The condition rows must meet, e.g. 'uncertainty < 20 and intensity > 300
    /// and converged == 1': columns by their header without the unit (or quoted
    /// whole, "x [nm]"), numbers, < <= > >= == !=, and, or, not, parentheses.
    #[arg(long = "where", value_name = "EXPR")]
    pub expr: String,
    /// The table to write (.csv, or Picasso .hdf5 with its .yaml).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera pixel size (nm) of an HDF5 --out (Picasso's x, y are in camera
    /// pixels): default the input's — an HDF5 table's .yaml, or the
    /// Pixelsize in a CSV table's run record <stem>.yaml.
    #[arg(long, value_name = "NM")]
    pub pixel_size: Option<f64>,
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    /// `bench soak`: a long run instead of the timed movie.
    #[command(subcommand)]
    pub command: Option<BenchCommand>,
    /// Working directory for the movie, maps, truth and results (kept).
    #[arg(long, default_value = "bench/data/bench")]
    pub dir: PathBuf,
    #[arg(long, default_value_t = 2000)]
    pub frames: usize,
    /// Frame size, WxH (px).
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "512x512")]
    pub size: (usize, usize),
    /// Emitters per frame.
    #[arg(long, default_value_t = 50.0)]
    pub density: f64,
    /// Threads of the parallel run (a 1-thread run is always made too).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Also time multi-emitter fitting against single fits on dense movies
    /// (0.5 and 2 emitters/µm², random positions).
    #[arg(long)]
    pub multi_emitter: bool,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Soak: localize a long simulated movie (rendered as it is read, no
    /// file) end to end, sampling resident memory and throughput over time
    /// (DIR/soak.csv, DIR/soak.png).
    Soak(SoakArgs),
}

#[derive(Debug, Args)]
pub struct SoakArgs {
    #[arg(long, default_value_t = 100_000)]
    pub frames: usize,
    /// Frame side (px): frames are SIZE×SIZE.
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Emitters per frame (default 30 per 256×256 px).
    #[arg(long)]
    pub density: Option<f64>,
    /// Directory for the table (locs.csv), its camera maps, soak.csv and soak.png.
    #[arg(long, default_value = "bench/data/soak")]
    pub out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Sample memory and throughput every N frames (default: a hundredth of the run).
    #[arg(long, value_name = "N")]
    pub every: Option<usize>,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

#[derive(Debug, Args)]
pub struct ValidateArgs {
    /// Output directory for index.md, the CSV tables and the PNG plots.
    #[arg(long)]
    pub out: PathBuf,
    /// Smaller grids and fewer frames: about 10 s on 2 cores (the CI run).
    #[arg(long)]
    pub quick: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct AdviseArgs {
    /// Camera directory (camera.toml and maps).
    #[arg(long)]
    pub camera: PathBuf,
    /// Photons per emitter (e⁻).
    #[arg(long)]
    pub photons: f64,
    /// Background (e⁻ per pixel).
    #[arg(long)]
    pub background: f64,
    /// Pixel size in the sample (nm).
    #[arg(long, value_name = "NM")]
    pub pixel_size: f64,
    /// PSF full width at half maximum (nm).
    #[arg(long, value_name = "NM", default_value_t = 230.0)]
    pub psf_fwhm: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Debug, Subcommand)]
pub enum Calibrate {
    /// Offset (ADU) and variance (e⁻²) maps from a dark series; writes offset.tif,
    /// variance.tif, camera.toml (and blemish.tif if pixels are flagged).
    Dark(DarkArgs),
    /// Local flat field (eq. 1–2, Gaussian σ = 9 px) from a smooth illumination
    /// series; writes flatfield.tif into the camera directory.
    Flat(FlatArgs),
    /// 3-D PSF from a bead z-stack: astigmatic defocus curves and a
    /// cubic-spline PSF in one smlm-psf file, with plots beside it.
    Psf(PsfCalArgs),
    /// Split-view registration from bead frames: an affine map channel 2 →
    /// channel 1 in one smlm-split TOML file (with its residual RMS).
    Split(SplitCalArgs),
}

/// The two channels of a split view.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum SplitArg {
    /// Channel 1 the left half, channel 2 the right half.
    LeftRight,
    /// Channel 1 the top half, channel 2 the bottom half.
    TopBottom,
}

impl SplitArg {
    pub fn layout(self) -> smlm_core::SplitLayout {
        match self {
            SplitArg::LeftRight => smlm_core::SplitLayout::LeftRight,
            SplitArg::TopBottom => smlm_core::SplitLayout::TopBottom,
        }
    }
}

#[derive(Debug, Args)]
pub struct SplitCalArgs {
    /// Bead frames (multi-page TIFF): fixed multicolour beads seen in both channels.
    pub beads: PathBuf,
    /// How the channels share the frame.
    #[arg(long, value_enum)]
    pub split: SplitArg,
    /// Camera directory (camera.toml and maps) the beads were taken with.
    #[arg(long)]
    pub camera: PathBuf,
    /// Pixel size in the sample (nm); default: the bead movie's metadata
    /// (OME-XML, Micro-Manager, ImageJ) or record (.yaml).
    #[arg(long, value_name = "NM")]
    pub pixel_size: Option<f64>,
    /// The registration file to write (smlm-split TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// Sensor position of the frames' top-left pixel, column,row.
    #[arg(long, value_name = "X,Y", value_parser = parse_origin)]
    pub roi_origin: Option<(usize, usize)>,
    /// PSF full width at half maximum (nm), or `auto` (the default):
    /// measured on channel 1's isolated beads, as `localize` does.
    #[arg(long, value_name = "NM|auto", default_value = "auto", value_parser = parse_fwhm)]
    pub psf_fwhm: Fwhm,
    /// Bead detection threshold (SNR of the DoG response on the summed frames).
    #[arg(long, default_value_t = 10.0)]
    pub threshold: f64,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct PsfCalArgs {
    /// Bead z-stack (multi-page TIFF): sub-resolution beads, several per
    /// field, one frame per z step, z increasing with frame order.
    pub beads: PathBuf,
    /// Distance between the stack's planes (nm).
    #[arg(long, value_name = "NM")]
    pub z_step: f64,
    /// Pixel size in the sample (nm); default: the stack's metadata
    /// (OME-XML, Micro-Manager, ImageJ) or record (.yaml).
    #[arg(long, value_name = "NM")]
    pub pixel_size: Option<f64>,
    /// Camera directory (camera.toml and maps) the stack was taken with.
    #[arg(long)]
    pub camera: PathBuf,
    /// The PSF file to write (smlm-psf TOML); plots go beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Sensor position of the stack's top-left pixel, column,row (needed
    /// when the stack is smaller than the camera maps).
    #[arg(long, value_name = "X,Y", value_parser = parse_origin)]
    pub roi_origin: Option<(usize, usize)>,
    /// z (nm) of the stack's first frame; default: z = 0 where σx = σy
    /// (the beads' mean astigmatic focus).
    #[arg(long, value_name = "NM")]
    pub z0: Option<f64>,
    /// Calibrate only this z range (nm), LOW:HIGH; default: all that every bead covers.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, allow_hyphen_values = true)]
    pub z_range: Option<(f64, f64)>,
    /// Half side of the spline's window (px): (2·N+1)² pixels; default 8,
    /// shrunk (with a note) when no bead's window fits the stack at 8.
    #[arg(long, value_name = "N")]
    pub half: Option<usize>,
    /// Smoothing of the spline along z: the width (nm) of a Whittaker
    /// smoother (third differences; 0: none).
    #[arg(long, value_name = "NM", default_value_t = 40.0)]
    pub z_smooth: f64,
    /// The model `localize --psf` uses when it is not told (--model).
    #[arg(long, value_enum, default_value_t = ModelArg::Spline)]
    pub default_model: ModelArg,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum ModelArg {
    /// The astigmatic Gaussian (defocus curves σx(z), σy(z)).
    Astig,
    /// The cubic spline of the measured PSF.
    Spline,
}

impl From<ModelArg> for smlm_run::Model3d {
    fn from(m: ModelArg) -> Self {
        match m {
            ModelArg::Astig => smlm_run::Model3d::Astig,
            ModelArg::Spline => smlm_run::Model3d::Spline,
        }
    }
}

impl ModelArg {
    pub fn file_name(self) -> &'static str {
        smlm_run::Model3d::from(self).file_name()
    }
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct DarkArgs {
    /// Dark series (multi-page TIFF), taken with the shutter closed; at least
    /// 100 frames (the maps' errors are σ/√n and √(2/(n−1))). Pixels whose
    /// value (almost) never changes are flagged as dead blemishes.
    pub dark: PathBuf,
    /// Camera gain (e⁻ per ADU), from the camera's data sheet or a photon-transfer curve.
    #[arg(long)]
    pub gain: f64,
    /// Camera directory to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Flag pixels whose offset exceeds the median by more than this many ADU as blemishes.
    #[arg(long, value_name = "ADU")]
    pub blemish_offset: Option<f64>,
    /// Flag pixels whose read noise exceeds this many e⁻ rms as blemishes.
    #[arg(long, value_name = "E")]
    pub blemish_read_noise: Option<f64>,
    /// Camera serial number to record in camera.toml.
    #[arg(long)]
    pub serial: Option<String>,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct FlatArgs {
    /// Smooth illumination series (multi-page TIFF), e.g. a strongly defocused fluorescent sample.
    pub flat: PathBuf,
    /// Camera directory (with offset.tif or an offset in camera.toml).
    #[arg(long)]
    pub camera: PathBuf,
    /// Sensor position of the series' top-left pixel, column,row.
    #[arg(long, value_name = "X,Y", value_parser = parse_origin, default_value = "0,0")]
    pub roi_origin: (usize, usize),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum EstimatorArg {
    /// Weighted least squares with the paper's eq. 9 weights (eq. 10).
    Wls,
    /// sCMOS maximum likelihood (Huang et al. 2013): unbiased, honest errors.
    Mle,
}

impl From<EstimatorArg> for smlm_fit::EstimatorKind {
    fn from(a: EstimatorArg) -> Self {
        match a {
            EstimatorArg::Wls => smlm_fit::EstimatorKind::Wls,
            EstimatorArg::Mle => smlm_fit::EstimatorKind::Mle,
        }
    }
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct LocalizeArgs {
    /// Movie: multi-page TIFF or BigTIFF (uint8/uint16/uint32/float32 pages).
    pub movie: PathBuf,
    /// Camera directory (camera.toml and maps).
    #[arg(long)]
    pub camera: PathBuf,
    /// Pixel size in the sample (nm); default: the movie's metadata
    /// (OME-XML PhysicalSizeX, Micro-Manager PixelSizeUm, an ImageJ header
    /// with unit=micron), else the `Pixelsize` of its record (MOVIE.yaml, as
    /// `smlm simulate` and Picasso write it). Given and different from the
    /// metadata by > 1 %: used, with a warning.
    #[arg(long, value_name = "NM")]
    pub pixel_size: Option<f64>,
    /// Output table: .csv (ThunderSTORM columns first) or .hdf5/.h5 (Picasso's
    /// /locs table); its run record goes beside it as the same name with
    /// .yaml (for HDF5 it is also Picasso's metadata file).
    #[arg(long)]
    pub out: PathBuf,
    /// Sensor position of the movie's top-left pixel, column,row (needed when
    /// the movie is smaller than the camera maps); default: the camera ROI of
    /// the movie's Micro-Manager metadata, else 0,0.
    #[arg(long, value_name = "X,Y", value_parser = parse_origin)]
    pub roi_origin: Option<(usize, usize)>,
    /// A 3-D PSF calibration (smlm-psf TOML, from `calibrate psf`): fits
    /// give z too, and the table has z columns; instead of --psf-fwhm.
    #[arg(long, value_name = "FILE", conflicts_with = "psf_fwhm")]
    pub psf: Option<PathBuf>,
    /// Which model of the --psf file: astig (the astigmatic Gaussian) or
    /// spline (the measured PSF); default: the file's `model`.
    #[arg(long, value_enum, requires = "psf")]
    pub model: Option<ModelArg>,
    /// Channel (1-based) of an ImageJ hyperstack with several channels.
    #[arg(long, value_name = "N")]
    pub channel: Option<usize>,
    /// Z slice (1-based) of an ImageJ hyperstack with several slices.
    #[arg(long, value_name = "N")]
    pub slice: Option<usize>,
    /// Fit with the median offset and read noise and no flat field (the paper's fallback).
    #[arg(long)]
    pub uncorrected: bool,
    /// Detection threshold: SNR of the difference-of-Gaussians response
    /// (5: recall 0.93 at precision 0.996 on 200–2000-photon emitters; raise it
    /// for fewer false positives, lower it for dimmer emitters).
    #[arg(long, default_value_t = 5.0)]
    pub threshold: f64,
    /// Fit ROI half size (px): ROIs are (2·N+1)² pixels; default ⌈3σ⌉ of the
    /// PSF (5 at 70 nm pixels and FWHM 230 nm, 3 at 100 nm); with --psf the
    /// least of 3σ of its widest spot, its in-focus window + 1 px and the
    /// spline's half extent − 3 px (the record's roi_from says which).
    #[arg(long)]
    pub roi_half_size: Option<usize>,
    /// Minimum distance between candidates (px); default 3, or 1 with
    /// --multi-emitter (close pairs both become candidates and are fitted
    /// jointly; at 2 emitters/µm² the Jaccard index is 0.88 at 3 px, 0.91 at 1).
    #[arg(long, value_name = "PX")]
    pub min_distance: Option<usize>,
    /// PSF full width at half maximum (nm) for the detection filter, the fit
    /// start and the ROI size, or `auto` (the default): measured on the
    /// spots of the movie's first frames, isolated or fitted with their neighbours (edge fits and
    /// multi-emitter fits take the same width). A given width that disagrees
    /// with the measured one by more than 15 % is used, with a warning.
    #[arg(long, value_name = "NM|auto", default_value = "auto", value_parser = parse_fwhm)]
    pub psf_fwhm: Fwhm,
    /// Estimator: mle (default; unbiased, reported errors within 3–8 % of the
    /// observed scatter from 100 to 10 000 photons on 0–200 e⁻/px) or wls
    /// (the paper's eq. 10).
    #[arg(long, value_enum, default_value_t = EstimatorArg::Mle)]
    pub estimator: EstimatorArg,
    /// Background model: constant (per ROI, the paper's), plane (a tilted
    /// plane per ROI, for gradients), or temporal[:FRAMES] (each pixel's
    /// median over ±FRAMES frames, default 10, for static structure under
    /// blinking emitters).
    #[arg(long, value_name = "MODEL", value_parser = parse_background, default_value = "constant")]
    pub background: smlm_pipeline::BackgroundMode,
    /// Also write untrusted fits (σ or photons at a bound) and failed ones
    /// (iteration cap, singular, left their ROI: with NaN errors); by default
    /// they are only counted, by reason, in the summary and the run record.
    #[arg(long)]
    pub keep_failed: bool,
    /// Iteration cap of the Levenberg–Marquardt solver.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: u32,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// A split view: two spectral channels on one chip, fitted jointly per
    /// emitter (ratiometric multi-colour; 2-D); needs --registration.
    #[arg(long, value_enum, requires = "registration", conflicts_with_all = ["psf", "background"])]
    pub split: Option<SplitArg>,
    /// The channel registration (smlm-split TOML, from `calibrate split`).
    #[arg(long, value_name = "FILE", requires = "split")]
    pub registration: Option<PathBuf>,
    /// Split ratios N₂/(N₁+N₂) of the dyes, comma-separated: each
    /// localization gets the dye (1-based) whose window (halfway to the
    /// neighbouring ratios) holds its ratio ± 2 errors, else 0.
    #[arg(long, value_name = "R1,R2,…", value_delimiter = ',', requires = "split")]
    pub dyes: Vec<f64>,
    /// Fit overlapping spots jointly (2-D, constant background): candidates
    /// whose ROIs overlap share one fit, emitters are added where the
    /// residual has a significant peak (3D-DAOSTORM, PYME) and kept only if
    /// they pass a likelihood-ratio test; the table gets a `group_size` column.
    #[arg(long)]
    pub multi_emitter: bool,
    /// The most emitters in one joint fit (1 to 8).
    #[arg(long, value_name = "N", default_value_t = 8, requires = "multi_emitter")]
    pub max_emitters: usize,
    /// An emitter is kept only if removing it raises the fit's cost (χ² or
    /// deviance) by at least this much (default: the χ²(3 dof) 99.9 % quantile).
    #[arg(long, value_name = "CHI2", default_value_t = smlm_pipeline::multi::CHI2_3DOF_999, requires = "multi_emitter")]
    pub emitter_threshold: f64,
    /// Continue an interrupted run: its partial table (OUT.partial.csv, or
    /// OUT.partial.rows for other formats) and OUT.partial.toml say which
    /// frames are complete; the run goes on from the next one, with the
    /// options checked against the partial run's, and gives the table an
    /// uninterrupted run gives. Without a partial run: starts from frame 1.
    #[arg(long, conflicts_with = "split")]
    pub resume: bool,
    /// Localize a movie the camera is still writing (frames appended to a
    /// TIFF or BigTIFF, as Micro-Manager writes them): frames are localized
    /// as they come in and rows reach OUT.partial.csv per block of frames
    /// (readable while it grows); ends when the writer closes the file
    /// (Micro-Manager's and smlm's writers) or after --idle seconds without
    /// a new frame. The table equals a run's on the finished file (edge
    /// fits take σ from every 4th of the first 256 frames, as any run does):
    /// see docs/robustness.md.
    #[arg(long, conflicts_with = "split")]
    pub follow: bool,
    /// With --follow: the movie is complete once no frame has come in for
    /// this many seconds.
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0, requires = "follow")]
    pub idle: f64,
    /// σ (px) of the PSF for fits of spots cut by the frame edge, instead of
    /// measuring it on every 4th of the first 256 frames (e.g. the
    /// edge_sigma_px of another run's record, to repeat it exactly).
    #[arg(long, value_name = "PX", conflicts_with = "split")]
    pub edge_sigma: Option<f64>,
}

#[derive(Debug, Args)]
pub struct RerunArgs {
    /// The run record of a localization (the .yaml beside its table).
    pub record: PathBuf,
    /// Write the table here instead of where the record says (its record beside it).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl LocalizeArgs {
    /// The run these options ask for.
    pub fn spec(&self) -> smlm_run::RunSpec {
        smlm_run::RunSpec {
            movie: self.movie.clone(),
            camera: self.camera.clone(),
            pixel_size: self.pixel_size,
            out: self.out.clone(),
            roi_origin: self.roi_origin,
            psf: self.psf.clone(),
            model: self.model.map(Into::into),
            channel: self.channel,
            slice: self.slice,
            uncorrected: self.uncorrected,
            threshold: self.threshold,
            roi_half_size: self.roi_half_size,
            min_distance: self.min_distance,
            psf_fwhm: self.psf_fwhm,
            estimator: self.estimator.into(),
            background: self.background,
            keep_failed: self.keep_failed,
            max_iterations: self.max_iterations,
            threads: self.threads,
            split: self.split.map(SplitArg::layout),
            registration: self.registration.clone(),
            dyes: self.dyes.clone(),
            multi_emitter: self.multi_emitter,
            max_emitters: self.max_emitters,
            emitter_threshold: self.emitter_threshold,
            resume: self.resume,
            follow: self.follow,
            idle: self.idle,
            edge_sigma: self.edge_sigma,
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum PsfArg {
    /// Pixel-integrated Gaussian (the fitted model).
    Gaussian,
    /// High-NA scalar PSF (Debye integral): a model mismatch, as in real data.
    Scalar,
    /// Astigmatic 3-D Gaussian of a calibration (--psf-file, or a typical
    /// cylindrical-lens one written as psf.toml), emitters at z in --z-range.
    Astigmatic,
    /// Scalar pupil-function PSF with exact defocus and astigmatism
    /// (--astigmatism, --na, --wavelength): neither a Gaussian nor a
    /// spline, emitters at z in --z-range; the ground truth for calibrations.
    Pupil,
    /// The cubic-spline PSF of a calibration (--psf-file, from `calibrate
    /// psf`), emitters at z in --z-range.
    Spline,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum LayoutArg {
    /// Fixed emitters on a grid that blink (for precision and bias per emitter).
    Grid,
    /// New random positions every frame.
    Random,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct SimulateArgs {
    /// Output directory: movie.tif, camera/, truth.csv (and dark.tif, flat.tif if asked).
    #[arg(long)]
    pub out: PathBuf,
    /// Frame width and height (px), WxH.
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "256x256")]
    pub size: (usize, usize),
    /// Number of frames of the movie.
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Pixel size in the sample (nm).
    #[arg(long, value_name = "NM", default_value_t = 70.0)]
    pub pixel_size: f64,
    /// PSF full width at half maximum (nm) of the Gaussian PSF.
    #[arg(long, value_name = "NM", default_value_t = 230.0)]
    pub psf_fwhm: f64,
    /// True PSF: a pixel-integrated Gaussian, or the high-NA scalar PSF in focus
    /// (NA and wavelength below; its width follows from them, not --psf-fwhm).
    #[arg(long, value_enum, default_value_t = PsfArg::Gaussian)]
    pub psf: PsfArg,
    /// PSF calibration for --psf astigmatic (smlm-psf TOML); default: a
    /// typical one (σ₀ 1.2 px, foci at ∓200 nm, depth 400 nm), written as
    /// OUT/psf.toml either way. Required for --psf spline.
    #[arg(long, value_name = "FILE")]
    pub psf_file: Option<PathBuf>,
    /// z range (nm) of the emitters for --psf astigmatic, LO:HI.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "-400:400", allow_hyphen_values = true)]
    pub z_range: (f64, f64),
    /// Astigmatism of the pupil PSF: the Zernike Z₂² coefficient as an RMS
    /// wavefront error (nm); 80 puts the x and y foci ≈ ±230 nm apart.
    #[arg(long, value_name = "NM", default_value_t = 80.0)]
    pub astigmatism: f64,
    /// Also write a bead z-stack (beads.tif, beads.csv) for `calibrate psf`,
    /// with this many isolated beads (and --bead-pairs close pairs), imaged
    /// with --psf pupil's optics on the same camera; 0: none.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub beads: usize,
    /// Close bead pairs (2–3 px apart) among the beads, which a calibration must reject.
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub bead_pairs: usize,
    /// z of the bead stack's planes (nm), LO:HI, one frame per --bead-z-step.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "-1000:1000", allow_hyphen_values = true)]
    pub bead_z_range: (f64, f64),
    /// Distance between the bead stack's planes (nm).
    #[arg(long, value_name = "NM", default_value_t = 20.0)]
    pub bead_z_step: f64,
    /// Photons per bead per plane (e⁻).
    #[arg(long, default_value_t = 10000.0)]
    pub bead_photons: f64,
    /// This many of the isolated beads (the last placed) are dim: they get
    /// --dim-fraction of --bead-photons (beads differ in brightness).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub dim_beads: usize,
    /// The dim beads' photons as a fraction of --bead-photons.
    #[arg(long, value_name = "F", default_value_t = 0.05)]
    pub dim_fraction: f64,
    /// Numerical aperture of the scalar PSF (oil immersion, n = 1.518).
    #[arg(long, default_value_t = 1.47)]
    pub na: f64,
    /// Emission wavelength of the scalar PSF (nm).
    #[arg(long, value_name = "NM", default_value_t = 700.0)]
    pub wavelength: f64,
    /// Photons per emitter per frame (e⁻): N, or LO:HI for log-uniform.
    #[arg(long, value_parser = parse_range, default_value = "1000")]
    pub photons: (f64, f64),
    /// Background (e⁻ per pixel): B, or LO:HI for uniform per frame.
    #[arg(long, value_parser = parse_range, default_value = "20")]
    pub background: (f64, f64),
    /// Where emitters are: a fixed blinking grid, or random positions each frame.
    #[arg(long, value_enum, default_value_t = LayoutArg::Grid)]
    pub layout: LayoutArg,
    /// Grid spacing (px).
    #[arg(long, default_value_t = 16.0)]
    pub spacing: f64,
    /// Emitters per frame (random layout).
    #[arg(long, default_value_t = 20.0)]
    pub density: f64,
    /// Minimum distance between random emitters (px).
    #[arg(long, default_value_t = 8.0)]
    pub min_distance: f64,
    /// Probability that an emitter is on in a frame.
    #[arg(long, default_value_t = 1.0)]
    pub on_probability: f64,
    /// Emitters stay this far from the edge (px).
    #[arg(long, default_value_t = 8.0)]
    pub margin: f64,
    /// Camera gain (e⁻ per ADU).
    #[arg(long, default_value_t = 0.5)]
    pub gain: f64,
    /// Median read noise (e⁻ rms).
    #[arg(long, default_value_t = 1.5)]
    pub read_noise: f64,
    /// Fraction of pixels in the read-noise tail.
    #[arg(long, default_value_t = 0.01)]
    pub noisy_fraction: f64,
    /// Sensitivity variation (sd of the flat field).
    #[arg(long, default_value_t = 0.004)]
    pub flat_sd: f64,
    /// Fraction of hot pixels.
    #[arg(long, default_value_t = 1e-4)]
    pub hot_fraction: f64,
    /// A uniform sensor (median properties everywhere).
    #[arg(long)]
    pub uniform: bool,
    /// Read noise (e⁻ rms) of a pixel placed next to each grid emitter.
    #[arg(long, value_name = "E")]
    pub bad_pixel_read_noise: Option<f64>,
    /// Excess offset (ADU) of a hot pixel placed next to each grid emitter.
    #[arg(long, value_name = "ADU")]
    pub bad_pixel_offset: Option<f64>,
    /// Where that pixel is, relative to the emitter's pixel: dx,dy (px).
    #[arg(long, value_name = "DX,DY", value_parser = parse_offset, default_value = "-2,0", allow_hyphen_values = true)]
    pub bad_pixel_at: (i64, i64),
    /// Also write a dark series of this many frames (dark.tif).
    #[arg(long, default_value_t = 0)]
    pub dark_frames: usize,
    /// Also write a smooth illumination series of this many frames (flat.tif).
    #[arg(long, default_value_t = 0)]
    pub flat_frames: usize,
    /// Signal of the flat series at its centre (e⁻ per pixel).
    #[arg(long, default_value_t = 5000.0)]
    pub flat_level: f64,
    /// Random seed: the same seed gives the same sensor, emitters and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// A split view (ratiometric multi-colour, Gaussian PSF, grid layout):
    /// each dye's photons split by its ratio between the halves, channel 2
    /// through the channel transform; also beads.tif for `calibrate split`.
    #[arg(long, value_enum)]
    pub split: Option<SplitArg>,
    /// Split ratios N₂/(N₁+N₂) of the simulated dyes (--split).
    #[arg(long, value_name = "R1,R2,…", value_delimiter = ',', default_value = "0.3,0.7")]
    pub dyes: Vec<f64>,
    /// Channel transform (--split): channel 2 → 1 shift (px).
    #[arg(long, value_name = "DX,DY", value_parser = parse_shift, default_value = "2.7,-1.6", allow_hyphen_values = true)]
    pub channel_shift: (f64, f64),
    /// Channel transform: rotation of channel 2 → 1 (degrees).
    #[arg(long, value_name = "DEG", default_value_t = 0.3, allow_hyphen_values = true)]
    pub channel_rotation: f64,
    /// Channel transform: scale of channel 2 → 1.
    #[arg(long, default_value_t = 1.004)]
    pub channel_scale: f64,
    /// Bead frames for the registration (--split; beads at every emitter position).
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub bead_frames: usize,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct CrlbArgs {
    /// Emitter photons (e⁻).
    #[arg(long)]
    pub photons: f64,
    /// Background (e⁻ per pixel).
    #[arg(long)]
    pub background: f64,
    /// Pixel size (nm).
    #[arg(long, value_name = "NM")]
    pub pixel_size: f64,
    /// PSF full width at half maximum (nm), as for localize.
    #[arg(long, value_name = "NM", default_value_t = 230.0, conflicts_with = "sigma")]
    pub psf_fwhm: f64,
    /// PSF σ (nm), instead of --psf-fwhm.
    #[arg(long, value_name = "NM")]
    pub sigma: Option<f64>,
    /// A 3-D PSF calibration file (smlm-psf TOML): the bound of x, y and z
    /// at --z for its model (--model).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["sigma"])]
    pub psf: Option<PathBuf>,
    /// Emitter z (nm) for --psf, on the calibration's axis.
    #[arg(long, value_name = "NM", requires = "psf")]
    pub z: Option<f64>,
    /// Which model of the --psf file: astig or spline (default: the file's `model`).
    #[arg(long, value_enum, requires = "psf")]
    pub model: Option<ModelArg>,
    /// Read noise (e⁻ rms) of every pixel.
    #[arg(long, value_name = "E", default_value_t = 0.0)]
    pub read_noise: f64,
    /// ROI half size (px).
    #[arg(long, default_value_t = 5)]
    pub roi_half_size: usize,
}

#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct DemoArgs {
    /// Frames per case.
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn parse_shift(s: &str) -> Result<(f64, f64), String> {
    smlm_run::options::parse_shift(s)
}

fn parse_origin(s: &str) -> Result<(usize, usize), String> {
    smlm_run::options::parse_origin(s)
}

fn parse_offset(s: &str) -> Result<(i64, i64), String> {
    smlm_run::options::parse_offset(s)
}

fn parse_size(s: &str) -> Result<(usize, usize), String> {
    smlm_run::options::parse_size(s)
}

pub use smlm_run::Fwhm;

fn parse_fwhm(s: &str) -> Result<Fwhm, String> {
    smlm_run::options::parse_fwhm(s)
}

fn parse_background(s: &str) -> Result<smlm_pipeline::BackgroundMode, String> {
    smlm_run::spec::parse_background(s)
}

fn parse_region(s: &str) -> Result<[f64; 4], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected X0,Y0,X1,Y1 in nm, got \"{s}\""))?;
    <[f64; 4]>::try_from(v).map_err(|_| format!("expected four numbers X0,Y0,X1,Y1 in nm, got \"{s}\""))
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    smlm_run::options::parse_range(s)
}

/// "smlm", "smlm localize" or "smlm calibrate dark": the (sub)command the
/// arguments name, for the help hint of a usage error.
fn command_path() -> String {
    use clap::CommandFactory;
    let mut cmd = Cli::command();
    let mut path = vec!["smlm".to_string()];
    for a in std::env::args().skip(1) {
        match cmd.find_subcommand(&a) {
            Some(sub) => {
                path.push(a.clone());
                cmd = sub.clone();
            }
            None => break,
        }
    }
    path.join(" ")
}

/// Parses the command line; usage errors become one line and exit code 2.
pub fn parse() -> Result<Cli, ExitCode> {
    match Cli::try_parse() {
        Ok(c) => Ok(c),
        Err(e) => {
            use clap::error::ErrorKind::*;
            match e.kind() {
                DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand => {
                    let _ = e.print();
                    Err(if e.kind() == DisplayHelpOnMissingArgumentOrSubcommand {
                        ExitCode::from(2)
                    } else {
                        ExitCode::SUCCESS
                    })
                }
                _ => {
                    eprintln!("error: {} (see '{} --help')", clap_message(&e), command_path());
                    Err(ExitCode::from(2))
                }
            }
        }
    }
}

/// A clap error as one line, without its usage and help lines or the
/// leading `error: `.
pub fn clap_message(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let msg: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .collect();
    let msg = msg.join(" ");
    msg.strip_prefix("error: ").unwrap_or(&msg).to_string()
}

/// The command line as typed, one string (for the run record).
pub fn command_line() -> String {
    std::env::args()
        .map(|a| {
            if a.is_empty() || a.contains(|c: char| c.is_whitespace() || c == '"' || c == '\'') {
                format!("'{}'", a.replace('\'', "'\\''"))
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

pub use smlm_run::options::check_numbers;
