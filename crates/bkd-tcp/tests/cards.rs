//! `models/<preset>.toml`: each model card parses (unknown fields are
//! rejected), names its preset, holds that preset's config, and states the
//! exact parameter count of the built model.

use bkd_tcp::weights::TcpModel;
use bkd_tcp::{ModelCard, Preset, parameter_count};
use std::path::Path;
use tch::Device;

#[test]
fn model_cards_match_presets() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    for p in Preset::ALL {
        let path = dir.join(format!("{}.toml", p.name()));
        let card = ModelCard::from_toml_file(&path).unwrap();
        assert_eq!(card.name, p);
        assert_eq!(card.config, p.config(), "{}", path.display());
        let m = TcpModel::new(&card.config, Device::Cpu).unwrap();
        assert_eq!(
            card.parameters,
            parameter_count(&m.vs),
            "{}",
            path.display()
        );
        assert!(
            card.derivation
                .contains(&format!("{}", card.parameters / 1000 % 1000))
        );
    }
}

#[test]
fn model_card_rejects_unknown_field() {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/tcp-5.4m.toml");
    let text = std::fs::read_to_string(src).unwrap() + "hidden = 3\n";
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, text).unwrap();
    let e = ModelCard::from_toml_file(&p).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("hidden"), "{e}");
}
