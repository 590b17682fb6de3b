//! Strict safetensors checkpoint I/O (DESIGN.md "Fixed choices"; STYLE.md §3).
//!
//! Loading compares the file's names and shapes with the model's both ways
//! and reports every missing, unexpected and mis-shaped key in one
//! [`Error::CheckpointMismatch`]; nothing is copied unless everything
//! matches. Values are converted to the model variable's dtype and device
//! (the file's dtype never leaks into the model). PyTorch's
//! `num_batches_tracked` buffers carry no weights and are ignored on both
//! sides. Saving writes fp32 by default, fp16 / bf16 on request, through a
//! temporary file in the same folder that is fsynced and renamed over the
//! target, so a crash never leaves a half-written checkpoint.

use crate::{Error, Result};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn::VarStore};

/// Suffix of PyTorch BatchNorm buffers that hold no weights and are ignored.
pub const IGNORED_SUFFIX: &str = "num_batches_tracked";

/// Floating-point storage type of a saved checkpoint. Default: `F32`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StorageDtype {
    /// 32-bit IEEE float (default; exact).
    #[default]
    F32,
    /// 16-bit IEEE half.
    F16,
    /// bfloat16.
    Bf16,
}

impl StorageDtype {
    /// The libtorch kind floating-point tensors are stored as.
    pub fn kind(self) -> Kind {
        match self {
            StorageDtype::F32 => Kind::Float,
            StorageDtype::F16 => Kind::Half,
            StorageDtype::Bf16 => Kind::BFloat16,
        }
    }
}

/// One key whose shape differs between the file and the model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeMismatch {
    /// The key.
    pub key: String,
    /// Shape in the file.
    pub file: Vec<i64>,
    /// Shape in the model.
    pub model: Vec<i64>,
}

/// Whether a key is one of PyTorch's weightless `num_batches_tracked`.
pub fn is_ignored_key(key: &str) -> bool {
    key == IGNORED_SUFFIX || key.ends_with(&format!(".{IGNORED_SUFFIX}"))
}

/// Text of [`Error::CheckpointMismatch`]: every list in full.
pub fn describe_mismatch(
    path: &Path,
    missing: &[String],
    unexpected: &[String],
    mis_shaped: &[ShapeMismatch],
) -> String {
    let mut s = format!(
        "{}: checkpoint does not match the model ({} missing, {} unexpected, {} mis-shaped)",
        path.display(),
        missing.len(),
        unexpected.len(),
        mis_shaped.len()
    );
    if !missing.is_empty() {
        let _ = write!(s, "\n  missing in file: {}", missing.join(", "));
    }
    if !unexpected.is_empty() {
        let _ = write!(s, "\n  unexpected in file: {}", unexpected.join(", "));
    }
    for m in mis_shaped {
        let _ = write!(
            s,
            "\n  mis-shaped: {} file {:?} vs model {:?}",
            m.key, m.file, m.model
        );
    }
    s
}

/// Reads every tensor of a safetensors file (CPU, the file's dtype).
pub fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor)>> {
    if !path.exists() {
        return Err(Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    Ok(Tensor::read_safetensors(path)?)
}

/// Copies `file` tensors into `model` variables strictly: same key set
/// (ignoring `num_batches_tracked`), same shapes, values cast to each model
/// variable's dtype and device. `path` only names the source in errors.
/// Nothing is written unless everything matches.
pub fn load_into(
    model: &BTreeMap<String, Tensor>,
    file: Vec<(String, Tensor)>,
    path: &Path,
) -> Result<()> {
    let file: BTreeMap<String, Tensor> = file
        .into_iter()
        .filter(|(k, _)| !is_ignored_key(k))
        .collect();
    let mut missing = Vec::new();
    let mut mis_shaped = Vec::new();
    for (k, v) in model.iter().filter(|(k, _)| !is_ignored_key(k)) {
        match file.get(k) {
            None => missing.push(k.clone()),
            Some(t) if t.size() != v.size() => mis_shaped.push(ShapeMismatch {
                key: k.clone(),
                file: t.size(),
                model: v.size(),
            }),
            Some(_) => {}
        }
    }
    let unexpected: Vec<String> = file
        .keys()
        .filter(|k| !model.contains_key(*k))
        .cloned()
        .collect();
    if !(missing.is_empty() && unexpected.is_empty() && mis_shaped.is_empty()) {
        return Err(Error::CheckpointMismatch {
            path: path.to_path_buf(),
            missing,
            unexpected,
            mis_shaped,
        });
    }
    tch::no_grad(|| -> Result<()> {
        for (k, v) in model.iter().filter(|(k, _)| !is_ignored_key(k)) {
            let src = file[k].f_to_device(v.device())?.f_to_kind(v.kind())?;
            let mut dst = v.shallow_clone();
            dst.f_copy_(&src)?;
        }
        Ok(())
    })
}

/// Loads a safetensors file into a `VarStore` strictly (see [`load_into`]).
pub fn load_varstore(vs: &VarStore, path: &Path) -> Result<()> {
    let model: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    load_into(&model, read_tensors(path)?, path)
}

/// Writes named tensors to `path` atomically. Floating-point tensors are
/// stored as `dtype`; integer and bool tensors keep their type.
pub fn save_tensors(named: &[(String, Tensor)], path: &Path, dtype: StorageDtype) -> Result<()> {
    let mut seen = BTreeSet::new();
    let mut out = Vec::with_capacity(named.len());
    for (k, t) in named {
        if !seen.insert(k.as_str()) {
            return Err(Error::DuplicateKey {
                path: path.to_path_buf(),
                key: k.clone(),
            });
        }
        let t = t.f_detach()?.f_to_device(Device::Cpu)?;
        let t = if t.is_floating_point() {
            t.f_to_kind(dtype.kind())?
        } else {
            t
        };
        out.push((k.clone(), t.f_contiguous()?));
    }
    let tmp = temp_path(path);
    let io = |source| Error::Io {
        path: tmp.clone(),
        source,
    };
    let written = (|| -> Result<()> {
        Tensor::write_safetensors(&out, &tmp)?;
        std::fs::File::open(&tmp)
            .and_then(|f| f.sync_all())
            .map_err(io)?;
        std::fs::rename(&tmp, path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written?;
    // Persist the rename itself (best effort: not every platform can open a folder).
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = std::fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Saves every variable of a `VarStore` to `path` atomically, keys as the
/// store names them (PyTorch's when the model is built on matching paths).
pub fn save_varstore(vs: &VarStore, path: &Path, dtype: StorageDtype) -> Result<()> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    save_tensors(&named, path, dtype)
}

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn;

    fn store() -> VarStore {
        let vs = VarStore::new(Device::Cpu);
        let root = vs.root();
        let _ = nn::linear(&root / "a", 3, 2, Default::default());
        let _ = nn::batch_norm1d(&root / "bn", 2, Default::default());
        vs
    }

    #[test]
    fn round_trip_is_bit_exact_and_ignores_num_batches_tracked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.safetensors");
        let a = store();
        save_varstore(&a, &p, StorageDtype::F32).unwrap();
        let b = store();
        load_varstore(&b, &p).unwrap();
        let (va, vb) = (a.variables(), b.variables());
        for (k, t) in &va {
            assert!(t.equal(&vb[k]), "{k} differs");
        }
        // A PyTorch-style extra `num_batches_tracked` is neither unexpected…
        let mut named: Vec<(String, Tensor)> = va.into_iter().collect();
        named.push(("bn.num_batches_tracked".into(), Tensor::from(7i64)));
        save_tensors(&named, &p, StorageDtype::F32).unwrap();
        load_varstore(&b, &p).unwrap();
    }

    #[test]
    fn bf16_file_loads_as_model_dtype() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.safetensors");
        let a = store();
        save_varstore(&a, &p, StorageDtype::Bf16).unwrap();
        let kinds: Vec<Kind> = read_tensors(&p)
            .unwrap()
            .iter()
            .map(|(_, t)| t.kind())
            .collect();
        assert!(kinds.iter().all(|k| *k == Kind::BFloat16));
        let b = store();
        load_varstore(&b, &p).unwrap();
        for (k, t) in b.variables() {
            assert_eq!(t.kind(), Kind::Float, "{k}");
            let diff = (&t - &a.variables()[&k]).abs().max().double_value(&[]);
            assert!(diff < 1e-2, "{k}: {diff}");
        }
    }

    #[test]
    fn mismatch_lists_every_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.safetensors");
        let named = vec![
            (
                "a.weight".to_string(),
                Tensor::zeros([2, 4], (Kind::Float, Device::Cpu)),
            ),
            (
                "bn.weight".to_string(),
                Tensor::zeros([2], (Kind::Float, Device::Cpu)),
            ),
            (
                "bn.bias".to_string(),
                Tensor::zeros([2], (Kind::Float, Device::Cpu)),
            ),
            (
                "bn.running_mean".to_string(),
                Tensor::zeros([2], (Kind::Float, Device::Cpu)),
            ),
            (
                "bn.running_var".to_string(),
                Tensor::zeros([2], (Kind::Float, Device::Cpu)),
            ),
            (
                "extra".to_string(),
                Tensor::zeros([1], (Kind::Float, Device::Cpu)),
            ),
        ];
        save_tensors(&named, &p, StorageDtype::F32).unwrap();
        let vs = store();
        let before = vs.variables()["bn.weight"].copy();
        let err = load_varstore(&vs, &p).unwrap_err();
        let msg = err.to_string();
        match &err {
            Error::CheckpointMismatch {
                missing,
                unexpected,
                mis_shaped,
                ..
            } => {
                assert_eq!(missing, &["a.bias".to_string()]);
                assert_eq!(unexpected, &["extra".to_string()]);
                assert_eq!(mis_shaped[0].key, "a.weight");
                assert_eq!(mis_shaped[0].file, vec![2, 4]);
                assert_eq!(mis_shaped[0].model, vec![2, 3]);
            }
            e => panic!("wrong error {e}"),
        }
        for needle in ["bad.safetensors", "a.bias", "extra", "a.weight"] {
            assert!(msg.contains(needle), "{needle} not in {msg}");
        }
        // Nothing was copied.
        assert!(vs.variables()["bn.weight"].equal(&before));
    }

    #[test]
    fn missing_file_names_path() {
        let err = load_varstore(&store(), Path::new("/nonexistent/x.safetensors")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/x.safetensors"));
    }
}
