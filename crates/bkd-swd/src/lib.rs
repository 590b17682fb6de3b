//! `bkd-swd`: BucketKD's safety-aware waypoint-attentive distillation (M2,
//! docs/method.md, "M2 safety-aware waypoint distillation"; paper §"Safety-Aware Waypoint-Attentive
//! Distillation").
//!
//! - [`config`]: [`SafetyKernelConfig`] (σ, τ, β, ε, Δt, closing-speed form,
//!   pairing, kernel kind) with the BucketKD and PlanKD presets.
//! - [`kernel`]: waypoint velocities, closing speed, time to collision, the
//!   proximity / TTC kernels and the per-waypoint safety kernel ψ, all as
//!   batched tensor ops.
//! - [`attention`]: the waypoint-attention module `a = softmax(Q·K/√d)` with
//!   its BEV encoder `f_bev` and waypoint encoder `f_w`.
//!
//! The losses that use ψ and `a` (`L_rank`, `L_e`, `L_w`, `L_w*`) are plain
//! tensor functions beside them, in [`loss`].

pub mod attention;
pub mod config;
pub mod error;
pub mod kernel;
pub mod loss;

pub use attention::{
    AttentionOutput, Precision, WaypointAttention, WaypointAttentionConfig, measurements_from_state,
};
pub use config::{ClosingSpeed, KernelKind, Pairing, SafetyKernelConfig};
pub use error::{Error, Result};
pub use kernel::{
    Obstacles, PairGeometry, SafetyTerms, Ttc, closing_speed, pair_geometry, proximity_kernel,
    safety_kernel, safety_terms, time_to_collision, ttc_kernel, waypoint_velocities,
};
