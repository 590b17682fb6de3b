//! The run config (`docs/training.md`, "Configs"): one TOML file per run,
//! every table optional except `[model]`, unknown keys rejected, every
//! value checked by [`RunConfig::validate`] with the field's dotted name in
//! the error. `--set key=value` overrides ([`apply_overrides`]) edit the
//! TOML tree before it is parsed, so any field — the architecture's
//! included — can be overridden, and a misspelt key is an error.

use std::path::Path;

use crate::objective::Variant;
use bkd_data::DataConfig;
use bkd_tcp::TcpConfig;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::guard::GuardConfig;
use crate::optim::OptimConfig;
use crate::schedule::ScheduleConfig;
use crate::state::CheckpointConfig;
use crate::step::KdConfig;

/// Arithmetic of the forward passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// fp32 throughout (default).
    #[default]
    F32,
    /// bf16 autocast of the forward passes (`tch::autocast`), fp32 master
    /// weights and optimiser; CUDA only (tch's autocast has no CPU path).
    Bf16,
}

/// How long to train: whichever limit comes first (at least one is set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Budget {
    /// Epochs (default 60, the reference's).
    pub epochs: Option<usize>,
    /// Steps (batches) at most (default none).
    pub max_steps: Option<u64>,
}

impl Default for Budget {
    fn default() -> Self {
        Self {
            epochs: Some(60),
            max_steps: None,
        }
    }
}

/// Loader settings of the run (shuffle is on and seeded by the run's seed
/// for training, off for validation; the last partial training batch is
/// dropped so BatchNorm never sees a batch of one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoaderSettings {
    /// Samples per batch (default 32, the reference's).
    pub batch_size: usize,
    /// Reader threads (default 2).
    pub workers: usize,
    /// Built samples in flight at most (default 64).
    pub prefetch: usize,
}

impl Default for LoaderSettings {
    fn default() -> Self {
        Self {
            batch_size: 32,
            workers: 2,
            prefetch: 64,
        }
    }
}

/// Validation on held-out clips.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationConfig {
    /// Validate after every N epochs (default 1; 0 = never).
    pub every_epochs: usize,
    /// Share of the clips (sorted by folder name, taken from the end) held
    /// out for validation (default 0.2; at least one clip when > 0 and
    /// there are two or more).
    pub holdout: f64,
    /// Batch size of validation (default 32).
    pub batch_size: usize,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            every_epochs: 1,
            holdout: 0.2,
            batch_size: 32,
        }
    }
}

/// The teacher-output cache.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CacheConfig {
    /// Use the cache when distilling (default true).
    pub enabled: bool,
    /// Its folder (default: `teacher-cache/<key digest, 16 hex>` beside the
    /// run folder, one per key, so runs on the same teacher and data share
    /// it and runs with other outputs, e.g. with and without M1, do not
    /// empty each other's). A folder given here is used as is: a run with
    /// another key empties it.
    pub dir: Option<std::path::PathBuf>,
}

impl Default for CacheConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: None,
        }
    }
}

/// Logging.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Redraw the PNG curves every N steps (default 50; also at each
    /// validation and at the end).
    pub curves_every_steps: u64,
    /// Print a plain progress line every N steps when stdout is not a
    /// terminal (default 10).
    pub print_every_steps: u64,
    /// Record every objective term's gradient norm on the student's
    /// backbone and heads and on the KD modules every N steps (steps 0, N,
    /// 2N, …; `crate::grad_norms`); 0 = off (default). Each measurement is
    /// one extra backward pass per term; it changes no weight and draws no
    /// random number.
    pub grad_norms_every_steps: u64,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            curves_every_steps: 50,
            print_every_steps: 10,
            grad_norms_every_steps: 0,
        }
    }
}

/// A whole run (`bkd train` / `bkd distill`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// `none` trains `[model]` alone (the teacher too); the others distil
    /// `[teacher]` into `[model]`.
    #[serde(default = "default_variant")]
    pub variant: Variant,
    /// Seed of initialisation, shuffling, dropout and the IB's sampling.
    #[serde(default)]
    pub seed: u64,
    /// Arithmetic (default `f32`).
    #[serde(default)]
    pub precision: Precision,
    /// Fit the bucket edges of M1's continuous planning states on the
    /// training set before training (default true; BucketKD's states only).
    #[serde(default = "yes")]
    pub fit_buckets: bool,
    /// Photometric augmentation of the training images (the reference's
    /// `img_aug`: bkd-data's `augment` module, with its strength settings in
    /// `[data.augment]`), deterministic per (seed, epoch, sample); never
    /// applied to validation. Default false. With it on, the teacher runs
    /// live: its outputs change with the image, so the cache is off.
    #[serde(default)]
    pub augment: bool,
    /// The trained model's architecture (the student when distilling).
    pub model: TcpConfig,
    /// The teacher's architecture (distillation only).
    #[serde(default)]
    pub teacher: Option<TcpConfig>,
    /// The reader (its image size must equal the model's input).
    #[serde(default)]
    pub data: DataConfig,
    /// The loader.
    #[serde(default)]
    pub loader: LoaderSettings,
    /// The budget.
    #[serde(default)]
    pub budget: Budget,
    /// The optimiser.
    #[serde(default)]
    pub optim: OptimConfig,
    /// The learning-rate schedule.
    #[serde(default)]
    pub schedule: ScheduleConfig,
    /// Checkpoints.
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    /// The non-finite guard.
    #[serde(default)]
    pub guard: GuardConfig,
    /// Validation.
    #[serde(default)]
    pub validation: ValidationConfig,
    /// The step (objective weights, tap, KD module architectures).
    #[serde(default)]
    pub kd: KdConfig,
    /// The teacher-output cache.
    #[serde(default)]
    pub cache: CacheConfig,
    /// Logging.
    #[serde(default)]
    pub log: LogConfig,
    /// Data-parallel settings (`crate::dist`, docs/distributed.md).
    #[serde(default)]
    pub dist: crate::dist::DistSettings,
}

fn default_variant() -> Variant {
    Variant::None
}
fn yes() -> bool {
    true
}

impl RunConfig {
    /// Parses TOML text (`origin` names it in errors) after applying
    /// `--set` overrides, and validates the result. A `base` key is refused
    /// here: only [`RunConfig::load`] knows the folder a base path is
    /// relative to.
    pub fn from_toml_str(text: &str, origin: &str, overrides: &[String]) -> Result<Self> {
        let value: toml::Table = toml::from_str(text)
            .map_err(|e| Error::config(origin, format!("not valid TOML: {e}")))?;
        if value.contains_key(bkd_core::toml_file::BASE_KEY) {
            return Err(Error::config(
                origin,
                "a `base` is read relative to the config's file: load the file (RunConfig::load)",
            ));
        }
        Self::from_table(value, origin, overrides)
    }

    /// [`RunConfig::from_toml_str`] of a table already parsed: `model` and
    /// `teacher` given as preset names expanded ([`expand_presets`]), then
    /// the `--set` overrides, then the typed config, validated.
    fn from_table(mut value: toml::Table, origin: &str, overrides: &[String]) -> Result<Self> {
        expand_presets(&mut value, origin)?;
        apply_overrides(&mut value, overrides)?;
        let cfg: RunConfig = value
            .try_into()
            .map_err(|e: toml::de::Error| Error::config(origin, e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads a TOML file (see [`RunConfig::from_toml_str`]) with its `base`
    /// chain resolved (`base = "other.toml"`, relative to the file: the
    /// file merged over it, tables key by key; `bkd_core::toml_file`).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self> {
        let (value, _) = bkd_core::read_toml_with_base(path)?;
        Self::from_table(value, &path.display().to_string(), overrides)
    }

    /// The fully resolved config as TOML (every default written out).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::config("config", e.to_string()))
    }

    /// Checks every value and the consistency between tables.
    pub fn validate(&self) -> Result<()> {
        let tcp = |field: &str, e: bkd_tcp::Error| Error::config(field, e.to_string());
        self.model.validate().map_err(|e| tcp("model", e))?;
        let spec = self.variant.spec();
        match (&self.teacher, spec.distill) {
            (None, true) => {
                return Err(Error::config(
                    "teacher",
                    format!("variant {} needs a [teacher] architecture", self.variant),
                ));
            }
            (Some(_), false) => {
                return Err(Error::config(
                    "teacher",
                    "variant none trains without a teacher: remove [teacher]",
                ));
            }
            (Some(t), true) => {
                t.validate().map_err(|e| tcp("teacher", e))?;
                if (t.image_height, t.image_width)
                    != (self.model.image_height, self.model.image_width)
                {
                    return Err(Error::config(
                        "teacher.image_height",
                        "teacher and student must read the same image size",
                    ));
                }
                if t.pred_len != self.model.pred_len {
                    return Err(Error::config(
                        "teacher.pred_len",
                        "must equal model.pred_len",
                    ));
                }
            }
            (None, false) => {}
        }
        self.data
            .validate()
            .map_err(|e| Error::config("data", e.to_string()))?;
        if (self.data.image.height as i64, self.data.image.width as i64)
            != (self.model.image_height, self.model.image_width)
        {
            return Err(Error::config(
                "data.image",
                format!(
                    "the reader builds {}×{} images but the model reads {}×{}",
                    self.data.image.height,
                    self.data.image.width,
                    self.model.image_height,
                    self.model.image_width
                ),
            ));
        }
        if self.model.pred_len != 4 {
            return Err(Error::config(
                "model.pred_len",
                "the data has 4 future waypoints; pred_len must be 4",
            ));
        }
        if self.loader.batch_size < 2 {
            return Err(Error::config(
                "loader.batch_size",
                "must be >= 2 (BatchNorm in training mode needs two samples)",
            ));
        }
        if self.loader.workers == 0 {
            return Err(Error::config("loader.workers", "must be >= 1"));
        }
        if self.loader.prefetch == 0 {
            return Err(Error::config("loader.prefetch", "must be >= 1"));
        }
        match (self.budget.epochs, self.budget.max_steps) {
            (None, None) => {
                return Err(Error::config("budget", "set epochs, max_steps or both"));
            }
            (Some(0), _) => return Err(Error::config("budget.epochs", "must be >= 1")),
            (_, Some(0)) => return Err(Error::config("budget.max_steps", "must be >= 1")),
            _ => {}
        }
        self.optim.validate()?;
        self.dist.validate(self.model.dropout)?;
        self.schedule.validate(self.optim.lr)?;
        self.checkpoint.validate()?;
        self.guard.validate()?;
        let v = &self.validation;
        if !(v.holdout.is_finite() && (0.0..1.0).contains(&v.holdout)) {
            return Err(Error::config(
                "validation.holdout",
                format!("must be in [0, 1), got {}", v.holdout),
            ));
        }
        if v.batch_size == 0 {
            return Err(Error::config("validation.batch_size", "must be >= 1"));
        }
        self.kd.validate()?;
        if self.log.print_every_steps == 0 {
            return Err(Error::config("log.print_every_steps", "must be >= 1"));
        }
        Ok(())
    }

    /// The reader settings of the training clips: `data`, with augmentation
    /// on when `augment` (or `data.augment.enabled`) says so.
    pub fn training_data(&self) -> DataConfig {
        let mut d = self.data.clone();
        d.augment.enabled |= self.augment;
        d
    }

    /// The reader settings of the held-out clips: `data` without
    /// augmentation.
    pub fn validation_data(&self) -> DataConfig {
        let mut d = self.data.clone();
        d.augment.enabled = false;
        d
    }

    /// The number of steps of the whole run for `batches_per_epoch`
    /// (the smaller of the two budgets).
    pub fn total_steps(&self, batches_per_epoch: usize) -> u64 {
        let by_epochs = self
            .budget
            .epochs
            .map(|e| e as u64 * batches_per_epoch as u64);
        match (by_epochs, self.budget.max_steps) {
            (Some(a), Some(b)) => a.min(b),
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => 0,
        }
    }
}

/// `model = "tcp-5.4m"` / `teacher = "tcp-26.6m"`: a preset name instead
/// of the architecture table, expanded to the preset's architecture
/// (`bkd_tcp::Preset::config`) at the input size of `[data.image]` when
/// the config sets one (else the preset's 256×900). `--set model.…`
/// overrides apply to the expanded table.
pub fn expand_presets(value: &mut toml::Table, origin: &str) -> Result<()> {
    let image = value
        .get("data")
        .and_then(|d| d.get("image"))
        .and_then(|i| {
            Some((
                i.get("height")?.as_integer()?,
                i.get("width")?.as_integer()?,
            ))
        });
    for key in ["model", "teacher"] {
        let Some(toml::Value::String(name)) = value.get(key) else {
            continue;
        };
        let preset: bkd_tcp::Preset = name
            .parse()
            .map_err(|e: bkd_tcp::Error| Error::config(key, format!("{origin}: {e}")))?;
        let mut arch = preset.config();
        if let Some((h, w)) = image {
            (arch.image_height, arch.image_width) = (h, w);
        }
        let table = toml::Value::try_from(arch)
            .map_err(|e| Error::config(key, format!("{origin}: {e}")))?;
        value.insert(key.to_string(), table);
    }
    Ok(())
}

/// Applies `key=value` overrides to a TOML tree: `key` is a dotted path
/// (`optim.lr`, `model.hidden_dim`, `kd.weights.alpha_z`), `value` a TOML
/// value (`1e-3`, `[2, 2, 2, 2]`, `true`, `"adamw"`); a bare word that is
/// not valid TOML is taken as a string (`variant=bucketkd`). Missing tables
/// on the path are created; whether the key exists is checked when the tree
/// is parsed (unknown keys are rejected there).
pub fn apply_overrides(root: &mut toml::Table, overrides: &[String]) -> Result<()> {
    for o in overrides {
        let (key, raw) = o
            .split_once('=')
            .ok_or_else(|| Error::config(o.as_str(), "an override is key=value"))?;
        let key = key.trim();
        let raw = raw.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(Error::config(o.as_str(), "empty key in override"));
        }
        let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        let parts: Vec<&str> = key.split('.').collect();
        let mut table = &mut *root;
        for p in &parts[..parts.len() - 1] {
            let entry = table
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            table = entry
                .as_table_mut()
                .ok_or_else(|| Error::config(key, format!("'{p}' is a value, not a table")))?;
        }
        table.insert(parts[parts.len() - 1].to_string(), value);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"
[model]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
[data.image]
height = 256
width = 900
"#;

    #[test]
    fn overrides_reach_any_field() {
        let c = RunConfig::from_toml_str(
            MIN,
            "t",
            &[
                "optim.lr=3e-4".into(),
                "model.hidden_dim=32".into(),
                "budget.max_steps=7".into(),
                "kd.weights.alpha_z=0.5".into(),
                "schedule.kind=constant".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.optim.lr, 3e-4);
        assert_eq!(c.model.hidden_dim, 32);
        assert_eq!(c.budget.max_steps, Some(7));
        assert_eq!(c.kd.weights.alpha_z, 0.5);
        assert_eq!(c.schedule, ScheduleConfig::Constant);
        let aug = RunConfig::from_toml_str(MIN, "t", &["augment=true".into()]).unwrap();
        assert!(aug.augment && aug.training_data().augment.enabled);
        assert!(!aug.validation_data().augment.enabled);
        // Round trip of the resolved config.
        let again = RunConfig::from_toml_str(&c.to_toml().unwrap(), "r", &[]).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn bad_values_name_their_field() {
        let e = |o: &str| {
            RunConfig::from_toml_str(MIN, "t", &[o.to_string()])
                .unwrap_err()
                .to_string()
        };
        assert!(e("optim.lrr=1").contains("lrr"), "{}", e("optim.lrr=1"));
        assert!(e("model.hidden_dim=0").contains("hidden_dim"));
        assert!(e("loader.batch_size=1").contains("loader.batch_size"));
        assert!(e("variant=bucketkd").contains("teacher"));
        assert!(e("variant=bucketkdd").contains("bucketkdd"));
        assert!(e("data.image.width=800").contains("data.image"));
        assert!(e("validation.holdout=1.5").contains("holdout"));
        assert!(e("optim.lr=-1").contains("optim.lr"));
        assert!(e("noequals").contains("key=value"));
    }
}
