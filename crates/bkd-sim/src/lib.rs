//! `bkd-sim`: a small synthetic driving world, a stand-in for CARLA (not a
//! replacement): it records expert drives as Bench2Drive-layout clips and
//! scores planners closed loop with Bench2Drive's metrics
//! (`docs/sim.md`).
//!
//! - [`geom`], [`map`], [`world`]: the world (roads, lane graph, agents, ego).
//! - [`route`], [`scenario`]: routes, commands, the 8 scenario types, route set.
//! - [`expert`]: the privileged rule-based driver.
//! - [`sensors`]: the camera rig and rendering of the three front cameras.
//! - [`clip`]: the Bench2Drive clip writer (`sim gen`).
//! - [`metrics`], [`eval`]: Bench2Drive's closed-loop scoring and the evaluator.
//! - [`tcp_policy`]: a bkd-tcp model as a closed-loop policy.
//! - [`oracle`]: the privileged ceiling policy (perfect waypoints through
//!   TCP's controller), a reference, never a baseline.

pub mod clip;
pub mod eval;
pub mod expert;
pub mod geom;
pub mod map;
pub mod metrics;
pub mod oracle;
pub mod render;
pub mod route;
pub mod scenario;
pub mod sensors;
pub mod tcp_policy;
pub mod world;

#[cfg(test)]
mod eval_tests;

use std::path::PathBuf;

/// Errors of `bkd-sim`.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// A JSON file could not be encoded or parsed.
    #[error("{path}: {detail}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
    /// An image could not be encoded or written.
    #[error("{path}: image: {detail}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
    /// A route could not be built on the map.
    #[error("route: {0}")]
    Route(String),
    /// A policy failed or returned an invalid control.
    #[error("policy: {0}")]
    Policy(String),
    /// A bad argument or configuration.
    #[error("config: {0}")]
    Config(String),
}

impl SimError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.into(),
            source,
        }
    }
}
