//! Tests of the experiment config: parsing, the checks, the base chain,
//! the resolved run configs.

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
        &format!(
            "{text}\n[[students.select]]\nkey = \"kd.weights.alpha_e\"\nvalues = [0.5, 2.0]\n{base}"
        ),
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
        visuals: bkd_sim::visuals::VisualsMode::Plain,
    }
    .clip_seeds()[0];
    assert_eq!(
        super::super::data::routes(1, v, Some(1), bkd_sim::visuals::VisualsMode::Plain)[0].seed,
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

#[test]
fn the_look_is_plain_by_default_and_keys_only_a_varied_config() {
    use bkd_sim::visuals::VisualsMode;
    let plain = ExperimentConfig::from_toml_str(SMOKE, "smoke.toml").unwrap();
    assert_eq!(plain.data.visuals, VisualsMode::Plain);
    // the plain look is written nowhere: the keys of configs without the
    // setting are those of before it
    let v = serde_json::to_value(&plain.data).unwrap();
    assert!(v.get("visuals").is_none(), "{v}");
    let pinned = ExperimentConfig::from_toml_str(
        &SMOKE.replace("[data]\n", "[data]\nvisuals = \"plain\"\n"),
        "smoke.toml",
    )
    .unwrap();
    assert_eq!(
        crate::keys::data_key(&pinned),
        crate::keys::data_key(&plain)
    );
    let varied_text = SMOKE.replace("[data]\n", "[data]\nvisuals = \"varied\"\n");
    assert_ne!(varied_text, SMOKE, "smoke.toml has no [data] table");
    let varied = ExperimentConfig::from_toml_str(&varied_text, "smoke.toml").unwrap();
    assert_eq!(varied.data.visuals, VisualsMode::Varied);
    assert_ne!(
        crate::keys::data_key(&varied),
        crate::keys::data_key(&plain)
    );
    // the clips and every route of the closed loop are drawn in it
    let (train, val) = crate::clip_sets(&varied);
    assert_eq!(
        (train.visuals, val.visuals),
        (VisualsMode::Varied, VisualsMode::Varied)
    );
    let routes = crate::data::routes_of(&varied, &varied.routes);
    assert!(!routes.is_empty() && routes.iter().all(|r| r.visuals == VisualsMode::Varied));
    let bad = SMOKE.replace("[data]\n", "[data]\nvisuals = \"foggy\"\n");
    let e = ExperimentConfig::from_toml_str(&bad, "smoke.toml").unwrap_err();
    assert!(e.to_string().contains("foggy"), "{e}");
}
