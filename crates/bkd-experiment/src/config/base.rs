//! A config file that starts from another (`base = "cpu-small.toml"`):
//! the `base` chain read and merged, the file's own tables over its base's
//! (see [`super::ExperimentConfig::load`]).

use std::path::Path;

use super::{ExperimentConfig, cfg_err};
use crate::{ExperimentError, Result};

/// The `base` key, its depth limit and the merge are the workspace's one
/// reading of a based TOML file (`bkd_core::toml_file`, which run configs
/// use too); the chain is resolved here so that its errors are the
/// experiment's.
pub use bkd_core::toml_file::{BASE_KEY, MAX_BASE_DEPTH, merge_tables};

/// A config file's text.
pub(super) fn read_config(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| ExperimentError::Io {
        path: path.to_path_buf(),
        source: e,
    })
}

/// Config text (`origin` names it in errors) as a TOML table.
fn parse_table(text: &str, origin: &str) -> Result<toml::Table> {
    toml::from_str(text).map_err(|e| cfg_err(origin, "-", e.to_string()))
}

/// Config text parsed once: a whole config when it has no `base` key (read
/// from the text, so that an error keeps its line and column), else the
/// table whose base chain is still to be resolved.
pub(super) enum Parsed {
    Config(Box<ExperimentConfig>),
    Based(toml::Table),
}

pub(super) fn parse_config_text(text: &str, origin: &str) -> Result<Parsed> {
    match toml::from_str::<ExperimentConfig>(text) {
        Ok(cfg) => Ok(Parsed::Config(Box::new(cfg))),
        // only a text that fails as a config is read again, to see whether
        // it has a base (which a config's fields do not include)
        Err(typed) => {
            let table = parse_table(text, origin)?;
            if table.contains_key(BASE_KEY) {
                Ok(Parsed::Based(table))
            } else {
                Err(cfg_err(origin, "-", typed.to_string()))
            }
        }
    }
}

/// Reads `path` as a TOML table with its `base` chain resolved (see
/// [`resolve_base`]).
pub(super) fn load_table(path: &Path, chain: &mut Vec<std::path::PathBuf>) -> Result<toml::Table> {
    let table = parse_table(&read_config(path)?, &path.display().to_string())?;
    resolve_base(path, table, chain)
}

/// `table` (read from `path`) merged over its `base` chain; `chain`
/// collects the files read, `path` first.
pub(super) fn resolve_base(
    path: &Path,
    mut table: toml::Table,
    chain: &mut Vec<std::path::PathBuf>,
) -> Result<toml::Table> {
    let origin = path.display().to_string();
    let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    if chain
        .iter()
        .any(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone()) == canonical)
    {
        return Err(cfg_err(
            &origin,
            BASE_KEY,
            "the base chain comes back to this file (a cycle)",
        ));
    }
    chain.push(path.to_path_buf());
    let Some(base) = table.remove(BASE_KEY) else {
        return Ok(table);
    };
    let toml::Value::String(rel) = base else {
        return Err(cfg_err(&origin, BASE_KEY, "must be a path string"));
    };
    if chain.len() > MAX_BASE_DEPTH {
        return Err(cfg_err(
            &origin,
            BASE_KEY,
            format!("more than {MAX_BASE_DEPTH} bases deep"),
        ));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(&rel);
    let mut merged = load_table(&base_path, chain)?;
    merge_tables(&mut merged, &table);
    Ok(merged)
}
