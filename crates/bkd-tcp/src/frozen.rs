//! A frozen teacher: a TCP whose parameters take no gradient, that runs in
//! evaluation mode (BatchNorm running statistics, no dropout) under
//! `no_grad`, built in one constructor. Its API has no training-mode pass,
//! so a teacher cannot be run in training mode (which would update its
//! BatchNorm statistics) by mistake.

use crate::Result;
use crate::config::TcpConfig;
use crate::model::{Tcp, TcpOutput};
use crate::tap::TcpInput;
use crate::weights::TcpModel;
use std::path::Path;
use tch::{Device, nn};

/// A TCP teacher in evaluation mode with frozen parameters.
#[derive(Debug)]
pub struct FrozenTcp {
    vs: nn::VarStore,
    model: Tcp,
}

impl FrozenTcp {
    /// Freezes a built model (every variable `requires_grad = false`).
    pub fn new(m: TcpModel) -> Self {
        let TcpModel { mut vs, model } = m;
        vs.freeze();
        FrozenTcp { vs, model }
    }

    /// Builds the architecture `cfg` on `device`, loads `path` strictly
    /// (PyTorch key names) and freezes it.
    pub fn load(cfg: &TcpConfig, device: Device, path: &Path) -> Result<Self> {
        Ok(Self::new(TcpModel::load(cfg, device, path)?))
    }

    /// The eval-mode pass under `no_grad`: outputs carry no graph.
    pub fn forward(&self, x: &TcpInput) -> TcpOutput {
        tch::no_grad(|| {
            self.model
                .forward_t(&x.image, &x.state, &x.target_point, false)
        })
    }

    /// The architecture.
    pub fn config(&self) -> &TcpConfig {
        self.model.config()
    }

    /// The (frozen) variables, read-only: for hashing, snapshots, saving.
    pub fn vars(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The device the teacher lives on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }
}
