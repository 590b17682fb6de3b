//! `bkd-core`: the pieces every other crate of bucketkd-rs stands on.
//!
//! - [`error`]: the crate's error type.
//! - [`device`]: device selection helpers shared by the binary and benchmarks.
//! - [`pytorch`]: a Python with the linked torch, for parity tests and benchmarks.
//! - [`checkpoint`]: strict safetensors load / atomic save.
//!
//! Losses (every term of the BucketKD objective, docs/method.md) and
//! strict checkpoint I/O live here as plain functions of tensors; this crate
//! knows nothing of models, data files or the command line.

pub mod checkpoint;
pub mod device;
pub mod error;
pub mod losses;
pub mod objective;
pub mod pytorch;
pub mod tcp_io;

pub use error::{Error, Result};
