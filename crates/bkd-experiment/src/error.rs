//! The error type of `bkd-experiment`.

use std::path::{Path, PathBuf};

impl From<bkd_distill::Error> for ExperimentError {
    fn from(e: bkd_distill::Error) -> Self {
        ExperimentError::Distill(Box::new(e))
    }
}

impl From<bkd_core::atomic::AtomicWriteError> for ExperimentError {
    fn from(e: bkd_core::atomic::AtomicWriteError) -> Self {
        ExperimentError::Io {
            path: e.path,
            source: e.source,
        }
    }
}

impl From<bkd_eval::Error> for ExperimentError {
    fn from(e: bkd_eval::Error) -> Self {
        ExperimentError::Eval(Box::new(e))
    }
}

/// Errors of the experiment runner.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A training-engine error (boxed: the engine's error holds the data
    /// reader's and model's errors inline).
    #[error(transparent)]
    Distill(Box<bkd_distill::Error>),
    /// An evaluation error (boxed, as the engine's).
    #[error(transparent)]
    Eval(Box<bkd_eval::Error>),
    /// A simulator error (recording clips).
    #[error(transparent)]
    Sim(#[from] bkd_sim::SimError),
    /// A data-reader error.
    #[error(transparent)]
    Data(#[from] bkd_data::Error),
    /// A model error.
    #[error(transparent)]
    Tcp(#[from] bkd_tcp::Error),
    /// A value of the experiment config.
    #[error("{file}: '{field}': {detail}")]
    Config {
        /// The config file.
        file: String,
        /// The dotted field.
        field: String,
        /// What is wrong.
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
    /// A JSON file that cannot be parsed or written.
    #[error("{path}: {detail}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The error.
        detail: String,
    },
    /// The runner refuses (an existing out folder, a changed config,
    /// overlapping seeds, a validation clip the reader cannot use).
    #[error("{0}")]
    Refused(String),
    /// Another process writes the experiment folder (`bkd_core::lock`).
    #[error(transparent)]
    Lock(#[from] bkd_core::lock::LockError),
    /// Stopped between cells by a stop signal (`bkd_core::stop`); every
    /// finished cell is recorded and `--resume` continues.
    #[error("stopped by {0} between cells")]
    Stopped(bkd_core::stop::Signal),
}

impl ExperimentError {
    /// The stop signal behind this error, if it is a stop: between cells,
    /// inside a training cell (after its checkpoint) or inside a closed
    /// loop (after the routes in flight).
    pub fn stop_signal(&self) -> Option<bkd_core::stop::Signal> {
        match self {
            ExperimentError::Stopped(s) => Some(*s),
            ExperimentError::Sim(bkd_sim::SimError::Stopped { signal, .. }) => Some(*signal),
            ExperimentError::Distill(e) => e.stop_signal(),
            ExperimentError::Eval(e) => e.stop_signal(),
            _ => None,
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        ExperimentError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn json(path: &Path, e: impl std::fmt::Display) -> Self {
        ExperimentError::Json {
            path: path.to_path_buf(),
            detail: e.to_string(),
        }
    }
}

/// `Result` with [`ExperimentError`].
pub type Result<T> = std::result::Result<T, ExperimentError>;
