//! Errors of the renderer (only the top-down plot can fail: bad bounds, or
//! a PNG that cannot be written). The camera rasteriser never fails: bad
//! geometry (non-finite numbers, degenerate shapes) is skipped.

use std::path::PathBuf;

/// What can go wrong in [`super::topdown`].
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A plot parameter is unusable.
    #[error("top-down plot: {field} {reason}")]
    InvalidPlot {
        /// The parameter, e.g. `bounds` or `px_per_m`.
        field: &'static str,
        /// Why it is unusable, with the value.
        reason: String,
    },
    /// Encoding or writing an image failed.
    #[error("writing image {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The encoder's or file system's error.
        #[source]
        source: image::ImageError,
    },
}
