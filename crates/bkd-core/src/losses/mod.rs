//! Every term of the BucketKD objective (docs/method.md, "Objective and variants")
//! as a plain function of tensors.
//!
//! - [`ib`]: the variational information-bottleneck loss `L_IB` and `L_z` (M1).
//! - [`swd`]: attention-weighted L1 (`L_w`, `L_w*`), ranking `L_rank`,
//!   entropy `L_e` (M2).
//! - [`task`]: the TCP task terms (docs/models.md, "TCP training objective").

pub mod ib;
pub mod swd;
pub mod task;
