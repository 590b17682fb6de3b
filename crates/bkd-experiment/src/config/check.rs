//! The checks of an experiment config ([`ExperimentConfig`]'s own, run
//! when it is read): value ranges, disjoint seeds of the clip sets and the
//! route sets, the `[validation_routes]` and each `[[students.select]]`.

use super::{ExperimentConfig, RUNNER_KEYS, RouteSetSpec, SelectSpec, cfg_err, control_options};
use crate::{ExperimentError, Result, data};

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

impl ExperimentConfig {
    pub(super) fn check(&self, origin: &str) -> Result<()> {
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
        control_options(&self.closed_loop).map_err(|e| match e {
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
        let val = data::routes_of(self, v);
        let test: Vec<u64> = data::routes_of(self, &self.routes)
            .iter()
            .map(|t| t.seed)
            .collect();
        if let Some(r) = data::route_seen(&val, &test) {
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
            let set = data::ClipSet {
                clips,
                frames: d.frames,
                width: d.camera_width,
                height: d.camera_height,
                seed,
                visuals: d.visuals,
            };
            if let Some(r) = data::route_seen(&val, &set.clip_seeds()) {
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
}
