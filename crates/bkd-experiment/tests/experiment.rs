//! The experiment runner end to end on `configs/experiments/smoke.toml`
//! (3 clips, 32×96, tiny architectures, 2 steps per run, 1 route, none +
//! bucketkd × 1 seed):
//! every cell runs and writes its done marker, results.md and the plot are
//! written, an existing out folder and a changed config are refused,
//! `--resume` after deleting one cell's marker reruns only that cell, and a
//! training run killed half-way resumes from its checkpoint to the same
//! weights, and an allowed config change redoes only the cells it touches.
//! Also: a selection by the driving score on validation routes, and
//! the paper config parses and plans its 47 cells.

use std::path::PathBuf;

use bkd_experiment::{
    self as experiment, DONE, ExperimentConfig, ExperimentError, Options, plan::CellKind,
};

type R = Result<(), Box<dyn std::error::Error>>;

fn config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs/experiments")
        .join(format!("{name}.toml"))
}

/// Runs the experiment and returns its report with the log lines.
fn run_logged(
    cfg: &ExperimentConfig,
    opts: &Options,
) -> Result<(experiment::RunReport, Vec<String>), ExperimentError> {
    let mut lines = Vec::new();
    let report = experiment::run(cfg, opts, &mut |s| lines.push(s.to_string()))?;
    Ok((report, lines))
}

fn opts(out: PathBuf, resume: bool) -> Options {
    Options {
        out,
        resume,
        allow_config_change: false,
        device: tch::Device::Cpu,
        progress: false,
    }
}

#[test]
fn smoke_runs_end_to_end_and_resumes_one_cell() -> R {
    // Tiny models: one intra-op thread is faster than two contended ones.
    tch::set_num_threads(1);
    let cfg = ExperimentConfig::load(&config("smoke"))?;
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let ids: Vec<String> = experiment::cells(&cfg)?.into_iter().map(|c| c.id).collect();
    assert_eq!(ids.len(), 4, "data, teacher, none, bucketkd: {ids:?}");

    let first = experiment::run(&cfg, &opts(out.clone(), false), &mut |s| eprintln!("{s}"))?;
    assert_eq!(first.executed, ids);
    assert!(first.reused.is_empty());
    for id in &ids {
        let rec = experiment::read_record(&out, id).ok_or(format!("{id}: no done marker"))?;
        assert_eq!(&rec.id, id);
        match rec.kind {
            CellKind::Data => {
                let d = rec.data.as_ref().ok_or("data cell without data")?;
                assert_eq!(
                    (d.train_clips.len(), d.val_clips.len(), d.routes.len()),
                    (2, 1, 1)
                );
                assert!(d.val_clips.iter().all(|c| c.contains("/val/")));
            }
            _ => {
                let m = rec.metrics.as_ref().ok_or(format!("{id}: no metrics"))?;
                assert_eq!(rec.steps, 2);
                assert_eq!(m.routes.len(), 1);
                assert!((0.0..=100.0).contains(&m.driving_score));
                assert!(m.open_loop_samples > 0 && m.open_loop_l2.is_some_and(f64::is_finite));
                let h = m
                    .open_loop_l2_horizons
                    .as_ref()
                    .ok_or("no per-horizon L2")?;
                assert_eq!(h.len(), 4);
                let mean = h.iter().sum::<f64>() / 4.0;
                assert!(
                    (mean - m.open_loop_l2.unwrap_or(f64::NAN)).abs() < 1e-9,
                    "{h:?}"
                );
                assert!(m.parameters > 1000);
                let run = out.join(rec.run.as_deref().ok_or("no run")?);
                assert!(run.join("model.safetensors").is_file());
                assert!(
                    out.join(rec.eval.as_deref().ok_or("no eval")?)
                        .join("eval.json")
                        .is_file()
                );
            }
        }
    }
    let md = std::fs::read_to_string(&first.results)?;
    for want in [
        "## Main table",
        "tcp-26.6m (teacher)",
        "tcp-5.4m none",
        "tcp-5.4m bucketkd",
        "bucketkd − none",
        "## Open loop per horizon",
        "| wp 4 (2.0 s) |",
        "## DS per scenario type",
    ] {
        assert!(md.contains(want), "results.md lacks {want:?}:\n{md}");
    }
    assert!(out.join(experiment::results::PLOT).is_file());

    // An existing out folder without --resume, and a changed config, are refused.
    let again = experiment::run(&cfg, &opts(out.clone(), false), &mut |_| {});
    assert!(
        matches!(again, Err(ExperimentError::Refused(_))),
        "{again:?}"
    );
    let mut changed = cfg.clone();
    changed.routes.seed += 1;
    changed.cost.frames_per_route *= 2.0;
    let refused = experiment::run(&changed, &opts(out.clone(), true), &mut |_| {});
    match refused {
        // [cost] changed too, but only the dry run reads it: not named
        Err(ExperimentError::Refused(m)) => {
            assert!(m.contains("routes") && !m.contains("cost"), "{m}")
        }
        other => panic!("a changed config was not refused: {other:?}"),
    }

    // A config that differs only in [cost] (refitted estimate constants)
    // resumes without --allow-config-change: nothing runs again, and the
    // folder records the new constants.
    let mut refit = cfg.clone();
    refit.cost.frames_per_route *= 2.0;
    refit.cost.source = "refitted".into();
    let same = experiment::run(&refit, &opts(out.clone(), true), &mut |_| {})?;
    assert!(same.executed.is_empty(), "{:?}", same.executed);
    assert_eq!(same.reused, ids);
    let recorded = ExperimentConfig::load(&out.join(experiment::EXPERIMENT_TOML))?;
    assert_eq!(recorded.cost, refit.cost);
    assert_ne!(recorded.cost, cfg.cost);

    // Resume after losing one cell's marker: only that cell runs again.
    let victim = ids[3].clone();
    std::fs::remove_file(out.join("cells").join(&victim).join(DONE))?;
    // --report before resuming: the tables from the cells done so far, the
    // missing cell listed, nothing run.
    let partial = experiment::report(&cfg, &out)?;
    assert_eq!(partial.current, ids[..3].to_vec());
    assert_eq!(partial.missing, vec![victim.clone()]);
    let md = std::fs::read_to_string(&partial.results)?;
    assert!(md.contains("## Not done") && md.contains(&victim), "{md}");
    assert!(!md.contains("tcp-5.4m bucketkd |"), "{md}");
    assert!(experiment::read_record(&out, &victim).is_none());
    let second = experiment::run(&cfg, &opts(out.clone(), true), &mut |_| {})?;
    assert_eq!(second.executed, vec![victim.clone()]);
    assert_eq!(second.reused, ids[..3].to_vec());
    assert!(experiment::read_record(&out, &victim).is_some());

    // A training run killed after step 1 (its step-2 checkpoint, final
    // weights and summary gone, no done marker): resume continues it through
    // train::resume and ends with the same weights as the uninterrupted run.
    let half = ids[2].clone();
    let run = out.join("runs").join(&half);
    let before = std::fs::read(run.join("model.safetensors"))?;
    let first = experiment::read_record(&out, &half).ok_or("no marker")?;
    assert_eq!(first.invocations, 1);
    std::fs::remove_dir_all(run.join("checkpoints/step-000000002"))?;
    std::fs::remove_file(run.join("model.safetensors"))?;
    std::fs::remove_file(run.join("summary.json"))?;
    std::fs::remove_file(out.join("cells").join(&half).join(DONE))?;
    let (third, lines) = run_logged(&cfg, &opts(out.clone(), true))?;
    assert_eq!(third.executed, vec![half.clone()]);
    assert!(
        lines.iter().any(|l| l.contains("resuming")),
        "not resumed from the checkpoint: {lines:?}"
    );
    assert_eq!(std::fs::read(run.join("model.safetensors"))?, before);
    // Its time is the two invocations' (clock.rs: spent.json carried over).
    let resumed = experiment::read_record(&out, &half).ok_or("no marker")?;
    assert_eq!(resumed.invocations, 2);
    assert!(
        resumed.seconds > first.seconds,
        "{} after {}",
        resumed.seconds,
        first.seconds
    );

    // A changed student learning rate, allowed: only the students are redone.
    let mut lr = cfg.clone();
    let optim = toml::Table::from_iter([("lr".to_string(), toml::Value::Float(5e-4))]);
    lr.students
        .train
        .insert("optim".into(), toml::Value::Table(optim));
    let allowed = Options {
        allow_config_change: true,
        ..opts(out.clone(), true)
    };
    let fourth = experiment::run(&lr, &allowed, &mut |_| {})?;
    assert_eq!(fourth.executed, ids[2..].to_vec());
    assert_eq!(fourth.reused, ids[..2].to_vec());

    // A wider route set, allowed: every cell is redone, but no model is
    // retrained and the route already driven is reused; only the new one
    // is driven.
    let mut wide = lr.clone();
    wide.routes.limit = Some(2);
    let weights = |id: &str| std::fs::read(out.join("runs").join(id).join("model.safetensors"));
    let before: Vec<Vec<u8>> = ids[1..]
        .iter()
        .map(|id| weights(id))
        .collect::<Result<_, _>>()?;
    let (fifth, lines) = run_logged(&wide, &allowed)?;
    assert_eq!(fifth.executed, ids);
    assert_no_training_and_routes_resumed(&lines, &ids[1..]);
    for (id, b) in ids[1..].iter().zip(&before) {
        assert_eq!(&weights(id)?, b, "{id}: weights changed");
        let m = experiment::read_record(&out, id)
            .and_then(|r| r.metrics)
            .ok_or("no metrics")?;
        assert_eq!(m.routes.len(), 2, "{id}");
    }

    Ok(())
}

/// `[[students.select]]` on the smoke experiment: alpha_e 0.5 or 2.0 (neither
/// the default), chosen by bucketkd's validation ADE and set in bucketkd's
/// cell only; the candidates are never driven; a resume reuses every cell;
/// the student cell that takes the chosen value copies that candidate's
/// finished run instead of training it again; and when the candidates'
/// scores change (a marker rewritten, allowed), the choice follows and only
/// the cell that takes it is redone.
#[test]
fn a_selection_is_made_on_the_validation_clips_and_applied() -> R {
    tch::set_num_threads(1);
    let text = std::fs::read_to_string(config("smoke"))?;
    let text = format!(
        "{text}\n[[students.select]]\nkey = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]\n"
    );
    let cfg = ExperimentConfig::from_toml_str(&text, "smoke+select")?;
    let ids: Vec<String> = experiment::cells(&cfg)?.into_iter().map(|c| c.id).collect();
    assert_eq!(
        ids[2..4],
        [
            "sel-tcp-5.4m-bucketkd-s0-alpha_e-0.5".to_string(),
            "sel-tcp-5.4m-bucketkd-s0-alpha_e-2.0".to_string()
        ]
    );
    assert_eq!(ids.len(), 6, "{ids:?}");
    // the candidates do not renumber the student cells
    assert_eq!(ids[4..], ["02-tcp-5.4m-none-s0", "03-tcp-5.4m-bucketkd-s0"]);
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let (first, lines) = run_logged(&cfg, &opts(out.clone(), false))?;
    assert_eq!(first.executed, ids);
    let weights = |id: &str| std::fs::read(out.join("runs").join(id).join("model.safetensors"));
    // the student cell that takes the chosen value trains what its
    // candidate trained: the candidate's finished run is copied
    let copied = |lines: &[String], id: &str| {
        lines.iter().any(|l| {
            l.starts_with(&format!("[{id}] training:")) && l.contains("copied, not retrained")
        })
    };
    let alpha_e = |id: &str| -> Result<f64, Box<dyn std::error::Error>> {
        let t: toml::Table = toml::from_str(&std::fs::read_to_string(
            out.join("runs").join(id).join("config.toml"),
        )?)?;
        t["kd"]["weights"]["alpha_e"]
            .as_float()
            .ok_or_else(|| format!("{id}: no alpha_e").into())
    };
    let mut scores = Vec::new();
    for (k, id) in ids[2..4].iter().enumerate() {
        let rec = experiment::read_record(&out, id).ok_or("no marker")?;
        let x = rec.selection.as_ref().ok_or("no selection record")?;
        assert_eq!((x.index, x.samples > 0), (k, true));
        assert!(rec.metrics.is_none(), "a candidate has closed-loop metrics");
        assert!(
            !out.join("cells").join(id).join("eval/closed_loop").exists(),
            "{id} was driven on the routes"
        );
        assert_eq!(alpha_e(id)?, [0.5, 2.0][k]);
        scores.push(x.score.ok_or("no finite score")?);
    }
    let best = if scores[1] < scores[0] { 1 } else { 0 };
    assert_eq!(
        alpha_e(&ids[5])?,
        [0.5, 2.0][best],
        "bucketkd got another value"
    );
    assert!(copied(&lines, &ids[5]), "{lines:?}");
    assert_eq!(weights(&ids[5])?, weights(&ids[2 + best])?);
    assert!(!copied(&lines, &ids[4]), "none has no twin");
    assert_eq!(alpha_e(&ids[4])?, 0.005, "none is not in apply_to");
    let md = std::fs::read_to_string(&first.results)?;
    assert!(md.contains("## Chosen on the validation clips"), "{md}");
    assert_eq!(md.matches("**yes**").count(), 1, "{md}");

    let second = experiment::run(&cfg, &opts(out.clone(), true), &mut |_| {})?;
    assert!(second.executed.is_empty(), "{:?}", second.executed);

    // The other candidate now scores lower: the choice follows it, only
    // bucketkd's cell is redone (with --allow-config-change), the rest reused.
    let loser = &ids[2 + (1 - best)];
    let mut rec = experiment::read_record(&out, loser).ok_or("no marker")?;
    if let Some(x) = rec.selection.as_mut() {
        x.score = Some(scores[best] - 1.0);
    }
    std::fs::write(
        out.join("cells").join(loser).join(DONE),
        serde_json::to_vec_pretty(&rec)?,
    )?;
    let refused = experiment::run(&cfg, &opts(out.clone(), true), &mut |_| {});
    assert!(
        matches!(refused, Err(ExperimentError::Refused(_))),
        "{refused:?}"
    );
    let allowed = Options {
        allow_config_change: true,
        ..opts(out.clone(), true)
    };
    let (third, lines) = run_logged(&cfg, &allowed)?;
    assert_eq!(third.executed, vec![ids[5].clone()]);
    assert_eq!(alpha_e(&ids[5])?, [0.5, 2.0][1 - best]);
    assert!(copied(&lines, &ids[5]), "{lines:?}");
    assert_eq!(weights(&ids[5])?, weights(&ids[2 + 1 - best])?);
    Ok(())
}

/// `metric = "val_ds"` on the smoke experiment: each candidate is driven on
/// the `[validation_routes]` (their seeds, never the test routes'), the
/// highest validation-route DS is chosen and set in bucketkd's cell, the
/// table reports the driving numbers, a resume reuses every cell, and a
/// config that changes only the validation routes redoes the candidates'
/// evaluations (not their training) and nothing whose choice stays.
#[test]
fn a_val_ds_selection_drives_the_validation_routes_only() -> R {
    tch::set_num_threads(1);
    let text = std::fs::read_to_string(config("smoke"))?;
    let with = |seed: u64| {
        format!(
            "{text}\n[validation_routes]\nseed = {seed}\nper_type = 1\nlimit = 1\n[[students.select]]\nkey = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]\nmetric = \"val_ds\"\n"
        )
    };
    let cfg = ExperimentConfig::from_toml_str(&with(2_000_003), "smoke+val_ds")?;
    let ids: Vec<String> = experiment::cells(&cfg)?.into_iter().map(|c| c.id).collect();
    assert_eq!(ids.len(), 6, "{ids:?}");
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let (first, lines) = run_logged(&cfg, &opts(out.clone(), false))?;
    assert_eq!(first.executed, ids);
    for id in &ids[2..4] {
        let driving = format!(
            "[{id}] evaluating on the validation clips and 1 validation routes (seed 2000003)"
        );
        assert!(lines.iter().any(|l| l.starts_with(&driving)), "{lines:?}");
    }
    assert!(
        lines
            .iter()
            .any(|l| l.contains("chosen on the validation clips and routes, by DS")),
        "{lines:?}"
    );
    let seeds_of = |id: &str| -> Result<Vec<u64>, Box<dyn std::error::Error>> {
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(
            out.join("cells")
                .join(id)
                .join("eval/closed_loop/results.json"),
        )?)?;
        Ok(v["routes"]
            .as_array()
            .ok_or("no routes")?
            .iter()
            .filter_map(|r| r["seed"].as_u64())
            .collect())
    };
    let val_seeds: Vec<u64> =
        experiment::data::routes(1, 2_000_003, Some(1), bkd_sim::visuals::VisualsMode::Plain)
            .iter()
            .map(|r| r.seed)
            .collect();
    let test_seeds = seeds_of(&ids[4])?;
    assert_eq!(test_seeds.len(), 1);
    assert_ne!(val_seeds, test_seeds);
    let mut scores = Vec::new();
    for (k, id) in ids[2..4].iter().enumerate() {
        let rec = experiment::read_record(&out, id).ok_or("no marker")?;
        assert!(rec.metrics.is_none(), "a candidate has test-route metrics");
        let x = rec.selection.as_ref().ok_or("no selection record")?;
        assert_eq!((x.index, x.routes, x.samples > 0), (k, 1, true));
        assert_eq!(x.score, x.ds, "the score is the validation-route DS");
        assert!(x.ade.is_some() && x.rc.is_some(), "{x:?}");
        assert_eq!(seeds_of(id)?, val_seeds, "{id} drove other routes");
        scores.push(x.score.ok_or("no finite DS")?);
    }
    let best = if scores[1] > scores[0] { 1 } else { 0 };
    let t: toml::Table = toml::from_str(&std::fs::read_to_string(
        out.join("runs").join(&ids[5]).join("config.toml"),
    )?)?;
    assert_eq!(
        t["kd"]["weights"]["alpha_e"].as_float(),
        Some([0.5, 2.0][best])
    );
    let md = std::fs::read_to_string(&first.results)?;
    assert!(
        md.contains("## Chosen on the validation clips and routes"),
        "{md}"
    );
    assert!(md.contains("validation-route DS"), "{md}");
    assert!(
        md.contains("chosen on the validation clips and on 1 validation routes (seed 2000003"),
        "{md}"
    );
    assert_eq!(md.matches("**yes**").count(), 1, "{md}");

    let second = experiment::run(&cfg, &opts(out.clone(), true), &mut |_| {})?;
    assert!(second.executed.is_empty(), "{:?}", second.executed);

    // Other validation routes: the candidates are driven again from their
    // finished training; a cell is redone only if the choice moved.
    let moved = ExperimentConfig::from_toml_str(&with(3_000_017), "smoke+val_ds")?;
    let allowed = Options {
        allow_config_change: true,
        ..opts(out.clone(), true)
    };
    let (third, lines) = run_logged(&moved, &allowed)?;
    assert_eq!(third.executed[..2], ids[2..4], "{:?}", third.executed);
    for id in &ids[2..4] {
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with(&format!("[{id}] training: finished run reused"))),
            "{id} retrained: {lines:?}"
        );
    }
    let new_seeds: Vec<u64> =
        experiment::data::routes(1, 3_000_017, Some(1), bkd_sim::visuals::VisualsMode::Plain)
            .iter()
            .map(|r| r.seed)
            .collect();
    assert_eq!(seeds_of(&ids[2])?, new_seeds);
    assert!(
        !third.executed.contains(&ids[4]),
        "none does not depend on it"
    );
    Ok(())
}

/// Every model cell of `ids` reused its finished training run, resumed its
/// first route and drove only the last one.
fn assert_no_training_and_routes_resumed(lines: &[String], ids: &[String]) {
    for id in ids {
        let mine: Vec<&String> = lines
            .iter()
            .filter(|l| l.starts_with(&format!("[{id}]")))
            .collect();
        assert!(
            mine.iter().any(|l| l.contains("finished run reused"))
                && !mine.iter().any(|l| l.contains("training ->")),
            "{id} was retrained: {mine:?}"
        );
        let routes: Vec<&&String> = mine.iter().filter(|l| l.contains(" route ")).collect();
        assert!(
            routes.len() >= 2
                && routes[0].contains("[resumed]")
                && !routes[routes.len() - 1].contains("[resumed]"),
            "{id}: {routes:?}"
        );
    }
}

#[test]
fn paper_config_plans_every_cell() -> R {
    let cfg = ExperimentConfig::load(&config("paper"))?;
    let cells = experiment::cells(&cfg)?;
    // data + teacher + 3 sizes × 5 variants × 3 seeds
    assert_eq!(cells.len(), 2 + 3 * 5 * 3);
    let mut ids: Vec<&str> = cells.iter().map(|c| c.id.as_str()).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), cells.len(), "cell ids are unique");
    assert!(cells.iter().all(|c| c.estimate_s > 0.0));
    let text = experiment::plan::describe(&cfg, &cells);
    assert!(text.contains("ESTIMATE"));
    // cpu-small: data, teacher, 6 alpha_e candidates, 3 × 3 seeds and the
    // two ablations; cpu-small-data: data, teacher, 3 plain, 2 distilled;
    // cpu-small-routes: data, teacher, 3 plain (on 54 routes)
    for (name, want) in [
        ("cpu-small", 19),
        ("cpu-small-data", 7),
        ("cpu-small-routes", 5),
        ("cpu-small-valroutes", 19),
        ("cpu-small-clips108", 5),
        ("cpu-small-eyes", 5),
    ] {
        let c = ExperimentConfig::load(&config(name))?;
        assert_eq!(experiment::cells(&c)?.len(), want, "{name}");
    }
    // cpu-small-clips108 is cpu-small with 108 training clips, driven on
    // cpu-small's validation routes only (never its test routes)
    let c108 = ExperimentConfig::load(&config("cpu-small-clips108"))?;
    let small = ExperimentConfig::load(&config("cpu-small"))?;
    assert_eq!(c108.data.train_clips, 108);
    let mut d = c108.data.clone();
    d.train_clips = small.data.train_clips;
    assert_eq!(d, small.data, "only the training clips differ");
    assert_eq!((c108.routes.seed, c108.routes.per_type), (2_000_003, 4));
    assert_ne!(c108.routes.seed, small.routes.seed);
    assert_eq!(c108.teacher, small.teacher);
    // cpu-small-eyes: teacher and plain students on validation routes only
    let eyes = ExperimentConfig::load(&config("cpu-small-eyes"))?;
    assert_eq!((eyes.routes.seed, eyes.routes.per_type), (2_000_003, 3));
    assert_ne!(eyes.routes.seed, small.routes.seed);
    assert_eq!(eyes.teacher, small.teacher);
    let routes = ExperimentConfig::load(&config("cpu-small-routes"))?;
    assert_eq!(
        routes.routes.per_type, 6,
        "cpu-small-routes drives 54 routes"
    );
    // cpu-small-valroutes is cpu-small (its base) with alpha_e chosen by
    // the driving score on 18 validation routes
    let base = ExperimentConfig::load(&config("cpu-small"))?;
    let v = ExperimentConfig::load(&config("cpu-small-valroutes"))?;
    assert_eq!(
        (&v.data, &v.routes, &v.teacher),
        (&base.data, &base.routes, &base.teacher)
    );
    assert_eq!(v.students.runs, base.students.runs);
    assert_eq!(v.validation_routes.as_ref().map(|r| r.per_type), Some(2));
    assert!(
        v.students
            .select
            .iter()
            .all(|s| s.metric == experiment::SelectMetric::ValDs)
    );
    assert_eq!(v.students.select.len(), base.students.select.len());
    let text = experiment::plan::describe(&v, &experiment::cells(&v)?);
    let types = bkd_sim::scenario::ScenarioKind::ALL.len();
    assert!(
        text.contains(&format!(
            "{} closed-loop routes, {} validation routes",
            base.routes.per_type * types,
            2 * types
        )),
        "{text}"
    );
    assert!(text.contains("validation clips + routes"), "{text}");
    let c = ExperimentConfig::load(&config("gpu-short"))?;
    let n = experiment::cells(&c)?.len();
    assert!(n >= 7, "gpu-short: {n} cells");
    Ok(())
}

#[test]
fn bad_configs_name_the_field() -> R {
    let text = std::fs::read_to_string(config("smoke"))?;
    let cases = [
        ("val_seed = 12", "val_seed = 11", "data.val_seed"),
        (
            "[train.validation]",
            "[train.validation]\nholdout = 0.3",
            "validation.holdout",
        ),
        ("[train.optim]", "[train.optim]\nlrr = 1.0", "lrr"),
        ("limit = 1", "limit = 10", "routes.limit"),
    ];
    for (from, to, field) in cases {
        let bad = text.replacen(from, to, 1);
        assert_ne!(bad, text);
        let e = ExperimentConfig::from_toml_str(&bad, "smoke.toml")
            .err()
            .ok_or(format!("accepted with {to:?}"))?;
        assert!(e.to_string().contains(field), "{field}: {e}");
    }
    Ok(())
}
