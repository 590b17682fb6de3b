//! `bkd-core`: the pieces every other crate of bucketkd-rs stands on.
//!
//! - [`error`]: the crate's error type.
//! - [`atomic`]: the one atomic file write (temporary, fsync, rename).
//! - [`checkpoint`]: strict safetensors load / atomic save.
//! - [`toml_file`]: the one TOML-file reader ([`read_toml`]).
//! - [`stop`]: stopping at the next safe point on SIGTERM / SIGINT / SIGUSR1.
//! - [`lock`]: one writer per folder (an advisory lock on `FOLDER/.lock`).
//!
//! Losses (every term of the BucketKD objective, docs/method.md) and
//! strict checkpoint I/O live here as plain functions of tensors; this crate
//! knows nothing of models, data files, devices to choose or the command
//! line (the binary picks the device; the Python locator for parity tests
//! is the dev-only `bkd-testsupport`).

pub mod atomic;
pub mod checkpoint;
pub mod error;
pub mod lock;
pub mod losses;
pub mod objective;
pub mod stop;
pub mod tcp_io;
pub mod toml_file;

pub use error::{Error, Result};
pub use toml_file::{TomlError, read_toml, read_toml_with_base};
