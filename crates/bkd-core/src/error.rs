//! The error type of `bkd-core`.

use std::path::PathBuf;

/// Errors of `bkd-core`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A libtorch call failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// A device name that is neither `cpu`, `cuda` nor `cuda:N`.
    #[error("unknown device '{0}': use cpu, cuda or cuda:N")]
    BadDevice(String),
    /// CUDA was asked for but libtorch sees no GPU.
    #[error("device '{0}' asked for, but libtorch sees no CUDA device")]
    NoCuda(String),
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
