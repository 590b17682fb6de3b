//! A TCP model's weights: strict safetensors load / save with the PyTorch
//! reference's key names (through `bkd_core::checkpoint`), the key → shape
//! table, and the channels-last layout trick of docs/performance.md, "Channels-last from tch".

use crate::config::TcpConfig;
use crate::model::Tcp;
use crate::{Error, Result};
use bkd_core::checkpoint::{self, StorageDtype};
use std::collections::BTreeMap;
use std::path::Path;
use tch::{Device, Tensor, nn};

/// A built model together with the store that owns its variables.
#[derive(Debug)]
pub struct TcpModel {
    /// The variables (keys = PyTorch state-dict keys).
    pub vs: nn::VarStore,
    /// The model.
    pub model: Tcp,
}

impl TcpModel {
    /// Builds a freshly initialised model on `device` (fp32).
    pub fn new(cfg: &TcpConfig, device: Device) -> Result<Self> {
        let vs = nn::VarStore::new(device);
        let model = Tcp::new(vs.root(), cfg)?;
        Ok(TcpModel { vs, model })
    }

    /// Builds a model and loads `path` into it strictly. Weights made for
    /// another input size fail with [`Error::WeightsInputSize`] (naming
    /// both sizes), other mismatches and bad values with `bkd-core`'s
    /// errors (every key listed).
    pub fn load(cfg: &TcpConfig, device: Device, path: &Path) -> Result<Self> {
        let m = Self::new(cfg, device)?;
        load(&m.vs, path).map_err(|e| crate::checks::explain_input_size(e, cfg, path))?;
        Ok(m)
    }

    /// Saves every variable (fp32 unless `dtype` says otherwise).
    pub fn save(&self, path: &Path, dtype: StorageDtype) -> Result<()> {
        save(&self.vs, path, dtype)
    }
}

/// Loads `path` into `vs` strictly: every missing, unexpected and
/// mis-shaped key is reported in one error, then every bad value (a
/// non-float tensor, NaN / infinite values, a negative `running_var`);
/// values take the model's dtype. [`TcpModel::load`] also names the input
/// size when only the attention grid differs.
pub fn load(vs: &nn::VarStore, path: &Path) -> Result<()> {
    checkpoint::load_varstore(vs, path).map_err(Error::from)
}

/// Saves `vs` atomically to `path` with floating-point tensors as `dtype`.
pub fn save(vs: &nn::VarStore, path: &Path, dtype: StorageDtype) -> Result<()> {
    checkpoint::save_varstore(vs, path, dtype).map_err(Error::from)
}

/// Every key of the store with its shape, sorted by key.
pub fn key_shapes(vs: &nn::VarStore) -> BTreeMap<String, Vec<i64>> {
    vs.variables()
        .into_iter()
        .map(|(k, t)| (k, t.size()))
        .collect()
}

/// `t` as a logically-NCHW tensor with NHWC strides (channels-last), which
/// oneDNN picks up: `t.permute(0,2,3,1).contiguous().permute(0,3,1,2)`.
/// Other ranks are returned unchanged.
pub fn channels_last(t: &Tensor) -> Tensor {
    if t.dim() == 4 {
        t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
    } else {
        t.shallow_clone()
    }
}

/// Re-lays every 4-D variable (the convolution weights) of `vs` as
/// channels-last, in place (`Tensor::set_data`). Values are unchanged.
pub fn to_channels_last(vs: &nn::VarStore) {
    tch::no_grad(|| {
        for (_, mut v) in vs.variables() {
            if v.dim() == 4 {
                let cl = channels_last(&v);
                v.set_data(&cl);
            }
        }
    })
}
