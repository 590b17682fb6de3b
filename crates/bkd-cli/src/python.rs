//! The Python that `bkd export` (its TorchScript step) and `bkd bench
//! models` (its PyTorch eager baseline) run: one that imports the torch
//! this binary links, so that a TorchScript file and a PyTorch timing come
//! from the same build as the Rust side.
//!
//! Order: `BKD_PYTHON` (a python executable); else `python3` with the
//! linked torch put first on `PYTHONPATH` (when libtorch came from a
//! Python wheel, as the project's set-up installs it); else plain `python3`
//! (the `LIBTORCH_USE_PYTORCH` case).

use std::path::PathBuf;
use std::process::Command;

/// The `site-packages`-like folder holding the linked torch, if libtorch
/// came from a Python wheel (`<site>/torch/lib`; `BKD_LIBTORCH_LIB` is set
/// by this crate's build script, `build/torch_link.rs`).
fn linked_torch_site() -> Option<PathBuf> {
    let lib = PathBuf::from(option_env!("BKD_LIBTORCH_LIB")?);
    let torch = lib.parent()?;
    torch
        .join("__init__.py")
        .exists()
        .then(|| torch.parent().map(PathBuf::from))
        .flatten()
}

/// A `Command` for a Python that imports the same torch this binary links.
/// The caller adds arguments; nothing is run here.
pub(crate) fn python_command() -> Command {
    if let Some(py) = std::env::var_os("BKD_PYTHON") {
        return Command::new(py);
    }
    let mut cmd = Command::new("python3");
    if let Some(site) = linked_torch_site() {
        let mut path = std::ffi::OsString::from(site.as_os_str());
        if let Some(old) = std::env::var_os("PYTHONPATH") {
            path.push(":");
            path.push(old);
        }
        cmd.env("PYTHONPATH", path).env("PYTHONNOUSERSITE", "1");
    }
    cmd
}
