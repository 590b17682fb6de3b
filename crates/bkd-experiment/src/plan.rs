//! The plan: the ordered cells of an experiment and the dry-run cost
//! estimate (`docs/experiments.md`, "Cells" and "Cost estimate").

use bkd_distill::objective::Variant;
use bkd_tcp::Preset;
use serde::{Deserialize, Serialize};

use super::Result;
use super::config::{ExperimentConfig, InputSize};
use bkd_distill::config::RunConfig;

/// Frames of a clip that give no sample (a sample needs 27 consecutive
/// annotation frames: the current one, the past and the future horizon).
pub const FRAMES_PER_SAMPLE: usize = 27;

/// What a cell does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum CellKind {
    /// Record training and validation clips; fix the route set.
    Data,
    /// Train the teacher (variant `none`) and evaluate it.
    Teacher {
        /// Its preset.
        size: Preset,
    },
    /// Train one `[[students.select]]` candidate and evaluate it open loop
    /// on the validation clips only.
    Select {
        /// The selection's index in `[[students.select]]`.
        spec: usize,
        /// The student preset.
        size: Preset,
        /// The variant trained.
        variant: Variant,
        /// Its seed.
        seed: u64,
        /// The candidate's index in `[students.select] values`.
        value: usize,
    },
    /// Train (variant `none`) or distil one student and evaluate it.
    Student {
        /// Its preset.
        size: Preset,
        /// Its variant.
        variant: Variant,
        /// Its seed.
        seed: u64,
    },
}

/// One cell of the plan, with its cost estimate.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    /// Folder name under `OUT/cells/` (and `OUT/runs/`), e.g. `03-tcp-5.4m-plankd-s1`.
    pub id: String,
    /// What it does.
    pub kind: CellKind,
    /// Training steps (estimated from the nominal sample count; 0 for data).
    pub steps: u64,
    /// Estimated seconds (an estimate from the config's `[cost]`, not a measurement).
    pub estimate_s: f64,
}

/// Frames a recorded clip is expected to hold: `[data] frames` (or
/// `val_frames`), or `[cost] clip_frames` where that is fewer.
fn expected_clip_frames(cfg: &ExperimentConfig, frames: usize) -> usize {
    match cfg.cost.clip_frames {
        Some(f) => frames.min(f.round() as usize),
        None => frames,
    }
}

/// The nominal training and validation sample counts of the dataset
/// (`frames − 26` per clip, `frames` as [`expected_clip_frames`]; the
/// reader may skip frames it cannot use).
pub fn nominal_samples(cfg: &ExperimentConfig) -> (usize, usize) {
    let per = |f: usize| expected_clip_frames(cfg, f).saturating_sub(FRAMES_PER_SAMPLE - 1);
    (
        cfg.data.train_clips * per(cfg.data.frames),
        cfg.data.val_clips * per(cfg.data.val_frames()),
    )
}

/// The holdout share that makes the training loader's split
/// (`bkd_distill::train::split_clips`: the last `ceil(holdout · n)` clips in
/// path order) take exactly the `n_val` validation clips, which sort after
/// the training clips (`…/train/…` < `…/val/…`).
pub fn holdout_for(n_train: usize, n_val: usize) -> f64 {
    (n_val as f64 - 0.5) / (n_train + n_val) as f64
}

fn scale(pixels: InputSize, reference: InputSize) -> f64 {
    (pixels.height * pixels.width) as f64 / (reference.height * reference.width) as f64
}

/// The steps of one run of `rc` over `train_samples`.
pub fn steps_of(rc: &RunConfig, train_samples: usize) -> u64 {
    rc.total_steps(train_samples / rc.loader.batch_size.max(1))
}

/// The estimated seconds of a training run plus its evaluation: steps ×
/// per-step cost (scaled by pixels and batch size; + the KD extra when
/// distilling), validation passes (one per `every_epochs` complete epochs)
/// and the final open loop × the per-frame
/// cost per held-out sample, routes × frames per route × the per-frame cost
/// / `[closed_loop] workers` (as if the routes driven at once shared the
/// cores perfectly, which a CPU does not quite do).
pub fn run_estimate(cfg: &ExperimentConfig, rc: &RunConfig, size: Preset, steps: u64) -> f64 {
    train_estimate(cfg, rc, size, steps) + closed_loop_estimate(cfg, size)
}

/// The closed-loop part of [`run_estimate`] (the test routes).
fn closed_loop_estimate(cfg: &ExperimentConfig, size: Preset) -> f64 {
    let routes = super::data::routes_of(cfg, &cfg.routes).len();
    routes_estimate(cfg, size, routes)
}

/// `routes` closed-loop routes of `size` at the cost model's frames per
/// route and seconds per frame, shared by `[closed_loop] workers`.
fn routes_estimate(cfg: &ExperimentConfig, size: Preset, routes: usize) -> f64 {
    let frame = cfg.cost.frame_s.get(size.name()).copied().unwrap_or(0.0);
    routes as f64 * cfg.cost.frames_per_route * frame / cfg.closed_loop.workers.max(1) as f64
}

/// A `[[students.select]]` candidate's cost: its training and open loop,
/// and for a metric that drives, its `[validation_routes]`.
pub fn select_estimate(
    cfg: &ExperimentConfig,
    sel: &super::SelectSpec,
    rc: &RunConfig,
    size: Preset,
    steps: u64,
) -> f64 {
    let driven = match &cfg.validation_routes {
        Some(v) if sel.metric.drives() => {
            routes_estimate(cfg, size, super::data::routes_of(cfg, v).len())
        }
        _ => 0.0,
    };
    train_estimate(cfg, rc, size, steps) + driven
}

/// [`run_estimate`] without the closed loop: training, its validation
/// passes and the final open loop (a `[students.select]` candidate's cost).
pub fn train_estimate(cfg: &ExperimentConfig, rc: &RunConfig, size: Preset, steps: u64) -> f64 {
    let c = &cfg.cost;
    let (train_n, val_n) = nominal_samples(cfg);
    let px = scale(cfg.image, c.ref_image);
    let batch = rc.loader.batch_size as f64 / c.ref_batch as f64;
    let step = c.step_s.get(size.name()).copied().unwrap_or(0.0)
        + if rc.variant.spec().distill {
            c.kd_step_extra_s
        } else {
            0.0
        };
    let frame = c.frame_s.get(size.name()).copied().unwrap_or(0.0);
    let per_epoch = (train_n / rc.loader.batch_size.max(1)).max(1) as u64;
    // validation runs at the end of every `every_epochs`-th complete epoch
    // (a run that stops mid-epoch does not validate there), plus the
    // evaluation's open loop
    let full_epochs = steps / per_epoch;
    let val_passes = match rc.validation.every_epochs {
        0 => 0,
        k => full_epochs / k as u64,
    } + 1;
    steps as f64 * step * px * batch + val_passes as f64 * val_n as f64 * frame * px
}

/// The cells of `cfg` in the order they run: the dataset, the teacher, then
/// per student size its `[[students.select]]` candidates (in config and
/// `values` order) and every variant × seed (sizes in preset order,
/// variants in config order, seeds ascending). Steps and costs use the
/// nominal sample counts (a variant that takes a chosen value is planned
/// with the first candidate: no candidate changes a step count); the
/// student cell of a selection's own variant and seed is estimated without
/// its training, which it copies from the chosen candidate.
///
/// Ids: `NN-<what>` with NN counting the data, teacher and student cells,
/// and `sel-<size>-<variant>-s<seed>-<key>-<value>` for a candidate, so
/// that adding a selection to an experiment renames none of its cells
/// (with `--allow-config-change`, those whose inputs did not change are
/// kept).
pub fn plan(cfg: &ExperimentConfig) -> Result<Vec<Cell>> {
    let (train_n, _) = nominal_samples(cfg);
    let holdout = holdout_for(cfg.data.train_clips, cfg.data.val_clips);
    let mut cells = vec![Cell {
        id: "00-data".into(),
        kind: CellKind::Data,
        steps: 0,
        estimate_s: (cfg.data.train_clips * expected_clip_frames(cfg, cfg.data.frames)
            + cfg.data.val_clips * expected_clip_frames(cfg, cfg.data.val_frames()))
            as f64
            * cfg.cost.record_frame_s,
    }];
    let t = cfg.run_config(None, cfg.teacher.seed, holdout)?;
    let steps = steps_of(&t, train_n);
    cells.push(Cell {
        id: format!("01-teacher-{}", cfg.teacher.preset),
        kind: CellKind::Teacher {
            size: cfg.teacher.preset,
        },
        steps,
        estimate_s: run_estimate(cfg, &t, cfg.teacher.preset, steps),
    });
    let mut sizes = cfg.students.sizes.clone();
    sizes.sort();
    sizes.dedup();
    let mut numbered = cells.len();
    for size in sizes {
        for (spec, sel) in cfg.students.select.iter().enumerate() {
            for k in 0..sel.values.len() {
                let rc = cfg.run_config_with(
                    Some((size, sel.variant)),
                    sel.seed,
                    holdout,
                    Some(&sel.override_of(k)),
                )?;
                let steps = steps_of(&rc, train_n);
                cells.push(Cell {
                    id: format!("sel-{size}-{}-s{}-{}", sel.variant, sel.seed, sel.label(k)),
                    kind: CellKind::Select {
                        spec,
                        size,
                        variant: sel.variant,
                        seed: sel.seed,
                        value: k,
                    },
                    steps,
                    estimate_s: select_estimate(cfg, sel, &rc, size, steps),
                });
            }
        }
        for r in &cfg.students.runs {
            let mut seeds = r.seeds.clone();
            seeds.sort_unstable();
            for seed in seeds {
                let rc = cfg.run_config(Some((size, r.variant)), seed, holdout)?;
                let steps = steps_of(&rc, train_n);
                // The cell that trains what the chosen candidate trained (the
                // selection's own variant and seed, taking its value) copies
                // that run: only its evaluation costs time.
                let twin = cfg.students.select.iter().any(|sel| {
                    sel.variant == r.variant
                        && sel.seed == seed
                        && sel.apply_to.contains(&r.variant)
                });
                let training = if twin {
                    train_estimate(cfg, &rc, size, steps) - train_estimate(cfg, &rc, size, 0)
                } else {
                    0.0
                };
                cells.push(Cell {
                    id: format!("{numbered:02}-{size}-{}-s{seed}", r.variant),
                    kind: CellKind::Student {
                        size,
                        variant: r.variant,
                        seed,
                    },
                    steps,
                    estimate_s: run_estimate(cfg, &rc, size, steps) - training,
                });
                numbered += 1;
            }
        }
    }
    Ok(cells)
}

/// `h:mm:ss`.
pub fn hms(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// The dry-run listing: one line per cell and the total, marked as estimates.
pub fn describe(cfg: &ExperimentConfig, cells: &[Cell]) -> String {
    let (train_n, val_n) = nominal_samples(cfg);
    let routes = super::data::routes_of(cfg, &cfg.routes).len();
    let val_routes = cfg.validation_routes.as_ref().map_or(String::new(), |v| {
        format!(
            ", {} validation routes",
            super::data::routes_of(cfg, v).len()
        )
    });
    let mut s = format!(
        "experiment {}: {} cells; input {}x{}; {} training clips (~{train_n} samples), {} validation clips (~{val_n} samples), {routes} closed-loop routes{val_routes}\n",
        cfg.name,
        cells.len(),
        cfg.image.height,
        cfg.image.width,
        cfg.data.train_clips,
        cfg.data.val_clips,
    );
    for c in cells {
        let what = match c.kind {
            CellKind::Data => "record clips, fix the route set".to_string(),
            CellKind::Teacher { size } => format!("train {size} (none), evaluate"),
            CellKind::Student {
                size,
                variant,
                seed,
            } => format!("{size} {variant} seed {seed}, evaluate"),
            CellKind::Select {
                spec,
                size,
                variant,
                value,
                ..
            } => {
                let sel = cfg.students.select.get(spec);
                format!(
                    "{size} {variant} {}, validation {}",
                    sel.map_or(String::new(), |s| s.override_of(value)),
                    if sel.is_some_and(|s| s.metric.drives()) {
                        "clips + routes"
                    } else {
                        "only"
                    }
                )
            }
        };
        s.push_str(&format!(
            "  {:<40} {:<56} {:>5} steps  ~{}\n",
            c.id,
            what,
            c.steps,
            hms(c.estimate_s)
        ));
    }
    let total: f64 = cells.iter().map(|c| c.estimate_s).sum();
    s.push_str(&format!(
        "estimated total ~{} (an ESTIMATE from [cost]: {})\n",
        hms(total),
        cfg.cost.source
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holdout_takes_exactly_the_validation_clips() {
        for n_train in 1..60 {
            for n_val in 1..20 {
                let h = holdout_for(n_train, n_val);
                let n = n_train + n_val;
                // bkd_distill::train::split_clips's count
                let got = ((h * n as f64).ceil() as usize).clamp(1, n - 1);
                assert_eq!(got, n_val, "{n_train} + {n_val}");
            }
        }
    }

    fn cpu_small() -> ExperimentConfig {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../configs/experiments/cpu-small.toml");
        ExperimentConfig::load(&path).unwrap()
    }

    /// A run that stops one step short of an epoch's end has not validated
    /// there: one more step costs that step plus one validation pass.
    #[test]
    fn validation_passes_count_complete_epochs() {
        let cfg = cpu_small();
        let rc = cfg
            .run_config(
                None,
                cfg.teacher.seed,
                holdout_for(cfg.data.train_clips, cfg.data.val_clips),
            )
            .unwrap();
        let (train_n, val_n) = nominal_samples(&cfg);
        let per_epoch = (train_n / rc.loader.batch_size) as u64;
        let c = &cfg.cost;
        let px = scale(cfg.image, c.ref_image);
        let batch = rc.loader.batch_size as f64 / c.ref_batch as f64;
        let t = cfg.teacher.preset;
        let step = c.step_s[t.name()] * px * batch;
        let pass = val_n as f64 * c.frame_s[t.name()] * px;
        let short = run_estimate(&cfg, &rc, t, per_epoch - 1);
        let full = run_estimate(&cfg, &rc, t, per_epoch);
        let next = run_estimate(&cfg, &rc, t, per_epoch + 1);
        assert!(
            (full - short - (step + pass)).abs() < 1e-6,
            "{short} {full}"
        );
        assert!((next - full - step).abs() < 1e-6, "{full} {next}");
        // one step: no validation during training, the evaluation's pass only
        let routes = super::super::data::routes_of(&cfg, &cfg.routes).len();
        let closed = routes as f64 * c.frames_per_route * c.frame_s[t.name()]
            / cfg.closed_loop.workers as f64;
        let one = run_estimate(&cfg, &rc, t, 1);
        assert!((one - (step + pass + closed)).abs() < 1e-6, "{one}");
    }

    /// `[cost] clip_frames` caps the frames a clip is expected to hold;
    /// above `[data] frames` it changes nothing.
    #[test]
    fn clip_frames_cap_the_nominal_samples() {
        let mut cfg = cpu_small();
        cfg.cost.clip_frames = None;
        let per = cfg.data.frames - (FRAMES_PER_SAMPLE - 1);
        assert_eq!(nominal_samples(&cfg).0, cfg.data.train_clips * per);
        cfg.cost.clip_frames = Some(273.0);
        let (train, val) = nominal_samples(&cfg);
        assert_eq!(
            train,
            cfg.data.train_clips * (273 - (FRAMES_PER_SAMPLE - 1))
        );
        assert_eq!(val, cfg.data.val_clips * (273 - (FRAMES_PER_SAMPLE - 1)));
        let data = plan(&cfg).unwrap()[0].estimate_s;
        let clips = (cfg.data.train_clips + cfg.data.val_clips) as f64;
        assert!((data - clips * 273.0 * cfg.cost.record_frame_s).abs() < 1e-9);
        cfg.cost.clip_frames = Some(1e6);
        assert_eq!(nominal_samples(&cfg).0, cfg.data.train_clips * per);
    }

    #[test]
    fn hms_formats() {
        assert_eq!(hms(3725.4), "1:02:05");
        assert_eq!(hms(59.6), "0:01:00");
    }
}
