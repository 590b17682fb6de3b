//! The error type of `bkd-distill`.

use std::path::PathBuf;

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
    Buckets(Box<bkd_buckets::Error>),
    /// An attention / safety-kernel error from `bkd-swd`.
    #[error(transparent)]
    Swd(#[from] bkd_swd::Error),
    /// A data error from `bkd-data`.
    #[error(transparent)]
    Data(#[from] bkd_data::Error),
    /// A file that cannot be used or written as asked (TensorBoard events
    /// that cannot be written), naming the file.
    #[error("{path}: {detail}")]
    Input {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong with it.
        detail: String,
    },
    /// A distributed (c10d) error from `bkd-dist`: a rank that died or did
    /// not answer within the timeout, a bad environment.
    #[error(transparent)]
    Dist(#[from] bkd_dist::Error),
    /// A TOML file could not be read or parsed ([`bkd_core::read_toml`]:
    /// the file and the source error).
    #[error(transparent)]
    Toml(#[from] bkd_core::TomlError),
    /// A configuration value out of range or inconsistent (`field` as
    /// spelled in the TOML, dotted).
    #[error("config '{field}': {detail}")]
    Config {
        /// The field, e.g. `optim.lr`.
        field: String,
        /// What is wrong with it.
        detail: String,
    },
    /// The loss terms given to the objective (`objective::objective`) do not fit the variant
    /// (a term it needs is missing, or one it must not use is given).
    #[error("objective, variant '{variant}': term '{term}' {problem}")]
    ObjectiveTerm {
        /// The variant's name (`none`, `plankd`, `bucketkd`, …).
        variant: &'static str,
        /// The term (`l_w`, `l_ib`, …).
        term: &'static str,
        /// `is required but missing` or `must not be given`.
        problem: &'static str,
    },
    /// A distillation variant name that is not one of
    /// `none`, `plankd`, `bucketkd`, `bucketkd-m1`, `bucketkd-m2`.
    #[error("unknown variant '{given}': use {known}")]
    UnknownVariant {
        /// The name given.
        given: String,
        /// Every variant name, as `a, b, … or e`.
        known: String,
    },
    /// An objective weight (`alpha_z`, `alpha_r`, `alpha_e`) that is not finite and ≥ 0.
    #[error("objective weight '{field}': must be finite and >= 0, got {value}")]
    BadWeight {
        /// The field, as spelled in the TOML.
        field: &'static str,
        /// The value given.
        value: f64,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The optimiser was given a bad parameter list or a state that does
    /// not fit its parameters.
    #[error("optimizer: {0}")]
    Optim(String),
    /// A tensor that must be finite (a checkpoint's, a cache entry's) holds
    /// a NaN or an infinity.
    #[error("{path}: tensor '{tensor}' holds a non-finite value; refusing to write it")]
    NonFinite {
        /// The file that was to be written.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
    },
    /// A checkpoint folder that is incomplete or inconsistent.
    #[error("checkpoint {path}: {detail}")]
    Checkpoint {
        /// The checkpoint folder or file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A JSONL log line that cannot be parsed.
    #[error("{path}:{line}: {detail}")]
    Log {
        /// The log file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The parse error.
        detail: String,
    },
    /// Too many consecutive non-finite steps (the NaN guard).
    #[error(
        "{in_a_row} steps in a row had a non-finite '{term}' (limit {limit}); stopping \
         ({total} skipped in total). Lower the learning rate, enable gradient clipping, \
         or check the data"
    )]
    NonFiniteSteps {
        /// The objective term (or `grad`) that went non-finite last.
        term: String,
        /// Consecutive skipped steps.
        in_a_row: usize,
        /// The configured limit K.
        limit: usize,
        /// Skipped steps in the whole run.
        total: usize,
    },
    /// The teacher-output cache cannot be used (a file, not an entry).
    #[error("teacher cache {path}: {detail}")]
    Cache {
        /// The cache folder or file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// Metrics were given tensors whose shapes do not fit.
    #[error("metrics: {0}")]
    Metrics(String),
    /// Another process writes the folder (`bkd_core::lock`).
    #[error(transparent)]
    Lock(#[from] bkd_core::lock::LockError),
    /// The run stopped at a step boundary on a stop signal
    /// (`bkd_core::stop`) after writing its checkpoint and flushing its
    /// logs; the binary exits with `signal.exit_code()`.
    #[error("stopped at step {step} by {signal}; continue with --resume --out {}", out.display())]
    Stopped {
        /// The signal.
        signal: bkd_core::stop::Signal,
        /// Global steps done (the checkpoint's step).
        step: u64,
        /// The run folder.
        out: PathBuf,
    },
    /// A curve could not be drawn.
    #[error("plot {path}: {detail}")]
    Plot {
        /// The PNG being written.
        path: PathBuf,
        /// The drawing error.
        detail: String,
    },
}

impl Error {
    /// The stop signal behind this error, if it is a stop (a training run
    /// after its checkpoint).
    pub fn stop_signal(&self) -> Option<bkd_core::stop::Signal> {
        match self {
            Error::Stopped { signal, .. } => Some(*signal),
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

// The planning-state error is boxed so that `Error` stays under clippy's
// large-error bound (it holds paths and source errors inline); `?`
// converts it as it would with `#[from]`.
impl From<bkd_buckets::Error> for Error {
    fn from(e: bkd_buckets::Error) -> Self {
        Error::Buckets(Box::new(e))
    }
}
