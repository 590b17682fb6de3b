//! Issue 35's validation study (`configs/experiments/cpu-small-kd-val.toml`
//! and `cpu-small-kd-val-new.toml`): the two configs plan the same cells on
//! cpu-small-eyes's data, teacher and validation routes only (so that its
//! cells are reused), and their run configs differ in the readings alone
//! (literal against new).

use bkd_buckets::loss::ZDistance;
use bkd_distill::objective::Variant;
use bkd_distill::readings::{AttentionTraining, M1Reading, M2Reading};
use bkd_experiment::{self as experiment, ExperimentConfig};
use bkd_tcp::Preset;
use std::path::PathBuf;

fn config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../configs/experiments")
        .join(format!("{name}.toml"))
}

#[test]
fn the_kd_validation_study_compares_the_readings_only() -> anyhow::Result<()> {
    let literal = ExperimentConfig::load(&config("cpu-small-kd-val"))?;
    let new = ExperimentConfig::load(&config("cpu-small-kd-val-new"))?;
    let small = ExperimentConfig::load(&config("cpu-small"))?;
    let eyes = ExperimentConfig::load(&config("cpu-small-eyes"))?;
    for c in [&literal, &new] {
        // data, teacher, 3 plain + 3 plankd + 3 bucketkd
        assert_eq!(experiment::cells(c)?.len(), 11, "{}", c.name);
        assert_eq!((c.routes.seed, c.routes.per_type), (2_000_003, 3));
        assert_ne!(c.routes.seed, small.routes.seed, "never the test routes");
        assert!(c.students.select.is_empty());
        assert_eq!(c.data, eyes.data);
        assert_eq!(c.teacher, eyes.teacher);
        assert_eq!(c.routes, eyes.routes);
    }
    let plan = |c: &ExperimentConfig| -> Vec<(Variant, Vec<u64>)> {
        c.students
            .runs
            .iter()
            .map(|r| (r.variant, r.seeds.clone()))
            .collect()
    };
    assert_eq!(plan(&literal), plan(&new));
    let (p, h) = (Preset::Tcp5m, 0.0);
    // the plain students are cpu-small-eyes's runs, so its cells are reused
    for c in [&literal, &new] {
        assert_eq!(
            c.run_config(Some((p, Variant::None)), 1, h)?,
            eyes.run_config(Some((p, Variant::None)), 1, h)?
        );
    }
    for v in [Variant::Plankd, Variant::Bucketkd] {
        let a = literal.run_config(Some((p, v)), 1, h)?;
        let b = new.run_config(Some((p, v)), 1, h)?;
        assert_eq!(a.kd.m1, M1Reading::default(), "{v}");
        assert_eq!(a.kd.m2, M2Reading::default(), "{v}");
        assert_eq!(a.kd.weights.alpha_floor, 0.0);
        assert_eq!(
            b.kd.m1,
            M1Reading {
                l_z_distance: ZDistance::RelativeL1,
                ..M1Reading::plankd()
            }
        );
        assert_eq!(
            b.kd.m2.attention_trained_by,
            AttentionTraining::RankAndEntropy
        );
        assert_eq!(b.kd.weights.alpha_floor, 1.0);
        // Everything else is the same run.
        let mut b2 = b.clone();
        b2.kd.m1 = a.kd.m1;
        b2.kd.m2 = a.kd.m2;
        b2.kd.weights.alpha_floor = a.kd.weights.alpha_floor;
        assert_eq!(a, b2, "{v}: only the readings may differ");
        assert_eq!(a.kd.weights.alpha_e, 0.5);
    }
    Ok(())
}
