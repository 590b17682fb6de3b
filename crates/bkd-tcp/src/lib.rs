//! `bkd-tcp`: TCP (Trajectory-guided Control Prediction, Wu et al. 2022) as
//! trained on Bench2Drive, weight-compatible with the PyTorch reference
//! (docs/models.md).
//!
//! - [`config`]: [`TcpConfig`], the four [`Preset`]s and model cards.
//! - [`model`]: [`Tcp`] (`new`, `forward` / `forward_t` → [`TcpOutput`]).
//! - [`tap`]: [`TcpInput`], the named feature [`Tap`]s with shapes from the
//!   config, [`TcpOutput::task_outputs`].
//! - [`frozen`]: [`FrozenTcp`], an eval-mode, no-grad, frozen teacher.
//! - [`infer`]: [`InferenceModel`], the BatchNorm-folded inference path
//!   (fp32 / bf16, contiguous / channels-last / oneDNN), built once.
//! - [`resnet`], [`layers`]: torchvision-layout ResNet, Sequential-indexed
//!   MLPs and `GRUCell` with PyTorch key names.
//! - [`controller`]: the two-PID trajectory controller.
//! - [`fusion`]: Bench2Drive's `only_traj` / `only_ctrl` / `merge` modes and
//!   the agent's limits after them ([`AgentLimits`], [`PostProcess`]).
//! - [`weights`]: strict load / save of a model's safetensors.
//! - [`checks`]: non-finite inputs, weights made for another input size.
//! - [`input`]: the 9-d measurement vector and the command one-hot.
//! - [`actions`]: the 39-entry discrete action table.

pub mod actions;
pub mod checks;
pub mod config;
pub mod controller;
pub mod error;
pub mod frozen;
pub mod fusion;
pub mod infer;
pub mod input;
pub mod layers;
pub mod loss;
pub mod model;
pub mod resnet;
pub mod tap;
pub mod weights;

pub use config::{ModelCard, Preset, TcpConfig};
pub use controller::{Control, TrajectoryController};
pub use error::{Error, Result};
pub use frozen::FrozenTcp;
pub use fusion::{AgentLimits, ControlFusion, FusionMode, PostProcess};
pub use infer::{InferOptions, InferenceModel};
pub use model::{Tcp, TcpOutput, parameter_count};
pub use tap::{Tap, TcpInput};
