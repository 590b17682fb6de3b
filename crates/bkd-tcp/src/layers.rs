//! Building blocks with PyTorch's key names: an `nn.Sequential`-like MLP
//! whose linear layers sit at their Sequential index (`join_traj.0`,
//! `join_traj.2`, …), and `nn.GRUCell` (`weight_ih`, `weight_hh`, `bias_ih`,
//! `bias_hh`; gate order r, z, n).

use tch::{Kind, Tensor, nn};

/// One element of a [`Sequential`], at the index it has in the reference.
#[derive(Debug)]
pub enum Step {
    /// `nn.Linear` (weight `[out, in]`, bias `[out]`).
    Linear(nn::Linear),
    /// `nn.ReLU`.
    Relu,
    /// `nn.Dropout(p)`; active only in training mode.
    Dropout(f64),
    /// `nn.Softmax(dim=1)`.
    Softmax,
}

/// What to build at one Sequential index.
#[derive(Debug, Clone, Copy)]
pub enum Spec {
    /// A linear layer `in → out`.
    Linear(i64, i64),
    /// ReLU.
    Relu,
    /// Dropout with probability p.
    Dropout(f64),
    /// Softmax over dim 1.
    Softmax,
}

/// An `nn.Sequential`: step `i` lives on path `p / i`, so its keys are the
/// reference's (`speed_branch.5.weight`).
#[derive(Debug)]
pub struct Sequential {
    /// The steps, in order.
    pub steps: Vec<Step>,
}

/// PyTorch's default `nn.Linear` initialisation: weight kaiming-uniform with
/// a = √5 (bound 1/√in), bias uniform(−1/√in, 1/√in).
pub fn linear(p: nn::Path, i: i64, o: i64) -> nn::Linear {
    let bound = 1.0 / (i as f64).sqrt();
    let cfg = nn::LinearConfig {
        ws_init: nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
        bs_init: Some(nn::Init::Uniform {
            lo: -bound,
            up: bound,
        }),
        bias: true,
    };
    nn::linear(p, i, o, cfg)
}

impl Sequential {
    /// Builds the steps on `p / 0`, `p / 1`, … (only linear layers own keys).
    pub fn new(p: nn::Path, specs: &[Spec]) -> Self {
        let steps = specs
            .iter()
            .enumerate()
            .map(|(i, s)| match *s {
                Spec::Linear(a, b) => Step::Linear(linear(&p / i, a, b)),
                Spec::Relu => Step::Relu,
                Spec::Dropout(q) => Step::Dropout(q),
                Spec::Softmax => Step::Softmax,
            })
            .collect();
        Sequential { steps }
    }

    /// `Linear → ReLU` for each `(in, out)` pair: `.0`, `.2`, `.4`, ….
    pub fn relu_mlp(p: nn::Path, dims: &[i64]) -> Self {
        let specs: Vec<Spec> = dims
            .windows(2)
            .flat_map(|w| [Spec::Linear(w[0], w[1]), Spec::Relu])
            .collect();
        Self::new(p, &specs)
    }

    /// Applies the steps; dropout only when `train`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut x = x.shallow_clone();
        for s in &self.steps {
            x = match s {
                Step::Linear(l) => x.apply(l),
                Step::Relu => x.relu(),
                Step::Dropout(q) => x.dropout(*q, train),
                Step::Softmax => x.softmax(1, x.kind()),
            };
        }
        x
    }
}

/// `nn.GRUCell(input, hidden)` with PyTorch's parameter names and formula:
///
/// ```text
/// r  = σ(W_ir x + b_ir + W_hr h + b_hr)
/// z  = σ(W_iz x + b_iz + W_hz h + b_hz)
/// n  = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
/// h' = (1 − z) ⊙ n + z ⊙ h
/// ```
/// with `weight_ih = [W_ir; W_iz; W_in]` (`[3H, in]`) and likewise
/// `weight_hh` (`[3H, H]`), `bias_ih`, `bias_hh` (`[3H]`).
#[derive(Debug)]
pub struct GruCell {
    /// `[3H, in]`.
    pub weight_ih: Tensor,
    /// `[3H, H]`.
    pub weight_hh: Tensor,
    /// `[3H]`.
    pub bias_ih: Tensor,
    /// `[3H]`.
    pub bias_hh: Tensor,
    /// Hidden size H.
    pub hidden: i64,
}

impl GruCell {
    /// Builds the four parameters on `p`, initialised uniform(−1/√H, 1/√H)
    /// as PyTorch does.
    pub fn new(p: nn::Path, input: i64, hidden: i64) -> Self {
        let k = 1.0 / (hidden as f64).sqrt();
        let init = nn::Init::Uniform { lo: -k, up: k };
        GruCell {
            weight_ih: p.var("weight_ih", &[3 * hidden, input], init),
            weight_hh: p.var("weight_hh", &[3 * hidden, hidden], init),
            bias_ih: p.var("bias_ih", &[3 * hidden], init),
            bias_hh: p.var("bias_hh", &[3 * hidden], init),
            hidden,
        }
    }

    /// One step: `x` is B×in, `h` is B×H; returns the new B×H hidden state
    /// (libtorch's `gru_cell`, the kernel behind PyTorch's `nn.GRUCell`).
    pub fn step(&self, x: &Tensor, h: &Tensor) -> Tensor {
        x.gru_cell(
            h,
            &self.weight_ih,
            &self.weight_hh,
            Some(&self.bias_ih),
            Some(&self.bias_hh),
        )
    }

    /// The same step written out gate by gate (the formula above); used to
    /// check [`GruCell::step`] and documents the gate order.
    pub fn step_explicit(&self, x: &Tensor, h: &Tensor) -> Tensor {
        let gi = x.linear(&self.weight_ih, Some(&self.bias_ih)).chunk(3, 1);
        let gh = h.linear(&self.weight_hh, Some(&self.bias_hh)).chunk(3, 1);
        let r = (&gi[0] + &gh[0]).sigmoid();
        let z = (&gi[1] + &gh[1]).sigmoid();
        let n = (&gi[2] + &r * &gh[2]).tanh();
        (z.ones_like() - &z) * n + &z * h
    }
}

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
    use tch::Device;

    #[test]
    fn sequential_keys_follow_indices() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = Sequential::new(
            vs.root() / "speed_branch",
            &[
                Spec::Linear(4, 3),
                Spec::Relu,
                Spec::Linear(3, 3),
                Spec::Dropout(0.5),
                Spec::Relu,
                Spec::Linear(3, 1),
            ],
        );
        let mut keys: Vec<String> = vs.variables().into_keys().collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "speed_branch.0.bias",
                "speed_branch.0.weight",
                "speed_branch.2.bias",
                "speed_branch.2.weight",
                "speed_branch.5.bias",
                "speed_branch.5.weight"
            ]
        );
    }

    #[test]
    fn gru_cell_matches_formula() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let g = GruCell::new(vs.root() / "g", 5, 7);
        let x = Tensor::randn([3, 5], (Kind::Float, Device::Cpu));
        let h = Tensor::randn([3, 7], (Kind::Float, Device::Cpu));
        let d = (g.step(&x, &h) - g.step_explicit(&x, &h))
            .abs()
            .max()
            .double_value(&[]);
        assert!(d < 1e-6, "{d}");
    }

    #[test]
    fn attention_pool_is_weighted_sum() {
        // map: 1×1×2×2 = [[1, 2], [3, 4]], att = [0.1, 0.2, 0.3, 0.4] → 0.1+0.4+0.9+1.6 = 3.0
        let map = Tensor::from_slice(&[1f32, 2., 3., 4.]).view([1, 1, 2, 2]);
        let att = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4]).view([1, 4]);
        let v = attention_pool(&map, &att).double_value(&[0, 0]);
        assert!((v - 3.0).abs() < 1e-6);
    }
}
