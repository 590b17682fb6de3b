//! The error type of `bkd-distill`.

/// Errors of the training engine.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A libtorch error.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// A loss or checkpoint error from `bkd-core`.
    #[error(transparent)]
    Core(#[from] bkd_core::Error),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
