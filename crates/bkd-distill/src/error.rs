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
    /// A model error from `bkd-tcp`.
    #[error(transparent)]
    Tcp(#[from] bkd_tcp::Error),
    /// A planning-state / IB error from `bkd-buckets`.
    #[error(transparent)]
    Buckets(#[from] bkd_buckets::Error),
    /// An attention / safety-kernel error from `bkd-swd`.
    #[error(transparent)]
    Swd(#[from] bkd_swd::Error),
    /// A data error from `bkd-data`.
    #[error(transparent)]
    Data(#[from] bkd_data::Error),
    /// A run or step setting is invalid or inconsistent.
    #[error("config '{field}': {detail}")]
    Config {
        /// The field (dotted path, e.g. `optim.lr`).
        field: String,
        /// What is wrong.
        detail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

impl Error {
    /// A [`Error::Config`] for `field`.
    pub fn config(field: impl Into<String>, detail: impl Into<String>) -> Self {
        Error::Config {
            field: field.into(),
            detail: detail.into(),
        }
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
