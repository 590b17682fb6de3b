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
}

impl TomlError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            TomlError::Read { path, .. } | TomlError::Parse { path, .. } => path,
        }
    }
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
}
