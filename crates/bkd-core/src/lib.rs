//! `bkd-core`: the pieces every other crate of bucketkd-rs stands on.
//!
//! - [`error`]: the crate's error type.
//! - [`atomic`]: the one atomic file write (temporary, fsync, rename).
//! - [`checkpoint`]: strict safetensors load / atomic save.
//! - [`toml_file`]: the one TOML-file reader ([`read_toml`]).
//! - [`stop`]: stopping at the next safe point on SIGTERM / SIGINT / SIGUSR1.
//! - [`lock`]: one writer per folder (an advisory lock on `FOLDER/.lock`).
//!
//! This crate knows nothing of models, losses, data files, devices to
//! choose or the command line: each loss lives beside the module it trains
//! (`bkd_tcp::loss`, `bkd_buckets::loss`, `bkd_swd::loss`) and the objective
//! that assembles them in `bkd_distill::objective`; the binary picks the
//! device; the Python locator for parity tests is the dev-only
//! `bkd-testsupport`.

pub mod atomic;
pub mod checkpoint;
pub mod error;
pub mod lock;
pub mod stop;
pub mod tcp_io;
pub mod toml_file;

pub use error::{Error, Result};
pub use toml_file::{TomlError, read_toml, read_toml_with_base};
