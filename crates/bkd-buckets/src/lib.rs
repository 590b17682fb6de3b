//! `bkd-buckets`: the planning states of BucketKD's M1 (BPFD,
//! docs/method.md, "M1 bucket-based planning-relevant feature distillation"): what the scene says ([`facts::SceneFacts`]),
//! bucket specs and presets ([`spec`]), labels ([`labels`]), edges fitted to
//! data ([`fit`]), and the variational information bottleneck ([`ib`]).
//! The M1 losses (`L_IB`, `L_z`) are beside the module, in [`loss`].

pub mod error;
pub mod facts;
pub mod fit;
pub mod ib;
pub mod labels;
pub mod loss;
pub mod spec;

pub use error::{Error, Result};
pub use fit::{FitOutcome, FitReport, fit_edges};
pub use ib::{
    IbConfig, IbEncoding, IbOutput, IbPair, InformationBottleneck, tap_features, tap_size,
};
pub use spec::{
    AtEdge, BucketSpec, Corridor, PlanningStates, Rule, StatePreset, Variable, VariableKind,
};
