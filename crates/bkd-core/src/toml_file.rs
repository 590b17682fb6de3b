//! The one TOML-file reader of the workspace: every config type (model
//! cards, TCP configs, data configs, planning states, run configs) is read
//! through [`read_toml`], so a bad file always gives the same error shape:
//! the file, and the source error (the parser's names the line and key).

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// A TOML file that could not be read or parsed.
#[derive(Debug, thiserror::Error)]
pub enum TomlError {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML for the type (unknown keys are rejected
    /// where the type says `deny_unknown_fields`).
    #[error("{}: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's error (names the line and the key).
        source: toml::de::Error,
    },
    /// The file's `base` key is wrong: not a path string, a cycle, too
    /// deep.
    #[error("{}: base: {detail}", path.display())]
    Base {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
}

impl TomlError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            TomlError::Read { path, .. }
            | TomlError::Parse { path, .. }
            | TomlError::Base { path, .. } => path,
        }
    }
}

/// The top-level key naming a config file's base: `base = "other.toml"`
/// (relative to the file's folder) reads `other.toml` first and merges this
/// file over it ([`merge_tables`]).
pub const BASE_KEY: &str = "base";

/// How many bases deep a config may go.
pub const MAX_BASE_DEPTH: usize = 8;

/// Merges `over` into `base` recursively: tables merge key by key, any
/// other value (arrays included) replaces.
pub fn merge_tables(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// Reads the TOML file `path` as a table with its [`BASE_KEY`] chain
/// resolved: each file merged over its base, the `base` keys removed.
/// Returns the table and the files read, `path` first. A base that is not
/// a string, a chain that comes back to a file, or one deeper than
/// [`MAX_BASE_DEPTH`] is an error naming the file.
pub fn read_toml_with_base(path: &Path) -> Result<(toml::Table, Vec<PathBuf>), TomlError> {
    let mut chain = Vec::new();
    let table = read_based(path, &mut chain)?;
    Ok((table, chain))
}

fn read_based(path: &Path, chain: &mut Vec<PathBuf>) -> Result<toml::Table, TomlError> {
    let mut table: toml::Table = read_toml(path)?;
    let base_err = |detail: String| TomlError::Base {
        path: path.to_path_buf(),
        detail,
    };
    let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    if chain
        .iter()
        .any(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone()) == canonical)
    {
        return Err(base_err(
            "the base chain comes back to this file (a cycle)".into(),
        ));
    }
    chain.push(path.to_path_buf());
    let Some(base) = table.remove(BASE_KEY) else {
        return Ok(table);
    };
    let toml::Value::String(rel) = base else {
        return Err(base_err("must be a path string".into()));
    };
    if chain.len() > MAX_BASE_DEPTH {
        return Err(base_err(format!("more than {MAX_BASE_DEPTH} bases deep")));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(&rel);
    let mut merged = read_based(&base_path, chain)?;
    merge_tables(&mut merged, &table);
    Ok(merged)
}

/// Reads the TOML file `path` as a `T` (no validation beyond serde's; the
/// caller validates its type).
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, TomlError> {
    let text = std::fs::read_to_string(path).map_err(|source| TomlError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    toml::from_str(&text).map_err(|source| TomlError::Parse {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct C {
        lr: f64,
    }

    #[test]
    fn reads_and_names_the_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("c.toml");
        std::fs::write(&p, "lr = 0.5\n").unwrap();
        assert_eq!(read_toml::<C>(&p).unwrap(), C { lr: 0.5 });
        std::fs::write(&p, "lr = 0.5\nlrr = 1\n").unwrap();
        let e = read_toml::<C>(&p).unwrap_err();
        assert!(matches!(e, TomlError::Parse { .. }), "{e:?}");
        let s = e.to_string();
        assert!(s.contains("c.toml") && s.contains("lrr"), "{s}");
        let e = read_toml::<C>(&d.path().join("absent.toml")).unwrap_err();
        assert!(matches!(e, TomlError::Read { .. }), "{e:?}");
        assert!(e.path().ends_with("absent.toml"));
        // The source error is kept.
        assert!(std::error::Error::source(&e).is_some());
    }

    #[test]
    fn a_base_chain_merges_and_refuses_cycles() {
        let dir = tempfile::tempdir().unwrap();
        let w = |name: &str, text: &str| std::fs::write(dir.path().join(name), text).unwrap();
        w("a.toml", "x = 1\n[t]\nk = 1\nl = [1, 2]\n");
        w("b.toml", "base = \"a.toml\"\ny = 2\n[t]\nl = [3]\n");
        let (t, chain) = read_toml_with_base(&dir.path().join("b.toml")).unwrap();
        assert_eq!(chain.len(), 2);
        assert!(!t.contains_key(BASE_KEY));
        assert_eq!(t["x"].as_integer(), Some(1));
        assert_eq!(t["y"].as_integer(), Some(2));
        assert_eq!(t["t"]["k"].as_integer(), Some(1), "tables merge");
        assert_eq!(t["t"]["l"].as_array().unwrap().len(), 1, "arrays replace");
        w("c.toml", "base = \"d.toml\"\n");
        w("d.toml", "base = \"c.toml\"\n");
        let e = read_toml_with_base(&dir.path().join("c.toml")).unwrap_err();
        assert!(e.to_string().contains("cycle"), "{e}");
        w("e.toml", "base = 3\n");
        let e = read_toml_with_base(&dir.path().join("e.toml")).unwrap_err();
        assert!(matches!(e, TomlError::Base { .. }) && e.path().ends_with("e.toml"));
    }
}
