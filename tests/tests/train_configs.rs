//! The shipped run configs (`configs/train`, `configs/distill`,
//! `configs/main`) parse with unknown keys rejected, validate, and describe
//! what their names say: the preset's architecture, the variant, the
//! reference optimiser and schedule.

use bkd_core::objective::Variant;
use bkd_distill::config::RunConfig;
use bkd_distill::optim::{OptimConfig, OptimKind};
use bkd_distill::schedule::ScheduleConfig;
use bkd_tcp::Preset;
use std::path::PathBuf;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn load(rel: &str) -> RunConfig {
    RunConfig::load(&root().join(rel), &[]).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn reference_optimiser(c: &RunConfig, name: &str) {
    assert_eq!(c.optim.kind, OptimKind::Adam, "{name}");
    assert_eq!(c.optim.lr, 1e-4, "{name}");
    assert_eq!(c.optim.weight_decay, 1e-7, "{name}");
    assert_eq!(c.optim, OptimConfig::default(), "{name}");
    assert_eq!(
        c.schedule,
        ScheduleConfig::Step {
            step_epochs: 30,
            gamma: 0.5
        },
        "{name}"
    );
}

#[test]
fn train_configs_match_the_presets() {
    for p in Preset::ALL {
        let name = format!("configs/train/{}.toml", p.name());
        let c = load(&name);
        assert_eq!(c.variant, Variant::None, "{name}");
        assert_eq!(c.model, p.config(), "{name}");
        assert!(c.teacher.is_none());
        reference_optimiser(&c, &name);
    }
}

#[test]
fn distill_configs_cover_every_variant_and_student() {
    let mut n = 0;
    for v in Variant::ALL {
        for p in [Preset::Tcp16m, Preset::Tcp10m, Preset::Tcp5m] {
            let name = format!("configs/distill/{}-{}.toml", v.name(), p.name());
            let c = load(&name);
            assert_eq!(c.variant, v, "{name}");
            assert_eq!(c.model, p.config(), "{name}");
            match v {
                Variant::None => assert!(c.teacher.is_none(), "{name}"),
                _ => assert_eq!(c.teacher, Some(Preset::Tcp26m.config()), "{name}"),
            }
            reference_optimiser(&c, &name);
            n += 1;
        }
    }
    let files = std::fs::read_dir(root().join("configs/distill"))
        .unwrap()
        .count();
    assert_eq!(files, n, "a config in configs/distill is not checked here");
}

#[test]
fn main_job_configs_parse() {
    let t = load("configs/main/teacher.toml");
    assert_eq!(t.model, Preset::Tcp26m.config().with_input(64, 224));
    let s = load("configs/main/student.toml");
    assert_eq!(s.variant, Variant::Bucketkd);
    assert_eq!(s.model, Preset::Tcp5m.config().with_input(64, 224));
    assert_eq!(s.teacher.as_ref(), Some(&t.model));
}

#[test]
fn unknown_keys_are_rejected() {
    let text = std::fs::read_to_string(root().join("configs/train/tcp-5.4m.toml")).unwrap();
    let bad = text.replace("[optim]", "[optim]\nlearning_rate = 1.0");
    let e = RunConfig::from_toml_str(&bad, "x.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("learning_rate"), "{e}");
    let e = RunConfig::from_toml_str(&text, "x.toml", &["model.widht=3".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("widht"), "{e}");
}
