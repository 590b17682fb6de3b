//! Import of a Lightning-style PyTorch TCP checkpoint: torch writes a
//! `.ckpt` whose `state_dict` keys carry the `model.` prefix and
//! `num_batches_tracked` buffers; `scripts/import_tcp_checkpoint.py`
//! converts it; our model loads the result strictly and holds exactly the
//! original tensors.

use bkd_tcp::Preset;
use bkd_tcp::weights::TcpModel;
use std::path::Path;
use tch::Device;

#[test]
fn lightning_checkpoint_imports_and_loads_strictly() {
    let dir = tempfile::tempdir().unwrap();
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts");
    let ckpt = dir.path().join("tcp.ckpt");
    let direct = dir.path().join("direct.safetensors");
    let make = format!(
        "import sys, torch; sys.path.insert(0, {s:?}); import tcp_reference as r\n\
         torch.manual_seed(5); m = r.build('tcp-5.4m', 64, 64)\n\
         sd = m.state_dict()\n\
         torch.save({{'epoch': 3, 'state_dict': {{'model.' + k: v for k, v in sd.items()}}}}, {c:?})\n\
         r.write_safetensors({{k: v for k, v in sd.items() if 'num_batches' not in k}}, {d:?})\n",
        s = scripts.to_str().unwrap(),
        c = ckpt.to_str().unwrap(),
        d = direct.to_str().unwrap()
    );
    let py = |args: &[&str]| {
        let o = bkd_testsupport::python_command()
            .args(args)
            .output()
            .expect("python runs");
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    py(&["-c", &make]);
    let out = dir.path().join("tcp.safetensors");
    let script = scripts.join("import_tcp_checkpoint.py");
    let msg = py(&[
        script.to_str().unwrap(),
        ckpt.to_str().unwrap(),
        out.to_str().unwrap(),
    ]);

    let cfg = Preset::Tcp5m.config().with_input(64, 64);
    let m = TcpModel::load(&cfg, Device::Cpu, &out).unwrap();
    let want = bkd_core::checkpoint::read_tensors(&direct).unwrap();
    let vars = m.vs.variables();
    let n = bkd_tcp::parameter_count(&m.vs);
    assert!(msg.contains(&format!("{n} parameters")), "{msg}");
    assert_eq!(want.len(), vars.len());
    for (k, t) in want {
        assert!(vars[&k].equal(&t), "{k} differs after import");
    }
    // A file that is not a checkpoint fails with its name.
    let junk = dir.path().join("junk.ckpt");
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    let o = bkd_testsupport::python_command()
        .args([
            script.to_str().unwrap(),
            junk.to_str().unwrap(),
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("junk.ckpt"));
    // A checkpoint with a NaN weight or an F64 value beyond F32 is refused,
    // the key named.
    let nan = dir.path().join("nan.ckpt");
    py(&[
        "-c",
        &format!(
            "import torch; torch.save({{'state_dict': {{'model.a.weight': torch.tensor([1.0, float('nan')]), \
             'model.b.bias': torch.tensor([1e300], dtype=torch.float64)}}}}, {:?})",
            nan.to_str().unwrap()
        ),
    ]);
    let o = bkd_testsupport::python_command()
        .args([
            script.to_str().unwrap(),
            nan.to_str().unwrap(),
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("'a.weight': 1 of 2 values are NaN or infinite"),
        "{err}"
    );
}
