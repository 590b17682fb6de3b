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
    /// A model-card or config TOML file could not be parsed.
    #[error("{path}: {reason}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// The parser's message (names the field).
        reason: String,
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
