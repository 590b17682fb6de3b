//! Initial statistics of every layer kind against PyTorch's defaults.

use super::*;
use tch::{Device, Kind, nn::VarStore};

fn stats(t: &Tensor) -> (f64, f64, f64, f64) {
    let t = t.detach().to_kind(Kind::Double);
    (
        t.min().double_value(&[]),
        t.max().double_value(&[]),
        t.mean(Kind::Double).double_value(&[]),
        t.std(true).double_value(&[]),
    )
}

/// U(±b): inside the bounds, near them, mean 0, std b/√3.
fn assert_uniform(name: &str, t: &Tensor, b: f64) {
    let (lo, hi, mean, std) = stats(t);
    assert!(lo >= -b && hi <= b, "{name}: [{lo}, {hi}] outside ±{b}");
    assert!(
        lo < -0.98 * b && hi > 0.98 * b,
        "{name}: [{lo}, {hi}] vs ±{b}"
    );
    assert!(mean.abs() < 0.02 * b, "{name}: mean {mean}");
    let want = b / 3f64.sqrt();
    assert!(
        (std / want - 1.0).abs() < 0.03,
        "{name}: std {std} vs {want}"
    );
}

#[test]
fn linear_matches_pytorch_default() {
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let l = linear(vs.root() / "fc", 400, 300);
    assert_eq!(l.ws.size(), [300, 400]);
    let b = 1.0 / 400f64.sqrt();
    assert_uniform("weight", &l.ws, b);
    // 300 bias values: bounds and mean only, loosely.
    let (lo, hi, _, _) = stats(l.bs.as_ref().unwrap());
    assert!(lo >= -b && hi <= b && lo < -0.9 * b && hi > 0.9 * b);
    let mut keys: Vec<_> = vs.variables().into_keys().collect();
    keys.sort();
    assert_eq!(keys, ["fc.bias", "fc.weight"]);
}

#[test]
fn conv_matches_pytorch_default() {
    tch::manual_seed(1);
    let vs = VarStore::new(Device::Cpu);
    let s = ConvSpec {
        bias: true,
        ..ConvSpec::no_bias(64, 128, 3, 1, 1)
    };
    let c = conv2d(vs.root() / "c", s);
    assert_eq!(c.ws.size(), [128, 64, 3, 3]);
    let b = 1.0 / (64.0 * 9.0f64).sqrt();
    assert_uniform("conv weight", &c.ws, b);
    let (lo, hi, _, _) = stats(c.bs.as_ref().unwrap());
    assert!(lo >= -b && hi <= b);
    let nb = conv2d(vs.root() / "n", ConvSpec::no_bias(3, 8, 7, 2, 3));
    assert!(nb.bs.is_none());
}

#[test]
fn torchvision_conv_is_kaiming_normal_fan_out() {
    tch::manual_seed(2);
    let vs = VarStore::new(Device::Cpu);
    let c = conv2d_torchvision(vs.root() / "c", ConvSpec::no_bias(64, 128, 3, 1, 1));
    let (_, _, mean, std) = stats(&c.ws);
    let want = (2.0 / (128.0 * 9.0f64)).sqrt();
    assert!(mean.abs() < 0.02 * want, "{mean}");
    assert!((std / want - 1.0).abs() < 0.03, "std {std} vs {want}");
}

#[test]
fn batch_norm_matches_pytorch_default() {
    let vs = VarStore::new(Device::Cpu);
    let bn = batch_norm2d(vs.root() / "bn", 256);
    let ones = Tensor::ones([256], (Kind::Float, Device::Cpu));
    let zeros = Tensor::zeros([256], (Kind::Float, Device::Cpu));
    assert!(bn.ws.as_ref().unwrap().equal(&ones), "γ must be 1");
    assert!(bn.bs.as_ref().unwrap().equal(&zeros), "β must be 0");
    assert!(bn.running_mean.equal(&zeros));
    assert!(bn.running_var.equal(&ones));
    // momentum 0.1: one training pass on data of mean 1 moves the running
    // mean from 0 to 0.1.
    let x = Tensor::ones([4, 256, 2, 2], (Kind::Float, Device::Cpu));
    let _ = x.apply_t(&bn, true);
    let m = bn.running_mean.mean(Kind::Float).double_value(&[]);
    assert!((m - 0.1).abs() < 1e-6, "running mean {m}");
}

#[test]
fn gru_cell_init_and_formula() {
    tch::manual_seed(3);
    let vs = VarStore::new(Device::Cpu);
    let g = GruCell::new(vs.root() / "g", 300, 256);
    let b = 1.0 / 256f64.sqrt();
    assert_uniform("weight_ih", &g.weight_ih, b);
    assert_uniform("weight_hh", &g.weight_hh, b);
    let x = Tensor::randn([3, 300], (Kind::Float, Device::Cpu));
    let h = Tensor::randn([3, 256], (Kind::Float, Device::Cpu));
    let d = (g.step(&x, &h) - g.step_explicit(&x, &h))
        .abs()
        .max()
        .double_value(&[]);
    assert!(d < 1e-5, "{d}");
}

#[test]
fn sequential_keys_follow_indices() {
    let vs = VarStore::new(Device::Cpu);
    let s = Sequential::new(
        vs.root() / "speed_branch",
        &[
            Spec::Linear(4, 3),
            Spec::Relu,
            Spec::Linear(3, 3),
            Spec::Dropout(0.5),
            Spec::LeakyRelu(0.1),
            Spec::Linear(3, 1),
        ],
    );
    assert_eq!(s.linears().count(), 3);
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
    let x = Tensor::from_slice(&[-2f32, 3.0]);
    let y = leaky_relu(&x, 0.1);
    assert_eq!(Vec::<f32>::try_from(y).unwrap(), [-0.2, 3.0]);
}

/// A hook that records its calls and doubles the plain output, or fails.
struct Doubling {
    calls: std::cell::Cell<usize>,
    fail: bool,
}

impl BatchNormSync for Doubling {
    fn batch_norm(&self, xs: &Tensor, bn: &BatchNorm2d) -> Result<Tensor, String> {
        self.calls.set(self.calls.get() + 1);
        if self.fail {
            return Err("peer gone".into());
        }
        Ok(tch::nn::ModuleT::forward_t(&bn.inner, xs, true) * 2.0)
    }
}

#[test]
fn batch_norm_sync_hook_runs_in_training_mode_only_and_reports_errors() {
    let vs = VarStore::new(Device::Cpu);
    let bn = batch_norm2d(vs.root() / "bn", 3);
    let x = Tensor::randn([4, 3, 2, 2], (Kind::Float, Device::Cpu));
    let plain = x.apply_t(&bn, true);
    let hook = std::rc::Rc::new(Doubling {
        calls: 0.into(),
        fail: false,
    });
    {
        let _g = install_batch_norm_sync(hook.clone());
        let y = x.apply_t(&bn, true);
        assert!(y.allclose(&(&plain * 2.0), 1e-6, 1e-6, false));
        assert_eq!(hook.calls.get(), 1);
        // Evaluation mode uses the running statistics: no hook.
        let _ = x.apply_t(&bn, false);
        assert_eq!(hook.calls.get(), 1);
    }
    // Uninstalled with the guard.
    let y = x.apply_t(&bn, true);
    assert!(y.allclose(&plain, 1e-6, 1e-6, false));
    assert_eq!(hook.calls.get(), 1);
    assert!(take_batch_norm_sync_error().is_none());

    // A failing hook: the error is kept, later layers bypass the hook, and
    // taking the error re-arms it.
    let failing = std::rc::Rc::new(Doubling {
        calls: 0.into(),
        fail: true,
    });
    let _g = install_batch_norm_sync(failing.clone());
    let y = x.apply_t(&bn, true);
    assert!(
        y.allclose(&plain, 1e-6, 1e-6, false),
        "falls back to plain BN"
    );
    let _ = x.apply_t(&bn, true);
    assert_eq!(failing.calls.get(), 1, "bypassed while an error is pending");
    assert_eq!(take_batch_norm_sync_error().as_deref(), Some("peer gone"));
    assert!(take_batch_norm_sync_error().is_none());
    let _ = x.apply_t(&bn, true);
    assert_eq!(failing.calls.get(), 2);
    let _ = take_batch_norm_sync_error();
}
