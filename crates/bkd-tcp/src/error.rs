//! The error type of `bkd-tcp`.

use std::path::PathBuf;

/// Errors of `bkd-tcp`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration field has an invalid value.
    #[error("TCP config: field '{field}': {reason}")]
    Config {
        /// The offending field.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// An input tensor has the wrong shape or type.
    #[error("TCP input '{name}': {reason}")]
    Input {
        /// The input's name (`image`, `state`, `target_point`).
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A preset name that is not one of the four.
    #[error("unknown TCP preset '{0}': use tcp-26.6m, tcp-16.6m, tcp-10.3m or tcp-5.4m")]
    UnknownPreset(String),
    /// A name (fusion mode, post-process, …) that is not one of the known ones.
    #[error("unknown {what} '{name}': use {expected}")]
    UnknownName {
        /// What was being named (`fusion mode`, `post-process`).
        what: &'static str,
        /// The name given.
        name: String,
        /// The accepted names.
        expected: &'static str,
    },
    /// A model-card or config TOML file could not be read or parsed
    /// ([`bkd_core::read_toml`]: the file and the source error, whose
    /// message names the field and line).
    #[error(transparent)]
    Toml(#[from] bkd_core::TomlError),
    /// Weights whose attention grid (`init_att.2` / `wp_att.2`, the only
    /// size-dependent keys) is for another input size than the model's.
    #[error(
        "{}: weights are for a {cells}-cell attention grid, i.e. {grids}; this model is built for a {height}×{width} image, whose grid is {}×{} = {} cells: give images of the size the weights were made for",
        path.display(), grid.0, grid.1, grid.0 * grid.1
    )]
    WeightsInputSize {
        /// The weights file.
        path: PathBuf,
        /// Grid cells in the file (`init_att.2.bias` length).
        cells: i64,
        /// The grids with that many cells and their image sizes, as text.
        grids: String,
        /// The model's image height.
        height: i64,
        /// The model's image width.
        width: i64,
        /// The model's grid (gh, gw).
        grid: (i64, i64),
        /// The key-by-key mismatch.
        #[source]
        source: Box<Error>,
    },
    /// Checkpoint I/O or another `bkd-core` failure.
    #[error(transparent)]
    Core(#[from] bkd_core::Error),
    /// A libtorch call failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
