//! Data-parallel training on libtorch's own distributed engine, c10d
//! (docs/distributed.md).
//!
//! - [`ProcessGroup`]: a rendezvous through c10d's `TCPStore` and a Gloo
//!   process group over it (CPU tensors; CUDA tensors go through host
//!   memory) or an NCCL one (CUDA tensors; in builds that found the CUDA
//!   and NCCL headers, [`has_nccl`]), with in-place all-reduce, broadcast,
//!   barrier and synchronised BatchNorm
//!   ([`ProcessGroup::sync_batch_norm`]). Every c10d failure — a peer that
//!   died, a timeout, no GPU — comes back as an [`Error`].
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
pub use group::{Backend, DEFAULT_BUCKET_BYTES, GroupConfig, ProcessGroup, has_nccl};
pub use launch::{LaunchReport, free_port, launch};
