//! Figures for smlm validation reports, rendered to PNG.
//!
//! Two kinds of figure:
//!
//! - [`LinePlot`]: one or more [`Series`] of (x, y) points on linear or
//!   logarithmic axes (precision vs photons, σx/σy vs background, …), with a
//!   title, axis labels, a legend and ticks chosen so their labels never
//!   overlap (decades on log axes, 1-2-5 steps on short log spans).
//! - [`Heatmap`]: a categorical grid of values (bias over read noise ×
//!   background, …), with a colour bar, optional values printed in the cells
//!   and grey cells for missing (non-finite) values.
//!
//! Text uses an embedded DejaVu Sans (see `assets/LICENSE-DejaVu.txt`), so
//! Greek letters and the usual signs render (σ, µ, ×, ⁻, ², …) without any
//! system font. Everything is drawn at twice the requested size and
//! averaged down, which anti-aliases lines and markers. The PNG is written to
//! a temporary file next to the target and renamed onto it, so a failure
//! never leaves a half-written figure.
//!
//! ```no_run
//! use smlm_plot::{LinePlot, Series, Style};
//! let plot = LinePlot {
//!     title: "x precision vs photons".into(),
//!     x_label: "photons per localization".into(),
//!     y_label: "σx (nm)".into(),
//!     log_x: true,
//!     log_y: true,
//!     series: vec![
//!         Series::new("CRLB", vec![(100.0, 30.0), (10000.0, 3.0)], Style::Line),
//!         Series::new("measured", vec![(100.0, 32.0), (10000.0, 3.2)], Style::Points),
//!     ],
//!     ..Default::default()
//! };
//! plot.render_png(std::path::Path::new("precision.png"), 900, 600)?;
//! # Ok::<(), smlm_plot::PlotError>(())
//! ```

use std::io;
use std::path::{Path, PathBuf};

mod canvas;
mod color;
mod heatmap;
mod label;
mod line;
mod text;
mod ticks;

pub use color::PALETTE;
pub use label::{draw_text, text_width, TextAlign};

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Style {
    /// A solid line through the points, in the order given.
    #[default]
    Line,
    /// A dashed line through the points (e.g. a theoretical bound).
    Dashed,
    /// Markers only.
    Points,
    /// A solid line with a marker at each point.
    LinePoints,
}

/// One curve of a [`LinePlot`].
///
/// Points that are not finite (and, on a log axis, not positive) are left
/// out; a line is broken where such a point was, rather than bridging it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend text; an empty label keeps the series out of the legend.
    pub label: String,
    /// The (x, y) points, drawn in this order.
    pub points: Vec<(f64, f64)>,
    /// Line, dashes or markers.
    pub style: Style,
    /// Index into [`PALETTE`] (taken modulo its length). `None` gives the
    /// series the colour of its position in [`LinePlot::series`], so give
    /// two series the same index to pair, say, a measured precision with
    /// its CRLB line. The marker shape follows the colour.
    pub color: Option<usize>,
}

impl Series {
    /// A series with an automatic colour.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, style: Style) -> Self {
        Self {
            label: label.into(),
            points,
            style,
            color: None,
        }
    }

    /// The same series with colour `index` of [`PALETTE`].
    pub fn with_color(mut self, index: usize) -> Self {
        self.color = Some(index);
        self
    }
}

/// A line/scatter plot with optional log axes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LinePlot {
    /// Drawn centred above the plot; may be empty.
    pub title: String,
    /// Horizontal axis label, with its unit, e.g. "background (e⁻/px)".
    pub x_label: String,
    /// Vertical axis label, with its unit, e.g. "σx (nm)".
    pub y_label: String,
    /// Logarithmic x axis (non-positive x values are left out).
    pub log_x: bool,
    /// Logarithmic y axis (non-positive y values are left out).
    pub log_y: bool,
    /// The curves, drawn in order (later ones on top).
    pub series: Vec<Series>,
    /// Fixed x range (lo < hi, both > 0 on a log axis); `None` fits the data
    /// with a little padding.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range; `None` fits the data (inside the x range) with padding.
    pub y_range: Option<(f64, f64)>,
}

/// A grid of values over two categorical axes.
///
/// Cell (ix, iy) shows `z[iy * x_values.len() + ix]`; columns are labelled
/// with `x_values` left to right, rows with `y_values` bottom to top. The
/// cells are all the same size whatever the spacing of the values. Values of
/// one sign use the viridis colour map; values of both signs (a bias map)
/// use a blue–white–red map centred on zero. Non-finite cells are grey.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Heatmap {
    /// Drawn centred above the plot; may be empty.
    pub title: String,
    /// Label of the columns' axis, with its unit.
    pub x_label: String,
    /// Label of the rows' axis, with its unit.
    pub y_label: String,
    /// One value per column (used as its tick label).
    pub x_values: Vec<f64>,
    /// One value per row (used as its tick label).
    pub y_values: Vec<f64>,
    /// Row-major values, `z[iy * nx + ix]`, `nx * ny` of them.
    pub z: Vec<f64>,
    /// Label of the colour bar, with its unit, e.g. "bias x (nm)".
    pub z_label: String,
    /// Print each cell's value in the cell.
    pub annotate: bool,
}

/// What can go wrong rendering a figure. The message is one line and names
/// the output file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// The directory that should hold the figure does not exist.
    #[error("cannot write {}: directory {} does not exist", .path.display(), .dir.display())]
    MissingDirectory { path: PathBuf, dir: PathBuf },
    /// Creating, writing or renaming the file failed.
    #[error("cannot write {}: {err}", .path.display())]
    Write { path: PathBuf, err: io::Error },
    /// A zero or absurd image size.
    #[error("cannot render {}: image size {width}×{height} px is not allowed (1 to 16384 px a side)", .path.display())]
    InvalidSize { path: PathBuf, width: u32, height: u32 },
    /// A fixed axis range that cannot be drawn.
    #[error("cannot render {}: {axis} range ({lo}, {hi}) is invalid: {reason}", .path.display())]
    InvalidRange {
        path: PathBuf,
        axis: &'static str,
        lo: f64,
        hi: f64,
        reason: &'static str,
    },
    /// Heatmap data whose shape does not match its labels.
    #[error("cannot render {}: {detail}", .path.display())]
    InvalidData { path: PathBuf, detail: String },
    /// The drawing library failed (font or rasterizer).
    #[error("cannot render {}: drawing failed: {detail}", .path.display())]
    Draw { path: PathBuf, detail: String },
    /// PNG encoding failed.
    #[error("cannot write {}: PNG encoding failed: {detail}", .path.display())]
    Encode { path: PathBuf, detail: String },
}

/// An error found while drawing, before it is tied to the output path.
#[derive(Debug)]
pub(crate) enum RenderError {
    Range {
        axis: &'static str,
        lo: f64,
        hi: f64,
        reason: &'static str,
    },
    Data(String),
    Draw(String),
}

impl RenderError {
    fn at(self, path: &Path) -> PlotError {
        let path = path.to_path_buf();
        match self {
            RenderError::Range { axis, lo, hi, reason } => PlotError::InvalidRange {
                path,
                axis,
                lo,
                hi,
                reason,
            },
            RenderError::Data(detail) => PlotError::InvalidData { path, detail },
            RenderError::Draw(detail) => PlotError::Draw { path, detail },
        }
    }
}

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>> for RenderError {
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        RenderError::Draw(e.to_string())
    }
}

impl LinePlot {
    /// Renders the plot to a `width` × `height` px RGB PNG at `path`.
    ///
    /// Empty series and series with no drawable point are allowed (an empty
    /// frame is drawn); a fixed range that is empty, non-finite or, on a log
    /// axis, not positive is an error.
    pub fn render_png(&self, path: &Path, width: u32, height: u32) -> Result<(), PlotError> {
        canvas::render_to_file(path, width, height, |area, scale| line::draw(self, area, scale))
    }
}

impl Heatmap {
    /// Renders the heatmap to a `width` × `height` px RGB PNG at `path`.
    ///
    /// An empty grid, or label counts that do not match `z`, is an error;
    /// all-NaN values give an all-grey grid.
    pub fn render_png(&self, path: &Path, width: u32, height: u32) -> Result<(), PlotError> {
        canvas::render_to_file(path, width, height, |area, scale| heatmap::draw(self, area, scale))
    }
}
