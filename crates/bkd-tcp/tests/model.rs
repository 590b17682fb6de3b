//! Model-level tests: parameter counts of the presets, the teacher's exact
//! key → shape table (written from docs/models.md, "State-dict keys and shapes"), output shapes,
//! train / eval behaviour, strict save → load.

use bkd_core::checkpoint::StorageDtype;
use bkd_tcp::weights::{TcpModel, key_shapes};
use bkd_tcp::{Preset, TcpConfig, parameter_count};
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor};

fn inputs(b: i64, h: i64, w: i64) -> (Tensor, Tensor, Tensor) {
    let image = Tensor::randn([b, 3, h, w], (Kind::Float, Device::Cpu));
    let state = Tensor::zeros([b, 9], (Kind::Float, Device::Cpu));
    let _ = state.narrow(1, 6, 1).fill_(1.0);
    let tp = Tensor::from_slice(&[10.0f32, 1.0]).repeat([b, 1]);
    (image, state, tp)
}

#[test]
fn parameter_counts_of_presets() {
    let want = [26_593_444i64, 16_485_284, 10_214_564, 5_361_084];
    for (p, w) in Preset::ALL.into_iter().zip(want) {
        let m = TcpModel::new(&p.config(), Device::Cpu).unwrap();
        let n = parameter_count(&m.vs);
        assert_eq!(n, w, "{p}");
        let rel = (n - p.nominal_parameters()) as f64 / p.nominal_parameters() as f64;
        assert!(
            rel.abs() <= 0.01,
            "{p}: {n} is {:.2}% off its name",
            rel * 100.0
        );
    }
}

/// The teacher's state dict as docs/models.md, "State-dict keys and shapes", lists it (without
/// `num_batches_tracked`, which carries no weights).
fn teacher_table() -> BTreeMap<String, Vec<i64>> {
    let mut t = BTreeMap::new();
    let mut put = |k: String, s: &[i64]| {
        assert!(t.insert(k, s.to_vec()).is_none());
    };
    let bn = |put: &mut dyn FnMut(String, &[i64]), p: &str, c: i64| {
        for n in ["weight", "bias", "running_mean", "running_var"] {
            put(format!("{p}.{n}"), &[c]);
        }
    };
    put("perception.conv1.weight".into(), &[64, 3, 7, 7]);
    bn(&mut put, "perception.bn1", 64);
    let mut cin = 64;
    for (s, n) in [3, 4, 6, 3].into_iter().enumerate() {
        let c = 64 << s;
        for i in 0..n {
            let p = format!("perception.layer{}.{i}", s + 1);
            put(format!("{p}.conv1.weight"), &[c, cin, 3, 3]);
            bn(&mut put, &format!("{p}.bn1"), c);
            put(format!("{p}.conv2.weight"), &[c, c, 3, 3]);
            bn(&mut put, &format!("{p}.bn2"), c);
            if s > 0 && i == 0 {
                put(format!("{p}.downsample.0.weight"), &[c, cin, 1, 1]);
                bn(&mut put, &format!("{p}.downsample.1"), c);
            }
            cin = c;
        }
    }
    put("perception.fc.weight".into(), &[1000, 512]);
    put("perception.fc.bias".into(), &[1000]);
    let linears: &[(&str, i64, i64)] = &[
        ("measurements.0", 9, 128),
        ("measurements.2", 128, 128),
        ("join_traj.0", 1128, 512),
        ("join_traj.2", 512, 512),
        ("join_traj.4", 512, 256),
        ("join_ctrl.0", 640, 512),
        ("join_ctrl.2", 512, 512),
        ("join_ctrl.4", 512, 256),
        ("speed_branch.0", 1000, 256),
        ("speed_branch.2", 256, 256),
        ("speed_branch.5", 256, 1),
        ("value_branch_traj.0", 256, 256),
        ("value_branch_traj.2", 256, 256),
        ("value_branch_traj.5", 256, 1),
        ("value_branch_ctrl.0", 256, 256),
        ("value_branch_ctrl.2", 256, 256),
        ("value_branch_ctrl.5", 256, 1),
        ("feature_branch_traj.0", 256, 1536),
        ("feature_branch_ctrl.0", 256, 1536),
        ("policy_head.0", 256, 256),
        ("policy_head.2", 256, 256),
        ("output_ctrl.0", 256, 256),
        ("output_ctrl.2", 256, 256),
        ("action_head", 256, 39),
        ("output_traj", 256, 2),
        ("init_att.0", 128, 256),
        ("init_att.2", 256, 232),
        ("wp_att.0", 512, 256),
        ("wp_att.2", 256, 232),
        ("merge.0", 768, 512),
        ("merge.2", 512, 256),
    ];
    for (k, i, o) in linears {
        put(format!("{k}.weight"), &[*o, *i]);
        put(format!("{k}.bias"), &[*o]);
    }
    for (k, i) in [("decoder_ctrl", 295), ("decoder_traj", 4)] {
        put(format!("{k}.weight_ih"), &[768, i]);
        put(format!("{k}.weight_hh"), &[768, 256]);
        put(format!("{k}.bias_ih"), &[768]);
        put(format!("{k}.bias_hh"), &[768]);
    }
    t
}

#[test]
fn teacher_keys_and_shapes_are_the_references() {
    let m = TcpModel::new(&TcpConfig::teacher_26m(), Device::Cpu).unwrap();
    let got = key_shapes(&m.vs);
    let want = teacher_table();
    let missing: Vec<_> = want.keys().filter(|k| !got.contains_key(*k)).collect();
    let extra: Vec<_> = got.keys().filter(|k| !want.contains_key(*k)).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "missing {missing:?}, extra {extra:?}"
    );
    for (k, s) in &want {
        assert_eq!(&got[k], s, "{k}");
    }
    // Perception alone, as the reference counts it.
    let perception: i64 = got
        .iter()
        .filter(|(k, _)| k.starts_with("perception.") && !k.contains("running_"))
        .map(|(_, s)| s.iter().product::<i64>())
        .sum();
    assert_eq!(perception, 21_797_672);
}

fn assert_shapes(out: &bkd_tcp::TcpOutput, b: i64, t: i64, grid: i64) {
    let want: [(&str, Vec<i64>); 9] = [
        ("pred_wp", vec![b, t, 2]),
        ("pred_speed", vec![b, 1]),
        ("pred_value_traj", vec![b, 1]),
        ("pred_value_ctrl", vec![b, 1]),
        ("pred_features_traj", vec![b, 1536]),
        ("pred_features_ctrl", vec![b, 1536]),
        ("action_index", vec![b, 39]),
        ("future_action_index", vec![b, t, 39]),
        ("future_feature", vec![b, t, 1536]),
    ];
    for ((name, tensor), (wn, ws)) in out.predictions().into_iter().zip(want) {
        assert_eq!(name, wn);
        assert_eq!(tensor.size(), ws, "{name}");
    }
    assert_eq!(out.init_att.size(), vec![b, grid]);
}

#[test]
fn output_shapes_full_size_smallest_preset() {
    tch::manual_seed(1);
    let cfg = Preset::Tcp5m.config();
    let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
    let (i, s, tp) = inputs(1, 256, 900);
    m.model.check_inputs(&i, &s, &tp).unwrap();
    let out = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, false));
    assert_shapes(&out, 1, 4, 232);
    assert_eq!(out.layer4.size(), vec![1, 256, 8, 29]);
    assert_eq!(out.stem.size(), vec![1, 32, 64, 225]);
    assert_eq!(out.layer1.size(), vec![1, 32, 64, 225]);
    assert_eq!(out.layer2.size(), vec![1, 64, 32, 113]);
    assert_eq!(out.layer3.size(), vec![1, 128, 16, 57]);
    assert_eq!(out.feature_emb.size(), vec![1, 256]);
    assert_eq!(out.j_traj.size(), vec![1, 192]);
    assert_eq!(out.j_ctrl.size(), vec![1, 192]);
    // Softmax attention sums to one.
    let s = out
        .init_att
        .sum_dim_intlist(1, false, Kind::Float)
        .double_value(&[0]);
    assert!((s - 1.0).abs() < 1e-5);
}

#[test]
fn output_shapes_small_input_and_bad_inputs() {
    let cfg = Preset::Tcp10m.config().with_input(64, 96);
    let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
    let (i, s, tp) = inputs(3, 64, 96);
    let out = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, false));
    assert_shapes(&out, 3, 4, 2 * 3);
    assert_eq!(out.layer4.size(), vec![3, 512, 2, 3]);
    let (bad, _, _) = inputs(3, 64, 128);
    let e = m.model.check_inputs(&bad, &s, &tp).unwrap_err();
    assert!(e.to_string().contains("image"), "{e}");
    let e = m
        .model
        .check_inputs(&i, &s.narrow(1, 0, 8), &tp)
        .unwrap_err();
    assert!(e.to_string().contains("state"), "{e}");
    // Construction rejects an input size the backbone cannot stride.
    let e = bkd_tcp::Tcp::new(m.vs.root() / "other", &cfg.with_input(20, 96)).unwrap_err();
    assert!(e.to_string().contains("image_height"), "{e}");
}

#[test]
fn train_and_eval_modes() {
    tch::manual_seed(2);
    let cfg = Preset::Tcp5m.config().with_input(64, 64);
    let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
    let (i, s, tp) = inputs(2, 64, 64);
    let rm = |m: &TcpModel| m.vs.variables()["perception.bn1.running_mean"].copy();
    let before = rm(&m);
    // Eval: deterministic, BatchNorm statistics frozen.
    let a = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, false));
    let b = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, false));
    for ((n, x), (_, y)) in a.predictions().into_iter().zip(b.predictions()) {
        assert!(x.equal(y), "{n} differs between two eval passes");
    }
    assert!(rm(&m).equal(&before));
    // Train: running statistics move.
    let _ = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, true));
    assert!(
        !rm(&m).equal(&before),
        "train mode did not update BatchNorm statistics"
    );
    // With dropout 0 the only train/eval difference is BatchNorm: a train
    // pass and an eval pass on the batch statistics agree on the perception
    // when the running statistics are set to the batch's own. Cheaper proof:
    // dropout 0 makes two train passes identical (no randomness left).
    let cfg0 = TcpConfig {
        dropout: 0.0,
        ..cfg.clone()
    };
    let m0 = TcpModel::new(&cfg0, Device::Cpu).unwrap();
    let x = tch::no_grad(|| m0.model.forward_t(&i, &s, &tp, true));
    let y = tch::no_grad(|| m0.model.forward_t(&i, &s, &tp, true));
    assert!(x.pred_speed.equal(&y.pred_speed) && x.action_index.equal(&y.action_index));
    // With dropout 0.5, two train passes differ in the dropout heads only:
    // the trajectory (no dropout on its path) is equal, the speed is not.
    let p = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, true));
    let q = tch::no_grad(|| m.model.forward_t(&i, &s, &tp, true));
    assert!(p.pred_wp.allclose(&q.pred_wp, 1e-6, 1e-6, false));
    assert!(!p.pred_speed.equal(&q.pred_speed));
}

#[test]
fn save_load_round_trip_is_bit_exact() {
    tch::manual_seed(3);
    let cfg = Preset::Tcp5m.config().with_input(64, 64);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tcp.safetensors");
    let a = TcpModel::new(&cfg, Device::Cpu).unwrap();
    a.save(&path, StorageDtype::F32).unwrap();
    let b = TcpModel::load(&cfg, Device::Cpu, &path).unwrap();
    let (va, vb) = (a.vs.variables(), b.vs.variables());
    assert_eq!(va.len(), vb.len());
    for (k, t) in &va {
        assert!(t.equal(&vb[k]), "{k}");
    }
    let (i, s, tp) = inputs(1, 64, 64);
    let x = tch::no_grad(|| a.model.forward_t(&i, &s, &tp, false));
    let y = tch::no_grad(|| b.model.forward_t(&i, &s, &tp, false));
    assert!(x.pred_wp.equal(&y.pred_wp));
}

#[test]
fn strict_load_lists_wrong_shape_missing_and_unexpected() {
    let cfg = Preset::Tcp5m.config().with_input(64, 64);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.safetensors");
    let a = TcpModel::new(&cfg, Device::Cpu).unwrap();
    let mut named: Vec<(String, Tensor)> =
        a.vs.variables()
            .into_iter()
            .filter(|(k, _)| k != "output_traj.bias")
            .map(|(k, t)| {
                if k == "action_head.weight" {
                    (k, t.narrow(0, 0, 38))
                } else {
                    (k, t)
                }
            })
            .collect();
    named.push((
        "model.extra_head.weight".into(),
        Tensor::zeros([2], (Kind::Float, Device::Cpu)),
    ));
    bkd_core::checkpoint::save_tensors(&named, &path, StorageDtype::F32).unwrap();
    let e = bkd_tcp::weights::load(&a.vs, &path)
        .unwrap_err()
        .to_string();
    for needle in [
        "bad.safetensors",
        "output_traj.bias",
        "model.extra_head.weight",
        "action_head.weight",
    ] {
        assert!(e.contains(needle), "'{needle}' not in: {e}");
    }
    assert!(e.contains("[38, 192]") && e.contains("[39, 192]"), "{e}");
}
