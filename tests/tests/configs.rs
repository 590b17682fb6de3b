//! Every TOML under `configs/` parses with the library's strict serde types
//! (`deny_unknown_fields`) and equals the preset it is named after, so the
//! committed files stay true to the code. Run with `BKD_WRITE_CONFIGS=1`
//! to (re)write them from the presets.

use bkd_buckets::spec::PlanningStates;
use bkd_data::DataConfig;
use bkd_distill::objective::ObjectiveWeights;
use bkd_swd::attention::WaypointAttentionConfig;
use bkd_swd::config::SafetyKernelConfig;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

fn writing() -> bool {
    std::env::var_os("BKD_WRITE_CONFIGS").is_some()
}

/// Checks (or writes) one serde config file against its preset.
fn check<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(rel: &str, preset: T) {
    let path = configs().join(rel);
    if writing() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, toml::to_string(&preset).unwrap()).unwrap();
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (BKD_WRITE_CONFIGS=1 writes it)", path.display()));
    let got: T = toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(got, preset, "{} differs from its preset", path.display());
}

#[test]
fn planning_state_presets() {
    for (rel, preset) in [
        ("states/bucketkd.toml", PlanningStates::bucketkd()),
        ("states/plankd.toml", PlanningStates::plankd()),
    ] {
        let path = configs().join(rel);
        if writing() {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            preset.save(&path).unwrap();
        }
        let got = PlanningStates::load(&path).unwrap();
        assert_eq!(got, preset, "{} differs from its preset", path.display());
    }
}

#[test]
fn method_and_data_defaults() {
    check(
        "swd/safety-kernel-bucketkd.toml",
        SafetyKernelConfig::bucketkd(),
    );
    check(
        "swd/safety-kernel-plankd.toml",
        SafetyKernelConfig::plankd(),
    );
    check(
        "swd/waypoint-attention.toml",
        WaypointAttentionConfig::default(),
    );
    check("objective-weights.toml", ObjectiveWeights::default());
    check("data/default.toml", DataConfig::default());
}
