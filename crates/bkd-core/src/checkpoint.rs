//! Strict safetensors checkpoint I/O (docs/architecture.md, "Fixed choices" and "Conventions").
//!
//! Loading compares the file's names and shapes with the model's both ways
//! and reports every missing, unexpected and mis-shaped key in one
//! [`Error::CheckpointMismatch`]; nothing is copied unless everything
//! matches. Values are converted to the model variable's dtype and device
//! (the file's dtype never leaks into the model). PyTorch's
//! `num_batches_tracked` buffers carry no weights and are ignored on both
//! sides. Saving writes fp32 by default, fp16 / bf16 on request, through a
//! temporary file in the same folder that is fsynced and renamed over the
//! target, so a crash never leaves a half-written checkpoint; a missing
//! folder is an [`Error::NoFolder`] naming it.
//!
//! Bad files are refused with the file named and what is wrong:
//! - [`read_tensors`] first checks the safetensors layout itself
//!   ([`check_safetensors`]: header length vs file size, JSON header, known
//!   dtypes, each tensor's byte span vs its shape, spans tiling the data
//!   section) → [`Error::BadSafetensors`] / [`Error::SafetensorsHeader`];
//! - [`load_into`], after keys and shapes match, checks values
//!   ([`Error::CheckpointValues`], every bad key listed): a floating-point
//!   variable needs a floating-point tensor (an integer or bool tensor is
//!   refused, not cast), every value finite after the cast to the model's
//!   dtype, every BatchNorm `running_var` ≥ 0.

use crate::{Error, Result};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;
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

/// One key whose values a checkpoint load refuses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ValueProblem {
    /// The key.
    pub key: String,
    /// What is wrong with it.
    pub problem: String,
}

/// Text of [`Error::CheckpointValues`]: every bad key.
pub fn describe_bad_values(path: &Path, problems: &[ValueProblem]) -> String {
    let mut s = format!(
        "{}: checkpoint has bad values in {} key(s)",
        path.display(),
        problems.len()
    );
    for p in problems {
        let _ = write!(s, "\n  {}: {}", p.key, p.problem);
    }
    s
}

/// The largest safetensors header accepted (the format's own limit).
const MAX_HEADER: u64 = 100_000_000;

/// Bytes per element of a safetensors dtype name, `None` if unknown.
fn dtype_size(name: &str) -> Option<u64> {
    Some(match name {
        "BOOL" | "U8" | "I8" => 1,
        "F16" | "BF16" | "I16" | "U16" => 2,
        "F32" | "I32" | "U32" => 4,
        "F64" | "I64" | "U64" => 8,
        _ => return None,
    })
}

/// Checks that `path` is a well-formed safetensors file, reading only its
/// header: an 8-byte little-endian header length N; N bytes of JSON
/// mapping each name to `{dtype, shape, data_offsets: [begin, end]}`
/// (`__metadata__` aside); each span `end − begin` equal to the shape's
/// element count times the dtype's size; the spans tiling
/// `[0, file − 8 − N)` with no gap, overlap or trailing byte. The error
/// ([`Error::BadSafetensors`]) says which rule failed with the numbers.
pub fn check_safetensors(path: &Path) -> Result<()> {
    use std::io::Read;
    let bad = |reason: String| Error::BadSafetensors {
        path: path.to_path_buf(),
        reason,
    };
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    if len < 8 {
        return Err(bad(format!(
            "file has {len} bytes, fewer than the 8-byte header length"
        )));
    }
    let mut n = [0u8; 8];
    f.read_exact(&mut n).map_err(io)?;
    let n = u64::from_le_bytes(n);
    if n > MAX_HEADER {
        return Err(bad(format!(
            "header length field says {n} bytes (more than {MAX_HEADER}): not a safetensors file"
        )));
    }
    if 8 + n > len {
        return Err(bad(format!(
            "header says {n} bytes, file has {} after the 8-byte length (truncated?)",
            len - 8
        )));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).map_err(io)?;
    let json: serde_json::Value =
        serde_json::from_slice(&header).map_err(|source| Error::SafetensorsHeader {
            path: path.to_path_buf(),
            source,
        })?;
    let obj = json
        .as_object()
        .ok_or_else(|| bad("header is not a JSON object".into()))?;
    let data_len = len - 8 - n;
    let mut spans = Vec::with_capacity(obj.len());
    for (name, info) in obj {
        if name == "__metadata__" {
            continue;
        }
        let field = |f: &str| {
            info.get(f)
                .ok_or_else(|| bad(format!("tensor '{name}': no '{f}' in the header")))
        };
        let dtype = field("dtype")?
            .as_str()
            .ok_or_else(|| bad(format!("tensor '{name}': 'dtype' is not a string")))?;
        let size = dtype_size(dtype)
            .ok_or_else(|| bad(format!("tensor '{name}': unknown dtype '{dtype}'")))?;
        let ints = |f: &str| -> Result<Vec<u64>> {
            field(f)?
                .as_array()
                .and_then(|a| a.iter().map(|v| v.as_u64()).collect::<Option<Vec<u64>>>())
                .ok_or_else(|| {
                    bad(format!(
                        "tensor '{name}': '{f}' is not a list of non-negative integers"
                    ))
                })
        };
        let shape = ints("shape")?;
        let offsets = ints("data_offsets")?;
        let [begin, end] = offsets[..] else {
            return Err(bad(format!(
                "tensor '{name}': 'data_offsets' has {} entries, not 2",
                offsets.len()
            )));
        };
        let need = shape
            .iter()
            .try_fold(size, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| bad(format!("tensor '{name}': shape {shape:?} overflows")))?;
        if end < begin || end - begin != need {
            return Err(bad(format!(
                "tensor '{name}': {dtype} {shape:?} needs {need} bytes, data_offsets [{begin}, {end}] give {}",
                end as i128 - begin as i128
            )));
        }
        spans.push((begin, end, name.as_str()));
    }
    spans.sort();
    let mut at = 0u64;
    for (begin, end, name) in &spans {
        if *begin != at {
            let what = if *begin > at { "a gap" } else { "an overlap" };
            return Err(bad(format!(
                "tensor '{name}' starts at data byte {begin}, the previous tensor ends at {at} ({what})"
            )));
        }
        at = *end;
    }
    if at > data_len {
        return Err(bad(format!(
            "tensors need {at} data bytes, file has {data_len} after the header ({} missing: truncated)",
            at - data_len
        )));
    }
    if at < data_len {
        return Err(bad(format!(
            "tensors use {at} data bytes, file has {data_len} after the header ({} trailing bytes)",
            data_len - at
        )));
    }
    Ok(())
}

/// Reads every tensor of a safetensors file (CPU, the file's dtype), after
/// [`check_safetensors`].
pub fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor)>> {
    if !path.exists() {
        return Err(Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    check_safetensors(path)?;
    Tensor::read_safetensors(path).map_err(|source| Error::TorchFile {
        path: path.to_path_buf(),
        source,
    })
}

/// File tensor `t` cast to model variable `v`'s dtype (CPU), or what is
/// wrong with it: a float / non-float or bool / non-bool dtype mismatch
/// (never cast), NaN or infinite values after the cast, a negative value
/// in a BatchNorm `running_var`.
fn checked_value(key: &str, t: &Tensor, v: &Tensor) -> Result<std::result::Result<Tensor, String>> {
    let (tk, vk) = (t.kind(), v.kind());
    if t.is_floating_point() != v.is_floating_point() || (tk == Kind::Bool) != (vk == Kind::Bool) {
        return Ok(Err(format!(
            "dtype {tk:?} in the file, the model's is {vk:?} (not cast)"
        )));
    }
    let src = t.f_to_kind(vk)?;
    if !src.is_floating_point() {
        return Ok(Ok(src));
    }
    let bad = src.f_isfinite()?.f_logical_not()?;
    let n_bad = bad.f_sum(Kind::Int64)?.int64_value(&[]);
    if n_bad > 0 {
        let n_nan = src.f_isnan()?.f_sum(Kind::Int64)?.int64_value(&[]);
        let first = bad.f_flatten(0, -1)?.f_nonzero()?.int64_value(&[0, 0]);
        let cast = if tk != vk && t.f_isfinite()?.f_all()?.int64_value(&[]) != 0 {
            format!(" (after the cast from {tk:?} to {vk:?})")
        } else {
            String::new()
        };
        return Ok(Err(format!(
            "{n_nan} NaN and {} infinite of {} values{cast}, the first at flat index {first}",
            n_bad - n_nan,
            src.numel()
        )));
    }
    if key.ends_with("running_var") {
        let n_neg = src.f_lt(0.0)?.f_sum(Kind::Int64)?.int64_value(&[]);
        if n_neg > 0 {
            let min = src.f_min()?.double_value(&[]);
            return Ok(Err(format!(
                "{n_neg} negative values (min {min:e}): a BatchNorm variance must be >= 0"
            )));
        }
    }
    Ok(Ok(src))
}

/// Copies `file` tensors into `model` variables strictly: same key set
/// (ignoring `num_batches_tracked`), same shapes ([`Error::CheckpointMismatch`]),
/// sound values ([`Error::CheckpointValues`]: floating-point for
/// floating-point variables, finite after the cast to each variable's
/// dtype, `running_var` ≥ 0), then values cast to each model variable's
/// dtype and device. `path` only names the source in errors. Nothing is
/// written unless everything passes.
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
    let mut problems = Vec::new();
    let mut ready = Vec::new();
    for (k, v) in model.iter().filter(|(k, _)| !is_ignored_key(k)) {
        match checked_value(k, &file[k], v)? {
            Ok(src) => ready.push((v, src)),
            Err(problem) => problems.push(ValueProblem {
                key: k.clone(),
                problem,
            }),
        }
    }
    if !problems.is_empty() {
        return Err(Error::CheckpointValues {
            path: path.to_path_buf(),
            problems,
        });
    }
    tch::no_grad(|| -> Result<()> {
        for (v, src) in ready {
            let mut dst = v.shallow_clone();
            dst.f_copy_(&src.f_to_device(v.device())?)?;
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
/// stored as `dtype`; integer and bool tensors keep their type. The folder
/// must exist ([`Error::NoFolder`] otherwise); errors name `path`.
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
    let folder = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(dir) = folder
        && !dir.is_dir()
    {
        return Err(Error::NoFolder {
            path: path.to_path_buf(),
            folder: dir.to_path_buf(),
        });
    }
    // Errors name the target; the temporary file is an implementation detail.
    crate::atomic::write_with(
        path,
        |tmp| {
            Tensor::write_safetensors(&out, tmp).map_err(|source| match source {
                // an OS error while writing (the disk full): said as a sentence
                // with the OS's message, not safetensors' debug form
                tch::TchError::SafeTensorError {
                    err: safetensors::SafeTensorError::IoError(source),
                    ..
                } => Error::Write {
                    path: path.to_path_buf(),
                    source,
                },
                source => Error::TorchFile {
                    path: path.to_path_buf(),
                    source,
                },
            })
        },
        |_, source| Error::Write {
            path: path.to_path_buf(),
            source,
        },
    )
}

/// Saves every variable of a `VarStore` to `path` atomically, keys as the
/// store names them (PyTorch's when the model is built on matching paths).
pub fn save_varstore(vs: &VarStore, path: &Path, dtype: StorageDtype) -> Result<()> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    save_tensors(&named, path, dtype)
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

    fn saved_store(dir: &Path) -> std::path::PathBuf {
        let p = dir.join("m.safetensors");
        save_varstore(&store(), &p, StorageDtype::F32).unwrap();
        p
    }

    fn named(vs: &VarStore) -> Vec<(String, Tensor)> {
        let mut n: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        n.sort_by(|a, b| a.0.cmp(&b.0));
        n
    }

    fn bad_reason(e: Error) -> String {
        match e {
            Error::BadSafetensors { reason, .. } => reason,
            e => panic!("wrong error {e}"),
        }
    }

    #[test]
    fn truncated_and_malformed_files_say_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let good = saved_store(dir.path());
        let bytes = std::fs::read(&good).unwrap();
        check_safetensors(&good).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let write = |name: &str, b: &[u8]| {
            let p = dir.path().join(name);
            std::fs::write(&p, b).unwrap();
            p
        };
        // Cut inside the data: the missing byte count is given.
        let p = write("cut.safetensors", &bytes[..bytes.len() - 5]);
        let e = read_tensors(&p).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("cut.safetensors"), "{msg}");
        assert!(msg.contains("5 missing: truncated"), "{msg}");
        // Cut inside the header.
        let p = write("head.safetensors", &bytes[..8 + n / 2]);
        let r = bad_reason(read_tensors(&p).unwrap_err());
        assert_eq!(
            r,
            format!(
                "header says {n} bytes, file has {} after the 8-byte length (truncated?)",
                n / 2
            )
        );
        // Shorter than the length field; an absurd length (not safetensors).
        let p = write("tiny.safetensors", &bytes[..3]);
        assert!(bad_reason(read_tensors(&p).unwrap_err()).contains("3 bytes"));
        let p = write("text.safetensors", b"# README: these are not weights\n");
        assert!(bad_reason(read_tensors(&p).unwrap_err()).contains("not a safetensors file"));
        // A header that is not JSON.
        let mut b = bytes.clone();
        b[8] = b'!';
        let p = write("json.safetensors", &b);
        let e = read_tensors(&p).unwrap_err();
        assert!(matches!(e, Error::SafetensorsHeader { .. }), "{e}");
        assert!(
            e.to_string().contains(
                "json.safetensors: not a valid safetensors file: header is not valid JSON"
            )
        );
        // Trailing bytes.
        let mut b = bytes.clone();
        b.extend_from_slice(&[0; 4]);
        let p = write("tail.safetensors", &b);
        assert!(bad_reason(read_tensors(&p).unwrap_err()).contains("4 trailing bytes"));
        // A span that does not fit the shape.
        let header = String::from_utf8(bytes[8..8 + n].to_vec()).unwrap();
        let bad = header.replacen("\"shape\":[2,3]", "\"shape\":[2,2]", 1);
        assert_ne!(bad, header);
        let mut b = bytes[..8].to_vec();
        b.extend_from_slice(bad.as_bytes());
        b.extend_from_slice(&bytes[8 + n..]);
        let p = write("span.safetensors", &b);
        let r = bad_reason(read_tensors(&p).unwrap_err());
        assert!(r.contains("'a.weight': F32 [2, 2] needs 16 bytes"), "{r}");
    }

    #[test]
    fn bad_values_are_refused_with_their_keys() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("v.safetensors");
        let a = store();
        let mut n = named(&a);
        for (k, t) in n.iter_mut() {
            match k.as_str() {
                "a.weight" => {
                    *t = Tensor::from_slice(&[0.0f32, f32::NAN, 1.0, f32::INFINITY, 2.0, 3.0])
                        .view([2, 3])
                }
                "bn.running_var" => *t = Tensor::from_slice(&[1.0f32, -0.5]),
                "a.bias" => *t = Tensor::from_slice(&[3i64, 4]),
                _ => {}
            }
        }
        save_tensors(&n, &p, StorageDtype::F32).unwrap();
        let b = store();
        let before = b.variables()["bn.weight"].copy();
        let e = load_varstore(&b, &p).unwrap_err();
        let msg = e.to_string();
        match &e {
            Error::CheckpointValues { problems, .. } => {
                let keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
                assert_eq!(keys, ["a.bias", "a.weight", "bn.running_var"]);
                assert_eq!(
                    problems[0].problem,
                    "dtype Int64 in the file, the model's is Float (not cast)"
                );
                assert_eq!(
                    problems[1].problem,
                    "1 NaN and 1 infinite of 6 values, the first at flat index 1"
                );
                assert!(
                    problems[2]
                        .problem
                        .starts_with("1 negative values (min -5e-1)"),
                    "{msg}"
                );
            }
            e => panic!("wrong error {e}"),
        }
        assert!(
            msg.contains("v.safetensors") && msg.contains("3 key(s)"),
            "{msg}"
        );
        assert!(b.variables()["bn.weight"].equal(&before));
        // An F64 value that overflows F32 is refused after the cast.
        let mut n = named(&a);
        n.retain(|(k, _)| k != "a.bias");
        n.push(("a.bias".into(), Tensor::from_slice(&[1e300f64, 0.0])));
        let named_f64: Vec<(String, Tensor)> = n;
        // save_tensors would store F64 as F32 (inf); write F64 directly.
        Tensor::write_safetensors(&named_f64, &p).unwrap();
        let e = load_varstore(&b, &p).unwrap_err().to_string();
        assert!(
            e.contains(
                "a.bias: 0 NaN and 1 infinite of 2 values (after the cast from Double to Float)"
            ),
            "{e}"
        );
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_full_disk_is_said_as_a_sentence_and_leaves_no_file() {
        // the temporary file save_tensors writes (from this thread) is a
        // link to /dev/full, whose every write fails with ENOSPC
        use crate::atomic::temp_path;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        std::os::unix::fs::symlink("/dev/full", temp_path(&path)).unwrap();
        let t = vec![(
            "w".to_string(),
            Tensor::ones([64], (Kind::Float, Device::Cpu)),
        )];
        let e = save_tensors(&t, &path, StorageDtype::F32).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with(&format!("cannot write {}", path.display()))
                && msg.contains("No space left on device"),
            "{msg}"
        );
        assert!(!msg.contains("IoError") && !msg.contains("Os {"), "{msg}");
        assert!(!path.exists() && !temp_path(&path).exists());
    }

    #[test]
    fn missing_folder_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no/such/m.safetensors");
        let e = save_varstore(&store(), &p, StorageDtype::F32).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::NoFolder { .. }));
        assert!(
            msg.contains("folder '") && msg.contains("no/such' does not exist"),
            "{msg}"
        );
        assert!(!msg.contains(".tmp-"), "{msg}");
    }

    #[test]
    fn missing_file_names_path() {
        let err = load_varstore(&store(), Path::new("/nonexistent/x.safetensors")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/x.safetensors"));
    }
}
