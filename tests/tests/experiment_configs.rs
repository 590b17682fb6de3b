//! Every shipped experiment config (`configs/experiments/*.toml`) loads and
//! passes the runner's checks, and `same-bytes.toml` does cpu-small-eyes's
//! work: the same recorded clips, the same plain student's run config and
//! the first 16 of the same validation routes (docs/experiments.md, "Same
//! bytes across builds").

use bkd_distill::objective::Variant;
use bkd_experiment::{self as experiment, ExperimentConfig};
use bkd_tcp::Preset;
use std::path::PathBuf;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/experiments")
}

#[test]
fn every_shipped_experiment_config_loads_and_plans() -> anyhow::Result<()> {
    let mut n = 0;
    for e in std::fs::read_dir(dir())? {
        let p = e?.path();
        if p.extension().is_some_and(|x| x == "toml") {
            let c =
                ExperimentConfig::load(&p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            assert!(!experiment::cells(&c)?.is_empty(), "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 8, "only {n} experiment configs found");
    Ok(())
}

#[test]
fn same_bytes_does_cpu_small_eyes_work() -> anyhow::Result<()> {
    let same = ExperimentConfig::load(&dir().join("same-bytes.toml"))?;
    let eyes = ExperimentConfig::load(&dir().join("cpu-small-eyes.toml"))?;
    assert_eq!(same.data, eyes.data);
    assert_eq!(same.image, eyes.image);
    assert_eq!(same.closed_loop, eyes.closed_loop);
    assert_eq!(
        (same.routes.seed, same.routes.per_type, same.routes.limit),
        (eyes.routes.seed, eyes.routes.per_type, Some(16))
    );
    let (train, val) = experiment::clip_sets(&same);
    assert_eq!((train, val), experiment::clip_sets(&eyes));
    let holdout = experiment::plan::holdout_for(same.data.train_clips, same.data.val_clips);
    let student =
        |c: &ExperimentConfig| c.run_config(Some((Preset::Tcp5m, Variant::None)), 0, holdout);
    assert_eq!(student(&same)?.to_toml()?, student(&eyes)?.to_toml()?);
    assert_eq!(
        experiment::cells(&same)?.len(),
        3,
        "data, teacher, one student"
    );
    Ok(())
}

/// cpu-small's choices were made on validation data: its test routes share
/// no scenario instance with the validation routes of the studies that
/// chose its settings (cpu-small-eyes, cpu-small-kd-val), and the route set
/// is the size its config states (8 per type, 128 routes).
#[test]
fn cpu_small_tests_on_routes_no_study_chose_on() -> anyhow::Result<()> {
    let main = ExperimentConfig::load(&dir().join("cpu-small.toml"))?;
    let test = experiment::data::routes_of(&main, &main.routes);
    assert_eq!(test.len(), 128);
    for study in [
        "cpu-small-eyes.toml",
        "cpu-small-kd-val.toml",
        "cpu-small-kd-val-new.toml",
        "cpu-small-kd-val-plankd.toml",
        "cpu-small-kd-val-plankd-new.toml",
    ] {
        let c = ExperimentConfig::load(&dir().join(study))?;
        assert_ne!(c.routes.seed, main.routes.seed, "{study}");
        let val = experiment::data::routes_of(&c, &c.routes);
        let seeds: Vec<u64> = val.iter().map(|r| r.seed).collect();
        assert!(
            experiment::data::route_seen(&test, &seeds).is_none(),
            "{study}: a validation route is also a test route"
        );
    }
    Ok(())
}

/// gpu-short runs on the world and objective cpu-small runs on: whole
/// scenario types of clips as long as cpu-small's, the literal reading of
/// the objective, and for every variant with the waypoint attention the
/// α_e that cpu-small's runner chose (2.0, one of its candidates), not the
/// paper's 0.005, at which the attention collapsed.
#[test]
fn gpu_short_takes_cpu_small_world_and_choices() -> anyhow::Result<()> {
    let gpu = ExperimentConfig::load(&dir().join("gpu-short.toml"))?;
    let cpu = ExperimentConfig::load(&dir().join("cpu-small.toml"))?;
    let types = bkd_sim::scenario::ScenarioKind::ALL.len();
    assert_eq!(
        gpu.data.train_clips % types,
        0,
        "training clips: whole types"
    );
    assert_eq!(
        gpu.data.val_clips % types,
        0,
        "validation clips: whole types"
    );
    assert_eq!(
        (gpu.data.frames, gpu.data.val_frames, gpu.data.visuals),
        (cpu.data.frames, cpu.data.val_frames, cpu.data.visuals)
    );
    assert_eq!(gpu.routes.per_type * types, 16);
    let holdout = experiment::plan::holdout_for(gpu.data.train_clips, gpu.data.val_clips);
    let literal = bkd_distill::step::KdConfig::default();
    for v in [
        Variant::Plankd,
        Variant::Bucketkd,
        Variant::BucketkdM1,
        Variant::BucketkdM2,
    ] {
        let rc = gpu.run_config(Some((Preset::Tcp5m, v)), 0, holdout)?;
        assert_eq!(rc.kd.m1, literal.m1, "{v:?}: literal M1");
        assert_eq!(rc.kd.m2, literal.m2, "{v:?}: literal M2");
        assert_eq!(rc.kd.weights.alpha_floor, 0.0, "{v:?}: no waypoint floor");
        if v != Variant::BucketkdM1 {
            assert_eq!(rc.kd.weights.alpha_e, 2.0, "{v:?}");
            for sel in cpu
                .students
                .select
                .iter()
                .filter(|s| s.apply_to.contains(&v))
            {
                assert!(sel.values.contains(&toml::Value::Float(2.0)), "{v:?}");
            }
        }
    }
    Ok(())
}
