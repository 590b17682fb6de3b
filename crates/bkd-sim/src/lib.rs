//! `bkd-sim`: a small synthetic driving world, a stand-in for CARLA (not a
//! replacement): it records expert drives as Bench2Drive-layout clips and
//! scores planners closed loop with Bench2Drive's metrics
//! (`docs/sim.md`).
//!
//! - [`geom`], [`map`], [`agents`], [`world`]: the world (roads, lane graph,
//!   the ego and the other actors, how they move together).
//! - [`route`], [`scenario`]: routes, commands, the 16 scenario types, route set.
//! - [`expert`]: the privileged rule-based driver.
//! - [`sensors`]: the camera rig and rendering of the three front cameras.
//! - [`visuals`]: visual variety per instance (weather and time of day,
//!   actor sizes and colours, marking wear, buildings), or the plain look.
//! - [`light_view`]: whether a camera planner can see its own traffic light.
//! - [`clip`]: the Bench2Drive clip writer (`sim gen`).
//! - [`metrics`], [`eval`]: Bench2Drive's closed-loop scoring and the
//!   evaluator, which drives any [`eval::Policy`]; [`run_record`]: what
//!   produced a run folder (`run.json`), checked when it is resumed.
//!
//! The crate knows no model: the policies that run one, or TCP's
//! controller (a TCP model, the oracle ceiling, the blind floor), and the
//! floor→ceiling references live in `bkd-eval`.

pub mod agents;
pub mod clip;
pub mod eval;
pub mod expert;
pub mod geom;
pub mod light_view;
pub mod map;
pub mod metrics;
pub mod render;
pub mod route;
pub mod run_record;
pub mod scenario;
pub mod sensors;
pub mod signals;
pub mod visuals;
pub mod world;

#[cfg(test)]
mod eval_tests;
#[cfg(test)]
mod light_view_tests;

use std::path::PathBuf;

/// Errors of `bkd-sim`. Each variant that wraps a library's error keeps it
/// as its [`std::error::Error::source`], with the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file could not be encoded or parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: serde_json::Error,
    },
    /// A run folder's `run.json` does not parse.
    #[error("{path}: {source} (use --restart to discard this run folder)")]
    RunRecord {
        /// The `run.json` file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: serde_json::Error,
    },
    /// An image could not be JPEG-encoded.
    #[error("{path}: image: {source}")]
    JpegEncode {
        /// The file (`<memory>` for an in-memory image).
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: jpeg_encoder::EncodingError,
    },
    /// An image could not be decoded.
    #[error("{path}: image: {source}")]
    ImageDecode {
        /// The file (`<memory>` for in-memory bytes).
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: image::ImageError,
    },
    /// A top-down plot could not be drawn or written.
    #[error("{path}: image: {source}")]
    Render {
        /// The PNG file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: render::RenderError,
    },
    /// bkd-data could not build a policy's input image.
    #[error("policy: image: {0}")]
    PolicyImage(#[source] bkd_data::Error),
    /// A call of a policy's model runtime (libtorch, for a TCP model)
    /// failed.
    #[error("policy: {what}: {source}")]
    Torch {
        /// What was being done (`waypoints`, `logits`).
        what: &'static str,
        /// What went wrong (the runtime's own error).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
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
    /// Another process writes the run folder (`bkd_core::lock`).
    #[error(transparent)]
    Lock(#[from] bkd_core::lock::LockError),
    /// The evaluation stopped between routes on a stop signal
    /// (`bkd_core::stop`): the routes in flight finished and were written,
    /// no new one was started; running it again resumes.
    #[error("stopped by {signal} after {done} of {total} routes; the same command resumes ({})", out.display())]
    Stopped {
        /// The signal.
        signal: bkd_core::stop::Signal,
        /// Routes with a result file.
        done: usize,
        /// Routes in the set.
        total: usize,
        /// The run folder.
        out: PathBuf,
    },
}

impl SimError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.into(),
            source,
        }
    }

    /// A JSON error on `path`.
    pub fn json(path: impl Into<PathBuf>, source: serde_json::Error) -> Self {
        SimError::Json {
            path: path.into(),
            source,
        }
    }
}
