//! The error type of `bkd-eval`.

use std::path::PathBuf;

/// Errors of an evaluation. The errors of the crates it calls are wrapped
/// whole (transparent: their messages and sources are theirs).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A training-engine error from `bkd-distill` (its validation pass, a
    /// run folder's config or checkpoints, an atomic write, TensorBoard).
    #[error(transparent)]
    Distill(Box<bkd_distill::Error>),
    /// A closed-loop error from `bkd-sim` (a route folder, a reference
    /// run; failing routes are scored 0 instead).
    #[error(transparent)]
    Sim(Box<bkd_sim::SimError>),
    /// A libtorch error.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// A model error from `bkd-tcp` (a config, a preset name, weights).
    #[error(transparent)]
    Tcp(#[from] bkd_tcp::Error),
    /// A data error from `bkd-data`.
    #[error(transparent)]
    Data(#[from] bkd_data::Error),
    /// Another process writes the evaluation folder (`bkd_core::lock`).
    #[error(transparent)]
    Lock(#[from] bkd_core::lock::LockError),
    /// TCP weights a policy was to drive with could not be loaded.
    #[error("{path}: {source}")]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// What went wrong (boxed: bkd-tcp's error is large).
        #[source]
        source: Box<bkd_tcp::Error>,
    },
    /// Evaluation input that cannot be used (a missing clip folder, a run
    /// folder without weights), naming the file.
    #[error("{path}: {detail}")]
    Input {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong with it.
        detail: String,
    },
    /// A setting out of range or inconsistent (`field` dotted, e.g.
    /// `closed_loop.per_type`).
    #[error("config '{field}': {detail}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong with it.
        detail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A chart could not be drawn.
    #[error("plot {path}: {detail}")]
    Plot {
        /// The PNG being written.
        path: PathBuf,
        /// The drawing error.
        detail: String,
    },
}

impl Error {
    /// The stop signal behind this error, if it is a stop (a closed loop
    /// after its routes in flight, a training-engine stop).
    pub fn stop_signal(&self) -> Option<bkd_core::stop::Signal> {
        match self {
            Error::Sim(e) => match e.as_ref() {
                bkd_sim::SimError::Stopped { signal, .. } => Some(*signal),
                _ => None,
            },
            Error::Distill(e) => e.stop_signal(),
            _ => None,
        }
    }

    /// An [`Error::Config`].
    pub fn config(field: impl Into<String>, detail: impl Into<String>) -> Self {
        Error::Config {
            field: field.into(),
            detail: detail.into(),
        }
    }

    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

// The engine's and the simulator's errors are boxed so that `Error` stays
// under clippy's large-error bound; `?` converts them as `#[from]` would.
impl From<bkd_core::atomic::AtomicWriteError> for Error {
    fn from(e: bkd_core::atomic::AtomicWriteError) -> Self {
        Error::io(e.path, e.source)
    }
}

impl From<bkd_distill::Error> for Error {
    fn from(e: bkd_distill::Error) -> Self {
        Error::Distill(Box::new(e))
    }
}

impl From<bkd_sim::SimError> for Error {
    fn from(e: bkd_sim::SimError) -> Self {
        Error::Sim(Box::new(e))
    }
}
