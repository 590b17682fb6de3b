//! The experiment config (`configs/experiments/*.toml`, `docs/experiments.md`):
//! the dataset, the closed-loop route set, the teacher, the students (sizes ×
//! variants × seeds), the training tables every run shares, and the cost
//! model `--dry-run` estimates with. Unknown keys are rejected; every cell's
//! [`RunConfig`] is resolved (and validated) from it by
//! [`ExperimentConfig::run_config`].

use std::collections::BTreeMap;
use std::path::Path;

use bkd_distill::objective::Variant;
use bkd_eval::tcp_policy::ControlOptions;
use bkd_sim::visuals::VisualsMode;
use bkd_tcp::{Preset, TcpConfig};
use serde::{Deserialize, Serialize};

use crate::{ExperimentError, Result};
use bkd_distill::config::{RunConfig, apply_overrides};

mod base;
mod check;

pub use base::{BASE_KEY, MAX_BASE_DEPTH, merge_tables};
use base::{Parsed, parse_config_text, read_config, resolve_base};

/// The model input every run of the experiment uses (H×W, pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSize {
    /// Image height (the reference: 256).
    pub height: usize,
    /// Image width (the reference: 900).
    pub width: usize,
}

/// The recorded dataset: training clips and validation clips from bkd-sim,
/// recorded with different master seeds (their clip seeds are checked to be
/// disjoint, and disjoint from the route set's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSpec {
    /// Training clips (clip k has scenario type k mod 16, `ScenarioKind::ALL`).
    pub train_clips: usize,
    /// Validation clips (held out from training; hyper-parameters are
    /// chosen on these, never on the route set).
    pub val_clips: usize,
    /// Frames per training clip at most (27 are needed for one sample).
    pub frames: usize,
    /// Frames per validation clip at most (default: `frames`).
    #[serde(default)]
    pub val_frames: Option<usize>,
    /// Camera width of the recordings, pixels (Bench2Drive: 1600).
    pub camera_width: u32,
    /// Camera height of the recordings, pixels (Bench2Drive: 900).
    pub camera_height: u32,
    /// Master seed of the training clips.
    pub train_seed: u64,
    /// Master seed of the validation clips.
    pub val_seed: u64,
    /// The look of the recorded clips and of the closed loop's worlds
    /// (`plain`, the default, or `varied`: weather, time of day, actor
    /// looks, marking wear and buildings drawn per instance; docs/sim.md,
    /// "Visual variety"). The plain look is not written into the keys, so
    /// configs without it keep their cells.
    #[serde(
        default = "VisualsMode::plain",
        skip_serializing_if = "VisualsMode::is_plain"
    )]
    pub visuals: VisualsMode,
}

impl DataSpec {
    /// Frames per validation clip.
    pub fn val_frames(&self) -> usize {
        self.val_frames.unwrap_or(self.frames)
    }
}

/// The closed-loop route set (`bkd_sim::scenario::route_set`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouteSetSpec {
    /// Master seed of the routes (its route seeds must differ from every clip's).
    pub seed: u64,
    /// Instances per scenario type (16 types).
    pub per_type: usize,
    /// Run only the first N routes of the set (default: all `16 · per_type`).
    #[serde(default)]
    pub limit: Option<usize>,
}

/// How the closed loop drives (passed to the evaluation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClosedLoopSettings {
    /// Output fusion: `only_traj` (default, the synthetic loop's), `only_ctrl`, `merge`.
    pub fusion: String,
    /// `none` (default) or `bench2drive` agent limits.
    pub agent_limits: String,
    /// Write a top-down PNG per route (default false).
    pub topdown: bool,
    /// Routes driven at once, each by its own copy of the model on its own
    /// thread, the run's intra-op threads shared among them (default 1;
    /// `docs/evaluation.md`, "Routes at once"). Part of the evaluation's
    /// key when above 1, since the model's thread count can change a drive.
    #[serde(skip_serializing_if = "is_one")]
    pub workers: usize,
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

impl Default for ClosedLoopSettings {
    fn default() -> Self {
        Self {
            fusion: "only_traj".into(),
            agent_limits: "none".into(),
            topdown: false,
            workers: 1,
        }
    }
}

/// The teacher: one preset, trained once with variant `none`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherSpec {
    /// Its preset (the paper: `tcp-26.6m`).
    pub preset: Preset,
    /// Its seed (default 0).
    #[serde(default)]
    pub seed: u64,
    /// Architecture fields merged over the preset's config (default none;
    /// for tests with tiny models — the preset stays the row's label).
    #[serde(default)]
    pub model: toml::Table,
    /// Run-config tables merged over `[train]` for the teacher only.
    #[serde(default)]
    pub train: toml::Table,
}

/// The variants one seed list applies to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudentRuns {
    /// The variant (`none` trains alone; the others distil from the teacher).
    pub variant: Variant,
    /// Seeds (one cell per size and seed).
    pub seeds: Vec<u64>,
    /// Run-config tables merged over `[students.train]` for this variant
    /// only (default none): hyper-parameters chosen for one variant on the
    /// validation clips, e.g. `train.kd.weights.alpha_e = 0.5`.
    #[serde(default)]
    pub train: toml::Table,
}

/// The validation metric a [`SelectSpec`] optimises: the open loop of each
/// candidate's final weights on the validation clips (`ade`, `fde`:
/// minimised), or its closed loop on the validation routes (`val_ds`:
/// maximised).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SelectMetric {
    /// Mean waypoint L2 over the horizons (ADE), metres (default).
    #[default]
    #[serde(rename = "ade")]
    Ade,
    /// Waypoint L2 at the last horizon (FDE, 2 s), metres.
    #[serde(rename = "fde")]
    Fde,
    /// Driving score (0–100) on the `[validation_routes]`: routes of the
    /// validation world, disjoint from the test route set and from every
    /// clip (`docs/experiments.md`, "Choosing a hyper-parameter").
    #[serde(rename = "val_ds")]
    ValDs,
}

impl SelectMetric {
    /// Its name in configs and tables.
    pub fn name(self) -> &'static str {
        match self {
            SelectMetric::Ade => "ade",
            SelectMetric::Fde => "fde",
            SelectMetric::ValDs => "val_ds",
        }
    }

    /// Whether a higher value is better (the driving score) rather than a
    /// lower one (the waypoint errors).
    pub fn maximised(self) -> bool {
        matches!(self, SelectMetric::ValDs)
    }

    /// Whether the candidates are driven on the validation routes.
    pub fn drives(self) -> bool {
        matches!(self, SelectMetric::ValDs)
    }
}

/// One hyper-parameter chosen by the runner on held-out validation data
/// (`[[students.select]]`, `docs/experiments.md`, "Choosing a
/// hyper-parameter"): for every student size, `variant` is trained with
/// `seed` once per candidate value and evaluated open loop on the
/// validation clips, and with `metric = "val_ds"` also driven on the
/// `[validation_routes]` (never on the test route set); the value with the
/// best `metric` (lowest error or highest driving score, the first on a
/// tie) is then set in every cell of the variants `apply_to` at that size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectSpec {
    /// The dotted run-config key, e.g. `kd.weights.alpha_e`.
    pub key: String,
    /// The candidate values (at least two).
    pub values: Vec<toml::Value>,
    /// The variant trained per candidate.
    pub variant: Variant,
    /// Its seed (default 0).
    #[serde(default)]
    pub seed: u64,
    /// The variants whose cells take the chosen value (each listed in
    /// `[students] runs`, none of which may set `key` itself).
    pub apply_to: Vec<Variant>,
    /// What is optimised (default `ade`).
    #[serde(default)]
    pub metric: SelectMetric,
}

impl SelectSpec {
    /// The override `key=value` of candidate `k`.
    pub fn override_of(&self, k: usize) -> String {
        format!("{}={}", self.key, self.values[k])
    }

    /// Candidate `k` as a folder-name part: the key's last segment and the
    /// value, other characters than `[A-Za-z0-9._-]` replaced by `_`
    /// (`kd.weights.alpha_e`, 0.5 → `alpha_e-0.5`).
    pub fn label(&self, k: usize) -> String {
        let leaf = self.key.rsplit('.').next().unwrap_or(&self.key);
        format!("{leaf}-{}", self.values[k])
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "._-".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    }
}

/// The students: every size × `runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudentSpec {
    /// Student presets.
    pub sizes: Vec<Preset>,
    /// Run-config tables merged over `[train]` for every student.
    #[serde(default)]
    pub train: toml::Table,
    /// Architecture fields merged over every student preset's config
    /// (default none; for tests with tiny models).
    #[serde(default)]
    pub model: toml::Table,
    /// Variants and their seeds.
    pub runs: Vec<StudentRuns>,
    /// Hyper-parameters the runner chooses on the validation clips before
    /// the students of each size run (`[[students.select]]`, default none;
    /// a variant takes values from at most one of them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub select: Vec<SelectSpec>,
}

/// The cost model of `--dry-run`: estimates, not measurements. Seconds are
/// given at `ref_image` and `ref_batch` and scaled linearly by pixels
/// (H·W) and by batch size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostModel {
    /// Where the constants come from (printed with the estimate).
    pub source: String,
    /// The input size the constants hold for.
    pub ref_image: InputSize,
    /// The batch size the step costs hold for.
    pub ref_batch: usize,
    /// Seconds per training step (one batch) of each preset, by name.
    pub step_s: BTreeMap<String, f64>,
    /// Extra seconds per distillation step (KD modules, the teacher-output
    /// cache, the teacher's forward on cache misses), any preset.
    pub kd_step_extra_s: f64,
    /// Seconds per closed-loop frame of each preset (three camera renders +
    /// one forward), by name; also used per open-loop sample.
    pub frame_s: BTreeMap<String, f64>,
    /// Frames per closed-loop route (20 Hz; on cpu-small's routes the oracle
    /// drives about 530, run 6's models 452–947: a blocked route runs on).
    pub frames_per_route: f64,
    /// Seconds per recorded clip frame (the expert's drive and three renders).
    pub record_frame_s: f64,
    /// Frames a recorded clip holds on average: a clip ends when its route
    /// does, often before `[data] frames` (run 6 of cpu-small: 273 of 400).
    /// Absent: `[data] frames` (and `val_frames`), an upper bound.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_frames: Option<f64>,
}

/// A whole experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Its name (results.md's title).
    pub name: String,
    /// The model input of every run.
    pub image: InputSize,
    /// The dataset.
    pub data: DataSpec,
    /// The closed-loop routes (the test set: nothing is chosen on them).
    pub routes: RouteSetSpec,
    /// Closed-loop validation routes (default none): a route set of its own
    /// seed that `[[students.select]]` with `metric = "val_ds"` drives its
    /// candidates on. Its route seeds must differ from the test routes' and
    /// from every clip's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_routes: Option<RouteSetSpec>,
    /// Closed-loop settings.
    #[serde(default)]
    pub closed_loop: ClosedLoopSettings,
    /// Run-config tables every run shares (a partial [`RunConfig`]:
    /// `[train.loader]`, `[train.budget]`, `[train.optim]`, `[train.data.bev]`, …;
    /// `variant`, `seed`, `model`, `teacher`, `data.image` and
    /// `validation.holdout` are set by the runner).
    #[serde(default)]
    pub train: toml::Table,
    /// The teacher.
    pub teacher: TeacherSpec,
    /// The students.
    pub students: StudentSpec,
    /// The dry-run cost model.
    pub cost: CostModel,
}

/// The keys of a run config the runner sets itself.
const RUNNER_KEYS: [&str; 4] = ["variant", "seed", "model", "teacher"];

fn cfg_err(origin: &str, field: &str, detail: impl Into<String>) -> ExperimentError {
    ExperimentError::Config {
        file: origin.into(),
        field: field.into(),
        detail: detail.into(),
    }
}

/// A preset's architecture at the experiment's input size.
pub fn model_at(preset: Preset, image: InputSize) -> TcpConfig {
    let mut m = preset.config();
    m.image_height = image.height as i64;
    m.image_width = image.width as i64;
    m
}

/// The closed loop's control options from the config's names.
pub fn control_options(s: &ClosedLoopSettings) -> Result<ControlOptions> {
    let bad = |field: &str, e: String| ExperimentError::Config {
        file: "experiment".into(),
        field: format!("closed_loop.{field}"),
        detail: e,
    };
    Ok(ControlOptions {
        mode: s
            .fusion
            .parse()
            .map_err(|e: bkd_tcp::Error| bad("fusion", e.to_string()))?,
        post: s
            .agent_limits
            .parse()
            .map_err(|e: bkd_tcp::Error| bad("agent_limits", e.to_string()))?,
    })
}

impl ExperimentConfig {
    /// Parses TOML text (`origin` names it in errors) and checks it. A
    /// `base` key is refused here: only [`ExperimentConfig::load`] knows the
    /// folder a base path is relative to.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        match parse_config_text(text, origin)? {
            Parsed::Config(cfg) => {
                cfg.check(origin)?;
                Ok(*cfg)
            }
            Parsed::Based(_) => Err(cfg_err(
                origin,
                BASE_KEY,
                "a base config is resolved only when the config is loaded from a file",
            )),
        }
    }

    /// Reads a TOML file and checks it. A top-level `base = "other.toml"`
    /// (relative to the file's folder) names a config this one starts from:
    /// the base is loaded first (it may have a base of its own, up to
    /// [`MAX_BASE_DEPTH`] deep, no cycle), then this file's tables are
    /// merged over it key by key ([`merge_tables`]: tables merge, every other
    /// value, arrays included, replaces the base's). The merged config is
    /// what is checked, planned and recorded as the out folder's
    /// `experiment.toml`.
    pub fn load(path: &Path) -> Result<Self> {
        let origin = path.display().to_string();
        let table = match parse_config_text(&read_config(path)?, &origin)? {
            Parsed::Config(cfg) => {
                cfg.check(&origin)?;
                return Ok(*cfg);
            }
            Parsed::Based(table) => table,
        };
        let mut chain = Vec::new();
        let table = resolve_base(path, table, &mut chain)?;
        let origin = if chain.len() > 1 {
            let bases: Vec<String> = chain[1..].iter().map(|p| p.display().to_string()).collect();
            format!("{origin} (on base {})", bases.join(" on "))
        } else {
            origin
        };
        let cfg: ExperimentConfig = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| cfg_err(&origin, "-", e.to_string()))?;
        cfg.check(&origin)?;
        Ok(cfg)
    }

    /// The config as TOML (what the out folder records as `experiment.toml`).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| cfg_err(&self.name, "-", e.to_string()))
    }

    /// The resolved run config of the teacher (`student = None`) or of a
    /// student (`Some((size, variant))`), with `seed` and the validation
    /// `holdout` share. A `[[students.select]]` key keeps its value from the
    /// tables; the runner sets the chosen one through
    /// [`ExperimentConfig::run_config_with`].
    pub fn run_config(
        &self,
        student: Option<(Preset, Variant)>,
        seed: u64,
        holdout: f64,
    ) -> Result<RunConfig> {
        self.run_config_with(student, seed, holdout, None)
    }

    /// [`ExperimentConfig::run_config`] with one more `key=value` override
    /// applied last (a `[[students.select]]` candidate or the chosen value).
    pub fn run_config_with(
        &self,
        student: Option<(Preset, Variant)>,
        seed: u64,
        holdout: f64,
        select: Option<&str>,
    ) -> Result<RunConfig> {
        let mut t = self.train.clone();
        let arch = |p: Preset, over: &toml::Table| -> Result<toml::Value> {
            let mut v = toml::Value::try_from(model_at(p, self.image))
                .map_err(|e| cfg_err(&self.name, "model", e.to_string()))?;
            if let toml::Value::Table(t) = &mut v {
                merge_tables(t, over);
            }
            Ok(v)
        };
        let (role, variant, model, over) = match student {
            None => {
                merge_tables(&mut t, &self.teacher.train);
                (
                    "teacher",
                    Variant::None,
                    self.teacher.preset,
                    &self.teacher.model,
                )
            }
            Some((size, variant)) => {
                merge_tables(&mut t, &self.students.train);
                if let Some(r) = self.students.runs.iter().find(|r| r.variant == variant) {
                    merge_tables(&mut t, &r.train);
                }
                ("students", variant, size, &self.students.model)
            }
        };
        t.insert("variant".into(), toml::Value::String(variant.name().into()));
        t.insert("seed".into(), toml::Value::Integer(seed as i64));
        t.insert("model".into(), arch(model, over)?);
        if variant.spec().distill {
            t.insert(
                "teacher".into(),
                arch(self.teacher.preset, &self.teacher.model)?,
            );
        }
        apply_overrides(
            &mut t,
            &[
                format!("data.image.height={}", self.image.height),
                format!("data.image.width={}", self.image.width),
                format!("validation.holdout={holdout}"),
            ],
        )?;
        if let Some(o) = select {
            apply_overrides(&mut t, &[o.to_string()])?;
        }
        let origin = format!("{} [{role}]", self.name);
        let cfg: RunConfig = t
            .try_into()
            .map_err(|e: toml::de::Error| cfg_err(&origin, "train", e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests;
