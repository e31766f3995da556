//! What stops a localization run: a frame that cannot be read, settings
//! that cannot run on the movie, a camera region that does not fit, a
//! sink that fails, an interruption.

use smlm_core::{CameraError, FrameError};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PipelineError {
    /// (`err` is not a `source`: its text is already in the message, and a
    /// source would be printed twice by error chains.)
    #[error("reading frame {}: {err}", index + 1)]
    Frame { index: usize, err: FrameError },
    #[error("writing localizations: {0}")]
    Sink(String),
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error("{0}")]
    Config(String),
    #[error("interrupted")]
    Interrupted,
}
