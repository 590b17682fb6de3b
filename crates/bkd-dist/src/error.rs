//! Errors of bkd-dist.

use std::path::PathBuf;

/// What can go wrong in distributed set-up, collectives or launching.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A c10d call failed (the message is c10d's own, e.g. a peer that
    /// closed its connection or a collective that timed out).
    #[error("{0}")]
    C10d(String),
    /// A distributed environment variable is malformed or missing.
    #[error("environment variable {var}={value:?}: {detail}")]
    Env {
        /// The variable.
        var: &'static str,
        /// Its value (empty when unset).
        value: String,
        /// What is wrong.
        detail: String,
    },
    /// A tensor argument the collectives cannot take.
    #[error("tensor '{name}': {detail}")]
    Tensor {
        /// Which tensor (its name or position).
        name: String,
        /// What is wrong.
        detail: String,
    },
    /// A libtorch tensor operation failed.
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    /// Starting or watching the local worker processes failed.
    #[error("launcher: {program}: {detail}")]
    Launch {
        /// The program launched.
        program: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

/// bkd-dist's result type.
pub type Result<T> = std::result::Result<T, Error>;
