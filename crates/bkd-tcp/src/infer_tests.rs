//! The inference paths against the fp32 eval-mode model, on random weights
//! with non-trivial BatchNorm statistics, at a small input size.

use super::*;
use crate::config::Preset;

/// A tcp-5.4m at 64×160 (grid 2×5) with random BatchNorm γ, β, running
/// mean and variance, so that folding is exercised away from identity.
fn model() -> TcpModel {
    tch::manual_seed(7);
    let cfg = Preset::Tcp5m.config().with_input(64, 160);
    let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
    tch::no_grad(|| {
        for (k, mut v) in m.vs.variables() {
            let bn = k.contains(".bn") || k.contains("downsample.1.");
            if !bn {
                continue;
            }
            let n = v.size();
            let r = if k.ends_with("running_mean") || k.ends_with(".bias") {
                Tensor::randn(&n, (Kind::Float, Device::Cpu)) * 0.2
            } else if k.ends_with("running_var") || k.ends_with(".weight") {
                Tensor::rand(&n, (Kind::Float, Device::Cpu)) + 0.5
            } else {
                continue;
            };
            v.copy_(&r);
        }
    });
    m
}

fn inputs() -> (Tensor, Tensor, Tensor) {
    let o = (Kind::Float, Device::Cpu);
    let state = Tensor::rand([2, 9], o);
    (
        Tensor::randn([2, 3, 64, 160], o),
        state,
        Tensor::randn([2, 2], o) * 10.0,
    )
}

fn max_abs(t: &Tensor) -> f64 {
    t.abs().max().double_value(&[])
}

fn rel_err(got: &Tensor, want: &Tensor) -> f64 {
    max_abs(&(got.to_kind(Kind::Float) - want)) / max_abs(want).max(1e-12)
}

#[test]
fn fp32_paths_match_the_eval_model() {
    let m = model();
    let x = inputs();
    let want = tch::no_grad(|| m.model.forward_t(&x.0, &x.1, &x.2, false));
    for layout in [Layout::Contiguous, Layout::ChannelsLast, Layout::Mkldnn] {
        let o = InferOptions {
            precision: Precision::Float,
            layout,
            device: Device::Cpu,
        };
        let im = InferenceModel::new(&m, o).unwrap();
        let got = im.forward(&x.0, &x.1, &x.2).unwrap();
        for ((name, g), (_, w)) in got.heads.predictions().into_iter().zip(want.predictions()) {
            let e = rel_err(g, w);
            assert!(e <= 1e-4, "{} {name}: relative error {e:.2e}", o.name());
        }
        assert!(
            rel_err(&got.layer4, &want.layer4) <= 1e-4,
            "{} layer4",
            o.name()
        );
        assert!(rel_err(&got.feature_emb, &want.feature_emb) <= 1e-4);
        // the lean driving pass gives the same two outputs
        let d = im.drive(&x.0, &x.1, &x.2).unwrap();
        assert!(rel_err(&d.pred_wp, &want.pred_wp) <= 1e-4);
        assert!(rel_err(&d.action_index, &want.action_index) <= 1e-4);
    }
    // the source model is untouched (its own pass still gives the same)
    let again = tch::no_grad(|| m.model.forward_t(&x.0, &x.1, &x.2, false));
    assert_eq!(max_abs(&(again.pred_wp - &want.pred_wp)), 0.0);
}

/// bf16 perception (8-bit mantissa: one rounding is ≤ 2^-9 ≈ 0.2% relative;
/// 17 layers of accumulated rounding give a few per cent on the features),
/// fp32 heads. Bounds, about 10× the errors measured here (0.7 mm on
/// waypoints of up to 1.1 m, 4e-4 on logits spanning 0.31, 1e-5 on
/// probabilities): waypoints within 1 cm + 1% of their largest magnitude,
/// logits within 1% of their range, action probabilities within 0.005
/// (absolute). The errors are printed (`--nocapture`).
/// Whether this CPU has what oneDNN's bf16 convolution weights need
/// (libtorch's `mkldnn_check_low_precision`): AVX-512 BW, VL and DQ, or
/// AVX-NE-CONVERT.
fn cpu_has_onednn_bf16() -> bool {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags: Vec<&str> = info
        .lines()
        .find(|l| l.starts_with("flags"))
        .map(|l| l.split_whitespace().collect())
        .unwrap_or_default();
    let has = |f: &str| flags.contains(&f);
    (has("avx512bw") && has("avx512vl") && has("avx512dq")) || has("avx_ne_convert")
}

#[test]
fn bf16_paths_are_close_to_the_eval_model() {
    let m = model();
    let x = inputs();
    let want = tch::no_grad(|| m.model.forward_t(&x.0, &x.1, &x.2, false));
    let wp_scale = max_abs(&want.pred_wp);
    let lg_range = (want.action_index.max() - want.action_index.min()).double_value(&[]);
    let p_want = want.action_index.softmax(1, Kind::Float);
    for layout in [Layout::ChannelsLast, Layout::Mkldnn] {
        let o = InferOptions {
            precision: Precision::BFloat16,
            layout,
            device: Device::Cpu,
        };
        if layout == Layout::Mkldnn && !cpu_has_onednn_bf16() {
            // oneDNN's bf16 weights need AVX-512 BW/VL/DQ or AVX-NE-CONVERT:
            // elsewhere building the path is an error that says so.
            let e = InferenceModel::new(&m, o).unwrap_err().to_string();
            assert!(e.contains("bf16"), "{e}");
            println!("{}: unavailable on this CPU, as expected", o.name());
            continue;
        }
        let im = InferenceModel::new(&m, o).unwrap();
        let d = im.drive(&x.0, &x.1, &x.2).unwrap();
        assert_eq!(d.pred_wp.kind(), Kind::Float);
        let wp_err = max_abs(&(&d.pred_wp - &want.pred_wp));
        let lg_err = max_abs(&(&d.action_index - &want.action_index));
        let p_err = max_abs(&(d.action_index.softmax(1, Kind::Float) - &p_want));
        println!(
            "{}: waypoints max |err| {wp_err:.4} m (largest |wp| {wp_scale:.3} m), logits {lg_err:.4} (range {lg_range:.3}), probabilities {p_err:.5}",
            o.name()
        );
        assert!(
            wp_err <= 0.01 + 0.01 * wp_scale,
            "{} waypoints {wp_err}",
            o.name()
        );
        assert!(lg_err <= 0.01 * lg_range, "{} logits {lg_err}", o.name());
        assert!(p_err <= 0.005, "{} probabilities {p_err}", o.name());
    }
}

#[test]
fn bad_inputs_are_named_errors() {
    let m = model();
    let im = InferenceModel::new(&m, InferOptions::fp32(Device::Cpu)).unwrap();
    let x = inputs();
    let wrong = Tensor::zeros([2, 3, 64, 100], (Kind::Float, Device::Cpu));
    let e = im.drive(&wrong, &x.1, &x.2).unwrap_err().to_string();
    assert!(e.contains("image"), "{e}");
    let e = im
        .forward(&x.0, &x.1.narrow(1, 0, 5), &x.2)
        .unwrap_err()
        .to_string();
    assert!(e.contains("state"), "{e}");
    assert_eq!(
        InferOptions::bf16_channels_last(Device::Cpu).name(),
        "folded-bf16-cl"
    );
}
