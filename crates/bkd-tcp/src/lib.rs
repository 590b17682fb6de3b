//! `bkd-tcp`: TCP (Trajectory-guided Control Prediction, Wu et al. 2022) as
//! trained on Bench2Drive, weight-compatible with the PyTorch reference
//! (`reference/tcp-b2d.md`).
//!
//! - [`input`]: the 9-d measurement vector and the command one-hot.
//! - [`actions`]: the 39-entry discrete action table.

pub mod actions;
pub mod input;
