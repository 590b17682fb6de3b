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
    /// The tensors given to a loss term (`bkd_buckets::loss`,
    /// `bkd_swd::loss`, `bkd_tcp::loss`, the objective) have shapes or
    /// dtypes that do not fit together.
    #[error("loss term '{term}': {detail}")]
    BadLossInput {
        /// The loss term (e.g. `vib`, `l_z`, `task.action`).
        term: &'static str,
        /// What does not fit (expected vs got shapes).
        detail: String,
    },
    /// A checkpoint's keys or shapes differ from the model's (every key listed).
    #[error(
        "{}",
        crate::checkpoint::describe_mismatch(path, missing, unexpected, mis_shaped)
    )]
    CheckpointMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// Model keys absent from the file.
        missing: Vec<String>,
        /// File keys the model does not have.
        unexpected: Vec<String>,
        /// Keys present on both sides with different shapes.
        mis_shaped: Vec<crate::checkpoint::ShapeMismatch>,
    },
    /// A file that is not a valid safetensors file (truncated, bad header,
    /// offsets that do not fit); `reason` says what is wrong.
    #[error("{path}: not a valid safetensors file: {reason}")]
    BadSafetensors {
        /// The file.
        path: PathBuf,
        /// What is wrong (e.g. `header says 812 bytes, file has 300 after the length`).
        reason: String,
    },
    /// A safetensors file whose header is not valid JSON.
    #[error("{path}: not a valid safetensors file: header is not valid JSON: {source}")]
    SafetensorsHeader {
        /// The file.
        path: PathBuf,
        /// The JSON parser's error.
        source: serde_json::Error,
    },
    /// A checkpoint whose keys and shapes fit but whose values do not: a
    /// non-floating-point tensor for a floating-point variable (not cast),
    /// NaN / infinite values, a negative BatchNorm `running_var`. Every
    /// bad key is listed.
    #[error("{}", crate::checkpoint::describe_bad_values(path, problems))]
    CheckpointValues {
        /// The checkpoint file.
        path: PathBuf,
        /// One entry per bad key.
        problems: Vec<crate::checkpoint::ValueProblem>,
    },
    /// A file could not be written (the disk full, a read-only folder):
    /// the OS's message, e.g. "No space left on device (os error 28)".
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// libtorch failed on a named file.
    #[error("{path}: {source}")]
    TorchFile {
        /// The file.
        path: PathBuf,
        /// libtorch's error.
        source: tch::TchError,
    },
    /// A file cannot be written because its folder does not exist.
    #[error("{path}: cannot write: folder '{}' does not exist", folder.display())]
    NoFolder {
        /// The file to be written.
        path: PathBuf,
        /// Its missing parent folder.
        folder: PathBuf,
    },
    /// The same key twice in tensors to be saved.
    #[error("{path}: key '{key}' given twice")]
    DuplicateKey {
        /// The checkpoint file being written.
        path: PathBuf,
        /// The repeated key.
        key: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
