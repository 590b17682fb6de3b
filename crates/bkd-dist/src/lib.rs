//! Data-parallel training on libtorch's own distributed engine, c10d
//! (docs/distributed.md).
//!
//! - [`ProcessGroup`]: a rendezvous through c10d's `TCPStore` and a Gloo
//!   process group over it (CPU tensors; CUDA tensors go through host
//!   memory), with in-place all-reduce, broadcast and barrier. Every c10d
//!   failure — a peer that died, a timeout — comes back as an [`Error`].
//! - [`DistEnv`]: the torchrun-style environment (`MASTER_ADDR`,
//!   `MASTER_PORT`, `RANK`, `WORLD_SIZE`, `LOCAL_RANK`).
//! - [`launch`]: starts N local copies of the current program with that
//!   environment (`bkd train --nproc N`), and stops all when one fails.

mod env;
mod error;
mod group;
mod launch;

pub use env::{DistEnv, vars};
pub use error::{Error, Result};
pub use group::{DEFAULT_BUCKET_BYTES, GroupConfig, ProcessGroup};
pub use launch::{LaunchReport, free_port, launch};
