//! The shipped run configs (`configs/train`, `configs/distill` with every
//! variant by `--set`, `configs/main`, which are the main experiment's
//! runs) parse with unknown keys rejected, validate, and describe
//! what their names say: the preset's architecture, the variant, the
//! reference optimiser and schedule.

use bkd_distill::config::RunConfig;
use bkd_distill::objective::Variant;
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
    let students = [Preset::Tcp16m, Preset::Tcp10m, Preset::Tcp5m];
    for p in students {
        let name = format!("configs/distill/{}.toml", p.name());
        // bucketkd by default, every other distillation variant by --set;
        // the training settings are the plain config's (its base)
        let plain = load(&format!("configs/train/{}.toml", p.name()));
        for v in Variant::ALL.into_iter().filter(|v| *v != Variant::None) {
            let c = RunConfig::load(&root().join(&name), &[format!("variant={}", v.name())])
                .unwrap_or_else(|e| panic!("{name} --set variant={v}: {e}"));
            assert_eq!(c.variant, v, "{name}");
            assert_eq!(c.model, p.config(), "{name}");
            assert_eq!(c.teacher, Some(Preset::Tcp26m.config()), "{name}");
            assert_eq!(
                (&c.budget, &c.loader),
                (&plain.budget, &plain.loader),
                "{name}"
            );
            reference_optimiser(&c, &name);
        }
        assert_eq!(load(&name).variant, Variant::Bucketkd, "{name}");
        // plain training is the base config, not this one with a teacher
        let e = RunConfig::load(&root().join(&name), &["variant=none".into()]).unwrap_err();
        assert!(e.to_string().contains("without a teacher"), "{e}");
    }
    let files = std::fs::read_dir(root().join("configs/distill"))
        .unwrap()
        .count();
    assert_eq!(
        files,
        students.len(),
        "a config in configs/distill is not checked here"
    );
}

#[test]
fn a_preset_name_takes_the_input_size_of_the_data() {
    let c = RunConfig::from_toml_str(
        "model = \"tcp-5.4m\"\n[data.image]\nheight = 64\nwidth = 224\n",
        "x.toml",
        &["model.dropout=0.0".into()],
    )
    .unwrap();
    let mut want = Preset::Tcp5m.config().with_input(64, 224);
    want.dropout = 0.0;
    assert_eq!(c.model, want);
    let e = RunConfig::from_toml_str("model = \"tcp-1m\"\n", "x.toml", &[]).unwrap_err();
    assert!(e.to_string().contains("tcp-1m"), "{e}");
    let e = RunConfig::from_toml_str("base = \"a.toml\"\nmodel = \"tcp-5.4m\"\n", "x.toml", &[])
        .unwrap_err();
    assert!(e.to_string().contains("base"), "{e}");
}

/// configs/main/*.toml are the run configs the main job
/// (configs/experiments/main.toml) trains: the same teacher, and the same
/// students with `bucketkd` and with `none`, up to the validation split,
/// which the runner sets from its own validation clips.
#[test]
fn main_job_configs_are_the_main_experiments_runs() {
    let t = load("configs/main/teacher.toml");
    assert_eq!(t.model, Preset::Tcp26m.config().with_input(64, 224));
    let s = load("configs/main/student.toml");
    assert_eq!(s.variant, Variant::Bucketkd);
    assert_eq!(s.model, Preset::Tcp5m.config().with_input(64, 224));
    assert_eq!(s.teacher.as_ref(), Some(&t.model));

    let main =
        bkd_experiment::ExperimentConfig::load(&root().join("configs/experiments/main.toml"))
            .unwrap();
    let h = 0.5;
    let at = |rel: &str, set: &[&str]| {
        let mut set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        set.push(format!("validation.holdout={h}"));
        RunConfig::load(&root().join(rel), &set).unwrap_or_else(|e| panic!("{rel}: {e}"))
    };
    assert_eq!(
        main.run_config(None, 0, h).unwrap(),
        at("configs/main/teacher.toml", &[])
    );
    assert_eq!(
        main.run_config(Some((Preset::Tcp5m, Variant::Bucketkd)), 0, h)
            .unwrap(),
        at("configs/main/student.toml", &[])
    );
    assert_eq!(
        main.run_config(Some((Preset::Tcp5m, Variant::None)), 0, h)
            .unwrap(),
        at("configs/main/student-none.toml", &[])
    );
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
