//! The error type of `bkd-swd`.

/// Errors of `bkd-swd`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A libtorch call failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// An input tensor has the wrong shape.
    #[error("{name}: expected shape {expected}, got {got:?}")]
    Shape {
        /// Which argument (e.g. `obstacle_pos`).
        name: &'static str,
        /// The expected shape, in words (e.g. `B×J×2`).
        expected: String,
        /// The shape that was given.
        got: Vec<i64>,
    },
    /// A configuration value is out of range.
    #[error("config field '{field}': {message}")]
    Config {
        /// The field, as spelled in the TOML (e.g. `sigma`).
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
