//! `bkd-nn`: the one layer kit used by `bkd-tcp`, `bkd-swd` and
//! `bkd-buckets`, so that every module of the project is built the way
//! PyTorch builds it — same parameter names, same initial distributions.
//!
//! PyTorch's defaults (`torch.nn.modules`, `reset_parameters`):
//!
//! | layer | weight | bias |
//! |---|---|---|
//! | `nn.Linear(in, out)` | kaiming-uniform, a = √5 ⇒ U(±1/√in) | U(±1/√in) |
//! | `nn.Conv2d(in, out, k)` | kaiming-uniform, a = √5 ⇒ U(±1/√(in·k·k)) | U(±1/√(in·k·k)) |
//! | `nn.BatchNorm2d(c)` | γ = 1 | β = 0; running mean 0, running var 1 |
//! | `nn.GRUCell(in, h)` | U(±1/√h) (all four tensors) | |
//!
//! tch's own defaults differ (its BatchNorm draws γ ~ U[0, 1], its Linear
//! has no bias initialiser of PyTorch's form), which is why every crate
//! builds layers through this kit. torchvision's ResNet overrides the
//! convolution default with kaiming-normal (fan-out, ReLU):
//! [`conv2d_torchvision`].

use tch::{Tensor, nn};

/// `U(lo, up)` as a tch initialiser.
fn uniform(bound: f64) -> nn::Init {
    nn::Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// `nn.Linear(i, o)` with PyTorch's default initialisation: weight `[o, i]`
/// and bias `[o]` both U(±1/√i).
pub fn linear(p: nn::Path, i: i64, o: i64) -> nn::Linear {
    let bound = 1.0 / (i as f64).sqrt();
    nn::linear(
        p,
        i,
        o,
        nn::LinearConfig {
            ws_init: uniform(bound),
            bs_init: Some(uniform(bound)),
            bias: true,
        },
    )
}

/// Geometry of a square 2-D convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input channels.
    pub c_in: i64,
    /// Output channels.
    pub c_out: i64,
    /// Kernel side k.
    pub kernel: i64,
    /// Stride.
    pub stride: i64,
    /// Zero padding.
    pub padding: i64,
    /// Whether the layer has a bias.
    pub bias: bool,
}

impl ConvSpec {
    /// A bias-free `k×k` convolution (what a ResNet uses).
    pub fn no_bias(c_in: i64, c_out: i64, kernel: i64, stride: i64, padding: i64) -> Self {
        Self {
            c_in,
            c_out,
            kernel,
            stride,
            padding,
            bias: false,
        }
    }

    fn config(&self, ws_init: nn::Init, bs_init: Option<nn::Init>) -> nn::ConvConfig {
        nn::ConvConfig {
            stride: self.stride,
            padding: self.padding,
            bias: self.bias,
            ws_init,
            bs_init: bs_init.unwrap_or(nn::Init::Const(0.0)),
            ..Default::default()
        }
    }

    /// fan_in = c_in · k · k.
    pub fn fan_in(&self) -> i64 {
        self.c_in * self.kernel * self.kernel
    }
}

/// `nn.Conv2d` with PyTorch's default initialisation: weight
/// `[c_out, c_in, k, k]` and bias U(±1/√fan_in), fan_in = c_in·k·k.
pub fn conv2d(p: nn::Path, s: ConvSpec) -> nn::Conv2D {
    let bound = 1.0 / (s.fan_in() as f64).sqrt();
    nn::conv2d(
        p,
        s.c_in,
        s.c_out,
        s.kernel,
        s.config(uniform(bound), Some(uniform(bound))),
    )
}

/// A convolution initialised as torchvision's ResNet does
/// (`kaiming_normal_(mode="fan_out", nonlinearity="relu")`: N(0, 2/fan_out),
/// fan_out = c_out·k·k); bias, if any, 0.
pub fn conv2d_torchvision(p: nn::Path, s: ConvSpec) -> nn::Conv2D {
    let init = nn::Init::Kaiming {
        dist: nn::init::NormalOrUniform::Normal,
        fan: nn::init::FanInOut::FanOut,
        non_linearity: nn::init::NonLinearity::ReLU,
    };
    nn::conv2d(p, s.c_in, s.c_out, s.kernel, s.config(init, None))
}

/// `nn.BatchNorm2d(c)` with PyTorch's defaults: eps 1e-5, momentum 0.1,
/// γ = 1, β = 0, running mean 0, running var 1.
pub fn batch_norm2d(p: nn::Path, c: i64) -> BatchNorm2d {
    let (eps, momentum) = (1e-5, 0.1);
    BatchNorm2d {
        eps,
        momentum,
        inner: nn::batch_norm2d(
            p,
            c,
            nn::BatchNormConfig {
                cudnn_enabled: true,
                eps,
                momentum,
                affine: true,
                ws_init: nn::Init::Const(1.0),
                bs_init: nn::Init::Const(0.0),
            },
        ),
    }
}

/// `nn.BatchNorm2d`: tch's [`nn::BatchNorm`] (keys `weight`, `bias`,
/// `running_mean`, `running_var`, `num_batches_tracked`; it derefs to it),
/// whose training-mode forward goes through the thread's
/// [`BatchNormSync`] when one is installed ([`install_batch_norm_sync`]):
/// that is how data-parallel training synchronises the batch statistics
/// of every BatchNorm in a model without the model knowing.
#[derive(Debug)]
pub struct BatchNorm2d {
    /// The layer and its variables.
    pub inner: nn::BatchNorm,
    /// ε added to the variance (the value `inner` was built with).
    pub eps: f64,
    /// Running-statistics momentum m: `r ← (1 − m)·r + m·batch statistic`.
    pub momentum: f64,
}

impl std::ops::Deref for BatchNorm2d {
    type Target = nn::BatchNorm;
    fn deref(&self) -> &nn::BatchNorm {
        &self.inner
    }
}

impl nn::ModuleT for BatchNorm2d {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        if train && let Some(y) = sync::forward(xs, self) {
            return y;
        }
        self.inner.forward_t(xs, train)
    }
}

/// A training-mode BatchNorm that computes its statistics over more than
/// this process's batch (bkd-distill implements it with a c10d process
/// group: synchronised BatchNorm).
pub trait BatchNormSync {
    /// `bn`'s training-mode forward pass on `xs` (N×C×H×W), updating its
    /// running statistics; an error (a collective that failed) is kept by
    /// the hook and reported by [`take_batch_norm_sync_error`].
    fn batch_norm(&self, xs: &Tensor, bn: &BatchNorm2d) -> Result<Tensor, String>;
}

/// Installs `s` for every training-mode [`BatchNorm2d`] forward pass on
/// this thread until the returned guard is dropped (the previous hook, if
/// any, is restored then).
pub fn install_batch_norm_sync(s: std::rc::Rc<dyn BatchNormSync>) -> BatchNormSyncGuard {
    let previous = sync::HOOK.with(|h| h.borrow_mut().replace(s));
    BatchNormSyncGuard { previous }
}

/// The first error of the installed hook since the last call, if any.
/// After an error the hook is bypassed (plain per-process BatchNorm, no
/// collectives) until the error is taken, so a forward pass that lost a
/// peer finishes quickly and the caller reports the error.
pub fn take_batch_norm_sync_error() -> Option<String> {
    sync::ERROR.with(|e| e.borrow_mut().take())
}

/// Keeps a [`BatchNormSync`] installed; dropping it uninstalls it.
#[must_use = "the hook is uninstalled when the guard is dropped"]
pub struct BatchNormSyncGuard {
    previous: Option<std::rc::Rc<dyn BatchNormSync>>,
}

impl Drop for BatchNormSyncGuard {
    fn drop(&mut self) {
        let previous = self.previous.take();
        sync::HOOK.with(|h| *h.borrow_mut() = previous);
    }
}

mod sync {
    use std::cell::RefCell;
    use std::rc::Rc;

    use tch::Tensor;

    use super::{BatchNorm2d, BatchNormSync};

    thread_local! {
        pub(super) static HOOK: RefCell<Option<Rc<dyn BatchNormSync>>> = const { RefCell::new(None) };
        pub(super) static ERROR: RefCell<Option<String>> = const { RefCell::new(None) };
    }

    /// The hook's output, or `None` (no hook, or an error pending).
    pub(super) fn forward(xs: &Tensor, bn: &BatchNorm2d) -> Option<Tensor> {
        if ERROR.with(|e| e.borrow().is_some()) {
            return None;
        }
        let hook = HOOK.with(|h| h.borrow().clone())?;
        match hook.batch_norm(xs, bn) {
            Ok(y) => Some(y),
            Err(msg) => {
                ERROR.with(|e| *e.borrow_mut() = Some(msg));
                None
            }
        }
    }
}

/// One element of a [`Sequential`], at the index it has in the reference.
#[derive(Debug)]
pub enum Step {
    /// `nn.Linear` (weight `[out, in]`, bias `[out]`).
    Linear(nn::Linear),
    /// `nn.ReLU`.
    Relu,
    /// `nn.LeakyReLU(slope)`.
    LeakyRelu(f64),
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
    /// LeakyReLU with this negative slope.
    LeakyRelu(f64),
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

impl Sequential {
    /// Builds the steps on `p / 0`, `p / 1`, … (only linear layers own keys).
    pub fn new(p: nn::Path, specs: &[Spec]) -> Self {
        let steps = specs
            .iter()
            .enumerate()
            .map(|(i, s)| match *s {
                Spec::Linear(a, b) => Step::Linear(linear(&p / i, a, b)),
                Spec::Relu => Step::Relu,
                Spec::LeakyRelu(q) => Step::LeakyRelu(q),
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

    /// The linear layers, in order.
    pub fn linears(&self) -> impl Iterator<Item = &nn::Linear> {
        self.steps.iter().filter_map(|s| match s {
            Step::Linear(l) => Some(l),
            _ => None,
        })
    }

    /// Applies the steps; dropout only when `train`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut x = x.shallow_clone();
        for s in &self.steps {
            x = match s {
                Step::Linear(l) => x.apply(l),
                Step::Relu => x.relu(),
                Step::LeakyRelu(q) => leaky_relu(&x, *q),
                Step::Dropout(q) => x.dropout(*q, train),
                Step::Softmax => x.softmax(1, x.kind()),
            };
        }
        x
    }
}

/// LeakyReLU as `max(x, 0) + slope · min(x, 0)` (PyTorch's formula for any
/// slope).
pub fn leaky_relu(x: &Tensor, slope: f64) -> Tensor {
    x.relu() - (-x).relu() * slope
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
    /// Builds the four parameters on `p`, initialised U(±1/√H) as PyTorch
    /// does.
    pub fn new(p: nn::Path, input: i64, hidden: i64) -> Self {
        let init = uniform(1.0 / (hidden as f64).sqrt());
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

#[cfg(test)]
mod tests;
