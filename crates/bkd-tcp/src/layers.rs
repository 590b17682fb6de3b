//! Building blocks with PyTorch's key names, from the project's layer kit
//! (`bkd-nn`, re-exported here): an `nn.Sequential`-like MLP whose linear
//! layers sit at their Sequential index (`join_traj.0`, `join_traj.2`, …),
//! and `nn.GRUCell` (`weight_ih`, `weight_hh`, `bias_ih`, `bias_hh`; gate
//! order r, z, n); plus TCP's attention pooling.

pub use bkd_nn::{GruCell, Sequential, Spec, Step, linear};
use tch::{Kind, Tensor};

/// Attention pooling: `att` (B×G, sums to 1) weights the G = h·w cells of
/// `map` (B×C×h×w), giving B×C: `Σ_{ij} map[:, :, i, j] · att[:, i·w + j]`.
pub fn attention_pool(map: &Tensor, att: &Tensor) -> Tensor {
    map.flatten(2, 3)
        .matmul(&att.unsqueeze(2).to_kind(map.kind()))
        .squeeze_dim(2)
}

/// `x` cast to `kind` when it differs (inputs follow the model's dtype).
pub fn as_kind(x: &Tensor, kind: Kind) -> Tensor {
    if x.kind() == kind {
        x.shallow_clone()
    } else {
        x.to_kind(kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attention_pool_is_weighted_sum() {
        // map: 1×1×2×2 = [[1, 2], [3, 4]], att = [0.1, 0.2, 0.3, 0.4] → 0.1+0.4+0.9+1.6 = 3.0
        let map = Tensor::from_slice(&[1f32, 2., 3., 4.]).view([1, 1, 2, 2]);
        let att = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4]).view([1, 4]);
        let v = attention_pool(&map, &att).double_value(&[0, 0]);
        assert!((v - 3.0).abs() < 1e-6);
    }
}
