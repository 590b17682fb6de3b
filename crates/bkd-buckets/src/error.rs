//! The error type of `bkd-buckets`.

use std::path::PathBuf;

/// Errors of `bkd-buckets`.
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
    /// A planning-states TOML file could not be read or parsed
    /// ([`bkd_core::read_toml`]: the file and the source error).
    #[error(transparent)]
    Toml(#[from] bkd_core::TomlError),
    /// Planning-states TOML text could not be parsed.
    #[error("{path}: {source}")]
    TomlRead {
        /// The file (`<string>` when parsed from memory).
        path: PathBuf,
        /// The parser's message (names the line and field).
        source: toml::de::Error,
    },
    /// Planning states could not be written as TOML.
    #[error("writing planning states as TOML: {0}")]
    TomlWrite(#[from] toml::ser::Error),
    /// A planning-state spec is invalid.
    #[error("{origin}: planning state '{state}', field '{field}': {detail}")]
    BadSpec {
        /// Where the spec came from (a file path, or `preset <name>`).
        origin: String,
        /// The state's name (or its index when the name itself is bad).
        state: String,
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        detail: String,
    },
    /// A scene-facts value cannot be labelled (NaN or infinite).
    #[error("scene facts of sample {sample}, field '{field}': {detail}")]
    BadFacts {
        /// Index of the sample in the slice given.
        sample: usize,
        /// The offending field of `SceneFacts`.
        field: &'static str,
        /// What is wrong with it.
        detail: String,
    },
    /// A feature tap is not a B×C×H×W map.
    #[error("{which} feature tap: expected a B×C×H×W map, got shape {shape:?}")]
    BadTap {
        /// `teacher` or `student`.
        which: &'static str,
        /// The shape received.
        shape: Vec<i64>,
    },
    /// Teacher and student taps have different spatial sizes, so their
    /// channel means cannot share one IB encoder.
    #[error(
        "teacher tap {teacher:?} and student tap {student:?} differ in spatial size (H×W); \
         tap layers whose maps have the same H×W"
    )]
    TapMismatch {
        /// Teacher tap shape (B×C×H×W).
        teacher: Vec<i64>,
        /// Student tap shape (B×C×H×W).
        student: Vec<i64>,
    },
    /// An IB input does not have the width the module was built for.
    #[error("IB input: expected B×{expected}, got shape {shape:?}")]
    IbInput {
        /// The module's `input_dim`.
        expected: i64,
        /// The shape received.
        shape: Vec<i64>,
    },
    /// An IB configuration value is invalid.
    #[error("IB config, field '{field}': {detail}")]
    BadIbConfig {
        /// The offending field of `IbConfig`.
        field: &'static str,
        /// What is wrong with it.
        detail: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
