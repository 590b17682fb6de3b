//! Checkpoints and the run state (`docs/training.md`, "Checkpoint files"
//! and "Randomness and resume").
//!
//! A checkpoint is a folder `RUN/checkpoints/step-NNNNNNNNN`, written once
//! per step (a second save at the same step replaces the folder
//! atomically; folders `step-N.K` of older versions are still read):
//!
//! | file | what |
//! |---|---|
//! | `model.safetensors` | the trained TCP's weights, fp32, PyTorch state-dict keys: a plain safetensors file the reference TCP loads with `load_state_dict(strict=True)` |
//! | `kd.safetensors` | the KD modules' weights (IB, waypoint attention; empty for `none`) |
//! | `optim.safetensors` | the optimiser state ([`crate::optim::Optimizer::state_tensors`]) |
//! | `state.json` | format version, [`TrainState`], the schedule, and the size and XXH3-128 checksum of each file above |
//!
//! Writing is atomic: the files go into a hidden temporary folder beside
//! the checkpoints, each fsynced, `state.json` last; the folder is fsynced
//! and renamed to its final name and the parent fsynced. Then the symlinks
//! `last` (and `best` when asked) are replaced atomically (new link, rename
//! over the old). A save killed at any point leaves the previous
//! checkpoints intact: an unfinished temporary folder is never a candidate
//! and is removed by the next save, and [`latest`] verifies the checksums,
//! so it returns the newest *complete* checkpoint even if `last` was not
//! updated. A numbered folder that fails its checks (a file cut short or
//! changed after the save, a missing `state.json`) is renamed
//! `step-N.damaged` by [`latest_reporting`] (resume, `bkd eval --run`),
//! with a note naming the file and the reason and the checkpoint used
//! instead. Numbered checkpoints beyond the newest `keep_last` are removed,
//! except the targets of `last` and `best`.
//!
//! No checkpoint with a non-finite value is written: every floating tensor
//! is checked first and the save fails with an error naming it.
//!
//! Randomness: libtorch's global generator state cannot be read through
//! tch, so the loop makes every random draw a function of the run's seed
//! and the global step: it calls `tch::manual_seed(seed_for_step(seed,
//! step))` before each step's forward (dropout, augmentation) and seeds the
//! loader's epoch shuffle from (seed, epoch). Resuming then needs only the
//! [`TrainState`] (epoch, batch index, global step), and a resumed run
//! draws exactly what an uninterrupted one would.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};

use bkd_core::checkpoint::{StorageDtype, read_tensors, save_tensors};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::guard::GuardState;
use crate::schedule::ScheduleConfig;
use crate::{Error, Result};

/// Version of the checkpoint layout (`state.json`'s `format`).
pub const FORMAT_VERSION: u32 = 1;
/// File of the model weights in a checkpoint folder.
pub const MODEL_FILE: &str = "model.safetensors";
/// File of the KD-module weights.
pub const KD_FILE: &str = "kd.safetensors";
/// File of the optimiser state.
pub const OPTIM_FILE: &str = "optim.safetensors";
/// The manifest, written last.
pub const STATE_FILE: &str = "state.json";
/// Folder of the checkpoints inside a run folder.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// Symlink to the newest checkpoint.
pub const LAST_LINK: &str = "last";
/// Symlink to the checkpoint with the best validation loss.
pub const BEST_LINK: &str = "best";

/// SplitMix64's finaliser (a bijective 64-bit mix).
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The libtorch seed of global step `step` in a run seeded `seed`:
/// `splitmix64(seed ⊕ splitmix64(step))`, top 63 bits (non-negative). Pass
/// it to `tch::manual_seed` before the step's forward.
pub fn seed_for_step(seed: u64, step: u64) -> i64 {
    (splitmix64(seed ^ splitmix64(step)) >> 1) as i64
}

/// The 128-bit XXH3 hash of a file's bytes (streamed).
pub fn hash_file(path: &Path) -> Result<u128> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = xxhash_rust::xxh3::Xxh3::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.digest128())
}

pub use bkd_core::atomic::fsync_dir;

/// Writes `bytes` to `path` atomically ([`bkd_core::atomic::write`]:
/// a temporary file in the same folder, fsync, rename over `path`, fsync of
/// the folder), with this crate's error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    bkd_core::atomic::write(path, bytes).map_err(|e| Error::io(&e.path, e.source))
}

/// Where a run is (saved in every checkpoint; `serde`, unknown keys
/// rejected). Steps and epochs are 0-based counts of what is *done*.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainState {
    /// The epoch in progress (0-based).
    pub epoch: usize,
    /// Steps done (attempted updates, skipped ones included); the next
    /// step's index.
    pub global_step: u64,
    /// Batches of `epoch` done: the loader resumes at this index.
    pub batch_in_epoch: usize,
    /// The run's seed.
    pub seed: u64,
    /// Training samples consumed.
    pub samples_seen: u64,
    /// Best validation `val_loss` so far.
    pub best_val_loss: Option<f64>,
    /// Global step of that validation.
    pub best_step: Option<u64>,
    /// Global step of the last validation (the log keeps its record on
    /// resume when it equals `global_step`).
    pub last_val_step: Option<u64>,
    /// The NaN guard's counters.
    pub guard: GuardState,
    /// Anything else the loop needs back (free-form JSON by key).
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// Checkpoint settings (TOML table `[checkpoint]`).
///
/// ```text
/// every_steps = 0    # also save every N steps (0: only at epoch ends)
/// keep_last = 3      # numbered checkpoints kept (plus `last` and `best`)
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Save every N global steps besides each epoch end (0 = off).
    pub every_steps: u64,
    /// Numbered checkpoints to keep, newest first (≥ 1); the targets of
    /// `last` and `best` are always kept.
    pub keep_last: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig {
            every_steps: 0,
            keep_last: 3,
        }
    }
}

impl CheckpointConfig {
    /// Checks `keep_last ≥ 1`.
    pub fn validate(&self) -> Result<()> {
        if self.keep_last == 0 {
            return Err(Error::config("checkpoint.keep_last", "must be >= 1"));
        }
        Ok(())
    }

    /// Whether a periodic save is due after `steps_done` steps.
    pub fn due(&self, steps_done: u64) -> bool {
        self.every_steps > 0 && steps_done > 0 && steps_done.is_multiple_of(self.every_steps)
    }
}

/// What a checkpoint holds, borrowed from the loop.
#[derive(Debug, Clone, Copy)]
pub struct CheckpointParts<'a> {
    /// The trained TCP's variables, PyTorch keys (e.g. `vs.variables()`).
    pub model: &'a [(String, Tensor)],
    /// The KD modules' variables (may be empty).
    pub kd: &'a [(String, Tensor)],
    /// The optimiser state.
    pub optim: &'a [(String, Tensor)],
    /// Where the run is.
    pub train: &'a TrainState,
    /// The schedule in use (checked on resume by the loop).
    pub schedule: &'a ScheduleConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileSum {
    bytes: u64,
    xxh3_128: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    format: u32,
    train: TrainState,
    schedule: ScheduleConfig,
    files: BTreeMap<String, FileSum>,
}

/// A checkpoint read back.
#[derive(Debug)]
pub struct Loaded {
    /// The checkpoint folder.
    pub path: PathBuf,
    /// Model variables (CPU, fp32): restore with
    /// `bkd_core::checkpoint::load_into`.
    pub model: Vec<(String, Tensor)>,
    /// KD-module variables (CPU).
    pub kd: Vec<(String, Tensor)>,
    /// Optimiser state: restore with `Optimizer::load_state_tensors`.
    pub optim: Vec<(String, Tensor)>,
    /// Where the run was.
    pub train: TrainState,
    /// Its schedule.
    pub schedule: ScheduleConfig,
}

fn first_non_finite(named: &[(String, Tensor)]) -> Result<Option<String>> {
    tch::no_grad(|| {
        for (k, t) in named {
            if t.is_floating_point()
                && t.numel() > 0
                && t.f_isfinite()?.f_all()?.f_int64_value(&[])? == 0
            {
                return Ok(Some(k.clone()));
            }
        }
        Ok(None)
    })
}

/// Parses `step-N` / `step-N.K` into (N, K).
fn parse_name(name: &str) -> Option<(u64, u64)> {
    let rest = name.strip_prefix("step-")?;
    let (n, k) = match rest.split_once('.') {
        Some((n, k)) => (n, k.parse().ok()?),
        None => (rest, 0),
    };
    if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((n.parse().ok()?, k))
}

/// Numbered checkpoint folders of `ckdir`, oldest first.
fn numbered(ckdir: &Path) -> Result<Vec<((u64, u64), PathBuf)>> {
    let mut out = Vec::new();
    let rd = match std::fs::read_dir(ckdir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(Error::io(ckdir, e)),
    };
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(ckdir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if let (true, Some(key)) = (is_dir, parse_name(&name)) {
            out.push((key, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

fn link_target(ckdir: &Path, link: &str) -> Option<String> {
    let p = ckdir.join(link);
    #[cfg(unix)]
    {
        std::fs::read_link(&p)
            .ok()
            .and_then(|t| t.file_name().map(|n| n.to_string_lossy().into_owned()))
    }
    #[cfg(not(unix))]
    {
        std::fs::read_to_string(&p)
            .ok()
            .map(|s| s.trim().to_string())
    }
}

fn set_link(ckdir: &Path, link: &str, target: &str) -> Result<()> {
    let p = ckdir.join(link);
    #[cfg(unix)]
    {
        let tmp = ckdir.join(format!(".{link}.tmp-{}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(target, &tmp).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, &p).map_err(|e| Error::io(&p, e))?;
        fsync_dir(ckdir);
        Ok(())
    }
    #[cfg(not(unix))]
    {
        write_atomic(&p, target.as_bytes())
    }
}

/// Saves a checkpoint of the run in `run_dir` (see the module docs) and
/// returns its folder. `best` also points `best` at it. Numbered folders
/// beyond the newest `keep_last` (≥ 1) are removed, except `last`'s and
/// `best`'s.
pub fn save(
    run_dir: &Path,
    parts: &CheckpointParts<'_>,
    best: bool,
    keep_last: usize,
) -> Result<PathBuf> {
    let ckdir = run_dir.join(CHECKPOINTS_DIR);
    let step = parts.train.global_step;
    for (what, named) in [
        ("model", parts.model),
        ("kd", parts.kd),
        ("optim", parts.optim),
    ] {
        if let Some(t) = first_non_finite(named)? {
            return Err(Error::NonFinite {
                path: ckdir.join(format!("step-{step:09}")),
                tensor: format!("{what}/{t}"),
            });
        }
    }
    std::fs::create_dir_all(&ckdir).map_err(|e| Error::io(&ckdir, e))?;
    // Leftovers of saves that were killed (never valid checkpoints, or a
    // replaced one whose successor is in place).
    if let Ok(rd) = std::fs::read_dir(&ckdir) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(".tmp-") || name.starts_with(".replaced-") {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    // One folder per step: a second save at a step replaces the first.
    let name = format!("step-{step:09}");
    let tmp = ckdir.join(format!(".tmp-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let written = (|| -> Result<()> {
        let mut files = BTreeMap::new();
        for (file, named) in [
            (MODEL_FILE, parts.model),
            (KD_FILE, parts.kd),
            (OPTIM_FILE, parts.optim),
        ] {
            let p = tmp.join(file);
            save_tensors(named, &p, StorageDtype::F32)?;
            let bytes = std::fs::metadata(&p).map_err(|e| Error::io(&p, e))?.len();
            files.insert(
                file.to_string(),
                FileSum {
                    bytes,
                    xxh3_128: format!("{:032x}", hash_file(&p)?),
                },
            );
        }
        let manifest = Manifest {
            format: FORMAT_VERSION,
            train: parts.train.clone(),
            schedule: parts.schedule.clone(),
            files,
        };
        let json = serde_json::to_vec_pretty(&manifest).map_err(|e| Error::Checkpoint {
            path: tmp.clone(),
            detail: e.to_string(),
        })?;
        write_atomic(&tmp.join(STATE_FILE), &json)?;
        fsync_dir(&tmp);
        let dst = ckdir.join(&name);
        // The same step saved before (a periodic save, then the epoch's):
        // the old folder is moved aside, the new one takes its name, the old
        // one goes. Killed in between, the older steps are still there and
        // the next save removes the leftover.
        let old = dst
            .exists()
            .then(|| ckdir.join(format!(".replaced-{name}-{}", std::process::id())));
        if let Some(old) = &old {
            std::fs::rename(&dst, old).map_err(|e| Error::io(&dst, e))?;
        }
        std::fs::rename(&tmp, &dst).map_err(|e| Error::io(&dst, e))?;
        fsync_dir(&ckdir);
        if let Some(old) = &old {
            std::fs::remove_dir_all(old).map_err(|e| Error::io(old, e))?;
        }
        Ok(())
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    set_link(&ckdir, LAST_LINK, &name)?;
    if best {
        set_link(&ckdir, BEST_LINK, &name)?;
    }
    // Retention.
    let keep: BTreeSet<String> = [LAST_LINK, BEST_LINK]
        .iter()
        .filter_map(|l| link_target(&ckdir, l))
        .collect();
    let all = numbered(&ckdir)?;
    let n = all.len();
    for (i, (_, p)) in all.into_iter().enumerate() {
        let fname = p
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        if i + keep_last.max(1) < n && !keep.contains(&fname) {
            std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    Ok(ckdir.join(name))
}

fn read_manifest(dir: &Path) -> Result<Manifest> {
    let p = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| Error::Checkpoint {
        path: p.clone(),
        detail: e.to_string(),
    })?;
    if m.format != FORMAT_VERSION {
        return Err(Error::Checkpoint {
            path: p,
            detail: format!("format {} (this build reads {FORMAT_VERSION})", m.format),
        });
    }
    Ok(m)
}

/// Checks a checkpoint folder: manifest, every file present with its size
/// and checksum.
pub fn verify(dir: &Path) -> Result<()> {
    let m = read_manifest(dir)?;
    for file in [MODEL_FILE, KD_FILE, OPTIM_FILE] {
        let sum = m.files.get(file).ok_or_else(|| Error::Checkpoint {
            path: dir.to_path_buf(),
            detail: format!("state.json lists no '{file}'"),
        })?;
        let p = dir.join(file);
        let bytes = std::fs::metadata(&p).map_err(|e| Error::io(&p, e))?.len();
        if bytes != sum.bytes {
            return Err(Error::Checkpoint {
                path: p,
                detail: format!("{bytes} bytes, state.json says {}", sum.bytes),
            });
        }
        let h = format!("{:032x}", hash_file(&p)?);
        if h != sum.xxh3_128 {
            return Err(Error::Checkpoint {
                path: p,
                detail: format!("checksum {h} differs from state.json's {}", sum.xxh3_128),
            });
        }
    }
    Ok(())
}

/// Loads a checkpoint folder (or a run folder: its [`latest`] checkpoint),
/// verifying it first.
pub fn load(path: &Path) -> Result<Loaded> {
    load_reporting(path, &mut |_| {})
}

/// [`load`], setting damaged checkpoints of a run folder aside with a
/// `note` each ([`latest_reporting`]).
pub fn load_reporting(path: &Path, note: &mut dyn FnMut(String)) -> Result<Loaded> {
    let dir = if path.join(STATE_FILE).exists() {
        path.to_path_buf()
    } else if path.join(CHECKPOINTS_DIR).is_dir() {
        latest_reporting(path, note)?.ok_or_else(|| Error::Checkpoint {
            path: path.to_path_buf(),
            detail: "no complete checkpoint in the run folder".into(),
        })?
    } else {
        return Err(Error::Checkpoint {
            path: path.to_path_buf(),
            detail: format!("neither a checkpoint folder (no {STATE_FILE}) nor a run folder"),
        });
    };
    verify(&dir)?;
    let m = read_manifest(&dir)?;
    Ok(Loaded {
        model: read_tensors(&dir.join(MODEL_FILE))?,
        kd: read_tensors(&dir.join(KD_FILE))?,
        optim: read_tensors(&dir.join(OPTIM_FILE))?,
        train: m.train,
        schedule: m.schedule,
        path: dir,
    })
}

/// The newest complete checkpoint of a run (highest step, then highest
/// re-save index of older versions) whose files verify; `None` when there
/// is none. Damaged ones are set aside as [`latest_reporting`] does,
/// without a note; unfinished temporary folders are never candidates.
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    latest_reporting(run_dir, &mut |_| {})
}

/// [`latest`], calling `note` once per damaged checkpoint with a sentence
/// naming the file, the reason, where it was set aside and which
/// checkpoint is used instead. A damaged folder `step-N` is renamed
/// `step-N.damaged` (`.damaged.2`, … if taken), so that it is neither
/// loaded nor written over, and stays for inspection.
pub fn latest_reporting(run_dir: &Path, note: &mut dyn FnMut(String)) -> Result<Option<PathBuf>> {
    let ckdir = run_dir.join(CHECKPOINTS_DIR);
    let mut set_aside = Vec::new();
    let mut found = None;
    for (_, p) in numbered(&ckdir)?.into_iter().rev() {
        match verify(&p) {
            Ok(()) => {
                found = Some(p);
                break;
            }
            Err(e) => {
                let name = p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let mut aside = ckdir.join(format!("{name}.damaged"));
                let mut k = 2;
                while aside.exists() {
                    aside = ckdir.join(format!("{name}.damaged.{k}"));
                    k += 1;
                }
                std::fs::rename(&p, &aside).map_err(|e| Error::io(&p, e))?;
                set_aside.push(format!(
                    "damaged checkpoint: {e}; set aside as {}",
                    aside.display()
                ));
            }
        }
    }
    if !set_aside.is_empty() {
        fsync_dir(&ckdir);
    }
    let using = match &found {
        Some(p) => format!("continuing from {}", p.display()),
        None => "no complete checkpoint is left".into(),
    };
    for s in set_aside {
        note(format!("{s}; {using}"));
    }
    Ok(found)
}

/// The checkpoint `best` points at, if any.
pub fn best(run_dir: &Path) -> Option<PathBuf> {
    let ckdir = run_dir.join(CHECKPOINTS_DIR);
    link_target(&ckdir, BEST_LINK).map(|n| ckdir.join(n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// Tensors that differ per `seed`, made without libtorch's global RNG
    /// (tests of this binary run in parallel and seed it concurrently).
    fn named(seed: i64) -> Vec<(String, Tensor)> {
        let opts = (Kind::Float, Device::Cpu);
        vec![
            (
                "a.weight".into(),
                (Tensor::arange(12, opts) + seed as f64).view([3, 4]) / 7.0,
            ),
            (
                "bn.running_var".into(),
                (Tensor::arange(4, opts) + seed as f64) * 0.1 + 0.5,
            ),
        ]
    }

    fn save_step(run: &Path, step: u64, best: bool, keep: usize) -> PathBuf {
        let model = named(step as i64);
        let kd = vec![(
            "ib.w".to_string(),
            Tensor::ones([2], (Kind::Float, Device::Cpu)),
        )];
        let optim = vec![("optimizer.steps".to_string(), Tensor::from(step as i64))];
        let train = TrainState {
            global_step: step,
            seed: 9,
            ..Default::default()
        };
        let parts = CheckpointParts {
            model: &model,
            kd: &kd,
            optim: &optim,
            train: &train,
            schedule: &ScheduleConfig::default(),
        };
        save(run, &parts, best, keep).unwrap()
    }

    #[test]
    fn round_trip_links_and_retention() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        save_step(run, 10, true, 2);
        save_step(run, 20, false, 2);
        save_step(run, 30, false, 2);
        let again = save_step(run, 30, false, 2);
        // a second save at a step replaces the folder (no `.1` beside it)
        assert!(again.ends_with("step-000000030"));
        let names: Vec<String> = numbered(&run.join(CHECKPOINTS_DIR))
            .unwrap()
            .into_iter()
            .map(|(_, p)| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        // Newest two kept (20, 30), plus best (step 10).
        assert_eq!(
            names,
            ["step-000000010", "step-000000020", "step-000000030"]
        );
        let leftovers: Vec<_> = std::fs::read_dir(run.join(CHECKPOINTS_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.'))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        assert_eq!(best(run).unwrap(), run.join("checkpoints/step-000000010"));
        assert_eq!(latest(run).unwrap().unwrap(), again);
        let l = load(run).unwrap();
        assert_eq!(l.train.global_step, 30);
        assert_eq!(l.train.seed, 9);
        let want = named(30);
        let got: BTreeMap<_, _> = l.model.into_iter().collect();
        assert!(got["a.weight"].equal(&want[0].1));
        assert_eq!(l.optim[0].1.int64_value(&[]), 30);
        // `last` resolves as a path.
        let via_link = load(&run.join("checkpoints/last")).unwrap();
        assert_eq!(via_link.train.global_step, 30);
        // The model file is plain safetensors with the given keys only.
        let keys: Vec<String> = read_tensors(&again.join(MODEL_FILE))
            .unwrap()
            .into_iter()
            .map(|(k, _)| k)
            .collect();
        assert_eq!(keys.len(), 2);
        assert!(keys.contains(&"bn.running_var".to_string()));
    }

    #[test]
    fn refuses_non_finite_naming_the_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let mut model = named(1);
        model[1].1 = Tensor::from_slice(&[1.0f32, f32::NAN]);
        let train = TrainState::default();
        let parts = CheckpointParts {
            model: &model,
            kd: &[],
            optim: &[],
            train: &train,
            schedule: &ScheduleConfig::Constant,
        };
        let e = save(dir.path(), &parts, false, 3).unwrap_err().to_string();
        assert!(
            e.contains("model/bn.running_var") && e.contains("non-finite"),
            "{e}"
        );
        assert!(latest(dir.path()).unwrap().is_none());
    }

    #[test]
    fn half_written_and_corrupt_saves_leave_the_previous_loadable() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        let good = save_step(run, 5, false, 3);
        let ck = run.join(CHECKPOINTS_DIR);
        // A save killed while writing: a temporary folder with a truncated file.
        let tmp = ck.join(".tmp-step-000000006-99999");
        std::fs::create_dir_all(&tmp).unwrap();
        std::fs::write(tmp.join(MODEL_FILE), b"\x10\x00\x00").unwrap();
        assert_eq!(latest(run).unwrap().unwrap(), good);
        // A newer folder whose model file was damaged after the fact.
        let bad = save_step(run, 7, false, 3);
        let mut bytes = std::fs::read(bad.join(MODEL_FILE)).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0xff;
        std::fs::write(bad.join(MODEL_FILE), bytes).unwrap();
        let e = load(&bad).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        // On resume it is named, set aside and the previous one used.
        let mut notes = Vec::new();
        let got = latest_reporting(run, &mut |n| notes.push(n)).unwrap();
        assert_eq!(got.unwrap(), good);
        assert_eq!(notes.len(), 1, "{notes:?}");
        assert!(
            notes[0].contains("model.safetensors")
                && notes[0].contains("checksum")
                && notes[0].contains("step-000000007.damaged")
                && notes[0].contains("continuing from")
                && notes[0].contains("step-000000005"),
            "{notes:?}"
        );
        assert!(!bad.exists() && ck.join("step-000000007.damaged").is_dir());
        assert_eq!(load(run).unwrap().train.global_step, 5);
        // A file cut to half: the same.
        let cut = save_step(run, 8, false, 3);
        let bytes = std::fs::read(cut.join(MODEL_FILE)).unwrap();
        std::fs::write(cut.join(MODEL_FILE), &bytes[..bytes.len() / 2]).unwrap();
        let mut notes = Vec::new();
        assert_eq!(
            latest_reporting(run, &mut |n| notes.push(n))
                .unwrap()
                .unwrap(),
            good
        );
        assert!(notes[0].contains("bytes"), "{notes:?}");
        // A folder without state.json (never produced by save) is set aside too.
        std::fs::create_dir_all(ck.join("step-000000008")).unwrap();
        assert_eq!(latest(run).unwrap().unwrap(), good);
        assert!(ck.join("step-000000008.damaged.2").is_dir());
        // The next save removes the leftover temporary folder.
        save_step(run, 9, false, 3);
        assert!(!tmp.exists());
    }

    #[test]
    fn a_save_failing_part_way_names_the_file_and_keeps_the_previous() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        let good = save_step(run, 5, false, 3);
        // the model file is written, then the KD file fails
        let model = named(6);
        let t = Tensor::ones([2], (Kind::Float, Device::Cpu));
        let kd = vec![("x".to_string(), t.shallow_clone()), ("x".to_string(), t)];
        let train = TrainState {
            global_step: 6,
            ..Default::default()
        };
        let parts = CheckpointParts {
            model: &model,
            kd: &kd,
            optim: &[],
            train: &train,
            schedule: &ScheduleConfig::default(),
        };
        let e = save(run, &parts, false, 3).unwrap_err().to_string();
        assert!(e.contains(KD_FILE) && e.contains("'x'"), "{e}");
        let ck = run.join(CHECKPOINTS_DIR);
        let left: Vec<_> = std::fs::read_dir(&ck)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n != LAST_LINK)
            .collect();
        assert_eq!(left, ["step-000000005"], "{left:?}");
        assert_eq!(latest(run).unwrap().unwrap(), good);
        assert_eq!(load(run).unwrap().train.global_step, 5);
    }

    #[test]
    fn seeds_differ_per_step_and_are_stable() {
        let a: Vec<i64> = (0..1000).map(|s| seed_for_step(42, s)).collect();
        let set: BTreeSet<i64> = a.iter().copied().collect();
        assert_eq!(set.len(), 1000);
        assert!(a.iter().all(|s| *s >= 0));
        assert_eq!(seed_for_step(42, 7), a[7]);
        assert_ne!(seed_for_step(43, 7), a[7]);
        // That the same seed gives the same draws is checked in
        // tests/seed.rs, alone in its process: libtorch's generator is
        // global, and the other unit tests here draw from it in parallel.
    }

    #[test]
    fn config_and_state_serde() {
        let c = CheckpointConfig {
            every_steps: 100,
            keep_last: 2,
        };
        assert!(c.due(200) && !c.due(150) && !c.due(0));
        assert!(!CheckpointConfig::default().due(100));
        assert!(CheckpointConfig { keep_last: 0, ..c }.validate().is_err());
        let s = TrainState {
            epoch: 2,
            best_val_loss: Some(0.5),
            ..Default::default()
        };
        let j = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<TrainState>(&j).unwrap(), s);
        assert!(serde_json::from_str::<TrainState>("{\"epochs\": 1}").is_err());
    }
}
