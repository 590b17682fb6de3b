//! The experiment config (`configs/experiments/*.toml`, `docs/experiments.md`):
//! the dataset, the closed-loop route set, the teacher, the students (sizes ×
//! variants × seeds), the training tables every run shares, and the cost
//! model `--dry-run` estimates with. Unknown keys are rejected; every cell's
//! [`RunConfig`] is resolved (and validated) from it by
//! [`ExperimentConfig::run_config`].

use std::collections::BTreeMap;
use std::path::Path;

use bkd_core::objective::Variant;
use bkd_tcp::{Preset, TcpConfig};
use serde::{Deserialize, Serialize};

use super::{ExperimentError, Result};
use crate::config::{RunConfig, apply_overrides};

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
    /// Training clips (clip k has scenario type k mod 9).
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
    /// Instances per scenario type (9 types).
    pub per_type: usize,
    /// Run only the first N routes of the set (default: all `9 · per_type`).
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

/// A route set (`[routes]` or `[validation_routes]`, named `field`) holds
/// at least one route and its `limit` at most the set's `9 · per_type`;
/// `empty` is the error detail of an empty set.
fn check_route_set(origin: &str, field: &str, r: &RouteSetSpec, empty: &str) -> Result<()> {
    if r.per_type == 0 || r.limit == Some(0) {
        return Err(cfg_err(origin, field, empty));
    }
    let n_routes = 9 * r.per_type;
    if let Some(n) = r.limit
        && n > n_routes
    {
        return Err(cfg_err(
            origin,
            &format!("{field}.limit"),
            format!("{n}: the set has {n_routes} routes (9 × per_type)"),
        ));
    }
    Ok(())
}

/// The top-level key naming a config file's base (see [`ExperimentConfig::load`]).
pub const BASE_KEY: &str = "base";

/// How many bases deep a config may go.
pub const MAX_BASE_DEPTH: usize = 8;

/// A config file's text.
fn read_config(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| ExperimentError::Io {
        path: path.to_path_buf(),
        source: e,
    })
}

/// Config text (`origin` names it in errors) as a TOML table.
fn parse_table(text: &str, origin: &str) -> Result<toml::Table> {
    toml::from_str(text).map_err(|e| cfg_err(origin, "-", e.to_string()))
}

/// Config text parsed once: a whole config when it has no `base` key (read
/// from the text, so that an error keeps its line and column), else the
/// table whose base chain is still to be resolved.
enum Parsed {
    Config(Box<ExperimentConfig>),
    Based(toml::Table),
}

fn parse_config_text(text: &str, origin: &str) -> Result<Parsed> {
    match toml::from_str::<ExperimentConfig>(text) {
        Ok(cfg) => Ok(Parsed::Config(Box::new(cfg))),
        // only a text that fails as a config is read again, to see whether
        // it has a base (which a config's fields do not include)
        Err(typed) => {
            let table = parse_table(text, origin)?;
            if table.contains_key(BASE_KEY) {
                Ok(Parsed::Based(table))
            } else {
                Err(cfg_err(origin, "-", typed.to_string()))
            }
        }
    }
}

/// Reads `path` as a TOML table with its `base` chain resolved (see
/// [`resolve_base`]).
fn load_table(path: &Path, chain: &mut Vec<std::path::PathBuf>) -> Result<toml::Table> {
    let table = parse_table(&read_config(path)?, &path.display().to_string())?;
    resolve_base(path, table, chain)
}

/// `table` (read from `path`) merged over its `base` chain; `chain`
/// collects the files read, `path` first.
fn resolve_base(
    path: &Path,
    mut table: toml::Table,
    chain: &mut Vec<std::path::PathBuf>,
) -> Result<toml::Table> {
    let origin = path.display().to_string();
    let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    if chain
        .iter()
        .any(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone()) == canonical)
    {
        return Err(cfg_err(
            &origin,
            BASE_KEY,
            "the base chain comes back to this file (a cycle)",
        ));
    }
    chain.push(path.to_path_buf());
    let Some(base) = table.remove(BASE_KEY) else {
        return Ok(table);
    };
    let toml::Value::String(rel) = base else {
        return Err(cfg_err(&origin, BASE_KEY, "must be a path string"));
    };
    if chain.len() > MAX_BASE_DEPTH {
        return Err(cfg_err(
            &origin,
            BASE_KEY,
            format!("more than {MAX_BASE_DEPTH} bases deep"),
        ));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(&rel);
    let mut merged = load_table(&base_path, chain)?;
    merge_tables(&mut merged, &table);
    Ok(merged)
}

/// Merges `over` into `base` recursively (tables merge, other values replace).
pub fn merge_tables(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// A preset's architecture at the experiment's input size.
pub fn model_at(preset: Preset, image: InputSize) -> TcpConfig {
    let mut m = preset.config();
    m.image_height = image.height as i64;
    m.image_width = image.width as i64;
    m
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

    fn check(&self, origin: &str) -> Result<()> {
        let d = &self.data;
        if d.train_clips == 0 {
            return Err(cfg_err(origin, "data.train_clips", "must be at least 1"));
        }
        if d.val_clips == 0 {
            return Err(cfg_err(
                origin,
                "data.val_clips",
                "must be at least 1 (open-loop metrics and model selection use them)",
            ));
        }
        for (n, field) in [
            (d.frames, "data.frames"),
            (d.val_frames(), "data.val_frames"),
        ] {
            if n < 27 {
                return Err(cfg_err(
                    origin,
                    field,
                    format!("{n} frames give no sample (27 are needed)"),
                ));
            }
        }
        if d.train_seed == d.val_seed {
            return Err(cfg_err(
                origin,
                "data.val_seed",
                "must differ from data.train_seed (disjoint clip seeds)",
            ));
        }
        check_route_set(origin, "routes", &self.routes, "no closed-loop route")?;
        self.check_validation_routes(origin)?;
        if self.closed_loop.workers == 0 {
            return Err(cfg_err(origin, "closed_loop.workers", "must be >= 1"));
        }
        super::evaluate::control_options(&self.closed_loop).map_err(|e| match e {
            ExperimentError::Config { field, detail, .. } => cfg_err(origin, &field, detail),
            other => other,
        })?;
        if self.students.sizes.is_empty() || self.students.runs.is_empty() {
            return Err(cfg_err(origin, "students", "no student size or no run"));
        }
        for (k, r) in self.students.runs.iter().enumerate() {
            if r.seeds.is_empty() {
                return Err(cfg_err(
                    origin,
                    &format!("students.runs[{k}].seeds"),
                    "empty",
                ));
            }
            let mut s = r.seeds.clone();
            s.sort_unstable();
            s.dedup();
            if s.len() != r.seeds.len() {
                return Err(cfg_err(
                    origin,
                    &format!("students.runs[{k}].seeds"),
                    "a seed is repeated",
                ));
            }
            if self.students.runs[..k]
                .iter()
                .any(|o| o.variant == r.variant)
            {
                return Err(cfg_err(
                    origin,
                    &format!("students.runs[{k}].variant"),
                    format!("{} is listed twice", r.variant),
                ));
            }
        }
        for (i, sel) in self.students.select.iter().enumerate() {
            self.check_select(origin, i, sel)?;
        }
        let run_tables: Vec<(&toml::Table, String)> = [
            (&self.train, "train".to_string()),
            (&self.teacher.train, "teacher.train".to_string()),
            (&self.students.train, "students.train".to_string()),
        ]
        .into_iter()
        .chain(
            self.students
                .runs
                .iter()
                .enumerate()
                .map(|(k, r)| (&r.train, format!("students.runs[{k}].train"))),
        )
        .collect();
        for (table, name) in run_tables {
            for k in RUNNER_KEYS {
                if table.contains_key(k) {
                    return Err(cfg_err(
                        origin,
                        &format!("{name}.{k}"),
                        "is set by the experiment runner",
                    ));
                }
            }
            if let Some(toml::Value::Table(v)) = table.get("validation")
                && v.contains_key("holdout")
            {
                return Err(cfg_err(
                    origin,
                    &format!("{name}.validation.holdout"),
                    "is set by the runner (the validation clips are held out)",
                ));
            }
            if let Some(toml::Value::Table(v)) = table.get("data")
                && v.contains_key("image")
            {
                return Err(cfg_err(
                    origin,
                    &format!("{name}.data.image"),
                    "is set from [image]",
                ));
            }
        }
        for (m, name) in [
            (&self.teacher.model, "teacher.model"),
            (&self.students.model, "students.model"),
        ] {
            for k in ["image_height", "image_width"] {
                if m.contains_key(k) {
                    return Err(cfg_err(
                        origin,
                        &format!("{name}.{k}"),
                        "is set from [image]",
                    ));
                }
            }
        }
        let c = &self.cost;
        let names = std::iter::once(self.teacher.preset).chain(self.students.sizes.iter().copied());
        for p in names {
            for (m, field) in [(&c.step_s, "cost.step_s"), (&c.frame_s, "cost.frame_s")] {
                match m.get(p.name()) {
                    Some(v) if v.is_finite() && *v >= 0.0 => {}
                    _ => {
                        return Err(cfg_err(
                            origin,
                            &format!("{field}.\"{}\"", p.name()),
                            "missing or not a non-negative number",
                        ));
                    }
                }
            }
        }
        if let Some(f) = c.clip_frames
            && !(f.is_finite() && f >= 1.0)
        {
            return Err(cfg_err(origin, "cost.clip_frames", "must be a number >= 1"));
        }
        if c.ref_batch == 0 || c.ref_image.height == 0 || c.ref_image.width == 0 {
            return Err(cfg_err(
                origin,
                "cost",
                "ref_batch and ref_image must be positive",
            ));
        }
        // Every run config must resolve (a misspelt key fails here, before
        // anything runs).
        self.run_config(None, self.teacher.seed, 0.2)?;
        for p in &self.students.sizes {
            for r in &self.students.runs {
                self.run_config(Some((*p, r.variant)), r.seeds[0], 0.2)?;
            }
        }
        Ok(())
    }

    /// `[validation_routes]`: a non-empty set whose route seeds differ from
    /// the test routes' and from every training and validation clip's, and
    /// present whenever a selection drives (`metric = "val_ds"`).
    fn check_validation_routes(&self, origin: &str) -> Result<()> {
        let Some(v) = &self.validation_routes else {
            if let Some(i) = self.students.select.iter().position(|s| s.metric.drives()) {
                return Err(cfg_err(
                    origin,
                    &format!("students.select[{i}].metric"),
                    "val_ds drives the candidates on [validation_routes], which the config lacks",
                ));
            }
            return Ok(());
        };
        check_route_set(origin, "validation_routes", v, "no validation route")?;
        let val = super::data::routes(v.per_type, v.seed, v.limit);
        let test: Vec<u64> =
            super::data::routes(self.routes.per_type, self.routes.seed, self.routes.limit)
                .iter()
                .map(|t| t.seed)
                .collect();
        if let Some(r) = super::data::route_seen(&val, &test) {
            return Err(cfg_err(
                origin,
                "validation_routes.seed",
                format!(
                    "validation route {} has the seed {} of a test route; pick another seed",
                    r.id, r.seed
                ),
            ));
        }
        let d = &self.data;
        for (clips, seed, field) in [
            (d.train_clips, d.train_seed, "data.train_seed"),
            (d.val_clips, d.val_seed, "data.val_seed"),
        ] {
            let set = super::data::ClipSet {
                clips,
                frames: d.frames,
                width: d.camera_width,
                height: d.camera_height,
                seed,
            };
            if let Some(r) = super::data::route_seen(&val, &set.clip_seeds()) {
                return Err(cfg_err(
                    origin,
                    "validation_routes.seed",
                    format!(
                        "validation route {} has the seed {} of a clip recorded from {field}; pick another seed",
                        r.id, r.seed
                    ),
                ));
            }
        }
        Ok(())
    }

    fn check_select(&self, origin: &str, i: usize, sel: &SelectSpec) -> Result<()> {
        let field = |f: &str| format!("students.select[{i}].{f}");
        let parts: Vec<&str> = sel.key.split('.').collect();
        if sel.key.is_empty() || parts.iter().any(|p| p.is_empty()) {
            return Err(cfg_err(origin, &field("key"), "an empty key or key part"));
        }
        if RUNNER_KEYS.contains(&parts[0])
            || sel.key == "validation.holdout"
            || sel.key.starts_with("data.image")
        {
            return Err(cfg_err(
                origin,
                &field("key"),
                format!("{} is set by the experiment runner", sel.key),
            ));
        }
        if sel.values.len() < 2 {
            return Err(cfg_err(
                origin,
                &field("values"),
                "at least two candidates are needed",
            ));
        }
        let mut shown: Vec<String> = sel.values.iter().map(|v| v.to_string()).collect();
        shown.sort();
        shown.dedup();
        if shown.len() != sel.values.len() {
            return Err(cfg_err(origin, &field("values"), "a value is repeated"));
        }
        let mut labels: Vec<String> = (0..sel.values.len()).map(|k| sel.label(k)).collect();
        labels.sort();
        labels.dedup();
        if labels.len() != sel.values.len() {
            return Err(cfg_err(
                origin,
                &field("values"),
                "two values give the same folder name",
            ));
        }
        if sel.apply_to.is_empty() {
            return Err(cfg_err(origin, &field("apply_to"), "empty"));
        }
        for v in &sel.apply_to {
            if self.students.select[..i]
                .iter()
                .any(|o| o.apply_to.contains(v))
            {
                return Err(cfg_err(
                    origin,
                    &field("apply_to"),
                    format!("{v} takes a value from an earlier [[students.select]] already"),
                ));
            }
            let Some(k) = self.students.runs.iter().position(|r| r.variant == *v) else {
                return Err(cfg_err(
                    origin,
                    &field("apply_to"),
                    format!("{v} is not in [students] runs"),
                ));
            };
            let mut t: &toml::Table = &self.students.runs[k].train;
            let mut set = false;
            for (i, p) in parts.iter().enumerate() {
                match t.get(*p) {
                    Some(toml::Value::Table(sub)) if i + 1 < parts.len() => t = sub,
                    Some(_) if i + 1 == parts.len() => set = true,
                    _ => break,
                }
            }
            if set {
                return Err(cfg_err(
                    origin,
                    &format!("students.runs[{k}].train.{}", sel.key),
                    format!("is chosen by students.select[{i}]"),
                ));
            }
        }
        // every candidate must resolve for every variant it reaches
        for p in &self.students.sizes {
            for k in 0..sel.values.len() {
                for v in std::iter::once(sel.variant).chain(sel.apply_to.iter().copied()) {
                    self.run_config_with(Some((*p, v)), sel.seed, 0.2, Some(&sel.override_of(k)))
                        .map_err(|e| {
                            let detail = match e {
                                ExperimentError::Config { detail, .. } => detail,
                                other => other.to_string(),
                            };
                            cfg_err(
                                origin,
                                &format!("students.select[{i}].values[{k}]"),
                                format!("{} for {v}: {detail}", sel.override_of(k)),
                            )
                        })?;
                }
            }
        }
        Ok(())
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
mod tests {
    use super::*;

    const SMOKE: &str = include_str!("../../../../configs/experiments/smoke.toml");

    #[test]
    fn run_configs_are_resolved_per_role() {
        let cfg = ExperimentConfig::from_toml_str(SMOKE, "smoke.toml").unwrap();
        let t = cfg.run_config(None, 0, 0.25).unwrap();
        assert_eq!(t.variant, Variant::None);
        assert!(t.teacher.is_none());
        assert_eq!((t.model.image_height, t.model.image_width), (32, 96));
        assert_eq!(t.model.resnet_width, 16, "[teacher.model] merged");
        assert_eq!(t.validation.holdout, 0.25);
        assert_eq!((t.data.image.height, t.data.image.width), (32, 96));
        let s = cfg
            .run_config(Some((Preset::Tcp5m, Variant::Bucketkd)), 2, 0.25)
            .unwrap();
        assert_eq!((s.variant, s.seed), (Variant::Bucketkd, 2));
        assert_eq!(s.model.resnet_width, 8, "[students.model] merged");
        assert_eq!(s.teacher.as_ref().map(|m| m.resnet_width), Some(16));
        let plain = cfg
            .run_config(Some((Preset::Tcp5m, Variant::None)), 0, 0.25)
            .unwrap();
        assert!(plain.teacher.is_none());
    }

    #[test]
    fn a_runs_entry_overlays_its_variant_only() {
        let text = SMOKE.replace(
            "{ variant = \"bucketkd\", seeds = [0] }",
            "{ variant = \"bucketkd\", seeds = [0], train.kd.weights.alpha_e = 0.5 }",
        );
        assert_ne!(text, SMOKE, "smoke.toml's bucketkd entry moved");
        let cfg = ExperimentConfig::from_toml_str(&text, "smoke.toml").unwrap();
        let b = cfg
            .run_config(Some((Preset::Tcp5m, Variant::Bucketkd)), 0, 0.25)
            .unwrap();
        assert_eq!(b.kd.weights.alpha_e, 0.5);
        let plain = cfg
            .run_config(Some((Preset::Tcp5m, Variant::None)), 0, 0.25)
            .unwrap();
        assert_eq!(plain.kd.weights.alpha_e, 0.005, "the default, untouched");
        let bad = SMOKE.replace(
            "{ variant = \"bucketkd\", seeds = [0] }",
            "{ variant = \"bucketkd\", seeds = [0], train.seed = 3 }",
        );
        let e = ExperimentConfig::from_toml_str(&bad, "smoke.toml").unwrap_err();
        assert!(e.to_string().contains("students.runs[1].train.seed"), "{e}");
    }

    #[test]
    fn closed_loop_workers_default_to_one_and_keep_older_keys() {
        let cfg = ExperimentConfig::from_toml_str(SMOKE, "smoke.toml").unwrap();
        assert_eq!(cfg.closed_loop.workers, 1);
        // one worker serialises as before the field existed, so the
        // evaluation keys of older out folders still match
        let v = serde_json::to_value(&cfg.closed_loop).unwrap();
        assert!(v.get("workers").is_none(), "{v}");
        let two = ClosedLoopSettings {
            workers: 2,
            ..cfg.closed_loop.clone()
        };
        assert_eq!(serde_json::to_value(&two).unwrap()["workers"], 2);
        let text = format!("{SMOKE}\n[closed_loop]\nworkers = 0\n");
        let e = ExperimentConfig::from_toml_str(&text, "smoke.toml").unwrap_err();
        assert!(e.to_string().contains("closed_loop.workers"), "{e}");
    }

    fn with_select(body: &str) -> std::result::Result<ExperimentConfig, String> {
        ExperimentConfig::from_toml_str(
            &format!("{SMOKE}\n[[students.select]]\n{body}"),
            "smoke.toml",
        )
        .map_err(|e| e.to_string())
    }

    #[test]
    fn a_selection_is_checked_and_resolves_its_candidates() {
        let ok = with_select(
            "key = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]",
        )
        .unwrap();
        let sel = &ok.students.select[0];
        assert_eq!((sel.seed, sel.metric), (0, SelectMetric::Ade));
        assert_eq!(sel.label(1), "alpha_e-2.0");
        assert_eq!(sel.override_of(0), "kd.weights.alpha_e=0.5");
        let b = ok
            .run_config_with(
                Some((Preset::Tcp5m, Variant::Bucketkd)),
                0,
                0.25,
                Some(&sel.override_of(1)),
            )
            .unwrap();
        assert_eq!(b.kd.weights.alpha_e, 2.0);
        // a config without a selection serialises as before (recorded
        // experiment.toml files still compare equal)
        let plain = ExperimentConfig::from_toml_str(SMOKE, "smoke.toml").unwrap();
        assert!(!plain.to_toml().unwrap().contains("select"));
        let base = "variant = \"bucketkd\"\napply_to = [\"bucketkd\"]";
        for (body, field) in [
            (format!("key = \"kd.weights.alpha_e\"\nvalues = [0.5]\n{base}"), "students.select[0].values"),
            (format!("key = \"kd.weights.alpha_e\"\nvalues = [0.5, 0.5]\n{base}"), "students.select[0].values"),
            (format!("key = \"seed\"\nvalues = [1, 2]\n{base}"), "students.select[0].key"),
            (format!("key = \"kd.weights.nope\"\nvalues = [1.0, 2.0]\n{base}"), "students.select[0].values[0]"),
            (
                "key = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"plankd\"]".to_string(),
                "students.select[0].apply_to",
            ),
            (
                format!("key = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\n{base}\n[[students.select]]\nkey = \"kd.weights.alpha_e\"\nvalues = [1.0, 2.0]\n{base}"),
                "students.select[1].apply_to",
            ),
        ] {
            let e = with_select(&body).unwrap_err();
            assert!(e.contains(field), "{body}: {e}");
        }
        // a runs entry that sets the chosen key itself is refused
        let text = SMOKE.replace(
            "{ variant = \"bucketkd\", seeds = [0] }",
            "{ variant = \"bucketkd\", seeds = [0], train.kd.weights.alpha_e = 0.5 }",
        );
        let e = ExperimentConfig::from_toml_str(
            &format!("{text}\n[[students.select]]\nkey = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\n{base}"),
            "smoke.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("students.runs[1].train.kd.weights.alpha_e"),
            "{e}"
        );
    }

    #[test]
    fn val_ds_needs_validation_routes_disjoint_from_the_test_routes_and_clips() {
        let sel = "key = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]\nmetric = \"val_ds\"\n";
        let e = with_select(sel).unwrap_err();
        assert!(e.contains("students.select[0].metric"), "{e}");
        assert!(e.contains("[validation_routes]"), "{e}");
        let with_routes = |seed: u64| {
            ExperimentConfig::from_toml_str(
                &format!(
                    "{SMOKE}\n[validation_routes]\nseed = {seed}\nper_type = 1\nlimit = 2\n[[students.select]]\n{sel}"
                ),
                "smoke.toml",
            )
            .map_err(|e| e.to_string())
        };
        let cfg = with_routes(2_000_003).unwrap();
        assert_eq!(cfg.students.select[0].metric, SelectMetric::ValDs);
        assert!(cfg.students.select[0].metric.maximised());
        assert_eq!(
            cfg.validation_routes.as_ref().map(|v| v.limit),
            Some(Some(2))
        );
        // the test routes' seed gives the same route seeds
        let e = with_routes(1_000_003).unwrap_err();
        assert!(e.contains("validation_routes.seed"), "{e}");
        assert!(e.contains("test route"), "{e}");
        // an empty set
        let e = ExperimentConfig::from_toml_str(
            &format!("{SMOKE}\n[validation_routes]\nseed = 5\nper_type = 0\n"),
            "smoke.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("validation_routes"), "{e}");
        // a route seed that is a clip's: a training master seed whose first
        // clip seed is the first validation route's (solved from the two
        // seed formulas of bkd_sim, checked before it is used)
        let c: u64 = 0x2545_F491_4F6C_DD1D;
        let mut inv = c;
        for _ in 0..6 {
            inv = inv.wrapping_mul(2u64.wrapping_sub(c.wrapping_mul(inv)));
        }
        let (v, t) = (0u64..64)
            .map(|v| (v, (v.wrapping_mul(7_654_321) + 1000 - 17).wrapping_mul(inv)))
            .find(|(_, t)| *t <= i64::MAX as u64)
            .unwrap();
        let clip0 = super::super::data::ClipSet {
            clips: 2,
            frames: 36,
            width: 64,
            height: 36,
            seed: t,
        }
        .clip_seeds()[0];
        assert_eq!(
            super::super::data::routes(1, v, Some(1))[0].seed,
            clip0,
            "bkd_sim's seed formulas changed: solve again"
        );
        let text = SMOKE.replace("train_seed = 11", &format!("train_seed = {t}"));
        assert_ne!(text, SMOKE);
        let e = ExperimentConfig::from_toml_str(
            &format!("{text}\n[validation_routes]\nseed = {v}\nper_type = 1\nlimit = 1\n"),
            "smoke.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("data.train_seed"), "{e}");
        // the record of a config without validation routes has no such key
        let plain = ExperimentConfig::from_toml_str(SMOKE, "smoke.toml").unwrap();
        assert!(!plain.to_toml().unwrap().contains("validation_routes"));
        assert!(cfg.to_toml().unwrap().contains("[validation_routes]"));
    }

    #[test]
    fn a_base_config_is_merged_under_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("base.toml");
        std::fs::write(&base, SMOKE).unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        let child = dir.path().join("sub/child.toml");
        std::fs::write(
            &child,
            "base = \"../base.toml\"\nname = \"child\"\n[routes]\nlimit = 1\nper_type = 2\n[students]\nruns = [{ variant = \"none\", seeds = [0, 1] }]\n",
        )
        .unwrap();
        let c = ExperimentConfig::load(&child).unwrap();
        let b = ExperimentConfig::load(&base).unwrap();
        assert_eq!(c.name, "child");
        assert_eq!(
            (c.routes.per_type, c.routes.seed),
            (2, b.routes.seed),
            "tables merge"
        );
        assert_eq!(c.students.runs.len(), 1, "an array replaces the base's");
        assert_eq!(c.students.sizes, b.students.sizes, "untouched keys stay");
        assert_eq!(c.teacher, b.teacher);
        assert!(
            !c.to_toml().unwrap().contains("base ="),
            "the record is resolved"
        );
        // a base of a base, then a cycle
        let grand = dir.path().join("grand.toml");
        std::fs::write(&grand, "base = \"sub/child.toml\"\nname = \"grand\"\n").unwrap();
        let g = ExperimentConfig::load(&grand).unwrap();
        assert_eq!((g.name.as_str(), g.routes.per_type), ("grand", 2));
        std::fs::write(&base, format!("base = \"grand.toml\"\n{SMOKE}")).unwrap();
        let e = ExperimentConfig::load(&grand).unwrap_err().to_string();
        assert!(e.contains("cycle") && e.contains("grand.toml"), "{e}");
        // a missing base names the file
        std::fs::write(&base, "base = \"nowhere.toml\"\n").unwrap();
        let e = ExperimentConfig::load(&child).unwrap_err().to_string();
        assert!(e.contains("nowhere.toml"), "{e}");
        // a field error of the merged config names the file and its base
        std::fs::write(&base, SMOKE).unwrap();
        std::fs::write(&child, "base = \"../base.toml\"\n[routes]\nper_type = 0\n").unwrap();
        let e = ExperimentConfig::load(&child).unwrap_err().to_string();
        assert!(e.contains("child.toml") && e.contains("base.toml"), "{e}");
        // a file without a base is parsed from its text: its errors keep
        // the line
        let plain = dir.path().join("plain.toml");
        std::fs::write(&plain, format!("bogus = 1\n{SMOKE}")).unwrap();
        let e = ExperimentConfig::load(&plain).unwrap_err().to_string();
        assert!(e.contains("bogus") && e.contains("line 1"), "{e}");
        // text has no folder for a base to be relative to
        let e = ExperimentConfig::from_toml_str("base = \"x.toml\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("base"), "{e}");
    }

    #[test]
    fn merge_is_deep() {
        let mut a: toml::Table = toml::from_str("[x]\na = 1\nb = 2").unwrap();
        let b: toml::Table = toml::from_str("[x]\nb = 3\n[y]\nc = 4").unwrap();
        merge_tables(&mut a, &b);
        assert_eq!(a["x"]["a"].as_integer(), Some(1));
        assert_eq!(a["x"]["b"].as_integer(), Some(3));
        assert_eq!(a["y"]["c"].as_integer(), Some(4));
    }
}
